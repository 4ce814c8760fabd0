"""``asr-gateway sim SCENARIO``: run a scenario offline, closed loop with the gateway core.

Exit status: 0 when every judged criterion passed, 1 when one failed (the run itself
worked; its result is the failure), 2 for a usage, configuration or parameter error, or
when the ``sim`` extra is not installed.

``--ysc {none,esp,generic}`` runs a single scenario with that yaw controller
(:func:`gateway.sim.ysc_setup.controller_setup`); A of an swd run always comes from a
sis without one, so every controller steers the same angles.

``asr-gateway sim swd --sweep --out DIR`` runs the FMVSS 126 series
(:mod:`gateway.sim.scenarios.swd_sweep`): the sis for A (unless ``--a-deg``), then 1.5 A
to 6.5 A in steps of 0.5 A, both directions, for each controller of ``--controllers``,
on ``--jobs`` worker processes (default: one per core), with a progress bar on a
terminal and one line per finished run. It writes ``DIR/<run>/trace.csv`` (and
summary.json) per run, ``DIR/sweep.csv``, ``DIR/sweep.png`` and ``DIR/fig15-left.png``,
``DIR/fig15-right.png``, and prints a summary per controller and direction. Exit 0 when
every run with a yaw controller (esp, generic) passes and every run completed, 1
otherwise (the none runs are reported, not judged: the standard judges the vehicle as
equipped), 2 for a usage error (``--amplitude``, ``--direction``, ``--bus-log`` or
``--ysc`` with ``--sweep``; ``--controllers`` or ``--jobs`` without it).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from gateway.commands.extras import require_sim_extra
from gateway.config import ConfigError, GatewayConfig, load_config

if TYPE_CHECKING:
    from gateway.sim.params import VehicleParams
    from gateway.sim.scenarios.swd_sweep import SweepRow, SweepTask
    from gateway.transport.logfile import BusLog

EXIT_PASS = 0
EXIT_CRITERION_FAILED = 1
EXIT_USAGE = 2
# The names of ``gateway.sim.scenarios.SCENARIOS``, for the parsers of ``sim`` and
# ``vehicle``: importing the scenarios needs numpy, and ``--help`` must work on the base
# install. A test holds this list equal to the scenarios' own names.
SCENARIO_NAMES: tuple[str, ...] = (
    "dlc", "launch-low-mu", "launch-split-mu", "msr-low-mu", "sis", "swd")
# The names of ``gateway.sim.ysc_setup.CONTROLLERS``, for the parser (no numpy needed for
# ``--help``); a test holds the two equal.
CONTROLLER_NAMES: tuple[str, ...] = ("none", "esp", "generic")
DEFAULT_OUT = Path("build/sim")
SWEEP_OUT = "swd-sweep"  # the sweep's folder under the default --out
SWEEP_NAME = "asr-gateway sim swd --sweep"  # how the sweep's messages name it


def controller_list(text: str) -> tuple[str, ...]:
    """Parse ``--controllers``: comma-separated names of CONTROLLER_NAMES, each once."""
    names = tuple(n.strip() for n in text.split(","))
    unknown = [n for n in names if n not in CONTROLLER_NAMES]
    if unknown or not names:
        msg = (f"--controllers takes a comma-separated list of {', '.join(CONTROLLER_NAMES)}, "
               f"got {text!r}")
        raise argparse.ArgumentTypeError(msg)
    if len(set(names)) != len(names):
        msg = f"--controllers {text!r} names a controller twice"
        raise argparse.ArgumentTypeError(msg)
    return names


def positive_int(text: str) -> int:
    """Parse ``--jobs``: a whole number of worker processes, at least 1."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        msg = f"--jobs takes a whole number of at least 1, got {text!r}"
        raise argparse.ArgumentTypeError(msg)
    return value


