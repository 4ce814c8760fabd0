"""Bus supervision: episodes logged once, re-open with backoff, nothing blocks."""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import Callable

import can
import pytest

from gateway.service.bus_supervisor import (
    Backoff,
    BusDown,
    BusErrorFrame,
    BusEvent,
    BusFaultKind,
    BusRetry,
    BusSupervisor,
    BusUp,
    ControllerState,
    ControllerStatus,
    ErrorClass,
    ErrorFrame,
    decode_error_frame,
)
from tests.service.fakes import FdBus, FlakyBus

FAST = Backoff(initial_s=0.01, factor=2.0, max_s=0.04)


def _msg(arb_id: int = 0x100) -> can.Message:
    return can.Message(arbitration_id=arb_id, is_extended_id=False, data=bytes(8))


def _error_frame(classes: int, data: bytes = bytes(8)) -> can.Message:
    """An error frame as the kernel delivers it: 11-bit format, classes in the id, 8 bytes."""
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True,
                       data=data)


def _state(sup: BusSupervisor) -> ControllerState:
    return sup.controller_state  # a call, so mypy does not narrow it between asserts


def _in_fault(sup: BusSupervisor) -> bool:
    return sup.bus_error  # a call, so mypy does not narrow the property between asserts


async def _until(cond: Callable[[], bool], timeout_s: float = 3.0) -> None:
    async with asyncio.timeout(timeout_s):
        while not cond():  # noqa: ASYNC110 (waits on state of the code under test)
            await asyncio.sleep(0.005)


def test_backoff_doubles_to_the_cap_and_resets() -> None:
    """Delays go 0.1, 0.2, 0.4 ... capped at 5 s, and restart at 0.1 after a reset."""
    b = Backoff()
    delays = [b.next_delay_s() for _ in range(9)]
    assert delays == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 5.0, 5.0, 5.0])
    b.reset()
    assert b.next_delay_s() == pytest.approx(0.1)


def test_backoff_rejects_nonsense() -> None:
    """A zero initial delay or a shrinking factor is refused."""
    with pytest.raises(ValueError, match="initial_s"):
        Backoff(initial_s=0.0)
    with pytest.raises(ValueError, match="factor"):
        Backoff(factor=0.5)


async def test_missing_interface_at_start_is_one_episode_then_recovers() -> None:
    """Two failed opens give one BusDown, retries, then BusUp after the first send."""
    events: list[BusEvent] = []
    channel = uuid.uuid4().hex
    calls = 0

    def open_bus() -> can.BusABC:
        nonlocal calls
        calls += 1
        if calls <= 2:
            raise OSError("No such device: vcan9")
        return FlakyBus(channel)

    sup = BusSupervisor(open_bus, lambda m: None, events.append, backoff=FAST)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    assert _in_fault(sup)
    assert sup.send(_msg())
    assert not _in_fault(sup)
    downs = [e for e in events if isinstance(e, BusDown)]
    assert len(downs) == 1
    assert downs[0].kind is BusFaultKind.OPEN_FAILED
    assert "vcan9" in downs[0].detail
    assert [e.attempt for e in events if isinstance(e, BusRetry)] == [1, 2]
    ups = [e for e in events if isinstance(e, BusUp)]
    assert len(ups) == 1
    assert ups[0].attempts == 3
    assert ups[0].outage_s > 0.0
    assert sup.faults_total[BusFaultKind.OPEN_FAILED] == 2
    await sup.close()
    task.cancel()


async def test_clean_start_reports_up_without_an_episode() -> None:
    """A bus that opens and sends at once gives one BusUp for episode 0 and no BusDown."""
    events: list[BusEvent] = []
    sup = BusSupervisor(lambda: FlakyBus(uuid.uuid4().hex), lambda m: None, events.append)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    assert not _in_fault(sup)
    assert sup.send(_msg())
    await asyncio.wait_for(sup.wait_healthy(), 1.0)
    assert events == [BusUp(episode=0, outage_s=0.0, attempts=1, channel=sup.channel)]
    await sup.close()
    task.cancel()


