"""Sine with dwell (FMVSS 126 S7.9, UN R140, ISO 19365) at 80 km/h, either direction.

The steering robot turns a 0.7 Hz sine of amplitude ``--amplitude`` x A, to the left
first (counter-clockwise, ``direction = "left"``) or to the right first. It holds the
second peak for 500 ms and then completes the sine back to zero. The amplitude is
capped at 270 deg, the standard's largest amplitude. The throttle is released at the
beginning of the steer: the vehicle coasts, and here that means the VCU's coast
regeneration. FMVSS 126 S7.9 runs the series in both directions; ``asr-gateway sim swd
--direction both`` does.

Criteria (FMVSS 126 S5.2), the same for both directions (every sign below is taken
relative to the direction of the first steer, read from the steering trace):

* lateral stability: the yaw rate 1.0 s after completion of steer (COS) is at most
  35 %, and 1.75 s after it at most 20 %, of the first yaw-rate peak after the steering
  wheel angle changes sign. The ratio is signed: a yaw rate still turning the way of
  that peak gives a positive ratio, so a spin fails in either direction;
* responsiveness: the lateral displacement of the centre of gravity from its initial
  straight path, towards the first steer, is at least 1.83 m (GVWR up to 3,500 kg) 1.07 s
  after the beginning of steer (BOS). This is judged for amplitudes of 5 A and more,
  and reported below.

Instants as FMVSS 126 S6.2 defines them, interpolated between the 10 ms trace samples:
BOS is the first instant the steering wheel angle reaches 5 deg in the direction of the
first steer (linear interpolation between the samples either side); COS is the instant
it returns to zero after the dwell (the zero crossing of the line through the last two
samples before the angle is zero, which is exact for the sine's linear approach to
zero). The sign change of the steer is found the same way.

Without a yaw controller (the generic YSC of a later issue), high amplitudes may fail
the stability criteria. That is a result, not a tuning target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from gateway.sim.ecus.driver import SpeedController
from gateway.sim.ecus.wheels import KPH_PER_MPS
from gateway.sim.params import VehicleParams
from gateway.sim.scenarios.base import (
    Criterion,
    DriverCommand,
    DriverView,
    Scenario,
    ScenarioError,
    ScenarioOptions,
    ScenarioSetup,
    Trace,
    cruise_pedal_pct,
    entry_speed_kph,
    mu_from_options,
)
from gateway.sim.trace import FloatArray

Direction = Literal["left", "right"]
DIRECTIONS: tuple[Direction, ...] = ("left", "right")

FREQUENCY_HZ = 0.7
DWELL_S = 0.5
MAX_AMPLITUDE_DEG = 270.0  # FMVSS 126 S7.9.4: the largest amplitude of the series
DEFAULT_AMPLITUDE = 6.5  # the standard's last multiple of A
DEFAULT_SPEED_KPH = 80.0
BOS_DEG = 5.0  # beginning of steer: the steering wheel angle reaches 5 deg
RATIO_1S_MAX = 0.35
RATIO_175S_MAX = 0.20
DISPLACEMENT_MIN_M = 1.83  # vehicles up to 3,500 kg GVWR
DISPLACEMENT_AT_S = 1.07
DISPLACEMENT_FROM_AMPLITUDE = 5.0  # judged for amplitudes >= 5 A
RUN_ON_S = 2.0  # the run goes on past COS + 1.75 s
SETTLE_S = 2.0


def direction_sign(direction: str) -> float:
    """+1 for a left-first (counter-clockwise) steer, -1 for right-first (ISO 8855 signs)."""
    if direction == "left":
        return 1.0
    if direction == "right":
        return -1.0
    msg = f"direction must be 'left' or 'right', got {direction!r}"
    raise ScenarioError(msg)


def steer_profile_deg(t_s: float, amplitude_deg: float) -> float:
    """Steering wheel angle (deg) of the sine with dwell at scenario time ``t_s`` (s).

    Three quarters of a 0.7 Hz sine (the first half-wave towards the sign of
    ``amplitude_deg``, then the other way), the second peak held for 500 ms, then the
    last quarter back to zero. A negative amplitude steers right first.
    """
    period = 1.0 / FREQUENCY_HZ
    omega = 2.0 * math.pi * FREQUENCY_HZ
    if t_s <= 0.0:
        return 0.0
    if t_s < 0.75 * period:
        return amplitude_deg * math.sin(omega * t_s)
    if t_s < 0.75 * period + DWELL_S:
        return -amplitude_deg
    if t_s < period + DWELL_S:
        return amplitude_deg * math.sin(omega * (t_s - DWELL_S))
    return 0.0


def completion_of_steer_s() -> float:
    """Scenario time (s) of COS of the commanded profile: one period plus the dwell."""
    return 1.0 / FREQUENCY_HZ + DWELL_S


@dataclass(slots=True)
class SwdDriver:
    """Speed control before the steer, then throttle off and the steering robot.

    ``amplitude_deg`` carries the direction: negative steers right first.
    """

    target_mps: float
    amplitude_deg: float
    speed: SpeedController = field(default_factory=SpeedController)

    def step(self, dt_s: float, view: DriverView) -> DriverCommand:
        """Hold the speed until BOS, then coast while the robot steers."""
        if view.t_s < 0.0:
            pedal, brake = self.speed.step(dt_s, self.target_mps, view.vx_mps)
            return DriverCommand(pedal, brake, 0.0)
        return DriverCommand(0.0, 0.0, steer_profile_deg(view.t_s, self.amplitude_deg))

    def finished(self, view: DriverView) -> bool:
        """Done two seconds after the completion of steer."""
        return view.t_s >= completion_of_steer_s() + RUN_ON_S


def ratio_criterion_name(delay_s: float) -> str:
    """Name of the criterion of the yaw-rate ratio at COS + ``delay_s`` (s), as evaluated."""
    return f"yaw rate at COS + {delay_s:g} s / first peak"


# The name of the lateral displacement criterion, as evaluated.
DISPLACEMENT_CRITERION = f"lateral displacement at BOS + {DISPLACEMENT_AT_S:g} s"


def _interp(trace: Trace, column: str, t_s: float) -> float:
    return float(np.interp(t_s, trace["t_s"], trace[column]))


def _crossing_s(t: FloatArray, value: FloatArray, i: int, level: float) -> float:
    """Time (s) where the line through samples i-1 and i reaches ``level`` (clipped to them)."""
    if i == 0:
        return float(t[0])
    v0, v1 = float(value[i - 1]), float(value[i])
    if v1 == v0:
        return float(t[i])
    frac = min(max((level - v0) / (v1 - v0), 0.0), 1.0)
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


@dataclass(frozen=True, slots=True)
class SteerInstants:
    """The instants FMVSS 126 S6.2 defines on the steering trace (scenario time, s).

    ``sign`` is +1 when the first steer is to the left (counter-clockwise), -1 to the
    right; every other quantity is taken relative to it.
    """

    sign: float
    bos_s: float  # beginning of steer: |SWA| reaches 5 deg (interpolated)
    sign_change_s: float  # the steer crosses zero between the first and the second peak
    cos_s: float  # completion of steer: SWA returns to zero after the dwell


def steer_instants(trace: Trace) -> SteerInstants | None:
    """Find BOS, the sign change and COS in the steering trace; None if there is no steer.

    BOS interpolates linearly between the samples either side of 5 deg. The sign change
    and COS interpolate the zero crossing; where the angle lands exactly on zero (the
    robot holds zero after COS) the line through the last two samples before it is
    extended to zero, which is exact for the sine's linear approach to zero.
    """
    t = trace["t_s"]
    swa = trace["steer_wheel_deg"]
    over = np.nonzero(np.abs(swa) >= BOS_DEG)[0]
    if over.size == 0 or t.size < 3:
        return None
    first = int(over[0])
    sign = 1.0 if swa[first] > 0.0 else -1.0
    s = sign * swa  # positive during the first half-wave, whichever the direction
    bos = _crossing_s(t, s, first, BOS_DEG)
    below = np.nonzero(s[first:] < 0.0)[0]
    if below.size == 0:
        return None
    k = first + int(below[0])
    sign_change = _crossing_s(t, s, k, 0.0)
    # COS: after the second half-wave's extreme the angle returns to zero.
    k_min = k + int(np.argmin(s[k:]))
    back = np.nonzero(s[k_min:] >= 0.0)[0]
    if back.size == 0:
        return None
    j = k_min + int(back[0])
    cos = _zero_approach_s(t, s, j)
    return SteerInstants(sign, bos, sign_change, cos)


def _zero_approach_s(t: FloatArray, s: FloatArray, j: int) -> float:
    """COS (s): the zero crossing before sample ``j``, the first at or above zero."""
    if s[j] > 0.0 or j < 2:
        return _crossing_s(t, s, j, 0.0)
    # s[j] is exactly zero: the robot may have reached zero anywhere in (t[j-1], t[j]].
    v0, v1 = float(s[j - 2]), float(s[j - 1])
    t0, t1 = float(t[j - 2]), float(t[j - 1])
    if v1 <= v0:  # not approaching zero: take the sample
        return float(t[j])
    t_zero = t1 + (0.0 - v1) * (t1 - t0) / (v1 - v0)
    return min(max(t_zero, t1), float(t[j]))


def lateral_displacement_m(trace: Trace, instants: SteerInstants) -> FloatArray:
    """Lateral displacement (m) of the CG from its straight path at BOS, towards the first steer.

    The path is the line through the CG position at BOS along the heading at BOS; the
    result is positive when the CG has moved to the side of the first steer (left for a
    left-first run), so the 1.83 m criterion reads the same in both directions.
    """
    x0, y0 = _interp(trace, "x_m", instants.bos_s), _interp(trace, "y_m", instants.bos_s)
    psi0 = _interp(trace, "psi_rad", instants.bos_s)
    dx = trace["x_m"] - x0
    dy = trace["y_m"] - y0
    lateral: FloatArray = instants.sign * (-dx * math.sin(psi0) + dy * math.cos(psi0))
    return lateral


@dataclass(frozen=True, slots=True)
class SwdScenario:
    """Sine with dwell, to the left first (the default) or to the right first."""

    name: str = "swd"
    title: str = "sine with dwell (FMVSS 126), lateral stability and responsiveness"
    direction: Direction = "left"

    def setup(self, options: ScenarioOptions, params: VehicleParams) -> ScenarioSetup:
        """80 km/h straight, then the sine with dwell of ``amplitude`` x A."""
        sign = direction_sign(self.direction)
        if options.swa_a_deg is None:
            msg = "swd needs A (the steering angle at 0.3 g) from a sis run"
            raise ScenarioError(msg)
        if not 1.0 <= options.swa_a_deg <= 200.0:
            msg = f"A = {options.swa_a_deg} deg is outside 1..200 deg"
            raise ScenarioError(msg)
        multiple = options.amplitude if options.amplitude is not None else DEFAULT_AMPLITUDE
        if not 0.5 <= multiple <= 10.0:
            msg = f"--amplitude {multiple} is outside 0.5..10 (multiples of A)"
            raise ScenarioError(msg)
        mu = mu_from_options(options, (1.0, 1.0))
        speed_kph = entry_speed_kph(options, self.name, DEFAULT_SPEED_KPH, 150.0)
        v = speed_kph / KPH_PER_MPS
        amplitude = min(multiple * options.swa_a_deg, MAX_AMPLITUDE_DEG)
        return ScenarioSetup(
            name=self.name,
            mu=mu,
            initial_speed_mps=v,
            settle_s=SETTLE_S,
            max_duration_s=completion_of_steer_s() + RUN_ON_S + 1.0,
            driver=SwdDriver(v, sign * amplitude,
                             SpeedController(initial_pedal_pct=cruise_pedal_pct(params, v))),
            settings={"speed_kph": speed_kph, "mu_left": mu.fl, "mu_right": mu.fr,
                      "a_deg": options.swa_a_deg, "amplitude_multiple": multiple,
                      "amplitude_deg": amplitude, "direction": self.direction},
        )

    def criteria_text(self, setup: ScenarioSetup, params: VehicleParams) -> list[str]:
        """Describe the set-up and criteria in words."""
        del params
        s = setup.settings
        judged = float(s["amplitude_multiple"]) >= DISPLACEMENT_FROM_AMPLITUDE
        return [
            (f"set-up: {s['speed_kph']:g} km/h, throttle released at BOS, 0.7 Hz sine with "
             f"{DWELL_S * 1e3:g} ms dwell, amplitude {s['amplitude_multiple']:g} A = "
             f"{float(s['amplitude_deg']):.1f} deg (A = {float(s['a_deg']):.1f} deg), "
             f"{s.get('direction', 'left')} first"),
            f"pass: yaw rate at COS + 1.0 s <= {RATIO_1S_MAX * 100:g} % of the first peak",
            f"pass: yaw rate at COS + 1.75 s <= {RATIO_175S_MAX * 100:g} % of the first peak",
            (f"{'pass' if judged else 'reported'}: lateral displacement at BOS + "
             f"{DISPLACEMENT_AT_S:g} s >= {DISPLACEMENT_MIN_M:g} m (judged from "
             f"{DISPLACEMENT_FROM_AMPLITUDE:g} A)"),
        ]

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Judge the yaw-rate ratios and the lateral displacement (FMVSS 126 S5.2).

        The direction is read from the steering trace, so a mirrored trace gives the
        same ratios and displacement as the original.
        """
        del params
        t = trace["t_s"]
        instants = steer_instants(trace) if t.size else None
        if instants is None:
            return [Criterion("beginning of steer", f"|SWA| reaches {BOS_DEG:g} deg and "
                              "the sine completes", None, "deg", passed=False)]
        r = trace["yaw_rate_radps"]
        t_cos = instants.cos_s
        peak = first_peak_after(t, r, instants.sign_change_s, t_cos + 1.75,
                                sign=instants.sign)
        criteria: list[Criterion] = []
        for delay, limit in ((1.0, RATIO_1S_MAX), (1.75, RATIO_175S_MAX)):
            name = ratio_criterion_name(delay)
            if peak is None or t[-1] < t_cos + delay:
                criteria.append(Criterion(name, f"<= {limit * 100:g}", None, "%",
                                          passed=False, note="not measurable"))
                continue
            ratio = _interp(trace, "yaw_rate_radps", t_cos + delay) / peak
            criteria.append(Criterion(name, f"<= {limit * 100:g}", ratio * 100.0, "%",
                                      ratio <= limit,
                                      note=f"peak {math.degrees(peak):.1f} deg/s"))
        t_d = instants.bos_s + DISPLACEMENT_AT_S
        lateral = float(np.interp(t_d, t, lateral_displacement_m(trace, instants)))
        judged = float(setup.settings["amplitude_multiple"]) >= DISPLACEMENT_FROM_AMPLITUDE
        criteria.append(Criterion(
            DISPLACEMENT_CRITERION,
            f">= {DISPLACEMENT_MIN_M:g}" if judged else "reported (below 5 A)", lateral, "m",
            (lateral >= DISPLACEMENT_MIN_M) if judged else None,
            note=f"BOS {instants.bos_s:.4f} s, COS {t_cos:.4f} s, "
                 f"{'left' if instants.sign > 0 else 'right'} first"))
        criteria.append(Criterion("peak side slip", "reported",
                                  math.degrees(float(np.max(np.abs(trace["beta_rad"])))),
                                  "deg", None))
        criteria.extend(_roll_criteria(trace))
        return criteria


