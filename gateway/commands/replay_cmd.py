"""``asr-gateway replay LOG...``: recorded CAN logs through the gateway node, offline.

Each log goes through the same :class:`~gateway.node.GatewayNode` as the service, in log
time on the node's 10 ms grid (:mod:`gateway.replay.run`). Writes ``replay.csv`` and
``events.jsonl`` (:mod:`gateway.replay.outputs`), ``replay.png`` when matplotlib is
installed (:mod:`gateway.replay.plot`), and prints a summary per log. ``--compare``
diffs the recomputed gateway frames against those recorded in the log
(:mod:`gateway.replay.compare`); ``--onto CHANNEL`` plays the log onto a bus instead
(:mod:`gateway.replay.onto`).

Exit status:

* 0: every log was replayed (and, with ``--compare``, matched within tolerance), or
  played onto the bus to its end. A truncated log is replayed up to where it ends,
  with a warning on stderr, and counts as replayed.
* 1: ``--compare`` found divergences beyond tolerance in at least one log (every log
  is still replayed), or compared no frame at all.
* 2: a usage or configuration error, a bus that cannot be opened, or a log that cannot
  be read (missing, a directory, empty, corrupt, unknown format) or holds no gateway
  frames to compare: one line naming the file; the logs after it are not replayed.
* 130: stopped by Ctrl-C (SIGINT); the outputs written so far are closed, a bus is shut
  down, and a line says how far it got.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Final

import can
from pydantic import ValidationError

from gateway.commands.extras import missing_sim_modules
from gateway.commands.replay_fleet import add_fleet_arguments, run_fleet_command, wants_fleet
from gateway.commands.ysc_table import load_ysc_gains
from gateway.config import CanConfig, ConfigError, GatewayConfig, load_config
from gateway.core.ysc.gains import GainTable
from gateway.node import GatewayNode
from gateway.replay.compare import (
    CompareResult,
    DivergenceWriter,
    InterventionSummary,
    RecordedIntervention,
    intervention_table,
    parse_tolerances,
    replay_compared,
)
from gateway.replay.fleet import log_stem
from gateway.replay.onto import MAX_GAP_S, PARTNERS, PlayStats, play, sender_ids
from gateway.replay.outputs import ReplayWriter, summary_text
from gateway.replay.progress import LogProgress
from gateway.replay.run import READERS, LogMessages, ReplayError, open_log, replay
from gateway.transport.bus import BusOpenError, open_bus
from gateway.wire.codec import Codec
from gateway.wire.frames import BrakeRequest

EXIT_OK: Final = 0
EXIT_DIVERGED: Final = 1
EXIT_USAGE: Final = 2
EXIT_INTERRUPTED: Final = 130  # 128 + SIGINT, as a shell reports a Ctrl-C
DEFAULT_OUT: Final = Path("build/replay")
PROG: Final = "asr-gateway replay"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser(
        "replay",
        help="replay recorded CAN logs through the gateway node offline, or onto a bus",
        description=(
            "Replay CAN logs (candump -L .log, Vector .asc/.blf, PCAN .trc, python-can "
            ".csv/.db, ASAM .mf4 with asammdf; NAME.SUFFIX.gz for the text formats and "
            "BLF) through the same gateway node as the service, in log time on its 10 ms "
            "grid. Writes replay.csv (one row per cycle) and events.jsonl to the output "
            "directory, replay.png when matplotlib is installed, and prints a summary. "
            "--compare diffs the recomputed gateway frames against the recorded ones; "
            "--onto plays the log onto a bus instead. Exit 0 when done, 1 when --compare "
            "found divergences, 2 on a usage or configuration error or a log that cannot "
            "be read, 130 on Ctrl-C."
        ),
    )
    p.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="the log files")
    p.add_argument("--config", type=Path, default=None,
                   help="gateway configuration file (default: built-in defaults)")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default build/replay/LOG_STEM; with several "
                        "logs, DIR/LOG_STEM each)")
    p.add_argument("--format", choices=tuple(READERS), default=None,
                   help="the log format, overriding the file suffix")
    p.add_argument("--channel", default=None,
                   help="replay only the frames of this bus channel (e.g. can0 for "
                        "candump, 0 for the first ASC/BLF channel); default: every "
                        "channel. Frames the log records without a channel are kept.")
    p.add_argument("--no-plot", action="store_true", help="write no replay.png")
    p.add_argument("--quiet", action="store_true",
                   help="no progress bar and nothing on stdout; warnings, errors and "
                        "divergences still go to stderr, the exit status tells the rest")
    g = p.add_argument_group("regression diff (--compare)")
    g.add_argument("--compare", action="store_true",
                   help="diff the recomputed gateway frames against those recorded in the "
                        "log; divergences beyond tolerance go to DIR/divergences.csv and "
                        "exit 1")
    g.add_argument("--tolerance", action="append", default=[], metavar="SIGNAL=VALUE",
                   help="tolerance of one gateway signal in its unit, or 'skip' (default "
                        "one LSB; counters, CRCs, CycleTimeMax and CycleOverruns are "
                        "skipped); repeatable")
    g.add_argument("--settle", type=float, default=0.0, metavar="S",
                   help="compare only from S seconds after the first cycle (a log that "
                        "starts mid-run; default 0: from the first cycle the replayed "
                        "gateway is out of INIT)")
    o = p.add_argument_group("playback onto a bus (--onto)")
    o.add_argument("--onto", default=None, metavar="CHANNEL",
                   help="play the logs onto this bus channel with their recorded timing "
                        "instead of replaying them (udp_loopback: a multicast group such "
                        "as 239.74.163.2; socketcan: vcan0)")
    o.add_argument("--interface", choices=("udp_loopback", "virtual", "socketcan"),
                   default="udp_loopback", help="python-can interface (default udp_loopback, "
                                                "which stays on this machine)")
    o.add_argument("--port", type=int, default=CanConfig().port,
                   help="UDP port of the udp_loopback bus (default %(default)s)")
    o.add_argument("--only", default=None, metavar="LIST",
                   help=f"send only these senders' frames, comma-separated "
                        f"({', '.join(PARTNERS)}; e.g. esp,vcu,inv: the partner side)")
    o.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="play X log seconds per second (default 1: the recorded timing)")
    add_fleet_arguments(p)
    p.set_defaults(func=run)


def _err(text: str) -> None:
    print(f"{PROG}: {text}", file=sys.stderr)


def _onto_problem(args: argparse.Namespace) -> str | None:
    clashes = [flag for flag, set_ in (
        ("--compare", args.compare), ("--config", args.config is not None),
        ("--out", args.out is not None), ("--tolerance", args.tolerance),
        ("--settle", args.settle), ("--jobs", args.jobs is not None),
        ("--scheduler", args.scheduler is not None)) if set_]
    if clashes:
        return f"{clashes[0]} does not go with --onto (the log is played, not replayed)"
    if not (math.isfinite(args.speed) and args.speed > 0.0):
        return f"--speed must be a positive number, got {args.speed!r}"
    return None


def _usage_problem(args: argparse.Namespace) -> str | None:
    if args.onto is not None:
        return _onto_problem(args)
    needs_onto = [flag for flag, set_ in (("--only", args.only is not None),
                                          ("--speed", args.speed != 1.0)) if set_]
    if needs_onto:
        return f"{needs_onto[0]} needs --onto"
    if not args.compare and (args.tolerance or args.settle):
        return "--tolerance and --settle need --compare"
    bad_settle = not (math.isfinite(args.settle) and args.settle >= 0.0)
    return f"--settle must be a number of seconds >= 0, got {args.settle!r}" if bad_settle else None


def run(args: argparse.Namespace) -> int:
    """Replay (or play onto a bus) every log of ``args``; return the exit code."""
    problem = _usage_problem(args)
    if problem is not None:
        _err(problem)
        return EXIT_USAGE
    progress = LogProgress(enabled=not args.quiet and sys.stderr.isatty())
    try:
        with progress:
            if args.onto is not None:
                return _play_all(args, progress)
            return _replay_all(args, progress)
    except KeyboardInterrupt:
        _err("stopped by Ctrl-C; the outputs written so far are closed")
        return EXIT_INTERRUPTED


def _replay_all(args: argparse.Namespace, progress: LogProgress) -> int:
    try:
        cfg = GatewayConfig() if args.config is None else load_config(args.config)
        ysc_gains = load_ysc_gains(cfg, args.config)
    except ConfigError as exc:
        _err(str(exc))
        return EXIT_USAGE
    if wants_fleet(args):
        return run_fleet_command(args, cfg, ysc_gains)
    codec = Codec()
    try:
        tolerances = parse_tolerances(args.tolerance, codec) if args.compare else {}
    except ValueError as exc:
        _err(str(exc))
        return EXIT_USAGE
    logs: list[Path] = args.logs
    status = EXIT_OK
    for log in logs:
        if args.out is None:
            out_dir = DEFAULT_OUT / log_stem(log)
        else:
            out_dir = args.out if len(logs) == 1 else args.out / log_stem(log)
        code = _replay_one(args, log, out_dir, cfg=cfg, codec=codec, tolerances=tolerances,
                           progress=progress, ysc_gains=ysc_gains)
        if code == EXIT_USAGE:
            return code
        status = max(status, code)
    return status


def _replay_one(args: argparse.Namespace, log: Path, out_dir: Path, *, cfg: GatewayConfig,
                codec: Codec, tolerances: dict[str, float | None],
                progress: LogProgress, ysc_gains: GainTable | None = None) -> int:
    quiet: bool = args.quiet
    try:
        messages = open_log(log, args.format)
        node = GatewayNode(cfg, codec, ysc_gains=ysc_gains)
        stream: Iterator[can.Message] = progress.track(messages, log.name, messages.fraction)
        with ReplayWriter(out_dir) as writer:
            if not args.compare:
                stats = replay(node, stream, writer, channel=args.channel)
            else:
                with DivergenceWriter(out_dir / "divergences.csv") as div_writer:
                    stats, result, recorded_iv = replay_compared(
                        node, stream, writer, tolerances, codec=codec, channel=args.channel,
                        settle_s=args.settle, on_divergence=div_writer)
    except ReplayError as exc:
        _err(str(exc))
        return EXIT_USAGE
    stats.truncated = messages.truncated
    if args.channel is not None and stats.other_channel == stats.frames_read:
        seen = ", ".join(sorted(stats.channels)) or "none"
        _err(f"{log}: no frames on channel {args.channel!r} (channels in the log: {seen})")
        return EXIT_USAGE
    if stats.truncated is not None:
        _err(f"warning: {stats.truncated}")
    if not quiet:
        print(summary_text(log, stats, writer.findings, codec))
        print(f"  wrote {writer.csv_path} and {writer.events_path}")
    code = EXIT_OK
    if args.compare:
        code = _compare_report(log, result, recorded_iv, writer, out_dir, cfg_name=(
            str(args.config) if args.config is not None else "built-in defaults"),
            quiet=quiet, brake_frame=(None if cfg.ysc.mode == "generic"
                                      else codec.message_name(BrakeRequest)))
        if code == EXIT_USAGE:
            return code
    if not args.no_plot:
        _plot(writer.csv_path, out_dir / "replay.png", log.name, quiet=quiet)
    return code


def _compare_report(log: Path, result: CompareResult, recorded_iv: list[RecordedIntervention],
                    writer: ReplayWriter, out_dir: Path, *, cfg_name: str, quiet: bool,
                    brake_frame: str | None = None) -> int:
    """Print the comparison; ``brake_frame``: the brake request's name when not in generic mode."""
    csv_path = out_dir / "divergences.csv"
    if result.recorded == 0:
        _err(f"{log}: --compare: the log holds no gateway frames (sender GW in the DBC) "
             "to compare with")
        return EXIT_USAGE
    if result.paired == 0 and result.divergences == 0:
        _err(f"{log}: --compare: no frame compared: the replayed gateway never left INIT "
             "(or --settle is longer than the log)")
        return EXIT_DIVERGED
    if not quiet:
        print(f"  compare: {result.paired} frame pairs compared, {result.warmup} frames of "
              f"warm-up skipped, {result.divergences} divergences beyond tolerance")
        new = [InterventionSummary(i.name, i.start_s, i.duration_s, i.peak_nm)
               for i in writer.findings.interventions]
        old = [InterventionSummary(i.name, i.start_s, i.duration_s, i.peak_nm)
               for i in recorded_iv]
        print(f"  interventions: recorded gateway vs this replay ({cfg_name}):")
        print("\n".join("    " + line for line in intervention_table(old, new).splitlines()))
    if result.first is None:
        if not quiet:
            print(f"  wrote {csv_path} (no divergences)")
        return EXIT_OK
    per = ", ".join(f"{k} x{c}" for k, c in result.per_signal.most_common())
    _err(f"{log}: {result.divergences} divergences beyond tolerance; first: "
         f"{result.first.describe()}")
    _err(f"{log}: divergences per signal: {per}; all in {csv_path}")
    if brake_frame is not None and result.per_signal.get(f"{brake_frame} (missing)"):
        # The usual cause: a drive recorded in generic mode, replayed with the defaults.
        _err(f"{log}: the log holds {brake_frame} frames, which the gateway sends only with "
             f'ysc.mode = "generic" ({cfg_name} has another mode): replay with the '
             "configuration it was recorded with, and its gain table")
    return EXIT_DIVERGED


