"""Codec: typed encode/decode, E2E profile 2 protection and receive checks."""

from __future__ import annotations

import dataclasses
import math
import typing
from enum import IntEnum
from typing import Any

import can
import cantools
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc, check_profile2_crc
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.wire.codec import (
    FRAME_TABLE,
    Codec,
    CodecTableError,
    EncodeError,
    Receiver,
    Transmitter,
)
from gateway.wire.dbc import dbc_path, load_database
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import (
    AsrRequest,
    BrakeRequest,
    DriveDirection,
    EspDynamics,
    EspSteering,
    Frame,
    GatewayDiagnostics,
    GatewayFaults,
    GatewayState,
    InterventionState,
    InverterCommand,
    InverterElectrical,
    InverterMode,
    InverterState,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
    WheelSpeeds,
)

CODEC = Codec()
DB = load_database()
ASR_ID = 0xA0
ASR = AsrRequest(
    asr_request=True,
    msr_request=False,
    esp_intervention_active=True,
    torque_reduction_fast_pct=50.0,
    torque_reduct_slow_pct=75.0,
    msr_torque_pct=0.0,
)

VCU = VcuDemand(drive_direction=DriveDirection.REVERSE, brake_pedal_pressed=True,
                driver_torque_demand_nm=-80.25, accelerator_pedal_pct=12.5)
INV_CMD = InverterCommand(mode=InverterMode.TORQUE, enable=True, torque_command_nm=120.5,
                          iq_command_a=-250.0, id_command_a=-173.0,
                          motoring_torque_limit_nm=260.0, regen_torque_limit_nm=150.0)
DIAG = GatewayDiagnostics(state=GatewayState.DEGRADED,
                          faults=GatewayFaults(vcu_lost=True, monitor_trip=True,
                                               voltage_limited=True),
                          cycle_time_max_ms=12.3, cycle_overruns=4321, rx_error_count=65534)

# One example per frame type, with distinct values per field, and the raw-free physical
# value each DBC signal must carry. Written out by hand: an independent statement of
# which field lands on which signal (a swapped pair would still round-trip).
EXAMPLES: list[tuple[Frame, dict[str, float]]] = [
    (ASR, {"ASR_Request": 1, "MSR_Request": 0, "ESP_InterventionActive": 1,
           "TorqueReductionFast": 50.0, "TorqueReductSlow": 75.0, "MSR_Torque": 0.0}),
    (TorqueFeedback(asr_ack=False, msr_ack=True, intervention_state=InterventionState.LIMITED,
                    actual_torque_pct=-12.5, driver_demand_pct=25.0),
     {"ASR_Ack": 0, "MSR_Ack": 1, "InterventionState": 3, "ActualTorquePct": -12.5,
      "DriverDemandPct": 25.0}),
    (TorqueLimits(max_torque_avail_pct=87.5, min_torque_avail_pct=-37.5,
                  reference_torque_nm=260.0),
     {"MaxTorqueAvailPct": 87.5, "MinTorqueAvailPct": -37.5, "ReferenceTorque": 260.0}),
    (BrakeRequest(active=True, fl_nm=100.0, fr_nm=200.0, rl_nm=300.0, rr_nm=400.0),
     {"BrakeRequestActive": 1, "BrakeTorque_FL": 100, "BrakeTorque_FR": 200,
      "BrakeTorque_RL": 300, "BrakeTorque_RR": 400}),
    (WheelSpeeds(fl_kph=10.0, fr_kph=20.0, rl_kph=30.0, rr_kph=40.0),
     {"WheelSpeed_FL": 10.0, "WheelSpeed_FR": 20.0, "WheelSpeed_RL": 30.0,
      "WheelSpeed_RR": 40.0}),
    (EspDynamics(brake_active=True, yaw_rate_dps=-12.34, lat_accel_mps2=3.5,
                 long_accel_mps2=-2.25, brake_pressure_bar=55.5),
     {"BrakeActive": 1, "YawRate": -12.34, "LatAccel": 3.5, "LongAccel": -2.25,
      "BrakePressure": 55.5}),
    (EspSteering(steering_wheel_angle_deg=-90.5, steering_wheel_speed_dps=300.0),
     {"SteeringWheelAngle": -90.5, "SteeringWheelSpeed": 300.0}),
    (VCU,
     {"DriveDirection": 2, "BrakePedalPressed": 1, "DriverTorqueDemand": -80.25,
      "AcceleratorPedal": 12.5}),
    (INV_CMD,
     {"InverterMode": 1, "InverterEnable": 1, "TorqueCommand": 120.5, "IqCommand": -250.0,
      "IdCommand": -173.0, "MotoringTorqueLimit": 260.0, "RegenTorqueLimit": 150.0}),
    (InverterStatus(state=InverterState.RUNNING, motor_speed_rpm=-1234.0,
                    actual_torque_nm=99.75, iq_actual_a=201.5, fault_code=17),
     {"InverterState": 2, "MotorSpeed": -1234, "ActualTorque": 99.75, "IqActual": 201.5,
      "InverterFaultCode": 17}),
    (InverterElectrical(dc_voltage_v=360.5, dc_current_a=-45.5, motor_temperature_c=85.0,
                        inverter_temperature_c=-10.0, torque_available_pct=62.5),
     {"DcVoltage": 360.5, "DcCurrent": -45.5, "MotorTemperature": 85,
      "InverterTemperature": -10, "TorqueAvailablePct": 62.5}),
    (DIAG,
     {"GW_State": 2, "Fault_EspRequestLost": 0, "Fault_VcuLost": 1, "Fault_MonitorTrip": 1,
      "Fault_VoltageLimited": 1, "Fault_BusError": 0, "CycleTimeMax": 12.3,
      "CycleOverruns": 4321, "RxErrorCount": 65534}),
]
FRAME_TYPES = [type(frame) for frame, _ in EXAMPLES]
PROTECTED_TYPES = [t for t in FRAME_TYPES if CODEC.is_protected(t)]


