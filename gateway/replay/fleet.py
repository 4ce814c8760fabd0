"""Many logs at once: one replay task per log, on local processes or a Dask cluster.

:func:`expand_logs` turns the command line's ``DIR_OR_GLOB...`` into log files;
:func:`plan` gives each its task (:class:`FleetTask`: the log, its output directory
``DIR/LOG_STEM``, the configuration); :func:`replay_one` replays one log exactly as the
single-log replay does (:func:`gateway.replay.run.replay` into a
:class:`~gateway.replay.outputs.ReplayWriter`) and returns its :class:`FleetRow`. A log
that fails is a row with its error, never an exception: one bad log of a thousand must
not cost the other 999.

Where the tasks run (:func:`run_fleet`): in this process (``jobs=1``), on ``jobs`` local
worker processes, or on a Dask distributed cluster (``scheduler``: the scheduler's
address). Rows are reported to ``on_row`` as they finish and returned in input order;
:func:`write_fleet_csv` writes ``fleet.csv`` (:data:`FLEET_COLUMNS`).

Dask is an optional extra (``pip install 'asr-gateway[fleet]'``), imported only when a
scheduler is given. Tasks carry absolute paths: on a cluster, every worker must see the
logs and the output directory at the same paths (a shared file system) and run the same
project version.
"""

from __future__ import annotations

import csv
import glob
import importlib.util
import math
import multiprocessing
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, Final

from gateway.config import GatewayConfig
from gateway.core.ysc.gains import GainTable
from gateway.node import GatewayNode
from gateway.replay.compare import CompareResult, DivergenceWriter, replay_compared
from gateway.replay.outputs import Column, ReplayWriter
from gateway.replay.run import READERS, ReplayError, open_log, replay
from gateway.wire.codec import Codec

FLEET_CSV: Final = "fleet.csv"
FLEET_EXTRA_HINT: Final = "pip install 'asr-gateway[fleet]'"
_GLOB_CHARS: Final = frozenset("*?[")
_OUTPUT_FILES: Final = frozenset({"replay.csv", FLEET_CSV})
# How long a Dask client waits for the scheduler before the run is a usage error (s):
# long enough for a scheduler on another host, short enough that a typo fails promptly.
CONNECT_TIMEOUT_S: Final = 30.0

FLEET_COLUMNS: Final[tuple[Column, ...]] = (
    Column("log", "-", "the log file, as found from the command line"),
    Column("out", "-", "its output directory (replay.csv, events.jsonl, replay.png)"),
    Column("frames", "-", "frames read from the log"),
    Column("cycles", "-", "gateway cycles run (10 ms grid in log time)"),
    Column("interventions", "-", "ASR and MSR interventions"),
    Column("peak_reduction_nm", "Nm",
           "largest peak torque reduction of the log's ASR interventions (empty: none)"),
    Column("faults", "-", "faults raised (fault_raised events)"),
    Column("monitor_trips", "-", "torque monitor trips"),
    Column("divergences", "-",
           "divergences beyond tolerance of the recomputed gateway frames from the "
           "recorded ones (DIR/LOG_STEM/divergences.csv); filled by --compare, empty "
           "without it"),
    Column("wall_s", "s", "wall time of this log's replay on its worker"),
    Column("warning", "-", "the log ended early (truncated): where; the counts cover "
           "what was read"),
    Column("error", "-", "why the log failed, one line naming the file (empty: replayed)"),
)
FLEET_COLUMN_NAMES: Final[tuple[str, ...]] = tuple(c.name for c in FLEET_COLUMNS)


class FleetError(Exception):
    """The fleet run cannot start (no logs, no Dask, no scheduler); one line."""


@dataclass(frozen=True, slots=True)
class FleetTask:
    """One log to replay: picklable, self-contained, runs anywhere the paths exist.

    ``log`` is the path as the user gave or globbed it (for the row), ``path`` and
    ``out_dir`` are absolute. ``fmt`` and ``channel`` as for the single-log replay;
    ``compare`` diffs the gateway frames (:mod:`gateway.replay.compare`) with
    ``tolerances`` (None: one LSB each) from ``settle_s`` (s) after the first cycle.
    """

    log: str
    path: str
    out_dir: str
    cfg: GatewayConfig
    fmt: str | None = None
    channel: str | None = None
    plot: bool = False
    compare: bool = False
    tolerances: dict[str, float | None] | None = None
    settle_s: float = 0.0
    ysc_gains: GainTable | None = None  # the gain table of ysc.mode = "generic"