def _plot(csv_path: Path, png_path: Path, title: str, *, quiet: bool) -> None:
    missing = missing_sim_modules()
    if missing:
        # The plot is a convenience: without the extra the replay's results still stand.
        if not quiet:
            print(f"  no {png_path.name}: needs the simulation extra: pip install "
                  f"'asr-gateway[sim]' (missing: {', '.join(missing)})")
        return
    from gateway.replay.plot import plot_replay  # noqa: PLC0415 - matplotlib only when plotting

    plot_replay(csv_path, png_path, title)
    if not quiet:
        print(f"  wrote {png_path}")


def _play_all(args: argparse.Namespace, progress: LogProgress) -> int:
    try:
        only = None if args.only is None else sender_ids(args.only.split(","))
        bus_cfg = CanConfig(interface=args.interface, channel=args.onto, port=args.port)
    except ValueError as exc:  # pydantic's ValidationError is one
        _err(_one_line(exc))
        return EXIT_USAGE
    try:
        bus = open_bus(bus_cfg)
    except BusOpenError as exc:
        _err(str(exc))
        return EXIT_USAGE
    where = f"{args.interface} {args.onto}" + (
        f":{args.port}" if args.interface == "udp_loopback" else "")
    try:
        for log in args.logs:
            try:
                messages: LogMessages = open_log(log, args.format)
                stats = play(progress.track(messages, log.name, messages.fraction), bus,
                             only=only, channel=args.channel, speed=args.speed,
                             max_gap_s=MAX_GAP_S)
            except ReplayError as exc:
                _err(str(exc))
                return EXIT_USAGE
            if messages.truncated is not None:
                _err(f"warning: {messages.truncated}")
            if stats.interrupted:
                _err(f"{log}: stopped by Ctrl-C after {_played(stats)}")
                return EXIT_INTERRUPTED
            if not args.quiet:
                print(f"{log}: played {_played(stats)} onto {where} at speed {args.speed:g}")
    finally:
        bus.shutdown()
    return EXIT_OK


def _played(stats: PlayStats) -> str:
    refused = f", {stats.send_errors} refused by the bus" if stats.send_errors else ""
    return (f"{stats.sent} frames, {stats.played_s:.3f} s of log ({stats.skipped} frames "
            f"not selected{refused})")


def _one_line(exc: ValueError) -> str:
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        field = ".".join(str(p) for p in first["loc"]) or "bus"
        return f"--onto: {field}: {first['msg']}"
    return str(exc)
