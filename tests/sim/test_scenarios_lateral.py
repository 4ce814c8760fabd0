"""SIS, sine with dwell and double lane change offline."""

from __future__ import annotations

import functools
import math

import pytest

from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import RunResult, run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioError, ScenarioOptions
from gateway.sim.scenarios.sis import a_from_criteria, linear_a_deg
from gateway.sim.scenarios.swd import (
    DWELL_S,
    completion_of_steer_s,
    steer_profile_deg,
)


@functools.cache
def sis() -> RunResult:
    return run_offline(SCENARIOS["sis"], ScenarioOptions())


def named(result: RunResult, name: str) -> float | None:
    return next(c.measured for c in result.criteria if c.name.startswith(name))


def test_sis_finds_a_in_a_plausible_range() -> None:
    """A lies within 15..45 deg and within 15 % of the single-track prediction (21)."""
    result = sis()
    a = a_from_criteria(result.criteria)
    assert a is not None
    assert 15.0 < a < 45.0
    assert a == pytest.approx(linear_a_deg(default_vehicle_params(), 80 / 3.6, 1.0), rel=0.15)
    assert result.passed
    left, right = named(result, "A left"), named(result, "A right")
    assert left is not None
    assert right is not None
    assert left == pytest.approx(right, rel=0.02)  # the vehicle is symmetric


def test_sine_with_dwell_profile_matches_fmvss_126() -> None:
    """Peak at T/4, dwell at -A from 3T/4 for 500 ms, zero at COS = T + 500 ms."""
    period = 1 / 0.7
    assert steer_profile_deg(period / 4, 100.0) == pytest.approx(100.0)
    assert steer_profile_deg(0.75 * period + 0.25, 100.0) == pytest.approx(-100.0)
    assert steer_profile_deg(0.75 * period + DWELL_S + 0.001, 100.0) > -100.0
    assert completion_of_steer_s() == pytest.approx(period + DWELL_S)
    assert steer_profile_deg(completion_of_steer_s() + 0.1, 100.0) == 0.0


def test_swd_at_low_amplitude_is_stable() -> None:
    """At 2 A without yaw control the yaw rate dies out: both ratios pass."""
    result = run_offline(SCENARIOS["swd"], ScenarioOptions(swa_a_deg=26.7, amplitude=2.0))
    ratio_1s = named(result, "yaw rate at COS + 1 s")
    assert ratio_1s is not None
    assert ratio_1s <= 35.0
    displacement = next(c for c in result.criteria if c.name.startswith("lateral"))
    assert displacement.passed is None  # below 5 A it is reported, not judged
    assert result.passed


def test_swd_needs_a_and_refuses_bad_amplitudes() -> None:
    """Without A, or with an amplitude outside 0.5..10 A, swd explains itself."""
    p = default_vehicle_params()
    with pytest.raises(ScenarioError, match="needs A"):
        SCENARIOS["swd"].setup(ScenarioOptions(), p)
    with pytest.raises(ScenarioError, match="--amplitude"):
        SCENARIOS["swd"].setup(ScenarioOptions(swa_a_deg=26.7, amplitude=20.0), p)


@pytest.mark.parametrize("name", [n for n in SCENARIOS if n != "swd"])
def test_only_swd_takes_an_amplitude(name: str) -> None:
    with pytest.raises(ScenarioError, match="--amplitude applies to swd only"):
        SCENARIOS[name].setup(ScenarioOptions(amplitude=5.0), default_vehicle_params())


def test_double_lane_change_stays_in_the_cones() -> None:
    """The path-following driver takes the van through ISO 3888-1 at 80 km/h."""
    result = run_offline(SCENARIOS["dlc"], ScenarioOptions())
    assert result.passed, result.criteria
    clearance = named(result, "smallest cone clearance")
    assert clearance is not None
    assert clearance > 0.0
    peak_ay = named(result, "peak lateral acceleration")
    assert peak_ay is not None
    assert 0.4 < peak_ay < 1.0  # a real lane change, within the tyres' reach
    beta = named(result, "peak side slip")
    assert beta is not None
    assert beta < 5.0
    a = result.trace.arrays()
    assert math.isclose(float(a["vx_mps"][-1]) * 3.6, 80.0, abs_tol=3.0)
