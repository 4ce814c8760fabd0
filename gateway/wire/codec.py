"""The one seam between ``can.Message`` and the typed frames of :mod:`gateway.wire.frames`.

Every frame goes through cantools' codec: its signal conversions and the bitstruct
formats cantools compiles for each message from the DBC. No bytes are packed by hand.
:data:`FRAME_TABLE` is the only place that maps dataclass fields to DBC signal names.
Enum fields travel as their int raw values and bools as 0/1. The alive counter and the
CRC are not fields of the frames: the codec adds them on encode and checks them on
decode (:mod:`gateway.wire.e2e`).

Fast path, same results as ``Message.encode(data, strict=True)`` and
``Message.decode(payload, decode_choices=False, scaling=False)``: those calls look up
every signal by name, build and check dictionaries and re-derive the strict checks for
every frame (about 10 us each); this codec does that work once per message, at
construction:

* Encode converts each value with the signal's own cantools conversion
  (``numeric_scaled_to_raw``, exactly what ``Message.encode`` calls) and packs with the
  message's compiled formats, as ``Message.encode`` does. ``strict=True`` adds two kinds
  of checks. Which signals are given is fixed per message, and a value must lie in the
  DBC ``[min|max]`` (cantools allows 1e-6 of a bit more). The codec's own range check
  is exact, so it is the tighter one. At construction, cantools'
  ``assert_signals_encodable`` is run on every message with each signal at its minimum
  and then at its maximum. It must accept both. The strict value check is an interval
  check per signal, so every frame that passes the codec's checks passes cantools'
  strict check too. Encoding gives the same bytes, and a frame that cantools would
  reject is rejected here as well.
* Decode unpacks the raw values with the message's compiled formats (what
  ``Message.decode`` does with ``scaling=False``, without the per-call dictionaries).
  Enum members come from a table built once.
* The CRC is table-driven (:func:`gateway.wire.e2e.crc8h2f`).

The tests compare the bytes and the raw values with cantools' own calls for random
frames of every message.

Checks on receive, in this order; the first failure is the result:

1. unknown id (also extended ids and error frames: the database has none of those);
2. frame format, then DLC: a CAN FD frame on a classic message is ``FD_FRAME``, a
   remote frame ``REMOTE_FRAME`` (its own kinds: the sender never sends either, so they
   were forged or mis-routed, whatever their payload); the payload length must be the
   DBC length;
3. CRC: the profile 2 CRC8 for the data ID its counter selects (protected frames);
4. counter: :class:`Receiver` only. Delta 0 is a repeated frame, a delta above
   ``max_delta_counter`` is a sequence error;
5. decode by cantools (a failure there is ``MALFORMED``);
6. SNA: a raw value equal to the signal's VAL_ ``"SNA"`` entry (for a field typed
   ``float | None`` that is the value ``None``, "not available", and no error;
   encoding ``None`` sends the SNA value);
7. range: a raw value whose physical value is outside the DBC ``[min|max]``.

SNA and range are checked on raw integers against bounds computed once from the
DBC. That is exact, with no float round-off at the range limits. The SNA check looks
at every signal before any range error is reported, so the order above holds across
signals too. Physical values are clamped to ``[min|max]`` after the range check. That
removes only float round-off (for example -300.00000000000006 deg/s), so consumers
can rely on every decoded value being inside the DBC range.

The counter state of a :class:`Receiver` changes only on frames that passed the CRC.
A corrupted frame must not resynchronise it. A frame that passed the CRC but fails
SNA or range still advances the counter: its sender, counter and integrity are
proven; only its content is unusable, and the next frame's sequence check must not
suffer for it. A sequence jump also resynchronises to the new counter. The jumped
frame is rejected and the next frame in sequence with it is accepted again, as in
the AUTOSAR profile 2 state machine. Whether a run of such errors means the stream
is lost is the receive supervision's decision (bounded error count), not the
codec's.
"""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, is_dataclass
from enum import IntEnum
from typing import Any, Final

import can
import cantools

from gateway.wire import e2e
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    BrakeRequest,
    EspDynamics,
    EspSteering,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
    InverterElectrical,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
    WheelSpeeds,
)

SNA_CHOICE: Final = "SNA"  # the VAL_ entry name that marks the "signal not available" raw value
E2E_PROFILE_2: Final = "P02"  # value of the DBC attribute E2EProfile for profile 2
# Bounds of the DBC lie on the raw grid; this much of one bit absorbs float round-off
# when they are turned into raw integers.
_GRID_TOLERANCE_BITS: Final = 1e-6

