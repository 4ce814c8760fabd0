"""Missing and late cycles of a cyclic stream (lab.cycle_slots)."""

from __future__ import annotations

import random

import pytest

from lab.cycle_slots import account, max_gap_s

P = 0.010


def grid(n: int, phase: float = 0.0034, jitter: float = 0.0003, seed: int = 1) -> list[float]:
    """On-time arrivals of n cycles, each a little late (never early) by up to jitter."""
    rng = random.Random(seed)
    return [100.0 + phase + k * P + rng.uniform(0.0, jitter) for k in range(n)]


def test_an_on_time_stream_misses_nothing() -> None:
    acc = account(grid(1000), P)
    assert (acc.cycles, acc.frames, acc.missing_times, acc.late_frames) == (1000, 1000, [], 0)


@pytest.mark.parametrize("phase", [0.0, 0.0001, 0.0049, 0.0051, 0.0099, 0.00999])
def test_the_grid_phase_does_not_matter(phase: float) -> None:
    """Arrivals whose phase lies at the fold (around t = 0 modulo P) are still on time."""
    times = grid(500, phase=phase)
    del times[250]
    acc = account(times, P)
    assert len(acc.missing_times) == 1
    assert acc.missing_times[0] == pytest.approx(100.0 + phase + 250 * P, abs=P / 2)
    assert acc.late_frames == 0


def test_a_lost_frame_is_one_missing_cycle_at_its_time() -> None:
    times = grid(300)
    lost = times.pop(123)
    acc = account(times, P)
    assert acc.cycles == 300
    assert acc.frames == 299
    assert len(acc.missing_times) == 1
    assert acc.missing_times[0] == pytest.approx(lost, abs=P / 2)


@pytest.mark.parametrize("late_s", [0.006, 0.0089])
def test_a_frame_late_within_its_period_is_late_not_missing(late_s: float) -> None:
    times = grid(300)
    times[100] += late_s
    acc = account(times, P)
    assert acc.missing_times == []
    assert acc.late_frames == 1


@pytest.mark.parametrize("late_s", [0.012, 0.019])
def test_a_late_cycle_caught_up_on_the_grid_is_not_missing(late_s: float) -> None:
    """Cycle k sent a period late, cycle k+1 right after it: both arrived."""
    times = grid(300)
    times[100] += late_s
    times[101] = times[100] + 0.0001
    acc = account(sorted(times), P)
    assert acc.missing_times == []
    assert acc.late_frames >= 1


def test_skipped_cycles_after_a_stall_are_missing() -> None:
    """45 ms late: the late cycle is sent, the three the stall swallowed are not."""
    times = grid(300)
    base = times[100]
    times[100] = base + 0.045
    del times[101:104]  # cycles 101..103 skipped by the scheduler
    times[100 + 1] = base + 0.045 + 0.0001  # cycle 104 runs at once, on the grid
    acc = account(sorted(times), P)
    assert len(acc.missing_times) == 3
    assert acc.cycles - acc.frames == 3


def test_missing_cycles_are_at_least_the_frames_short_and_at_most_the_frames_lost() -> None:
    """Random lateness up to 2.5 periods and 2 % lost frames."""
    rng = random.Random(7)
    times = [t + (rng.uniform(0.0, 0.025) if rng.random() < 0.05 else 0.0) for t in grid(2000)]
    kept = sorted(t for t in times if rng.random() > 0.02)
    acc = account(kept, P)
    assert len(acc.missing_times) >= acc.cycles - acc.frames
    assert len(acc.missing_times) <= 2000 - len(kept) + 3  # a frame lost beside a very late one


def test_degenerate_inputs() -> None:
    assert account([], P).missing_times == []
    assert account([1.0], P).frames == 1
    with pytest.raises(ValueError, match="period_s"):
        account([1.0, 2.0], 0.0)
    assert max_gap_s([1.0, 1.01, 1.05]) == pytest.approx(0.04)
    assert max_gap_s([]) == 0.0
