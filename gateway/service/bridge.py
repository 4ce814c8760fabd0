"""The asyncio CAN bridge: one TaskGroup of named tasks around the pure gateway core.

Tasks:

* ``bus``: :class:`BusSupervisor` keeps the bus open and re-opens it with backoff.
* ``rx``: every received frame is checked (E2E, DLC, SNA, range) and handed to the core.
  When the core's inverter command changes, it is sent immediately: a new fast-path ASR
  request reaches the inverter in the same cycle, not at the next tick.
* ``cyclic``: on absolute 10 ms deadlines: the frames received before the deadline, then
  ``core.tick``, then GW_InverterCommand, GW_TorqueFeedback and GW_TorqueLimits;
  GW_Diagnostics at its own 100 ms; the watchdog ping. Because the ping comes from this
  loop, a stalled loop stops the pings and systemd restarts the service.

The cycle has priority over what arrives. The reader callback reads for at most 1 ms per
wake-up; received frames wait in a bounded queue; the ``rx`` task works through it for at
most 1 ms and then yields, at once when the cycle's deadline has come; before each tick
the cyclic task applies the frames queued until then for at most 1 ms. A flood therefore
delays a cycle by a few milliseconds at most, never by the flood's length, and what does
not fit is dropped (oldest first, counted).

Receive times: each frame is judged at the time it was received, not when it is taken
from the queue. ``msg.timestamp`` is the kernel's receive time on SocketCAN and on
udp_loopback (SO_TIMESTAMPNS), python-can's ``time.time()`` on the virtual bus: wall-clock
time on every bus the service opens. The bridge runs on the monotonic clock, so it maps
the stamp by the frame's age: ``received = monotonic_now - (wall_now - stamp)``, with both
"now"s read together when the frame is queued. An age outside (0, 0.5 s] is not trusted
(a wall-clock step between the stamp and the read, or a bus without stamps): such a frame
is timed when it is queued. The core's time never runs backwards: a frame received before
the last tick (it waited behind it) is given the tick's time, the newest time the core has
seen; it is never judged later than that, and it is not a clock fault.

Command rate: the inverter command goes out every cycle (its DBC cycle time) plus at most
once per nominal period of each event-path sender (ASR, VCU_Demand, INV_Status: 10 ms)
when a received frame changed it. A sender that floods (a replay, a babbling node) gets
no more event sends than its DBC rate; the newest command still goes out in the next
cycle. The alive counter advances per frame sent, so the inverter's E2E check passes
whatever the mix; the inverter's timeout only needs the cyclic frames.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import math
import time
from collections.abc import Callable

import can

from gateway.core import CoreOutput, GatewayCore
from gateway.core.events import CoreEvent
from gateway.service import events as ev
from gateway.service.bus_supervisor import (
    BusDown,
    BusErrorFrame,
    BusEvent,
    BusRetry,
    BusSupervisor,
    BusUp,
)
from gateway.service.cyclic import CycleStats, CyclicSchedule, Pacer, TokenBucket
from gateway.service.events import EventLog, TransitionFolder
from gateway.service.sd_notify import NotifyError, SystemdNotifier
from gateway.wire.codec import Codec, EncodeError, Receiver, Transmitter
from gateway.wire.decode_result import DecodeError
from gateway.wire.frames import (
    AsrRequest,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
    InverterStatus,
    VcuDemand,
)

# The graceful stop ramps the torque through the core for at most this long; the unit's
# TimeoutStopSec (5 s) leaves room for the final frames and the exit.
STOP_RAMP_MAX_S = 2.0
# READY=1 waits for a working bus, but not forever: after this the service reports ready
# (with the bus fault in STATUS) so systemd does not kill a service that is doing its job,
# which is retrying the bus. Below the unit's TimeoutStartSec (15 s).
READY_GRACE_S = 5.0
# Saturation limits of GW_Diagnostics (the DBC's valid ranges; the next raw value is SNA).
DIAG_CYCLE_TIME_MAX_MS = 25.0
DIAG_COUNTER_MAX = 65534
# Received frames wait here between the reader callback and the core. 256 frames are
# 0.64 s of the four received messages at their DBC rates (400 frames/s): far more than a
# stall leaves behind, and under a flood the frames beyond it are the stale ones.
RX_QUEUE_MAX_FRAMES = 256
# The rx task works through the queue for at most this long before it yields to the
# loop (the cycle's timer, the socket reader), and stops at once when the cycle is due;
# the cyclic task applies the frames received before its deadline for at most this long
# before its tick: after a stall the backlog of the four senders (about 30 frames) fits,
# so the tick judges them at their receive times. 1 ms of a 10 ms cycle each.
RX_BUDGET_S = 0.001
PRE_TICK_RX_BUDGET_S = 0.001
# A receive stamp older than this is not believed (a wall-clock step while the frame was
# queued): the frame is timed when it is queued. Longer than any queueing the bounded
# queue allows at the DBC rates, far shorter than a clock step worth correcting.
MAX_RECEIVE_AGE_S = 0.5
# Received messages whose frames run the core's event path, and so may send a command.
EVENT_PATH_FRAMES = (AsrRequest, VcuDemand, InverterStatus)


def receive_time_s(stamp: float, now_s: float, wall_now_s: float) -> float:
    """Map a frame's wall-clock receive stamp (s) to the monotonic clock (s) by its age.

    ``now_s`` and ``wall_now_s`` are the two clocks read together; an age outside
    (0, :data:`MAX_RECEIVE_AGE_S`] or a stamp that is no number gives ``now_s``.
    """
    if not (isinstance(stamp, float | int) and math.isfinite(stamp) and stamp > 0.0):
        return now_s
    age_s = wall_now_s - stamp
    return now_s - age_s if 0.0 < age_s <= MAX_RECEIVE_AGE_S else now_s


@dataclasses.dataclass
class BridgeCounters:
    """What the bridge counted since start (for diagnostics, status and tests)."""

    rx_frames: int = 0
    rx_errors: int = 0
    rx_dropped: int = 0  # queue full: the oldest queued frame made room
    event_sends: int = 0
    event_sends_limited: int = 0  # a changed command the rate limit left to the next cycle
    cycles: int = 0
    encode_errors: int = 0


class Bridge:
    """Runs the gateway on one bus until :meth:`request_stop`, then stops gracefully.

    ``open_bus`` opens a new bus (raising when the interface is missing); ``describe``
    turns a core event into (level, event name, fields) for the log. Times come from
    ``clock`` (monotonic s): the same clock is passed to the core. ``wall_clock`` (s) is
    the clock of the frames' receive stamps (see the module notes).
    """

    def __init__(
        self,
        core: GatewayCore,
        open_bus: Callable[[], can.BusABC],
        log: EventLog,
        describe: Callable[[object], tuple[str, str, dict[str, object]]],
        *,
        codec: Codec | None = None,
        notifier: SystemdNotifier | None = None,
        watchdog_interval_s: float | None = None,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        stop_ramp_max_s: float = STOP_RAMP_MAX_S,
        ready_grace_s: float = READY_GRACE_S,
    ) -> None:
        self._core = core
        self._codec = codec or Codec()
        self._tx = Transmitter(self._codec)
        self._rx = Receiver(self._codec)
        self._log = log
        self._describe = describe
        self._notifier = notifier or SystemdNotifier({})
        self._clock = clock
        self._wall_clock = wall_clock
        self._stop_ramp_max_s = stop_ramp_max_s
        self._ready_grace_s = ready_grace_s
        self._period_s = _cycle_s(self._codec, InverterCommand)
        self._diag_every = max(1, round(_cycle_s(self._codec, GatewayDiagnostics) / self._period_s))
        self._next_diag_index = 0  # diagnostics are due at the first cycle at or after this
        self._watchdog_interval_s = watchdog_interval_s
        self._rxq: collections.deque[tuple[can.Message, float]] = collections.deque(
            maxlen=RX_QUEUE_MAX_FRAMES)
        self._rx_wake: asyncio.Event | None = None
        self._core_now_s = -math.inf  # the newest time given to the core
        self._event_limits = {
            self._codec.message_name(t): TokenBucket(_cycle_s(self._codec, t))
            for t in EVENT_PATH_FRAMES
        }
        self._folder = TransitionFolder()
        self._bus_error_unreported = False  # a fault episode began since the last diagnostics
        self._sup = BusSupervisor(open_bus, self._on_frame, self._on_bus_event, clock=clock)
        self._stop_requested: asyncio.Event | None = None
        self._stop_reason = ""
        self._stop_started_s: float | None = None
        self._last_sent_command: InverterCommand | None = None
        self._last_status = ""
        self._ready = False
        self.counters = BridgeCounters()
        self.schedule: CyclicSchedule | None = None
        self.stats = CycleStats()
        self.last_output: CoreOutput | None = None
        self.stopped_cleanly = False

    @property
    def supervisor(self) -> BusSupervisor:
        """The bus supervisor (fault state and counters)."""
        return self._sup

    def request_stop(self, reason: str) -> None:
        """Begin the graceful stop (signal handler): STOPPING=1, then the core's ramp."""
        if self._stop_started_s is not None:
            return
        self._stop_started_s = self._clock()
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
        if self._stop_started_s is not None:
            self._stop_requested.set()
        try:
            async with asyncio.TaskGroup() as tg:
                bus_task = tg.create_task(self._sup.run(), name="bus")
                rx_task = tg.create_task(self._rx_loop(), name="rx")
                cyclic = tg.create_task(self._cyclic_loop(), name="cyclic")
                await cyclic
                rx_task.cancel()
                bus_task.cancel()
        finally:
            await self._sup.close()
            self._notifier.close()

    # --- receive path ---------------------------------------------------------------

    def _on_frame(self, msg: can.Message) -> None:
        """Queue a received data frame with its receive time (reader callback, on the loop)."""
        received_s = receive_time_s(msg.timestamp, self._clock(), self._wall_clock())
        if len(self._rxq) == RX_QUEUE_MAX_FRAMES:
            self.counters.rx_dropped += 1  # the deque drops the oldest
            self._log.limited("warning", ev.RX_OVERFLOW, "rx", received_s,
                              queued=RX_QUEUE_MAX_FRAMES, dropped_total=self.counters.rx_dropped)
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
        """Run one received frame through the codec and the core at its receive time."""
        # The core's time never runs backwards: a frame that waited behind a tick is
        # judged at that tick's time, the newest the core has seen.
        now_s = received_s if received_s > self._core_now_s else self._core_now_s
        self._core_now_s = now_s
        self.counters.rx_frames += 1
        result = self._rx.receive(msg)
        if isinstance(result, DecodeError):
            self.counters.rx_errors += 1
            self._log.limited("warning", ev.RX_REJECTED,
                              f"{result.frame_id}:{result.kind.name}", now_s,
                              frame=result.message_name, frame_id=result.frame_id,
                              kind=result.kind.name, detail=result.detail)
        out = self._core.on_frame(result, now_s)
        if out is None:
            return
        self._log_core_events(out, now_s)
        if self._stop_started_s is not None:
            return  # the cyclic task's shutdown ramp is authoritative now
        self.last_output = out
        if out.inverter_command == self._last_sent_command:
            return
        limit = self._event_limits.get(result.message_name or "")
        if limit is not None and not limit.take(now_s):
            self.counters.event_sends_limited += 1
            return
        self.counters.event_sends += 1
        self._send_command(out.inverter_command)

    # --- cyclic task ----------------------------------------------------------------

    async def _cyclic_loop(self) -> None:
        start_s = self._clock()
        sched = CyclicSchedule(self._period_s, start_s)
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
        self.stats.record(wake_s)
        self.counters.cycles += 1
        # What arrived before the deadline counts for this tick (a frame that waited while
        # the loop was busy must not look missing); bounded, so a flood cannot hold the tick.
        self._drain(PRE_TICK_RX_BUDGET_S, wake_s)
        now_s = max(self._clock(), self._core_now_s)
        self._core_now_s = now_s
        if self._stop_started_s is not None:
            if self._stop_cycle(now_s, sched.index):
                return True
        else:
            out = self._core.tick(now_s)
            self.last_output = out
            self._log_core_events(out, now_s)
            self._send_cycle(out, sched.index)
            self._maybe_ready(now_s - start_s)
            self._update_status(out)
        self._release_folded(now_s)
        if watchdog is not None and watchdog.due(now_s):
            self._notify(lambda n: n.watchdog())
        step = sched.advance(self._clock())
        if lateness_s > sched.overrun_tolerance_s or step.skipped:
            self._log.limited("warning", ev.CYCLE_OVERRUN, "cyclic", now_s,
                              lateness_ms=round(lateness_s * 1e3, 3), skipped=step.skipped,
                              overruns=sched.overruns, skipped_total=sched.skipped)
        return False

    def _stop_cycle(self, now_s: float, index: int) -> bool:
        """One cycle of the graceful stop; True when the final frames have been sent."""
        assert self._stop_started_s is not None
        out = self._core.shutdown(now_s)
        self.last_output = out
        self._log_core_events(out, now_s)
        elapsed_s = now_s - self._stop_started_s
        final = out.safe_to_stop or elapsed_s >= self._stop_ramp_max_s
        # The last cycle also sends the diagnostics, so loggers see the final state.
        self._send_cycle(out, index, diag=final)
        if not final:
            return False
        self.stopped_cleanly = out.safe_to_stop
        self._log.emit(
            "info" if out.safe_to_stop else "warning", ev.GATEWAY_STOPPED,
            reason=self._stop_reason, ramp_s=round(elapsed_s, 3), safe=out.safe_to_stop,
            torque_command_nm=out.inverter_command.torque_command_nm,
            intervention_state=out.torque_feedback.intervention_state.name,
        )
        return True

    def _send_cycle(self, out: CoreOutput, index: int, *, diag: bool = False) -> None:
        self._send_command(out.inverter_command)
        self._send(out.torque_feedback)
        self._send(out.torque_limits)
        # On its own grid of cycle indices: when the scheduler skips the cycle a diagnostics
        # frame was due in, it goes out in the next cycle run instead of 100 ms later.
        if diag or index >= self._next_diag_index:
            frame = self._diagnostics(out)
            if self._send(frame) and frame.faults.bus_error:
                self._bus_error_unreported = False
            self._next_diag_index = (index // self._diag_every + 1) * self._diag_every

    def _diagnostics(self, out: CoreOutput) -> GatewayDiagnostics:
        sched = self.schedule
        overruns = (sched.overruns + sched.skipped) if sched is not None else 0
        # An episode is usually over by the time a frame can go out again (the first send
        # on the re-opened bus ends it), so a fault episode is remembered until a
        # diagnostics frame that says so has been sent.
        bus_error = out.faults.bus_error or self._sup.bus_error or self._bus_error_unreported
        faults = (out.faults if bus_error == out.faults.bus_error
                  else dataclasses.replace(out.faults, bus_error=bus_error))
        return GatewayDiagnostics(
            state=out.gateway_state,
            faults=faults,
            cycle_time_max_ms=min(self.stats.take_max_ms(), DIAG_CYCLE_TIME_MAX_MS),
            cycle_overruns=min(overruns, DIAG_COUNTER_MAX),
            # The core's count (codec rejections plus its own plausibility rejections) and
            # the error frames the controller reported.
            rx_error_count=min(out.diagnostics.rx_error_count + self._sup.error_frames,
                               DIAG_COUNTER_MAX),
        )

    def _send_command(self, cmd: InverterCommand) -> None:
        if self._send(cmd):
            self._last_sent_command = cmd

    def _send(self, frame: Frame) -> bool:
        try:
            msg = self._tx.encode(frame)
        except EncodeError as exc:
            self.counters.encode_errors += 1
            self._log.limited("error", ev.ENCODE_FAILED, type(frame).__name__,
                              self._clock(), frame=type(frame).__name__, detail=str(exc))
            return False
        return self._sup.send(msg)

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
            self._bus_error_unreported = True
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

def _cycle_s(codec: Codec, frame_type: type[Frame]) -> float:
    cycle_ms = codec.cycle_time_ms(frame_type)
    if cycle_ms is None or cycle_ms <= 0:
        msg = f"the DBC gives {frame_type.__name__} no cycle time (GenMsgCycleTime)"
        raise ValueError(msg)
    return cycle_ms / 1e3