def data_ids(name: str) -> list[int]:
    """The message's 16 data IDs, parsed here independently of the codec."""
    text = DB.get_message_by_name(name).dbc.attributes["E2EDataIDs"].value
    return [int(token, 16) for token in text.split()]


def tampered(msg: can.Message, *, fix_crc: bool = True, **raw: int) -> can.Message:
    """Copy of ``msg`` with raw signal values replaced, re-protected with cantools' own CRC."""
    message = DB.get_message_by_frame_id(msg.arbitration_id)
    values = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
    values.update(raw)
    payload = message.encode(values, scaling=False, strict=False)
    if fix_crc:
        counter = values[f"{message.name}_Counter"]
        protected = apply_profile2_crc(payload, data_ids(message.name)[counter])
        assert protected is not None
        payload = bytes(protected)
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=payload,
                       timestamp=msg.timestamp)


def asr_at(counter: int) -> can.Message:
    return CODEC.encode(ASR, counter)


def error_of(result: object) -> DecodeError:
    assert isinstance(result, DecodeError), result
    return result


def decoded_of(result: object) -> Decoded[Frame]:
    assert isinstance(result, Decoded), result
    return result


# ---- behaviour -----------------------------------------------------------------------

def test_encode_gives_standard_id_classic_frame() -> None:
    """Encoded frames have the DBC id, an 11-bit id and DLC 8."""
    msg = CODEC.encode(ASR, 5)
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, len(msg.data)) == (ASR_ID, False, 8, 8)
    assert CODEC.frame_id(AsrRequest) == ASR_ID
    assert CODEC.message_name(AsrRequest) == "ASR"


def test_same_on_wire_ignores_differences_below_a_signals_resolution() -> None:
    """Float noise below the LSB is the same frame; one LSB, an enum or NaN is not."""
    cmd = InverterCommand(mode=InverterMode.TORQUE, enable=True, torque_command_nm=10.0,
                          iq_command_a=15.384615384615383, id_command_a=0.0,
                          motoring_torque_limit_nm=235.47951807228915,
                          regen_torque_limit_nm=116.6255078836556)
    noisy = dataclasses.replace(cmd, torque_command_nm=9.999999999999995,
                                iq_command_a=15.384615384615376)
    assert cmd != noisy
    assert CODEC.same_on_wire(cmd, noisy)
    assert CODEC.encode(cmd).data == CODEC.encode(noisy).data  # what the method stands for
    one_lsb = dataclasses.replace(cmd, torque_command_nm=10.25)  # TorqueCommand: 0.25 Nm
    assert not CODEC.same_on_wire(cmd, one_lsb)
    assert not CODEC.same_on_wire(cmd, dataclasses.replace(cmd, mode=InverterMode.STANDBY))
    assert not CODEC.same_on_wire(cmd, dataclasses.replace(cmd, torque_command_nm=math.nan))
    assert not CODEC.same_on_wire(cmd, ASR)