def mu_list(text: str) -> tuple[float, ...]:
    """Parse ``--mu``: one friction value, or two as ``left,right``."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        msg = f"--mu takes a number or two as left,right (e.g. 0.8,0.2), got {text!r}"
        raise argparse.ArgumentTypeError(msg) from None
    if not 1 <= len(values) <= 2:
        msg = f"--mu takes one or two values, got {len(values)}"
        raise argparse.ArgumentTypeError(msg)
    return values


def per_direction(path: Path | None, direction: str) -> Path | None:
    """Return the bus log of one direction of a two-direction run (swd.log: swd-left.log)."""
    if path is None:
        return None
    name = path.name
    stem, dot, suffixes = name.partition(".")
    return path.with_name(f"{stem}-{direction}{dot}{suffixes}")


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    """Add the scenario knobs shared by ``sim`` and ``vehicle``."""
    p.add_argument("--no-asr", action="store_true",
                   help="the gateway does not get the ESP's ASR frames, so it cannot honour "
                        "them (the ESP then runs without engine intervention)")
    p.add_argument("--mu", type=mu_list, default=None, metavar="MU[,MU]",
                   help="road friction: one value for every wheel, or left,right "
                        "(default: the scenario's, e.g. 0.2 or 0.8,0.2)")
    p.add_argument("--speed-kph", type=float, default=None,
                   help="entry speed (sis, swd, dlc, msr-low-mu) or end speed of a launch (km/h)")
    p.add_argument("--amplitude", type=float, default=None,
                   help="swd: steering amplitude as a multiple of A (default 6.5)")
    p.add_argument("--a-deg", type=float, default=None,
                   help="swd: A in degrees from an earlier sis (default: run sis first)")
    p.add_argument("--params", type=Path, default=None,
                   help="vehicle parameter file (default: the shipped Doblò-class FEV)")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``sim`` subcommand."""
    p = sub.add_parser(
        "sim",
        help="run a scenario offline with the gateway core in the loop",
        description=(
            "Run a closed-loop scenario in one process, faster than real time: vehicle "
            "physics, simulated ESP/ASR ECU, VCU and inverter, and the gateway core exactly "
            "as the service runs it (frames through the codec with E2E). Prints the "
            "criteria and the results and writes trace.csv, summary.json and PNG plots. "
            "Exit 0 when every criterion passed, 1 when one failed, 2 on a usage or "
            "configuration error. Needs the sim extra (numpy, matplotlib)."
        ),
    )
    p.add_argument("scenario", choices=SCENARIO_NAMES, help="the scenario to run")
    p.add_argument("--out", type=Path, default=Path("build/sim"),
                   help="output directory (default build/sim/SCENARIO)")
    p.add_argument("--config", type=Path, default=None,
                   help="gateway configuration file (default: built-in defaults)")
    p.add_argument("--no-plots", action="store_true", help="write no PNG files")
    p.add_argument("--bus-log", type=Path, default=None, metavar="FILE",
                   help="also record every frame of the closed loop (partner frames as Rx, "
                        "the gateway's as Tx) on channel can0, stamped with the simulation's "
                        "time from 0 s, in the format of the suffix: .log (candump -L), "
                        ".asc, .blf, .trc, .csv, .db, .mf4; .log.gz, .asc.gz, .trc.gz, "
                        ".csv.gz compressed. asr-gateway replay FILE gives the run's "
                        "commands again")
    p.add_argument("--direction", choices=("left", "right", "both"), default=None,
                   help="swd: the first steer to the left, to the right, or both runs, each "
                        "in its own sub-folder of --out (default both, as FMVSS 126 runs)")
    p.add_argument("--ysc", choices=CONTROLLER_NAMES, default=None,
                   help="yaw controller of the run: none (default: no yaw control), esp "
                        "(the production ESP's, through the gateway) or generic (the "
                        "gateway's generic YSC)")
    add_scenario_options(p)
    sweep = p.add_argument_group(
        "swd series (--sweep)",
        "The whole FMVSS 126 series: the sis for A (unless --a-deg), then 1.5 A to 6.5 A "
        "in steps of 0.5 A (capped at 270 deg), left and right first, for each "
        "controller; DIR/<run>/trace.csv each, DIR/sweep.csv (ratios in %), "
        "DIR/sweep.png, DIR/fig15-left.png and DIR/fig15-right.png. Exit 0 when every "
        "run with a yaw controller passes.")
    sweep.add_argument("--sweep", action="store_true",
                       help="swd: run the whole series (not with --amplitude, --direction, "
                            "--ysc or --bus-log); default --out build/sim/swd-sweep")
    sweep.add_argument("--controllers", type=controller_list, default=None, metavar="LIST",
                       help="the yaw controllers of the series, comma-separated (default "
                            "none,esp,generic)")
    sweep.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                       help="run N runs at a time in worker processes (default: one per "
                            "CPU core)")
    p.set_defaults(func=run)


