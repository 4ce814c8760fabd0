"""Receive supervision: freshness, error window, recovery, plausibility, arrival rate."""

from __future__ import annotations

import itertools
from dataclasses import replace

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import GatewayConfig, SupervisionConfig
from gateway.core import CoreOutput, EventKind
from gateway.core.supervision import (
    ERROR_WINDOW_FRAMES,
    FRESHNESS_JITTER_CYCLES,
    RX_ERROR_COUNT_MAX,
    SENDER_CLOCK_TOLERANCE,
    Channel,
    LossReason,
    Supervision,
    merge_asr,
)
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    EspSteering,
    GatewayState,
    InterventionState,
    InverterState,
    InverterStatus,
    VcuDemand,
)
from tests.core.rig import CYCLE_S, NO_REQUEST, Rig, asr, decoded, msr, rejected

CFG = SupervisionConfig()
TIMES = dict.fromkeys(("ASR", "VCU_Demand", "INV_Status", "INV_Electrical"), 0.01)
BOUND = CFG.error_bound
N_GOOD = CFG.recovery_good_frames


def valid_channel() -> tuple[Channel, float]:
    """A channel that has become valid, and the time of its last frame."""
    ch = Channel("ASR", 0.035, BOUND, N_GOOD)
    t = 0.0
    for _ in range(N_GOOD):
        t += 0.01
        ch.accept(NO_REQUEST, t)
    assert ch.valid
    return ch, t


def test_starts_lost_as_never_received() -> None:
    """Before the first frames a sender counts as lost."""
    ch = Channel("ASR", 0.035, BOUND, N_GOOD)
    assert ch.lost
    assert ch.reason is LossReason.NEVER_RECEIVED


def test_valid_after_recovery_good_frames() -> None:
    """Exactly recovery_good_frames accepted frames in a row make it valid."""
    ch = Channel("ASR", 0.035, BOUND, N_GOOD)
    for i in range(N_GOOD - 1):
        ch.accept(NO_REQUEST, 0.01 * (i + 1))
        assert ch.lost
    ch.accept(NO_REQUEST, 0.01 * N_GOOD)
    assert ch.valid
    assert ch.ever_valid


def test_timeout_uses_cycles_plus_jitter_allowance() -> None:
    """ESP timeout: (3 + 0.5) cycles of 10 ms; 35 ms old is still fresh, older is lost."""
    sup = Supervision(CFG, TIMES)
    assert sup.asr.timeout_s == pytest.approx((CFG.esp_timeout_cycles + FRESHNESS_JITTER_CYCLES)
                                              * 0.01)
    ch, t = valid_channel()
    ch.check_fresh(t + 0.035)
    assert ch.valid
    ch.check_fresh(t + 0.0351)
    assert ch.lost
    assert ch.reason is LossReason.TIMEOUT


def test_errors_within_bound_are_tolerated() -> None:
    """Up to error_bound rejected frames in the window keep the sender valid."""
    ch, _ = valid_channel()
    for _ in range(BOUND):
        ch.reject(implausible=False, why="crc")
    assert ch.valid
    assert ch.errors_in_window() == BOUND


def test_errors_past_bound_mean_lost() -> None:
    """One more rejected frame than error_bound in the window: the sender is lost."""
    ch, _ = valid_channel()
    for _ in range(BOUND + 1):
        ch.reject(implausible=False, why="crc")
    assert ch.lost
    assert ch.reason is LossReason.ERRORS


def test_errors_leave_the_window() -> None:
    """Old errors drop out after ERROR_WINDOW_FRAMES good frames: sporadic errors never add up."""
    ch, t = valid_channel()
    for _ in range(50):
        for _ in range(BOUND):
            ch.reject(implausible=False, why="crc")
        for _ in range(ERROR_WINDOW_FRAMES):
            t += 0.01
            ch.accept(NO_REQUEST, t)
    assert ch.valid


def test_a_rejected_frame_restarts_the_recovery_count() -> None:
    """Recovery needs N good frames in a row; an error in between starts over."""
    ch = Channel("ASR", 0.035, BOUND, N_GOOD)
    t = 0.0
    for _ in range(N_GOOD - 1):
        t += 0.01
        ch.accept(NO_REQUEST, t)
    ch.reject(implausible=False, why="counter")
    for _ in range(N_GOOD - 1):
        t += 0.01
        ch.accept(NO_REQUEST, t)
    assert ch.lost
    t += 0.01
    ch.accept(NO_REQUEST, t)
    assert ch.valid