# Dataclass field (dotted for a nested dataclass) -> DBC signal, per frame type.
# The E2E signals (<Msg>_CRC, <Msg>_Counter) are not listed: the codec owns them.
FRAME_TABLE: Final[Mapping[type[Any], tuple[str, tuple[tuple[str, str], ...]]]] = {
    AsrRequest: ("ASR", (
        ("asr_request", "ASR_Request"),
        ("msr_request", "MSR_Request"),
        ("esp_intervention_active", "ESP_InterventionActive"),
        ("torque_reduction_fast_pct", "TorqueReductionFast"),
        ("torque_reduct_slow_pct", "TorqueReductSlow"),
        ("msr_torque_pct", "MSR_Torque"),
    )),
    TorqueFeedback: ("GW_TorqueFeedback", (
        ("asr_ack", "ASR_Ack"),
        ("msr_ack", "MSR_Ack"),
        ("intervention_state", "InterventionState"),
        ("actual_torque_pct", "ActualTorquePct"),
        ("driver_demand_pct", "DriverDemandPct"),
    )),
    TorqueLimits: ("GW_TorqueLimits", (
        ("max_torque_avail_pct", "MaxTorqueAvailPct"),
        ("min_torque_avail_pct", "MinTorqueAvailPct"),
        ("reference_torque_nm", "ReferenceTorque"),
    )),
    BrakeRequest: ("GW_BrakeRequest", (
        ("active", "BrakeRequestActive"),
        ("fl_nm", "BrakeTorque_FL"),
        ("fr_nm", "BrakeTorque_FR"),
        ("rl_nm", "BrakeTorque_RL"),
        ("rr_nm", "BrakeTorque_RR"),
    )),
    WheelSpeeds: ("ESP_WheelSpeeds", (
        ("fl_kph", "WheelSpeed_FL"),
        ("fr_kph", "WheelSpeed_FR"),
        ("rl_kph", "WheelSpeed_RL"),
        ("rr_kph", "WheelSpeed_RR"),
    )),
    EspDynamics: ("ESP_Dynamics", (
        ("brake_active", "BrakeActive"),
        ("yaw_rate_dps", "YawRate"),
        ("lat_accel_mps2", "LatAccel"),
        ("long_accel_mps2", "LongAccel"),
        ("brake_pressure_bar", "BrakePressure"),
    )),
    EspSteering: ("ESP_Steering", (
        ("steering_wheel_angle_deg", "SteeringWheelAngle"),
        ("steering_wheel_speed_dps", "SteeringWheelSpeed"),
    )),
    VcuDemand: ("VCU_Demand", (
        ("drive_direction", "DriveDirection"),
        ("brake_pedal_pressed", "BrakePedalPressed"),
        ("driver_torque_demand_nm", "DriverTorqueDemand"),
        ("accelerator_pedal_pct", "AcceleratorPedal"),
    )),
    InverterCommand: ("GW_InverterCommand", (
        ("mode", "InverterMode"),
        ("enable", "InverterEnable"),
        ("torque_command_nm", "TorqueCommand"),
        ("iq_command_a", "IqCommand"),
        ("id_command_a", "IdCommand"),
        ("motoring_torque_limit_nm", "MotoringTorqueLimit"),
        ("regen_torque_limit_nm", "RegenTorqueLimit"),
    )),
    InverterStatus: ("INV_Status", (
        ("state", "InverterState"),
        ("motor_speed_rpm", "MotorSpeed"),
        ("actual_torque_nm", "ActualTorque"),
        ("iq_actual_a", "IqActual"),
        ("fault_code", "InverterFaultCode"),
    )),
    InverterElectrical: ("INV_Electrical", (
        ("dc_voltage_v", "DcVoltage"),
        ("dc_current_a", "DcCurrent"),
        ("motor_temperature_c", "MotorTemperature"),
        ("inverter_temperature_c", "InverterTemperature"),
        ("torque_available_pct", "TorqueAvailablePct"),
    )),
    GatewayDiagnostics: ("GW_Diagnostics", (
        ("state", "GW_State"),
        ("faults.esp_request_lost", "Fault_EspRequestLost"),
        ("faults.esp_request_invalid", "Fault_EspRequestInvalid"),
        ("faults.vcu_lost", "Fault_VcuLost"),
        ("faults.vcu_invalid", "Fault_VcuInvalid"),
        ("faults.inverter_lost", "Fault_InverterLost"),
        ("faults.inverter_invalid", "Fault_InverterInvalid"),
        ("faults.inverter_reported", "Fault_InverterReported"),
        ("faults.monitor_trip", "Fault_MonitorTrip"),
        ("faults.bus_error", "Fault_BusError"),
        ("faults.voltage_limited", "Fault_VoltageLimited"),
        ("cycle_time_max_ms", "CycleTimeMax"),
        ("cycle_overruns", "CycleOverruns"),
        ("rx_error_count", "RxErrorCount"),
    )),
}

# How a field's value travels: kinds of the per-signal conversion, checked once.
_FLOAT: Final = 0
_BOOL: Final = 1
_INT: Final = 2
_ENUM: Final = 3


class CodecTableError(ValueError):
    """The frame table and the DBC disagree (a programming or database error)."""


class EncodeError(ValueError):
    """A frame to send holds a value the DBC cannot carry.

    The frames we send are our own output. The caller clips values before encoding,
    so this is a programming error, never a runtime condition to be handled.
    """

    def __init__(self, message_name: str, signal: str | None, value: object, detail: str) -> None:
        self.message_name = message_name
        self.signal = signal
        self.value = value
        what = f"signal {signal} = {value!r}" if signal is not None else f"{value!r}"
        super().__init__(f"cannot encode {message_name} {what}: {detail}")


