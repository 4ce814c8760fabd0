"""What the control loop hands to the telemetry: samples and events, never a wait.

:class:`TelemetryFeed` sits between the bridge and the publisher. The bridge calls it
from its cycle and its receive path; each call is a few attribute updates and at most
one append to a bounded queue (:class:`~gateway.service.telemetry.queueing.DropOldestQueue`),
so the cycle's cost does not depend on the broker. The samples keep references to the
core's (immutable) outputs; turning them into JSON is the publisher's work, in its own
task. No clock is read here: every time comes from the caller.

Two lanes: ``samples`` (state and health, the newest matter; while the broker is away
they are counted as dropped instead of queued) and ``events`` (every one matters: they
wait for the broker up to ``mqtt.event_queue_max``, oldest first).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from gateway.config import MqttConfig
from gateway.core import CoreOutput
from gateway.core.events import CoreEvent
from gateway.core.ysc.generic import YscStep
from gateway.service.telemetry.queueing import DropOldestQueue
from gateway.wire.frames import AsrRequest

# State and health samples waiting for the publisher: the publisher normally takes each
# within a loop iteration; 16 are 0.32 s of state at 50 Hz, so a publisher that was not
# run for a while publishes recent values, and a stuck one costs a bounded amount.
SAMPLE_QUEUE_MAX = 16
HEALTH_INTERVAL_S = 1.0  # the 1 Hz
# A sample is due this early: cycle times are sums of floats, and a rate that divides
# the cycle must not slip by one cycle on rounding (50 Hz = every second 10 ms cycle).
DUE_TOLERANCE_S = 0.001
# CAN ids whose frame rates the health message reports: the accepted ones, and at most
# this many (a bound for a bus that delivers every id).
MAX_COUNTED_IDS = 64


class RatePacer:
    """Due once per ``interval_s`` on a grid from the first call (pure, time passed in).

    A call that comes late (a stall) is due once; the grid then restarts from it, so no
    burst of catch-up samples follows.
    """

    def __init__(self, interval_s: float) -> None:
        if not (interval_s > 0.0 and math.isfinite(interval_s)):
            msg = f"interval_s must be positive and finite, got {interval_s!r}"
            raise ValueError(msg)
        self.interval_s = interval_s
        self._next_s: float | None = None

    def due(self, now_s: float) -> bool:
        """Tell whether a sample is due at ``now_s`` (s); if so the next one is scheduled."""
        nxt = self._next_s
        if nxt is not None and now_s + DUE_TOLERANCE_S < nxt:
            return False
        nxt = now_s if nxt is None else nxt
        nxt += self.interval_s
        if nxt <= now_s:  # late by more than an interval: restart the grid here
            nxt = now_s + self.interval_s
        self._next_s = nxt
        return True


@dataclass(frozen=True, slots=True)
class StateSample:
    """One state sample: the core output of a cycle, the ESP's latest request, and when."""

    seq: int
    time_s: float
    wall_time_s: float
    output: CoreOutput
    request: AsrRequest | None = None  # None: no valid ESP request received yet
    ysc: YscStep | None = None  # the generic yaw controller's cycle; None: not in that mode


@dataclass(frozen=True, slots=True)
class EventSample:
    """One event as the log emitted it (with the count it folded)."""

    seq: int
    wall_time_s: float
    event: CoreEvent
    folded: int


@dataclass(frozen=True, slots=True)
class HealthCounters:
    """The shell's counters at a health sample (the bridge fills it)."""

    cycles: int
    cycle_overruns: int
    cycles_skipped: int
    bus_up: bool
    bus_episodes: int
    bus_error_frames: int
    rx_frames: int
    rx_errors: int
    rx_dropped: int


@dataclass(frozen=True, slots=True)
class HealthSample:
    """One health sample: counters plus the cycle statistics of its interval."""

    seq: int
    time_s: float
    wall_time_s: float
    uptime_s: float
    interval_s: float
    counters: HealthCounters
    cycle_period_max_ms: float
    cycle_period_mean_ms: float
    frames_per_s: dict[int, float]
    dropped_samples: int
    dropped_events: int
    events_queued: int


Sample = StateSample | HealthSample


