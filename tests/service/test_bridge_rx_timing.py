"""The bridge's receive path on virtual time: receive stamps, floods, event-path rate, logs.

Every test runs the real bridge (real node, core, codec and bus supervisor) on a virtual-time
event loop against a descriptor bus; the partners' frames are stamped as the kernel
stamps them. A test says what each step costs in virtual time; nothing sleeps for real.
"""

from __future__ import annotations

import asyncio
import dataclasses
import itertools
from typing import Any

import can
import pytest

from gateway.core import CoreOutput, GatewayCore
from gateway.core.events import CoreEvent, EventKind
from gateway.service import bridge as bridge_mod
from gateway.service import events as ev
from gateway.service.bus_supervisor import READ_BUDGET_PER_WAKEUP_S
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import GatewayDiagnostics, GatewayState, InverterCommand
from tests.service.virtual_rig import PERIOD_S, Rig, running_rig
from tests.service.virtual_time import VirtualClock, run

STALL_S = 0.070  # the queueing delay of the issue: INV_Status frames about 70 ms old


async def _after_next_tick(rig: Rig) -> None:
    cycles = rig.bridge.counters.cycles
    await rig.until(lambda: rig.bridge.counters.cycles > cycles)


class _SpyCore:
    """The real core, recording the time each received frame was given to it."""

    def __init__(self, core: GatewayCore) -> None:
        self._core = core
        self.frames: list[tuple[str | None, float]] = []

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        self.frames.append((result.message_name, now_s))
        return self._core.on_frame(result, now_s)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


def test_a_frame_that_waited_70_ms_is_judged_at_its_receive_time() -> None:
    """Partners' last frames queued 70 ms: judged at their stamp, so they are stale at the tick."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            out = rig.bridge.last_output
            assert out is not None
            assert out.gateway_state is GatewayState.NORMAL
            await _after_next_tick(rig)  # the warm-up's last frames are applied
            spy = _SpyCore(rig.bridge.node.core)
            rig.bridge.node.core = spy  # type: ignore[assignment]
            received_s = clock.now()
            frames = rig.partner_frames()  # stamped by the kernel now ...
            clock.advance(STALL_S)  # ... then the service did not run for 70 ms
            rig.inject(frames)
            await _after_next_tick(rig)
            assert [name for name, _ in spy.frames] == ["ASR", "VCU_Demand", "INV_Status",
                                                         "INV_Electrical"]
            for _, now_s in spy.frames:
                assert now_s == pytest.approx(received_s, abs=1e-6)
            out = rig.bridge.last_output
            assert out is not None
            faults = out.faults
            # 70 ms old at the tick: beyond the ESP's 35 ms and the inverter's 55 ms.
            assert faults.esp_request_lost
            assert faults.inverter_lost
            assert not rig.events(ev.CLOCK_FAULT)

    run(clock, main())


def test_frames_received_during_a_stall_count_for_the_tick_after_it() -> None:
    """Frames stamped every 10 ms while the loop stalled 70 ms: applied in order, not lost."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            await _after_next_tick(rig)
            spy = _SpyCore(rig.bridge.node.core)
            rig.bridge.node.core = spy  # type: ignore[assignment]
            t0 = clock.now()
            stamps = [clock.wall() + k * PERIOD_S for k in range(7)]
            batches = [rig.partner_frames(stamp_s=s) for s in stamps]
            clock.advance(STALL_S)
            for batch in batches:
                rig.inject(batch)
            await _after_next_tick(rig)
            inv = [now_s for name, now_s in spy.frames if name == "INV_Status"]
            assert inv == pytest.approx([t0 + k * PERIOD_S for k in range(7)], abs=1e-6)
            out = rig.bridge.last_output
            assert out is not None
            assert out.faults.as_bits() == 0, out.faults
            assert not rig.events(ev.CLOCK_FAULT)

    run(clock, main())


class _CostlyReceiver:
    """The bridge's receiver, taking ``cost_s`` of virtual time per frame."""

    def __init__(self, inner: Any, clock: VirtualClock, cost_s: float) -> None:
        self._inner, self._clock, self._cost_s = inner, clock, cost_s

    def receive(self, msg: can.Message) -> DecodeResult:
        self._clock.advance(self._cost_s)
        result: DecodeResult = self._inner.receive(msg)
        return result


FLOOD_FRAMES = 5000
RECV_COST_S = 20e-6  # one read from the socket
DECODE_COST_S = 60e-6  # codec and core, per frame: slower than the reads


