"""Owns the CAN bus: opens it, watches it, and re-opens it with backoff after a fault.

Faults (the interface missing at start, the interface going down, bus-off, a full send
buffer) start an *episode*. An episode is reported once when it begins and once when it
ends, however many re-open attempts it takes. It ends only when a frame has been sent
successfully on the re-opened bus: on SocketCAN, binding to an interface that is down
succeeds, so a successful open alone proves nothing.

Error frames are decoded by the kernel's error classes (``linux/can/error.h``: the classes
in the identifier, the details in the data bytes). Only a bus-off, the one controller
state in which it may not send, starts an episode and re-opens the bus. Every other class
(bus and protocol errors, error warning and passive, no ACK, lost arbitration,
transceiver, restarted) is counted per class and reported as :class:`BusErrorFrame`. A
frame that no controller can have made (29-bit, short, undefined classes, or sent by a
process on this host) reports nothing and is counted apart: on a vcan, or on udp_loopback,
any process can put an "error frame" on the bus.

Nothing here blocks the event loop: sends use ``timeout=0`` (a full buffer is an error,
never a wait), receiving is driven by :class:`SupervisedNotifier`, which cannot raise
into the loop and reads for a bounded time per wake-up, and tearing down a bus whose
receive thread must be joined happens in a worker thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from enum import IntFlag, StrEnum

import can
from can.notifier import MessageRecipient

# Re-open backoff: first retry after 100 ms (a bus-off restart takes the controller about
# that long), doubling up to 5 s so a missing interface costs a few syscalls a second at most.
BACKOFF_INITIAL_S = 0.1
BACKOFF_FACTOR = 2.0
BACKOFF_MAX_S = 5.0
# The receive thread of a bus without a file descriptor (python-can's virtual bus) wakes
# up at this interval to notice a stop; joining it waits at most this long plus margin.
NOTIFIER_THREAD_TIMEOUT_S = 0.1
NOTIFIER_JOIN_TIMEOUT_S = 1.0
# A readable descriptor is drained of up to this many frames per event-loop wake-up: a burst
# (the frames several ECUs send in the same millisecond, the backlog after the machine did
# not run us for a while) costs one loop iteration, not one per frame, and a flood still
# yields to the cyclic task between batches. 32 frames take well under a millisecond.
MAX_FRAMES_PER_WAKEUP = 32
# ... and for at most this long: under a flood a single read can cost more than usual (the
# bus skips unwanted datagrams inside it), so the count alone does not bound the time the
# cyclic task waits behind the reader. 1 ms of a 10 ms cycle.
READ_BUDGET_PER_WAKEUP_S = 0.001
# ... and for at most this share of the time, averaged, with this much in one go. A flood
# would otherwise have the reader take every moment the cycle leaves, and a real-time
# process that never sleeps starves the kernel's per-CPU work on its CPU (softirqs,
# workqueues) until the kernel preempts it for tens of ms to catch up: at 50k datagrams/s
# that gave 20-55 ms gaps in the 10 ms cycle. Beyond the share the descriptor is left
# unwatched until the share has built up again; the socket buffer holds what arrives
# meanwhile and the kernel drops what it cannot hold. The four partners' 400 frames/s take
# about 1 % of the time; 3 ms is the backlog of a 100 ms stall many times over.
READ_SHARE = 0.3
READ_SHARE_BURST_S = 0.003
# linux/can/error.h: an error frame is CAN_ERR_DLC bytes long, its identifier (in the
# 11-bit format, never CAN_EFF_FLAG) carries the error classes, its data the details.
CAN_ERR_DLC = 8

log = logging.getLogger(__name__)


class ErrorClass(IntFlag):
    """Error classes in a SocketCAN error frame's identifier (linux/can/error.h)."""

    TX_TIMEOUT = 0x001  # CAN_ERR_TX_TIMEOUT: the driver timed out a transmission
    LOSTARB = 0x002  # CAN_ERR_LOSTARB: lost arbitration (bit in data[0])
    CRTL = 0x004  # CAN_ERR_CRTL: controller status in data[1]
    PROT = 0x008  # CAN_ERR_PROT: protocol violation (type data[2], location data[3])
    TRX = 0x010  # CAN_ERR_TRX: transceiver status in data[4]
    ACK = 0x020  # CAN_ERR_ACK: no acknowledge on a transmission
    BUSOFF = 0x040  # CAN_ERR_BUSOFF: the controller went bus-off
    BUSERROR = 0x080  # CAN_ERR_BUSERROR: a bus error (may flood)
    RESTARTED = 0x100  # CAN_ERR_RESTARTED: the controller restarted after bus-off
    CNT = 0x200  # CAN_ERR_CNT: TX error counter in data[6], RX error counter in data[7]