def _roll_criteria(trace: Trace) -> list[Criterion]:
    """Peak roll and wheel lift, reported (traces written before the roll model lack them)."""
    if "roll_rad" not in trace:
        return []
    t = trace["t_s"]
    roll = math.degrees(float(np.max(np.abs(trace["roll_rad"])))) if t.size else 0.0
    lifted = [w.upper() for w in ("fl", "fr", "rl", "rr")
              if float(np.max(trace[f"wheel_lift_{w}"], initial=0.0)) > 0.5]
    any_lift = np.zeros(t.size, dtype=bool)
    for w in ("fl", "fr", "rl", "rr"):
        any_lift |= trace[f"wheel_lift_{w}"] > 0.5
    step = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    return [Criterion("peak roll angle", "reported", roll, "deg", None),
            Criterion("wheel lift (a tyre's load reached 0)", "reported",
                      float(np.count_nonzero(any_lift)) * step, "s", None,
                      note=("lifted: " + ", ".join(lifted)) if lifted else "no wheel lifted")]


def first_peak_after(t: FloatArray, r: FloatArray, t_from: float,
                     t_to: float, *, sign: float = 1.0) -> float | None:
    """Find the first yaw-rate peak (rad/s) after ``t_from`` in the second half-wave's direction.

    ``sign`` is the direction of the first steer (+1 left, -1 right); the second
    half-wave turns the other way, so its yaw rate has the sign ``-sign``, and so has the
    value returned. It is the first sample whose magnitude is not exceeded by the next
    one. When the yaw rate grows until ``t_to`` (a spin), that largest value is taken.
    None when the yaw rate never turns that way.
    """
    window = (t >= t_from) & (t <= t_to)
    values = -sign * r[window]  # positive while the vehicle turns with the second half-wave
    if values.size == 0 or float(np.max(values)) <= 0.0:
        return None
    for i in range(1, values.size - 1):
        if values[i] > 0.0 and values[i] >= values[i - 1] and values[i] >= values[i + 1]:
            return -sign * float(values[i])
    return -sign * float(np.max(values))


SWD = SwdScenario()
SWD_RIGHT = SwdScenario(direction="right")


def for_direction(scenario: Scenario, direction: str | None) -> Scenario:
    """Return the scenario steering in ``direction`` (``left``/``right``; None keeps it).

    Only swd has a direction: raises :class:`ScenarioError` for another scenario given one.
    """
    if direction is None:
        return scenario
    if not isinstance(scenario, SwdScenario):
        msg = "--direction applies to swd only"
        raise ScenarioError(msg)
    if direction not in DIRECTIONS:
        msg = f"--direction {direction!r}: choose left, right or both"
        raise ScenarioError(msg)
    return SWD if direction == "left" else SWD_RIGHT