def test_wrong_dlc_is_rejected() -> None:
    """A frame one byte short is a DLC error naming the frame."""
    msg = can.Message(arbitration_id=ASR_ID, is_extended_id=False, data=asr_at(0).data[:7])
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.message_name, err.frame_id) == (DecodeErrorKind.DLC, "ASR", ASR_ID)
    assert "DLC 7" in err.detail


def test_remote_frame_is_rejected_with_its_own_kind() -> None:
    """A remote frame on a known id is REMOTE_FRAME, naming the message, not a DLC error."""
    msg = can.Message(arbitration_id=ASR_ID, is_extended_id=False, is_remote_frame=True, dlc=8)
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.message_name, err.frame_id) == (DecodeErrorKind.REMOTE_FRAME, "ASR",
                                                          ASR_ID)
    assert "remote frame with DLC 8 on classic message ASR" in err.detail


@pytest.mark.parametrize("bitrate_switch", [False, True])
def test_fd_frame_on_a_classic_message_is_rejected(bitrate_switch: bool) -> None:
    """An FD frame with a valid classic payload, CRC and counter is FD_FRAME, not decoded."""
    msg = asr_at(4)
    msg.is_fd = True
    msg.bitrate_switch = bitrate_switch
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.message_name, err.frame_id) == (DecodeErrorKind.FD_FRAME, "ASR", ASR_ID)
    assert "FD frame with DLC 8 on classic message ASR" in err.detail


@pytest.mark.parametrize("kind", ["fd", "remote"])
def test_fd_and_remote_frames_do_not_touch_the_counter_state(kind: str) -> None:
    """The forged frame carries the next counter; the genuine frame with it still passes."""
    rx = Receiver(CODEC)
    decoded_of(rx.receive(asr_at(3)))
    forged = asr_at(4)
    if kind == "fd":
        forged.is_fd = True
    else:
        forged = can.Message(arbitration_id=ASR_ID, is_extended_id=False, is_remote_frame=True,
                             dlc=8)
    assert error_of(rx.receive(forged)).kind in {DecodeErrorKind.FD_FRAME,
                                                 DecodeErrorKind.REMOTE_FRAME}
    assert decoded_of(rx.receive(asr_at(4))).counter == 4


def test_bad_crc_is_rejected() -> None:
    """A frame whose CRC byte does not match is a CRC error on the CRC signal."""
    msg = asr_at(3)
    data = bytearray(msg.data)
    data[0] ^= 0x5A
    err = error_of(CODEC.decode(can.Message(arbitration_id=ASR_ID, is_extended_id=False,
                                            data=data)))
    assert (err.kind, err.signal) == (DecodeErrorKind.CRC, "ASR_CRC")


def test_counter_jump_is_rejected_then_resynchronised() -> None:
    """A step of 3 with max delta 2 is a COUNTER error; the next frame in sequence passes."""
    rx = Receiver(CODEC, max_delta_counter=2)
    decoded_of(rx.receive(asr_at(0)))
    err = error_of(rx.receive(asr_at(3)))
    assert (err.kind, err.signal) == (DecodeErrorKind.COUNTER, "ASR_Counter")
    assert "counter 3 after 0" in err.detail
    assert decoded_of(rx.receive(asr_at(4))).counter == 4


def test_a_frame_out_of_sequence_does_not_move_the_reference() -> None:
    """A replayed capture with a wrong counter does not make the sender's next frame an
    error, nor the capture's following frame the sender (found by tests/fuzz)."""
    rx = Receiver(CODEC, max_delta_counter=2)
    decoded_of(rx.receive(asr_at(13)))
    assert error_of(rx.receive(asr_at(2))).kind is DecodeErrorKind.COUNTER  # the replay
    assert decoded_of(rx.receive(asr_at(14))).counter == 14  # the sender, in sequence
    assert decoded_of(rx.receive(asr_at(15))).counter == 15


def test_two_frames_in_sequence_with_each_other_take_up_a_new_sequence() -> None:
    """A sender that restarted: its first frame is an error, its second is accepted."""
    rx = Receiver(CODEC, max_delta_counter=2)
    decoded_of(rx.receive(asr_at(0)))
    assert error_of(rx.receive(asr_at(8))).kind is DecodeErrorKind.COUNTER
    assert error_of(rx.receive(asr_at(12))).kind is DecodeErrorKind.COUNTER  # not after 8
    assert decoded_of(rx.receive(asr_at(13))).counter == 13  # after 12: taken up
    assert decoded_of(rx.receive(asr_at(14))).counter == 14


