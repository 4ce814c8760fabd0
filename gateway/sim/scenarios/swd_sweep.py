"""The FMVSS 126 sine-with-dwell series: every amplitude, both directions, each yaw controller.

FMVSS 126 S7.9 finds A with the slowly increasing steer (``sis``), then runs the sine
with dwell at 1.5 A, 2 A, ... 6.5 A (steps of 0.5 A, each capped at 270 deg), to the
left first and to the right first. Here each of those runs is repeated for every yaw
controller of :mod:`gateway.sim.ysc_setup` (``none``, ``esp``, ``generic``): 11 x 2 x 3
= 66 closed-loop runs, independent of each other.

* :func:`sweep_plan` lists the runs (:class:`SweepRun`), in controller, direction,
  amplitude order; a run's name is its sub-folder, e.g. ``esp-left-6.5A``.
* :func:`sweep_tasks` gives each run the plain, picklable inputs a worker needs
  (:class:`SweepTask`: A, the output folder, the config and parameter file paths, the
  scenario options); :func:`run_one` builds its own parameters and configuration from
  them, runs it with :func:`~gateway.sim.run.offline.run_offline` and writes
  ``DIR/<run>/trace.csv`` and ``summary.json`` as a single run does.
* :func:`run_sweep` runs the tasks in this process (``jobs=1``) or on ``jobs`` worker
  processes and returns one :class:`SweepRow` per run in plan order, whatever the worker
  count and the order they finished in. A run that raises is a row with its error (and
  ``DIR/<run>/error.txt`` holds the traceback); the other runs are kept.
* :func:`write_sweep_csv` writes ``sweep.csv`` (:data:`SWEEP_COLUMNS`), :func:`plot_sweep`
  the series plot ``sweep.png``, :func:`plot_fig15_pairs` the paper's Fig. 15 for the
  6.5 A runs of each direction, :func:`summary_table` the text summary.

Verdicts: a row's ``pass`` is judged as the standard judges a run: both yaw-rate ratios
within their limits and, from 5 A, the lateral displacement at least 1.83 m. The series
passes (:func:`sweep_passed`) when every run with a yaw controller passes and no run
failed to complete; the ``none`` runs are reported, not judged, because the standard
judges the vehicle as equipped.
"""

from __future__ import annotations

import csv
import math
import multiprocessing
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final

from gateway.config import GatewayConfig, load_config
from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios.base import Criterion, ScenarioError, ScenarioOptions
from gateway.sim.scenarios.report import write_outputs
from gateway.sim.scenarios.runner_support import load_params
from gateway.sim.scenarios.swd import (
    DEFAULT_AMPLITUDE,
    DIRECTIONS,
    DISPLACEMENT_CRITERION,
    DISPLACEMENT_FROM_AMPLITUDE,
    DISPLACEMENT_MIN_M,
    MAX_AMPLITUDE_DEG,
    RATIO_1S_MAX,
    RATIO_175S_MAX,
    SWD,
    Direction,
    for_direction,
    ratio_criterion_name,
)
from gateway.sim.trace import FloatArray, read_csv
from gateway.sim.ysc_setup import CONTROLLERS, controller_setup

# FMVSS 126 S7.9.4: from 1.5 A in steps of 0.5 A up to 6.5 A (11 amplitudes).
AMPLITUDE_FACTORS: Final[tuple[float, ...]] = tuple(1.5 + 0.5 * i for i in range(11))
# The amplitude of the paper's Fig. 15 comparison: the series' largest.
FIG15_FACTOR: Final = DEFAULT_AMPLITUDE
SWEEP_CSV: Final = "sweep.csv"
SWEEP_PNG: Final = "sweep.png"
ERROR_FILE: Final = "error.txt"
SWEEP_COLUMNS: Final[tuple[str, ...]] = (
    "run", "amplitude_factor", "steer_deg", "direction", "controller",
    "yaw_ratio_1s", "yaw_ratio_175s", "lateral_disp_m", "pass")
