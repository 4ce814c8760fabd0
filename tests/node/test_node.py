"""The pure gateway node: acceptance, receive path, cycle, diagnostics grid, stop, counters."""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any

import can
import cantools
import pytest

from gateway.config import GatewayConfig
from gateway.core import CoreOutput, GatewayCore
from gateway.node import (
    GATEWAY_NODE,
    GatewayNode,
    NodeStep,
    ShellStatus,
    TokenBucket,
    gateway_receives,
)
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.dbc import dbc_path
from gateway.wire.decode_result import Decoded, DecodeErrorKind, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
)

CODEC = Codec()
CFG = GatewayConfig()
PERIOD_S = 0.010
DIAG_ID = CODEC.frame_id(GatewayDiagnostics)
CMD_ID = CODEC.frame_id(InverterCommand)
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)
DEMAND_NM = 100.0


def _decode(msg: can.Message) -> Any:
    result = CODEC.decode(msg)
    assert isinstance(result, Decoded), result
    return result.frame


def _diag(step: NodeStep) -> GatewayDiagnostics | None:
    found = [_decode(m) for m in step.frames if m.arbitration_id == DIAG_ID]
    assert len(found) <= 1
    return found[0] if found else None


class Partners:
    """The ESP, the VCU and an inverter whose actual torque follows the last command."""

    def __init__(self) -> None:
        self.tx = Transmitter(CODEC)
        self.request = NO_REQUEST
        self.actual_nm = 0.0

    def frames(self, t: float) -> list[can.Message]:
        frames: list[Frame] = [
            self.request,
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=DEMAND_NM, accelerator_pedal_pct=40.0),
            InverterStatus(InverterState.RUNNING, 1500.0, self.actual_nm,
                           self.actual_nm / 0.65, 0),
            InverterElectrical(380.0, 20.0, 60.0, 50.0, 100.0),
        ]
        out = []
        for frame in frames:
            msg = self.tx.encode(frame)
            msg.timestamp = t
            out.append(msg)
        return out


def _drive(node: GatewayNode, partners: Partners, cycles: int, *, first: int = 0,
           t0: float = 0.0) -> list[NodeStep]:
    """``cycles`` cycles of partner frames (at +5 ms) and node cycles on the grid."""
    steps = []
    for index in range(first, first + cycles):
        t = t0 + index * PERIOD_S
        steps.append(node.cycle(t, index))
        cmd = [_decode(m) for m in steps[-1].frames if m.arbitration_id == CMD_ID]
        if cmd and cmd[0].enable:
            partners.actual_nm = cmd[0].torque_command_nm
        for msg in partners.frames(t + 0.005):
            node.on_message(msg, t + 0.005)
    return steps


def test_accepted_ids_are_the_dbc_receive_set_of_the_gateway() -> None:
    """The node accepts exactly the messages whose DBC receivers name the gateway.

    The ESP's sensor frames name it too, for the generic yaw controller; without it
    (the default ``ysc.mode = "esp"``) they are not the gateway's.
    """
    db = CODEC.database
    node = GatewayNode(CFG, CODEC)
    ysc_inputs = {"ESP_WheelSpeeds", "ESP_Dynamics", "ESP_Steering"}
    dbc_set = {m.frame_id for m in db.messages
               if GATEWAY_NODE in m.receivers and m.name not in ysc_inputs}
    assert node.accepted_ids == dbc_set
    # The frames the core consumes, by their DBC names.
    assert {db.get_message_by_frame_id(i).name for i in node.accepted_ids} == {
        "ASR", "VCU_Demand", "INV_Status", "INV_Electrical"}
    assert node.receives == (AsrRequest, VcuDemand, InverterStatus, InverterElectrical)


def test_frames_the_gateway_does_not_receive_are_ignored_and_counted() -> None:
    """Other ids, an extended id with an accepted number, an error frame: not decoded."""
    node = GatewayNode(CFG, CODEC)
    asr_id = CODEC.frame_id(AsrRequest)
    foreign = [
        can.Message(arbitration_id=0x0B0, data=bytes(8), is_extended_id=False),
        can.Message(arbitration_id=asr_id, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=asr_id, data=bytes(8), is_error_frame=True,
                    is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False),
    ]
    for k, msg in enumerate(foreign):
        step = node.on_message(msg, 0.001 * (k + 1))
        assert step.frames == ()
        assert step.output is None
        assert step.rejected is None
    assert node.counters.rx_ignored == len(foreign)
    assert node.counters.rx_frames == 0
    out = node.cycle(0.01, 0).output
    assert out is not None
    assert out.diagnostics.rx_error_count == 0  # the core never saw them