@dataclass(frozen=True, slots=True)
class FleetRow:
    """One row of ``fleet.csv`` (:data:`FLEET_COLUMNS`); counts are None on a failed log."""

    log: str
    out: str
    frames: int | None
    cycles: int | None
    interventions: int | None
    peak_reduction_nm: float | None
    faults: int | None
    monitor_trips: int | None
    divergences: int | None
    wall_s: float
    error: str | None
    warning: str | None = None

    @property
    def ok(self) -> bool:
        """True when the log was replayed."""
        return self.error is None

    def cells(self) -> list[str | int | float]:
        """Return the CSV cells, in the order of :data:`FLEET_COLUMNS` (empty for None)."""
        values = (self.log, self.out, self.frames, self.cycles, self.interventions,
                  self.peak_reduction_nm, self.faults, self.monitor_trips, self.divergences,
                  round(self.wall_s, 3), self.warning, self.error)
        return ["" if v is None else v for v in values]


def is_log_name(path: Path) -> bool:
    """Tell whether the suffix is one of :data:`READERS`, or one of them and ``.gz``."""
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return bool(suffixes) and suffixes[-1].lstrip(".") in READERS


def log_stem(path: Path) -> str:
    """Return the log's name without its format and compression suffixes (``a.log.gz``: a)."""
    name = path.name
    for _ in range(2):
        stem, dot, suffix = name.rpartition(".")
        if dot and stem and (suffix.lower() in READERS or suffix.lower() == "gz"):
            name = stem
    return name


def expand_logs(args: Iterable[str | Path], exclude: Path | None = None) -> list[Path]:
    """Return the log files that ``args`` name, in order, without duplicates.

    An argument that is a directory stands for its log files (:func:`is_log_name`; not
    its subdirectories: use a glob with ``**`` for those), sorted by name; one with glob
    characters (``* ? [``, ``**`` recursive) for the log files it matches, sorted; any
    other for itself (a missing file becomes a failed row, not a crash). The replay's
    own ``replay.csv`` and ``fleet.csv`` under ``exclude`` (the output directory) are
    skipped: their suffix would read as python-can CSV logs on a second run.

    :raises FleetError: for a directory or a glob without any log file
    """
    skip = None if exclude is None else exclude.resolve()
    out: list[Path] = []
    seen: set[Path] = set()
    for arg in args:
        text = str(arg)
        path = Path(text)
        if path.is_dir():
            found = sorted(f for f in path.iterdir() if f.is_file() and is_log_name(f))
            where = f"{path}: no log files in the directory"
        elif not path.exists() and _GLOB_CHARS.intersection(text):
            found = sorted(Path(m) for m in glob.glob(text, recursive=True)  # noqa: PTH207 - any pattern, absolute too
                           if Path(m).is_file() and is_log_name(Path(m)))
            where = f"{text}: no log files match"
        else:
            found, where = [path], ""
        if skip is not None:
            found = [f for f in found
                     if not (f.name in _OUTPUT_FILES and f.resolve().is_relative_to(skip))]
        if not found:
            msg = f"{where} (suffixes {', '.join('.' + s for s in READERS)}, optionally .gz)"
            raise FleetError(msg)
        for f in found:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                out.append(f)
    return out


def output_names(logs: Sequence[Path]) -> list[str]:
    """Return the output directory name of each log: its stem, numbered ``-1, -2...`` if shared.

    Two logs with one stem (``day1/a.log`` and ``day2/a.log``, or ``a.log`` and
    ``a.asc``) get ``a-1`` and ``a-2``, in input order, so no log overwrites another's
    results.
    """
    stems = [log_stem(p) for p in logs]
    shared = Counter(stems)
    seen: Counter[str] = Counter()
    names = []
    for stem in stems:
        if shared[stem] > 1:
            seen[stem] += 1
            names.append(f"{stem}-{seen[stem]}")
        else:
            names.append(stem)
    return names