def test_good_frames_too_far_apart_are_not_in_a_row() -> None:
    """Frames spaced wider than the timeout never add up to a recovery."""
    ch = Channel("ASR", 0.035, BOUND, N_GOOD)
    for i in range(3 * N_GOOD):
        ch.accept(NO_REQUEST, 0.05 * i)
    assert ch.lost


def test_implausible_frames_mark_invalid_while_in_window() -> None:
    """An implausible frame sets ``invalid`` until it has left the error window."""
    ch, t = valid_channel()
    ch.reject(implausible=True, why="range")
    assert ch.invalid
    for _ in range(ERROR_WINDOW_FRAMES - 1):
        t += 0.01
        ch.accept(NO_REQUEST, t)
    assert ch.invalid
    ch.accept(NO_REQUEST, t + 0.01)
    assert not ch.invalid


def test_rejected_frames_do_not_refresh_freshness() -> None:
    """Only accepted frames count for freshness: a stream of bad frames times out."""
    ch, t = valid_channel()
    ch.reject(implausible=True, why="sna")
    ch.check_fresh(t + 0.04)
    assert ch.lost


def test_record_counts_every_rejection() -> None:
    """RxErrorCount counts rejections of supervised and unknown frames alike."""
    sup = Supervision(CFG, TIMES)
    sup.record(rejected("ASR", DecodeErrorKind.CRC), 0.0)
    sup.record(rejected(None, DecodeErrorKind.UNKNOWN_ID), 0.0)
    sup.record(rejected("ESP_WheelSpeeds", DecodeErrorKind.CRC), 0.0)
    assert sup.rx_error_count == 3
    assert sup.asr.rejected_total == 1


def test_rx_error_count_saturates() -> None:
    """The counter stops below the DBC's SNA value."""
    sup = Supervision(CFG, TIMES)
    sup.rx_error_count = RX_ERROR_COUNT_MAX
    sup.record(rejected("ASR", DecodeErrorKind.CRC), 0.0)
    assert sup.rx_error_count == RX_ERROR_COUNT_MAX


@pytest.mark.parametrize(("kind", "implausible"), [
    (DecodeErrorKind.SNA, True), (DecodeErrorKind.RANGE, True), (DecodeErrorKind.CRC, False),
    (DecodeErrorKind.COUNTER, False), (DecodeErrorKind.REPEATED, False),
    (DecodeErrorKind.DLC, False), (DecodeErrorKind.MALFORMED, False),
])
def test_error_kinds_are_classified(kind: DecodeErrorKind, implausible: bool) -> None:
    """SNA and range errors are implausible content; the rest are E2E/transport errors."""
    sup = Supervision(CFG, TIMES)
    sup.record(rejected("VCU_Demand", kind), 0.0)
    assert sup.vcu.invalid is implausible
    assert sup.vcu.errors_in_window() == 1


def test_asr_and_msr_together_is_implausible() -> None:
    """An ASR frame requesting reduction and increase at once is discarded and counted."""
    sup = Supervision(CFG, TIMES)
    both = replace(asr(50.0, 50.0), msr_request=True, msr_torque_pct=10.0)
    sup.record(decoded("ASR", both), 0.0)
    assert sup.asr.invalid
    assert sup.asr.frame is None
    assert sup.rx_error_count == 1


def test_frame_of_the_wrong_type_is_rejected() -> None:
    """A decoded frame whose type does not fit its message name counts as malformed."""
    sup = Supervision(CFG, TIMES)
    sup.record(decoded("VCU_Demand", NO_REQUEST), 0.0)
    assert sup.vcu.frame is None
    assert sup.vcu.errors_in_window() == 1
    assert not sup.vcu.invalid


def test_unsupervised_frames_are_ignored() -> None:
    """Frames the core does not supervise touch no channel."""
    sup = Supervision(CFG, TIMES)
    steering = EspSteering(steering_wheel_angle_deg=10.0, steering_wheel_speed_dps=0.0)
    assert sup.record(Decoded("ESP_Steering", 0xB2, steering, 0, 0.0), 0.0) is None
    assert sup.rx_error_count == 0


