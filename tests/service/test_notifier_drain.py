"""SupervisedNotifier: one readable event drains the queued frames, in order, bounded."""

from __future__ import annotations

import asyncio

import can

from gateway.service import bus_supervisor
from gateway.service.bus_supervisor import MAX_FRAMES_PER_WAKEUP, SupervisedNotifier
from tests.service.fakes import FdBus


def _msg(arb_id: int) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=bytes(8))


class _Collect(can.Listener):
    def __init__(self) -> None:
        self.ids: list[int] = []
        self.errors: list[Exception] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.ids.append(msg.arbitration_id)

    def on_error(self, exc: Exception) -> None:
        self.errors.append(exc)


async def test_one_readable_event_forwards_every_queued_frame_in_order() -> None:
    """Five frames queued before the loop runs reach the listener from one callback."""
    bus = FdBus()
    got = _Collect()
    notifier = SupervisedNotifier(bus, [got], loop=asyncio.get_running_loop())
    try:
        for arb_id in range(0x100, 0x105):
            bus.inject(_msg(arb_id))
        notifier._on_message_available(bus)
        assert got.ids == list(range(0x100, 0x105))
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()


async def test_a_flood_is_read_in_bounded_batches() -> None:
    """A callback reads at most MAX_FRAMES_PER_WAKEUP frames; the rest come on the next."""
    bus = FdBus()
    got = _Collect()
    notifier = SupervisedNotifier(bus, [got], loop=asyncio.get_running_loop())
    try:
        extra = 5
        for i in range(MAX_FRAMES_PER_WAKEUP + extra):
            bus.inject(_msg(i))
        notifier._on_message_available(bus)
        assert len(got.ids) == MAX_FRAMES_PER_WAKEUP
        notifier._on_message_available(bus)
        assert got.ids == list(range(MAX_FRAMES_PER_WAKEUP + extra))
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()


async def test_draining_stops_when_a_listener_stops_the_notifier() -> None:
    """A listener that takes the bus down (bus-off) ends the batch: no read after stop."""
    bus = FdBus()
    got = _Collect()
    loop = asyncio.get_running_loop()
    notifier = SupervisedNotifier(bus, [got], loop=loop)

    def stop_on_first(msg: can.Message) -> None:
        notifier.stop(timeout=0.0)

    notifier.add_listener(stop_on_first)
    try:
        for arb_id in (0x1, 0x2, 0x3):
            bus.inject(_msg(arb_id))
        notifier._on_message_available(bus)
        assert got.ids == [0x1]
    finally:
        bus.shutdown()


async def test_a_receive_error_in_a_batch_goes_to_on_error() -> None:
    """A recv that raises after good frames forwards those, then reports the error once."""
    bus = FdBus()
    got = _Collect()
    notifier = SupervisedNotifier(bus, [got], loop=asyncio.get_running_loop())
    # The interface goes down right after the first frame was read.
    notifier.add_listener(lambda msg: bus.break_receive())
    try:
        bus.inject(_msg(0x10))
        bus.inject(_msg(0x11))
        notifier._on_message_available(bus)
        assert got.ids == [0x10]
        assert len(got.errors) == 1
        assert isinstance(got.errors[0], can.CanOperationError)
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()


async def test_frames_reach_the_supervisor_through_the_event_loop() -> None:
    """End to end on the loop: a burst injected at once arrives complete and in order."""
    got: list[int] = []
    bus = FdBus()
    sup = bus_supervisor.BusSupervisor(lambda: bus, lambda m: got.append(m.arbitration_id),
                                       lambda e: None)
    task = asyncio.create_task(sup.run())
    async with asyncio.timeout(3.0):
        while not sup.up:  # noqa: ASYNC110 (waits on state of the code under test)
            await asyncio.sleep(0.005)
        for arb_id in range(0x200, 0x210):
            bus.inject(_msg(arb_id))
        while len(got) < 16:  # noqa: ASYNC110
            await asyncio.sleep(0.005)
    assert got == list(range(0x200, 0x210))
    await sup.close()
    task.cancel()


async def test_a_read_stops_at_its_time_budget() -> None:
    """Frames that cost 0.4 ms each: a wake-up ends after the 1 ms budget, not 32 frames."""
    bus = FdBus()
    got = _Collect()
    now = [0.0]

    def clock() -> float:
        now[0] += 0.0004  # the notifier reads the clock once per frame: 0.4 ms a frame
        return now[0]

    notifier = SupervisedNotifier(bus, [got], loop=asyncio.get_running_loop(), clock=clock)
    try:
        for i in range(10):
            bus.inject(_msg(i))
        notifier._on_message_available(bus)
        assert len(got.ids) == 3  # 0.4, 0.8, 1.2 ms: the third one crossed the budget
        assert bus_supervisor.READ_BUDGET_PER_WAKEUP_S == 0.001
        notifier._on_message_available(bus)
        assert got.ids == list(range(6))
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()


async def test_a_raising_listener_drops_the_frame_and_nothing_reaches_the_loop() -> None:
    """A listener bug costs that frame only: the others still get it, the next frames too."""
    bus = FdBus()
    got = _Collect()

    def broken(msg: can.Message) -> None:
        raise TypeError("unsupported operand type(s) for ^: 'int' and 'float'")

    # A frozen clock: the budget is another test's subject (the warning's traceback is slow).
    notifier = SupervisedNotifier(bus, [broken, got], loop=asyncio.get_running_loop(),
                                  clock=lambda: 0.0)
    try:
        for arb_id in (0x1, 0x2):
            bus.inject(_msg(arb_id))
        notifier._on_message_available(bus)  # raising here would reach the event loop
        assert got.ids == [0x1, 0x2]
        assert notifier.listener_errors == 2
        assert got.errors == []
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()


async def test_any_exception_of_recv_is_a_receive_failure() -> None:
    """recv raising TypeError (a malformed frame inside the bus) goes to on_error once."""
    bus = FdBus()
    got = _Collect()
    notifier = SupervisedNotifier(bus, [got], loop=asyncio.get_running_loop())

    def bad_recv(timeout: float | None = None) -> can.Message | None:
        raise TypeError("bad datagram")

    bus.recv = bad_recv  # type: ignore[method-assign]
    try:
        notifier._on_message_available(bus)
        assert len(got.errors) == 1
        assert isinstance(got.errors[0], TypeError)
    finally:
        notifier.stop(timeout=0.0)
        bus.shutdown()
