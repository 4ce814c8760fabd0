"""The facade the service, the log replay and the simulation call: :class:`GatewayCore`.

Two entry points run the same control cycle (supervision, fault reactions,
adaptation, torque monitor, intervention state, feedback):

- :meth:`GatewayCore.on_frame` for each received frame (event path): it records the
  frame and, for ASR, VCU_Demand and INV_Status frames that decoded, returns a fresh
  output at once; other frames and rejected ones are recorded and return None;
- :meth:`GatewayCore.tick` every cycle (10 ms): timeouts, ramps, lag filter, monitor.

:meth:`GatewayCore.shutdown` is the graceful stop. Everything is deterministic in the
sequence of ``(result, now_s)`` calls, so a log replay reproduces the service bit for bit.

Inverter limits: MotoringTorqueLimit / RegenTorqueLimit follow the physical power flow:
motoring is torque with the rotation (at standstill: in the selected direction), regen
against it. They are the envelope while the drive is available; while the command ramps
to zero they follow the command down in its direction (0 in the other), so a compliant
inverter that clips to them never cuts the ramp into a step.

Signs: the inverter command and ``driver_demand_nm`` are physical (positive = forward
rotation torque). Inside, torques are oriented to the driver's selected direction
(reverse flips the sign), and the ESP sees oriented values: like the engine of the
predecessor, whose torque stays positive in reverse gear.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import NamedTuple

from gateway.config import GatewayConfig
from gateway.core import fault_table, intervention
from gateway.core.adaptation import (
    INF,
    INITIAL_STATE,
    AdaptationInputs,
    AdaptationParams,
    AdaptationStep,
    adapt,
    ramp_toward_zero,
    reorient,
)
from gateway.core.clock import ClockAnomaly, CoreClock
from gateway.core.events import CoreEvent, EventKind
from gateway.core.fault_table import FAULT_BIT, FaultId
from gateway.core.monitor import TorqueMonitor
from gateway.core.speed_torque_map import Envelope, SpeedTorqueMap
from gateway.core.supervision import (
    ASR,
    DEFAULT_CYCLE_TIME_S,
    INV_STATUS,
    SUPERVISED,
    VCU_DEMAND,
    Supervision,
)
from gateway.physics.motor_equations import DqMotor, FieldWeakening, current_limit_torque_nm
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    GatewayFaults,
    GatewayState,
    InterventionState,
    InverterCommand,
    InverterElectrical,
    InverterMode,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
)
from gateway.wire.percent import (
    REFERENCE_FLOOR_NM,
    nm_to_report_pct,
    pct_to_nm,
    quantise_reference_nm,
)

# One bit of TorqueCommand: a command this small counts as zero for standby and stop.
ZERO_TORQUE_NM: float = 0.25
# DBC ranges of GW_InverterCommand: the codec refuses values outside them.
TORQUE_COMMAND_MAX_NM: float = 500.0
IQ_COMMAND_MAX_A: float = 500.0
ID_COMMAND_MIN_A: float = -500.0  # IdCommand is field weakening only: -500..0 A
TORQUE_LIMIT_MAX_NM: float = 500.0
# Before the first INV_Electrical frame: not derated (the inverter enforces its own limits).
DERATE_UNKNOWN_PCT: float = 100.0
# Frames that change what the gateway commands; the others only update the records.
EVENT_PATH_MESSAGES: frozenset[str] = frozenset({ASR, VCU_DEMAND, INV_STATUS})

_B = FAULT_BIT
# Looked up once: enum member and dict access cost more than the arithmetic per cycle.
_BIT_ESP_LOST = _B[FaultId.ESP_REQUEST_LOST]
_BIT_ESP_INVALID = _B[FaultId.ESP_REQUEST_INVALID]
_BIT_VCU_LOST = _B[FaultId.VCU_LOST]
_BIT_VCU_INVALID = _B[FaultId.VCU_INVALID]
_BIT_INV_LOST = _B[FaultId.INVERTER_LOST]
_BIT_INV_REPORTED = _B[FaultId.INVERTER_REPORTED]
_BIT_INV_INVALID = _B[FaultId.INVERTER_INVALID]
_BIT_ELEC_LOST = _B[FaultId.INVERTER_ELECTRICAL_LOST]
_BIT_MONITOR = _B[FaultId.MONITOR_TRIP]
_BIT_VOLTAGE = _B[FaultId.VOLTAGE_LIMITED]
_REVERSE = DriveDirection.REVERSE
_TORQUE_MODE = InverterMode.TORQUE
_STANDBY_MODE = InverterMode.STANDBY
_INIT = GatewayState.INIT
_MISS_NM = intervention.LIMITED_MISS_NM
_WITHIN_NM = intervention.LIMITED_MISS_NM / 2
_LASTING = tuple((row.fault, _B[row.fault]) for row in fault_table.FAULT_TABLE
                 if not row.per_frame)
_FAULT_FIELDS = tuple(f for f in GatewayFaults.__dataclass_fields__)
_aggregate_mask = fault_table.aggregate_mask
_copysign = math.copysign
_advance_machine = intervention.advance


class CoreDiagnostics(NamedTuple):
    """Values behind the frames, for logs, telemetry and tests.

    ``reference_torque_nm``: the advertised reference; ``request_reference_nm``: the one
    the ESP's request was converted with (the last sent); ``driver_demand_nm``: the demand in
    effect (physical, after a VCU-loss ramp); ``asr_limit_nm``: the ASR ceiling in force
    (oriented, inf when none); ``msr_floor_nm``: the MSR floor in force (oriented, -inf
    when none); ``permissible_nm`` / ``lowest_permissible_nm``: the monitor's upper and
    lower bound (oriented, without tolerance);
    ``voltage_required_v``/``voltage_available_v``: the dq voltage amplitude (12) the
    command needs with its field-weakening i_d, and u V_dc (NaN while the DC voltage is
    unknown); ``rx_error_count``: rejected frames since start (saturating);
    ``time_s``: the core's internal time.
    """

    reference_torque_nm: float
    request_reference_nm: float
    driver_demand_nm: float
    asr_limit_nm: float
    msr_floor_nm: float
    permissible_nm: float
    lowest_permissible_nm: float
    voltage_required_v: float
    voltage_available_v: float
    rx_error_count: int
    time_s: float


@dataclass(frozen=True, slots=True)
class CoreOutput:
    """Everything one cycle produces: the frames to send, the state, events, diagnostics."""

    inverter_command: InverterCommand
    torque_feedback: TorqueFeedback
    torque_limits: TorqueLimits
    gateway_state: GatewayState
    faults: GatewayFaults
    events: tuple[CoreEvent, ...]
    safe_to_stop: bool
    diagnostics: CoreDiagnostics


# CoreOutput without its frozen __init__: that one looks up object.__setattr__ for every
# field; setting the slots through their descriptors builds the same object in half the
# time, and the core builds one per call.
_CORE_OUTPUT_FIELDS = ("inverter_command", "torque_feedback", "torque_limits", "gateway_state",
                       "faults", "events", "safe_to_stop", "diagnostics")
if tuple(f.name for f in dataclasses.fields(CoreOutput)) != _CORE_OUTPUT_FIELDS:
    msg = "_new_core_output must set every field of CoreOutput"
    raise TypeError(msg)
(_set_command, _set_feedback, _set_limits, _set_state, _set_faults, _set_events, _set_stop,
 _set_diagnostics) = (getattr(CoreOutput, name).__set__ for name in _CORE_OUTPUT_FIELDS)
_object_new = object.__new__


def _new_core_output(  # noqa: PLR0917 - CoreOutput's fields, in its order
        inverter_command: InverterCommand, torque_feedback: TorqueFeedback,
        torque_limits: TorqueLimits, gateway_state: GatewayState, faults: GatewayFaults,
        events: tuple[CoreEvent, ...], safe_to_stop: bool,
        diagnostics: CoreDiagnostics) -> CoreOutput:
    """``CoreOutput(...)`` with the same fields, built by setting its slots directly."""
    out: CoreOutput = _object_new(CoreOutput)
    _set_command(out, inverter_command)
    _set_feedback(out, torque_feedback)
    _set_limits(out, torque_limits)
    _set_state(out, gateway_state)
    _set_faults(out, faults)
    _set_events(out, events)
    _set_stop(out, safe_to_stop)
    _set_diagnostics(out, diagnostics)
    return out


def _clip(value: float, bound: float) -> float:
    """Clip to [-bound, bound] (conditional expressions: cheaper than min/max); NaN -> 0.

    A NaN must never reach the inverter as the negative bound (full regeneration): no
    valid input produces one, but if a defect did, 0 Nm is the safe value.
    """
    if value > bound:
        return bound
    if value > -bound:
        return value
    return -bound if value <= -bound else 0.0


def _cycle_times(cycle_times_s: Mapping[str, float] | None) -> dict[str, float]:
    given = dict(cycle_times_s or {})
    out = {}
    for name in SUPERVISED:
        value = given.get(name, DEFAULT_CYCLE_TIME_S)
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0.0):
            msg = f"cycle time of {name} must be a positive number of seconds, got {value!r}"
            raise ValueError(msg)
        out[name] = float(value)
    return out


class GatewayCore:
    """The pure adaptation core: feed it frames and ticks with ``now_s``, send what it returns.

    ``cycle_times_s`` maps message names to their cycle time (s), normally the DBC's;
    missing ones default to 10 ms. ``adaptation_step`` replaces the adaptation
    function (tests use it to prove the monitor catches a broken one).
    """

    __slots__ = (
        "_adapt", "_channels", "_clock", "_clock_odd", "_command", "_command_in",
        "_current_limit", "_demand", "_enabled", "_env", "_env_derate", "_env_reverse",
        "_env_speed", "_episode", "_faults_cache", "_feedback", "_feedback_in", "_feedback_key",
        "_fixed_ref", "_full_nm", "_fw", "_initialised", "_kt", "_limits", "_limits_in",
        "_limits_key", "_machine", "_map", "_mask", "_monitor", "_msr_cap", "_params",
        "_pending", "_ref", "_ref_sent", "_ref_sent_speed", "_reverse", "_shutdown", "_state",
        "_stopped", "_sup", "_vcu_fall", "_vcu_was_valid",
    )

    def __init__(self, cfg: GatewayConfig, cycle_times_s: Mapping[str, float] | None = None,
                 *, adaptation_step: AdaptationStep = adapt) -> None:
        a = cfg.adaptation
        self._fixed_ref = a.fixed_reference_torque_nm if a.reference == "fixed" else None
        self._msr_cap = a.msr_max_positive_torque_nm
        self._vcu_fall = cfg.supervision.vcu_loss_ramp_nm_per_s
        self._map = SpeedTorqueMap(cfg.speed_torque_map)
        self._params = AdaptationParams.from_config(cfg)
        self._adapt = adaptation_step
        self._current_limit = current_limit_torque_nm(cfg.motor)
        self._kt = cfg.motor.torque_constant_nm_per_a
        # The voltage ellipse (12) of the last speed and DC voltage seen; while the DC voltage
        # is unknown i_d is computed for the lowest one the map must hold at.
        self._fw = FieldWeakening(DqMotor.from_config(cfg.motor), cfg.motor.dc_voltage_min_v)
        cycle_times = _cycle_times(cycle_times_s)
        self._sup = Supervision(cfg.supervision, cycle_times)
        sup = self._sup
        self._channels = (sup.asr, sup.vcu, sup.inv, sup.elec)
        # The envelope and reference of the last speed, derating and direction seen.
        self._env_speed = math.nan
        self._env_derate = math.nan
        self._env_reverse = False
        self._env = Envelope(0.0, 0.0, 0.0)
        self._ref = REFERENCE_FLOOR_NM
        self._full_nm = pct_to_nm(100.0, self._ref)  # 100 % of the reference (no request)
        # The reference in the last GW_TorqueLimits (tick outputs) and the speed it was
        # computed at: the ESP's percentages refer to it, not to a newer one.
        self._ref_sent = quantise_reference_nm(self._fixed_ref if self._fixed_ref is not None
                                               else REFERENCE_FLOOR_NM)
        self._ref_sent_speed = 0.0
        self._monitor = TorqueMonitor(cfg, cycle_times[INV_STATUS])
        self._clock = CoreClock()
        self._state = INITIAL_STATE
        self._machine = intervention.INITIAL
        self._pending: list[CoreEvent] = []
        self._reverse = False
        self._demand = 0.0  # oriented demand in effect
        self._vcu_was_valid = False
        self._initialised = False
        self._enabled = False
        self._episode: tuple[str, float, float] | None = None  # kind, start s, peak Nm
        self._mask = 0
        self._faults_cache: dict[int, GatewayFaults] = {}
        self._shutdown = False
        self._stopped = False
        self._clock_odd = False
        self._feedback_key: tuple[object, ...] = ()
        self._feedback = TorqueFeedback(asr_ack=False, msr_ack=False,
                                        intervention_state=InterventionState.FAULT,
                                        actual_torque_pct=None, driver_demand_pct=None)
        self._limits_key: tuple[float, ...] = ()
        self._limits = TorqueLimits(0.0, 0.0, 0.0)
        # The inputs each frame was last built from: unchanged inputs, same frame.
        self._feedback_in: tuple[object, ...] = ()
        self._limits_in: tuple[float, ...] = ()
        self._command_in: tuple[object, ...] = ()
        self._command = InverterCommand(_STANDBY_MODE, enable=False, torque_command_nm=0.0,
                                        iq_command_a=0.0, id_command_a=0.0,
                                        motoring_torque_limit_nm=0.0, regen_torque_limit_nm=0.0)

    # ----------------------------------------------------------------- entry points

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        """Record one receive result; a fresh output for ASR, VCU_Demand and INV_Status frames."""
        self._advance(now_s)
        self._sup.record(result, self._clock.t_s)
        if isinstance(result, Decoded) and result.message_name in EVENT_PATH_MESSAGES:
            return self._cycle(now_s, cyclic=False)
        return None

    def tick(self, now_s: float) -> CoreOutput:
        """Cyclic step (every 10 ms): timeouts, ramps, lag filter, monitor, feedback."""
        self._advance(now_s)
        return self._cycle(now_s, cyclic=True)

    def shutdown(self, now_s: float) -> CoreOutput:
        """Graceful stop: ramp the command to 0, tell the ESP intervention is unavailable.

        Call repeatedly (every cycle) until ``safe_to_stop``; from the first call on,
        :meth:`tick` and :meth:`on_frame` continue the shutdown too.
        """
        if not self._shutdown:
            self._shutdown = True
            self._pending.append(CoreEvent(EventKind.SHUTDOWN_STARTED, now_s, "shutdown"))
        self._advance(now_s)
        return self._cycle(now_s, cyclic=True)

    # ----------------------------------------------------------------- the cycle

    def _advance(self, now_s: float) -> None:
        anomaly = self._clock.advance(now_s)
        if anomaly is ClockAnomaly.NONE:
            self._clock_odd = False
            return
        if not self._clock_odd:  # one event per episode, not one per call
            kind = (EventKind.CLOCK_BACKWARDS if anomaly is ClockAnomaly.BACKWARDS
                    else EventKind.CLOCK_INVALID)
            self._pending.append(CoreEvent(kind, now_s, str(FaultId.CLOCK_BACKWARDS),
                                           detail=f"now_s = {now_s!r}"))
        self._clock_odd = True

    def _cycle(self, now_s: float, *, cyclic: bool) -> CoreOutput:  # noqa: PLR0912, PLR0915 - one pass, in order
        sup = self._sup
        clock = self._clock
        t = clock.t_s
        dt, dt_ctrl = clock.cycle()
        asr_ch, vcu_ch, inv_ch, elec_ch = self._channels
        # Freshness of every channel (Supervision.check_fresh, without a call per channel).
        if not asr_ch.lost and t - asr_ch.last_good_s > asr_ch.timeout_s:
            asr_ch.check_fresh(t)
        if not vcu_ch.lost and t - vcu_ch.last_good_s > vcu_ch.timeout_s:
            vcu_ch.check_fresh(t)
        if not inv_ch.lost and t - inv_ch.last_good_s > inv_ch.timeout_s:
            inv_ch.check_fresh(t)
        if not elec_ch.lost and t - elec_ch.last_good_s > elec_ch.timeout_s:
            elec_ch.check_fresh(t)
        initialised = self._initialised
        if not initialised and vcu_ch.ever_valid and inv_ch.ever_valid:
            self._initialised = initialised = True

        # Faults known before the command is computed decide the reactions.
        mask = self._supervision_mask()
        monitor = self._monitor
        if monitor.tripped:
            mask |= _BIT_MONITOR
        reaction = _aggregate_mask(mask)

        # Inputs, oriented to the selected drive direction.
        vcu = vcu_ch.frame if isinstance(vcu_ch.frame, VcuDemand) else None
        vcu_valid = not vcu_ch.lost
        reverse = self._reverse
        if vcu_valid and vcu is not None:
            now_reverse = vcu.drive_direction == _REVERSE
            if now_reverse != reverse:
                self._reverse = reverse = now_reverse
                self._state = reorient(self._state)
                self._demand = -self._demand
        sign = -1.0 if reverse else 1.0
        status = inv_ch.frame
        if isinstance(status, InverterStatus):
            speed = status.motor_speed_rpm
            actual = status.actual_torque_nm
        else:
            speed = actual = 0.0
        elec = elec_ch.frame
        dc_v: float | None
        if isinstance(elec, InverterElectrical):
            derate = elec.torque_available_pct
            dc_v = None if elec_ch.lost else elec.dc_voltage_v
        else:
            derate = DERATE_UNKNOWN_PCT
            dc_v = None

        if reaction.demand_to_zero or vcu is None:
            self._demand = demand = ramp_toward_zero(self._demand, self._vcu_fall, dt_ctrl)
        else:
            self._demand = demand = sign * vcu.driver_torque_demand_nm
        restart = vcu_valid and not self._vcu_was_valid
        self._vcu_was_valid = vcu_valid

        # The envelope and the reference depend on speed, derating and direction only:
        # the event path runs this several times per 10 ms for the same INV_Status.
        if (speed != self._env_speed or derate != self._env_derate
                or reverse is not self._env_reverse):
            env = self._map.envelope(speed, derate, self._current_limit, reverse=reverse)
            ref = quantise_reference_nm(self._fixed_ref if self._fixed_ref is not None
                                        else env.table_motoring_nm)
            self._env_speed, self._env_derate, self._env_reverse = speed, derate, reverse
            self._env, self._ref, self._full_nm = env, ref, pct_to_nm(100.0, ref)
        else:
            env, ref = self._env, self._ref
        drive_nm, brake_nm = env.drive_nm, env.brake_nm
        shutdown = self._shutdown
        to_zero = reaction.drive_to_zero or shutdown or not initialised
        req = asr_ch.frame
        # The ESP computed its percentages from the reference it last received: convert
        # with that one. A newer one (available reference, the speed moved since) would
        # turn the same percentage into another torque than the ESP asked for.
        req_ref = self._ref_sent
        # A request is applied whenever it is fresh and the drive is on, even after a monitor
        # trip (a reduction is always safe, the monitor bounds an MSR increase); it is only
        # acknowledged while intervention is possible.
        request = (req if reaction.honour_esp and not to_zero and isinstance(req, AsrRequest)
                   else None)
        if request is not None:
            asr_on, msr_on = request.asr_request, request.msr_request
            fast_nm = pct_to_nm(request.torque_reduction_fast_pct, req_ref)
            slow_nm = pct_to_nm(request.torque_reduct_slow_pct, req_ref)
            msr_nm = pct_to_nm(request.msr_torque_pct, req_ref)
        else:
            asr_on = msr_on = False
            fast_nm = slow_nm = msr_nm = self._full_nm
        msr_nm = msr_nm if msr_nm < self._msr_cap else self._msr_cap
        state = self._adapt(self._params, AdaptationInputs(
            asr_on, fast_nm, slow_nm, msr_on, msr_nm, demand, drive_nm, brake_nm, to_zero,
            restart, dt_ctrl), self._state)
        self._state = state
        command_nm = state.command_nm

        if not to_zero:
            self._enabled = True
        elif abs(command_nm) <= ZERO_TORQUE_NM:
            self._enabled = False
        inv_lost = inv_ch.lost
        checked = monitor.step(t, dt_ctrl, vcu=vcu if vcu_valid else None, request=request,
                               speed_rpm=self._ref_sent_speed,
                               actual_nm=None if inv_lost else actual,
                               command_nm=sign * command_nm, actual_rx_s=inv_ch.last_good_s)
        enabled = self._enabled and not monitor.power_stage_off
        command = checked if enabled else 0.0
        iq = command / self._kt

        # (12) with field weakening: the smallest |i_d| inside the current circle that meets
        # the voltage ellipse (cached per speed, DC voltage and q-current; while the DC
        # voltage is unknown, at motor.dc_voltage_min_v).
        fw = self._fw
        id_a, required_v, feasible = fw.solve(iq, speed, dc_v)
        if not enabled:
            id_a = 0.0  # power stage off: no current to weaken the field with
        if dc_v is not None:
            available_v = fw.ellipse.available_v
            voltage_limited = not feasible
        else:
            available_v = math.nan
            voltage_limited = False
        if monitor.tripped:
            mask |= _BIT_MONITOR
        if voltage_limited:
            mask |= _BIT_VOLTAGE
        final = _aggregate_mask(mask)
        possible = final.intervention_possible and not shutdown and initialised

        # Acknowledges: the request was received fresh and valid *and* is executed now.
        # A lost ESP's request is not executed (its ceiling recovers), so no ack is held
        # for it: the ESP must know at once that the torque path no longer follows it.
        ceiling, floor = state.ceiling_nm, state.floor_nm
        asr_ack = possible and asr_on
        msr_ack = possible and msr_on

        actual_o = sign * actual
        command_o = sign * command
        if asr_ack and ceiling < INF:
            miss_nm = actual_o - ceiling
        elif msr_ack and floor > -INF:
            miss_nm = floor - actual_o
        else:
            miss_nm = -INF
        # LIMITED means the motor does not follow the request: decided from the torque miss
        # alone. The voltage check predicts a miss but is no miss itself (its model may be
        # conservative, the inverter has its own field weakening): it stays the
        # voltage_limited fault bit, and a voltage shortfall that costs torque shows here.
        previous = self._machine
        machine = _advance_machine(previous, dt, not possible, asr_ack, msr_ack,
                                   miss_nm > _MISS_NM, miss_nm <= _WITHIN_NM)

        events = self._pending
        if events:
            self._pending = []
        if machine is not previous:
            if machine.state is not previous.state:
                events = events or []
                events.append(CoreEvent(EventKind.INTERVENTION_STATE_CHANGED, now_s,
                                        machine.state.name,
                                        detail=f"from {previous.state.name}"))
            self._machine = machine
        episode = self._episode
        if asr_ack and episode is not None and episode[0] == "asr":
            # The common case inline (every cycle of an ASR intervention): a new peak?
            if demand - command_o > episode[2]:
                self._episode = (episode[0], episode[1], demand - command_o)
        elif asr_ack or msr_ack or episode is not None:
            events = events or []
            self._track_episode(events, now_s, t, asr_ack=asr_ack, msr_ack=msr_ack,
                                command_o=command_o)
        if monitor.newly_tripped:
            events = events or []
            events.append(CoreEvent(EventKind.MONITOR_TRIP, now_s, monitor.reason,
                                    detail=f"permissible {monitor.permissible_nm:.2f} Nm"))
        if monitor.newly_off:
            events = events or []
            events.append(CoreEvent(EventKind.MONITOR_POWER_STAGE_OFF, now_s, "actual",
                                    detail="inverter torque stays above the permissible"))
        if mask != self._mask:
            events = events or []
            self._fault_events(events, now_s, mask)
        stopped = shutdown and not enabled
        if stopped and not self._stopped:
            events = events or []
            events.append(CoreEvent(EventKind.SHUTDOWN_COMPLETE, now_s, "shutdown"))
        self._stopped = stopped

        available = enabled and not to_zero
        drive = drive_nm if available else 0.0
        brake = brake_nm if available else 0.0
        # The inverter must not exceed its limits, so a limit below the command would cut
        # the torque at once: while the command ramps to zero the limit in its direction
        # follows it down (the ramp governs), the other one is 0. The envelope still
        # caps both, so a command outside it (a defect) is cut by the inverter too.
        drive_limit, brake_limit = drive, brake
        if command_o > drive_limit:
            drive_limit = command_o if command_o < drive_nm else drive_nm
        elif -command_o > brake_limit:
            brake_limit = -command_o if -command_o < brake_nm else brake_nm
        if (speed <= 0.0) if reverse else (speed >= 0.0):  # torque with the rotation
            motoring_limit, regen_limit = drive_limit, brake_limit
        else:
            motoring_limit, regen_limit = brake_limit, drive_limit

        # Frames are immutable: an unchanged one is reused, and the percentages are only
        # converted again when their inputs changed.
        # What the gateway does not know goes out as SNA (None), never as the last value
        # seen: the actual torque while INV_Status is not valid, the driver's demand while
        # VCU_Demand is not (the demand in effect then is the gateway's own ramp).
        feedback_in = (asr_ack, msr_ack, machine.state, actual_o, demand, ref, inv_lost,
                       vcu_valid)
        if feedback_in != self._feedback_in:
            self._feedback_in = feedback_in
            feedback = (asr_ack, msr_ack, machine.state,
                        None if inv_lost else nm_to_report_pct(actual_o, ref),
                        nm_to_report_pct(demand, ref) if vcu_valid else None)
            if feedback != self._feedback_key:
                self._feedback_key = feedback
                self._feedback = TorqueFeedback(*feedback)
        limits_in = (drive, brake, ref)
        if limits_in != self._limits_in:
            self._limits_in = limits_in
            limits = (nm_to_report_pct(drive, ref), nm_to_report_pct(-brake, ref), ref)
            if limits != self._limits_key:
                self._limits_key = limits
                self._limits = TorqueLimits(*limits)
        command_in = (enabled, command, iq, id_a, motoring_limit, regen_limit)
        # 0.0 == -0.0: a zero command (-0.0 in reverse) is rebuilt unless its sign matches.
        if command_in != self._command_in or (
                command == 0.0 and _copysign(1.0, command) != _copysign(
                    1.0, self._command.torque_command_nm)):
            self._command_in = command_in
            self._command = InverterCommand(
                _TORQUE_MODE if enabled else _STANDBY_MODE, enabled,
                _clip(command, TORQUE_COMMAND_MAX_NM), _clip(iq, IQ_COMMAND_MAX_A),
                id_a if id_a > ID_COMMAND_MIN_A else ID_COMMAND_MIN_A,
                _clip(motoring_limit, TORQUE_LIMIT_MAX_NM),
                _clip(regen_limit, TORQUE_LIMIT_MAX_NM))
        faults = self._faults_cache.get(mask)
        if faults is None:
            faults = self._faults(mask, final.flags)
        if cyclic:  # this output's GW_TorqueLimits goes to the ESP
            self._ref_sent, self._ref_sent_speed = ref, speed
        return _new_core_output(
            self._command,
            self._feedback,
            self._limits,
            final.gateway_state if initialised else _INIT,
            faults,
            tuple(events) if events else (),
            stopped,
            CoreDiagnostics(ref, req_ref, sign * demand, ceiling, floor,
                            monitor.permissible_nm, monitor.lowest_nm, required_v, available_v,
                            sup.rx_error_count, t),
        )

    # ----------------------------------------------------------------- helpers

    def _supervision_mask(self) -> int:
        sup = self._sup
        asr, vcu, inv, elec = sup.asr, sup.vcu, sup.inv, sup.elec
        mask = 0
        if asr.lost:
            mask |= _BIT_ESP_LOST
        if asr.invalid_history:
            mask |= _BIT_ESP_INVALID
        if vcu.lost:
            mask |= _BIT_VCU_LOST
        if vcu.invalid_history:
            mask |= _BIT_VCU_INVALID
        if inv.lost:
            mask |= _BIT_INV_LOST
        if sup.inverter_fault_reported:
            mask |= _BIT_INV_REPORTED
        if inv.invalid_history or elec.invalid_history:
            mask |= _BIT_INV_INVALID
        if elec.lost:
            mask |= _BIT_ELEC_LOST
        return mask

    def _faults(self, mask: int, flags: frozenset[str]) -> GatewayFaults:
        faults = self._faults_cache.get(mask)
        if faults is None:
            faults = GatewayFaults(**{name: name in flags for name in _FAULT_FIELDS})
            self._faults_cache[mask] = faults
        return faults

    def _fault_events(self, events: list[CoreEvent], now_s: float, mask: int) -> None:
        old = self._mask
        for fault, bit in _LASTING:
            if mask & bit and not old & bit:
                events.append(CoreEvent(EventKind.FAULT_RAISED, now_s, str(fault),
                                        detail=self._fault_detail(fault)))
            elif old & bit and not mask & bit:
                events.append(CoreEvent(EventKind.FAULT_CLEARED, now_s, str(fault)))
        self._mask = mask

    def _fault_detail(self, fault: FaultId) -> str:
        sup = self._sup
        channel = {FaultId.ESP_REQUEST_LOST: sup.asr, FaultId.VCU_LOST: sup.vcu,
                   FaultId.INVERTER_LOST: sup.inv,
                   FaultId.INVERTER_ELECTRICAL_LOST: sup.elec}.get(fault)
        if channel is not None:
            return f"{channel.name}: {channel.reason}"
        invalid = {FaultId.ESP_REQUEST_INVALID: sup.asr, FaultId.VCU_INVALID: sup.vcu,
                   FaultId.INVERTER_INVALID: sup.inv}.get(fault)
        if invalid is not None:
            return invalid.last_reject or sup.elec.last_reject
        return ""

    def _track_episode(self, events: list[CoreEvent], now_s: float, t: float, *,
                       asr_ack: bool, msr_ack: bool, command_o: float) -> None:
        """Intervention started/ended events with the peak reduction (or increase) in Nm."""
        kind = "asr" if asr_ack else ("msr" if msr_ack else None)
        episode = self._episode
        if episode is not None and episode[0] != kind:
            events.append(CoreEvent(EventKind.INTERVENTION_ENDED, now_s, episode[0],
                                    peak_nm=episode[2], duration_s=t - episode[1]))
            episode = None
        if kind is not None:
            delta = self._demand - command_o if kind == "asr" else command_o - self._demand
            if episode is None:
                events.append(CoreEvent(EventKind.INTERVENTION_STARTED, now_s, kind))
                episode = (kind, t, max(delta, 0.0))
            elif delta > episode[2]:
                episode = (kind, episode[1], delta)
        self._episode = episode
