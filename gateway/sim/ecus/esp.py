"""The simulated production ESP/ASR ECU of the combustion-engine predecessor.

It reads its own sensors (wheel speeds, yaw rate, accelerations, steering angle,
master cylinder pressure) every 10 ms cycle. It sends ``ASR``, ``ESP_WheelSpeeds``,
``ESP_Dynamics`` and ``ESP_Steering``. It reads the gateway's ``GW_TorqueFeedback``
and ``GW_TorqueLimits`` as it read the engine ECU's frames. Its torque requests are
percentages of the reference torque the gateway advertises. The ESP owns its hydraulic
unit, so its brake pressure requests go to the brake hydraulics directly, not over CAN.

Conventions towards its counterpart, those of the production VW (PQ platform) brake
and engine ECUs whose CAN frames ``Bremse_1``, ``Motor_1`` and ``Motor_2`` the open
opendbc database ``vw_golf_mk4.dbc`` documents, and of a Bosch-style TCS controller:

* Fast and slow targets: ``TorqueReductionFast`` never exceeds ``TorqueReductSlow``
  (VW's ``ASR_Eingriffsmoment_schnell`` <= ``ASR_Eingriffsmoment_langsam``). The
  slow (air-path) target is the limit; the fast (ignition) path only cuts below it,
  also while the torque recovers, where the slow target alone leads it back.
* Available torque: no torque target above ``MaxTorqueAvailPct`` and no MSR floor
  below ``MinTorqueAvailPct`` or above ``MaxTorqueAvailPct`` (VW's engine reports
  ``Begrenzungsmoment`` and ``Minimales_Motormoment_bei_Zuendungseingriff`` in
  ``Motor_2`` so the ESP never asks for torque it cannot get). The controller
  integrals are bounded by the same range.
* ``InterventionState`` FAULT: engine intervention unavailable. The ESP stops its
  torque and MSR requests and falls back to brake-only traction control, as on VW's
  ``Fehlerstatus_Brems_Momenteneingriff`` in ``Motor_1``; it resumes when the state
  leaves FAULT (see :mod:`gateway.sim.ecus.esp_supervision`).
* An SNA actual torque, driver demand or available torque (``None``): engine
  intervention unavailable as well, a closed torque loop needs those values.
* ``InterventionState`` LIMITED, or a request not (yet) acknowledged by ``ASR_Ack``
  / ``MSR_Ack``: the motor does not follow, so the controller integrals hold instead
  of winding further (anti-windup by conditional integration, as a TCS controller
  freezes its integrator while the engine torque is saturated). A request left
  unacknowledged for 100 ms degrades the ESP (latched, a production DTC).
* MSR: the floor may be negative, a partial regeneration limit (the ESP lets the
  motor regenerate as much as the tyres carry); 0 % is no regeneration. While MSR is
  not requested ``MSR_Torque`` reads 0 %.

Pure code: no clock, no I/O; time comes in as ``now_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gateway.sim.ecus.esp_brake_request import BrakeGains, BrakeRequestExecutor
from gateway.sim.ecus.esp_supervision import (
    DegradedReason,
    GatewaySupervision,
    SupervisionTuning,
)
from gateway.sim.ecus.sensors import EspSensors
from gateway.sim.ecus.traction import TractionController, TractionDemand, TractionTuning
from gateway.sim.ecus.wheels import KPH_PER_MPS, Quad
from gateway.sim.ecus.yaw_hook import (
    NoYawControl,
    YawController,
    YawInputs,
    YawIntervention,
)
from gateway.sim.params import VehicleParams, default_vehicle_params
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    BrakeRequest,
    EspDynamics,
    EspSteering,
    Frame,
    InterventionState,
    TorqueFeedback,
    TorqueLimits,
    WheelSpeeds,
)

ESP_CYCLE_S = 0.01  # DBC GenMsgCycleTime of every ESP frame
NO_REDUCTION_PCT = 100.0  # torque target sent while ASR is not requesting: no limit
PCT = 100.0
RAD_TO_DEG = 57.29577951308232
# ESP_Dynamics.BrakeActive: pressure above this counts as braking (sensor offset band).
BRAKE_ACTIVE_BAR = 1.0

# DBC ranges of the signals the ESP sends; values are clipped into them, as the ECU's
# signal conditioning does (the codec refuses anything outside).
_WHEEL_KPH_MAX = 400.0
_YAW_DPS_MAX = 300.0
_ACCEL_MAX = 25.0
_PRESSURE_BAR_MAX = 400.0
_SWA_DEG_MAX = 1000.0
_SWA_SPEED_DPS_MAX = 2000.0


def _clip(value: float, limit: float) -> float:
    return min(max(value, -limit), limit)


def _nm(pct: float | None, ref_nm: float, unknown_nm: float) -> float:
    """Torque (Nm) of a percentage of ``ref_nm``; ``unknown_nm`` for an SNA value (None)."""
    return unknown_nm if pct is None else pct / PCT * ref_nm


@dataclass(frozen=True, slots=True)
class EspTuning:
    """Calibration of the whole ECU."""

    traction: TractionTuning = field(default_factory=TractionTuning)
    supervision: SupervisionTuning = field(default_factory=SupervisionTuning)
    # Brake system coding for GW_BrakeRequest (torques to pressures): the project's van.
    brakes: BrakeGains = field(
        default_factory=lambda: BrakeGains.for_vehicle(default_vehicle_params()))

    @classmethod
    def for_vehicle(cls, params: VehicleParams) -> EspTuning:
        """Default calibration with the driveline and brake constants of ``params``."""
        return cls(traction=TractionTuning.for_vehicle(params),
                   brakes=BrakeGains.for_vehicle(params))


@dataclass(frozen=True, slots=True)
class EspStatus:
    """Internal state of one cycle, for traces and tests (not on the bus)."""

    asr_request: bool
    msr_request: bool
    torque_reduction_fast_pct: float
    torque_reduct_slow_pct: float
    msr_torque_pct: float
    brake_intervention: bool
    engine_intervention: bool  # False: the ESP's degraded state
    degraded_reason: DegradedReason
    reference_torque_nm: float | None
    traction: TractionDemand
    yaw: YawIntervention


@dataclass(frozen=True, slots=True)
class EspOutput:
    """What one ESP cycle produces."""

    frames: tuple[Frame, ...]  # ASR, ESP_WheelSpeeds, ESP_Dynamics, ESP_Steering
    brake_pressure_bar: Quad  # request to the hydraulic unit, per wheel (bar)
    status: EspStatus


class EspEcu:
    """The ESP/ASR ECU; call :meth:`receive` for each frame and :meth:`cycle` every 10 ms."""

    def __init__(self, tuning: EspTuning | None = None,
                 yaw_controller: YawController | None = None) -> None:
        self.tuning = tuning or EspTuning()
        self.yaw_controller: YawController = yaw_controller or NoYawControl()
        self._traction = TractionController(self.tuning.traction)
        self._supervision = GatewaySupervision(self.tuning.supervision)
        self.brake_requests = BrakeRequestExecutor(self.tuning.brakes)
        self._sent_asr = False
        self._sent_msr = False
        self.rx_errors = 0  # rejected gateway frames (CRC, counter, SNA, range ...)
        self._degraded = False

    @property
    def degraded(self) -> bool:
        """True while the ESP has no engine intervention (last cycle's verdict)."""
        return self._degraded

    @property
    def last_feedback(self) -> TorqueFeedback | None:
        """The latest valid ``GW_TorqueFeedback`` (None before the first)."""
        return self._supervision.feedback

    def receive(self, result: DecodeResult, now_s: float) -> None:
        """Take one decoded (or rejected) frame addressed to the ESP, received at ``now_s``."""
        if not isinstance(result, Decoded):
            if result.message_name in ("GW_TorqueFeedback", "GW_TorqueLimits",
                                       "GW_BrakeRequest"):
                self.rx_errors += 1
            return
        frame = result.frame
        if isinstance(frame, BrakeRequest):
            self.brake_requests.on_request(frame, now_s)
        elif isinstance(frame, TorqueFeedback):
            self._supervision.on_feedback(frame)
        elif isinstance(frame, TorqueLimits):
            self._supervision.on_limits(frame)

    def cycle(self, now_s: float, sensors: EspSensors) -> EspOutput:
        """Run one 10 ms cycle at ``now_s`` (s) with this cycle's sensor sample."""
        sup = self._supervision.cycle(self._sent_asr, self._sent_msr)
        ref_nm = sup.limits.reference_torque_nm if sup.limits is not None else None
        reason = sup.reason
        if reason is DegradedReason.NONE and (ref_nm is None or ref_nm <= 0.0):
            reason = DegradedReason.NO_REFERENCE
        engine_ok = reason is DegradedReason.NONE
        driver_nm = actual_nm = 0.0
        low_nm, high_nm = -math.inf, math.inf
        follows = True
        fb, limits = sup.feedback, sup.limits
        if ref_nm is not None and fb is not None:
            # SNA values leave the ESP degraded (engine_ok False); these stand-ins only
            # feed the brake paths and the trace meanwhile.
            driver_nm = _nm(fb.driver_demand_pct, ref_nm, 0.0)
            actual_nm = _nm(fb.actual_torque_pct, ref_nm, driver_nm)
            follows = (fb.intervention_state is not InterventionState.LIMITED
                       and (fb.asr_ack or not self._sent_asr)
                       and (fb.msr_ack or not self._sent_msr))
        if ref_nm is not None and limits is not None:
            low_nm = _nm(limits.min_torque_avail_pct, ref_nm, -math.inf)
            high_nm = _nm(limits.max_torque_avail_pct, ref_nm, math.inf)
        wheels = sensors.wheel_speed_kph
        demand = self._traction.step(ESP_CYCLE_S, wheels, driver_nm, actual_nm, engine_ok,
                                     min_torque_nm=low_nm, max_torque_nm=high_nm,
                                     engine_follows=follows)

        v_ref_mps = 0.5 * (wheels.rl + wheels.rr) / KPH_PER_MPS
        yaw = self.yaw_controller.step(now_s, ESP_CYCLE_S, YawInputs(
            sensors=sensors,
            vehicle_speed_mps=v_ref_mps,
            reference_torque_nm=ref_nm,
            driver_torque_nm=driver_nm if sup.feedback is not None else None,
        ))

        # Per wheel the highest of traction control, the ESP's own yaw control and the
        # gateway's GW_BrakeRequest (generic YSC) wins.
        external = self.brake_requests.pressures_bar(now_s)
        brake = Quad(*(max(a, b, c, 0.0) for a, b, c in zip(demand.brake_bar, yaw.brake_bar,
                                                             external, strict=True)))
        asr = engine_ok and (demand.asr_active or yaw.torque_limit_nm is not None)
        msr = engine_ok and demand.msr_active and not asr
        fast_pct = slow_pct = NO_REDUCTION_PCT
        msr_pct = 0.0
        if asr and ref_nm is not None:
            fast_nm, slow_nm = demand.fast_nm, demand.slow_nm
            if not demand.asr_active:  # yaw control alone: start from the driver's torque
                fast_nm = slow_nm = max(driver_nm, 0.0)
            if yaw.torque_limit_nm is not None:
                fast_nm = min(fast_nm, yaw.torque_limit_nm)
                slow_nm = min(slow_nm, yaw.torque_limit_nm)
            top_pct = min(max(high_nm / ref_nm * PCT, 0.0), PCT)  # MaxTorqueAvailPct
            slow_pct = min(max(slow_nm / ref_nm * PCT, 0.0), top_pct)
            fast_pct = min(max(fast_nm / ref_nm * PCT, 0.0), slow_pct)  # fast <= slow
        if msr and ref_nm is not None:
            # Within both the signal's range and the torque the gateway has available.
            lowest = max(low_nm / ref_nm * PCT, -PCT)
            highest = max(min(high_nm / ref_nm * PCT, PCT), lowest)
            msr_pct = min(max(demand.msr_nm / ref_nm * PCT, lowest), highest)
        braking = any(p > 0.0 for p in brake)
        self._sent_asr, self._sent_msr = asr, msr
        self._degraded = not engine_ok

        frames: tuple[Frame, ...] = (
            AsrRequest(
                asr_request=asr,
                msr_request=msr,
                esp_intervention_active=braking,
                torque_reduction_fast_pct=fast_pct,
                torque_reduct_slow_pct=slow_pct,
                msr_torque_pct=msr_pct,
            ),
            WheelSpeeds(*(min(max(w, 0.0), _WHEEL_KPH_MAX) for w in wheels)),
            EspDynamics(
                brake_active=braking or sensors.master_cylinder_bar > BRAKE_ACTIVE_BAR,
                yaw_rate_dps=_clip(sensors.yaw_rate_radps * RAD_TO_DEG, _YAW_DPS_MAX),
                lat_accel_mps2=_clip(sensors.lat_accel_mps2, _ACCEL_MAX),
                long_accel_mps2=_clip(sensors.long_accel_mps2, _ACCEL_MAX),
                brake_pressure_bar=min(max(sensors.master_cylinder_bar, 0.0),
                                       _PRESSURE_BAR_MAX),
            ),
            EspSteering(
                steering_wheel_angle_deg=_clip(sensors.steering_wheel_angle_deg, _SWA_DEG_MAX),
                steering_wheel_speed_dps=_clip(sensors.steering_wheel_speed_dps,
                                               _SWA_SPEED_DPS_MAX),
            ),
        )
        status = EspStatus(
            asr_request=asr,
            msr_request=msr,
            torque_reduction_fast_pct=fast_pct,
            torque_reduct_slow_pct=slow_pct,
            msr_torque_pct=msr_pct,
            brake_intervention=braking,
            engine_intervention=engine_ok,
            degraded_reason=reason,
            reference_torque_nm=ref_nm,
            traction=demand,
            yaw=yaw,
        )
        return EspOutput(frames=frames, brake_pressure_bar=brake, status=status)

    def reset(self) -> None:
        """Start the next drive cycle (ignition): clear latched faults and controller state."""
        self._supervision.reset()
        self.brake_requests.reset()
        self._traction = TractionController(self.tuning.traction)
        self._sent_asr = self._sent_msr = False
        self._degraded = False