# The first lines of sweep.csv, before the header: what the columns hold and in which unit.
SWEEP_CSV_NOTES: Final[tuple[str, ...]] = (
    "FMVSS 126 sine-with-dwell series; one row per run, run = its sub-folder",
    "steer_deg: steering wheel amplitude (deg), amplitude_factor x A capped at 270 deg",
    ("yaw_ratio_1s, yaw_ratio_175s: yaw rate at COS + 1.0 s / + 1.75 s over the first peak, "
     f"in % (limits {RATIO_1S_MAX * 100:g} % and {RATIO_175S_MAX * 100:g} %); empty: not "
     "measurable"),
    (f"lateral_disp_m: lateral displacement at BOS + 1.07 s (m), judged >= "
     f"{DISPLACEMENT_MIN_M:g} m from {DISPLACEMENT_FROM_AMPLITUDE:g} A"),
    "pass: PASS or FAIL as FMVSS 126 S5.2 judges the run, ERROR: the run did not complete",
)
_CONTROLLER_LABELS: Final[Mapping[str, str]] = {
    "none": "none (no yaw control)",
    "esp": "esp (production ESP)",
    "generic": "generic (gateway YSC)",
}


class SweepError(ValueError):
    """A sweep that cannot be planned (bad controller list, amplitudes, A, jobs)."""


@dataclass(frozen=True, slots=True)
class SweepRun:
    """One run of the series: its name (the sub-folder), controller, direction and amplitude."""

    name: str
    controller: str
    direction: Direction
    amplitude_factor: float  # multiple of A
    steer_deg: float  # steering wheel amplitude (deg), capped at 270 deg


@dataclass(frozen=True, slots=True)
class SweepTask:
    """What a worker process needs for one run: plain, picklable values and paths."""

    run: SweepRun
    a_deg: float  # A (deg) from the sis
    out_dir: Path  # the run's own folder, DIR/<run>
    config_path: Path | None  # gateway configuration file (None: built-in defaults)
    params_path: Path | None  # vehicle parameter file (None: the shipped vehicle)
    options: ScenarioOptions  # mu, speed and --no-asr of the series (amplitude and A unset)


@dataclass(frozen=True, slots=True)
class SweepRow:
    """The result of one run: the standard's figures and verdict, or the error it raised."""

    run: SweepRun
    yaw_ratio_1s_pct: float | None  # yaw rate at COS + 1 s / first peak (%)
    yaw_ratio_175s_pct: float | None  # yaw rate at COS + 1.75 s / first peak (%)
    lateral_disp_m: float | None  # at BOS + 1.07 s (m), towards the first steer
    passed: bool  # as FMVSS 126 S5.2 judges the run (False for an error)
    wall_s: float  # wall time of the run in its worker (s)
    error: str | None = None  # "ExceptionType: message" when the run raised

    @property
    def judged(self) -> bool:
        """Tell whether the run counts for the series' verdict (it has a yaw controller)."""
        return self.run.controller != "none"

    @property
    def verdict(self) -> str:
        """PASS, FAIL or ERROR (the ``pass`` column)."""
        if self.error is not None:
            return "ERROR"
        return "PASS" if self.passed else "FAIL"


OnRow = Callable[[SweepRow], None]


def steer_amplitude_deg(factor: float, a_deg: float) -> float:
    """Steering wheel amplitude (deg) of ``factor`` x A (deg), capped at 270 deg (S7.9.4)."""
    return min(factor * a_deg, MAX_AMPLITUDE_DEG)


def run_name(controller: str, direction: str, factor: float) -> str:
    """Name the run (its sub-folder), e.g. ``esp-left-6.5A``."""
    return f"{controller}-{direction}-{factor:.1f}A"