KNOWN_ERROR_CLASSES = 0x3FF  # every class the kernel defines


class ControllerStatus(IntFlag):
    """data[1] of a CAN_ERR_CRTL error frame (linux/can/error.h CAN_ERR_CRTL_*)."""

    RX_OVERFLOW = 0x01
    TX_OVERFLOW = 0x02
    RX_WARNING = 0x04
    TX_WARNING = 0x08
    RX_PASSIVE = 0x10
    TX_PASSIVE = 0x20
    ACTIVE = 0x40  # back to error active


class ControllerState(StrEnum):
    """The CAN controller's fault-confinement state, as its error frames report it."""

    ACTIVE = "error_active"
    WARNING = "error_warning"  # an error counter reached 96: sending still allowed
    PASSIVE = "error_passive"  # an error counter above 127: sending still allowed
    BUS_OFF = "bus_off"  # TX error counter above 255: the controller may not send


@dataclass(frozen=True, slots=True)
class ErrorFrame:
    """A decoded SocketCAN error frame: classes from the identifier, details from the data."""

    classes: ErrorClass
    controller: ControllerStatus  # meaningful with ErrorClass.CRTL
    protocol_type: int  # data[2] with ErrorClass.PROT (CAN_ERR_PROT_* bits)
    protocol_location: int  # data[3] with ErrorClass.PROT (CAN_ERR_PROT_LOC_*)
    transceiver: int  # data[4] with ErrorClass.TRX (CAN_ERR_TRX_*)
    tx_errors: int | None  # data[6] with ErrorClass.CNT
    rx_errors: int | None  # data[7] with ErrorClass.CNT

    @property
    def forbids_sending(self) -> bool:
        """The controller may not send: only bus-off (error passive still sends)."""
        return ErrorClass.BUSOFF in self.classes

    @property
    def state(self) -> ControllerState | None:
        """The controller state this frame reports, None when it reports none."""
        if ErrorClass.BUSOFF in self.classes:
            return ControllerState.BUS_OFF
        if ErrorClass.RESTARTED in self.classes:
            return ControllerState.ACTIVE
        if ErrorClass.CRTL not in self.classes:
            return None
        return _controller_state(self.controller)

    def describe(self) -> str:
        """Class names and the details that go with them, for logs."""
        parts = [str(self.classes.name)]
        if ErrorClass.CRTL in self.classes:
            parts.append(f"controller={self.controller.name or 'unspecified'}")
        if ErrorClass.PROT in self.classes:
            parts.append(f"protocol=0x{self.protocol_type:02x}@0x{self.protocol_location:02x}")
        if ErrorClass.TRX in self.classes:
            parts.append(f"transceiver=0x{self.transceiver:02x}")
        if self.tx_errors is not None:
            parts.append(f"tec={self.tx_errors} rec={self.rx_errors}")
        return " ".join(parts)


def _controller_state(crtl: ControllerStatus) -> ControllerState | None:
    if crtl & (ControllerStatus.RX_PASSIVE | ControllerStatus.TX_PASSIVE):
        return ControllerState.PASSIVE
    if crtl & (ControllerStatus.RX_WARNING | ControllerStatus.TX_WARNING):
        return ControllerState.WARNING
    if crtl & ControllerStatus.ACTIVE:
        return ControllerState.ACTIVE
    return None  # buffer overflows only: no change of state


