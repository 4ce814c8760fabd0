"""Sine with dwell in both directions: the instants, the evaluator, the command and the plot."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.sim.params import default_vehicle_params
from gateway.sim.plots import plot_swd
from gateway.sim.run.offline import RunResult, run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import Criterion, ScenarioError, ScenarioOptions
from gateway.sim.scenarios.swd import (
    BOS_DEG,
    SWD,
    SWD_RIGHT,
    completion_of_steer_s,
    first_peak_after,
    for_direction,
    steer_instants,
    steer_profile_deg,
)
from gateway.sim.trace import FloatArray

A_DEG = 26.7  # what sis finds for the shipped van; fixed here so the runs are independent
# Columns that change sign when the run is mirrored about the initial path (ISO 8855).
MIRRORED = ("y_m", "psi_rad", "vy_mps", "yaw_rate_radps", "ay_mps2", "beta_rad",
            "steer_wheel_deg", "delta_rad", "r_nom_radps", "beta_nom_rad",
            "yaw_rate_single_track_radps", "ay_single_track_mps2")


@functools.cache
def run(direction: str, amplitude: float) -> RunResult:
    scenario = SWD if direction == "left" else SWD_RIGHT
    return run_offline(scenario, ScenarioOptions(swa_a_deg=A_DEG, amplitude=amplitude))


def mirrored(trace: dict[str, FloatArray]) -> dict[str, FloatArray]:
    return {k: (-v if k in MIRRORED else v.copy()) for k, v in trace.items()}


def measured(criteria: list[Criterion]) -> list[float | None]:
    return [c.measured for c in criteria]


def test_profile_steers_right_first_with_a_negative_amplitude() -> None:
    period = 1 / 0.7
    for t in np.linspace(0.0, completion_of_steer_s() + 0.5, 97):
        assert steer_profile_deg(float(t), -80.0) == -steer_profile_deg(float(t), 80.0)
    assert steer_profile_deg(period / 4, -80.0) == pytest.approx(-80.0)


def test_right_first_run_steers_right_and_is_recorded_as_such() -> None:
    result = run("right", 2.0)
    swa = result.trace.arrays()["steer_wheel_deg"]
    assert swa[np.nonzero(np.abs(swa) >= BOS_DEG)[0][0]] < 0.0
    assert result.setup.settings["direction"] == "right"


@pytest.mark.parametrize("amplitude", [2.0, 6.5])
def test_mirrored_trace_gives_the_same_ratios_and_displacement(amplitude: float) -> None:
    """The evaluator reads the direction from the steer: a mirrored run judges the same."""
    result = run("left", amplitude)
    trace = result.trace.arrays()
    params = default_vehicle_params()
    original = SWD.evaluate(trace, result.setup, params)
    mirror = SWD.evaluate(mirrored(trace), result.setup, params)
    assert measured(mirror) == pytest.approx(measured(original), rel=1e-12, abs=1e-12)
    assert [c.passed for c in mirror] == [c.passed for c in original]
    # The right-first scenario object judges a mirrored trace no differently.
    assert measured(SWD_RIGHT.evaluate(mirrored(trace), result.setup, params)) == \
        pytest.approx(measured(original), rel=1e-12, abs=1e-12)


def test_a_mirrored_spin_fails_with_positive_ratios() -> None:
    """A spin (the yaw rate stays at its peak) fails in both directions, at +100 %.

    The sign-blind evaluator gave such a right-first spin negative ratios and a pass.
    """
    result = run("left", 2.0)
    trace = result.trace.arrays()
    t = trace["t_s"]
    instants = steer_instants(trace)
    assert instants is not None
    spin = -0.8  # rad/s: turning right, with the second half-wave, and never recovering
    r = trace["yaw_rate_radps"]
    trace["yaw_rate_radps"] = np.where(t > instants.sign_change_s + 0.3, spin, r)
    params = default_vehicle_params()
    for tr in (trace, mirrored(trace)):
        ratios = [c for c in SWD.evaluate(tr, result.setup, params)
                  if c.name.startswith("yaw rate")]
        assert [c.measured for c in ratios] == pytest.approx([100.0, 100.0])
        assert [c.passed for c in ratios] == [False, False]


def test_right_first_run_is_the_mirror_image_of_left_first() -> None:
    """The van is left-right symmetric: both directions give the same criteria."""
    for amplitude in (2.0, 6.5):
        left, right = run("left", amplitude), run("right", amplitude)
        assert measured(right.criteria) == pytest.approx(measured(left.criteria), rel=1e-6,
                                                         abs=1e-6)
        y_left = left.trace.arrays()["y_m"]
        y_right = right.trace.arrays()["y_m"]
        np.testing.assert_allclose(y_right, -y_left, atol=1e-6)


@pytest.mark.parametrize("shift_s", [0.0, 0.0031, 0.0077])
def test_bos_and_cos_are_interpolated_not_the_next_sample(shift_s: float) -> None:
    """BOS and COS land between the 10 ms samples, where the steer reaches 5 deg and 0."""
    t = np.arange(0.0, 5.0, 0.01)
    amp = 120.0
    swa = np.array([steer_profile_deg(float(x) - shift_s, amp) for x in t])
    trace = {"t_s": t, "steer_wheel_deg": swa}
    instants = steer_instants(trace)
    assert instants is not None
    omega = 2 * math.pi * 0.7
    bos_exact = shift_s + math.asin(BOS_DEG / amp) / omega
    # Linear interpolation of a sine over 10 ms: well under 0.1 ms off here.
    assert instants.bos_s == pytest.approx(bos_exact, abs=1e-4)
    assert instants.cos_s == pytest.approx(shift_s + completion_of_steer_s(), abs=1e-4)
    assert instants.sign_change_s == pytest.approx(shift_s + 0.5 / 0.7, abs=1e-4)
    assert instants.sign == 1.0
    mirror = steer_instants({"t_s": t, "steer_wheel_deg": -swa})
    assert mirror is not None
    assert (mirror.bos_s, mirror.cos_s, mirror.sign) == (instants.bos_s, instants.cos_s, -1.0)
    # The first sample at or above 5 deg is up to a sample late; the interpolation is not.
    first = float(t[np.nonzero(swa >= BOS_DEG)[0][0]])
    assert first >= instants.bos_s


def test_no_steer_is_reported_not_judged_as_a_pass() -> None:
    t = np.arange(0.0, 3.0, 0.01)
    trace = {"t_s": t, "steer_wheel_deg": np.zeros_like(t)}
    assert steer_instants(trace) is None
    setup = SWD.setup(ScenarioOptions(swa_a_deg=A_DEG, amplitude=2.0), default_vehicle_params())
    full = {name: np.zeros_like(t) for name in run("left", 2.0).trace.arrays()}
    full["t_s"] = t
    criteria = SWD.evaluate(full, setup, default_vehicle_params())
    assert [c.passed for c in criteria] == [False]


def test_first_peak_follows_the_direction() -> None:
    t = np.linspace(0.0, 3.0, 301)
    r = -np.sin(np.pi * t / 1.5)  # negative half-wave peaking at 0.75 s
    peak = first_peak_after(t, r, 0.1, 2.0, sign=1.0)
    assert peak == pytest.approx(-1.0, abs=1e-3)
    assert first_peak_after(t, -r, 0.1, 2.0, sign=-1.0) == pytest.approx(1.0, abs=1e-3)
    assert first_peak_after(t, -np.abs(r), 0.1, 2.0, sign=-1.0) is None


def test_direction_applies_to_swd_only() -> None:
    assert for_direction(SWD, "right") is SWD_RIGHT
    assert for_direction(SWD_RIGHT, "left") is SWD
    assert for_direction(SCENARIOS["dlc"], None) is SCENARIOS["dlc"]
    with pytest.raises(ScenarioError, match="--direction applies to swd only"):
        for_direction(SCENARIOS["dlc"], "left")
    with pytest.raises(ScenarioError, match="--direction"):
        for_direction(SWD, "up")


@pytest.mark.parametrize("direction", ["left", "right"])
def test_plot_of_either_direction(direction: str, tmp_path: Path) -> None:
    result = run(direction, 6.5)
    paths = plot_swd(result.trace.arrays(), result.setup, result.criteria, tmp_path)
    assert [p.name for p in paths] == ["swd.png"]
    assert paths[0].stat().st_size > 10_000


def test_command_runs_both_directions_into_sub_folders(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "swd", "--a-deg", str(A_DEG), "--amplitude", "1.5", "--no-plots",
                 "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "left first" in out
    assert "right first" in out
    for d in ("left", "right"):
        assert (tmp_path / d / "trace.csv").is_file()
    code = main(["sim", "swd", "--a-deg", str(A_DEG), "--amplitude", "1.5", "--no-plots",
                 "--direction", "right", "--out", str(tmp_path / "one")])
    assert code == 0
    assert (tmp_path / "one" / "trace.csv").is_file()
    assert main(["sim", "dlc", "--direction", "left", "--no-plots",
                 "--out", str(tmp_path / "dlc")]) == 2


def test_trace_carries_per_wheel_forces_loads_slips_and_lift() -> None:
    """A run can be checked from its trace: the loads carry the weight, the tyre forces give
    the lateral acceleration, and roll and wheel lift are recorded and reported."""
    result = run("left", 6.5)
    a = result.trace.arrays()
    params = default_vehicle_params()
    weight = params.chassis.mass_kg * 9.80665
    wheels = ("fl", "fr", "rl", "rr")
    fz = sum(a[f"fz_{w}_n"] for w in wheels)
    np.testing.assert_allclose(fz, weight, rtol=1e-9)
    c, s = np.cos(a["delta_rad"]), np.sin(a["delta_rad"])
    fy_body = (a["fx_fl_n"] * s + a["fy_fl_n"] * c + a["fx_fr_n"] * s + a["fy_fr_n"] * c
               + a["fy_rl_n"] + a["fy_rr_n"])
    np.testing.assert_allclose(fy_body / params.chassis.mass_kg, a["ay_mps2"], atol=1e-6)
    for w in wheels:
        assert set(np.unique(a[f"wheel_lift_{w}"])) <= {0.0, 1.0}
        assert np.max(np.abs(a[f"slip_angle_{w}_rad"])) > 0.01
        assert np.max(np.abs(a[f"tyre_slip_angle_{w}_rad"])) > 0.01
        assert np.all(np.abs(a[f"tyre_slip_ratio_{w}"]) <= 1.0)
    assert np.max(np.abs(a["roll_rad"])) > math.radians(3.0)
    names = [c.name for c in result.criteria]
    assert "peak roll angle" in names
    lift = next(c for c in result.criteria if c.name.startswith("wheel lift"))
    assert lift.passed is None
    assert lift.measured is not None