def test_inverter_fault_latches_until_n_clean_frames() -> None:
    """A reported inverter fault clears only after recovery_good_frames fault-free frames."""
    sup = Supervision(CFG, TIMES)
    bad = InverterStatus(InverterState.FAULT, 0.0, 0.0, 0.0, 7)
    good = InverterStatus(InverterState.READY, 0.0, 0.0, 0.0, 0)
    sup.record(decoded("INV_Status", bad), 0.0)
    assert sup.inverter_fault_reported
    for i in range(N_GOOD - 1):
        sup.record(decoded("INV_Status", good), 0.01 * (i + 1))
        assert sup.inverter_fault_reported
    sup.record(decoded("INV_Status", good), 0.01 * N_GOOD)
    assert not sup.inverter_fault_reported


def test_fault_code_alone_is_a_reported_fault() -> None:
    """A non-zero fault code counts even when the state says RUNNING."""
    sup = Supervision(CFG, TIMES)
    sup.record(decoded("INV_Status", InverterStatus(InverterState.RUNNING, 0.0, 0.0, 0.0, 3)),
               0.0)
    assert sup.inverter_fault_reported


# ----------------------------------------------------------------- arrival rate

VCU_FRAME = VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=150.0, accelerator_pedal_pct=50.0)


def valid_supervision() -> tuple[Supervision, float]:
    """Supervision with ASR and VCU_Demand valid after 0.1 s of 10 ms frames; the last time."""
    sup = Supervision(CFG, TIMES)
    t = 0.0
    for _ in range(10):
        t = round(t + CYCLE_S, 9)
        sup.record(decoded("ASR", NO_REQUEST), t)
        sup.record(decoded("VCU_Demand", VCU_FRAME), t)
    assert sup.asr.valid
    assert sup.vcu.valid
    return sup, t


def test_three_frames_within_one_cycle_are_a_flood() -> None:
    """Two frames in one cycle may be jitter; a third is more than the sender sends."""
    sup, t = valid_supervision()
    count = sup.rx_error_count
    sup.record(decoded("VCU_Demand", VCU_FRAME), t + 0.010)
    sup.record(decoded("VCU_Demand", VCU_FRAME), t + 0.0105)
    assert sup.vcu.valid
    replayed = replace(VCU_FRAME, driver_torque_demand_nm=250.0)
    sup.record(decoded("VCU_Demand", replayed), t + 0.011)
    assert sup.vcu.lost
    assert sup.vcu.reason is LossReason.FLOOD
    assert sup.vcu.frame == VCU_FRAME  # the excess frame is not taken
    assert sup.rx_error_count == count + 1
    assert "3 frames within 1 ms" in sup.vcu.last_reject


def test_a_steady_excess_rate_is_a_flood() -> None:
    """Frames every 8 ms never put three into one cycle; the ten-cycle window sees them."""
    sup, t = valid_supervision()
    lost_after = None
    for i in range(1, 30):
        sup.record(decoded("VCU_Demand", VCU_FRAME), t + 0.008 * i)
        if sup.vcu.lost:
            lost_after = i
            break
    assert lost_after is not None
    assert lost_after <= 12
    assert sup.vcu.reason is LossReason.FLOOD


@settings(max_examples=60, deadline=None)
@given(delays=st.lists(st.floats(0.0, 1.0), min_size=200, max_size=200),
       clock=st.floats(-0.015, 0.015))
def test_a_sender_delayed_up_to_one_cycle_is_never_a_flood(delays: list[float],
                                                          clock: float) -> None:
    """Each frame up to one cycle late, on a clock 1.5 % off: never a flood, never lost."""
    sup = Supervision(CFG, TIMES)
    period_s = CYCLE_S * (1.0 + clock)
    t = 0.0
    for i, delay in enumerate(delays):
        t = max(t, (i + 1) * period_s + delay * CYCLE_S)  # one sender's frames stay in order
        sup.record(decoded("ASR", asr(30.0, 30.0)), t)
        sup.record(decoded("VCU_Demand", VCU_FRAME), t)
        if i >= N_GOOD:
            assert sup.asr.valid
            assert sup.vcu.valid
        assert not sup.asr.flooded
        assert not sup.asr.invalid
    assert sup.rx_error_count == 0


