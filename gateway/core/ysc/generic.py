"""The gateway's own yaw stability control (``ysc.mode = "generic"``): inputs, supervision, output.

The gateway reads the ESP's sensor frames (ESP_WheelSpeeds, ESP_Dynamics, ESP_Steering),
each supervised as the ESP's requests are (:class:`~gateway.core.supervision.Channel`:
timeout, error bound, arrival rate, recovery over time), and runs the
:class:`~gateway.core.ysc.controller.YawStabilityController` once per cycle. Its output
is a motor torque ceiling for the core and a ``GW_BrakeRequest`` for the ESP, which
executes the brake torques with its hydraulics.

Each intervention is reported as the core reports ASR and MSR ones: an
``INTERVENTION_STARTED`` and an ``INTERVENTION_ENDED`` event named ``"ysc"``, the end
with its duration, its peak corrective yaw moment |M| (Nm, as ``peak_nm``) and, in its
detail, the braked wheels, the largest brake torque and the rows of Table 2 used.

Trust no partner: while any sensor stream is lost (never received, stale, too many
errors, flooded) the controller is reset and the gateway sends an inactive brake
request and no torque ceiling. That withdraws the yaw control service, never the
vehicle's safety: the ESP stops executing a request that is not refreshed, and the
torque returns through the core's recovery ramp, not as a step.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from gateway.config import GatewayConfig
from gateway.core.events import CoreEvent, EventKind
from gateway.core.supervision import FRESHNESS_JITTER_CYCLES, IMPLAUSIBLE_KINDS, Channel
from gateway.core.ysc.controller import YawStabilityController, YscMeasurements, YscOutput
from gateway.core.ysc.gains import GainTable
from gateway.wire.decode_result import DecodeError, DecodeResult
from gateway.wire.frames import BrakeRequest, EspDynamics, EspSteering, Frame, WheelSpeeds

ESP_WHEEL_SPEEDS: Final = "ESP_WheelSpeeds"
ESP_DYNAMICS: Final = "ESP_Dynamics"
ESP_STEERING: Final = "ESP_Steering"
#: The DBC messages the generic YSC reads, and the frame type each must carry.
YSC_INPUTS: Final[Mapping[str, type[Frame]]] = {
    ESP_WHEEL_SPEEDS: WheelSpeeds, ESP_DYNAMICS: EspDynamics, ESP_STEERING: EspSteering}
YSC_INPUT_FRAMES: Final[tuple[type[Frame], ...]] = tuple(YSC_INPUTS.values())
KPH_PER_MPS: Final = 3.6
DEG_PER_RAD: Final = 180.0 / math.pi
# BrakeTorque_* of GW_BrakeRequest carries 0..4000 Nm (DBC range).
BRAKE_TORQUE_MAX_NM: Final = 4000.0
# A controller step is never given more than this (s): after a pause (a scheduler stall,
# the first cycle) the filter must not extrapolate over a long gap.
DT_MAX_S: Final = 0.05
INACTIVE_BRAKE_REQUEST: Final = BrakeRequest(active=False, fl_nm=0.0, fr_nm=0.0, rl_nm=0.0,
                                             rr_nm=0.0)
#: The name of the yaw controller's interventions among the core's events (beside asr, msr).
YSC_EVENT_NAME: Final = "ysc"
_WHEEL_NAMES: Final = ("FL", "FR", "RL", "RR")


def reference_speed_mps(rl_kph: float, rr_kph: float, yaw_rate_radps: float,
                        track_rear_m: float) -> float:
    """Speed of the centre of gravity (m/s) from the non-driven (rear) wheel speeds (km/h).

    The faster rear wheel: the yaw controller brakes one wheel, a rear one when the
    vehicle under-rotates, and a braked wheel runs slower than the road. The faster one
    is the outer wheel, ``|r| * track / 2`` faster than the axle's centre.
    """
    outer_mps = max(rl_kph, rr_kph) / KPH_PER_MPS
    return max(outer_mps - abs(yaw_rate_radps) * 0.5 * track_rear_m, 0.0)


@dataclass(frozen=True, slots=True)
class YscStep:
    """One cycle of the generic YSC: what goes to the ESP and to the core."""

    brake_request: BrakeRequest
    torque_ceiling_nm: float | None  # motor-shaft ceiling for the core; None: no reduction
    output: YscOutput | None  # the controller's step; None while an input is lost
    inputs_valid: bool
    # An intervention that started or ended this cycle (INTERVENTION_STARTED/ENDED, "ysc").
    events: tuple[CoreEvent, ...] = ()


@dataclass(slots=True)
class _Episode:
    """One intervention while it lasts: when it began and its largest values."""

    start_s: float
    peak_moment_nm: float = 0.0  # largest |M| (Nm)
    peak_brake_nm: float = 0.0  # largest brake torque requested at one wheel (Nm)
    wheels: set[str] | None = None
    cases: set[int] | None = None

    def record(self, out: YscOutput) -> None:
        """Fold one active step into the episode's peaks."""
        self.peak_moment_nm = max(self.peak_moment_nm, abs(out.yaw_moment_nm))
        if self.wheels is None or self.cases is None:
            self.wheels, self.cases = set(), set()
        for name, torque in zip(_WHEEL_NAMES, out.brake_torque_nm, strict=True):
            if torque > 0.0:
                self.wheels.add(name)
                self.peak_brake_nm = max(self.peak_brake_nm, torque)
        if out.case is not None:
            self.cases.add(out.case)

    def summary(self) -> str:
        """Describe the episode in words, for the end event."""
        wheels = ", ".join(w for w in _WHEEL_NAMES if w in (self.wheels or ())) or "none"
        cases = ", ".join(str(c) for c in sorted(self.cases or ())) or "none"
        return (f"braked {wheels}; peak brake torque {self.peak_brake_nm:.0f} Nm; "
                f"Table 2 cases {cases}")