async def test_send_failures_are_one_episode_until_a_send_succeeds() -> None:
    """A full send buffer that persists across re-opens is reported once, then recovered."""
    events: list[BusEvent] = []
    channel = uuid.uuid4().hex
    failing = True
    opened: list[FlakyBus] = []

    def open_bus() -> can.BusABC:
        bus = FlakyBus(channel, fail_sends=failing)
        opened.append(bus)
        return bus

    sup = BusSupervisor(open_bus, lambda m: None, events.append, backoff=FAST)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    for _ in range(4):  # each re-opened bus fails its first send again
        await _until(lambda: sup.up)
        assert not sup.send(_msg())
        assert _in_fault(sup)
    failing = False
    await _until(lambda: sup.up and not opened[-1].fail_sends)
    assert sup.send(_msg())
    assert [type(e) for e in events if not isinstance(e, BusRetry)] == [BusDown, BusUp]
    assert sup.faults_total[BusFaultKind.SEND_FAILED] == 4
    assert sup.sends_dropped == 4
    assert not _in_fault(sup)
    await sup.close()
    task.cancel()


async def test_send_while_down_returns_false_without_blocking() -> None:
    """With no bus, send returns False at once and counts the dropped frame."""
    sup = BusSupervisor(lambda: FlakyBus("x"), lambda m: None, lambda e: None)
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    assert not sup.send(_msg())
    assert loop.time() - t0 < 0.01
    assert sup.sends_dropped == 1


async def test_received_frames_are_forwarded() -> None:
    """Data frames from the bus reach on_frame on the event loop."""
    got: list[can.Message] = []
    channel = uuid.uuid4().hex
    sup = BusSupervisor(lambda: FlakyBus(channel), got.append, lambda e: None)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    peer = can.Bus(interface="virtual", channel=channel)
    peer.send(_msg(0x0A0))
    await _until(lambda: len(got) == 1)
    assert got[0].arbitration_id == 0x0A0
    peer.shutdown()
    await sup.close()
    task.cancel()


async def test_bus_off_error_frame_starts_an_episode_and_reopens() -> None:
    """A bus-off error frame takes the bus down; it is re-opened and recovers."""
    events: list[BusEvent] = []
    buses: list[FdBus] = []

    def open_bus() -> can.BusABC:
        buses.append(FdBus())
        return buses[-1]

    sup = BusSupervisor(open_bus, lambda m: None, events.append, backoff=FAST)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    sup.send(_msg())
    buses[0].inject(_error_frame(ErrorClass.BUSOFF))
    await _until(lambda: len(buses) == 2 and sup.up)
    downs = [e for e in events if isinstance(e, BusDown)]
    assert [d.kind for d in downs] == [BusFaultKind.BUS_OFF]
    assert sup.error_frames == 1
    sup.send(_msg())
    assert isinstance(events[-1], BusUp)
    assert events[-1].episode == 1
    await sup.close()
    task.cancel()


async def test_receive_error_on_descriptor_bus_reopens() -> None:
    """recv raising in the event-loop reader (interface down) is an episode, not a spin."""
    events: list[BusEvent] = []
    buses: list[FdBus] = []
    got: list[can.Message] = []

    def open_bus() -> can.BusABC:
        buses.append(FdBus())
        return buses[-1]

    sup = BusSupervisor(open_bus, got.append, events.append, backoff=FAST)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    sup.send(_msg())
    buses[0].break_receive()
    await _until(lambda: len(buses) == 2 and sup.up)
    assert [e.kind for e in events if isinstance(e, BusDown)] == [BusFaultKind.RECEIVE_FAILED]
    buses[1].inject(_msg(0x110))
    await _until(lambda: len(got) == 1)
    await sup.close()
    task.cancel()


def test_error_frames_decode_by_the_kernels_class_bits() -> None:
    """0x0C0 is CAN_ERR_BUSOFF | CAN_ERR_BUSERROR; details come from the data bytes."""
    off = decode_error_frame(_error_frame(0x0C0))
    assert isinstance(off, ErrorFrame)
    assert off.classes == ErrorClass.BUSOFF | ErrorClass.BUSERROR
    assert off.forbids_sending
    assert off.state is ControllerState.BUS_OFF
    passive = decode_error_frame(_error_frame(0x204, bytes([0, 0x20, 0, 0, 0, 0, 130, 12])))
    assert isinstance(passive, ErrorFrame)
    assert passive.classes == ErrorClass.CRTL | ErrorClass.CNT
    assert passive.controller == ControllerStatus.TX_PASSIVE
    assert passive.state is ControllerState.PASSIVE
    assert not passive.forbids_sending  # error passive still sends
    assert (passive.tx_errors, passive.rx_errors) == (130, 12)
    prot = decode_error_frame(_error_frame(0x088, bytes([0, 0, 0x04, 0x0A, 0, 0, 0, 0])))
    assert isinstance(prot, ErrorFrame)
    assert (prot.protocol_type, prot.protocol_location) == (0x04, 0x0A)
    assert prot.state is None
    assert prot.tx_errors is None
    restarted = decode_error_frame(_error_frame(0x100))
    assert isinstance(restarted, ErrorFrame)
    assert restarted.state is ControllerState.ACTIVE