def test_good_frames_must_be_spread_over_time_to_recover() -> None:
    """N good frames in a row are not enough when they came faster than the sender sends."""
    ch, t = valid_channel()
    ch.check_fresh(t + 0.1)
    assert ch.lost
    t += 0.1
    for _ in range(N_GOOD):  # 5 ms apart: within the rate, but 20 ms for 5 frames
        t += 0.005
        ch.accept(NO_REQUEST, t)
    assert ch.lost
    first_s = t - 0.005 * (N_GOOD - 1)
    for _ in range(20):
        t += 0.005
        assert ch.accept(NO_REQUEST, t)
        if ch.valid:
            break
    assert ch.valid
    assert t - first_s >= ch.recovery_s
    assert ch.recovery_s == pytest.approx(
        (N_GOOD - 1) * 0.01 * (1 - SENDER_CLOCK_TOLERANCE) - FRESHNESS_JITTER_CYCLES * 0.01)


def test_a_burst_of_good_frames_cannot_recover_a_lost_channel() -> None:
    """After a timeout, 3 x recovery_good_frames frames within 1 ms leave the sender lost."""
    sup, t = valid_supervision()
    sup.check_fresh(t + 0.1)
    assert sup.vcu.lost
    for i in range(3 * N_GOOD):
        sup.record(decoded("VCU_Demand", VCU_FRAME), t + 0.1 + i * 1e-4)
    assert sup.vcu.lost


def test_a_flood_ends_by_time_with_good_traffic() -> None:
    """After a flood the sender needs about a rate window of good traffic, then it is back."""
    sup, t = valid_supervision()
    for i in range(16):
        sup.record(decoded("VCU_Demand", VCU_FRAME), t + 1e-3 + i * 6e-5)
    assert sup.vcu.lost
    flood_end_s = t + 2e-3
    back_s = None
    for i in range(1, 40):
        now = t + CYCLE_S * i
        sup.record(decoded("VCU_Demand", VCU_FRAME), now)
        if sup.vcu.valid:
            back_s = now
            break
    assert back_s is not None  # never latched
    assert back_s - flood_end_s >= 0.1  # the ten-cycle window has forgotten the flood
    assert back_s - flood_end_s <= 0.2
    assert sup.vcu.reason is LossReason.NONE
    assert not sup.vcu.flooded


# ----------------------------------------------------------------- conflicting ASR frames

@pytest.mark.parametrize(("a", "b", "expected"), [
    (asr(30.0, 50.0), NO_REQUEST, asr(30.0, 50.0)),
    (NO_REQUEST, asr(30.0, 50.0), asr(30.0, 50.0)),
    (asr(30.0, 80.0), asr(60.0, 40.0), asr(30.0, 40.0)),
    (msr(20.0), NO_REQUEST, NO_REQUEST),
    (NO_REQUEST, msr(20.0), replace(msr(20.0), msr_request=False)),
    (msr(20.0), msr(5.0), msr(5.0)),
    (msr(20.0), asr(50.0, 50.0), asr(50.0, 50.0)),
    (asr(50.0, 50.0), msr(20.0), replace(asr(50.0, 50.0), msr_torque_pct=20.0)),
])
def test_conflicting_frames_within_one_cycle_give_the_more_restrictive_request(
        a: AsrRequest, b: AsrRequest, expected: AsrRequest) -> None:
    """Two valid ASR frames within one cycle: the lower torque wins, in either order."""
    sup, t = valid_supervision()
    sup.record(decoded("ASR", a), t + 0.010)
    sup.record(decoded("ASR", b), t + 0.015)
    assert sup.asr.frame == expected
    assert sup.asr.valid
    assert not sup.asr.invalid
    assert sup.rx_error_count == 0


def test_a_frame_one_cycle_later_is_not_merged() -> None:
    """A release a whole cycle after the reduction takes effect; one after jitter a cycle later."""
    sup, t = valid_supervision()
    sup.record(decoded("ASR", asr(30.0, 30.0)), t + 0.010)
    sup.record(decoded("ASR", NO_REQUEST), t + 0.020)
    assert sup.asr.frame == NO_REQUEST
    sup.record(decoded("ASR", asr(30.0, 30.0)), t + 0.030)
    sup.record(decoded("ASR", NO_REQUEST), t + 0.039)  # early by 1 ms
    assert sup.asr.frame == asr(30.0, 30.0)
    sup.record(decoded("ASR", NO_REQUEST), t + 0.050)
    assert sup.asr.frame == NO_REQUEST