def test_rejected_frames_are_returned_and_counted_by_kind() -> None:
    """A broken CRC and a repeated counter: the reason comes back as data, per kind.

    An accepted frame comes back as the codec decoded it; a rejected one does not.
    """
    node = GatewayNode(CFG, CODEC)
    tx = Transmitter(CODEC)
    good = tx.encode(NO_REQUEST)
    broken = can.Message(arbitration_id=good.arbitration_id,
                         data=bytes([good.data[0] ^ 0xFF, *good.data[1:]]),
                         is_extended_id=False)
    accepted = node.on_message(good, 0.001)
    assert accepted.rejected is None
    assert accepted.received is not None  # handed back, so a shell need not decode again
    assert accepted.received.frame == NO_REQUEST
    crc_step = node.on_message(broken, 0.002)
    assert crc_step.received is None
    crc = crc_step.rejected
    repeated = node.on_message(can.Message(arbitration_id=good.arbitration_id,
                                           data=good.data, is_extended_id=False),
                               0.003).rejected
    assert crc is not None
    assert crc.kind is DecodeErrorKind.CRC
    assert repeated is not None
    assert repeated.kind is DecodeErrorKind.REPEATED
    assert node.counters.rx_errors == 2
    assert node.counters.rx_rejected == {DecodeErrorKind.CRC: 1, DecodeErrorKind.REPEATED: 1}
    out = node.cycle(0.01, 0).output
    assert out is not None
    assert out.diagnostics.rx_error_count == 2


def test_a_cycle_sends_command_feedback_limits_and_diagnostics_on_the_grid() -> None:
    """Every cycle the three cyclic frames in order; GW_Diagnostics at index 0, 10, 20."""
    node = GatewayNode(CFG, CODEC)
    steps = _drive(node, Partners(), 25)
    ids = [CODEC.frame_id(t) for t in (InverterCommand, TorqueFeedback, TorqueLimits)]
    for index, step in enumerate(steps):
        assert [m.arbitration_id for m in step.frames][:3] == ids
        assert all(m.timestamp == pytest.approx(index * PERIOD_S) for m in step.frames)
    assert [i for i, s in enumerate(steps) if _diag(s) is not None] == [0, 10, 20]
    assert node.counters.cycles == 25


@pytest.mark.parametrize(("indices", "expected"), [
    (list(range(35)), [0, 10, 20, 30]),
    # Cycles 19 and 20 skipped by a stall: the frame due at 20 goes out at 21, then 30.
    ([*range(19), 21, 22, 23, 29, 30, 31, 95, 96], [0, 10, 21, 30, 95]),
])
def test_the_diagnostics_grid_survives_skipped_cycles(indices: list[int],
                                                      expected: list[int]) -> None:
    """Diagnostics are due on a grid of indices, not every tenth call: a skip delays one."""
    node = GatewayNode(CFG, CODEC)
    sent = [i for i in indices if _diag(node.cycle(i * PERIOD_S, i)) is not None]
    assert sent == expected


def test_cycle_time_max_is_the_longest_wake_period_since_the_last_diagnostics() -> None:
    """CycleTimeMax: the longest period between wake-ups, reset by each diagnostics frame."""
    node = GatewayNode(CFG, CODEC)
    wakes = [k * PERIOD_S for k in range(10)]
    wakes[5] += 0.0042  # one late wake-up: 14.2 ms after the one before it
    node.cycle(0.0, 0)
    for k in range(1, 10):
        node.cycle(k * PERIOD_S, k, ShellStatus(wake_s=wakes[k]))
    diag = _diag(node.cycle(0.1, 10, ShellStatus(wake_s=0.1)))
    assert diag is not None
    assert diag.cycle_time_max_ms == pytest.approx(14.2)
    for k in range(11, 20):
        node.cycle(k * PERIOD_S, k)
    diag = _diag(node.cycle(0.2, 20))
    assert diag is not None
    assert diag.cycle_time_max_ms == pytest.approx(10.0)