def decode_error_frame(msg: can.Message) -> ErrorFrame | str:
    """Decode an error frame as the kernel makes it; a string says why ``msg`` is not one.

    A controller's error frame has the 11-bit format with only defined class bits set,
    CAN_ERR_DLC data bytes, is neither remote nor FD, and was received (not sent by a
    process on this host: SocketCAN marks those, python-can reports ``is_rx=False``).
    Anything else carries no controller state (a forged or garbled frame).
    """
    if msg.is_extended_id:
        return "29-bit identifier (a controller's error frame has none)"
    if msg.is_remote_frame or msg.is_fd:
        return "remote or FD error frame"
    if not msg.is_rx:
        return "sent by a process on this host"
    classes = msg.arbitration_id
    if classes == 0 or classes & ~KNOWN_ERROR_CLASSES:
        return f"undefined error classes 0x{classes:x}"
    data = bytes(msg.data)
    if msg.dlc != CAN_ERR_DLC or len(data) != CAN_ERR_DLC:
        return f"DLC {msg.dlc} (an error frame has {CAN_ERR_DLC})"
    cls = ErrorClass(classes)
    counters = ErrorClass.CNT in cls
    return ErrorFrame(
        classes=cls,
        controller=ControllerStatus(data[1] & 0x7F),
        protocol_type=data[2],
        protocol_location=data[3],
        transceiver=data[4],
        tx_errors=data[6] if counters else None,
        rx_errors=data[7] if counters else None,
    )


class BusFaultKind(StrEnum):
    """Why the bus is not usable."""

    OPEN_FAILED = "open_failed"  # interface missing (or not up) when opening
    SEND_FAILED = "send_failed"  # send raised: transmit buffer full, interface down
    RECEIVE_FAILED = "receive_failed"  # receive raised: interface down or removed
    BUS_OFF = "bus_off"  # the controller reported bus-off in an error frame


class Backoff:
    """Delays between re-open attempts: initial, then multiplied, capped (s)."""

    def __init__(
        self,
        initial_s: float = BACKOFF_INITIAL_S,
        factor: float = BACKOFF_FACTOR,
        max_s: float = BACKOFF_MAX_S,
    ) -> None:
        if not (0.0 < initial_s <= max_s and factor >= 1.0):
            msg = f"need 0 < initial_s <= max_s and factor >= 1, got {initial_s}, {max_s}, {factor}"
            raise ValueError(msg)
        self.initial_s = initial_s
        self.factor = factor
        self.max_s = max_s
        self._next_s = initial_s

    def next_delay_s(self) -> float:
        """Return the delay before the next attempt (s); the one after it grows by the factor."""
        out = self._next_s
        self._next_s = min(self._next_s * self.factor, self.max_s)
        return out

    def reset(self) -> None:
        """Start again from the initial delay (after a recovered episode)."""
        self._next_s = self.initial_s


@dataclass(frozen=True, slots=True)
class BusDown:
    """An episode began: the bus became unusable."""

    episode: int
    kind: BusFaultKind
    detail: str
    at_s: float


@dataclass(frozen=True, slots=True)
class BusUp:
    """The bus works (first successful send after opening); ends an episode if one was open."""

    episode: int  # 0 for the first start without a fault
    outage_s: float
    attempts: int  # open attempts during the episode
    channel: str


@dataclass(frozen=True, slots=True)
class BusRetry:
    """A re-open attempt failed inside an episode (for debug logs; not once per episode)."""

    episode: int
    attempt: int
    detail: str
    retry_in_s: float


@dataclass(frozen=True, slots=True)
class BusErrorFrame:
    """An error frame was received (every one; the log rate-limits them).

    ``frame`` is None when it was not a controller's error frame (``detail`` says why);
    ``state`` is the controller state it left the bus in.
    """

    frame: ErrorFrame | None
    detail: str
    state: ControllerState
    total: int  # error frames received on this service's buses so far


BusEvent = BusDown | BusUp | BusRetry | BusErrorFrame


