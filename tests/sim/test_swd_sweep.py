"""The FMVSS 126 series: its run list, a small real sweep, failed runs, verdicts, the CLI."""

from __future__ import annotations

import argparse
import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import build_parser, main
from gateway.commands import sim_cmd
from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.swd import SWD_RIGHT, ratio_criterion_name
from gateway.sim.scenarios.swd_sweep import (
    AMPLITUDE_FACTORS,
    ERROR_FILE,
    SWEEP_COLUMNS,
    SweepError,
    SweepRow,
    SweepRun,
    SweepTask,
    plot_fig15_pairs,
    read_sweep_csv,
    run_sweep,
    summary_table,
    sweep_passed,
    sweep_plan,
    sweep_tasks,
    write_sweep_csv,
)
from gateway.sim.trace import read_csv
from gateway.sim.ysc_setup import CONTROLLERS

A_DEG = 27.2  # what sis finds for the shipped van; fixed so the sweeps skip the sis
SMALL_FACTORS = (1.5, 5.0)  # one amplitude below 5 A (displacement reported), one judged


def parse(argv: list[str]) -> argparse.Namespace:
    return build_parser().parse_args(argv)


def row(controller: str, factor: float, *, passed: bool, error: str | None = None,
        ratio_1s: float | None = 10.0) -> SweepRow:
    run = SweepRun(f"{controller}-left-{factor:.1f}A", controller, "left", factor,
                   factor * A_DEG)
    return SweepRow(run, ratio_1s, 5.0, 2.5, passed=passed, wall_s=0.5, error=error)


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path, str]:
    """A real sweep through the command: no yaw controller, two amplitudes, two workers."""
    out = tmp_path_factory.mktemp("sweep")
    args = parse(["sim", "swd", "--sweep", "--controllers", "none", "--a-deg", str(A_DEG),
                  "--jobs", "2", "--out", str(out)])
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        code = sim_cmd.run_sweep(args, factors=SMALL_FACTORS)
    return code, out, printed.getvalue()


def test_the_plan_is_the_standards_series_for_every_controller() -> None:
    plan = sweep_plan(A_DEG)
    assert len(plan) == 66
    assert list(AMPLITUDE_FACTORS) == [1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 6.5]
    assert len({r.name for r in plan}) == 66
    for controller in CONTROLLERS:
        for direction in ("left", "right"):
            runs = [r for r in plan if (r.controller, r.direction) == (controller, direction)]
            assert [r.amplitude_factor for r in runs] == list(AMPLITUDE_FACTORS)
            assert [r.steer_deg for r in runs] == pytest.approx(
                [f * A_DEG for f in AMPLITUDE_FACTORS])
    assert plan[0].name == "none-left-1.5A"
    assert plan[-1].name == "generic-right-6.5A"


def test_a_large_a_is_capped_at_270_deg() -> None:
    plan = sweep_plan(60.0, ("esp",))
    steer = {r.amplitude_factor: r.steer_deg for r in plan if r.direction == "left"}
    assert steer[1.5] == pytest.approx(90.0)
    assert steer[4.0] == pytest.approx(240.0)
    assert all(steer[f] == 270.0 for f in AMPLITUDE_FACTORS if f >= 4.5)
    assert max(r.steer_deg for r in plan) == 270.0


@pytest.mark.parametrize(("controllers", "factors", "a_deg", "match"), [
    (("none", "spin"), AMPLITUDE_FACTORS, A_DEG, "unknown controller"),
    (("esp", "esp"), AMPLITUDE_FACTORS, A_DEG, "repeats"),
    ((), AMPLITUDE_FACTORS, A_DEG, "at least one controller"),
    (("none",), (1.5, -2.0), A_DEG, "positive multiples"),
    (("none",), AMPLITUDE_FACTORS, 0.0, "positive angle"),
])
def test_a_bad_plan_is_refused(controllers: tuple[str, ...], factors: tuple[float, ...],
                               a_deg: float, match: str) -> None:
    with pytest.raises(SweepError, match=match):
        sweep_plan(a_deg, controllers, factors)