@dataclass(frozen=True, slots=True)
class _SignalSpec:
    """One mapped signal, with every number the hot path needs precomputed."""

    signal: str
    field: str  # field of the frame dataclass, or of the nested dataclass in ``group``
    group: str | None  # field holding a nested dataclass (GatewayDiagnostics.faults)
    kind: int
    enum_type: type[IntEnum] | None
    scale: float
    offset: float
    minimum: float  # physical DBC range
    maximum: float
    raw_min: int  # the same range in raw integers
    raw_max: int
    sna_raw: int | None
    optional: bool  # the field may be None: encoded as, and decoded from, the SNA value
    unit: str
    to_raw: Callable[[float], int | float]  # cantools' numeric_scaled_to_raw of the signal
    members: Mapping[int, IntEnum] | None  # raw value -> enum member (enum fields only)


# One signal as the decode loop reads it: the spec, then signal name, field, group, kind,
# SNA raw value, raw range, scale, offset and physical range (see _SignalSpec).
_DecodeStep = tuple[_SignalSpec, str, str, str | None, int, int, int, int, float, float,
                    float, float]


def _decode_step(sig: _SignalSpec, length_bits: int) -> _DecodeStep:
    # Without an SNA value, compare with 2**length: no raw value of the signal equals it,
    # and an int compares faster with an int than with None.
    sna = (1 << length_bits) if sig.sna_raw is None else sig.sna_raw
    return (sig, sig.signal, sig.field, sig.group, sig.kind, sna, sig.raw_min,
            sig.raw_max, sig.scale, sig.offset, sig.minimum, sig.maximum)


# One signal as the encode loop reads it: the spec, then signal name, field, group, whether
# it is a float, physical range and cantools' conversion to raw.
_EncodeStep = tuple[_SignalSpec, str, str, str | None, bool, float, float,
                    Callable[[float], int | float]]


def _encode_step(sig: _SignalSpec) -> _EncodeStep:
    return (sig, sig.signal, sig.field, sig.group, sig.kind == _FLOAT, sig.minimum,
            sig.maximum, sig.to_raw)


@dataclass(frozen=True, slots=True)
class _MessageSpec:
    """One DBC message with its frame type and E2E layout."""

    name: str
    frame_id: int
    length: int
    cycle_time_ms: int | None
    fd: bool  # a CAN FD message; every message of the database is classic today
    message: Any  # cantools.database.can.Message (untyped upstream)
    frame_type: type[Any]
    construct: Callable[..., Frame]
    signals: tuple[_SignalSpec, ...]
    groups: tuple[tuple[str, Callable[..., object]], ...]
    data_ids: tuple[int, ...] | None  # None: not E2E protected
    crc_signal: str | None
    counter_signal: str | None
    counter_to_raw: Callable[[float], int | float] | None
    little: Any  # cantools' compiled bitstruct format of the little-endian signals
    big: Any | None  # ... of the big-endian signals; None when the message has none
    plan: tuple[_DecodeStep, ...]  # the signals as flat tuples, for the decode loop
    encode_plan: tuple[_EncodeStep, ...]  # ... and for the encode loop


def _optional_of(hint: object) -> tuple[object, bool]:
    """Split a field type ``T`` or ``T | None`` into (T, whether None is allowed)."""
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) and len(args) == 2 and type(None) in args:
        return next(a for a in args if a is not type(None)), True
    return hint, False


def _kind_of(hint: object, where: str) -> tuple[int, type[IntEnum] | None]:
    if hint is bool:
        return _BOOL, None
    if hint is float:
        return _FLOAT, None
    if hint is int:
        return _INT, None
    if isinstance(hint, type) and issubclass(hint, IntEnum):
        return _ENUM, hint
    msg = f"{where}: field type {hint!r} has no CAN representation"
    raise CodecTableError(msg)


def _raw_bounds(signal: Any, where: str) -> tuple[int, int]:
    """DBC [min|max] as raw integers; the bounds must lie on the signal's raw grid."""
    bounds = []
    for physical in (signal.minimum, signal.maximum):
        if physical is None:
            msg = f"{where}: DBC signal {signal.name} has no [min|max] range"
            raise CodecTableError(msg)
        exact = (physical - signal.offset) / signal.scale
        raw = round(exact)
        if abs(exact - raw) > _GRID_TOLERANCE_BITS:
            msg = (
                f"{where}: DBC bound {physical} of {signal.name} is not a multiple of its "
                f"scale {signal.scale} from its offset {signal.offset}"
            )
            raise CodecTableError(msg)
        bounds.append(raw)
    return bounds[0], bounds[1]


def _sna_raw(signal: Any) -> int | None:
    choices = signal.choices or {}
    for raw, name in choices.items():
        if str(name) == SNA_CHOICE:
            return int(raw)
    return None


