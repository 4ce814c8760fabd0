"""Drive the double-track model with a recorded drive's inputs; compare its yaw response.

This is the paper's model validation (section 3, Fig. 7-8): the vehicle model gets the
steering-wheel angle the car's driver applied and is compared with the car's measured
yaw rate; here also with its lateral acceleration.

Inputs the model gets from the log, and why:

* **Steering-wheel angle** (``ESP_Steering``): the manoeuvre itself, Fig. 7.
* **Motor torque** (``INV_Status.ActualTorque``): the torque the motor delivered, so the
  longitudinal dynamics (speed, and the drive slip of the front tyres, which takes side
  force from them) follow the car's. It is the model's inverter torque command; the
  model's 100 Hz current loop adds about 2 ms of lag to it, small beside the 10 ms frame
  period.
* **Driver's brake pressure** (``ESP_Dynamics.BrakePressure``, the master cylinder) on
  all four wheels, as the hydraulics apply it without ESP build-up. The ESP's own
  per-wheel build-up is not on CAN (the ESP owns its hydraulic unit), so a drive with
  ESP brake interventions is validated only as far as those are small.
* **Wheel speeds** (``ESP_WheelSpeeds``): the initial speed, from the mean of the rear
  wheels (not driven, so free of drive slip; what the ESP's own speed reference uses),
  as the paper starts its model at the car's 85 km/h. After that the speed is the
  model's own, from the motor torque. The recorded speed is then the check that the
  longitudinal side held: the speed error is reported and judged, because a model at a
  different speed has a different yaw gain, (21).
* **Friction** is not in the log: ``mu`` (default 1.0, dry asphalt) for every wheel.

The model starts at the window's start in straight running (no yaw rate, no side slip),
so the window should start on a straight road before the manoeuvre.

Metrics, for the yaw rate and the lateral acceleration, at the recorded ``ESP_Dynamics``
sample times (the simulated signals, at 1 kHz, interpolated there):

* RMS error, also as % of the recorded signal's RMS, and peak error (largest absolute
  difference, with its time), also as % of the recorded peak magnitude: relative figures,
  so one threshold fits small and large manoeuvres. The RMS is relative to the signal's
  RMS, not its peak, so the straight running in a window changes neither figure;
* phase lag: the shift of the cross-correlation peak of the two signals (means removed)
  on a 1 ms grid, refined by a parabola through the peak and its two neighbours.
  Positive: the simulation lags the recording.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from gateway.sim.models import VehicleInputs, VehicleModel
from gateway.sim.params import VehicleParams
from gateway.sim.trace import FloatArray
from gateway.sim.validation.recorded import RecordedDrive, ValidationError

PHYSICS_DT_S: Final = 0.001  # the model's 1 kHz step, as in the closed-loop simulation
KPH_PER_MPS: Final = 3.6
DEG_PER_RAD: Final = 180.0 / math.pi
# Resolution of the phase-lag search: the physics step; the parabola refines below it.
LAG_GRID_S: Final = 0.001
# Phase lags are searched within +-0.5 s: beyond a quarter period of a 0.5 Hz lane
# change a "lag" is a different response, not a delay.
MAX_LAG_S: Final = 0.5
# Shortest window worth comparing: two periods of the search range, so the correlation
# peak is inside the overlap.
MIN_WINDOW_S: Final = 2.0 * MAX_LAG_S
# A window whose recorded yaw rate never exceeds this has no manoeuvre to compare (it is
# about the yaw rate of a 0.3 deg road-wheel correction at 80 km/h); errors in % of the
# peak and the lag would be noise.
MIN_YAW_PEAK_DPS: Final = 2.0
# Likewise for the lateral acceleration (0.2 m/s^2, about 0.02 g).
MIN_LAT_PEAK_MPS2: Final = 0.2


@dataclass(frozen=True, slots=True)
class Thresholds:
    """Pass/fail limits of the verdict; each one judged for yaw rate and lateral acceleration.

    The defaults sit between what the model reaches against a drive of itself (sensor
    quantisation and frame timing: RMS error under 1 % of the signal's RMS, lag under
    1 ms) and what a 20 % error of the cornering stiffness gives (see
    ``docs/validate.md``): they catch a parameter set that is off by that much, and leave
    a real drive's sensor noise and unmodelled compliance some room.
    """

    max_rms_pct: float = 5.0  # RMS error, % of the recorded signal's RMS
    max_peak_pct: float = 15.0  # peak error, % of the recorded peak magnitude
    max_lag_ms: float = 30.0  # |phase lag|, ms (three frame periods)
    max_speed_error_kph: float = 3.0  # largest |recorded - simulated| rear-wheel speed

    def __post_init__(self) -> None:
        for name in ("max_rms_pct", "max_peak_pct", "max_lag_ms", "max_speed_error_kph"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                msg = f"Thresholds.{name} = {value!r} must be a positive number"
                raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class SignalMetrics:
    """Recorded against simulated, one signal."""

    name: str
    unit: str
    rms_error: float
    peak_error: float
    peak_error_at_s: float  # time of the peak error (s since the log's first frame)
    recorded_peak: float  # largest |recorded value|
    recorded_rms: float  # RMS of the recorded values
    lag_ms: float  # + : the simulation lags the recording

    @property
    def rms_error_pct(self) -> float:
        """RMS error in % of the recorded signal's RMS (independent of straight running)."""
        return 100.0 * self.rms_error / self.recorded_rms

    @property
    def peak_error_pct(self) -> float:
        """Peak error in % of the recorded peak magnitude."""
        return 100.0 * self.peak_error / self.recorded_peak


