"""``asr-gateway replay DIR_OR_GLOB... --jobs N | --scheduler ADDRESS``: the fleet mode.

:func:`add_fleet_arguments` adds the options to the ``replay`` parser,
:func:`wants_fleet` tells whether a command line is a fleet run, and
:func:`run_fleet_command` runs it with :mod:`gateway.replay.fleet`: one task per log,
each writing ``DIR/LOG_STEM/`` as the single-log replay does, one line per log as it
finishes (with a progress line on a terminal), and ``DIR/fleet.csv`` with one row per
log in input order.

With ``--compare`` each log's gateway frames are diffed as in the single-log replay
(``DIR/LOG_STEM/divergences.csv``), and the ``divergences`` column counts them.

Exit status: 0 when every log was replayed (and, with ``--compare``, matched within
tolerance); 1 when one or more failed or diverged (their rows carry the error or the
count, every other log was still replayed and ``fleet.csv`` is complete); 2 for a usage
error before any log ran (a directory or glob without logs, ``--jobs`` below 1, a bad
``--tolerance``, Dask not installed, the scheduler unreachable).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from gateway.config import GatewayConfig
from gateway.core.ysc.gains import GainTable
from gateway.replay.compare import parse_tolerances
from gateway.replay.fleet import (
    FLEET_CSV,
    FleetError,
    FleetRow,
    expand_logs,
    plan,
    run_fleet,
    write_fleet_csv,
)
from gateway.wire.codec import Codec

EXIT_OK = 0
EXIT_LOG_FAILED = 1
EXIT_USAGE = 2
DEFAULT_OUT = Path("build/replay")
_GLOB_CHARS = frozenset("*?[")


def add_fleet_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--jobs`` and ``--scheduler`` to the ``replay`` parser."""
    group = parser.add_argument_group(
        "fleet mode",
        "Several logs, a directory or a glob replay as a fleet: one task per log, "
        "results in DIR/LOG_STEM/ each and one row per log in DIR/fleet.csv.")
    group.add_argument("--jobs", type=int, default=None, metavar="N",
                       help="replay N logs at a time in worker processes on this machine "
                            "(default 1, in this process)")
    group.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="run the tasks on the Dask distributed cluster whose scheduler "
                            "is at ADDRESS (e.g. tcp://10.0.0.5:8786); needs "
                            "pip install 'asr-gateway[fleet]'")


def wants_fleet(args: argparse.Namespace) -> bool:
    """Tell whether ``args`` is a fleet run: a directory, a glob, several logs, a fleet option."""
    logs = [str(p) for p in args.logs]
    if len(logs) > 1 or getattr(args, "jobs", None) is not None:
        return True
    if getattr(args, "scheduler", None) is not None:
        return True
    text = logs[0] if logs else ""
    return Path(text).is_dir() or (not Path(text).exists() and bool(_GLOB_CHARS.intersection(text)))


def _line(done: int, total: int, row: FleetRow) -> str:
    head = f"[{done}/{total}] {row.log}:"
    if row.error is not None:
        return f"{head} FAILED after {row.wall_s:.1f} s: {row.error}"
    peak = "" if row.peak_reduction_nm is None else f", peak {row.peak_reduction_nm:.1f} Nm"
    diverged = "" if row.divergences is None else f", {row.divergences} divergences"
    warning = "" if row.warning is None else f" (warning: {row.warning})"
    return (f"{head} {row.frames} frames, {row.interventions} interventions{peak}, "
            f"{row.faults} faults{diverged}, {row.wall_s:.1f} s{warning}")


def run_fleet_command(args: argparse.Namespace, cfg: GatewayConfig,
                      ysc_gains: GainTable | None = None) -> int:
    """Run the fleet replay that ``args`` asks for with ``cfg``; return the exit code.

    Reads ``logs``, ``out``, ``format``, ``channel``, ``no_plot``, ``jobs``,
    ``scheduler`` and, when present, ``quiet``, ``compare``, ``tolerance`` and
    ``settle`` from ``args`` (see the module notes).
    """
    out_dir: Path = args.out if args.out is not None else DEFAULT_OUT
    quiet = bool(getattr(args, "quiet", False))
    compare = bool(getattr(args, "compare", False))
    jobs = args.jobs if args.jobs is not None else 1
    try:
        if jobs < 1:
            raise FleetError(f"--jobs must be at least 1, got {jobs}")
        tolerances = (parse_tolerances(getattr(args, "tolerance", []), Codec()) if compare
                      else None)
        logs = expand_logs(args.logs, exclude=out_dir)
        tasks = plan(logs, out_dir, cfg, fmt=args.format, channel=args.channel,
                     plot=not args.no_plot, compare=compare, tolerances=tolerances,
                     settle_s=float(getattr(args, "settle", 0.0)), ysc_gains=ysc_gains)
    except (FleetError, ValueError) as exc:
        print(f"asr-gateway replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    where = (f"the Dask cluster at {args.scheduler}" if args.scheduler is not None
             else f"{jobs} worker process{'es' if jobs > 1 else ''}" if jobs > 1
             else "this process")
    console = Console(file=sys.stdout, highlight=False, soft_wrap=True)
    errors = Console(file=sys.stderr, highlight=False, soft_wrap=True)
    if not quiet:
        console.print(f"replaying {len(tasks)} logs on {where} into {out_dir}", markup=False)
    progress = Progress(TextColumn("replay"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("logs, {task.fields[failed]} failed"),
                        TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                        console=console, disable=quiet, transient=True)
    bar = progress.add_task("logs", total=len(tasks), failed=0)
    finished = 0
    failed = 0

    def on_row(_index: int, row: FleetRow) -> None:
        nonlocal finished, failed
        finished += 1
        failed += not row.ok
        progress.update(bar, advance=1, failed=failed)
        if not quiet:
            progress.console.print(_line(finished, len(tasks), row), markup=False)
        elif not row.ok:
            errors.print(f"asr-gateway replay: {row.error}", markup=False)

    try:
        with progress:
            rows = run_fleet(tasks, jobs=jobs, scheduler=args.scheduler, on_row=on_row)
    except FleetError as exc:
        print(f"asr-gateway replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    csv_path = write_fleet_csv(out_dir / FLEET_CSV, rows)
    bad = [r for r in rows if not r.ok]
    diverged = [r for r in rows if r.divergences]
    if not quiet:
        tail = f", {len(diverged)} diverged" if compare else ""
        console.print(f"wrote {csv_path}: {len(rows)} logs, {len(rows) - len(bad)} replayed, "
                      f"{len(bad)} failed{tail}", markup=False)
    return EXIT_LOG_FAILED if bad or diverged else EXIT_OK