def _check_enum(signal: Any, enum_type: type[IntEnum], raw_min: int, raw_max: int,
                where: str) -> None:
    """Check that the enum and the DBC's VAL_ table name the same raw values alike."""
    dbc = {int(raw): str(name).upper() for raw, name in (signal.choices or {}).items()
           if str(name) != SNA_CHOICE}
    ours = {member.value: member.name.replace("_", "") for member in enum_type}
    if dbc != ours:
        msg = f"{where}: {enum_type.__name__} {ours} does not match the VAL_ table {dbc}"
        raise CodecTableError(msg)
    missing = set(range(raw_min, raw_max + 1)) - set(ours)
    if missing:
        msg = f"{where}: raw values {sorted(missing)} are in range but not in {enum_type.__name__}"
        raise CodecTableError(msg)


def _signal_spec(message: Any, path: str, signal_name: str, frame_type: type[Any]) -> _SignalSpec:
    where = f"{frame_type.__name__}.{path} -> {message.name}.{signal_name}"
    try:
        signal = message.get_signal_by_name(signal_name)
    except KeyError:
        msg = f"{where}: no such signal in the DBC"
        raise CodecTableError(msg) from None
    group, _, field = path.rpartition(".")
    owner = frame_type
    if group:
        owner = typing.get_type_hints(frame_type)[group]
    hints = typing.get_type_hints(owner)
    if field not in hints:
        msg = f"{where}: {owner.__name__} has no field {field}"
        raise CodecTableError(msg)
    hint, optional = _optional_of(hints[field])
    kind, enum_type = _kind_of(hint, where)
    raw_min, raw_max = _raw_bounds(signal, where)
    if kind == _BOOL and (signal.length != 1 or (raw_min, raw_max) != (0, 1)):
        msg = f"{where}: a bool needs a 1-bit signal with range [0|1]"
        raise CodecTableError(msg)
    if kind in (_INT, _ENUM) and (signal.scale != 1 or signal.offset != 0):
        msg = f"{where}: an int or enum needs scale 1 and offset 0"
        raise CodecTableError(msg)
    if enum_type is not None:
        _check_enum(signal, enum_type, raw_min, raw_max, where)
    _check_fits(signal, raw_min, raw_max, where)
    sna_raw = _sna_raw(signal)
    if optional and sna_raw is None:
        msg = f"{where}: an optional field needs a signal with an SNA value (VAL_ ... \"SNA\")"
        raise CodecTableError(msg)
    return _SignalSpec(
        signal=signal_name,
        field=field,
        group=group or None,
        kind=kind,
        enum_type=enum_type,
        scale=float(signal.scale),
        offset=float(signal.offset),
        minimum=float(signal.minimum),
        maximum=float(signal.maximum),
        raw_min=raw_min,
        raw_max=raw_max,
        sna_raw=sna_raw,
        optional=optional,
        unit=signal.unit or "",
        to_raw=signal.conversion.numeric_scaled_to_raw,
        members=None if enum_type is None else {m.value: m for m in enum_type},
    )