def test_a_counter_that_jumps_is_judged_against_the_last_accepted_one() -> None:
    """A sender whose counter jumps by 5: each frame is a COUNTER error (never REPEATED,
    also when it comes round to the accepted counter) unless it lands within the step of
    the last accepted frame; then it is in sequence and taken."""
    rx = Receiver(CODEC, max_delta_counter=2)
    decoded_of(rx.receive(asr_at(3)))
    last, taken, kinds = 3, [], set()
    for k in range(1, 33):
        counter = (3 + 5 * k) % 16
        result = rx.receive(asr_at(counter))
        if 1 <= (counter - last) % 16 <= 2:
            assert decoded_of(result).counter == counter
            last = counter
            taken.append(counter)
        else:
            kinds.add(error_of(result).kind)
    assert kinds == {DecodeErrorKind.COUNTER}
    assert taken == [5, 7, 9]  # every tenth frame lands two steps after the last one taken


def test_one_lost_frame_is_accepted() -> None:
    """A step of 2 (one frame lost) is within max delta 2."""
    rx = Receiver(CODEC)
    decoded_of(rx.receive(asr_at(7)))
    assert decoded_of(rx.receive(asr_at(9))).counter == 9


def test_repeated_counter_is_rejected() -> None:
    """The same counter twice in a row is REPEATED."""
    rx = Receiver(CODEC)
    decoded_of(rx.receive(asr_at(5)))
    assert error_of(rx.receive(asr_at(5))).kind is DecodeErrorKind.REPEATED


def test_counter_wrap_15_to_0_is_in_sequence() -> None:
    """15 -> 0 is a step of 1, not a jump."""
    rx = Receiver(CODEC, max_delta_counter=1)
    decoded_of(rx.receive(asr_at(15)))
    assert decoded_of(rx.receive(asr_at(0))).counter == 0


def test_old_frame_is_a_counter_error() -> None:
    """A counter one behind (step 15) is out of sequence for every allowed max delta."""
    rx = Receiver(CODEC, max_delta_counter=14)
    decoded_of(rx.receive(asr_at(4)))
    assert error_of(rx.receive(asr_at(3))).kind is DecodeErrorKind.COUNTER


def test_first_frame_accepts_any_counter() -> None:
    """With no history the first frame's counter is taken as is."""
    assert decoded_of(Receiver(CODEC).receive(asr_at(11))).counter == 11


def test_reset_forgets_counter_history() -> None:
    """After reset() of the frame (or of all frames) a jump is accepted."""
    rx = Receiver(CODEC)
    decoded_of(rx.receive(asr_at(0)))
    rx.reset(ASR_ID)
    decoded_of(rx.receive(asr_at(8)))
    rx.reset()
    decoded_of(rx.receive(asr_at(1)))
    rx.reset(0x7FF)  # unknown ids are ignored
    assert error_of(rx.receive(asr_at(1))).kind is DecodeErrorKind.REPEATED


def test_receiver_states_are_per_message() -> None:
    """The counter of one message does not affect another message's sequence."""
    rx = Receiver(CODEC)
    vcu = VCU
    decoded_of(rx.receive(asr_at(0)))
    decoded_of(rx.receive(CODEC.encode(vcu, 9)))
    decoded_of(rx.receive(asr_at(1)))
    decoded_of(rx.receive(CODEC.encode(vcu, 10)))


def test_corrupted_frame_does_not_resynchronise_counter() -> None:
    """A frame failing the CRC leaves the counter state as it was."""
    rx = Receiver(CODEC)
    decoded_of(rx.receive(asr_at(0)))
    assert error_of(rx.receive(tampered(asr_at(9), fix_crc=False, ASR_Request=0))).kind is (
        DecodeErrorKind.CRC)
    assert decoded_of(rx.receive(asr_at(1))).counter == 1


def test_sna_frame_advances_counter() -> None:
    """A frame with valid E2E but an SNA value still moves the expected counter on."""
    rx = Receiver(CODEC, max_delta_counter=2)
    decoded_of(rx.receive(asr_at(0)))
    assert error_of(rx.receive(tampered(asr_at(1), TorqueReductSlow=0x1FF))).kind is (
        DecodeErrorKind.SNA)
    # From 1 a step of 2 is fine; had the SNA frame not counted, 0 -> 3 would be a jump.
    decoded_of(rx.receive(asr_at(3)))