def test_cycle_time_and_counts_saturate_at_the_dbc_maximum() -> None:
    """A 40 ms stall, 70,000 overruns and error frames: reported as the DBC's maxima."""
    node = GatewayNode(CFG, CODEC)
    node.cycle(0.0, 0)
    step = node.cycle(0.04, 10, ShellStatus(cycle_overruns=70_000, bus_error_frames=70_000))
    diag = _diag(step)
    assert diag is not None
    assert (diag.cycle_time_max_ms, diag.cycle_overruns, diag.rx_error_count) == (
        25.0, 65534, 65534)


def test_a_bus_fault_episode_sets_fault_bus_error_in_the_next_diagnostics() -> None:
    """An episode the diagnostics have not reported sets Fault_BusError once, then clears."""
    node = GatewayNode(CFG, CODEC)
    diag0 = _diag(node.cycle(0.0, 0))
    assert diag0 is not None
    assert not diag0.faults.bus_error
    # The episode began and ended between two diagnostics frames.
    for k in range(1, 10):
        assert _diag(node.cycle(k * PERIOD_S, k, ShellStatus(bus_episodes=1))) is None
    first = _diag(node.cycle(0.10, 10, ShellStatus(bus_episodes=1)))
    second = _diag(node.cycle(0.20, 20, ShellStatus(bus_episodes=1)))
    assert first is not None
    assert first.faults.bus_error
    assert second is not None
    assert not second.faults.bus_error
    # While an episode is open, every diagnostics frame says so.
    during = _diag(node.cycle(0.30, 30, ShellStatus(bus_error=True, bus_episodes=2)))
    assert during is not None
    assert during.faults.bus_error


def test_a_diagnostics_frame_the_bus_refused_has_not_reported_the_episode() -> None:
    """send_failed on the frame that carried Fault_BusError: the next one carries it again."""
    node = GatewayNode(CFG, CODEC)
    node.cycle(0.0, 0)
    step = node.cycle(0.10, 10, ShellStatus(bus_episodes=1))
    diag_msg = next(m for m in step.frames if m.arbitration_id == DIAG_ID)
    assert _decode(diag_msg).faults.bus_error
    node.send_failed(diag_msg)
    again = _diag(node.cycle(0.20, 20, ShellStatus(bus_episodes=1)))
    assert again is not None
    assert again.faults.bus_error


class _BadCommandCore:
    """The real core, with a command outside the DBC range in every cycle."""

    def __init__(self, core: GatewayCore) -> None:
        self._core = core

    def tick(self, now_s: float) -> CoreOutput:
        out = self._core.tick(now_s)
        bad = dataclasses.replace(out.inverter_command, torque_command_nm=900.0)
        return dataclasses.replace(out, inverter_command=bad)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


def test_an_encode_error_is_counted_and_returned_not_raised() -> None:
    """A command the DBC cannot carry: not sent, counted, reported; the rest goes out."""
    node = GatewayNode(CFG, CODEC)
    node.core = _BadCommandCore(node.core)  # type: ignore[assignment]
    step = node.cycle(0.0, 0)
    assert [m.arbitration_id for m in step.frames] == [
        CODEC.frame_id(TorqueFeedback), CODEC.frame_id(TorqueLimits), DIAG_ID]
    assert len(step.encode_failures) == 1
    failure = step.encode_failures[0]
    assert failure.frame == "InverterCommand"
    assert "TorqueCommand" in failure.detail
    assert node.counters.encode_errors == 1
    node.cycle(PERIOD_S, 1)
    assert node.counters.encode_errors == 2


def test_the_cores_time_never_runs_backwards() -> None:
    """A frame stamped before the last cycle (it waited behind it) is judged at its time."""
    node = GatewayNode(CFG, CODEC)
    node.cycle(0.020, 0)
    step = node.on_message(Partners().frames(0.015)[0], 0.015)
    assert step.now_s == 0.020
    assert node.now_s == 0.020


