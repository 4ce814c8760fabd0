"""SupervisedNotifier under a flood: reading takes at most its share of the time.

On virtual time, against a descriptor bus whose every read costs a stated time: a flood
is read for at most READ_SHARE of the time (plus one burst), the descriptor is watched
again once the share is back, normal traffic never meets the bound, and a stopped
notifier never comes back to reading.
"""

from __future__ import annotations

import asyncio

import can

from gateway.service.bus_supervisor import (
    MAX_FRAMES_PER_WAKEUP,
    READ_BUDGET_PER_WAKEUP_S,
    READ_SHARE,
    READ_SHARE_BURST_S,
    SupervisedNotifier,
)
from tests.service.fakes import FdBus
from tests.service.virtual_time import VirtualClock, run

READ_COST_S = 100e-6  # one read of a flooded socket, decode included
FLOOD_FRAMES = 20_000  # 2 s of reading at that cost: far more than one second's share
RUN_S = 1.0


def _msg(arb_id: int) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=bytes(8))


def _flooded(clock: VirtualClock, got: list[int]) -> tuple[FdBus, SupervisedNotifier]:
    bus = FdBus(clock=clock.now, on_recv=lambda: clock.advance(READ_COST_S))
    notifier = SupervisedNotifier(bus, [lambda m: got.append(m.arbitration_id)],
                                  loop=asyncio.get_running_loop(), clock=clock.now)
    for i in range(FLOOD_FRAMES):
        bus.inject(_msg(i % 0x800))
    return bus, notifier


def test_a_flood_is_read_for_at_most_the_share_of_the_time() -> None:
    """In one second of flood the reader works READ_SHARE of it, plus one burst, no more."""
    clock = VirtualClock()
    got: list[int] = []

    async def main() -> None:
        bus, notifier = _flooded(clock, got)
        try:
            await asyncio.sleep(RUN_S)
            read_s = len(got) * READ_COST_S
            overshoot_s = READ_BUDGET_PER_WAKEUP_S + READ_COST_S  # the read that crossed it
            assert read_s <= READ_SHARE * RUN_S + READ_SHARE_BURST_S + overshoot_s
            # ... and it came back to reading each time its share had built up again.
            assert read_s >= READ_SHARE * RUN_S - overshoot_s
            assert notifier.read_pauses > 0
            assert got == [i % 0x800 for i in range(len(got))]  # in order, none skipped
        finally:
            notifier.stop(timeout=0.0)
            bus.shutdown()

    run(clock, main())


def test_normal_traffic_never_meets_the_share() -> None:
    """The partners' frames every 10 ms are read as they come, never paused."""
    clock = VirtualClock()
    got: list[int] = []

    async def main() -> None:
        bus = FdBus(clock=clock.now, on_recv=lambda: clock.advance(READ_COST_S))
        notifier = SupervisedNotifier(bus, [lambda m: got.append(m.arbitration_id)],
                                      loop=asyncio.get_running_loop(), clock=clock.now)
        try:
            for cycle in range(100):
                for arb_id in (0x0A0, 0x0C8, 0x1E0, 0x1E1):
                    bus.inject(_msg(arb_id))
                await asyncio.sleep(0.010)
                assert len(got) == 4 * (cycle + 1)
            assert notifier.read_pauses == 0
        finally:
            notifier.stop(timeout=0.0)
            bus.shutdown()

    run(clock, main())


def test_a_stopped_notifier_does_not_come_back_to_reading() -> None:
    """A stop while the reader waits for its share cancels the return; nothing is read."""
    clock = VirtualClock()
    got: list[int] = []

    async def main() -> None:
        bus, notifier = _flooded(clock, got)
        try:
            # The burst is spent within its own length of reading; then the reader waits.
            await asyncio.sleep(2 * READ_SHARE_BURST_S)
            assert notifier.read_pauses > 0
            notifier.stop(timeout=0.0)
            read = len(got)
            await asyncio.sleep(RUN_S)
            assert len(got) == read
            assert read <= (READ_SHARE_BURST_S + READ_BUDGET_PER_WAKEUP_S) / READ_COST_S + (
                MAX_FRAMES_PER_WAKEUP)
        finally:
            bus.shutdown()

    run(clock, main())