@dataclass(frozen=True)
class SimulatedDrive:
    """The model's response, after each 1 ms step and at the window start (t in s)."""

    t_s: FloatArray
    yaw_rate_dps: FloatArray
    lat_accel_mps2: FloatArray
    rear_speed_kph: FloatArray  # mean of the rear wheels, as the recorded reference


@dataclass(frozen=True)
class Validation:
    """A finished validation: the series at the recorded sample times, metrics, verdict."""

    drive: RecordedDrive
    start_s: float
    end_s: float
    mu: float
    initial_speed_kph: float
    t_s: FloatArray  # recorded ESP_Dynamics times in the window
    steer_wheel_deg: FloatArray  # recorded, at t_s
    motor_torque_nm: FloatArray  # recorded, at t_s
    speed_recorded_kph: FloatArray
    speed_simulated_kph: FloatArray
    yaw_recorded_dps: FloatArray
    yaw_simulated_dps: FloatArray
    lat_recorded_mps2: FloatArray
    lat_simulated_mps2: FloatArray
    yaw_rate: SignalMetrics
    lat_accel: SignalMetrics
    speed_error_max_kph: float
    thresholds: Thresholds
    failures: tuple[str, ...] = field(default=())

    @property
    def passed(self) -> bool:
        """Every threshold held."""
        return not self.failures


def window(drive: RecordedDrive, start_s: float | None = None,
           end_s: float | None = None) -> tuple[float, float]:
    """Return the comparison window (s): where every input has samples, cut to the limits.

    :raises ValidationError: a window shorter than :data:`MIN_WINDOW_S`
    """
    series = (drive.steer_t_s, drive.wheel_t_s, drive.dyn_t_s, drive.torque_t_s)
    lo = max(float(t[0]) for t in series)
    hi = min(float(t[-1]) for t in series)
    if start_s is not None:
        lo = max(lo, start_s)
    if end_s is not None:
        hi = min(hi, end_s)
    if hi - lo < MIN_WINDOW_S:
        msg = (f"{drive.source}: the window {lo:.3f} .. {hi:.3f} s (where every needed frame "
               f"has samples, within --start/--end) is shorter than {MIN_WINDOW_S:g} s")
        raise ValidationError(msg)
    return lo, hi