class TelemetryFeed:
    """The control loop's side of the telemetry (see the module notes).

    ``accepted_ids`` are the CAN ids whose rates health reports. ``wake`` is called after
    each push (the publisher sets its asyncio event there).
    """

    def __init__(self, cfg: MqttConfig, accepted_ids: frozenset[int] = frozenset()) -> None:
        self.cfg = cfg
        self.samples: DropOldestQueue[Sample] = DropOldestQueue(SAMPLE_QUEUE_MAX)
        self.events: DropOldestQueue[EventSample] = DropOldestQueue(cfg.event_queue_max)
        self.connected = False  # set by the publisher: samples are queued only then
        self.wake: Callable[[], None] = _nothing
        self._state = RatePacer(1.0 / cfg.state_rate_hz)
        self._health = RatePacer(HEALTH_INTERVAL_S)
        self._state_seq = 0
        self._health_seq = 0
        self._event_seq = 0
        self._not_queued = 0  # samples taken while disconnected
        self._counted = frozenset(sorted(accepted_ids)[:MAX_COUNTED_IDS])
        self._frames: dict[int, int] = dict.fromkeys(self._counted, 0)
        self._start_s: float | None = None
        self._last_health_s: float | None = None
        self._last_wake_s: float | None = None
        self._period_max_s = 0.0
        self._period_sum_s = 0.0
        self._periods = 0

    @property
    def dropped_samples(self) -> int:
        """State and health samples that were not published (queue full or disconnected)."""
        return self.samples.dropped + self._not_queued

    @property
    def dropped_events(self) -> int:
        """Events pushed out of the full event queue."""
        return self.events.dropped

    # --- called by the control loop ---------------------------------------------------

    def on_frame(self, arbitration_id: int) -> None:
        """Count one received frame of ``arbitration_id`` for the health rates."""
        if arbitration_id in self._counted:
            self._frames[arbitration_id] += 1

    def on_cycle(self, out: CoreOutput, now_s: float, wake_s: float, wall_s: float,
                 request: AsrRequest | None = None, *, ysc: YscStep | None = None) -> bool:
        """Record the cycle that woke at ``wake_s`` and produced ``out`` at ``now_s`` (s).

        ``wall_s`` is the wall-clock time (Unix s); ``request`` the ESP's latest valid
        request (None before the first); ``ysc`` the generic yaw controller's cycle
        (None in the default mode). Queues a state sample when one is due;
        returns True when a health sample is due (the bridge then calls :meth:`health`).
        """
        if self._start_s is None:
            self._start_s = now_s
            self._last_health_s = now_s
        last = self._last_wake_s
        if last is not None:
            period = wake_s - last
            self._period_sum_s += period
            self._periods += 1
            self._period_max_s = max(self._period_max_s, period)
        self._last_wake_s = wake_s
        if self._state.due(now_s):
            self._state_seq += 1
            self._offer(StateSample(self._state_seq - 1, now_s, wall_s, out, request, ysc))
        # The health pacer's first due call is the start itself: health covers a
        # whole interval, so the first sample is one interval later.
        return self._health.due(now_s) and now_s > self._start_s

    def health(self, counters: HealthCounters, now_s: float, wall_s: float) -> None:
        """Queue a health sample with the shell's ``counters`` at ``now_s`` (s)."""
        start = self._start_s if self._start_s is not None else now_s
        since = self._last_health_s if self._last_health_s is not None else start
        interval = max(now_s - since, 0.0)
        rates = {i: (n / interval if interval > 0.0 else 0.0) for i, n in self._frames.items()}
        self._frames = dict.fromkeys(self._counted, 0)
        mean = self._period_sum_s / self._periods if self._periods else 0.0
        self._health_seq += 1
        self._offer(HealthSample(
            seq=self._health_seq - 1, time_s=now_s, wall_time_s=wall_s,
            uptime_s=now_s - start, interval_s=interval, counters=counters,
            cycle_period_max_ms=self._period_max_s * 1e3, cycle_period_mean_ms=mean * 1e3,
            frames_per_s=rates, dropped_samples=self.dropped_samples,
            dropped_events=self.dropped_events, events_queued=len(self.events)))
        self._last_health_s = now_s
        self._period_max_s = 0.0
        self._period_sum_s = 0.0
        self._periods = 0

    def on_event(self, event: CoreEvent, folded: int, wall_s: float) -> None:
        """Queue ``event`` as the log emitted it (``folded`` earlier ones folded into it)."""
        self._event_seq += 1
        self.events.push(EventSample(self._event_seq - 1, wall_s, event, folded))
        self.wake()

    # --- internals ---------------------------------------------------------------------

    def _offer(self, sample: Sample) -> None:
        if not self.connected:
            self._not_queued += 1
            return
        self.samples.push(sample)
        self.wake()


def _nothing() -> None:
    """No publisher is listening yet."""