def _hostile(rig: Rig, n: int) -> list[can.Message]:
    """ASR frames with a broken CRC and frames of ids nobody sends, alternately."""
    out = []
    for i in range(n):
        if i % 2:
            msg = rig.encode(rig.asr)
            data = bytearray(msg.data)
            data[0] ^= 0xFF
            msg.data = data
        else:
            msg = can.Message(arbitration_id=0x123 + (i % 50), is_extended_id=False,
                              data=bytes(8), timestamp=rig.clock.wall())
        out.append(msg)
    return out


def test_a_flood_cannot_delay_the_cyclic_send_beyond_the_budget() -> None:
    """5,000 queued frames worth 0.4 s of work: the command still goes out every ~10 ms."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            rig.bridge.node._rx = _CostlyReceiver(  # type: ignore[assignment]
                rig.bridge.node._rx, clock, DECODE_COST_S)
            rig.recv_cost[0] = RECV_COST_S
            t0 = clock.now()
            rig.inject(_hostile(rig, FLOOD_FRAMES))
            await rig.run_partners(0.4)
            rig.recv_cost[0] = 0.0
            times = [t for t, _ in rig.sent(InverterCommand, t0)]
            gaps = [b - a for a, b in itertools.pairwise(times)]
            # A cycle waits at most for one read batch, one rx batch and its own pre-tick
            # batch, each with the frame that crossed its budget.
            bound_s = (PERIOD_S + READ_BUDGET_PER_WAKEUP_S + bridge_mod.RX_BUDGET_S
                       + bridge_mod.PRE_TICK_RX_BUDGET_S + 3 * (RECV_COST_S + DECODE_COST_S))
            assert max(gaps) <= bound_s, max(gaps)
            assert len(times) >= 38
            # The flood was more than the budget: the reader used up its share of the time
            # (the socket holds the rest), or the queue overflowed (oldest dropped, logged).
            notifier = rig.bridge.supervisor._notifier
            assert notifier is not None
            assert notifier.read_pauses > 0 or (rig.bridge.counters.rx_dropped > 0
                                                and rig.events(ev.RX_OVERFLOW))

    run(clock, main())


class _FakeEventCore:
    """The real core for ticks; every ASR frame returns a new command (an event send)."""

    def __init__(self, core: GatewayCore, events: Any = None) -> None:
        self._core = core
        self._n = 0
        self._events = events
        self.emitted = 0
        self.last_events: tuple[CoreEvent, ...] = ()

    def on_frame(self, result: DecodeResult, now_s: float) -> CoreOutput | None:
        if not (isinstance(result, Decoded) and result.message_name == "ASR"):
            return None
        self._n += 1
        out = self._core.tick(now_s)
        cmd = dataclasses.replace(out.inverter_command, torque_command_nm=float(self._n % 200))
        events: tuple[CoreEvent, ...] = ()
        if self._events is not None:
            events = self._events(self._n, now_s)
            self.emitted += len(events)
            self.last_events = events
        return dataclasses.replace(out, inverter_command=cmd, events=events)

    def quiet(self) -> None:
        """Stop making events (the flapping is over)."""
        self._events = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._core, name)


async def _asr_flood(rig: Rig, duration_s: float, every_s: float = 0.001) -> None:
    """Valid, in-sequence ASR frames every ``every_s`` (10 times the ESP's rate)."""
    start = rig.clock.now()
    for k in itertools.count():
        due = start + k * every_s
        if due >= start + duration_s:
            return
        await asyncio.sleep(max(0.0, due - rig.clock.now()))
        rig.inject([rig.encode(rig.asr)])


def test_event_path_commands_are_limited_to_the_senders_rate() -> None:
    """ASR frames at 1 kHz each changing the command: at most one event send per 10 ms."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            rig.bridge.node.core = _FakeEventCore(rig.bridge.node.core)  # type: ignore[assignment]
            before = rig.bridge.counters.event_sends
            await _asr_flood(rig, 0.2)
            sends = rig.bridge.counters.event_sends - before
            assert 15 <= sends <= 0.2 / PERIOD_S + 1.5
            assert rig.bridge.counters.event_sends_limited >= 150

    run(clock, main())


def test_the_issues_error_frame_does_not_stop_the_cycle() -> None:
    """``can.Message(0x0C0, is_error_frame=True)``: no bus.down, no gap, counted in diagnostics."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            t0 = clock.now()
            rig.inject([can.Message(arbitration_id=0x0C0, is_error_frame=True, data=bytes(8),
                                    timestamp=clock.wall())])
            await rig.run_partners(0.3)
            assert not rig.events(ev.BUS_DOWN)
            assert len(rig.buses) == 1
            times = [t for t, _ in rig.sent(InverterCommand, t0)]
            assert max(b - a for a, b in itertools.pairwise(times)) <= PERIOD_S + 0.001
            assert rig.events(ev.BUS_ERROR_FRAME)[0]["classes"] == "not_a_report"
            diag = rig.sent(GatewayDiagnostics, t0)
            assert not any(d.faults.bus_error for _, d in diag)
            assert diag[-1][1].rx_error_count >= 1

    run(clock, main())


def _bus_off() -> can.Message:
    return can.Message(arbitration_id=0x040, is_extended_id=False, is_error_frame=True,
                       data=bytes(8))


def test_a_bus_off_sets_fault_bus_error_in_the_next_diagnostics_frame() -> None:
    """A real bus-off re-opens the bus; the first GW_Diagnostics after it says Fault_BusError."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            rig.inject([_bus_off()])
            await rig.until(lambda: len(rig.buses) == 2 and rig.bridge.supervisor.healthy)
            await rig.run_partners(0.25)
            diag = [d for t, d in rig.sent(GatewayDiagnostics)
                    if any(t == t2 for t2, _ in rig.buses[1].sent_at)]
            assert diag[0].faults.bus_error  # the episode was over before it went out
            assert not diag[-1].faults.bus_error  # reported once, then clear
            assert [e["kind"] for e in rig.events(ev.BUS_DOWN)] == ["bus_off"]

    run(clock, main())


def _alternating_states(n: int, now_s: float) -> tuple[CoreEvent, ...]:
    name = "REDUCTION" if n % 2 else "NONE"
    return (CoreEvent(EventKind.INTERVENTION_STATE_CHANGED, now_s, name),)


def test_flapping_state_changes_are_folded_into_a_count_per_second() -> None:
    """Alternating replays at 1 kHz for 2 s: a handful of lines, and the last state is logged."""
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock) as rig:
            fake = _FakeEventCore(rig.bridge.node.core, _alternating_states)
            rig.bridge.node.core = fake  # type: ignore[assignment]
            before = len(rig.events(ev.INTERVENTION_STATE))
            await _asr_flood(rig, 2.0)
            await _after_next_tick(rig)
            fake.quiet()
            await rig.run_partners(1.5)  # quiet: the held state comes out
            assert fake.emitted >= 1500
            lines = rig.events(ev.INTERVENTION_STATE)[before:]
            # The first ones one by one, then one line per second of flapping.
            assert len(lines) <= ev.FOLD_BURST + 3, len(lines)
            assert lines[-1]["name"] == fake.last_events[0].name  # the state that holds
            assert sum(e.get("folded", 1) for e in lines) == fake.emitted  # each one counted

    run(clock, main())


@pytest.mark.parametrize(("stamp", "expected"), [
    (1_000.0 - 0.070, 50.0 - 0.070),  # 70 ms old: mapped by its age
    (1_000.0 + 0.002, 50.0),  # "in the future" (a wall-clock step): timed now
    (1_000.0 - 5.0, 50.0),  # older than any queue holds: a clock step, timed now
    (0.0, 50.0),  # no stamp (a bus without timestamps)
    (float("nan"), 50.0),
])
def test_receive_stamps_map_to_the_monotonic_clock_by_age(stamp: float, expected: float) -> None:
    """Wall-clock stamps become monotonic receive times; untrusted ones the queueing time."""
    assert bridge_mod.receive_time_s(stamp, 50.0, 1_000.0) == pytest.approx(expected)


def test_a_preemption_between_the_clock_reads_does_not_shift_the_receive_time() -> None:
    """Monotonic and wall clock are read as one instant: a pair with a 30 ms preemption
    between the reads is read again, so a 70 ms old frame is still 70 ms old."""
    # Monotonic 10.000, then preempted for 30 ms before the wall read; the retry is tight.
    mono = iter([10.000, 10.030, 10.031, 10.031])
    wall = iter([1_000.030, 1_000.031])
    now_s, wall_s = bridge_mod.read_clock_pair(lambda: next(mono), lambda: next(wall))
    assert (now_s, wall_s) == pytest.approx((10.031, 1_000.031))
    stamp = 1_000.031 - 0.070
    assert bridge_mod.receive_time_s(stamp, now_s, wall_s) == pytest.approx(10.031 - 0.070)


def test_the_narrowest_pair_is_taken_when_every_read_is_preempted() -> None:
    """On a machine that preempts every pair, the least disturbed one counts."""
    spreads = [0.010, 0.002, 0.008, 0.005]
    reads: list[float] = []
    t = 20.0
    for spread in spreads:
        reads += [t, t + spread]
        t += 0.1
    mono = iter(reads)
    wall = iter([1_000.0 + k for k in range(len(spreads))])
    now_s, wall_s = bridge_mod.read_clock_pair(lambda: next(mono), lambda: next(wall))
    assert (now_s, wall_s) == pytest.approx((20.1 + 0.001, 1_001.0))