def sweep_plan(a_deg: float, controllers: Sequence[str] = CONTROLLERS,
               factors: Sequence[float] = AMPLITUDE_FACTORS) -> list[SweepRun]:
    """List the runs of the series for A = ``a_deg`` (deg), in controller/direction/amplitude order.

    :raises SweepError: an unknown or repeated controller, no controller, a bad amplitude
        factor or a non-positive A
    """
    if not controllers:
        msg = "the sweep needs at least one controller"
        raise SweepError(msg)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown:
        msg = f"unknown controller(s) {', '.join(unknown)}: choose from {', '.join(CONTROLLERS)}"
        raise SweepError(msg)
    if len(set(controllers)) != len(controllers):
        msg = f"controller list {','.join(controllers)} repeats a controller"
        raise SweepError(msg)
    if not factors or any(not math.isfinite(f) or f <= 0.0 for f in factors):
        msg = f"amplitude factors must be positive multiples of A, got {list(factors)}"
        raise SweepError(msg)
    if not math.isfinite(a_deg) or a_deg <= 0.0:
        msg = f"A = {a_deg} deg: must be a positive angle"
        raise SweepError(msg)
    return [SweepRun(run_name(c, d, f), c, d, f, steer_amplitude_deg(f, a_deg))
            for c in controllers for d in DIRECTIONS for f in factors]


def sweep_tasks(plan: Sequence[SweepRun], a_deg: float, out_dir: Path, *,
                config_path: Path | None = None, params_path: Path | None = None,
                options: ScenarioOptions | None = None) -> list[SweepTask]:
    """Give every run of ``plan`` its worker inputs; outputs go to ``out_dir/<run>``.

    ``options`` carries the series' mu, speed and ``asr``; its amplitude and A are set
    per run. Paths are made absolute, so a worker finds them whatever its directory.
    """
    base = replace(options or ScenarioOptions(), amplitude=None, swa_a_deg=None)
    cfg = config_path.resolve() if config_path is not None else None
    par = params_path.resolve() if params_path is not None else None
    root = out_dir.resolve()
    return [SweepTask(run, a_deg, root / run.name, cfg, par, base) for run in plan]


def check_tasks(tasks: Sequence[SweepTask]) -> None:
    """Set up every distinct run of ``tasks`` without running it (pure and fast).

    :raises ScenarioError: options no run of the series accepts (A, speed, mu), so a bad
        option is one usage error before any worker starts, not 66 failed runs
    """
    checked: set[tuple[str, float, Path | None]] = set()
    for task in tasks:
        key = (task.run.direction, task.run.amplitude_factor, task.params_path)
        if key in checked:
            continue
        checked.add(key)
        options = replace(task.options, amplitude=task.run.amplitude_factor,
                          swa_a_deg=task.a_deg)
        for_direction(SWD, task.run.direction).setup(options, load_params(task.params_path))


def _criterion(criteria: Sequence[Criterion], name: str) -> Criterion | None:
    return next((c for c in criteria if c.name == name), None)


def run_one(task: SweepTask) -> SweepRow:
    """Run one sine with dwell of the series and write ``trace.csv`` and ``summary.json``.

    Builds its own vehicle parameters and gateway configuration from the task's paths
    (a worker process shares nothing with the caller). Exceptions propagate: the caller
    turns them into the run's error row.
    """
    start = time.perf_counter()
    run = task.run
    params = load_params(task.params_path)
    cfg = GatewayConfig() if task.config_path is None else load_config(task.config_path)
    ysc = controller_setup(run.controller, params, cfg)
    scenario = for_direction(SWD, run.direction)
    options = replace(task.options, amplitude=run.amplitude_factor, swa_a_deg=task.a_deg)
    result = run_offline(scenario, options, params=params, cfg=ysc.cfg,
                         yaw_controller=ysc.yaw_controller, ysc_gains=ysc.ysc_gains)
    run_info: dict[str, object] = {
        "mode": "offline",
        "sweep_run": run.name,
        "ysc": run.controller,
        "asr_honoured": options.asr,
        "sim_time_s": round(result.sim_time_s, 4),
        "wall_time_s": round(result.wall_time_s, 4),
    }
    write_outputs(task.out_dir, result.setup, scenario.title, criteria=result.criteria,
                  criteria_text=scenario.criteria_text(result.setup, params),
                  trace=result.trace, params=params, run=run_info, plots=False)
    ratio_1s = _criterion(result.criteria, ratio_criterion_name(1.0))
    ratio_175s = _criterion(result.criteria, ratio_criterion_name(1.75))
    lateral = _criterion(result.criteria, DISPLACEMENT_CRITERION)
    return SweepRow(
        run=replace(run, steer_deg=float(result.setup.settings["amplitude_deg"])),
        yaw_ratio_1s_pct=ratio_1s.measured if ratio_1s is not None else None,
        yaw_ratio_175s_pct=ratio_175s.measured if ratio_175s is not None else None,
        lateral_disp_m=lateral.measured if lateral is not None else None,
        passed=result.passed,
        wall_s=time.perf_counter() - start,
    )