def test_sna_value_is_rejected() -> None:
    """A raw value equal to the VAL_ SNA entry is an SNA error naming the signal."""
    err = error_of(CODEC.decode(tampered(asr_at(2), TorqueReductionFast=0x1FF)))
    assert (err.kind, err.signal) == (DecodeErrorKind.SNA, "TorqueReductionFast")


def test_enum_sna_is_rejected() -> None:
    """An enum signal at its SNA raw value is SNA, not a crash on the enum."""
    msg = tampered(CODEC.encode(VCU, 0), DriveDirection=3)
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.signal) == (DecodeErrorKind.SNA, "DriveDirection")


def test_out_of_range_value_is_rejected() -> None:
    """A raw value whose physical value exceeds the DBC max is a RANGE error with the value."""
    err = error_of(CODEC.decode(tampered(asr_at(2), TorqueReductSlow=300)))  # 117.19 %
    assert (err.kind, err.signal) == (DecodeErrorKind.RANGE, "TorqueReductSlow")
    assert "117.188 %" in err.detail
    assert "[0, 100] %" in err.detail


@pytest.mark.parametrize(("raw", "shown"), [(800, "112.5 %"), (255, "-100.391 %"), (0, "-200 %")])
def test_msr_torque_outside_plus_minus_100_pct_is_rejected(raw: int, shown: str) -> None:
    """MSR_Torque is signed -100..100 %: raw values beyond either end are RANGE errors."""
    err = error_of(CODEC.decode(tampered(asr_at(2), MSR_Torque=raw)))
    assert (err.kind, err.signal) == (DecodeErrorKind.RANGE, "MSR_Torque")
    assert shown in err.detail
    assert "[-100, 100] %" in err.detail


@pytest.mark.parametrize("pct", [-100.0, -54.296875, -0.390625, 0.0, 29.296875, 100.0])
def test_negative_msr_floor_round_trips_with_a_valid_crc(pct: float) -> None:
    """A partial regen limit (negative MSR_Torque) encodes as cantools does, CRC included."""
    frame = dataclasses.replace(ASR, asr_request=False, msr_request=True, msr_torque_pct=pct)
    msg = CODEC.encode(frame, 6)
    message = DB.get_message_by_name("ASR")
    values = {"ASR_Counter": 6, "ASR_CRC": 0, "ASR_Request": 0, "MSR_Request": 1,
              "ESP_InterventionActive": 1, "TorqueReductionFast": 50.0,
              "TorqueReductSlow": 75.0, "MSR_Torque": pct}
    reference = apply_profile2_crc(message.encode(values, strict=True), data_ids("ASR")[6])
    assert reference is not None
    assert bytes(msg.data) == bytes(reference)
    assert check_profile2_crc(bytes(msg.data), data_ids("ASR")[6])
    assert message.decode(bytes(msg.data))["MSR_Torque"] == pct
    got = decoded_of(CODEC.decode(msg)).frame
    assert isinstance(got, AsrRequest)
    assert got.msr_torque_pct == pct


def test_enum_value_outside_range_is_rejected() -> None:
    """InverterMode raw 2 is neither a mode nor SNA: a RANGE error."""
    msg = tampered(CODEC.encode(INV_CMD, 0), InverterMode=2)
    assert error_of(CODEC.decode(msg)).kind is DecodeErrorKind.RANGE


def test_sna_is_reported_before_range() -> None:
    """With a range error in one signal and SNA in a later one, SNA wins (check order)."""
    msg = tampered(asr_at(2), TorqueReductionFast=300, MSR_Torque=0x3FF)
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.signal) == (DecodeErrorKind.SNA, "MSR_Torque")


def test_crc_is_checked_before_content() -> None:
    """A corrupted frame with an SNA value reports the CRC, not the SNA."""
    msg = tampered(asr_at(2), fix_crc=False, TorqueReductionFast=0x1FF)
    assert error_of(CODEC.decode(msg)).kind is DecodeErrorKind.CRC


def test_unknown_id_is_rejected() -> None:
    """An id not in the DBC is UNKNOWN_ID with no message name."""
    msg = can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8))
    err = error_of(CODEC.decode(msg))
    assert (err.kind, err.message_name, err.frame_id) == (DecodeErrorKind.UNKNOWN_ID, None, 0x123)