@pytest.mark.parametrize(("msg", "why"), [
    # The issue's frame: can.Message's default is a 29-bit identifier.
    (can.Message(arbitration_id=0x0C0, is_error_frame=True, data=bytes(8)), "29-bit"),
    (can.Message(arbitration_id=0x040, is_extended_id=False, is_error_frame=True,
                 data=bytes(8), is_rx=False), "sent by a process"),
    (can.Message(arbitration_id=0x040, is_extended_id=False, is_error_frame=True,
                 data=bytes(4)), "DLC 4"),
    (can.Message(arbitration_id=0x440, is_extended_id=False, is_error_frame=True,
                 data=bytes(8)), "undefined error classes"),
])
def test_frames_a_controller_cannot_have_made_are_not_error_reports(
        msg: can.Message, why: str) -> None:
    """A 29-bit, locally sent, short or undefined-class error frame reports no state."""
    got = decode_error_frame(msg)
    assert isinstance(got, str)
    assert why in got


async def _running_on_fd_bus(events: list[BusEvent], got: list[can.Message] | None = None,
                             ) -> tuple[BusSupervisor, list[FdBus], asyncio.Task[None]]:
    buses: list[FdBus] = []

    def open_bus() -> can.BusABC:
        buses.append(FdBus())
        return buses[-1]

    sink = got.append if got is not None else (lambda m: None)
    sup = BusSupervisor(open_bus, sink, events.append, backoff=FAST)
    task = asyncio.create_task(sup.run())
    await _until(lambda: sup.up)
    assert sup.send(_msg())
    return sup, buses, task


async def test_the_issues_error_frame_does_not_take_the_bus_down() -> None:
    """``can.Message(0x0C0, is_error_frame=True)`` is counted; the bus stays up and receives."""
    events: list[BusEvent] = []
    got: list[can.Message] = []
    sup, buses, task = await _running_on_fd_bus(events, got)
    buses[0].inject(can.Message(arbitration_id=0x0C0, is_error_frame=True, data=bytes(8)))
    buses[0].inject(_msg(0x0C0))
    await _until(lambda: len(got) == 1)
    assert not [e for e in events if isinstance(e, BusDown)]
    assert len(buses) == 1
    assert sup.healthy
    assert (sup.error_frames, sup.error_frames_malformed) == (1, 1)
    reports = [e for e in events if isinstance(e, BusErrorFrame)]
    assert len(reports) == 1
    assert reports[0].frame is None
    assert "29-bit" in reports[0].detail
    await sup.close()
    task.cancel()


async def test_error_classes_short_of_bus_off_are_counted_not_reopened() -> None:
    """Bus errors, error passive, no-ACK, lost arbitration, restart: counted, bus kept."""
    events: list[BusEvent] = []
    sup, buses, task = await _running_on_fd_bus(events)
    for classes, data in [
        (0x088, bytes([0, 0, 0x04, 0x0A, 0, 0, 0, 0])),  # BUSERROR | PROT (stuff error)
        (0x004, bytes([0, 0x10, 0, 0, 0, 0, 0, 0])),  # CRTL: RX passive
        (0x020, bytes(8)),  # ACK
        (0x002, bytes(8)),  # LOSTARB
        (0x010, bytes([0, 0, 0, 0, 0x04, 0, 0, 0])),  # TRX: CANH no wire
        (0x001, bytes(8)),  # TX_TIMEOUT
    ]:
        buses[0].inject(_error_frame(classes, data))
    await _until(lambda: sup.error_frames == 6)
    assert _state(sup) is ControllerState.PASSIVE
    buses[0].inject(_error_frame(0x100))  # RESTARTED
    await _until(lambda: sup.error_frames == 7)
    assert _state(sup) is ControllerState.ACTIVE
    assert not [e for e in events if isinstance(e, BusDown)]
    assert len(buses) == 1
    assert sup.error_classes[ErrorClass.BUSERROR] == 1
    assert sup.error_classes[ErrorClass.PROT] == 1
    assert sup.error_classes[ErrorClass.CRTL] == 1
    assert sup.error_classes[ErrorClass.BUSOFF] == 0
    assert sup.error_frames_malformed == 0
    await sup.close()
    task.cancel()