def simulate(drive: RecordedDrive, params: VehicleParams, start_s: float, end_s: float, *,
             mu: float = 1.0) -> SimulatedDrive:
    """Run the double-track model over ``start_s .. end_s`` (s) on the drive's inputs.

    A recorded sample at time t is what the car did during the step that ends at t (the
    ECUs sample the state after it), so the step from t - 1 ms to t gets the inputs
    interpolated at t. ``mu`` is the road friction under every wheel.
    """
    n = math.floor((end_s - start_s) / PHYSICS_DT_S + 1e-9)
    t_end = start_s + PHYSICS_DT_S * np.arange(1, n + 1)
    swa = np.interp(t_end, drive.steer_t_s, drive.steer_wheel_deg)
    torque = np.interp(t_end, drive.torque_t_s, drive.motor_torque_nm)
    brake = np.interp(t_end, drive.dyn_t_s, drive.brake_pressure_bar)
    v0_kph = float(np.interp(start_s, drive.wheel_t_s, drive.reference_speed_kph))
    model = VehicleModel(params, initial_speed_mps=v0_kph / KPH_PER_MPS)
    radius = params.wheels.effective_radius_m
    mus = (mu, mu, mu, mu)
    # Doubles, not lists of floats: a long window has millions of steps.
    yaw = array("d", [model.r])
    lat = array("d", [model.ay])
    w0 = model.wheel_speed_radps
    speed = array("d", [0.5 * (abs(w0[2]) + abs(w0[3])) * radius * KPH_PER_MPS])
    for k in range(n):
        b = float(brake[k])
        model.step(VehicleInputs(steer_wheel_deg=float(swa[k]),
                                 motor_torque_cmd_nm=float(torque[k]),
                                 brake_pressure_bar=(b, b, b, b), mu=mus), PHYSICS_DT_S)
        yaw.append(model.r)
        lat.append(model.ay)
        w = model.wheel_speed_radps
        speed.append(0.5 * (abs(w[2]) + abs(w[3])) * radius * KPH_PER_MPS)
    return SimulatedDrive(
        t_s=np.concatenate(([start_s], t_end)),
        yaw_rate_dps=np.frombuffer(yaw, dtype=np.float64) * DEG_PER_RAD,
        lat_accel_mps2=np.frombuffer(lat, dtype=np.float64).copy(),
        rear_speed_kph=np.frombuffer(speed, dtype=np.float64).copy(),
    )


def phase_lag_ms(t_s: FloatArray, recorded: FloatArray, sim_t_s: FloatArray,
                 simulated: FloatArray, *, max_lag_s: float = MAX_LAG_S) -> float:
    """Lag (ms) of ``simulated`` behind ``recorded``: the cross-correlation peak's shift.

    Both go on one :data:`LAG_GRID_S` grid over the recorded span (linear interpolation),
    means removed; the peak is searched within ``max_lag_s`` and refined by a parabola.
    Positive when the simulation lags. Computed by FFT, so a long log costs O(n log n).
    """
    grid = np.arange(float(t_s[0]), float(t_s[-1]), LAG_GRID_S)
    rec = np.interp(grid, t_s, recorded)
    sim = np.interp(grid, sim_t_s, simulated)
    rec = rec - rec.mean()
    sim = sim - sim.mean()
    size = 1 << int(2 * grid.size - 1).bit_length()  # zero padding: no circular wrap
    corr = np.fft.irfft(np.conj(np.fft.rfft(rec, size)) * np.fft.rfft(sim, size), size)
    k_max = min(round(max_lag_s / LAG_GRID_S), grid.size - 1)
    # corr[k] = sum_t rec[t] * sim[t + k]: lags 0..k_max, then -k_max..-1 at the end.
    lags = np.concatenate((corr[size - k_max:], corr[:k_max + 1]))
    i = int(np.argmax(lags))
    shift = float(i - k_max)
    if 0 < i < lags.size - 1:
        left, mid, right = lags[i - 1], lags[i], lags[i + 1]
        curvature = left - 2.0 * mid + right
        if curvature < 0.0:
            shift += 0.5 * float(left - right) / float(curvature)
    return shift * LAG_GRID_S * 1000.0


def _metrics(name: str, unit: str, *, t_s: FloatArray, recorded: FloatArray,
             simulated: FloatArray, sim_t_s: FloatArray, sim_values: FloatArray,
             floor: float, source: str) -> SignalMetrics:
    peak = float(np.max(np.abs(recorded)))
    if peak < floor:
        msg = (f"{source}: the recorded {name} peaks at {peak:.3g} {unit} in the window, "
               f"below {floor:g} {unit}: no manoeuvre to compare (choose the window with "
               "--start/--end)")
        raise ValidationError(msg)
    error = simulated - recorded
    i = int(np.argmax(np.abs(error)))
    return SignalMetrics(
        name=name,
        unit=unit,
        rms_error=float(np.sqrt(np.mean(error * error))),
        peak_error=float(abs(error[i])),
        peak_error_at_s=float(t_s[i]),
        recorded_peak=peak,
        recorded_rms=float(np.sqrt(np.mean(recorded * recorded))),
        lag_ms=phase_lag_ms(t_s, recorded, sim_t_s, sim_values),
    )