def test_extended_id_is_unknown() -> None:
    """A 29-bit frame with a DBC message's number is a different frame: UNKNOWN_ID."""
    msg = asr_at(0)
    msg.is_extended_id = True
    assert error_of(CODEC.decode(msg)).kind is DecodeErrorKind.UNKNOWN_ID


def test_error_describes_frame_signal_and_reason() -> None:
    """describe() names the frame, its id, the signal, the reason and the raw value."""
    err = error_of(CODEC.decode(tampered(asr_at(2), TorqueReductionFast=0x1FF)))
    text = err.describe()
    for part in ("ASR", "0x0A0", "TorqueReductionFast", "SNA", "0x1FF"):
        assert part in text


def test_decode_is_stateless_and_keeps_timestamp() -> None:
    """Codec.decode accepts the same frame twice and passes the receive time through."""
    msg = asr_at(4)
    msg.timestamp = 12.345
    first, second = decoded_of(CODEC.decode(msg)), decoded_of(CODEC.decode(msg))
    assert first == second
    assert first.timestamp_s == 12.345
    assert error_of(CODEC.decode(tampered(msg, MSR_Torque=0x3FF))).timestamp_s == 12.345


def test_transmitter_counts_and_wraps_per_message() -> None:
    """Each message's counter runs 0..15 and wraps to 0, independently of other messages."""
    tx = Transmitter(CODEC)
    counters = []
    for _ in range(18):
        counters.append(tx.encode(ASR).data[1] & 0x0F)
        tx.encode(VCU)
    assert counters == [*range(16), 0, 1]
    assert tx.encode(INV_CMD).data[1] & 0x0F == 0


def test_transmitter_stream_passes_receiver() -> None:
    """Frames from a Transmitter are accepted by a Receiver through several wraps."""
    tx, rx = Transmitter(CODEC), Receiver(CODEC, max_delta_counter=1)
    for _ in range(40):
        assert decoded_of(rx.receive(tx.encode(ASR))).frame == ASR


def test_unprotected_frame_counter_is_reported_not_checked() -> None:
    """GW_Diagnostics (no E2E) reports its rolling counter and accepts gaps in it."""
    rx = Receiver(CODEC)
    diag = DIAG
    assert decoded_of(rx.receive(CODEC.encode(diag, 3))).counter == 3
    assert decoded_of(rx.receive(CODEC.encode(diag, 9))).counter == 9


def test_encode_out_of_range_raises_with_details() -> None:
    """Encoding a value outside the DBC range raises naming message, signal, value, range."""
    frame = dataclasses.replace(ASR, torque_reduction_fast_pct=100.5)
    with pytest.raises(EncodeError, match=r"ASR signal TorqueReductionFast = 100\.5.*\[0, 100\] %"):
        CODEC.encode(frame)


def test_encode_nan_raises() -> None:
    """A NaN is never encoded (it would otherwise pass every < and > comparison)."""
    frame = dataclasses.replace(INV_CMD, torque_command_nm=math.nan)
    with pytest.raises(EncodeError, match="TorqueCommand"):
        CODEC.encode(frame)


@pytest.mark.parametrize("id_a", [-500.0, -239.0, -1.0, 0.0])
def test_field_weakening_current_round_trips_with_a_valid_crc(id_a: float) -> None:
    """IdCommand carries i_d over its whole range (-500..0 A) beside the other signals."""
    frame = dataclasses.replace(INV_CMD, id_command_a=id_a)
    msg = CODEC.encode(frame, 11)
    assert check_profile2_crc(bytes(msg.data), data_ids("GW_InverterCommand")[11])
    assert DB.get_message_by_name("GW_InverterCommand").decode(bytes(msg.data))[
        "IdCommand"] == id_a
    assert decoded_of(CODEC.decode(msg)).frame == frame


@pytest.mark.parametrize("id_a", [1.0, -501.0])
def test_field_weakening_current_outside_its_range_is_refused(id_a: float) -> None:
    """A positive i_d (it would strengthen the field) or one beyond -500 A is not encoded."""
    with pytest.raises(EncodeError, match="IdCommand"):
        CODEC.encode(dataclasses.replace(INV_CMD, id_command_a=id_a))