class _EveryFrameChangesTheCommand:
    """The real core; every decoded ASR frame returns a new command (an event send)."""

    def __init__(self, core: GatewayCore) -> None:
        self._core = core
        self.n = 0

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        out = self._core.on_frame(result, now_s)
        if not (isinstance(result, Decoded) and result.message_name == "ASR"):
            return out
        self.n += 1
        base = out if out is not None else self._core.tick(now_s)
        cmd = dataclasses.replace(base.inverter_command, torque_command_nm=float(self.n % 200))
        return dataclasses.replace(base, inverter_command=cmd)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


def test_event_sends_are_limited_to_the_senders_dbc_rate() -> None:
    """ASR at 1 kHz, each frame a new command: one event send per 10 ms in the long run."""
    node = GatewayNode(CFG, CODEC)
    node.core = _EveryFrameChangesTheCommand(node.core)  # type: ignore[assignment]
    tx = Transmitter(CODEC)
    sends = 0
    for k in range(1000):
        step = node.on_message(tx.encode(NO_REQUEST), k * 0.001)
        assert all(m.arbitration_id == CMD_ID for m in step.frames)
        sends += len(step.frames)
    reference = TokenBucket(PERIOD_S)
    assert sends == sum(reference.take(k * 0.001) for k in range(1000))
    assert 100 <= sends <= 102
    assert node.counters.event_sends == sends
    assert node.counters.event_sends_limited == 1000 - sends


class _TorqueFromList:
    """The real core; the n-th decoded ASR frame commands ``torques_nm[n]``."""

    def __init__(self, core: GatewayCore, torques_nm: list[float]) -> None:
        self._core = core
        self._torques = iter(torques_nm)

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        out = self._core.on_frame(result, now_s)
        if not (isinstance(result, Decoded) and result.message_name == "ASR"):
            return out
        base = out if out is not None else self._core.tick(now_s)
        cmd = dataclasses.replace(base.inverter_command, torque_command_nm=next(self._torques))
        return dataclasses.replace(base, inverter_command=cmd)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


def test_an_event_send_needs_a_change_on_the_wire_not_float_noise() -> None:
    """A command within a fraction of an LSB of the last one sent is not sent again.

    A replayed log's rounded receive times give the core's ramps float noise of 1e-15;
    whether an event frame goes out must not depend on it (TorqueCommand: 0.25 Nm LSB).
    """
    node = GatewayNode(CFG, CODEC)
    node.core = _TorqueFromList(  # type: ignore[assignment]
        node.core, [10.0, 10.0 + 1e-12, 9.999999999999995, 10.25, 10.25 - 1e-9])
    tx = Transmitter(CODEC)
    # 20 ms apart: the rate limit has credit for every one of them.
    sent = [len(node.on_message(tx.encode(NO_REQUEST), k * 0.020).frames) for k in range(5)]
    assert sent == [1, 0, 0, 1, 0]
    assert node.counters.event_sends == 2


def test_a_command_the_bus_refused_goes_out_again_on_the_next_change() -> None:
    """send_failed on an event command: it does not count as sent."""
    node = GatewayNode(CFG, CODEC)
    fake = _EveryFrameChangesTheCommand(node.core)
    node.core = fake  # type: ignore[assignment]
    tx = Transmitter(CODEC)
    first = node.on_message(tx.encode(NO_REQUEST), 0.0)
    assert len(first.frames) == 1
    node.send_failed(first.frames[0])
    fake.n = 0  # the same command again, 20 ms later
    again = node.on_message(tx.encode(NO_REQUEST), 0.02)
    assert len(again.frames) == 1
    fake.n = 0  # and once more: now it was sent, so it is no change
    assert node.on_message(tx.encode(NO_REQUEST), 0.04).frames == ()


