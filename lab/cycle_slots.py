"""Which cycles of a cyclic frame never arrived, and which arrived late.

The sender schedules on an absolute grid (slot k is due ``k`` periods after its start),
so a frame can be late but never early. An arrival is assigned to the grid slot whose
on-time instant precedes it: a frame late by up to almost a whole period still lands in
its own slot. A sender that ran later than that catches up on the grid (it sends the
late cycle and then the next one at once), which leaves an empty slot followed by a
slot with two frames: the cycle was late, not missed. An empty slot is a *missing*
cycle only when no surplus frame after it makes it up: the sender skipped it, or the
frame was lost on the way. That is what a receiver's timeout counts; how late frames
were is reported apart (late frames, the longest gap).
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass

# An on-time frame may come this much before the typical arrival phase: the sender's
# timer and the kernel's delivery jitter by a fraction of a millisecond.
EARLY_MARGIN_S = 0.001


@dataclass(frozen=True, slots=True)
class CycleAccount:
    """The cycles of one stream of arrivals."""

    cycles: int  # grid slots from the first to the last arrival
    frames: int  # arrivals
    missing_times: list[float]  # centre time of each cycle whose frame never came (s)
    late_frames: int  # arrivals more than half a period after their on-time instant


def _grid(times: Sequence[float], period_s: float) -> tuple[float, list[int]]:
    """Start of slot 0 (s) and the slot of each arrival."""
    t0 = times[0]
    # Offsets from the first arrival folded into [-P/2, P/2): the median is the on-time
    # phase however the grid lies against t = 0.
    offsets = [((t - t0 + period_s / 2) % period_s) - period_s / 2 for t in times]
    start = t0 + statistics.median(offsets) - EARLY_MARGIN_S
    return start, [math.floor((t - start) / period_s) for t in times]


def account(times: Sequence[float], period_s: float) -> CycleAccount:
    """Count missing and late cycles of sorted arrival ``times`` (s), period ``period_s``."""
    if period_s <= 0.0:
        msg = f"period_s must be positive, got {period_s!r}"
        raise ValueError(msg)
    if len(times) < 2:
        return CycleAccount(len(times), len(times), [], 0)
    start, slots = _grid(times, period_s)
    counts = Counter(slots)
    holes: deque[int] = deque()
    made_up = 0  # cycles whose frame came a whole period late or more
    for k in range(min(slots), max(slots) + 1):
        n = counts.get(k, 0)
        if n == 0:
            holes.append(k)
        # A surplus frame is the late frame of the oldest open cycle: frames keep order.
        for _ in range(n - 1):
            if holes:
                holes.popleft()
                made_up += 1
    late = made_up + sum(1 for t, k in zip(times, slots, strict=True)
                         if t - (start + EARLY_MARGIN_S + k * period_s) > period_s / 2)
    return CycleAccount(
        cycles=max(slots) - min(slots) + 1,
        frames=len(times),
        missing_times=[start + (k + 0.5) * period_s for k in holes],
        late_frames=late,
    )


def max_gap_s(times: Sequence[float]) -> float:
    """Longest interval between consecutive arrivals (s)."""
    return max((b - a for a, b in itertools.pairwise(times)), default=0.0)
