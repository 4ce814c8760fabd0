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
from collections.abc import Callable, Mapping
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
from gateway.core.fault_table import FAULT_BIT, FaultId, Reaction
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
_CLOCK_OK = ClockAnomaly.NONE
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


# CoreOutput and InverterCommand without their frozen __init__: that one looks up
# object.__setattr__ for every field; setting the slots through their descriptors builds
# the same object in half the time. The core builds a CoreOutput per call, and a new
# InverterCommand whenever the command moves (every cycle of an intervention).
_CORE_OUTPUT_FIELDS = ("inverter_command", "torque_feedback", "torque_limits", "gateway_state",
                       "faults", "events", "safe_to_stop", "diagnostics")
_INVERTER_COMMAND_FIELDS = ("mode", "enable", "torque_command_nm", "iq_command_a",
                            "id_command_a", "motoring_torque_limit_nm", "regen_torque_limit_nm")
_SlotSetter = Callable[[object, object], None]


def _slot_setters(cls: type, names: tuple[str, ...]) -> tuple[_SlotSetter, ...]:
    """Return the slot setters of a dataclass whose fields are ``names``, in order.

    TypeError for any other class, and for one with a ``__post_init__`` (it would not run).
    """
    if (tuple(f.name for f in dataclasses.fields(cls)) != names
            or hasattr(cls, "__post_init__")):
        msg = f"the fast constructor of {cls.__name__} must set exactly its fields {names}"
        raise TypeError(msg)
    return tuple(getattr(cls, name).__set__ for name in names)


(_set_command, _set_feedback, _set_limits, _set_state, _set_faults, _set_events, _set_stop,
 _set_diagnostics) = _slot_setters(CoreOutput, _CORE_OUTPUT_FIELDS)
(_set_mode, _set_enable, _set_torque_nm, _set_iq_a, _set_id_a, _set_motoring_nm,
 _set_regen_nm) = _slot_setters(InverterCommand, _INVERTER_COMMAND_FIELDS)
_object_new = object.__new__
# A NamedTuple's generated __new__ is one more Python call per tuple; tuple.__new__ with
# every field, in order, builds the same tuple, and the core builds two per call. Only for
# NamedTuples without defaults, so that a field added later cannot be left out unnoticed.
_tuple_new = tuple.__new__
_TUPLE_FIELDS = 11  # of CoreDiagnostics and of AdaptationInputs, as the stages pass them
if (len(CoreDiagnostics._fields) != _TUPLE_FIELDS or CoreDiagnostics._field_defaults
        or len(AdaptationInputs._fields) != _TUPLE_FIELDS or AdaptationInputs._field_defaults):
    msg = f"the stages build CoreDiagnostics and AdaptationInputs from {_TUPLE_FIELDS} fields"
    raise TypeError(msg)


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


