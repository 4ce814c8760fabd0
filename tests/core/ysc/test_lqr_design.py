"""The LQR gain table of M = K e (25): stable, optimal, hashed, and the committed one current."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg

from gateway.config import YscConfig, YscDesignConfig, YscVehicleConfig, load_config
from gateway.core.ysc.gains import GainTable, GainTableError, design_hash, design_params
from gateway.core.ysc.lqr_design import (
    closed_loop_matrix,
    closed_loop_poles,
    damping_ratio,
    design_gain_table,
    design_speeds_mps,
)
from gateway.core.ysc.single_track import (
    SingleTrackParams,
    SingleTrackState,
    derivatives,
    state_matrices,
    steady_state_side_slip_rad,
    steady_state_yaw_rate_radps,
)

REPO = Path(__file__).resolve().parents[3]
COMMITTED_TABLE = REPO / "deploy" / "ysc-gains.json"
EXAMPLE_CONFIG = REPO / "deploy" / "gateway.toml"
# The speeds the controller must hold the car at: 36 to 144 km/h, every 0.5 m/s, which
# puts three of every five checks between two rows of the 2.5 m/s table.
CHECK_SPEEDS_MPS = tuple(10.0 + 0.5 * i for i in range(61))
HIGH_SPEEDS_MPS = tuple(v for v in CHECK_SPEEDS_MPS if v >= 25.0)
# Drift allowed between the committed table and a fresh design: JSON keeps 17 digits,
# so only a changed design (or a changed default) can exceed it.
COMMITTED_REL_TOL = 1e-6


@pytest.fixture(scope="module")
def ysc() -> YscConfig:
    return YscConfig()


@pytest.fixture(scope="module")
def params(ysc: YscConfig) -> SingleTrackParams:
    return SingleTrackParams.from_ysc(ysc.vehicle)


@pytest.fixture(scope="module")
def table(ysc: YscConfig) -> GainTable:
    return design_gain_table(ysc)


def _with_design(**changes: float) -> YscConfig:
    return YscConfig(design=YscDesignConfig(**changes))


# --- the speed grid -----------------------------------------------------------------


def test_default_grid_is_5_to_45_mps_every_2_5(table: GainTable) -> None:
    assert table.speeds_mps == tuple(5.0 + 2.5 * i for i in range(17))


def test_grid_ends_at_speed_max_when_it_is_not_a_whole_step() -> None:
    speeds = design_speeds_mps(YscDesignConfig(speed_min_mps=5.0, speed_max_mps=46.0,
                                               speed_step_mps=2.5))
    assert speeds[-2:] == (45.0, 46.0)
    assert len(speeds) == 18


def test_grid_rounding_never_adds_a_row_next_to_speed_max() -> None:
    """0.6 + 60 * 0.11 is 7.199999999999999 in floats; the last row is 7.2, and only once."""
    speeds = design_speeds_mps(YscDesignConfig(speed_min_mps=0.6, speed_max_mps=7.2,
                                               speed_step_mps=0.11))
    assert len(speeds) == 61
    assert speeds[-1] == 7.2
    assert all(b - a > 0.109 for a, b in itertools.pairwise(speeds))


# --- the closed loop ----------------------------------------------------------------


@pytest.mark.parametrize("ysc_config", [YscConfig(), _with_design(speed_step_mps=10.0)],
                         ids=["default-2.5-mps-rows", "coarse-10-mps-rows"])
def test_gains_stabilise_10_to_40_mps_also_between_rows(ysc_config: YscConfig) -> None:
    """Every closed-loop pole with the gains the gateway uses (interpolated) is stable."""
    p = SingleTrackParams.from_ysc(ysc_config.vehicle)
    tab = design_gain_table(ysc_config)
    between = [v for v in CHECK_SPEEDS_MPS if v not in tab.speeds_mps]
    assert len(between) > len(CHECK_SPEEDS_MPS) // 2
    for v in CHECK_SPEEDS_MPS:
        k_beta, k_r = tab.gains_at(v)
        poles = closed_loop_poles(p, v, k_beta, k_r)
        assert max(z.real for z in poles) < 0.0, (v, poles)
        # Cross-check the closed-form 2x2 eigenvalues against numpy's.
        assert sorted(np.linalg.eigvals(np.array(closed_loop_matrix(p, v, k_beta, k_r))).real) \
            == pytest.approx(sorted(z.real for z in poles), rel=1e-9)


def test_closed_loop_is_better_damped_and_faster_at_high_speed(
        table: GainTable, params: SingleTrackParams) -> None:
    """Open loop oscillates more with speed (zeta 0.6 at 40 m/s); the closed loop does not."""
    for v in CHECK_SPEEDS_MPS:
        open_loop = closed_loop_matrix(params, v, 0.0, 0.0)
        closed = closed_loop_matrix(params, v, *table.gains_at(v))
        assert damping_ratio(open_loop) < 1.0, v  # the comparison below is not trivial
        assert damping_ratio(closed) > 1.0, v
    for v in HIGH_SPEEDS_MPS:
        slowest_open = closed_loop_poles(params, v, 0.0, 0.0)[0].real
        slowest_closed = closed_loop_poles(params, v, *table.gains_at(v))[0].real
        assert slowest_closed < slowest_open, v


def test_gains_hold_on_a_slippery_road(table: GainTable, params: SingleTrackParams) -> None:
    """The mu = 1 gains keep the linear loop stable at mu = 0.2 over the whole table."""
    speeds = [table.speeds_mps[0] + 0.5 * i
              for i in range(int((table.speeds_mps[-1] - table.speeds_mps[0]) / 0.5) + 1)]
    for v in speeds:
        poles = closed_loop_poles(params, v, *table.gains_at(v), mu=0.2)
        assert max(z.real for z in poles) < 0.0, (v, poles)


def _cost_matrix(a: np.ndarray[Any, Any], k: np.ndarray[Any, Any], q: np.ndarray[Any, Any],
                 r: float, iz: float) -> np.ndarray[Any, Any]:
    """P_K of the cost x0' P_K x0 of u = -K x: (A-EK)'P + P(A-EK) + Q + K'RK = 0."""
    e = np.array([[0.0], [1.0 / iz]])
    acl = a - e @ k.reshape(1, 2)
    rhs = -(q + r * np.outer(k, k))
    result: np.ndarray[Any, Any] = scipy.linalg.solve_continuous_lyapunov(acl.T, rhs)
    return result


