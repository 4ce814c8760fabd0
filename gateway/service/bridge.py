"""The asyncio CAN bridge: one TaskGroup of named tasks around the pure gateway node.

Every frame rule (acceptance, receive checks, the event path and its rate limit, the
cyclic frames, the diagnostics grid, the graceful stop's ramp) is the
:class:`~gateway.node.GatewayNode`'s. The bridge keeps the I/O and the timing: it
stamps what arrives, schedules the cycle, bounds the time each wake-up works, supervises
the bus, talks to systemd and logs what the node reports.

Tasks:

* ``bus``: :class:`BusSupervisor` keeps the bus open and re-opens it with backoff.
* ``rx``: every received frame goes to :meth:`GatewayNode.on_message` at its receive
  time; what the node returns (a changed inverter command) is sent at once: a new
  fast-path ASR request reaches the inverter in the same cycle, not at the next tick.
* ``cyclic``: on absolute 10 ms deadlines: the frames received before the deadline, then
  :meth:`GatewayNode.cycle` and its frames; the watchdog ping. Because the ping comes
  from this loop, a stalled loop stops the pings and systemd restarts the service.

The cycle has priority over what arrives. The reader callback reads for at most 1 ms per
wake-up, and for at most 30 % of the time (``bus_supervisor.READ_SHARE``: a flood leaves
the process idle time, and the socket drops what it cannot hold); received frames wait
in a bounded queue; the ``rx`` task works through it for at most 1 ms and then yields,
at once when the cycle's deadline has come; before each cycle the cyclic task applies
the frames queued until then for at most 1 ms. A flood therefore
delays a cycle by a few milliseconds at most, never by the flood's length, and what does
not fit is dropped (oldest first, counted).

Receive times: each frame is judged at the time it was received, not when it is taken
from the queue. ``msg.timestamp`` is the kernel's receive time on SocketCAN and on
udp_loopback (SO_TIMESTAMPNS), python-can's ``time.time()`` on the virtual bus: wall-clock
time on every bus the service opens. The bridge runs on the monotonic clock, so it maps
the stamp by the frame's age: ``received = monotonic_now - (wall_now - stamp)``, with both
"now"s read together when the frame is queued. An age outside (0, 0.5 s] is not trusted
(a wall-clock step between the stamp and the read, or a bus without stamps): such a frame
is timed when it is queued. The node never lets the core's time run backwards (a frame
that waited behind a cycle is judged at the cycle's time), and that is not a clock fault.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import math
import time
from collections.abc import Callable

import can

from gateway.core import CoreOutput
from gateway.core.events import CoreEvent
from gateway.node import GatewayNode, NodeStep, ShellStatus
from gateway.service import events as ev
from gateway.service.bus_supervisor import (
    BusDown,
    BusErrorFrame,
    BusEvent,
    BusRetry,
    BusSupervisor,
    BusUp,
)
from gateway.service.cyclic import CyclicSchedule, Pacer
from gateway.service.events import EventLog, TransitionFolder
from gateway.service.recording import Recorder
from gateway.service.sd_notify import NotifyError, SystemdNotifier
from gateway.service.telemetry.feed import HealthCounters, TelemetryFeed
from gateway.service.telemetry.publisher import MqttPublisher

# READY=1 waits for a working bus, but not forever: after this the service reports ready
# (with the bus fault in STATUS) so systemd does not kill a service that is doing its job,
# which is retrying the bus. Below the unit's TimeoutStartSec (15 s).
READY_GRACE_S = 5.0
# Received frames wait here between the reader callback and the node. 256 frames are
# 0.64 s of the four received messages at their DBC rates (400 frames/s): far more than a
# stall leaves behind, and under a flood the frames beyond it are the stale ones.
RX_QUEUE_MAX_FRAMES = 256
# The rx task works through the queue for at most this long before it yields to the
# loop (the cycle's timer, the socket reader), and stops at once when the cycle is due;
# the cyclic task applies the frames received before its deadline for at most this long
# before its cycle: after a stall the backlog of the four senders (about 30 frames) fits,
# so the cycle judges them at their receive times. 1 ms of a 10 ms cycle each.
RX_BUDGET_S = 0.001
PRE_TICK_RX_BUDGET_S = 0.001
# A receive stamp older than this is not believed (a wall-clock step while the frame was
# queued): the frame is timed when it is queued. Longer than any queueing the bounded
# queue allows at the DBC rates, far shorter than a clock step worth correcting.
MAX_RECEIVE_AGE_S = 0.5
# After the graceful stop's final frames the telemetry publisher gets this long to publish
# status offline and disconnect; then it is cancelled. The unit's TimeoutStopSec (5 s)
# covers the ramp (at most 2 s), this and the exit.
TELEMETRY_CLOSE_S = 1.0


# The two clocks count as read at one instant when the monotonic clock moved at most this
# much around the wall-clock read. Three reads take about a microsecond; a process that
# is preempted between them (milliseconds on a loaded machine, more in a UML guest) would
# shift every frame's receive time by the preemption and make two frames look closer
# than the bus carried them, which the arrival-rate supervision takes for a flood.
CLOCK_PAIR_SPREAD_S = 50e-6
CLOCK_PAIR_TRIES = 4  # beyond these the narrowest pair is taken


def read_clock_pair(clock: Callable[[], float],
                    wall_clock: Callable[[], float]) -> tuple[float, float]:
    """Read the monotonic and the wall clock as at one instant: (monotonic s, wall s).

    The wall clock is read between two monotonic reads; a pair whose monotonic reads are
    more than :data:`CLOCK_PAIR_SPREAD_S` apart (a preemption) is read again, and the
    narrowest of :data:`CLOCK_PAIR_TRIES` is taken. The monotonic time is the middle.
    """
    best: tuple[float, float, float] | None = None
    for _ in range(CLOCK_PAIR_TRIES):
        before = clock()
        wall = wall_clock()
        after = clock()
        spread = after - before
        if best is None or spread < best[0]:
            best = (spread, 0.5 * (before + after), wall)
        if spread <= CLOCK_PAIR_SPREAD_S:
            break
    assert best is not None
    return best[1], best[2]


def receive_time_s(stamp: float, now_s: float, wall_now_s: float) -> float:
    """Map a frame's wall-clock receive stamp (s) to the monotonic clock (s) by its age.

    ``now_s`` and ``wall_now_s`` are the two clocks read together; an age outside
    (0, :data:`MAX_RECEIVE_AGE_S`] or a stamp that is no number gives ``now_s``.
    """
    if not (isinstance(stamp, float | int) and math.isfinite(stamp) and stamp > 0.0):
        return now_s
    age_s = wall_now_s - stamp
    return now_s - age_s if 0.0 < age_s <= MAX_RECEIVE_AGE_S else now_s


@dataclasses.dataclass(frozen=True, slots=True)
class BridgeCounters:
    """What the bridge counted since start: the node's counts and the receive queue's."""

    rx_frames: int = 0
    rx_errors: int = 0
    rx_dropped: int = 0  # queue full: the oldest queued frame made room
    event_sends: int = 0
    event_sends_limited: int = 0  # a changed command the rate limit left to the next cycle
    cycles: int = 0
    encode_errors: int = 0


class Bridge:
    """Runs ``node`` on one bus until :meth:`request_stop`, then stops gracefully.

    ``open_bus`` opens a new bus (raising when the interface is missing); ``describe``
    turns a core event into (level, event name, fields) for the log. Times come from
    ``clock`` (monotonic s): the node gets them. ``wall_clock`` (s) is the clock of the
    frames' receive stamps (see the module notes).
    """

    def __init__(
        self,
        node: GatewayNode,
        open_bus: Callable[[], can.BusABC],
        log: EventLog,
        describe: Callable[[object], tuple[str, str, dict[str, object]]],
        *,
        notifier: SystemdNotifier | None = None,
        watchdog_interval_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        ready_grace_s: float = READY_GRACE_S,
        recorder: Recorder | None = None,
        publisher: MqttPublisher | None = None,
    ) -> None:
        self.node = node
        # Recording (optional): every received and sent frame goes to its bounded queue;
        # its own thread writes the file, so the disk never holds up the loop.
        self.recorder = recorder
        # Telemetry (optional): the cycle and the receive path only feed its bounded
        # queues; the publisher is a task of its own that alone awaits the broker.
        self.publisher = publisher
        self._telemetry: TelemetryFeed | None = publisher.feed if publisher else None
        self._log = log
        self._describe = describe
        self._notifier = notifier or SystemdNotifier({})
        self._clock = clock
        self._wall_clock = wall_clock
        self._ready_grace_s = ready_grace_s
        self._watchdog_interval_s = watchdog_interval_s
        self._rxq: collections.deque[tuple[can.Message, float]] = collections.deque(
            maxlen=RX_QUEUE_MAX_FRAMES)
        self._rx_wake: asyncio.Event | None = None
        self._rx_dropped = 0
        self._folder = TransitionFolder()
        self._sup = BusSupervisor(open_bus, self._on_frame, self._on_bus_event, clock=clock)
        self._stop_requested: asyncio.Event | None = None
        self._stop_reason = ""
        self._last_status = ""
        self._ready = False
        self.schedule: CyclicSchedule | None = None
        self.stopped_cleanly = False

    @property
    def supervisor(self) -> BusSupervisor:
        """The bus supervisor (fault state and counters)."""
        return self._sup

    @property
    def counters(self) -> BridgeCounters:
        """A snapshot of what the node and the receive queue counted."""
        c = self.node.counters
        return BridgeCounters(rx_frames=c.rx_frames, rx_errors=c.rx_errors,
                              rx_dropped=self._rx_dropped, event_sends=c.event_sends,
                              event_sends_limited=c.event_sends_limited, cycles=c.cycles,
                              encode_errors=c.encode_errors)

    @property
    def last_output(self) -> CoreOutput | None:
        """The core output whose frames the node sent last."""
        return self.node.last_output

    def request_stop(self, reason: str) -> None:
        """Begin the graceful stop (signal handler): STOPPING=1, then the node's ramp."""
        if not self.node.request_stop(self._clock()):
            return
        self._stop_reason = reason
        self._log.emit("info", ev.GATEWAY_STOPPING, reason=reason)
        self._notify(lambda n: n.stopping(f"stopping ({reason}): ramping torque to a safe value"))
        if self._stop_requested is not None:
            self._stop_requested.set()

    async def run(self) -> None:
        """Run every task until the graceful stop has sent its final frames."""
        self._rx_wake = asyncio.Event()
        if self._rxq:
            self._rx_wake.set()
        self._stop_requested = asyncio.Event()
        if self.node.stopping:
            self._stop_requested.set()
        try:
            async with asyncio.TaskGroup() as tg:
                bus_task = tg.create_task(self._sup.run(), name="bus")
                rx_task = tg.create_task(self._rx_loop(), name="rx")
                cyclic = tg.create_task(self._cyclic_loop(), name="cyclic")
                publisher = self.publisher
                telemetry_task = (tg.create_task(publisher.run(), name="telemetry")
                                  if publisher is not None else None)
                await cyclic
                rx_task.cancel()
                bus_task.cancel()
                if telemetry_task is not None and publisher is not None:
                    publisher.request_close()
                    await asyncio.wait({telemetry_task}, timeout=TELEMETRY_CLOSE_S)
                    telemetry_task.cancel()
        finally:
            await self._sup.close()
            self._notifier.close()

    # --- receive path ---------------------------------------------------------------

    def _on_frame(self, msg: can.Message) -> None:
        """Queue a received data frame with its receive time (reader callback, on the loop)."""
        if self.recorder is not None:
            self.recorder.received(msg)
        received_s = receive_time_s(msg.timestamp,
                                    *read_clock_pair(self._clock, self._wall_clock))
        if len(self._rxq) == RX_QUEUE_MAX_FRAMES:
            self._rx_dropped += 1  # the deque drops the oldest
            self._log.limited("warning", ev.RX_OVERFLOW, "rx", received_s,
                              queued=RX_QUEUE_MAX_FRAMES, dropped_total=self._rx_dropped)
        self._rxq.append((msg, received_s))
        if self._rx_wake is not None:
            self._rx_wake.set()

    def _cycle_due(self) -> bool:
        """Tell whether the cycle's deadline has come (receive work then stops for it)."""
        sched = self.schedule
        return sched is not None and self._clock() >= sched.current_deadline_s

    async def _rx_loop(self) -> None:
        assert self._rx_wake is not None
        while True:
            if not self._rxq:
                self._rx_wake.clear()
                await self._rx_wake.wait()
            self._drain(RX_BUDGET_S, math.inf, yield_to_cycle=True)
            # Yield even with frames left: the cycle's timer and the reader run in between.
            await asyncio.sleep(0)

    def _drain(self, budget_s: float, until_s: float, *, yield_to_cycle: bool = False) -> int:
        """Apply queued frames received by ``until_s`` for at most ``budget_s``; return how many.

        With ``yield_to_cycle`` it also stops as soon as the cycle's deadline has come.
        """
        queue = self._rxq
        start_s = self._clock()
        done = 0
        while queue and queue[0][1] <= until_s:
            msg, received_s = queue.popleft()
            self._apply(msg, received_s)
            done += 1
            if self._clock() - start_s >= budget_s or (yield_to_cycle and self._cycle_due()):
                break
        return done

    def _apply(self, msg: can.Message, received_s: float) -> None:
        """Hand one received frame to the node at its receive time; send what it returns."""
        step = self.node.on_message(msg, received_s)
        if self._telemetry is not None:
            self._telemetry.on_frame(msg.arbitration_id)
        rejected = step.rejected
        if rejected is not None:
            self._log.limited("warning", ev.RX_REJECTED,
                              f"{rejected.frame_id}:{rejected.kind.name}", step.now_s,
                              frame=rejected.message_name, frame_id=rejected.frame_id,
                              kind=rejected.kind.name, detail=rejected.detail)
        if step.output is not None:
            self._log_core_events(step.output, step.now_s)
        self._send(step)

    # --- cyclic task ----------------------------------------------------------------

    async def _cyclic_loop(self) -> None:
        start_s = self._clock()
        sched = CyclicSchedule(self.node.period_s, start_s)
        self.schedule = sched
        watchdog = (Pacer(self._watchdog_interval_s, start_s)
                    if self._watchdog_interval_s is not None else None)
        while True:
            delay_s = sched.current_deadline_s - self._clock()
            if delay_s > 0.0:
                await asyncio.sleep(delay_s)
            if self._run_cycle(sched, watchdog, start_s):
                return

    def _run_cycle(self, sched: CyclicSchedule, watchdog: Pacer | None, start_s: float) -> bool:
        """One cycle at its wake-up; True when the graceful stop has sent its final frames."""
        wake_s = self._clock()
        lateness_s = sched.woke(wake_s)
        # What arrived before the deadline counts for this cycle (a frame that waited while
        # the loop was busy must not look missing); bounded, so a flood cannot hold it.
        self._drain(PRE_TICK_RX_BUDGET_S, wake_s)
        sup = self._sup
        stopping = self.node.stopping
        step = self.node.cycle(self._clock(), sched.index, ShellStatus(
            wake_s=wake_s, bus_error=sup.bus_error, bus_episodes=sup.episode,
            bus_error_frames=sup.error_frames, cycle_overruns=sched.overruns + sched.skipped))
        out = step.output
        assert out is not None  # a cycle always has an output
        now_s = step.now_s
        self._log_core_events(out, now_s)
        self._send(step)
        feed = self._telemetry
        ysc = self.node.ysc
        if feed is not None and feed.on_cycle(out, now_s, wake_s, self._wall_clock(),
                                              self.node.last_request,
                                              ysc=ysc.last if ysc is not None else None):
            feed.health(self._health_counters(sched), now_s, self._wall_clock())
        if step.final:
            self._stopped(out, now_s)
            return True
        if not stopping:
            self._maybe_ready(now_s - start_s)
            self._update_status(out)
        self._release_folded(now_s)
        if watchdog is not None and watchdog.due(now_s):
            self._notify(lambda n: n.watchdog())
        step_next = sched.advance(self._clock())
        if lateness_s > sched.overrun_tolerance_s or step_next.skipped:
            self._log.limited("warning", ev.CYCLE_OVERRUN, "cyclic", now_s,
                              lateness_ms=round(lateness_s * 1e3, 3),
                              skipped=step_next.skipped, overruns=sched.overruns,
                              skipped_total=sched.skipped)
        return False

    def _health_counters(self, sched: CyclicSchedule) -> HealthCounters:
        sup = self._sup
        c = self.node.counters
        return HealthCounters(
            cycles=c.cycles, cycle_overruns=sched.overruns, cycles_skipped=sched.skipped,
            bus_up=sup.healthy, bus_episodes=sup.episode, bus_error_frames=sup.error_frames,
            rx_frames=c.rx_frames, rx_errors=c.rx_errors, rx_dropped=self._rx_dropped)

    def _stopped(self, out: CoreOutput, now_s: float) -> None:
        """Log how the graceful stop ended, once it has sent its final frames."""
        started_s = self.node.stop_started_s
        assert started_s is not None
        self.stopped_cleanly = out.safe_to_stop
        self._log.emit(
            "info" if out.safe_to_stop else "warning", ev.GATEWAY_STOPPED,
            reason=self._stop_reason, ramp_s=round(now_s - started_s, 3),
            safe=out.safe_to_stop, torque_command_nm=out.inverter_command.torque_command_nm,
            intervention_state=out.torque_feedback.intervention_state.name,
        )

    def _send(self, step: NodeStep) -> None:
        """Send the node's frames in order; report refused ones and encode failures."""
        for failure in step.encode_failures:
            self._log.limited("error", ev.ENCODE_FAILED, failure.frame, self._clock(),
                              frame=failure.frame, detail=failure.detail)
        for msg in step.frames:
            if not self._sup.send(msg):
                self.node.send_failed(msg)
            elif self.recorder is not None:
                self.recorder.sent(msg)

    # --- systemd and logs -----------------------------------------------------------

    def _maybe_ready(self, since_start_s: float) -> None:
        if self._ready:
            return
        if self._sup.healthy or since_start_s >= self._ready_grace_s:
            self._ready = True
            status = self._status_line()
            self._last_status = status
            self._notify(lambda n: n.ready(status))
            self._log.emit("info", ev.GATEWAY_READY, bus_healthy=self._sup.healthy,
                           status=status)

    def _update_status(self, out: CoreOutput) -> None:
        status = self._status_line(out)
        if self._ready and status != self._last_status:
            self._last_status = status
            self._notify(lambda n: n.status(status))

    def _status_line(self, out: CoreOutput | None = None) -> str:
        out = out or self.last_output
        state = out.gateway_state.name if out is not None else "INIT"
        bus = (f"bus up ({self._sup.channel})" if self._sup.healthy
               else f"bus down (episode {self._sup.episode}, retrying)")
        faults = (
            [f.name for f in dataclasses.fields(out.faults) if getattr(out.faults, f.name)]
            if out is not None else []
        )
        return f"state {state}, {bus}, faults: {', '.join(faults) or 'none'}"

    def _notify(self, action: Callable[[SystemdNotifier], bool]) -> None:
        try:
            action(self._notifier)
        except NotifyError as exc:
            self._log.limited("warning", ev.NOTIFY_FAILED, "notify", self._clock(),
                              detail=str(exc))

    def _on_bus_event(self, event: BusEvent) -> None:
        if isinstance(event, BusDown):
            self._log.emit("warning", ev.BUS_DOWN, episode=event.episode,
                           kind=event.kind.value, detail=event.detail)
        elif isinstance(event, BusErrorFrame):
            classes = event.frame.classes.name if event.frame is not None else "not_a_report"
            self._log.limited("warning", ev.BUS_ERROR_FRAME, str(classes), self._clock(),
                              classes=classes, detail=event.detail, state=event.state.value,
                              error_frames=event.total)
        elif isinstance(event, BusUp):
            self._log.emit("info", ev.BUS_UP, episode=event.episode, channel=event.channel,
                           outage_s=round(event.outage_s, 3), attempts=event.attempts)
        elif isinstance(event, BusRetry):
            # Not rate-limited: the backoff already spaces retries (at most one per 5 s).
            self._log.emit("debug", ev.BUS_RETRY, episode=event.episode,
                           attempt=event.attempt, detail=event.detail,
                           retry_in_s=round(event.retry_in_s, 3))

    def _log_core_events(self, out: CoreOutput, now_s: float) -> None:
        # State changes are never lost: a key that flaps (alternating replays, a marginal
        # signal) is folded into its latest event once a second with the count held back,
        # so the log still ends with the state that holds. The others are logged as they
        # come (one-shot: trip, shutdown) or rate-limited at their source (per frame).
        for item in out.events:
            if isinstance(item, CoreEvent) and item.kind in ev.FOLDED_KINDS:
                for passed, folded in self._folder.offer(ev.fold_key(item), now_s, item):
                    self._log_event(passed, folded)
            else:
                self._log_event(item, 0)

    def _release_folded(self, now_s: float) -> None:
        for item, folded in self._folder.due(now_s):
            self._log_event(item, folded)

    def _log_event(self, item: object, folded: int) -> None:
        level, name, fields = self._describe(item)
        if folded:
            fields["folded"] = folded
        self._log.emit(level, name, **fields)
        if self._telemetry is not None and isinstance(item, CoreEvent):
            self._telemetry.on_event(item, folded, self._wall_clock())