def _error_row(task: SweepTask, exc: BaseException, wall_s: float) -> SweepRow:
    """Make the row of a run that raised; its traceback goes to ``DIR/<run>/error.txt``."""
    text = "".join(traceback.format_exception(exc))
    try:
        task.out_dir.mkdir(parents=True, exist_ok=True)
        (task.out_dir / ERROR_FILE).write_text(text, encoding="utf-8")
    except OSError:
        pass  # the row still carries the error; an unwritable folder must not hide it
    message = " ".join(str(exc).split()) or "(no message)"
    return SweepRow(task.run, None, None, None, passed=False, wall_s=wall_s,
                    error=f"{type(exc).__name__}: {message}")


def run_sweep(tasks: Sequence[SweepTask], *, jobs: int, on_row: OnRow | None = None,
              worker: Callable[[SweepTask], SweepRow] = run_one) -> list[SweepRow]:
    """Run every task; call ``on_row`` as each finishes; return the rows in task order.

    ``jobs=1`` runs in this process, more on that many worker processes (at most one per
    task). ``worker`` must be a module-level function (it is pickled to the workers).

    :raises SweepError: ``jobs`` below 1
    """
    if jobs < 1:
        msg = f"--jobs must be at least 1, got {jobs}"
        raise SweepError(msg)
    rows: list[SweepRow | None] = [None] * len(tasks)

    def done(index: int, row: SweepRow) -> None:
        rows[index] = row
        if on_row is not None:
            on_row(row)

    if jobs == 1 or len(tasks) <= 1:
        for index, task in enumerate(tasks):
            start = time.perf_counter()
            try:
                row = worker(task)
            except Exception as exc:  # noqa: BLE001 - one broken run must not cost the others
                row = _error_row(task, exc, time.perf_counter() - start)
            done(index, row)
    else:
        _run_processes(tasks, jobs, worker, done)
    return [row if row is not None else _error_row(task, RuntimeError("no result"), 0.0)
            for row, task in zip(rows, tasks, strict=True)]


def _run_processes(tasks: Sequence[SweepTask], jobs: int,
                   worker: Callable[[SweepTask], SweepRow],
                   done: Callable[[int, SweepRow], None]) -> None:
    # forkserver: workers fork from a clean server that has imported the simulation once,
    # so they start fast and inherit no threads (a progress bar's) or files of the caller.
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload([__name__])
    submitted: dict[Future[SweepRow], tuple[int, float]] = {}
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=context) as pool:
        for index, task in enumerate(tasks):
            submitted[pool.submit(worker, task)] = (index, time.perf_counter())
        for future in as_completed(submitted):
            index, submitted_at = submitted[future]
            task = tasks[index]
            try:
                row = future.result()
            except Exception as exc:  # noqa: BLE001 - a run that raised (or a dead worker)
                # From submission: the time the run waited in the queue is included.
                row = _error_row(task, exc, time.perf_counter() - submitted_at)
            done(index, row)


def sweep_passed(rows: Sequence[SweepRow]) -> bool:
    """Tell whether the series passes: every run completed and every judged run passed."""
    return all(r.error is None for r in rows) and all(r.passed for r in rows if r.judged)


def _cell(value: float | None, digits: int = 4) -> str:
    if value is None or not math.isfinite(value):
        return ""
    return f"{round(value, digits):g}"