def _failures(m: SignalMetrics, th: Thresholds) -> list[str]:
    out: list[str] = []
    if m.rms_error_pct > th.max_rms_pct:
        out.append(f"{m.name}: RMS error {m.rms_error:.3g} {m.unit} is {m.rms_error_pct:.1f} % "
                   f"of the recorded RMS {m.recorded_rms:.3g} {m.unit} "
                   f"(limit {th.max_rms_pct:g} %)")
    if m.peak_error_pct > th.max_peak_pct:
        out.append(f"{m.name}: peak error {m.peak_error:.3g} {m.unit} at "
                   f"{m.peak_error_at_s:.2f} s is {m.peak_error_pct:.1f} % of the recorded "
                   f"peak (limit {th.max_peak_pct:g} %)")
    if abs(m.lag_ms) > th.max_lag_ms:
        out.append(f"{m.name}: phase lag {m.lag_ms:+.1f} ms (limit +-{th.max_lag_ms:g} ms)")
    return out


def validate(drive: RecordedDrive, params: VehicleParams, *, mu: float = 1.0,
             start_s: float | None = None, end_s: float | None = None,
             thresholds: Thresholds | None = None) -> Validation:
    """Simulate the drive's window with ``params`` and judge it against ``thresholds``.

    ``start_s``/``end_s`` (s since the log's first frame) cut the window. Raises
    :class:`ValidationError` for a window too short or without a manoeuvre.
    """
    if not (math.isfinite(mu) and 0.0 < mu <= 2.0):
        msg = f"mu = {mu!r} is outside (0, 2]"
        raise ValidationError(msg)
    th = thresholds if thresholds is not None else Thresholds()
    lo, hi = window(drive, start_s, end_s)
    sim = simulate(drive, params, lo, hi, mu=mu)
    sim_end = float(sim.t_s[-1])
    keep = (drive.dyn_t_s >= lo) & (drive.dyn_t_s <= sim_end)
    t = drive.dyn_t_s[keep]
    yaw_rec = drive.yaw_rate_dps[keep]
    lat_rec = drive.lat_accel_mps2[keep]
    yaw_sim = np.interp(t, sim.t_s, sim.yaw_rate_dps)
    lat_sim = np.interp(t, sim.t_s, sim.lat_accel_mps2)
    speed_rec = np.interp(t, drive.wheel_t_s, drive.reference_speed_kph)
    speed_sim = np.interp(t, sim.t_s, sim.rear_speed_kph)
    yaw_m = _metrics("yaw rate", "deg/s", t_s=t, recorded=yaw_rec, simulated=yaw_sim,
                     sim_t_s=sim.t_s, sim_values=sim.yaw_rate_dps, floor=MIN_YAW_PEAK_DPS,
                     source=drive.source)
    lat_m = _metrics("lateral acceleration", "m/s^2", t_s=t, recorded=lat_rec,
                     simulated=lat_sim, sim_t_s=sim.t_s, sim_values=sim.lat_accel_mps2,
                     floor=MIN_LAT_PEAK_MPS2, source=drive.source)
    speed_err = float(np.max(np.abs(speed_sim - speed_rec)))
    failures = [*_failures(yaw_m, th), *_failures(lat_m, th)]
    if speed_err > th.max_speed_error_kph:
        failures.append(f"speed: the model's rear-wheel speed is up to {speed_err:.2f} km/h "
                        f"off the recorded one (limit {th.max_speed_error_kph:g} km/h): the "
                        "longitudinal inputs do not explain the drive (brake interventions "
                        "of the ESP, grade, or a wrong mass or torque)")
    return Validation(
        drive=drive, start_s=lo, end_s=sim_end, mu=mu,
        initial_speed_kph=float(sim.rear_speed_kph[0]),
        t_s=t,
        steer_wheel_deg=np.interp(t, drive.steer_t_s, drive.steer_wheel_deg),
        motor_torque_nm=np.interp(t, drive.torque_t_s, drive.motor_torque_nm),
        speed_recorded_kph=speed_rec, speed_simulated_kph=speed_sim,
        yaw_recorded_dps=yaw_rec, yaw_simulated_dps=yaw_sim,
        lat_recorded_mps2=lat_rec, lat_simulated_mps2=lat_sim,
        yaw_rate=yaw_m, lat_accel=lat_m, speed_error_max_kph=speed_err,
        thresholds=th, failures=tuple(failures),
    )