def load_gateway_config(path: Path | None) -> GatewayConfig:
    """Load the gateway configuration (defaults without a file); raises ConfigError."""
    return GatewayConfig() if path is None else load_config(path)


def load_inputs(args: argparse.Namespace) -> tuple[GatewayConfig, VehicleParams] | int:
    """Return the gateway config and vehicle parameters of ``args``; EXIT_USAGE on an error."""
    from gateway.sim.scenarios.runner_support import load_params  # noqa: PLC0415

    try:
        return load_gateway_config(args.config), load_params(args.params)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_USAGE


def start_bus_log(args: argparse.Namespace) -> BusLog | int | None:
    """Create the ``--bus-log`` file (None without one); EXIT_USAGE when it cannot be."""
    if args.bus_log is None:
        return None
    from gateway.transport.logfile import BusLog, LogFileError  # noqa: PLC0415

    try:
        args.bus_log.parent.mkdir(parents=True, exist_ok=True)
        return BusLog(args.bus_log)
    except (LogFileError, OSError) as exc:
        print(f"asr-gateway sim {args.scenario}: --bus-log: {exc}", file=sys.stderr)
        return EXIT_USAGE


def sweep_usage_error(args: argparse.Namespace) -> str | None:
    """Say what is wrong with the ``--sweep`` options of ``args``; None when they fit."""
    wrong: tuple[tuple[bool, str], ...]
    if getattr(args, "sweep", False):
        wrong = ((args.scenario != "swd", "--sweep applies to swd only"),
                 (args.amplitude is not None,
                  "--sweep runs every amplitude from 1.5 A to 6.5 A: drop --amplitude"),
                 (getattr(args, "direction", None) is not None,
                  "--sweep runs both directions: drop --direction"),
                 (getattr(args, "ysc", None) is not None,
                  "--sweep runs the controllers of --controllers: drop --ysc"),
                 (args.bus_log is not None,
                  "--bus-log records a single run: not with --sweep"))
    else:
        wrong = tuple((getattr(args, dest, None) is not None, f"{option} applies to --sweep only")
                      for dest, option in (("controllers", "--controllers"), ("jobs", "--jobs")))
    return next((message for bad, message in wrong if bad), None)


def run(args: argparse.Namespace) -> int:
    """Run the scenario; see the module docstring for the exit status."""
    if (missing := require_sim_extra("sim")) is not None:
        return missing
    if (problem := sweep_usage_error(args)) is not None:
        print(f"asr-gateway sim {args.scenario}: {problem}", file=sys.stderr)
        return EXIT_USAGE
    return run_sweep(args) if getattr(args, "sweep", False) else run_single(args)