def _new_inverter_command(  # noqa: PLR0917 - InverterCommand's fields, in its order
        mode: InverterMode, enable: bool, torque_command_nm: float, iq_command_a: float,
        id_command_a: float, motoring_torque_limit_nm: float,
        regen_torque_limit_nm: float) -> InverterCommand:
    """``InverterCommand(...)`` with the same fields, built by setting its slots directly."""
    command: InverterCommand = _object_new(InverterCommand)
    _set_mode(command, mode)
    _set_enable(command, enable)
    _set_torque_nm(command, torque_command_nm)
    _set_iq_a(command, iq_command_a)
    _set_id_a(command, id_command_a)
    _set_motoring_nm(command, motoring_torque_limit_nm)
    _set_regen_nm(command, regen_torque_limit_nm)
    return command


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
        "_pending", "_ref", "_ref_sent", "_ref_sent_speed", "_request_in", "_request_nm",
        "_request_ref", "_reverse", "_shutdown", "_state", "_stopped", "_sup", "_vcu_fall",
        "_vcu_was_valid", "_yaw_ceiling",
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
        # The last request converted to Nm (fast, slow, MSR), and the frame and reference
        # it was converted from.
        self._request_in: AsrRequest | None = None
        self._request_ref = math.nan
        self._request_nm = (0.0, 0.0, 0.0)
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
        # The generic yaw controller's motor torque ceiling (Nm, forward drive), None: none.
        self._yaw_ceiling: float | None = None

    # ----------------------------------------------------------------- entry points

    def set_yaw_ceiling(self, ceiling_nm: float | None) -> None:
        """Set the generic yaw controller's torque ceiling (Nm, >= 0; None: none).

        It acts like an ASR fast-path target from the next cycle on: the command stays at
        or below it while it is below the driver's demand, and rises at the recovery rate
        once it is lifted. Only in forward drive (yaw control is for driving forward) and
        never below 0 Nm (a torque reduction, not a braking request). The ESP's own
        request and its acknowledge are unaffected; a lower ESP target still wins.
        """
        self._yaw_ceiling = None if ceiling_nm is None else max(ceiling_nm, 0.0)

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        """Record one receive result; a fresh output for ASR, VCU_Demand and INV_Status frames."""
        clock = self._clock
        anomaly = clock.advance(now_s)
        if anomaly is not _CLOCK_OK or self._clock_odd:
            self._clock_anomaly(anomaly, now_s)
        self._sup.record(result, clock.t_s)
        if isinstance(result, Decoded) and result.message_name in EVENT_PATH_MESSAGES:
            return self._cycle(now_s, cyclic=False)
        return None

    def tick(self, now_s: float) -> CoreOutput:
        """Cyclic step (every 10 ms): timeouts, ramps, lag filter, monitor, feedback."""
        anomaly = self._clock.advance(now_s)
        if anomaly is not _CLOCK_OK or self._clock_odd:
            self._clock_anomaly(anomaly, now_s)
        return self._cycle(now_s, cyclic=True)

    def shutdown(self, now_s: float) -> CoreOutput:
        """Graceful stop: ramp the command to 0, tell the ESP intervention is unavailable.

        Call repeatedly (every cycle) until ``safe_to_stop``; from the first call on,
        :meth:`tick` and :meth:`on_frame` continue the shutdown too.
        """
        if not self._shutdown:
            self._shutdown = True
            self._pending.append(CoreEvent(EventKind.SHUTDOWN_STARTED, now_s, "shutdown"))
        anomaly = self._clock.advance(now_s)
        if anomaly is not _CLOCK_OK or self._clock_odd:
            self._clock_anomaly(anomaly, now_s)
        return self._cycle(now_s, cyclic=True)

    # ----------------------------------------------------------------- the cycle

    def _clock_anomaly(self, anomaly: ClockAnomaly, now_s: float) -> None:
        """Raise one event when a run of odd ``now_s`` values starts; a good one ends the run.

        The entry points advance the clock themselves and call this only for an odd
        value or the first good one after a run, so that a good value costs no call.
        """
        if anomaly is _CLOCK_OK:
            self._clock_odd = False
            return
        if not self._clock_odd:  # one event per episode, not one per call
            kind = (EventKind.CLOCK_BACKWARDS if anomaly is ClockAnomaly.BACKWARDS
                    else EventKind.CLOCK_INVALID)
            self._pending.append(CoreEvent(kind, now_s, str(FaultId.CLOCK_BACKWARDS),
                                           detail=f"now_s = {now_s!r}"))
        self._clock_odd = True

    def _cycle(self, now_s: float, *, cyclic: bool) -> CoreOutput:
        """One control cycle: the six stages below in order, each deciding from those before.

        inputs -> fault reactions -> adaptation -> monitor -> acknowledges and state ->
        feedback frames. What a stage decides for this cycle only passes on as its
        result; what outlasts the cycle (demand in effect, adaptation state, envelope and
        reference in force, intervention state, the frames) is kept on the core.
        ``cyclic``: this output's GW_TorqueLimits goes to the ESP, so its reference is
        the one the ESP's next request refers to.
        """
        clock = self._clock
        t = clock.t_s
        dt, dt_ctrl = clock.cycle()
        vcu, vcu_valid, restart, speed, actual, inv_lost, dc_v = self._inputs(t)
        mask, reaction = self._fault_reactions()
        request, to_zero = self._adaptation(reaction, vcu, restart, dt_ctrl)
        sign = -1.0 if self._reverse else 1.0
        enabled, command, iq, id_a, required_v, available_v, bits = self._monitored_command(
            t, dt_ctrl, request, vcu if vcu_valid else None, None if inv_lost else actual,
            speed, dc_v)
        if mask | bits == mask:
            final = reaction
        else:
            mask |= bits
            final = _aggregate_mask(mask)
        initialised = self._initialised
        actual_o = sign * actual
        command_o = sign * command
        asr_ack, msr_ack, events, stopped = self._acknowledges_and_state(
            now_s, t, dt, final.intervention_possible and not self._shutdown and initialised,
            request, actual_o, command_o, mask, enabled)
        self._frames(asr_ack, msr_ack, actual_o, inv_lost, vcu_valid, enabled and not to_zero,
                     enabled, command, iq, id_a, command_o, speed)
        faults = self._faults_cache.get(mask)
        if faults is None:
            faults = self._faults(mask, final.flags)
        ref, req_ref, state, monitor = self._ref, self._ref_sent, self._state, self._monitor
        if cyclic:
            self._ref_sent, self._ref_sent_speed = ref, speed
        return _new_core_output(
            self._command,
            self._feedback,
            self._limits,
            final.gateway_state if initialised else _INIT,
            faults,
            events,
            stopped,
            _tuple_new(CoreDiagnostics, (
                ref, req_ref, sign * self._demand, state.ceiling_nm, state.floor_nm,
                monitor.permissible_nm, monitor.lowest_nm, required_v, available_v,
                self._sup.rx_error_count, t)),
        )

    def _inputs(self, t: float) -> tuple[VcuDemand | None, bool, bool, float, float, bool,
                                          float | None]:
        """Stage 1, inputs: read what the received frames say at core time ``t`` (s).

        Decides which senders are fresh (a stale one is lost from now on), whether the
        gateway has started (VCU_Demand and INV_Status each valid once), the drive
        direction (a change reorients the adaptation state and the demand, whose signs
        follow it), whether VCU_Demand became valid again (the adaptation then rises from
        the command in force, no step), and the envelope and reference at this speed,
        derating and direction (kept on the core: they change with the speed only).

        Returns (VCU_Demand frame or None before the first, VCU_Demand valid, it became
        valid now, motor speed rpm, actual torque Nm physical, INV_Status lost, DC voltage
        V or None while unknown). Speed and actual torque are 0 before the first
        INV_Status, the derating 100 % before the first INV_Electrical.
        """
        asr_ch, vcu_ch, inv_ch, elec_ch = self._channels
        # Supervision.check_fresh without its loop and a call per channel (a fresh one,
        # the usual case, costs no call): the guard is Channel.check_fresh's condition.
        # tests/core/test_fast_paths.py holds the two equal.
        if not asr_ch.lost and t - asr_ch.last_good_s > asr_ch.timeout_s:
            asr_ch.check_fresh(t)
        if not vcu_ch.lost and t - vcu_ch.last_good_s > vcu_ch.timeout_s:
            vcu_ch.check_fresh(t)
        if not inv_ch.lost and t - inv_ch.last_good_s > inv_ch.timeout_s:
            inv_ch.check_fresh(t)
        if not elec_ch.lost and t - elec_ch.last_good_s > elec_ch.timeout_s:
            elec_ch.check_fresh(t)
        if not self._initialised and vcu_ch.ever_valid and inv_ch.ever_valid:
            self._initialised = True
        vcu = vcu_ch.frame if isinstance(vcu_ch.frame, VcuDemand) else None
        vcu_valid = not vcu_ch.lost
        restart = vcu_valid and not self._vcu_was_valid
        self._vcu_was_valid = vcu_valid
        reverse = self._reverse
        if vcu_valid and vcu is not None and (vcu.drive_direction == _REVERSE) != reverse:
            self._reverse = reverse = not reverse
            self._state = reorient(self._state)
            self._demand = -self._demand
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
        # The envelope and the reference depend on speed, derating and direction only:
        # the event path runs this several times per 10 ms for the same INV_Status.
        if (speed != self._env_speed or derate != self._env_derate
                or reverse is not self._env_reverse):
            env = self._map.envelope(speed, derate, self._current_limit, reverse=reverse)
            ref = quantise_reference_nm(self._fixed_ref if self._fixed_ref is not None
                                        else env.table_motoring_nm)
            self._env_speed, self._env_derate, self._env_reverse = speed, derate, reverse
            self._env, self._ref, self._full_nm = env, ref, pct_to_nm(100.0, ref)
        return vcu, vcu_valid, restart, speed, actual, inv_ch.lost, dc_v

    def _fault_reactions(self) -> tuple[int, Reaction]:
        """Stage 2, fault reactions: find the faults known before the command, and their reaction.

        Supervision's findings and a monitor trip (it latches) become fault bits; the
        fault table combines their reactions: whether the demand and the drive go to 0,
        whether the ESP's request is honoured. Returns (fault bits, combined reaction).
        """
        asr, vcu, inv, elec = self._channels
        mask = _BIT_MONITOR if self._monitor.tripped else 0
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
        if self._sup.inverter_fault_reported:
            mask |= _BIT_INV_REPORTED
        if inv.invalid_history or elec.invalid_history:
            mask |= _BIT_INV_INVALID
        if elec.lost:
            mask |= _BIT_ELEC_LOST
        return mask, _aggregate_mask(mask)

    def _adaptation(self, reaction: Reaction, vcu: VcuDemand | None, restart: bool,
                    dt_ctrl: float) -> tuple[AsrRequest | None, bool]:
        """Stage 3, adaptation: compute the command from demand, ESP request and envelope.

        The demand in effect is the VCU's, or a ramp to 0 while the ``reaction`` says so
        or before the first VCU_Demand. The drive goes to 0 on a fault reaction, on
        shutdown and before start-up. The ESP's request applies whenever it is fresh and
        the drive is on, even after a monitor trip (a reduction is always safe, the
        monitor bounds an MSR increase); it is converted with the reference last sent,
        which the ESP computed its percentages from (a newer one, at a speed that moved
        since, would turn the same percentage into another torque). The power stage is
        switched on with the drive and off once the command has come down to zero.
        ``restart``: VCU_Demand became valid again; ``dt_ctrl``: the ramp step (s).

        The demand and the adaptation state are kept on the core. Returns (the request
        applied or None, drive to zero).
        """
        if reaction.demand_to_zero or vcu is None:
            self._demand = demand = ramp_toward_zero(self._demand, self._vcu_fall, dt_ctrl)
        else:
            sign = -1.0 if self._reverse else 1.0
            self._demand = demand = sign * vcu.driver_torque_demand_nm
        to_zero = reaction.drive_to_zero or self._shutdown or not self._initialised
        req = self._sup.asr.frame
        request = (req if reaction.honour_esp and not to_zero and isinstance(req, AsrRequest)
                   else None)
        if request is not None:
            asr_on, msr_on = request.asr_request, request.msr_request
            req_ref = self._ref_sent
            # The same frame with the same reference, the same torques: the event path
            # runs several times per ASR frame.
            if request is not self._request_in or req_ref != self._request_ref:
                self._request_in, self._request_ref = request, req_ref
                self._request_nm = (pct_to_nm(request.torque_reduction_fast_pct, req_ref),
                                    pct_to_nm(request.torque_reduct_slow_pct, req_ref),
                                    pct_to_nm(request.msr_torque_pct, req_ref))
            fast_nm, slow_nm, msr_nm = self._request_nm
        else:
            asr_on = msr_on = False
            fast_nm = slow_nm = msr_nm = self._full_nm
        yaw = self._yaw_ceiling
        if yaw is not None and yaw < demand and not to_zero and not self._reverse:
            if not asr_on:  # yaw control alone: no slow-path target but the full torque
                asr_on, slow_nm = True, self._full_nm
            fast_nm = fast_nm if fast_nm < yaw else yaw
        msr_nm = msr_nm if msr_nm < self._msr_cap else self._msr_cap
        env = self._env
        self._state = state = self._adapt(self._params, _tuple_new(AdaptationInputs, (
            asr_on, fast_nm, slow_nm, msr_on, msr_nm, demand, env.drive_nm, env.brake_nm,
            to_zero, restart, dt_ctrl)), self._state)
        if not to_zero:
            self._enabled = True
        elif abs(state.command_nm) <= ZERO_TORQUE_NM:
            self._enabled = False
        return request, to_zero

    def _monitored_command(  # noqa: PLR0917 - a per-cycle stage: positional is the cheap call
            self, t: float, dt_ctrl: float, request: AsrRequest | None,
            vcu: VcuDemand | None, actual_nm: float | None, speed: float,
            dc_v: float | None) -> tuple[bool, float, float, float, float, float, int]:
        """Stage 4, monitor: check the command, then apply the power stage and the voltage (12).

        The independent torque monitor judges the adaptation's command (``vcu`` and
        ``actual_nm`` are None while their frames are not valid) and returns the command
        it lets through; the power stage is on while the drive is and the monitor has not
        switched it off. The voltage (12) with field weakening gives i_d: the smallest
        |i_d| inside the current circle that meets the voltage ellipse at ``speed`` (rpm)
        and ``dc_v`` (V; None: unknown, then at motor.dc_voltage_min_v).

        Returns (power stage on, command Nm physical, i_q A, i_d A, voltage required V,
        u V_dc V (NaN while V_dc is unknown), the fault bits of a monitor trip and of a
        voltage limit).
        """
        monitor = self._monitor
        command_nm = self._state.command_nm
        checked = monitor.step(t, dt_ctrl, vcu=vcu, request=request,
                               speed_rpm=self._ref_sent_speed, actual_nm=actual_nm,
                               command_nm=(-1.0 if self._reverse else 1.0) * command_nm,
                               actual_rx_s=self._sup.inv.last_good_s)
        enabled = self._enabled and not monitor.power_stage_off
        command = checked if enabled else 0.0
        iq = command / self._kt
        fw = self._fw
        id_a, required_v, feasible = fw.solve(iq, speed, dc_v)
        if not enabled:
            id_a = 0.0  # power stage off: no current to weaken the field with
        bits = _BIT_MONITOR if monitor.tripped else 0
        if dc_v is None:
            return enabled, command, iq, id_a, required_v, math.nan, bits
        if not feasible:
            bits |= _BIT_VOLTAGE
        return enabled, command, iq, id_a, required_v, fw.ellipse.available_v, bits

    def _acknowledges_and_state(  # noqa: PLR0917 - a per-cycle stage: positional is the cheap call
            self, now_s: float, t: float, dt: float, possible: bool, request: AsrRequest | None,
            actual_o: float, command_o: float, mask: int, enabled: bool,
            ) -> tuple[bool, bool, tuple[CoreEvent, ...], bool]:
        """Stage 5, acknowledges and state: say if the request is executed, advance the state.

        An acknowledge says the request was received fresh and valid *and* is executed
        now, so it needs intervention to be ``possible``. A lost ESP's request is not
        executed (its ceiling recovers), so no ack is held for it: the ESP must know at
        once that the torque path no longer follows it. LIMITED means the motor does not
        follow the request: decided from the torque miss of ``actual_o`` (Nm, oriented)
        alone. The voltage check predicts a miss but is no miss itself (its model may be
        conservative, the inverter has its own field weakening): it stays the
        voltage_limited fault bit, and a voltage shortfall that costs torque shows here.

        What changed goes out as events: intervention state and episodes (with the peak
        reduction or increase of ``command_o`` against the demand), monitor, fault bits
        ``mask``, the end of a shutdown (the power stage is off), and the clock's and the
        shutdown's own events since the last cycle. Returns (ASR ack, MSR ack, events,
        safe to stop).
        """
        asr_ack = msr_ack = False
        if possible and request is not None:
            asr_ack, msr_ack = request.asr_request, request.msr_request
        state = self._state
        if asr_ack and state.ceiling_nm < INF:
            miss_nm = actual_o - state.ceiling_nm
        elif msr_ack and state.floor_nm > -INF:
            miss_nm = state.floor_nm - actual_o
        else:
            miss_nm = -INF
        previous = self._machine
        self._machine = machine = _advance_machine(
            previous, dt, not possible, asr_ack, msr_ack, miss_nm > _MISS_NM,
            miss_nm <= _WITHIN_NM)
        events = self._pending
        if events:
            self._pending = []
        if machine.state is not previous.state:
            events = events or []
            events.append(CoreEvent(EventKind.INTERVENTION_STATE_CHANGED, now_s,
                                    machine.state.name, detail=f"from {previous.state.name}"))
        episode = self._episode
        if asr_ack and episode is not None and episode[0] == "asr":
            # The common case inline (every cycle of an ASR intervention): a new peak?
            if self._demand - command_o > episode[2]:
                self._episode = (episode[0], episode[1], self._demand - command_o)
        elif asr_ack or msr_ack or episode is not None:
            events = events or []
            self._track_episode(events, now_s, t, asr_ack=asr_ack, msr_ack=msr_ack,
                                command_o=command_o)
        monitor = self._monitor
        if monitor.newly_tripped or monitor.newly_off or mask != self._mask:
            events = events or []
            self._monitor_and_fault_events(events, now_s, mask)
        stopped = self._shutdown and not enabled
        if stopped and not self._stopped:
            events = events or []
            events.append(CoreEvent(EventKind.SHUTDOWN_COMPLETE, now_s, "shutdown"))
        self._stopped = stopped
        return asr_ack, msr_ack, (tuple(events) if events else ()), stopped

    def _frames(  # noqa: PLR0917 - a per-cycle stage: positional is the cheap call
            self, asr_ack: bool, msr_ack: bool, actual_o: float, inv_lost: bool,
            vcu_valid: bool, available: bool, enabled: bool, command: float, iq: float,
            id_a: float, command_o: float, speed: float) -> None:
        """Stage 6, feedback frames: build the frames to send, reusing those whose inputs held.

        GW_TorqueFeedback and GW_TorqueLimits carry torques (Nm, oriented) as percentages
        of the reference in force. What the gateway does not know goes out as SNA (None),
        never as the last value seen: the actual torque while INV_Status is not valid, the
        driver's demand while VCU_Demand is not (the demand in effect then is the
        gateway's own ramp). The limits are the envelope while the drive is ``available``,
        else 0.

        GW_InverterCommand: the inverter must not exceed its limits, so a limit below the
        command would cut the torque at once. While the command ramps to zero the limit
        in its direction follows it down (the ramp governs), the other one is 0; the
        envelope still caps both, so a command outside it (a defect) is cut by the
        inverter too. Motoring is torque with the rotation at ``speed`` (rpm), regen
        against it.
        """
        ref, env, demand = self._ref, self._env, self._demand
        state = self._machine.state
        feedback_in = (asr_ack, msr_ack, state, actual_o, demand, ref, inv_lost, vcu_valid)
        if feedback_in != self._feedback_in:
            self._feedback_in = feedback_in
            feedback = (asr_ack, msr_ack, state,
                        None if inv_lost else nm_to_report_pct(actual_o, ref),
                        nm_to_report_pct(demand, ref) if vcu_valid else None)
            if feedback != self._feedback_key:
                self._feedback_key = feedback
                self._feedback = TorqueFeedback(*feedback)
        drive_nm, brake_nm = env.drive_nm, env.brake_nm
        drive = drive_nm if available else 0.0
        brake = brake_nm if available else 0.0
        limits_in = (drive, brake, ref)
        if limits_in != self._limits_in:
            self._limits_in = limits_in
            limits = (nm_to_report_pct(drive, ref), nm_to_report_pct(-brake, ref), ref)
            if limits != self._limits_key:
                self._limits_key = limits
                self._limits = TorqueLimits(*limits)
        drive_limit, brake_limit = drive, brake
        if command_o > drive_limit:
            drive_limit = command_o if command_o < drive_nm else drive_nm
        elif -command_o > brake_limit:
            brake_limit = -command_o if -command_o < brake_nm else brake_nm
        if (speed <= 0.0) if self._reverse else (speed >= 0.0):  # torque with the rotation
            motoring_limit, regen_limit = drive_limit, brake_limit
        else:
            motoring_limit, regen_limit = brake_limit, drive_limit
        command_in = (enabled, command, iq, id_a, motoring_limit, regen_limit)
        # 0.0 == -0.0: a zero command (-0.0 in reverse) is rebuilt unless its sign matches.
        if command_in != self._command_in or (
                command == 0.0 and _copysign(1.0, command) != _copysign(
                    1.0, self._command.torque_command_nm)):
            self._command_in = command_in
            self._command = _new_inverter_command(
                _TORQUE_MODE if enabled else _STANDBY_MODE, enabled,
                _clip(command, TORQUE_COMMAND_MAX_NM), _clip(iq, IQ_COMMAND_MAX_A),
                id_a if id_a > ID_COMMAND_MIN_A else ID_COMMAND_MIN_A,
                _clip(motoring_limit, TORQUE_LIMIT_MAX_NM),
                _clip(regen_limit, TORQUE_LIMIT_MAX_NM))

    # ----------------------------------------------------------------- helpers

    def _faults(self, mask: int, flags: frozenset[str]) -> GatewayFaults:
        faults = self._faults_cache.get(mask)
        if faults is None:
            faults = GatewayFaults(**{name: name in flags for name in _FAULT_FIELDS})
            self._faults_cache[mask] = faults
        return faults

    def _monitor_and_fault_events(self, events: list[CoreEvent], now_s: float,
                                  mask: int) -> None:
        """Events of a monitor trip, of the power stage it switched off, of changed fault bits."""
        monitor = self._monitor
        if monitor.newly_tripped:
            events.append(CoreEvent(EventKind.MONITOR_TRIP, now_s, monitor.reason,
                                    detail=f"permissible {monitor.permissible_nm:.2f} Nm"))
        if monitor.newly_off:
            events.append(CoreEvent(EventKind.MONITOR_POWER_STAGE_OFF, now_s, "actual",
                                    detail="inverter torque stays above the permissible"))
        if mask != self._mask:
            self._fault_events(events, now_s, mask)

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