def test_encode_refuses_a_float_for_an_int_field() -> None:
    """A fractional fault code is refused rather than truncated."""
    status = InverterStatus(state=InverterState.FAULT, motor_speed_rpm=0.0, actual_torque_nm=0.0,
                            iq_actual_a=0.0, fault_code=2.7)  # type: ignore[arg-type]
    with pytest.raises(EncodeError, match="InverterFaultCode"):
        CODEC.encode(status)


@pytest.mark.parametrize("counter", [-1, 16])
def test_encode_bad_counter_raises(counter: int) -> None:
    """An alive counter outside 0..15 is an EncodeError on the counter signal."""
    with pytest.raises(EncodeError, match="ASR_Counter"):
        CODEC.encode(ASR, counter)


def test_unknown_frame_type_raises() -> None:
    """Asking for a type that is not a frame is a TypeError naming the type."""
    with pytest.raises(TypeError, match="GatewayFaults"):
        CODEC.frame_id(GatewayFaults)  # type: ignore[arg-type]


def test_receiver_rejects_ambiguous_max_delta() -> None:
    """max_delta_counter must leave room to tell an old frame from a new one."""
    with pytest.raises(ValueError, match="max_delta_counter"):
        Receiver(CODEC, max_delta_counter=15)
    with pytest.raises(ValueError, match="max_delta_counter"):
        Receiver(CODEC, max_delta_counter=0)


def test_codec_rejects_a_database_that_does_not_match_the_frames() -> None:
    """A renamed DBC signal fails loudly at construction, naming it."""
    text = dbc_path().read_text().replace("TorqueReductSlow", "TorqueReductSlowX")
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    with pytest.raises(CodecTableError, match="TorqueReductSlow"):
        Codec(db)


def test_codec_rejects_an_off_grid_range_bound() -> None:
    """A DBC max that is not on the signal's raw grid is refused (encode could overflow it)."""
    text = dbc_path().read_text().replace(
        'TorqueReductSlow : 25|9@1+ (0.390625,0) [0|100]',
        'TorqueReductSlow : 25|9@1+ (0.390625,0) [0|99.9]')
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    with pytest.raises(CodecTableError, match=r"99\.9 of TorqueReductSlow"):
        Codec(db)


@pytest.mark.parametrize(("frame", "expected"), EXAMPLES, ids=[t.__name__ for t in FRAME_TYPES])
def test_fields_land_on_their_signals(frame: Frame, expected: dict[str, float]) -> None:
    """Bare cantools reads each field's value from the DBC signal it is meant for."""
    msg = CODEC.encode(frame, 6)
    signals = DB.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
    for name, value in expected.items():
        assert signals[name] == pytest.approx(value, abs=1e-9), name
    # Decoding and encoding again reproduces the bytes: the mapping is the same both ways.
    assert CODEC.encode(decoded_of(CODEC.decode(msg)).frame, 6).data == msg.data


@pytest.mark.parametrize("frame_type", PROTECTED_TYPES, ids=lambda t: t.__name__)
def test_crc_verifies_with_cantools_check_profile2_crc(frame_type: type[Frame]) -> None:
    """Our bytes verify with cantools' own profile 2 check at every counter value."""
    frame = next(f for f, _ in EXAMPLES if type(f) is frame_type)
    ids = data_ids(CODEC.message_name(frame_type))
    for counter in range(16):
        payload = bytes(CODEC.encode(frame, counter).data)
        assert payload[1] & 0x0F == counter
        assert check_profile2_crc(payload, ids[counter]) is True
        assert check_profile2_crc(payload, ids[(counter + 1) % 16]) is False


# ---- properties ----------------------------------------------------------------------

def _field_strategies(owner: type[Any], signals: dict[str, Any], prefix: str = "") -> dict[
        str, st.SearchStrategy[Any]]:
    """Strategies for every field of ``owner`` over the full DBC range of its signal."""
    message_signals: dict[str, st.SearchStrategy[Any]] = {}
    for field in dataclasses.fields(owner):
        hint = typing.get_type_hints(owner)[field.name]
        path = f"{prefix}{field.name}"
        if isinstance(hint, type) and dataclasses.is_dataclass(hint):
            sub = _field_strategies(hint, signals, f"{path}.")
            message_signals[field.name] = st.builds(hint, **sub)
            continue
        signal = signals[path]
        if hint is bool:
            message_signals[field.name] = st.booleans()
        elif isinstance(hint, type) and issubclass(hint, IntEnum):
            message_signals[field.name] = st.sampled_from(list(hint))
        elif hint is int:
            message_signals[field.name] = st.integers(int(signal.minimum), int(signal.maximum))
        else:
            message_signals[field.name] = st.floats(signal.minimum, signal.maximum)
    return message_signals