class GenericYsc:
    """Supervised sensor inputs and the controller, for :class:`~gateway.node.GatewayNode`.

    ``cycle_times_s`` maps the sensor messages to their DBC cycle times (s).
    """

    def __init__(self, cfg: GatewayConfig, gains: GainTable,
                 cycle_times_s: Mapping[str, float]) -> None:
        sup = cfg.supervision
        self.channels: dict[str, Channel] = {}
        for name in YSC_INPUTS:
            cycle_s = cycle_times_s[name]
            # The ESP sends these in the same task as ASR: the same timeout rule.
            timeout_s = (sup.esp_timeout_cycles + FRESHNESS_JITTER_CYCLES) * cycle_s
            self.channels[name] = Channel(name, timeout_s, sup.error_bound,
                                          sup.recovery_good_frames, cycle_s=cycle_s)
        self.controller = YawStabilityController(cfg.ysc, gains)
        self._track_rear_m = cfg.ysc.vehicle.track_rear_m
        self._last_t_s: float | None = None
        self._episode: _Episode | None = None
        self.last: YscStep | None = None

    @property
    def inputs_valid(self) -> bool:
        """Every sensor stream is present and usable."""
        return not any(ch.lost for ch in self.channels.values())

    def record(self, result: DecodeResult, t_s: float) -> bool:
        """Account one receive result at ``t_s`` (s); False when it is not a YSC input."""
        channel = self.channels.get(result.message_name or "")
        if channel is None:
            return False
        if isinstance(result, DecodeError):
            channel.reject(implausible=result.kind in IMPLAUSIBLE_KINDS, why=result.describe())
            return True
        frame = result.frame
        if type(frame) is not YSC_INPUTS[channel.name]:
            channel.reject(implausible=False,
                           why=f"{channel.name}: got a {type(frame).__name__} frame")
            return True
        stamp = result.timestamp_s
        channel.accept(frame, t_s, stamp if 0.0 < stamp < math.inf else None)
        return True

    def step(self, t_s: float, driver_torque_nm: float | None) -> YscStep:
        """Run one cycle at ``t_s`` (s); ``driver_torque_nm``: the demand in effect (Nm)."""
        for channel in self.channels.values():
            channel.check_fresh(t_s)
        last_t = self._last_t_s
        self._last_t_s = t_s
        wheels = self.channels[ESP_WHEEL_SPEEDS].frame
        dynamics = self.channels[ESP_DYNAMICS].frame
        steering = self.channels[ESP_STEERING].frame
        if (not self.inputs_valid or last_t is None or not isinstance(wheels, WheelSpeeds)
                or not isinstance(dynamics, EspDynamics)
                or not isinstance(steering, EspSteering)):
            self.controller.reset()
            events = self._end(t_s, "inputs lost")
            self.last = YscStep(INACTIVE_BRAKE_REQUEST, None, None, inputs_valid=False,
                                events=events)
            return self.last
        dt_s = min(max(t_s - last_t, 0.0), DT_MAX_S)
        yaw_rate = dynamics.yaw_rate_dps / DEG_PER_RAD
        measurements = YscMeasurements(
            speed_mps=reference_speed_mps(wheels.rl_kph, wheels.rr_kph, yaw_rate,
                                          self._track_rear_m),
            yaw_rate_radps=yaw_rate,
            lat_accel_mps2=dynamics.lat_accel_mps2,
            long_accel_mps2=dynamics.long_accel_mps2,
            steering_wheel_angle_deg=steering.steering_wheel_angle_deg,
        )
        out = self.controller.step(dt_s, measurements, driver_torque_nm)
        fl, fr, rl, rr = (min(max(t, 0.0), BRAKE_TORQUE_MAX_NM) for t in out.brake_torque_nm)
        request = (BrakeRequest(active=True, fl_nm=fl, fr_nm=fr, rl_nm=rl, rr_nm=rr)
                   if out.active and (fl or fr or rl or rr) else INACTIVE_BRAKE_REQUEST)
        self.last = YscStep(request, out.torque_limit_nm if out.active else None, out,
                            inputs_valid=True, events=self._track(t_s, out))
        return self.last

    def _track(self, t_s: float, out: YscOutput) -> tuple[CoreEvent, ...]:
        """Start, extend or end the intervention episode at ``t_s`` (s)."""
        if not out.active:
            return self._end(t_s, "")
        started: tuple[CoreEvent, ...] = ()
        if self._episode is None:
            self._episode = _Episode(t_s)
            started = (CoreEvent(EventKind.INTERVENTION_STARTED, t_s, YSC_EVENT_NAME, detail=(
                f"r_nom {out.r_nom_radps:.3f} rad/s, beta estimate "
                f"{out.beta_est_rad:.3f} rad, M {out.yaw_moment_nm:.0f} Nm")),)
        self._episode.record(out)
        return started

    def _end(self, t_s: float, why: str) -> tuple[CoreEvent, ...]:
        episode = self._episode
        if episode is None:
            return ()
        self._episode = None
        detail = episode.summary() + (f"; ended: {why}" if why else "")
        return (CoreEvent(EventKind.INTERVENTION_ENDED, t_s, YSC_EVENT_NAME,
                          peak_nm=episode.peak_moment_nm,
                          duration_s=round(t_s - episode.start_s, 9),  # no float rest
                          detail=detail),)
