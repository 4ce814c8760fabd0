"""Absolute-deadline scheduling of the cyclic task: pure arithmetic, the clock is passed in.

Deadline k is ``start_s + k * period_s``, computed from the integer k rather than by adding
the period to the previous deadline, so rounding never accumulates and the schedule does
not drift however long the service runs. A late cycle does not shift the grid: the next
deadline stays where the grid puts it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# A wake-up counts as late (an overrun) only beyond this: the event loop's timer resolution
# is one millisecond (epoll rounds its timeout up), which is jitter, not an overrun.
DEFAULT_OVERRUN_TOLERANCE_S = 0.002


@dataclass(frozen=True, slots=True)
class Step:
    """The outcome of finishing one cycle: when to wake next and what was lost."""

    deadline_s: float  # absolute monotonic time of the next cycle
    index: int  # its index on the grid
    skipped: int  # whole cycles that were skipped because the loop was too late for them


class CyclicSchedule:
    """Deadlines on a fixed grid; counts overruns (late wake-ups) and skipped cycles."""

    def __init__(
        self,
        period_s: float,
        start_s: float,
        overrun_tolerance_s: float = DEFAULT_OVERRUN_TOLERANCE_S,
    ) -> None:
        if not (period_s > 0.0 and math.isfinite(period_s)):
            msg = f"period_s must be a positive finite number, got {period_s!r}"
            raise ValueError(msg)
        if not 0.0 <= overrun_tolerance_s < period_s:
            msg = f"overrun_tolerance_s must be in [0, period_s), got {overrun_tolerance_s!r}"
            raise ValueError(msg)
        self.period_s = period_s
        self.start_s = start_s
        self.overrun_tolerance_s = overrun_tolerance_s
        self.index = 0
        self.overruns = 0  # cycles that woke later than their deadline plus the tolerance
        self.skipped = 0  # cycles that never ran because the loop was a whole period late

    def deadline(self, index: int) -> float:
        """Absolute time of grid point ``index`` (s)."""
        return self.start_s + index * self.period_s

    @property
    def current_deadline_s(self) -> float:
        """Deadline of the cycle now due (s)."""
        return self.deadline(self.index)

    def woke(self, now_s: float) -> float:
        """Record the wake-up for the current deadline at ``now_s``; return its lateness (s).

        A wake-up later than the deadline plus the tolerance is an overrun.
        """
        lateness_s = now_s - self.current_deadline_s
        if lateness_s > self.overrun_tolerance_s:
            self.overruns += 1
        return lateness_s

    def advance(self, now_s: float) -> Step:
        """Finish the current cycle at ``now_s`` and move to the next due grid point.

        If ``now_s`` is already past the next deadline by one whole period or more, the
        cycles in between are skipped (counted) and the schedule resumes at the latest grid
        point not after ``now_s``: it runs at once, still on the grid.
        """
        nxt = self.index + 1
        behind = now_s - self.deadline(nxt)
        skip = math.floor(behind / self.period_s) if behind >= self.period_s else 0
        nxt += skip
        self.skipped += skip
        self.index = nxt
        return Step(deadline_s=self.deadline(nxt), index=nxt, skipped=skip)


class Pacer:
    """Fires at most once per interval, on the clock passed in (e.g. watchdog pings)."""

    def __init__(self, interval_s: float, start_s: float) -> None:
        if not interval_s > 0.0:
            msg = f"interval_s must be positive, got {interval_s!r}"
            raise ValueError(msg)
        self.interval_s = interval_s
        self._next_s = start_s

    def due(self, now_s: float) -> bool:
        """Report whether the interval has elapsed at ``now_s``; if so the next one starts."""
        if now_s < self._next_s:
            return False
        self._next_s = now_s + self.interval_s
        return True