def test_small_sweep_writes_every_run_and_sweep_csv(small_sweep: tuple[int, Path, str]) -> None:
    code, out, printed = small_sweep
    assert code == 0  # no run with a yaw controller: nothing judged, every run completed
    rows = read_sweep_csv(out / "sweep.csv")
    assert tuple(rows[0]) == SWEEP_COLUMNS
    assert [r["run"] for r in rows] == ["none-left-1.5A", "none-left-5.0A",
                                        "none-right-1.5A", "none-right-5.0A"]
    notes = [line for line in (out / "sweep.csv").read_text().splitlines()
             if line.startswith("#")]
    assert any("in %" in line for line in notes)
    for r in rows:
        assert (out / r["run"] / "trace.csv").stat().st_size > 10_000
        summary = json.loads((out / r["run"] / "summary.json").read_text())
        assert summary["run"]["ysc"] == "none"
        assert summary["settings"]["direction"] == r["direction"]
        assert float(r["steer_deg"]) == pytest.approx(float(r["amplitude_factor"]) * A_DEG)
        assert r["controller"] == "none"
        assert r["pass"] in ("PASS", "FAIL")
        # The yaw rate has settled after a 1.5 A steer; a displacement for every run.
        assert float(r["lateral_disp_m"]) > 0.5
    low = rows[0]
    assert float(low["yaw_ratio_1s"]) < 35.0
    assert low["pass"] == "PASS"
    assert (out / "sweep.png").stat().st_size > 10_000
    assert not (out / "fig15-left.png").exists()  # no 6.5 A run in this series
    assert "controller" in printed
    assert "[4/4]" in printed


def test_a_sweep_row_is_the_single_run(small_sweep: tuple[int, Path, str]) -> None:
    """The worker runs what ``asr-gateway sim swd`` runs: the same figures and verdict."""
    _, out, _ = small_sweep
    result = run_offline(SWD_RIGHT, ScenarioOptions(swa_a_deg=A_DEG, amplitude=5.0))
    by_name = {c.name: c for c in result.criteria}
    sweep_row = next(r for r in read_sweep_csv(out / "sweep.csv")
                     if r["run"] == "none-right-5.0A")
    assert float(sweep_row["yaw_ratio_1s"]) == pytest.approx(
        by_name[ratio_criterion_name(1.0)].measured, abs=1e-4)
    assert float(sweep_row["yaw_ratio_175s"]) == pytest.approx(
        by_name[ratio_criterion_name(1.75)].measured, abs=1e-4)
    assert sweep_row["pass"] == ("PASS" if result.passed else "FAIL")


def test_one_worker_gives_the_same_sweep_csv(small_sweep: tuple[int, Path, str],
                                             tmp_path: Path) -> None:
    _, out, _ = small_sweep
    tasks = sweep_tasks(sweep_plan(A_DEG, ("none",), SMALL_FACTORS), A_DEG, tmp_path)
    rows = run_sweep(tasks, jobs=1)
    write_sweep_csv(tmp_path / "sweep.csv", rows, a_deg=A_DEG)
    assert (tmp_path / "sweep.csv").read_text() == (out / "sweep.csv").read_text()


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_run_that_raises_is_reported_and_the_others_are_kept(jobs: int,
                                                              tmp_path: Path) -> None:
    good = sweep_tasks(sweep_plan(A_DEG, ("none",), (1.5,)), A_DEG, tmp_path)[:1]
    # 12 A is outside what the swd scenario accepts: its set-up raises in the worker.
    bad_run = SweepRun("none-left-12.0A", "none", "left", 12.0, 270.0)
    bad = SweepTask(bad_run, A_DEG, tmp_path / bad_run.name, None, None, ScenarioOptions())
    seen: list[str] = []
    rows = run_sweep([bad, *good], jobs=jobs, on_row=lambda r: seen.append(r.run.name))
    assert sorted(seen) == sorted(["none-left-12.0A", "none-left-1.5A"])
    assert [r.run.name for r in rows] == ["none-left-12.0A", "none-left-1.5A"]
    assert rows[0].error is not None
    assert rows[0].error.startswith("ScenarioError")
    assert "--amplitude 12" in rows[0].error
    assert rows[0].verdict == "ERROR"
    assert "ScenarioError" in (tmp_path / bad_run.name / ERROR_FILE).read_text()
    assert rows[1].error is None
    assert rows[1].verdict == "PASS"
    assert (tmp_path / "none-left-1.5A" / "trace.csv").is_file()
    assert not sweep_passed(rows)


def test_each_run_drives_its_own_yaw_controller(tmp_path: Path) -> None:
    """esp and generic brake the wheels at 6.5 A; the run without yaw control never does."""
    tasks = [t for t in sweep_tasks(sweep_plan(A_DEG, CONTROLLERS, (6.5,)), A_DEG, tmp_path)
             if t.run.direction == "left"]
    rows = run_sweep(tasks, jobs=2)
    assert [r.error for r in rows] == [None, None, None]
    peak_bar = {}
    for r in rows:
        trace = read_csv(tmp_path / r.run.name / "trace.csv")
        peak_bar[r.run.controller] = max(float(np.max(trace[f"esp_brake_request_{w}_bar"]))
                                         for w in ("fl", "fr", "rl", "rr"))
        summary = json.loads((tmp_path / r.run.name / "summary.json").read_text())
        assert summary["run"]["ysc"] == r.run.controller
    assert peak_bar["none"] == 0.0
    assert peak_bar["esp"] > 1.0
    assert peak_bar["generic"] > 1.0