_PCT = st.floats(0.0, 100.0)
# Plausible requests only: supervision discards ASR and MSR together before any merge.
_REQUESTS = st.builds(
    AsrRequest, asr_request=st.booleans(), msr_request=st.booleans(),
    esp_intervention_active=st.booleans(), torque_reduction_fast_pct=_PCT,
    torque_reduct_slow_pct=_PCT, msr_torque_pct=_PCT,
).filter(lambda r: not (r.asr_request and r.msr_request))


@settings(max_examples=200, deadline=None)
@given(a=_REQUESTS, b=_REQUESTS)
def test_merge_never_relaxes_either_request(a: AsrRequest, b: AsrRequest) -> None:
    """The merged request asks for ASR if either does, at no higher target; MSR only if both."""
    m = merge_asr(a, b)
    assert not (m.asr_request and m.msr_request)
    assert m.asr_request == (a.asr_request or b.asr_request)
    for r in (a, b):
        if r.asr_request:
            assert m.torque_reduction_fast_pct <= r.torque_reduction_fast_pct
            assert m.torque_reduct_slow_pct <= r.torque_reduct_slow_pct
    assert m.msr_request == (a.msr_request and b.msr_request)
    if m.msr_request:
        assert m.msr_torque_pct == min(a.msr_torque_pct, b.msr_torque_pct)


def flood_state(ch: Channel) -> tuple[bool, bool, bool]:
    """(valid, flooded, invalid) of a channel."""
    return ch.valid, ch.flooded, ch.invalid


def test_an_asr_flood_keeps_the_most_restrictive_request() -> None:
    """A flood cannot relax the ASR request in force; it can tighten it; no E2E errors."""
    sup, t = valid_supervision()
    reduction = asr(30.0, 30.0)
    sup.record(decoded("ASR", reduction), t + 0.010)
    for i in range(16):
        sup.record(decoded("ASR", NO_REQUEST), t + 0.010 + (i + 1) * 6e-5)
    assert sup.asr.frame == reduction
    # Valid (its lost row would release the reduction), flooded, and invalid: the
    # esp_request_invalid fault, degraded.
    assert flood_state(sup.asr) == (True, True, True)
    assert sup.asr.errors_in_window() == 0
    sup.record(decoded("ASR", asr(20.0, 40.0)), t + 0.012)
    assert sup.asr.frame == asr(20.0, 30.0)
    # Good traffic again: the held request stays while the flood is in the window, then
    # the stream's own request is in force and the fault clears, by time.
    t += 0.020
    released_s = None
    for _ in range(50):
        t = round(t + CYCLE_S, 9)
        sup.record(decoded("ASR", NO_REQUEST), t)
        assert sup.asr.valid
        if released_s is None and sup.asr.frame == NO_REQUEST:
            released_s = t
        if flood_state(sup.asr) == (True, False, False):
            break
    assert flood_state(sup.asr) == (True, False, False)
    assert released_s is not None
    assert sup.asr.frame == NO_REQUEST


# ----------------------------------------------------------------- through the core

CORE_CFG = GatewayConfig()
_CODEC = Codec()


class AsrStream:
    """The ESP's ASR frames on the wire: genuine ones, a capture to replay, forged ones."""

    def __init__(self) -> None:
        self.tx = Transmitter(_CODEC)
        self.rx = Receiver(_CODEC)
        # 16 captured frames without a request, counters 0..15, CRCs valid.
        self.capture = [_CODEC.encode(NO_REQUEST, c) for c in range(16)]
        self.results: list[Decoded[AsrRequest] | DecodeError] = []
        self.last_counter = 0

    def receive(self, rig: Rig, msg: can.Message, t_s: float) -> CoreOutput | None:
        """Receive ``msg`` at ``t_s`` (s) through the codec into the rig's core."""
        msg.timestamp = t_s
        result = self.rx.receive(msg)
        self.results.append(result)  # type: ignore[arg-type]
        out = rig.core.on_frame(result, t_s)
        if out is not None:
            rig.outputs.append(out)
        return out

    def genuine(self, rig: Rig, request: AsrRequest) -> None:
        """The ESP's own frame, at the rig's present time."""
        msg = self.tx.encode(request)
        self.last_counter = msg.data[1] & 0x0F
        self.receive(rig, msg, rig.t)

    def replay(self, rig: Rig) -> None:
        """The issue's attack: captured frames c+1 .. c+16 within 1 ms after frame c."""
        for k in range(1, 17):
            captured = self.capture[(self.last_counter + k) % 16]
            self.receive(rig, can.Message(arbitration_id=captured.arbitration_id,
                                          is_extended_id=False, data=captured.data),
                         rig.t + k * 1e-3 / 16)


