"""The double lane change: a C2 reference path, a steering trace without kinks, its metrics."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from gateway.sim.ecus.driver import LanePath, Transition, smoothstep
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import RunResult, run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.dlc import (
    BODY_WIDTH_M,
    METRIC_COLUMNS,
    REAR_OVERHANG_M,
    dlc_metrics,
    reference_path,
    track,
)

# Grid of the finite differences (m): fine against the 41 m transitions, coarse enough
# that rounding (about 1e-16 * 4 m / h^2) stays far below the bounds.
GRID_M = 1e-3


@functools.cache
def dlc_run() -> RunResult:
    return run_offline(SCENARIOS["dlc"], ScenarioOptions())


def joints(path: LanePath) -> list[float]:
    return [x for tr in path.transitions for x in (tr.x_start_m, tr.x_end_m)]


def one_sided(path: LanePath, x: float, side: int) -> tuple[float, float, float]:
    """y, dy/dx and d2y/dx2 at ``x`` from samples on one side only (backward or forward)."""
    y0, y1, y2 = (path.y(x + side * k * GRID_M) for k in range(3))
    return y0, side * (y1 - y0) / GRID_M, (y2 - 2.0 * y1 + y0) / GRID_M**2


def assert_c2_at_joints(path: LanePath) -> None:
    """Offset, slope and second derivative agree from both sides of every joint.

    The one-sided differences differ by about h |y''| (slope) and 3 h |y'''| (second
    derivative) where the path is smooth; a step of the second derivative, as the half
    cosine had (pi^2/2 * 3.8 m / (40 m)^2 = 0.012 1/m), is far outside the bounds.
    """
    for x in joints(path):
        left, right = one_sided(path, x, -1), one_sided(path, x, +1)
        assert left[0] == pytest.approx(right[0], abs=1e-9), f"y jumps at x = {x}"
        assert left[1] == pytest.approx(right[1], abs=1e-4), f"dy/dx jumps at x = {x}"
        assert left[2] == pytest.approx(right[2], abs=1e-4), f"d2y/dx2 jumps at x = {x}"


def test_smoothstep_meets_the_straights_with_zero_slope_and_curvature() -> None:
    assert smoothstep(0.0) == (0.0, 0.0, 0.0)
    assert smoothstep(1.0) == (1.0, 0.0, 0.0)
    assert smoothstep(-0.5) == smoothstep(0.0)
    assert smoothstep(1.5) == smoothstep(1.0)
    assert smoothstep(0.5)[0] == pytest.approx(0.5)


def test_smoothstep_derivatives_match_finite_differences() -> None:
    h = 1e-5
    for u in np.linspace(0.05, 0.95, 19):
        s_minus, s, s_plus = (smoothstep(v)[0] for v in (u - h, u, u + h))
        assert smoothstep(u)[1] == pytest.approx((s_plus - s_minus) / (2 * h), rel=1e-6)
        assert smoothstep(u)[2] == pytest.approx((s_plus - 2 * s + s_minus) / h**2,
                                                 rel=1e-3, abs=1e-4)


def test_dlc_reference_path_is_c2_at_every_section_boundary() -> None:
    """At the ends of both lane changes y, dy/dx and d2y/dx2 are continuous."""
    path = reference_path(track())
    assert len(joints(path)) == 4
    assert_c2_at_joints(path)


def test_a_path_with_touching_transitions_is_c2_where_they_meet() -> None:
    """Transitions that share an end point (no straight between them) join smoothly too."""
    path = LanePath(0.0, (Transition(10.0, 40.0, 0.0, 3.0), Transition(40.0, 70.0, 3.0, -1.0)))
    assert_c2_at_joints(path)


def test_dlc_path_curvature_has_no_steps_on_a_fine_grid() -> None:
    """Over the whole track the second difference of y changes by at most max|y'''| h per step.

    A quintic's |y'''| peaks at 60 |rise| / L^3 at its ends (0.0033 1/m^2 here).
    """
    path = reference_path(track())
    x = np.arange(-5.0, track()[-1].x_end_m + 5.0, GRID_M)
    y = np.array([path.y(v) for v in x])
    second = np.diff(y, 2) / GRID_M**2
    bound = max(60.0 * abs(tr.y_to_m - tr.y_from_m) / (tr.x_end_m - tr.x_start_m) ** 3
                for tr in path.transitions)
    assert np.max(np.abs(np.diff(second))) <= 1.5 * bound * GRID_M
    # The analytic curvature is the finite-difference one.
    kappa = np.array([path.curvature(v) for v in x[1:-1]])
    slope = (y[2:] - y[:-2]) / (2 * GRID_M)
    assert np.max(np.abs(kappa - second / (1 + slope**2) ** 1.5)) < 1e-5


def test_dlc_steering_trace_has_no_kink_and_the_run_passes() -> None:
    """The steering wheel rate stays continuous: no sample-to-sample step near its range.

    With the half-cosine path the curvature steps made the rate jump by about half its
    range within one 10 ms row; a smooth rate changes by a few percent of it.
    """
    result = dlc_run()
    assert result.passed, result.criteria
    a = result.trace.arrays()
    rate_dps = np.diff(a["steer_wheel_deg"]) / np.diff(a["t_s"])
    span = float(np.ptp(rate_dps))
    assert span > 100.0  # a real lane change: the wheel moves
    assert float(np.max(np.abs(np.diff(rate_dps)))) < 0.15 * span
    # The driver stays well below its fastest hands, so the rate limit adds no kink.
    assert float(np.max(np.abs(rate_dps))) < 0.8 * 800.0


def test_evaluate_reports_the_metrics_of_dlc_metrics() -> None:
    """The report's clearance, side slip and tracking errors are dlc_metrics' numbers."""
    result = dlc_run()
    m = dlc_metrics(result.trace.arrays(), default_vehicle_params())
    by_name = {c.name: c.measured for c in result.criteria}
    assert by_name["smallest cone clearance (body corner to cone line)"] == m.cone_clearance_m
    assert m.cone_clearance_m > 0.1
    assert m.cones_hit == 0
    assert by_name["peak side slip |beta|"] == pytest.approx(math.degrees(m.peak_side_slip_rad))
    assert by_name["yaw-rate tracking error vs r_nom (21)/(22), RMS"] == pytest.approx(
        math.degrees(m.yaw_rate_rms_error_radps))
    assert by_name["yaw-rate tracking error vs r_nom (21)/(22), largest"] == pytest.approx(
        math.degrees(m.yaw_rate_max_error_radps))
    assert 0.0 < m.yaw_rate_rms_error_radps < m.yaw_rate_max_error_radps


def straight_trace(x: np.ndarray, y: np.ndarray, v_mps: float = 22.0) -> dict[str, np.ndarray]:
    """A trace along (x, y) heading along x, with every column dlc_metrics reads at zero."""
    zeros = np.zeros_like(x)
    trace = {name: zeros.copy() for name in METRIC_COLUMNS}
    trace.update(x_m=x, y_m=y, vx_mps=np.full_like(x, v_mps))
    return trace


def test_cone_clearance_of_a_straight_run_hits_the_offset_lane() -> None:
    """Straight along y = 0: clear of section 1 and 5, through the right cones of section 3."""
    x = np.arange(-10.0, 140.0, 0.2)
    m = dlc_metrics(straight_trace(x, np.zeros_like(x)), default_vehicle_params())
    section3 = track()[1]
    assert m.cone_clearance_m == pytest.approx(-(0.5 * BODY_WIDTH_M + section3.y_right_m))
    assert m.cone_clearance_section == 3
    assert m.cones_hit == 1  # section 3's right-hand line; its left one is not reached


def test_cone_clearance_sees_a_gate_crossed_between_two_samples() -> None:
    """The corners' positions at a section's end are interpolated between trace rows.

    Drifting left at a slope of 0.01 (heading straight on), sampled every metre: the
    rear-left corner, the last to leave section 1, is closest to its left line where it
    leaves, at x = 15 m, which lies between two rows.
    """
    params = default_vehicle_params()
    slope = 0.01
    x = np.arange(-5.0, 20.5, 1.0)
    m = dlc_metrics(straight_trace(x, slope * x), params)
    rear = params.chassis.cg_to_rear_axle_m + REAR_OVERHANG_M
    s1 = track()[0]
    cg_x_at_gate = s1.x_end_m + rear
    assert cg_x_at_gate not in x
    expected = s1.y_left_m - 0.5 * BODY_WIDTH_M - slope * cg_x_at_gate
    assert m.cone_clearance_m == pytest.approx(expected, abs=1e-9)
    assert m.cone_clearance_section == 1


def test_yaw_rate_error_is_against_r_nom_limited_by_22() -> None:
    """r_nom beyond 0.85 mu g / V counts as the limit; outside the track nothing counts."""
    x = np.arange(-10.0, 140.0, 0.2)
    trace = straight_trace(x, np.zeros_like(x))
    v = 22.0
    limit = 0.85 * 9.80665 / v  # (22) at mu = 1
    on_track = (x >= 0.0) & (x <= track()[-1].x_end_m)
    trace["r_nom_radps"] = np.where(on_track, 2.0 * limit, 0.0)  # (21) asks for too much
    trace["yaw_rate_radps"] = np.where(on_track, limit + 0.01, 5.0)  # 5 rad/s off the track
    trace["beta_rad"] = np.where(on_track, -0.03, 1.0)
    m = dlc_metrics(trace, default_vehicle_params())
    assert m.yaw_rate_rms_error_radps == pytest.approx(0.01)
    assert m.yaw_rate_max_error_radps == pytest.approx(0.01)
    assert m.peak_side_slip_rad == pytest.approx(0.03)
    # On half the friction the limit halves: the error grows by the other half.
    m_wet = dlc_metrics(trace, default_vehicle_params(), mu=0.5)
    assert m_wet.yaw_rate_rms_error_radps == pytest.approx(0.5 * limit + 0.01)


def test_metrics_of_a_trace_that_never_reaches_the_track_are_nan() -> None:
    x = np.arange(-60.0, -20.0, 0.2)
    m = dlc_metrics(straight_trace(x, np.zeros_like(x)), default_vehicle_params())
    assert math.isnan(m.cone_clearance_m)
    assert math.isnan(m.yaw_rate_rms_error_radps)
    assert m.cones_hit == 0
    assert m.cone_clearance_section is None


@pytest.mark.parametrize("column", METRIC_COLUMNS)
def test_metrics_name_a_missing_column(column: str) -> None:
    x = np.arange(-10.0, 140.0, 0.2)
    trace = straight_trace(x, np.zeros_like(x))
    del trace[column]
    with pytest.raises(ValueError, match=rf"no column {column}"):
        dlc_metrics(trace, default_vehicle_params())