def write_sweep_csv(path: Path, rows: Sequence[SweepRow], *, a_deg: float) -> Path:
    """Write ``sweep.csv``: ``#`` notes (units, A), the :data:`SWEEP_COLUMNS` header, the rows."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        for note in (*SWEEP_CSV_NOTES, f"A = {a_deg:.4g} deg"):
            fh.write(f"# {note}\n")
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(SWEEP_COLUMNS)
        for r in rows:
            writer.writerow([r.run.name, f"{r.run.amplitude_factor:g}", _cell(r.run.steer_deg),
                             r.run.direction, r.run.controller, _cell(r.yaw_ratio_1s_pct),
                             _cell(r.yaw_ratio_175s_pct), _cell(r.lateral_disp_m), r.verdict])
    return path


def read_sweep_csv(path: Path) -> list[dict[str, str]]:
    """Read ``sweep.csv`` back (the ``#`` notes skipped): one dict per row, cells as text."""
    with path.open(encoding="utf-8", newline="") as fh:
        lines = [line for line in fh if not line.startswith("#")]
    return list(csv.DictReader(lines))


def _worst(values: Sequence[float | None]) -> str:
    measured = [v for v in values if v is not None and math.isfinite(v)]
    return f"{max(measured):.1f}" if measured else "-"


def summary_table(rows: Sequence[SweepRow]) -> str:
    """Tabulate per controller and direction: passes / runs, errors, worst figures."""
    header = ("controller", "direction", "passed", "errors", "worst 1 s (%)",
              "worst 1.75 s (%)", f"min disp >= {DISPLACEMENT_FROM_AMPLITUDE:g} A (m)",
              "verdict")
    table = [header]
    groups: dict[tuple[str, str], list[SweepRow]] = {}
    for r in rows:
        groups.setdefault((r.run.controller, r.run.direction), []).append(r)
    for (controller, direction), group in groups.items():
        judged_disp = [r.lateral_disp_m for r in group if r.lateral_disp_m is not None
                       and r.run.amplitude_factor >= DISPLACEMENT_FROM_AMPLITUDE]
        passes = sum(r.passed and r.error is None for r in group)
        errors = sum(r.error is not None for r in group)
        # The standard judges the vehicle as equipped: the runs without control are reported.
        verdict = ("reported" if controller == "none"
                   else "PASS" if sweep_passed(group) else "FAIL")
        table.append((controller, direction, f"{passes}/{len(group)}", str(errors),
                      _worst([r.yaw_ratio_1s_pct for r in group]),
                      _worst([r.yaw_ratio_175s_pct for r in group]),
                      f"{min(judged_disp):.2f}" if judged_disp else "-", verdict))
    widths = [max(len(row[i]) for row in table) for i in range(len(header))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
             for row in table]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def plot_sweep(rows: Sequence[SweepRow], out: Path, *, a_deg: float, conditions: str = "") -> Path:
    """Write the series plot: both yaw ratios (%) and the displacement (m) against amplitude.

    ``conditions`` (e.g. "mu = 0.5") goes into the title when the series is not the
    standard's dry road.

    One line per controller (colour) and direction (line style, marker); the limits
    are drawn and labelled. The x axis is the amplitude in multiples of A; runs that
    raised or ratios that could not be measured leave a gap.
    """
    import numpy as np  # noqa: PLC0415 - matplotlib only when plotting
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(10.0, 10.0), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = [ax for (ax,) in fig.subplots(3, 1, sharex=True, squeeze=False)]
    colours = {"none": "tab:gray", "esp": "tab:blue", "generic": "tab:orange"}
    styles = {"left": ("-", "o"), "right": ("--", "s")}
    factors = sorted({r.run.amplitude_factor for r in rows})
    series: dict[tuple[str, str], list[SweepRow]] = {}
    for r in rows:
        series.setdefault((r.run.controller, r.run.direction), []).append(r)

    def column(group: Sequence[SweepRow], value: Callable[[SweepRow], float | None]) -> FloatArray:
        return np.array([math.nan if (v := value(r)) is None else v for r in group],
                        dtype=np.float64)

    for (controller, direction), unsorted in series.items():
        group = sorted(unsorted, key=lambda r: r.run.amplitude_factor)
        x = np.array([r.run.amplitude_factor for r in group], dtype=np.float64)
        line, marker = styles.get(direction, ("-", "."))
        kw = {"color": colours.get(controller, "black"), "linestyle": line, "marker": marker,
              "label": f"{_CONTROLLER_LABELS.get(controller, controller)}, {direction} first"}
        axes[0].plot(x, column(group, lambda r: r.yaw_ratio_1s_pct), **kw)
        axes[1].plot(x, column(group, lambda r: r.yaw_ratio_175s_pct), **kw)
        axes[2].plot(x, column(group, lambda r: r.lateral_disp_m), **kw)
    axes[0].axhline(RATIO_1S_MAX * 100.0, color="tab:red", lw=1.2,
                    label=f"limit {RATIO_1S_MAX * 100:g} % (S5.2.1)")
    axes[1].axhline(RATIO_175S_MAX * 100.0, color="tab:red", lw=1.2,
                    label=f"limit {RATIO_175S_MAX * 100:g} % (S5.2.2)")
    x_hi = max([*factors, DISPLACEMENT_FROM_AMPLITUDE])
    axes[2].hlines(DISPLACEMENT_MIN_M, DISPLACEMENT_FROM_AMPLITUDE, x_hi, color="tab:red",
                   lw=1.2, label=f">= {DISPLACEMENT_MIN_M:g} m from "
                                 f"{DISPLACEMENT_FROM_AMPLITUDE:g} A (S5.3)")
    axes[0].set_ylabel("yaw rate at COS + 1 s\n/ first peak (%)")
    axes[1].set_ylabel("yaw rate at COS + 1.75 s\n/ first peak (%)")
    axes[2].set_ylabel("lateral displacement\nat BOS + 1.07 s (m)")
    axes[2].set_xlabel(f"steering amplitude (multiples of A, A = {a_deg:.1f} deg; "
                       f"capped at {MAX_AMPLITUDE_DEG:g} deg)")
    axes[2].set_xticks(factors)
    for ax in axes:
        ax.grid(visible=True, alpha=0.3)
    axes[0].legend(loc="upper left", fontsize="small", ncols=2)
    axes[1].legend(loc="upper left", fontsize="small", handles=axes[1].get_lines()[-1:])
    axes[2].legend(loc="lower right", fontsize="small",
                   handles=axes[2].get_legend_handles_labels()[0][-1:])
    fig.suptitle("FMVSS 126 sine with dwell series: lateral stability and responsiveness"
                 + (f" ({conditions})" if conditions else ""))
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return out


def fig15_traces(rows: Sequence[SweepRow], out_dir: Path,
                 direction: str) -> dict[str, dict[str, FloatArray]]:
    """Read the traces of the completed 6.5 A runs of ``direction``, by controller label."""
    return {_CONTROLLER_LABELS.get(r.run.controller, r.run.controller):
            read_csv(out_dir / r.run.name / "trace.csv")
            for r in rows
            if r.error is None and r.run.direction == direction
            and math.isclose(r.run.amplitude_factor, FIG15_FACTOR)}


def plot_fig15_pairs(rows: Sequence[SweepRow], out_dir: Path, *,
                     conditions: str = "") -> list[Path]:
    """Write ``fig15-left.png`` and ``fig15-right.png``: the 6.5 A runs of every controller.

    A direction without a completed 6.5 A run gets no figure; ``conditions`` as in
    :func:`plot_sweep`.
    """
    written: list[Path] = []
    for direction in DIRECTIONS:
        traces = fig15_traces(rows, out_dir, direction)
        if not traces:
            continue
        from gateway.sim.ysc_plots import plot_fig15  # noqa: PLC0415 - matplotlib on demand

        steer = next(r.run.steer_deg for r in rows if r.run.direction == direction
                     and math.isclose(r.run.amplitude_factor, FIG15_FACTOR))
        title = (f"sine with dwell {FIG15_FACTOR:g} A = {steer:.1f} deg, {direction} first"
                 + (f", {conditions}" if conditions else "")
                 + ": nominal and actual yaw rate and side slip")
        written.append(plot_fig15(traces, out_dir / f"fig15-{direction}.png", title=title))
    return written


def available_controllers(params_path: Path | None = None,
                          config_path: Path | None = None) -> tuple[str, ...]:
    """Name the controllers of :data:`CONTROLLERS` that :func:`controller_setup` sets up now."""
    params = load_params(params_path)
    cfg = GatewayConfig() if config_path is None else load_config(config_path)
    names: list[str] = []
    for name in CONTROLLERS:
        try:
            controller_setup(name, params, cfg)
        except ScenarioError:
            continue
        names.append(name)
    return tuple(names)
