"""FMVSS 126 series speed: ``swd_sweep_s``.

The wall time of the whole sine-with-dwell series as ``asr-gateway sim swd --sweep``
runs it, without the plots: the sis for A, then 1.5 A to 6.5 A in steps of 0.5 A, both
directions, for every yaw controller that :func:`gateway.sim.ysc_setup.controller_setup`
sets up (66 runs with all three), on one worker process per core, each writing its
trace.csv and summary.json, and sweep.csv at the end. The baseline, from the same run,
is the sum of the runs' own wall times: what one process would need, so the ratio is
the parallel speed-up's inverse. The baseline's name says how many runs and which
controllers were measured: a controller not set up yet is left out, and the figure is
then not the full series.

The target: two minutes for the 66 runs on a two-core machine, so a change to the
vehicle or a controller can be judged against the standard in one coffee break.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from benchmarks.result import BenchResult
from gateway.config import GatewayConfig
from gateway.sim.params import default_vehicle_params
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.runner_support import resolve_swd_a
from gateway.sim.scenarios.swd_sweep import (
    AMPLITUDE_FACTORS,
    SWEEP_CSV,
    available_controllers,
    run_sweep,
    sweep_plan,
    sweep_tasks,
    write_sweep_csv,
)
from gateway.sim.ysc_setup import CONTROLLERS

TARGET_S = 120.0  # the budget for the 66 runs on two cores
QUICK_FACTORS = (6.5,)  # --quick: the largest amplitude only, a smoke run


def _series_s(controllers: tuple[str, ...], factors: tuple[float, ...], jobs: int,
              out_dir: Path) -> tuple[float, float, int]:
    """Run the series; return its wall time (s), the runs' summed wall time (s), the runs."""
    start = time.perf_counter()
    options = resolve_swd_a("swd", ScenarioOptions(), default_vehicle_params(), GatewayConfig(),
                            report=lambda _line: None)
    a_deg = options.swa_a_deg
    if a_deg is None:
        msg = "the sis found no A"
        raise RuntimeError(msg)
    tasks = sweep_tasks(sweep_plan(a_deg, controllers, factors), a_deg, out_dir,
                        options=options)
    rows = run_sweep(tasks, jobs=jobs)
    write_sweep_csv(out_dir / SWEEP_CSV, rows, a_deg=a_deg)
    wall = time.perf_counter() - start
    failed = [f"{r.run.name}: {r.error}" for r in rows if r.error is not None]
    if failed:
        msg = f"{len(failed)} runs of the series failed, first: {failed[0]}"
        raise RuntimeError(msg)
    return wall, sum(r.wall_s for r in rows), len(rows)


def run(quick: bool) -> list[BenchResult]:
    """Time the series once (it is a minute of work: its own noise is small against that)."""
    controllers = available_controllers()
    if not controllers:
        msg = "no yaw controller can be set up"
        raise RuntimeError(msg)
    factors = QUICK_FACTORS if quick else AMPLITUDE_FACTORS
    jobs = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        wall, serial, runs = _series_s(controllers, factors, jobs, Path(tmp))
    missing = [c for c in CONTROLLERS if c not in controllers]
    left_out = f"; {', '.join(missing)} not set up yet, left out" if missing else ""
    return [
        BenchResult("swd_sweep_s", wall, "s", TARGET_S, "lower", baseline=serial,
                    baseline_name=(f"the {runs} runs' own times summed (controllers "
                                   f"{','.join(controllers)}{left_out}; {jobs} workers)")),
    ]