@pytest.mark.parametrize("speed_mps", [10.0, 25.0, 40.0])
def test_table_rows_are_the_lqr_optimum(table: GainTable, params: SingleTrackParams,
                                        ysc: YscConfig, speed_mps: float) -> None:
    """Changing either gain by 10 % costs more (Bryson-weighted) for every initial error."""
    d = ysc.design
    q = np.diag([1.0 / d.side_slip_error_max_rad ** 2, 1.0 / d.yaw_rate_error_max_radps ** 2])
    r = 1.0 / d.yaw_moment_max_nm ** 2
    a = np.array(state_matrices(params, speed_mps)[0])
    i = table.speeds_mps.index(speed_mps)
    k = np.array([table.k_side_slip_nm_per_rad[i], table.k_yaw_rate_nm_s_per_rad[i]])
    best = np.trace(_cost_matrix(a, k, q, r, params.yaw_inertia_kg_m2))
    for scale in ((1.1, 1.0), (0.9, 1.0), (1.0, 1.1), (1.0, 0.9)):
        worse = np.trace(_cost_matrix(a, k * np.array(scale), q, r, params.yaw_inertia_kg_m2))
        assert worse > best * (1.0 + 1e-6), scale


def test_moment_drives_the_single_track_model_to_its_nominal_state(
        table: GainTable, params: SingleTrackParams) -> None:
    """M = k_beta (beta_nom - beta) + k_r (r_nom - r), counter-clockwise positive, on (1).

    Independent of :func:`closed_loop_matrix`: the model of ``single_track`` with the
    moment added to I_z r', a fixed steering angle, a state 2 deg and 5 deg/s off.
    """
    v, delta, dt = 30.0, 0.02, 1e-4
    beta_nom = steady_state_side_slip_rad(params, v, delta)
    r_nom = steady_state_yaw_rate_radps(params, v, delta)
    k_beta, k_r = table.gains_at(v)

    def error_after(seconds: float, sign: float) -> float:
        """|beta - beta_nom| + |r - r_nom| after ``seconds`` with M = sign K e."""
        state = SingleTrackState(beta_nom + math.radians(2.0), r_nom - math.radians(5.0))
        for _ in range(round(seconds / dt)):
            moment = sign * (k_beta * (beta_nom - state.beta_rad)
                             + k_r * (r_nom - state.yaw_rate_radps))
            beta_dot, r_dot = derivatives(params, state, delta, v)
            r_dot += moment / params.yaw_inertia_kg_m2
            state = SingleTrackState(state.beta_rad + dt * beta_dot,
                                     state.yaw_rate_radps + dt * r_dot)
        return abs(state.beta_rad - beta_nom) + abs(state.yaw_rate_radps - r_nom)

    # After 1 s the error is below 1 % of the initial one (slowest pole -5.9/s).
    start = math.radians(2.0) + math.radians(5.0)
    right = error_after(1.0, 1.0)
    assert right < 0.01 * start
    # The opposite sign convention drives the state away instead.
    assert error_after(1.0, -1.0) > start


# --- the hash ----------------------------------------------------------------------