def frames_of(frame_type: type[Frame]) -> st.SearchStrategy[Any]:
    """Frames of ``frame_type`` with every field drawn over its full signal range."""
    name, mapping = FRAME_TABLE[frame_type]
    message = DB.get_message_by_name(name)
    signals = {path: message.get_signal_by_name(sig) for path, sig in mapping}
    return st.builds(frame_type, **_field_strategies(frame_type, signals))


@pytest.mark.parametrize("frame_type", FRAME_TYPES, ids=lambda t: t.__name__)
@given(data=st.data(), counter=st.integers(0, 15))
def test_round_trip_every_frame_over_full_ranges(frame_type: type[Frame], data: st.DataObject,
                                                 counter: int) -> None:
    """encode -> decode returns every field to within half a bit, and the counter exactly."""
    frame = data.draw(frames_of(frame_type))
    name, mapping = FRAME_TABLE[frame_type]
    message = DB.get_message_by_name(name)
    result = decoded_of(CODEC.decode(CODEC.encode(frame, counter)))
    assert result.counter == counter
    assert type(result.frame) is frame_type
    sent, got = dataclasses.asdict(frame), dataclasses.asdict(result.frame)
    for path, sig_name in mapping:
        signal = message.get_signal_by_name(sig_name)
        group, _, field = path.rpartition(".")
        a, b = (sent[group][field], got[group][field]) if group else (sent[field], got[field])
        if isinstance(a, float):
            assert abs(a - b) <= signal.scale / 2 * (1 + 1e-9), (sig_name, a, b)
            assert signal.minimum <= b <= signal.maximum
        else:
            assert a == b
            assert type(a) is type(b)


@pytest.mark.parametrize("frame_type", PROTECTED_TYPES, ids=lambda t: t.__name__)
@settings(max_examples=8)
@given(data=st.data(), counter=st.integers(0, 15))
def test_every_single_bit_flip_is_detected(frame_type: type[Frame], data: st.DataObject,
                                           counter: int) -> None:
    """Flipping any one of the 64 bits of a protected frame never decodes to a value."""
    msg = CODEC.encode(data.draw(frames_of(frame_type)), counter)
    for bit in range(64):
        flipped = bytearray(msg.data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        result = CODEC.decode(can.Message(arbitration_id=msg.arbitration_id,
                                          is_extended_id=False, data=flipped))
        assert isinstance(result, DecodeError), (bit, result)


@pytest.mark.parametrize("frame_type", PROTECTED_TYPES, ids=lambda t: t.__name__)
def test_every_counter_bit_flip_is_detected_at_every_counter(frame_type: type[Frame]) -> None:
    """At all 16 counters, each bit flip is a CRC error: no data-ID pair cancels a flip."""
    frame = next(f for f, _ in EXAMPLES if type(f) is frame_type)
    for counter in range(16):
        msg = CODEC.encode(frame, counter)
        for bit in range(64):
            flipped = bytearray(msg.data)
            flipped[bit // 8] ^= 1 << (bit % 8)
            result = CODEC.decode(can.Message(arbitration_id=msg.arbitration_id,
                                              is_extended_id=False, data=flipped))
            assert error_of(result).kind is DecodeErrorKind.CRC, (counter, bit)


def test_fault_bits_follow_the_dbc_bit_order() -> None:
    """GatewayFaults.as_bits: bit i is the i-th Fault_ signal of GW_Diagnostics."""
    msg = load_database().get_message_by_name("GW_Diagnostics")
    fault_signals = sorted((s for s in msg.signals if s.name.startswith("Fault_")),
                           key=lambda s: s.start)
    names = [f.name for f in dataclasses.fields(GatewayFaults)]
    assert len(fault_signals) == len(names)
    first = fault_signals[0].start
    for name, signal in zip(names, fault_signals, strict=True):
        bits = GatewayFaults(**{name: True}).as_bits()
        assert bits == 1 << (signal.start - first), (name, signal.name)
    assert GatewayFaults().as_bits() == 0
    assert GatewayFaults(vcu_lost=True, monitor_trip=True).as_bits() == 0b10000100