def plan(logs: Sequence[Path], out_dir: Path, cfg: GatewayConfig, *, fmt: str | None = None,
         channel: str | None = None, plot: bool = False, compare: bool = False,
         tolerances: dict[str, float | None] | None = None,
         settle_s: float = 0.0, ysc_gains: GainTable | None = None) -> list[FleetTask]:
    """One :class:`FleetTask` per log, writing into ``out_dir / NAME`` (:func:`output_names`)."""
    root = out_dir.resolve()
    return [FleetTask(str(log), str(log.resolve()), str(root / name), cfg, fmt, channel, plot,
                      compare, tolerances, settle_s, ysc_gains)
            for log, name in zip(logs, output_names(logs), strict=True)]


@cache
def _codec() -> Codec:
    # Building the codec compiles the DBC (~0.1 s): once per worker process, not per log.
    return Codec()


def replay_one(task: FleetTask) -> FleetRow:
    """Replay one log as the single-log replay does; return its row (an error row on failure)."""
    start = time.perf_counter()
    try:
        return _replay(task, start)
    except ReplayError as exc:
        error = str(exc)
    except Exception as exc:  # noqa: BLE001 - any failure of one log is that log's row
        error = f"{task.log}: {type(exc).__name__}: {' '.join(str(exc).split())}"
    return failed_row(task, error, time.perf_counter() - start)


def failed_row(task: FleetTask, error: str, wall_s: float = 0.0) -> FleetRow:
    """Return the row of a log that could not be replayed: ``error`` and no counts."""
    return FleetRow(task.log, task.out_dir, None, None, None, None, None, None, None,
                    wall_s, error)


def _replay(task: FleetTask, start: float) -> FleetRow:
    codec = _codec()
    path, out_dir = Path(task.path), Path(task.out_dir)
    messages = open_log(path, task.fmt)
    node = GatewayNode(task.cfg, codec, ysc_gains=task.ysc_gains)
    divergences = None
    with ReplayWriter(out_dir) as writer:
        if not task.compare:
            stats = replay(node, messages, writer, channel=task.channel)
        else:
            with DivergenceWriter(out_dir / "divergences.csv") as div_writer:
                stats, result, _ = replay_compared(
                    node, messages, writer, task.tolerances, codec=codec,
                    channel=task.channel, settle_s=task.settle_s, on_divergence=div_writer)
            divergences = _divergences(task, result)
    if task.channel is not None and stats.other_channel == stats.frames_read:
        seen = ", ".join(sorted(stats.channels)) or "none"
        msg = f"{task.log}: no frames on channel {task.channel!r} (channels in the log: {seen})"
        raise ReplayError(msg)
    if task.plot and importlib.util.find_spec("matplotlib") is not None:
        from gateway.replay.plot import plot_replay  # noqa: PLC0415 - matplotlib only when plotting

        plot_replay(writer.csv_path, out_dir / "replay.png", path.name)
    findings = writer.findings
    peaks = [iv.peak_nm for iv in findings.interventions
             if iv.name == "asr" and not math.isnan(iv.peak_nm)]
    return FleetRow(
        log=task.log, out=task.out_dir, frames=stats.frames_read, cycles=stats.cycles,
        interventions=len(findings.interventions),
        peak_reduction_nm=max(peaks) if peaks else None,
        faults=sum(findings.faults_raised.values()),
        monitor_trips=sum(findings.monitor_trips.values()),
        divergences=divergences, wall_s=time.perf_counter() - start, error=None,
        warning=messages.truncated)


def _divergences(task: FleetTask, result: CompareResult) -> int:
    # The single-log replay's rules: nothing to compare with, or nothing compared, is no
    # regression result at all, so the log fails rather than passing with 0.
    if result.recorded == 0:
        msg = (f"{task.log}: --compare: the log holds no gateway frames (sender GW in the "
               "DBC) to compare with")
        raise ReplayError(msg)
    if result.paired == 0 and result.divergences == 0:
        msg = (f"{task.log}: --compare: no frame compared: the replayed gateway never left "
               "INIT (or --settle is longer than the log)")
        raise ReplayError(msg)
    return result.divergences


OnRow = Callable[[int, FleetRow], None]