def _check_fits(signal: Any, raw_min: int, raw_max: int, where: str) -> None:
    """Check that the DBC range fits the signal's bits, so packing in-range values never fails."""
    bits = int(signal.length)
    low, high = ((-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signal.is_signed
                 else (0, (1 << bits) - 1))
    if not low <= raw_min <= raw_max <= high:
        msg = f"{where}: raw range [{raw_min}, {raw_max}] does not fit {bits} bits"
        raise CodecTableError(msg)


def _e2e_layout(message: Any) -> tuple[tuple[int, ...] | None, str | None, str | None]:
    """Find data IDs, CRC and counter signal of a message; check them against profile 2."""
    attributes = message.dbc.attributes if message.dbc is not None else {}
    names = {s.name for s in message.signals}
    crc_name, counter_name = f"{message.name}_CRC", f"{message.name}_Counter"
    counter = counter_name if counter_name in names else None
    profile = attributes.get("E2EProfile")
    if profile is None or profile.value != E2E_PROFILE_2:
        if crc_name in names:
            msg = f"{message.name}: has {crc_name} but E2EProfile is not {E2E_PROFILE_2}"
            raise CodecTableError(msg)
        return None, None, counter
    ids_attribute = attributes.get("E2EDataIDs")
    if ids_attribute is None:
        msg = f"{message.name}: E2EProfile {E2E_PROFILE_2} without E2EDataIDs"
        raise CodecTableError(msg)
    data_ids = e2e.parse_data_ids(str(ids_attribute.value), message.name)
    # Profile 2 fixes where CRC and counter sit; the DBC must agree with it.
    for name, start, length in ((crc_name, 8 * e2e.CRC_BYTE, 8),
                                (counter_name, 8 * e2e.COUNTER_BYTE, 4)):
        if name not in names:
            msg = f"{message.name}: profile 2 needs signal {name}"
            raise CodecTableError(msg)
        sig = message.get_signal_by_name(name)
        if (sig.start, sig.length, sig.byte_order) != (start, length, "little_endian"):
            msg = f"{message.name}: {name} must be {start}|{length}@1+ for profile 2"
            raise CodecTableError(msg)
    return data_ids, crc_name, counter_name


def _message_spec(db: Any, frame_type: type[Any], name: str,
                  mapping: tuple[tuple[str, str], ...]) -> _MessageSpec:
    try:
        message = db.get_message_by_name(name)
    except KeyError:
        msg = f"{frame_type.__name__}: message {name} is not in the DBC"
        raise CodecTableError(msg) from None
    data_ids, crc_signal, counter_signal = _e2e_layout(message)
    by_signal = {sig: _signal_spec(message, path, sig, frame_type) for path, sig in mapping}
    owned = {crc_signal, counter_signal} - {None}
    unmapped = [s.name for s in message.signals if s.name not in by_signal and s.name not in owned]
    if unmapped:
        msg = f"{name}: DBC signals {unmapped} have no field in {frame_type.__name__}"
        raise CodecTableError(msg)
    hints = typing.get_type_hints(frame_type)
    groups = tuple(sorted({s.group for s in by_signal.values() if s.group is not None}))
    mapped_fields = {s.group or s.field for s in by_signal.values()}
    for dataclass_type, covered in [(frame_type, mapped_fields)] + [
        (hints[g], {s.field for s in by_signal.values() if s.group == g}) for g in groups
    ]:
        missing = {f.name for f in fields(dataclass_type)} - covered
        if missing:
            msg = f"{name}: fields {sorted(missing)} of {dataclass_type.__name__} have no signal"
            raise CodecTableError(msg)
    for g in groups:
        if not is_dataclass(hints[g]):
            msg = f"{frame_type.__name__}.{g} is not a dataclass"
            raise CodecTableError(msg)
    # DBC order (start bit) so the first SNA/range error reported is the first in the frame.
    order = {s.name: i for i, s in enumerate(message.signals)}
    signals = tuple(sorted(by_signal.values(), key=lambda s: order[s.signal]))
    little, big = _compiled_formats(message)
    _check_strict_encodable(message, signals, crc_signal, counter_signal)
    counter_to_raw = (message.get_signal_by_name(counter_signal).conversion.numeric_scaled_to_raw
                      if counter_signal is not None else None)
    return _MessageSpec(
        name=name,
        frame_id=int(message.frame_id),
        length=int(message.length),
        cycle_time_ms=message.cycle_time,
        fd=bool(message.is_fd),
        message=message,
        frame_type=frame_type,
        construct=frame_type,
        signals=signals,
        groups=tuple((g, hints[g]) for g in groups),
        data_ids=data_ids,
        crc_signal=crc_signal,
        counter_signal=counter_signal,
        counter_to_raw=counter_to_raw,
        little=little,
        big=big,
        plan=tuple(_decode_step(s, message.get_signal_by_name(s.signal).length)
                   for s in signals),
        encode_plan=tuple(_encode_step(s) for s in signals),
    )


def _compiled_formats(message: Any) -> tuple[Any, Any | None]:
    """Return the bitstruct formats cantools compiled for ``message`` (little, big or None)."""
    codec = message._codecs  # cantools' per-message codec, compiled from the DBC
    if codec is None or codec["multiplexers"]:
        msg = f"{message.name}: multiplexed messages are not supported"
        raise CodecTableError(msg)
    formats = codec["formats"]
    has_big = any(s.byte_order == "big_endian" for s in message.signals)
    return formats.little_endian, formats.big_endian if has_big else None


def _check_strict_encodable(message: Any, signals: tuple[_SignalSpec, ...],
                            crc_signal: str | None, counter_signal: str | None) -> None:
    """Run cantools' strict check with every signal at its minimum, then at its maximum.

    The codec encodes exactly these signal names, and it only encodes values inside each
    signal's [min|max], counters 0..15 and a CRC placeholder of 0. cantools' value check
    is an interval check per signal, so passing at both ends means it passes for every
    frame the codec accepts.
    """
    for end in ("minimum", "maximum"):
        data: dict[str, float] = {s.signal: getattr(s, end) for s in signals}
        if counter_signal is not None:
            data[counter_signal] = 0 if end == "minimum" else e2e.COUNTER_MODULO - 1
        if crc_signal is not None:
            data[crc_signal] = 0
        try:
            message.assert_signals_encodable(data, scaling=True)
        except (cantools.database.errors.EncodeError, KeyError, ValueError) as exc:
            msg = f"{message.name}: cantools' strict encode rejects the {end} values: {exc}"
            raise CodecTableError(msg) from exc


def _format_physical(spec: _SignalSpec, raw: int) -> str:
    physical = raw * spec.scale + spec.offset
    unit = f" {spec.unit}" if spec.unit else ""
    return (
        f"raw 0x{raw:X} = {physical:g}{unit} outside "
        f"[{spec.minimum:g}, {spec.maximum:g}]{unit}"
    )


# A frame that passed the id, DLC and CRC checks, ready for the counter check: its
# message, its payload and its alive counter (None: not protected). A plain tuple: it
# lives for one call and a dataclass would cost more than the check it carries.
_Checked = tuple[_MessageSpec, bytes, int | None]


def _unpack_raw(spec: _MessageSpec, payload: bytes) -> dict[str, int]:
    """Raw value of every signal, as ``Message.decode(payload, False, scaling=False)``."""
    raw: dict[str, int] = spec.little.unpack(payload[::-1])
    if spec.big is not None:
        raw.update(spec.big.unpack(payload))
    return raw


def _domain_values(spec: _MessageSpec, raw: dict[str, int],  # noqa: PLR0912 - inline per signal
                   stamp: float) -> dict[str, object] | DecodeError:
    """Field values of the frame from its raw signal values, or the SNA or range error."""
    kwargs: dict[str, object] = {}
    nested: dict[str, dict[str, object]] = {g: {} for g, _ in spec.groups}
    out_of_range: _SignalSpec | None = None
    # Domain values: float (clamped), bool, enum member or int. The plan's fields are
    # unpacked in the loop header: this loop runs for every signal of every frame.
    for sig, name, field, group, kind, sna, lo, hi, scale, offset, low, high in spec.plan:
        value = raw[name]
        converted: object
        if value == sna:
            if not sig.optional:
                return DecodeError(spec.name, spec.frame_id, DecodeErrorKind.SNA,
                                   f"raw 0x{value:X} is the SNA value", stamp, name)
            converted = None  # "not available" is a value of this field
        elif not lo <= value <= hi:
            if out_of_range is None:
                out_of_range = sig
            continue
        elif kind == _FLOAT:
            physical = value * scale + offset
            # In range by the raw check; the clamp removes float round-off only.
            converted = low if physical < low else (high if physical > high else physical)
        elif kind == _BOOL:
            converted = value == 1
        elif sig.members is not None:
            converted = sig.members[value]
        else:
            converted = value
        if group is None:
            kwargs[field] = converted
        else:
            nested[group][field] = converted
    if out_of_range is not None:
        return DecodeError(spec.name, spec.frame_id, DecodeErrorKind.RANGE,
                           _format_physical(out_of_range, raw[out_of_range.signal]), stamp,
                           out_of_range.signal)
    for group_field, construct in spec.groups:
        kwargs[group_field] = construct(**nested[group_field])
    return kwargs


class Codec:
    """Stateless encoder and decoder of every frame in the DBC.

    ``db`` is a cantools database; by default the project's (``load_database()``).
    All tables are built and checked against the frame dataclasses once, here: a
    mismatch raises :class:`CodecTableError` at construction, not at the first frame.
    """

    def __init__(self, db: Any | None = None) -> None:
        database = load_database() if db is None else db
        self._database = database
        specs = [_message_spec(database, t, name, m) for t, (name, m) in FRAME_TABLE.items()]
        self._by_type: dict[type[Any], _MessageSpec] = {s.frame_type: s for s in specs}
        self._by_id: dict[int, _MessageSpec] = {s.frame_id: s for s in specs}
        unmapped = sorted(m.name for m in database.messages if m.frame_id not in self._by_id)
        if unmapped:
            msg = f"DBC messages {unmapped} have no frame type in FRAME_TABLE"
            raise CodecTableError(msg)

    @property
    def database(self) -> Any:  # cantools.database.can.Database (untyped upstream)
        """The cantools database this codec was built from."""
        return self._database

    def _spec(self, frame_type: type[Any]) -> _MessageSpec:
        try:
            return self._by_type[frame_type]
        except KeyError:
            msg = f"{frame_type!r} is not a frame type of the codec (see FRAME_TABLE)"
            raise TypeError(msg) from None

    def frame_id(self, frame_type: type[Frame]) -> int:
        """CAN id (11-bit) of the DBC message that carries ``frame_type``."""
        return self._spec(frame_type).frame_id

    def message_name(self, frame_type: type[Frame]) -> str:
        """DBC message name that carries ``frame_type``."""
        return self._spec(frame_type).name

    def cycle_time_ms(self, frame_type: type[Frame]) -> int | None:
        """Return the message's ``GenMsgCycleTime`` in ms (None if the DBC gives none)."""
        return self._spec(frame_type).cycle_time_ms

    def is_protected(self, frame_type: type[Frame]) -> bool:
        """Tell whether the message carries an E2E profile 2 CRC and counter."""
        return self._spec(frame_type).data_ids is not None

    def same_on_wire(self, a: Frame, b: Frame) -> bool:
        """Whether ``a`` and ``b`` carry the same signal values (counter and CRC aside).

        Values that differ by less than their signal's resolution encode alike: a ramp
        computed at 0.07500000000000001 s instead of 0.075 s tells the receiver nothing
        new. A value that is not finite never matches a different one.
        """
        if type(a) is not type(b):
            return False
        for _, _, field, group, is_float, _, _, to_raw in self._spec(type(a)).encode_plan:
            va = getattr(getattr(a, group) if group is not None else a, field)
            vb = getattr(getattr(b, group) if group is not None else b, field)
            if va == vb:
                continue
            if not is_float or va is None or vb is None:
                return False
            fa, fb = float(va), float(vb)
            if not (math.isfinite(fa) and math.isfinite(fb)) or to_raw(fa) != to_raw(fb):
                return False
        return True

    def encode(self, frame: Frame, counter: int = 0) -> can.Message:  # noqa: PLR0912 - one inline pass per signal: runs for every frame sent
        """Encode ``frame`` with alive counter ``counter`` (0..15) into a standard-id frame.

        Protected messages get their profile 2 CRC. Raises :class:`EncodeError` for a
        value outside the DBC range (or not finite) and for a counter outside 0..15.
        """
        spec = self._spec(type(frame))
        raw: dict[str, int | float] = {}
        for sig, name, field, group, is_float, low, high, to_raw in spec.encode_plan:
            value = getattr(getattr(frame, group) if group is not None else frame, field)
            number: float
            if value is None:
                if not sig.optional:
                    raise EncodeError(spec.name, name, value, "None for a required field")
                assert sig.sna_raw is not None  # checked at construction
                raw[name] = sig.sna_raw  # not available
                continue
            if is_float:
                number = float(value)
            elif isinstance(value, int):
                number = int(value)
            else:
                # int() would silently truncate 2.7 to 2: refuse instead.
                raise EncodeError(spec.name, name, value, "must be an int, bool or enum")
            if not low <= number <= high:  # also false for NaN
                unit = f" {sig.unit}" if sig.unit else ""
                detail = f"outside the DBC range [{low:g}, {high:g}]{unit}"
                raise EncodeError(spec.name, name, value, detail)
            raw[name] = to_raw(number)
        if spec.counter_signal is not None:
            if isinstance(counter, bool) or not 0 <= counter < e2e.COUNTER_MODULO:
                detail = f"the alive counter must be 0..{e2e.COUNTER_MODULO - 1}"
                raise EncodeError(spec.name, spec.counter_signal, counter, detail)
            assert spec.counter_to_raw is not None
            raw[spec.counter_signal] = spec.counter_to_raw(counter)
        if spec.crc_signal is not None:
            raw[spec.crc_signal] = 0  # placeholder: the CRC covers bytes 1..7 only
        try:
            # Message.encode's packing: both formats, OR-ed, as length big-endian bytes.
            packed = int.from_bytes(spec.little.pack(raw), "little")
            if spec.big is not None:
                packed |= int.from_bytes(spec.big.pack(raw), "big")
            payload = packed.to_bytes(spec.length, "big")
        except (OverflowError, ValueError, TypeError, KeyError) as exc:
            raise EncodeError(spec.name, None, raw, str(exc)) from exc
        if spec.data_ids is not None:
            crc = e2e.crc8h2f(payload, spec.data_ids[payload[e2e.COUNTER_BYTE] & e2e.COUNTER_MASK])
            payload = bytes((crc,)) + payload[e2e.CRC_BYTE + 1:]
        return can.Message(
            arbitration_id=spec.frame_id,
            is_extended_id=False,
            data=payload,
            dlc=spec.length,
        )

    def _check(self, msg: can.Message) -> _Checked | DecodeError:
        """Id, frame format, DLC and CRC checks: everything that needs no receiver state."""
        stamp = msg.timestamp
        spec = None if msg.is_extended_id or msg.is_error_frame else self._by_id.get(
            msg.arbitration_id)
        if spec is None:
            kind = "error frame" if msg.is_error_frame else (
                "extended id" if msg.is_extended_id else "id")
            detail = f"{kind} 0x{msg.arbitration_id:X} is not a frame of the database"
            return DecodeError(None, msg.arbitration_id, DecodeErrorKind.UNKNOWN_ID, detail,
                               stamp)
        fd = msg.is_fd and not spec.fd
        if fd or msg.is_remote_frame:
            reject, what = ((DecodeErrorKind.FD_FRAME, "FD frame") if fd
                            else (DecodeErrorKind.REMOTE_FRAME, "remote frame"))
            detail = f"{what} with DLC {msg.dlc} on classic message {spec.name}"
            return DecodeError(spec.name, spec.frame_id, reject, detail, stamp)
        payload = bytes(msg.data)
        if len(payload) != spec.length or msg.dlc != spec.length:
            detail = f"DLC {msg.dlc} with {len(payload)} data bytes, expected {spec.length}"
            return DecodeError(spec.name, spec.frame_id, DecodeErrorKind.DLC, detail, stamp)
        data_ids = spec.data_ids
        if data_ids is None:
            return spec, payload, None
        counter = payload[e2e.COUNTER_BYTE] & e2e.COUNTER_MASK
        crc = e2e.crc8h2f(payload, data_ids[counter])
        if payload[e2e.CRC_BYTE] != crc:
            detail = (f"CRC 0x{payload[e2e.CRC_BYTE]:02X}, expected 0x{crc:02X} "
                      f"(counter {counter}, data ID 0x{data_ids[counter]:02X})")
            return DecodeError(spec.name, spec.frame_id, DecodeErrorKind.CRC, detail, stamp,
                               spec.crc_signal)
        return spec, payload, counter

    def _decode_checked(self, checked: _Checked, stamp: float) -> DecodeResult:
        """Decode, SNA and range checks of a frame that passed :meth:`_check`."""
        spec, payload, counter = checked
        try:
            raw = _unpack_raw(spec, payload)
        except Exception:  # noqa: BLE001 - any failure of the unpacker is a malformed frame
            return DecodeError(spec.name, spec.frame_id, DecodeErrorKind.MALFORMED,
                               "unpacking failed", stamp)
        kwargs = _domain_values(spec, raw, stamp)
        if isinstance(kwargs, DecodeError):
            return kwargs
        if counter is None and spec.counter_signal is not None:
            counter = raw[spec.counter_signal]  # rolling counter of an unprotected frame
        return Decoded(spec.name, spec.frame_id, spec.construct(**kwargs), counter, stamp)

    def decode(self, msg: can.Message) -> DecodeResult:
        """Decode one received frame; never raises. ``timestamp_s`` is ``msg.timestamp``.

        Stateless: checks id, DLC, CRC, then SNA and range; no counter sequence (that
        needs history: see :class:`Receiver`).
        """
        checked = self._check(msg)
        if isinstance(checked, DecodeError):
            return checked
        return self._decode_checked(checked, msg.timestamp)


class Transmitter:
    """Stateful sender: one alive counter per message, +1 per frame, 15 wraps to 0."""

    def __init__(self, codec: Codec) -> None:
        self._codec = codec
        self._next: dict[type[Any], int] = {}

    def encode(self, frame: Frame) -> can.Message:
        """Encode ``frame`` with its message's next counter (see :meth:`Codec.encode`)."""
        frame_type = type(frame)
        counter = self._next.get(frame_type, 0)
        msg = self._codec.encode(frame, counter)
        # Advance only after a successful encode: a rejected frame was never sent.
        self._next[frame_type] = (counter + 1) % e2e.COUNTER_MODULO
        return msg


class Receiver:
    """Stateful receiver: :meth:`Codec.decode` plus the alive counter sequence check.

    ``max_delta_counter`` is the largest counter step still accepted (1..14): 2 lets
    one lost frame pass. A step of 0 is a repeated frame (``REPEATED``); a larger
    step is a sequence error (``COUNTER``). The first frame of a message, and the
    first after :meth:`reset`, is accepted with any counter. Only E2E-protected
    messages are sequence-checked. The rolling counter of an unprotected message
    (GW_Diagnostics) is reported in ``Decoded.counter`` for loggers, and gaps in it
    are not errors.

    The step is taken from the last *accepted* frame. A frame out of sequence does not
    move that reference: a replayed capture with a valid CRC would otherwise make the
    sender's next genuine frame look out of sequence, and the capture's following frame
    look like the sender. The receiver takes up a new sequence (a sender that restarted
    or lost more frames than the step allows) when two frames out of sequence with the
    old one are in sequence with each other: the second of them is accepted.
    """

    def __init__(self, codec: Codec, max_delta_counter: int = 2) -> None:
        # 15 would be indistinguishable from a step of -1 (an old frame).
        if not 1 <= max_delta_counter <= e2e.COUNTER_MODULO - 2:
            msg = f"max_delta_counter must be 1..{e2e.COUNTER_MODULO - 2}, got {max_delta_counter}"
            raise ValueError(msg)
        self._codec = codec
        self._max_delta = max_delta_counter
        self._last: dict[int, int] = {}  # CAN id -> counter of the last accepted frame
        # CAN id -> counter of the last frame out of sequence with the accepted ones
        self._stray: dict[int, int] = {}

    def receive(self, msg: can.Message) -> DecodeResult:
        """Check and decode one received frame; never raises."""
        checked = self._codec._check(msg)
        if isinstance(checked, DecodeError):
            return checked
        spec, _, counter = checked
        if counter is not None:
            frame_id = spec.frame_id
            last = self._last.get(frame_id)
            if last is not None:
                delta = e2e.counter_delta(counter, last)
                strays = frame_id in self._stray
                if delta == 0 and not strays:
                    return DecodeError(spec.name, frame_id, DecodeErrorKind.REPEATED,
                                       f"counter {counter} again", msg.timestamp,
                                       spec.counter_signal)
                # After frames out of sequence, the last accepted counter once more is
                # out of sequence too (a counter that went round), not a repetition.
                if ((delta == 0 or delta > self._max_delta)
                        and not self._continues_stray(frame_id, counter)):
                    self._stray[frame_id] = counter
                    detail = (f"counter {counter} after {last}: step {delta or 16} > "
                              f"{self._max_delta} ({(delta or 16) - 1} frames lost or "
                              "out of order)")
                    return DecodeError(spec.name, frame_id, DecodeErrorKind.COUNTER,
                                       detail, msg.timestamp, spec.counter_signal)
            self._last[frame_id] = counter
            self._stray.pop(frame_id, None)
        return self._codec._decode_checked(checked, msg.timestamp)

    def _continues_stray(self, frame_id: int, counter: int) -> bool:
        """Tell whether ``counter`` follows the last frame out of sequence within the step."""
        stray = self._stray.get(frame_id)
        return stray is not None and 1 <= e2e.counter_delta(counter, stray) <= self._max_delta

    def reset(self, frame_id: int | None = None) -> None:
        """Forget the counter history of one message (by CAN id), or of all of them."""
        if frame_id is None:
            self._last.clear()
            self._stray.clear()
        else:
            self._last.pop(frame_id, None)
            self._stray.pop(frame_id, None)