class SupervisedNotifier(can.Notifier):
    """A :class:`can.Notifier` that reports receive errors of file-descriptor buses.

    Upstream, an exception from ``recv`` in the event-loop reader callback escapes to the
    loop's exception handler and the dead descriptor stays registered (it stays readable,
    so the callback would spin). Here it is routed to the listeners' ``on_error``, exactly
    as python-can already does for its thread-based reader, and the descriptor is dropped.

    Upstream reads one frame per readable event; here the callback reads what is queued,
    up to :data:`MAX_FRAMES_PER_WAKEUP` frames and :data:`READ_BUDGET_PER_WAKEUP_S` of
    ``clock`` time, in order, and stops early when a listener stopped this notifier (a
    bus-off frame takes the bus down). What is left stays readable for the next wake-up.
    It does not stop for a due cycle: the cycle needs what arrived before its deadline.
    Reading takes at most :data:`READ_SHARE` of the time (a token bucket of
    :data:`READ_SHARE_BURST_S`): once it has used its share, the descriptor is unwatched
    until the share is back (counted in :attr:`read_pauses`).

    Nothing raises into the event loop: any exception of ``recv`` is a receive failure
    (the listeners' ``on_error``), and an exception of a listener drops that frame only
    (counted in :attr:`listener_errors`, the first one logged as a warning).
    """

    def __init__(self, bus: can.BusABC, listeners: Iterable[MessageRecipient],
                 timeout: float = 1.0,
                 loop: asyncio.AbstractEventLoop | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self.listener_errors = 0
        #: How often reading used up its share and the descriptor was left unwatched.
        self.read_pauses = 0
        self._credit_s = READ_SHARE_BURST_S
        self._credit_at_s = clock()
        self._resume: asyncio.TimerHandle | None = None
        super().__init__(bus, listeners, timeout=timeout, loop=loop)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop as upstream does; a pending return to reading is cancelled."""
        if self._resume is not None:
            self._resume.cancel()
            self._resume = None
        super().stop(timeout)

    def _on_message_available(self, bus: can.BusABC) -> None:
        start_s = self._clock()
        self._credit_s = min(READ_SHARE_BURST_S,
                             self._credit_s + (start_s - self._credit_at_s) * READ_SHARE)
        self._credit_at_s = start_s
        try:
            self._read_batch(bus, start_s)
        finally:
            self._credit_s -= self._clock() - start_s
            if self._credit_s < 0.0 and not self.stopped:
                self._pause(bus)

    def _pause(self, bus: can.BusABC) -> None:
        """Unwatch the descriptor until reading has its share again."""
        loop = self._loop
        if loop is None:
            return
        with contextlib.suppress(Exception):  # a bus that failed has no descriptor
            if loop.remove_reader(bus.fileno()):
                self.read_pauses += 1
                self._resume = loop.call_later(-self._credit_s / READ_SHARE,
                                               self._resume_reading, bus)

    def _resume_reading(self, bus: can.BusABC) -> None:
        self._resume = None
        if self.stopped or self._loop is None:
            return
        with contextlib.suppress(Exception):  # the bus went down meanwhile: nothing to watch
            self._loop.add_reader(bus.fileno(), self._on_message_available, bus)

    def _read_batch(self, bus: can.BusABC, start_s: float) -> None:
        try:
            for _ in range(MAX_FRAMES_PER_WAKEUP):
                msg = bus.recv(0)
                if msg is None:
                    return
                self._on_message_received(msg)
                if self.stopped or self._clock() - start_s >= READ_BUDGET_PER_WAKEUP_S:
                    return
        except Exception as exc:  # noqa: BLE001 - whatever recv raises is a receive failure
            with contextlib.suppress(Exception):
                if self._loop is not None:
                    self._loop.remove_reader(bus.fileno())
            try:
                self._on_error(exc)
            except Exception:  # noqa: BLE001 - a listener's handler failed (its bug)
                self._listener_failed()

    def _on_message_received(self, msg: can.Message) -> None:
        # Also the thread reader's entry point (through call_soon_threadsafe), so this is
        # where a listener's exception is stopped for every kind of bus.
        for callback in self.listeners:
            try:
                callback(msg)
            except Exception:  # noqa: BLE001 - one bad frame must not reach the loop
                self._listener_failed()

    def _listener_failed(self) -> None:
        self.listener_errors += 1
        level = logging.WARNING if self.listener_errors == 1 else logging.DEBUG
        log.log(level, "a receive listener raised (frame dropped, %d so far)",
                self.listener_errors, exc_info=True)


def uses_file_descriptor(bus: can.BusABC) -> bool:
    """Tell whether the bus has a descriptor (the Notifier then watches it in the loop)."""
    try:
        return bus.fileno() >= 0
    except NotImplementedError:
        return False


class _GenerationListener(can.Listener):
    """Forwards one bus generation's frames and errors; stale generations are ignored."""

    def __init__(self, owner: BusSupervisor, generation: int) -> None:
        self._owner = owner
        self._generation = generation

    def on_message_received(self, msg: can.Message) -> None:
        self._owner.handle_received(self._generation, msg)

    def on_error(self, exc: Exception) -> None:
        self._owner.report_fault(BusFaultKind.RECEIVE_FAILED, _describe(exc), self._generation)

    def stop(self) -> None:
        """Nothing to flush: frames were forwarded as they came."""


class BusSupervisor:
    """Opens the bus, forwards received frames, sends, and re-opens after faults.

    ``open_bus`` builds a new bus (raising when the interface is missing), ``on_frame``
    gets every received data frame on the event loop, ``on_event`` gets the episode events
    (to log them). Times come from ``clock`` (monotonic s).
    """

    def __init__(
        self,
        open_bus: Callable[[], can.BusABC],
        on_frame: Callable[[can.Message], None],
        on_event: Callable[[BusEvent], None],
        clock: Callable[[], float] = time.monotonic,
        backoff: Backoff | None = None,
    ) -> None:
        self._open_bus = open_bus
        self._on_frame = on_frame
        self._on_event = on_event
        self._clock = clock
        self._backoff = backoff or Backoff()
        self._bus: can.BusABC | None = None
        self._notifier: SupervisedNotifier | None = None
        self._generation = 0
        self._confirmed = False  # a send succeeded on the present bus
        self._wake = asyncio.Event()
        self._healthy_event = asyncio.Event()
        self._closed = False
        self._teardowns: set[asyncio.Task[None]] = set()
        # Episode bookkeeping: "episode 0" is the start-up until the bus first works; it is
        # not a fault. Fault episodes are numbered from 1.
        self.episode = 0
        self._episode_open = True
        self._episode_start_s = clock()
        self._attempts = 0
        self.faults_total: dict[BusFaultKind, int] = dict.fromkeys(BusFaultKind, 0)
        self.sends_dropped = 0
        self.sends_ok = 0
        self.error_frames = 0
        #: Error frames per class (a frame with several classes counts in each), and the
        #: ones that were not a controller's error frame.
        self.error_classes: dict[ErrorClass, int] = dict.fromkeys(ErrorClass, 0)
        self.error_frames_malformed = 0
        self.controller_state = ControllerState.ACTIVE

    @property
    def up(self) -> bool:
        """A bus is open (it may not have proved itself yet)."""
        return self._bus is not None

    @property
    def bus_error(self) -> bool:
        """True while a fault episode is open (bus down, or re-opened but not yet proven)."""
        return self._episode_open and self.episode > 0

    @property
    def healthy(self) -> bool:
        """A bus is open and a frame has been sent on it since it was opened."""
        return self._bus is not None and self._confirmed

    @property
    def channel(self) -> str:
        """The open bus's channel description, or '' when down."""
        return str(self._bus.channel_info) if self._bus is not None else ""

    def send(self, msg: can.Message) -> bool:
        """Send without blocking; False (counted) when the bus is down or the send fails."""
        bus = self._bus
        if bus is None:
            self.sends_dropped += 1
            return False
        try:
            bus.send(msg, timeout=0)
        except (can.CanError, OSError, ValueError) as exc:
            self.sends_dropped += 1
            self.report_fault(BusFaultKind.SEND_FAILED, _describe(exc), self._generation)
            return False
        self.sends_ok += 1
        if not self._confirmed:
            self._confirmed = True
            self._healthy_event.set()
            self._end_episode()
        return True

    def handle_received(self, generation: int, msg: can.Message) -> None:
        """Forward a data frame of the current bus; error frames are decoded and counted.

        Only a controller's error frame that reports bus-off (the one state in which it may
        not send) starts an episode and re-opens the bus; every other error frame is
        counted per class and reported as :class:`BusErrorFrame`.
        """
        if generation != self._generation or self._bus is None:
            return
        if msg.is_error_frame:
            self._handle_error_frame(generation, msg)
            return
        self._on_frame(msg)

    def _handle_error_frame(self, generation: int, msg: can.Message) -> None:
        self.error_frames += 1
        decoded = decode_error_frame(msg)
        if isinstance(decoded, str):
            self.error_frames_malformed += 1
            self._on_event(BusErrorFrame(None, decoded, self.controller_state, self.error_frames))
            return
        for cls in ErrorClass:
            if cls in decoded.classes:
                self.error_classes[cls] += 1
        state = decoded.state
        if state is not None:
            self.controller_state = state
        self._on_event(BusErrorFrame(decoded, decoded.describe(), self.controller_state,
                                     self.error_frames))
        if decoded.forbids_sending:
            self.report_fault(BusFaultKind.BUS_OFF, f"controller reported {decoded.describe()}",
                              generation)

    def report_fault(self, kind: BusFaultKind, detail: str, generation: int | None = None) -> None:
        """Take the bus down after a fault on it; a stale generation is ignored."""
        if generation is not None and generation != self._generation:
            return
        if self._bus is None:
            return
        self.faults_total[kind] += 1
        self._begin_episode(kind, detail)
        self._teardown()
        self._wake.set()

    async def run(self) -> None:
        """Keep a bus open until cancelled: open, wait for a fault, re-open with backoff."""
        while not self._closed:
            if self._bus is None:
                try:
                    bus = self._open_bus()
                except Exception as exc:  # noqa: BLE001 (any open failure is an episode, not a crash)
                    self.faults_total[BusFaultKind.OPEN_FAILED] += 1
                    detail = _describe(exc)
                    self._begin_episode(BusFaultKind.OPEN_FAILED, detail)
                    self._attempts += 1
                    delay = self._backoff.next_delay_s()
                    self._on_event(BusRetry(self.episode, self._attempts, detail, delay))
                    await asyncio.sleep(delay)
                    continue
                self._attempts += 1
                self._attach(bus)
            self._wake.clear()
            await self._wake.wait()
            if self._bus is None and not self._closed:
                # Re-open after a fault only after the backoff delay: a bus that fails at
                # once again (bus-off persisting) must not be hammered.
                await asyncio.sleep(self._backoff.next_delay_s())

    async def wait_healthy(self) -> None:
        """Return once a frame has been sent on an open bus."""
        await self._healthy_event.wait()

    async def close(self) -> None:
        """Stop receiving and shut the bus down (at service stop)."""
        self._closed = True
        self._teardown()
        self._wake.set()
        if self._teardowns:
            await asyncio.gather(*self._teardowns, return_exceptions=True)

    def _attach(self, bus: can.BusABC) -> None:
        self._generation += 1
        self._bus = bus
        self._confirmed = False
        self._notifier = SupervisedNotifier(
            bus,
            [_GenerationListener(self, self._generation)],
            timeout=NOTIFIER_THREAD_TIMEOUT_S,
            loop=asyncio.get_running_loop(),
            clock=self._clock,
        )

    def _teardown(self) -> None:
        bus, notifier = self._bus, self._notifier
        self._bus = None
        self._notifier = None
        self._confirmed = False
        self._healthy_event.clear()
        self._generation += 1
        if bus is None:
            return
        if notifier is not None and uses_file_descriptor(bus):
            # Descriptor readers are removed on the loop thread; nothing to join.
            notifier.stop(timeout=0.0)
            with contextlib.suppress(Exception):
                bus.shutdown()
            return
        task = asyncio.get_running_loop().create_task(
            asyncio.to_thread(_stop_and_shutdown, notifier, bus), name="bus-teardown"
        )
        self._teardowns.add(task)
        task.add_done_callback(self._teardowns.discard)

    def _begin_episode(self, kind: BusFaultKind, detail: str) -> None:
        if self._episode_open and self.episode > 0:
            return  # already in a fault episode: reported once, when it began
        self.episode += 1
        self._episode_open = True
        self._episode_start_s = self._clock()
        self._attempts = 0
        self._on_event(BusDown(self.episode, kind, detail, self._episode_start_s))

    def _end_episode(self) -> None:
        if not self._episode_open:
            return
        self._episode_open = False
        outage_s = self._clock() - self._episode_start_s if self.episode > 0 else 0.0
        self._on_event(BusUp(self.episode, outage_s, max(self._attempts, 1), self.channel))
        self._backoff.reset()
        self._attempts = 0


def _stop_and_shutdown(notifier: can.Notifier | None, bus: can.BusABC) -> None:
    if notifier is not None:
        notifier.stop(timeout=NOTIFIER_JOIN_TIMEOUT_S)
    with contextlib.suppress(Exception):
        bus.shutdown()


def _describe(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    cause = exc.__cause__
    if cause is not None and str(cause) not in text:
        text = f"{text}: {cause}"
    return text