def test_the_graceful_stop_ramps_to_zero_and_ends_with_diagnostics() -> None:
    """After request_stop: no event sends, the command ramps down, the last cycle says so."""
    node = GatewayNode(CFG, CODEC)
    partners = Partners()
    steps = _drive(node, partners, 100)
    out = steps[-1].output
    assert out is not None
    assert out.inverter_command.torque_command_nm == pytest.approx(DEMAND_NM, abs=0.5)
    sends_before = node.counters.event_sends
    t_stop = 99 * PERIOD_S + 0.007
    assert node.request_stop(t_stop)
    assert not node.request_stop(t_stop + 0.001)  # once
    # A frame that would change the command goes to the core but sends nothing.
    partners.request = dataclasses.replace(NO_REQUEST, asr_request=True,
                                           torque_reduction_fast_pct=20.0)
    assert node.on_message(partners.frames(t_stop + 0.001)[0], t_stop + 0.001).frames == ()
    torques = []
    final = None
    for index in range(100, 400):
        step = node.cycle(index * PERIOD_S, index)
        cmd = _decode(step.frames[0])
        torques.append(cmd.torque_command_nm)
        partners.actual_nm = cmd.torque_command_nm if cmd.enable else 0.0
        for msg in partners.frames(index * PERIOD_S + 0.005):
            assert node.on_message(msg, index * PERIOD_S + 0.005).frames == ()
        if step.final:
            final = step
            break
    assert final is not None
    assert final.output is not None
    assert final.output.safe_to_stop
    assert _diag(final) is not None  # the final state reaches the loggers
    assert torques[-1] == 0.0
    assert all(b <= a for a, b in itertools.pairwise(torques))  # a ramp, no step up
    assert len(torques) > 3  # ramped over several cycles, not cut
    assert node.counters.event_sends == sends_before


def test_the_graceful_stop_ends_after_its_time_budget_when_not_safe() -> None:
    """An inverter that never follows: the stop gives up after stop_ramp_max_s, unsafe."""
    node = GatewayNode(CFG, CODEC, stop_ramp_max_s=0.05)
    partners = Partners()
    _drive(node, partners, 100)
    node.request_stop(1.0)
    finals = []
    for index in range(100, 120):
        step = node.cycle(index * PERIOD_S, index)
        for msg in partners.frames(index * PERIOD_S + 0.005):  # actual stays at the demand
            node.on_message(msg, index * PERIOD_S + 0.005)
        finals.append(step.final)
        if step.final:
            assert step.output is not None
            assert not step.output.safe_to_stop
            assert _diag(step) is not None
            break
    assert finals == [False] * 5 + [True]  # at 1.00 .. 1.04 s not yet; at 1.05 s done


def _dbc_without(line_start: str) -> Codec:
    text = dbc_path().read_text()
    lines = text.splitlines()
    kept = [ln for ln in lines if not ln.startswith(line_start)]
    assert len(kept) == len(lines) - 1, line_start
    db = cantools.database.load_string("\n".join(kept), database_format="dbc", strict=True)
    return Codec(db)


@pytest.mark.parametrize("frame_type", [
    InverterElectrical,  # a received frame
    GatewayDiagnostics,  # a sent frame on its own grid
    InverterCommand,  # the cycle itself
], ids=lambda t: t.__name__)
def test_a_missing_cycle_time_in_the_dbc_fails_at_construction(frame_type: type[Frame]) -> None:
    """No default stands in for a cycle time the DBC does not give."""
    codec = _dbc_without(f'BA_ "GenMsgCycleTime" BO_ {CODEC.frame_id(frame_type)} ')
    assert not codec.cycle_time_ms(frame_type)
    with pytest.raises(ValueError, match=f"{CODEC.message_name(frame_type)}.*no cycle time"):
        GatewayNode(CFG, codec)


def test_a_supervised_frame_the_dbc_does_not_route_to_the_gateway_fails() -> None:
    """The core supervises INV_Electrical: a DBC without GW among its receivers is refused."""
    text = dbc_path().read_text()
    start = text.index("BO_ 273 INV_Electrical")
    end = text.index("\n\n", start)
    block = "\n".join(ln.removesuffix(" GW") + " VCU" if ln.endswith(" GW") else ln
                      for ln in text[start:end].split("\n"))
    db = cantools.database.load_string(text[:start] + block + text[end:],
                                       database_format="dbc", strict=True)
    codec = Codec(db)
    assert InverterElectrical not in gateway_receives(codec)
    with pytest.raises(ValueError, match="INV_Electrical"):
        GatewayNode(CFG, codec)