def esp_run(request: AsrRequest, *, attack_s: float, replay: bool = True,
            after: AsrRequest | None = None) -> tuple[Rig, AsrStream, int, int]:
    """1 s of driving, then ``request`` with the replay for ``attack_s``, then 0.5 s more.

    Returns the rig, the stream and the tick indices where the attack began and ended.
    """
    rig = Rig(cfg=CORE_CFG)
    rig.send["ASR"] = False  # the stream below delivers ASR through the codec
    stream = AsrStream()
    for _ in range(100):
        rig.step()
        stream.genuine(rig, NO_REQUEST)
    begin = len(rig.ticks)
    for _ in range(round(attack_s / CYCLE_S)):
        rig.step()
        stream.genuine(rig, request)
        if replay:
            stream.replay(rig)
    end = len(rig.ticks)
    for _ in range(50):
        rig.step()
        stream.genuine(rig, after if after is not None else request)
    return rig, stream, begin, end


@pytest.mark.parametrize("request_", [asr(30.0, 30.0), asr(100.0, 30.0)],
                         ids=["fast-and-slow", "slow-path-only"])
def test_replayed_capture_is_detected_and_does_not_cancel_the_reduction(
        request_: AsrRequest) -> None:
    """The issue's repro: after each genuine frame c, captured frames c+1..c+16 within 1 ms.

    Every frame passes E2E (the counters stay in sequence). The gateway sees the flood,
    reports it (esp_request_invalid, DEGRADED), keeps the ESP's reduction exactly as
    without the replay, acknowledges it, never trips the monitor, and is NORMAL again
    after the replay stops.
    """
    attacked, stream, begin, end = esp_run(request_, attack_s=1.0)
    clean, _, _, _ = esp_run(request_, attack_s=1.0, replay=False)
    assert all(isinstance(r, Decoded) for r in stream.results)  # zero E2E errors
    assert attacked.commands() == pytest.approx(clean.commands(), abs=1e-6)
    assert clean.commands()[end - 1] < 0.6 * clean.commands()[begin - 1]  # it is a reduction
    during = attacked.ticks[begin + 1:end]
    assert all(o.faults.esp_request_invalid for o in during)
    assert all(o.gateway_state is GatewayState.DEGRADED for o in during)
    assert all(not o.faults.esp_request_lost for o in during)
    assert all(o.torque_feedback.asr_ack for o in during)
    assert during[-1].torque_feedback.intervention_state is InterventionState.REDUCTION
    assert not any(o.faults.monitor_trip for o in attacked.outputs)
    assert attacked.ticks[-1].gateway_state is GatewayState.NORMAL
    assert attacked.ticks[-1].diagnostics.rx_error_count > 0  # the excess frames are counted


def test_after_a_replay_the_release_ramps() -> None:
    """The ESP ends its request after the attack: the command rises at the recovery rate."""
    rig, _, _, end = esp_run(asr(30.0, 30.0), attack_s=0.5, after=NO_REQUEST)
    cmds = rig.commands(end - 1)
    rise_nm = CORE_CFG.adaptation.recovery_rate_nm_per_s * CYCLE_S
    assert all(b - a <= rise_nm + 1e-9 for a, b in itertools.pairwise(cmds))
    assert cmds[-1] == pytest.approx(150.0)