def test_the_series_is_judged_on_the_runs_with_a_yaw_controller() -> None:
    assert sweep_passed([row("none", 6.5, passed=False), row("esp", 6.5, passed=True)])
    assert not sweep_passed([row("none", 6.5, passed=True), row("esp", 6.5, passed=False)])
    assert not sweep_passed([row("generic", 6.5, passed=False)])
    assert not sweep_passed([row("none", 1.5, passed=False, error="OSError: disk full")])
    assert sweep_passed([row("none", 1.5, passed=False)])  # reported, not judged


def test_summary_table_counts_passes_and_worst_ratios() -> None:
    rows = [row("none", 1.5, passed=True, ratio_1s=3.0),
            row("none", 6.5, passed=False, ratio_1s=80.0),
            row("esp", 1.5, passed=True, ratio_1s=2.0),
            row("esp", 6.5, passed=False, error="RuntimeError: boom", ratio_1s=None)]
    lines = summary_table(rows).splitlines()
    none_line = next(line for line in lines if line.startswith("none"))
    esp_line = next(line for line in lines if line.startswith("esp"))
    assert "1/2" in none_line
    assert "80.0" in none_line
    assert "reported" in none_line
    assert "1/2" in esp_line
    assert "2.0" in esp_line
    assert esp_line.rstrip().endswith("FAIL")


def test_fig15_needs_a_completed_6_5_a_run(tmp_path: Path) -> None:
    assert plot_fig15_pairs([row("none", 5.0, passed=True)], tmp_path) == []
    assert plot_fig15_pairs([row("none", 6.5, passed=False, error="x")], tmp_path) == []


def test_fig15_of_each_direction(tmp_path: Path) -> None:
    tasks = sweep_tasks(sweep_plan(A_DEG, ("none",), (6.5,)), A_DEG, tmp_path)
    paths = plot_fig15_pairs(run_sweep(tasks, jobs=2), tmp_path)
    assert [p.name for p in paths] == ["fig15-left.png", "fig15-right.png"]
    assert all(p.stat().st_size > 10_000 for p in paths)


@pytest.mark.parametrize("argv", [
    ["sim", "swd", "--sweep", "--amplitude", "2"],
    ["sim", "swd", "--sweep", "--direction", "left"],
    ["sim", "swd", "--sweep", "--ysc", "none"],
    ["sim", "swd", "--sweep", "--bus-log", "x.log"],
    ["sim", "dlc", "--sweep"],
    ["sim", "swd", "--controllers", "none"],
    ["sim", "swd", "--jobs", "2"],
    ["sim", "swd", "--sweep", "--a-deg", "500", "--controllers", "none"],
])
def test_sweep_usage_errors_exit_2(argv: list[str], tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main([*argv, "--out", str(tmp_path), "--no-plots"]) == 2
    assert "asr-gateway sim" in capsys.readouterr().err
    assert not (tmp_path / "sweep.csv").exists()


@pytest.mark.parametrize("argv", [
    ["sim", "swd", "--sweep", "--controllers", "none,spin"],
    ["sim", "swd", "--sweep", "--controllers", "esp,esp"],
    ["sim", "swd", "--sweep", "--jobs", "0"],
    ["sim", "swd", "--ysc", "spin"],
])
def test_bad_option_values_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert "--" in capsys.readouterr().err


def test_the_parser_knows_the_controllers() -> None:
    assert sim_cmd.CONTROLLER_NAMES == CONTROLLERS


def test_a_single_run_runs_with_its_yaw_controller(tmp_path: Path) -> None:
    assert main(["sim", "swd", "--ysc", "generic", "--a-deg", str(A_DEG), "--amplitude", "6.5",
                 "--direction", "left", "--no-plots", "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["run"]["ysc"] == "generic"
    trace = read_csv(tmp_path / "trace.csv")
    assert float(np.max(trace["esp_brake_request_fl_bar"] + trace["esp_brake_request_fr_bar"]
                        + trace["esp_brake_request_rl_bar"]
                        + trace["esp_brake_request_rr_bar"])) > 1.0