def test_table_carries_the_hash_and_params_of_its_config(table: GainTable,
                                                         ysc: YscConfig) -> None:
    assert table.params_hash == design_hash(ysc)
    assert table.params == design_params(ysc)
    table.check_matches(ysc, "gains.json")


@pytest.mark.parametrize("changed", [
    YscConfig(vehicle=YscVehicleConfig(mass_kg=1801.0)),
    YscConfig(vehicle=YscVehicleConfig(cornering_stiffness_rear_n_per_rad=80_000.0)),
    _with_design(yaw_moment_max_nm=5000.0),
    _with_design(speed_step_mps=5.0),
], ids=["mass", "rear-stiffness", "moment-weight", "speed-step"])
def test_a_changed_design_input_changes_the_hash_and_is_refused(
        table: GainTable, ysc: YscConfig, changed: YscConfig) -> None:
    assert design_hash(changed) != design_hash(ysc)
    with pytest.raises(GainTableError, match=r"^deploy/ysc-gains\.json: params_hash") as err:
        table.check_matches(changed, "deploy/ysc-gains.json")
    assert "ysc-gains --config" in str(err.value)


def test_fields_outside_vehicle_and_design_leave_the_hash_alone(ysc: YscConfig) -> None:
    """The table is the vehicle's calibration; the road and the mode are not in it."""
    other = YscConfig(mode="generic", gain_table_file="x.json", road_friction=0.3)
    assert design_hash(other) == design_hash(ysc)


# --- the file ----------------------------------------------------------------------


def test_json_round_trip(table: GainTable) -> None:
    text = table.to_json()
    again = GainTable.from_json(text, "gains.json")
    assert again == table
    assert again.to_json() == text


def _bad(table: GainTable, **changes: Any) -> str:
    data = json.loads(table.to_json())
    data.update(changes)
    return json.dumps(data)


@pytest.mark.parametrize(("change", "field"), [
    ({"format": "asr-gateway-ysc-gains/0"}, "format"),
    ({"params_hash": "f5a8"}, "params_hash"),
    ({"params_hash": "G" * 64}, "params_hash"),
    ({"k_yaw_rate_nm_s_per_rad": [1.0, 2.0]}, "k_yaw_rate_nm_s_per_rad"),
    ({"speeds_mps": [5.0 + 2.5 * i for i in range(16)] + [40.0]}, "speeds_mps[16]"),
    ({"k_side_slip_nm_per_rad": ["1"] * 17}, "k_side_slip_nm_per_rad"),
    ({"speeds_mps": []}, "speeds_mps"),
], ids=["format", "short-hash", "not-hex-hash", "lengths-differ", "speeds-not-rising",
        "strings", "no-rows"])
def test_from_json_names_the_source_and_the_field(table: GainTable, change: dict[str, Any],
                                                  field: str) -> None:
    with pytest.raises(GainTableError) as err:
        GainTable.from_json(_bad(table, **change), "cfg/ysc-gains.json")
    message = str(err.value)
    assert message.startswith("cfg/ysc-gains.json: ")
    assert field in message


def test_from_json_refuses_nan(table: GainTable) -> None:
    """Python's json reads NaN; the table does not take it."""
    data = json.loads(table.to_json())
    data["k_side_slip_nm_per_rad"][3] = math.nan
    text = json.dumps(data)
    assert "NaN" in text
    with pytest.raises(GainTableError, match=r"^t\.json: k_side_slip_nm_per_rad\[3\] = nan"):
        GainTable.from_json(text, "t.json")


def test_from_json_refuses_text_that_is_not_json() -> None:
    with pytest.raises(GainTableError, match=r"^t\.json: not JSON: .* line 1 column 2"):
        GainTable.from_json("{oops", "t.json")


# --- the committed table -------------------------------------------------------------


def test_committed_table_is_the_design_of_the_defaults(table: GainTable) -> None:
    """deploy/ysc-gains.json cannot drift from the defaults or the design code."""
    committed = GainTable.from_json(COMMITTED_TABLE.read_text(encoding="utf-8"),
                                    str(COMMITTED_TABLE))
    assert committed.params_hash == table.params_hash
    assert committed.params == table.params
    assert committed.speeds_mps == pytest.approx(table.speeds_mps, rel=COMMITTED_REL_TOL)
    assert committed.k_side_slip_nm_per_rad == pytest.approx(table.k_side_slip_nm_per_rad,
                                                             rel=COMMITTED_REL_TOL)
    assert committed.k_yaw_rate_nm_s_per_rad == pytest.approx(table.k_yaw_rate_nm_s_per_rad,
                                                              rel=COMMITTED_REL_TOL)
    committed.check_matches(load_config(EXAMPLE_CONFIG).ysc, str(COMMITTED_TABLE))