def run_fleet(tasks: Sequence[FleetTask], *, jobs: int = 1, scheduler: str | None = None,
              on_row: OnRow | None = None,
              connect_timeout_s: float = CONNECT_TIMEOUT_S) -> list[FleetRow]:
    """Run every task; call ``on_row(index, row)`` as each finishes; return rows in input order.

    ``scheduler`` (a Dask scheduler address, e.g. ``tcp://10.0.0.5:8786``) wins over
    ``jobs``; ``jobs=1`` runs in this process, more on that many worker processes.
    ``connect_timeout_s`` bounds the wait for the scheduler (s).

    :raises FleetError: Dask missing or the scheduler unreachable (before any task ran)
    """
    if jobs < 1:
        msg = f"--jobs must be at least 1, got {jobs}"
        raise FleetError(msg)
    rows: list[FleetRow | None] = [None] * len(tasks)

    def done(index: int, row: FleetRow) -> None:
        rows[index] = row
        if on_row is not None:
            on_row(index, row)

    if scheduler is not None:
        _run_dask(tasks, scheduler, done, connect_timeout_s)
    elif jobs == 1 or len(tasks) <= 1:
        for index, task in enumerate(tasks):
            done(index, replay_one(task))
    else:
        _run_processes(tasks, jobs, done)
    return [row if row is not None else failed_row(task, f"{task.log}: no result")
            for row, task in zip(rows, tasks, strict=True)]


def _run_processes(tasks: Sequence[FleetTask], jobs: int, done: OnRow) -> None:
    # forkserver: workers fork from a clean server that has imported the replay once, so
    # they start fast and inherit no threads or open files of the caller (fork would).
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    context = multiprocessing.get_context(method)
    if method == "forkserver":
        context.set_forkserver_preload([__name__])
    with ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=context) as pool:
        futures: dict[Future[FleetRow], int] = {
            pool.submit(replay_one, task): i for i, task in enumerate(tasks)}
        for future in as_completed(futures):
            index = futures[future]
            done(index, _result(future, tasks[index]))


def _result(future: Any, task: FleetTask) -> FleetRow:
    try:
        row = future.result()
    except Exception as exc:  # noqa: BLE001 - a worker that died is that log's row
        return failed_row(task, f"{task.log}: worker failed: {type(exc).__name__}: "
                                f"{' '.join(str(exc).split())}")
    if not isinstance(row, FleetRow):
        return failed_row(task, f"{task.log}: worker returned {type(row).__name__}")
    return row


def _run_dask(tasks: Sequence[FleetTask], scheduler: str, done: OnRow,
              connect_timeout_s: float) -> None:
    distributed = _import_distributed()
    try:
        client = distributed.Client(scheduler, timeout=connect_timeout_s,
                                    set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        msg = f"cannot reach the Dask scheduler at {scheduler}: {type(exc).__name__}: {exc}"
        raise FleetError(msg) from None
    try:
        # pure=False: a log replayed twice is two runs (its file may have changed), and
        # the keys name the log, so the scheduler's dashboard shows which one runs.
        keys = [f"replay-{i}-{Path(t.path).name}" for i, t in enumerate(tasks)]
        futures = client.map(replay_one, list(tasks), key=keys, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        # The client's own loop: it is not the process's default client (set_as_default
        # is off, so a caller's own Dask client stays untouched).
        for future in distributed.as_completed(futures, loop=client.loop):
            i = index[future.key]
            done(i, _result(future, tasks[i]))
    finally:
        client.close()


def _import_distributed() -> Any:
    if importlib.util.find_spec("distributed") is None:
        msg = f"--scheduler needs Dask distributed: {FLEET_EXTRA_HINT}"
        raise FleetError(msg)
    import distributed  # noqa: PLC0415 - the optional fleet extra, only for --scheduler

    return distributed


def write_fleet_csv(path: Path, rows: Iterable[FleetRow]) -> Path:
    """Write ``fleet.csv`` (header :data:`FLEET_COLUMN_NAMES`, one row per log); return it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(FLEET_COLUMN_NAMES)
        writer.writerows(row.cells() for row in rows)
    return path


def fleet_reference_markdown() -> str:
    """Render the docs table of the ``fleet.csv`` columns: name, unit, meaning."""
    lines = ["| column | unit | meaning |", "|---|---|---|"]
    lines.extend(f"| `{c.name}` | {c.unit} | {c.meaning} |" for c in FLEET_COLUMNS)
    return "\n".join(lines)

