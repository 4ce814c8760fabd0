"""Absolute-deadline scheduling arithmetic, driven by a fake clock."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.node import CycleStats, TokenBucket
from gateway.service.cyclic import CyclicSchedule, Pacer

PERIOD_S = 0.010


def test_deadlines_on_grid_without_drift() -> None:
    """After a million on-time cycles the deadline is exactly start + k * period."""
    s = CyclicSchedule(PERIOD_S, start_s=100.0)
    for _ in range(1_000_000):
        step = s.advance(s.current_deadline_s + 0.0004)
    assert step.index == 1_000_000
    assert step.deadline_s == 100.0 + 1_000_000 * PERIOD_S
    assert s.overruns == 0
    assert s.skipped == 0


def test_late_cycle_does_not_shift_the_grid() -> None:
    """A cycle finishing 6 ms late keeps the next deadline on the grid."""
    s = CyclicSchedule(PERIOD_S, start_s=0.0)
    step = s.advance(0.016)
    assert step.deadline_s == pytest.approx(0.010)
    assert step.skipped == 0
    step = s.advance(0.0105)
    assert step.deadline_s == pytest.approx(0.020)


def test_stall_skips_whole_cycles_and_counts_them() -> None:
    """A 35 ms stall skips the cycles it swallowed and resumes on the grid at once."""
    s = CyclicSchedule(PERIOD_S, start_s=0.0)
    step = s.advance(0.035)
    assert step.skipped == 2
    assert step.deadline_s == pytest.approx(0.030)
    assert s.skipped == 2


def test_overrun_counted_beyond_tolerance_only() -> None:
    """A wake-up 1 ms late is timer jitter; 3 ms late is an overrun."""
    s = CyclicSchedule(PERIOD_S, start_s=0.0, overrun_tolerance_s=0.002)
    assert s.woke(0.001) == pytest.approx(0.001)
    assert s.overruns == 0
    s.advance(0.002)
    s.woke(0.013)
    assert s.overruns == 1


def test_invalid_period_rejected() -> None:
    """A zero or non-finite period is refused with the parameter named."""
    with pytest.raises(ValueError, match="period_s"):
        CyclicSchedule(0.0, start_s=0.0)
    with pytest.raises(ValueError, match="period_s"):
        CyclicSchedule(float("inf"), start_s=0.0)
    with pytest.raises(ValueError, match="overrun_tolerance_s"):
        CyclicSchedule(PERIOD_S, start_s=0.0, overrun_tolerance_s=PERIOD_S)


@given(
    st.lists(st.floats(min_value=0.0, max_value=0.05, allow_nan=False), min_size=1,
             max_size=200)
)
def test_next_deadline_is_on_grid_and_never_far_in_the_past(delays: list[float]) -> None:
    """Whatever the work time, the next deadline is a grid point no more than one period old."""
    s = CyclicSchedule(PERIOD_S, start_s=5.0)
    for d in delays:
        now = max(s.current_deadline_s, 5.0) + d
        step = s.advance(now)
        k = round((step.deadline_s - 5.0) / PERIOD_S)
        assert step.deadline_s == pytest.approx(5.0 + k * PERIOD_S, abs=1e-9)
        assert step.deadline_s > now - PERIOD_S - 1e-12


def test_cycle_stats_report_max_period_and_reset() -> None:
    """The longest wake-to-wake period is reported in ms, then forgotten."""
    c = CycleStats()
    for t in (0.0, 0.010, 0.0225, 0.0325):
        c.record(t)
    assert c.take_max_ms() == pytest.approx(12.5)
    assert c.take_max_ms() == 0.0
    c.record(0.0436)
    assert c.take_max_ms() == pytest.approx(11.1)


def test_pacer_fires_once_per_interval() -> None:
    """The pacer fires at start, then not before the interval has elapsed."""
    p = Pacer(0.5, start_s=10.0)
    assert p.due(10.0)
    assert not p.due(10.3)
    assert p.due(10.5)
    assert not p.due(10.9)
    assert p.due(11.2)


def test_token_bucket_allows_one_per_interval_in_the_long_run() -> None:
    """A 1 kHz request stream through a 10 ms bucket: 1.5 up front, then 100 per second."""
    bucket = TokenBucket(0.010)
    taken = sum(bucket.take(i * 0.001) for i in range(1000))
    assert 100 <= taken <= 102


def test_token_bucket_tolerates_half_a_period_of_jitter() -> None:
    """Frames at a nominal 10 ms, alternately 5 ms early and on time: every one passes."""
    bucket = TokenBucket(0.010)
    times = [k * 0.010 - (0.005 if k % 2 else 0.0) for k in range(100)]
    assert all(bucket.take(t) for t in times)


def test_token_bucket_rejects_nonsense() -> None:
    """A zero interval or a capacity below one event is refused."""
    with pytest.raises(ValueError, match="interval_s"):
        TokenBucket(0.0)
    with pytest.raises(ValueError, match="capacity"):
        TokenBucket(0.01, capacity=0.5)