def test_a_second_frame_in_the_cycle_cannot_cancel_the_reduction() -> None:
    """A valid no-request frame between the ESP's frames changes nothing, and is no fault."""
    rig = Rig(cfg=CORE_CFG)
    rig.start()
    rig.request = asr(100.0, 30.0)  # slow path only: a restarted lag would show
    clean = Rig(cfg=CORE_CFG)
    clean.start()
    clean.request = rig.request
    extra = []
    for i in range(100):
        rig.step()
        clean.step()
        if i % 20 == 5:  # now and then: a steady second frame would be a flood
            t = rig.t + 0.005  # half-way to the ESP's next frame
            out = rig.core.on_frame(decoded("ASR", NO_REQUEST, t), t)
            assert out is not None
            extra.append((out, clean.ticks[-1]))
    assert rig.commands() == pytest.approx(clean.commands(), abs=1e-6)
    for out, before in extra:
        assert out.torque_feedback.asr_ack
        assert out.inverter_command.torque_command_nm <= before.inverter_command.torque_command_nm
    assert all(o.torque_feedback.asr_ack for o in rig.ticks[-99:])
    assert all(o.gateway_state is GatewayState.NORMAL for o in rig.ticks[-99:])


def test_a_vcu_flood_counts_as_lost_and_the_demand_ramps_down() -> None:
    """Replayed VCU_Demand frames, three per cycle: lost at the first cycle, as a timeout.

    The first extra frame of the cycle is within the sender's jitter allowance and
    cannot be told from its own; the flood is seen at the next one, and from then on
    no frame's demand is taken: the command ramps towards 0 until the flood ends.
    """
    rig = Rig(cfg=CORE_CFG)
    rig.start()
    first = len(rig.outputs)
    replayed = replace(VCU_FRAME, driver_torque_demand_nm=250.0)
    for _ in range(20):
        rig.step()
        for _ in range(3):
            rig.inject(decoded("VCU_Demand", replayed, rig.t))
        assert rig.ticks[-1].faults.vcu_lost or len(rig.ticks) == 101
    raised = [e for o in rig.outputs[first:] for e in o.events
              if e.kind is EventKind.FAULT_RAISED and e.name == "vcu_lost"]
    assert [e.detail for e in raised] == [f"VCU_Demand: {LossReason.FLOOD}"]
    cmds = rig.commands(101)
    fall_nm = CORE_CFG.supervision.vcu_loss_ramp_nm_per_s * CYCLE_S
    assert all(b == pytest.approx(a - fall_nm) for a, b in itertools.pairwise(cmds))
    rig.run(0.5)
    assert not rig.ticks[-1].faults.vcu_lost
    assert rig.ticks[-1].gateway_state is GatewayState.NORMAL


def test_an_inverter_replay_never_trips_the_monitor() -> None:
    """Replayed INV_Status frames with a high actual torque: inverter lost, no latched trip."""
    rig = Rig(cfg=CORE_CFG)
    rig.start()
    stale = InverterStatus(InverterState.RUNNING, 2000.0, 250.0, 250.0 / 0.65, 0)
    for _ in range(20):
        rig.step()
        for _ in range(3):
            rig.inject(decoded("INV_Status", stale, rig.t))
    assert rig.ticks[-1].faults.inverter_lost
    rig.run(1.5)
    assert not any(o.faults.monitor_trip for o in rig.outputs)
    assert rig.ticks[-1].gateway_state is GatewayState.NORMAL


def test_forged_fd_frame_is_rejected_and_does_not_change_the_command() -> None:
    """The issue's repro: an FD ASR frame with 10 % and the next counter, amid a 30 % request."""
    rig = Rig(cfg=CORE_CFG)
    rig.send["ASR"] = False
    stream = AsrStream()
    clean = Rig(cfg=CORE_CFG)
    clean.send["ASR"] = False
    clean_stream = AsrStream()
    for _ in range(100):
        for r, s in ((rig, stream), (clean, clean_stream)):
            r.step()
            s.genuine(r, asr(30.0, 30.0) if len(r.ticks) > 60 else NO_REQUEST)
    count = rig.ticks[-1].diagnostics.rx_error_count
    forged = _CODEC.encode(asr(10.0, 10.0), (stream.last_counter + 1) % 16)
    forged.is_fd = True
    assert stream.receive(rig, forged, rig.t + 0.002) is None
    result = stream.results[-1]
    assert isinstance(result, DecodeError)
    assert result.kind is DecodeErrorKind.FD_FRAME
    for _ in range(30):
        for r, s in ((rig, stream), (clean, clean_stream)):
            r.step()
            s.genuine(r, asr(30.0, 30.0))
    assert all(isinstance(r, Decoded) for r in stream.results[-30:])  # counters unharmed
    assert rig.commands() == pytest.approx(clean.commands(), abs=1e-9)
    assert rig.ticks[-1].diagnostics.rx_error_count == count + 1  # counted like any reject