def run_single(args: argparse.Namespace) -> int:
    """Run one scenario (swd: both directions unless ``--direction``), as ``run`` does."""
    from gateway.sim.run.offline import run_offline  # noqa: PLC0415
    from gateway.sim.scenarios import SCENARIOS  # noqa: PLC0415
    from gateway.sim.scenarios.base import ScenarioError  # noqa: PLC0415
    from gateway.sim.scenarios.report import results_table, write_outputs  # noqa: PLC0415
    from gateway.sim.scenarios.runner_support import (  # noqa: PLC0415
        options_from_args,
        resolve_swd_a,
    )
    from gateway.sim.scenarios.swd import for_direction  # noqa: PLC0415
    from gateway.sim.ysc_setup import controller_setup  # noqa: PLC0415

    loaded = load_inputs(args)
    if isinstance(loaded, int):
        return loaded
    cfg, params = loaded
    scenario = SCENARIOS[args.scenario]
    out_dir: Path = args.out if args.out != DEFAULT_OUT else args.out / args.scenario
    ysc_name: str = getattr(args, "ysc", None) or "none"
    try:
        options = options_from_args(args)
        options = resolve_swd_a(scenario.name, options, params, cfg, report=print)
        direction = getattr(args, "direction", None)
        if scenario.name == "swd" and direction in (None, "both"):
            # Both directions, A found once; the worse exit status of the two counts.
            return max(run(argparse.Namespace(**{**vars(args), "direction": d,
                                                 "out": out_dir / d,
                                                 "a_deg": options.swa_a_deg,
                                                 "bus_log": per_direction(args.bus_log, d)}))
                       for d in ("left", "right"))
        scenario = for_direction(scenario, direction)
        setup = scenario.setup(options, params)
        ysc = controller_setup(ysc_name, params, cfg)
    except ScenarioError as exc:
        print(f"asr-gateway sim {args.scenario}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    text = scenario.criteria_text(setup, params)
    print(f"{scenario.name}: {scenario.title}")
    if ysc_name != "none":
        print(f"  yaw controller: {ysc_name}")
    for line in text:
        print(f"  {line}")
    bus_log = start_bus_log(args)
    if isinstance(bus_log, int):
        return bus_log
    try:
        result = run_offline(scenario, options, params=params, cfg=ysc.cfg,
                             yaw_controller=ysc.yaw_controller, ysc_gains=ysc.ysc_gains,
                             bus_log=bus_log)
    finally:
        if bus_log is not None:
            bus_log.close()
    print()
    print(results_table(result.criteria))
    verdict = "PASS" if result.passed else "FAIL"
    print(f"\n{scenario.name}: {verdict} ({result.sim_time_s:.2f} s simulated in "
          f"{result.wall_time_s:.2f} s, {result.realtime_factor:.1f}x real time)")
    run_info: dict[str, object] = {
        "mode": "offline",
        "asr_honoured": options.asr,
        "ysc": ysc_name,
        "sim_time_s": round(result.sim_time_s, 4),
        "wall_time_s": round(result.wall_time_s, 4),
        "realtime_factor": round(result.realtime_factor, 2),
        "physics_step_s": 0.001,
        "esp_degraded_reason": result.vehicle.esp_output.status.degraded_reason.value
        if result.vehicle.esp_output is not None else "no ESP cycle",
    }
    written = write_outputs(out_dir, result.setup, scenario.title, criteria=result.criteria,
                            criteria_text=text, trace=result.trace, params=params,
                            run=run_info, plots=not args.no_plots)
    if bus_log is not None:
        written.append(bus_log.path)
        if result.bus_log_skipped:
            print(f"bus log: {result.bus_log_skipped} vehicle frames outside their DBC "
                  "range left out")
    print("wrote " + ", ".join(str(p) for p in written))
    return EXIT_PASS if result.passed else EXIT_CRITERION_FAILED


def _sweep_line(done: int, total: int, row: SweepRow) -> str:
    head = f"[{done}/{total}] {row.run.name}:"
    if row.error is not None:
        return f"{head} ERROR after {row.wall_s:.1f} s: {row.error}"

    def fmt(value: float | None, unit: str) -> str:
        return "n/m" if value is None else f"{value:.{2 if unit == 'm' else 1}f} {unit}"

    return (f"{head} {row.verdict}, {row.run.steer_deg:.1f} deg, 1 s "
            f"{fmt(row.yaw_ratio_1s_pct, '%')}, 1.75 s {fmt(row.yaw_ratio_175s_pct, '%')}, "
            f"{fmt(row.lateral_disp_m, 'm')} ({row.wall_s:.1f} s)")


def run_sweep(args: argparse.Namespace, *, factors: Sequence[float] | None = None) -> int:
    """Run the FMVSS 126 series that ``args`` asks for; see the module docstring.

    ``factors`` (multiples of A) replaces the standard's 1.5 A to 6.5 A, for a short
    series (tests); the command line has no option for it.
    """
    from gateway.sim.scenarios.swd_sweep import (  # noqa: PLC0415 - with the sim extra only
        SWEEP_CSV,
        SWEEP_PNG,
        plot_fig15_pairs,
        plot_sweep,
        summary_table,
        sweep_passed,
        write_sweep_csv,
    )

    planned = _plan_sweep(args, factors)
    if isinstance(planned, int):
        return planned
    tasks, a_deg, out_dir = planned
    rows = _run_with_progress(tasks, args.jobs or os.cpu_count() or 1,
                              f"(A = {a_deg:.1f} deg, into {out_dir})")
    written = [write_sweep_csv(out_dir / SWEEP_CSV, rows, a_deg=a_deg)]
    if not args.no_plots:
        mu: tuple[float, ...] | None = args.mu
        conditions = "" if mu is None else "mu = " + ", ".join(f"{m:g}" for m in mu)
        written.append(plot_sweep(rows, out_dir / SWEEP_PNG, a_deg=a_deg,
                                  conditions=conditions))
        written.extend(plot_fig15_pairs(rows, out_dir, conditions=conditions))
    print()
    print(summary_table(rows))
    errors = [r for r in rows if r.error is not None]
    for row in errors:
        print(f"{SWEEP_NAME}: run {row.run.name} failed: {row.error}", file=sys.stderr)
    passed = sweep_passed(rows)
    verdict = ("PASS" if passed else "FAIL") if any(r.judged for r in rows) or not passed \
        else "nothing judged (no run with a yaw controller)"
    print(f"\nswd sweep: {verdict} ({len(rows)} runs, {len(errors)} errors)")
    print("wrote " + ", ".join(str(p) for p in written) + f" and {len(rows)} run folders")
    return EXIT_PASS if passed else EXIT_CRITERION_FAILED


def _plan_sweep(args: argparse.Namespace, factors: Sequence[float] | None
                ) -> tuple[list[SweepTask], float, Path] | int:
    """Load the inputs, find A and list the tasks; EXIT_USAGE (printed) when they do not fit."""
    from gateway.sim.scenarios.base import ScenarioError  # noqa: PLC0415
    from gateway.sim.scenarios.runner_support import (  # noqa: PLC0415
        options_from_args,
        resolve_swd_a,
    )
    from gateway.sim.scenarios.swd_sweep import (  # noqa: PLC0415
        AMPLITUDE_FACTORS,
        SweepError,
        check_tasks,
        sweep_plan,
        sweep_tasks,
    )

    loaded = load_inputs(args)
    if isinstance(loaded, int):
        return loaded
    cfg, params = loaded
    out_dir: Path = args.out if args.out != DEFAULT_OUT else DEFAULT_OUT / SWEEP_OUT
    try:
        options = resolve_swd_a("swd", options_from_args(args), params, cfg, report=print)
        a_deg = options.swa_a_deg
        if a_deg is None:  # resolve_swd_a raises instead; a guard for the type checker
            raise ScenarioError("no A for the series")
        plan = sweep_plan(a_deg, args.controllers or CONTROLLER_NAMES,
                          AMPLITUDE_FACTORS if factors is None else tuple(factors))
        tasks = sweep_tasks(plan, a_deg, out_dir, config_path=args.config,
                            params_path=args.params, options=options)
        check_tasks(tasks)
    except (ScenarioError, SweepError) as exc:
        print(f"{SWEEP_NAME}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return tasks, a_deg, out_dir


def _run_with_progress(tasks: Sequence[SweepTask], jobs: int, where: str) -> list[SweepRow]:
    """Run the tasks on ``jobs`` workers: a bar on a terminal, one line per finished run."""
    from rich.console import Console  # noqa: PLC0415 - with the sim extra only
    from rich.progress import (  # noqa: PLC0415
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from gateway.sim.scenarios.swd_sweep import run_sweep as run_series  # noqa: PLC0415

    workers = min(jobs, len(tasks))
    console = Console(file=sys.stdout, highlight=False, soft_wrap=True)
    console.print(f"swd sweep: {len(tasks)} runs on {workers} worker process"
                  f"{'es' if workers > 1 else ''} {where}", markup=False)
    progress = Progress(TextColumn("swd sweep"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("runs, {task.fields[errors]} errors"),
                        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                        console=console, transient=True)
    bar = progress.add_task("runs", total=len(tasks), errors=0)
    finished = 0
    errors = 0

    def on_row(row: SweepRow) -> None:
        nonlocal finished, errors
        finished += 1
        errors += row.error is not None
        progress.update(bar, advance=1, errors=errors)
        progress.console.print(_sweep_line(finished, len(tasks), row), markup=False)

    with progress:
        return run_series(tasks, jobs=jobs, on_row=on_row)
