"""``asr-gateway replay LOG...``: recorded CAN logs through the gateway node, offline.

Each log goes through the same :class:`~gateway.node.GatewayNode` as the service, in log
time on the node's 10 ms grid (:mod:`gateway.replay.run`). Writes ``replay.csv`` and
``events.jsonl`` (:mod:`gateway.replay.outputs`), ``replay.png`` when matplotlib is
installed (:mod:`gateway.replay.plot`), and prints a summary per log.

Exit status: 0 when every log was replayed, 2 for a usage or configuration error or a
log that cannot be read (missing, a directory, empty, corrupt, unknown format): one line
naming the file, and the logs after it are not replayed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gateway.commands.extras import missing_sim_modules
from gateway.config import ConfigError, GatewayConfig, load_config
from gateway.node import GatewayNode
from gateway.replay.outputs import ReplayWriter, summary_text
from gateway.replay.run import READERS, ReplayError, open_log, replay
from gateway.wire.codec import Codec

EXIT_OK = 0
EXIT_USAGE = 2
DEFAULT_OUT = Path("build/replay")


def log_stem(path: Path) -> str:
    """Return the log's name without its format and compression suffixes (``a.log.gz``: a)."""
    name = path.name
    for _ in range(2):
        stem, dot, suffix = name.rpartition(".")
        if dot and stem and (suffix.lower() in READERS or suffix.lower() == "gz"):
            name = stem
    return name


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``replay`` subcommand."""
    p = sub.add_parser(
        "replay",
        help="replay recorded CAN logs through the gateway node offline",
        description=(
            "Replay CAN logs (candump -L .log, Vector .asc/.blf, PCAN .trc, python-can "
            ".csv/.db, ASAM .mf4 with asammdf; NAME.SUFFIX.gz for the text formats and "
            "BLF) through the same gateway node as the service, in log time on its 10 ms "
            "grid. Writes replay.csv (one row per cycle) and events.jsonl to the output "
            "directory, replay.png when matplotlib is installed, and prints a summary. "
            "Exit 0 when done, 2 on a usage or configuration error or a log that cannot "
            "be read."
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Replay every log of ``args``; return the exit code."""
    try:
        cfg = GatewayConfig() if args.config is None else load_config(args.config)
    except ConfigError as exc:
        print(f"asr-gateway replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    logs: list[Path] = args.logs
    codec = Codec()
    for log in logs:
        if args.out is None:
            out_dir = DEFAULT_OUT / log_stem(log)
        else:
            out_dir = args.out if len(logs) == 1 else args.out / log_stem(log)
        try:
            messages = open_log(log, args.format)
            node = GatewayNode(cfg, codec)
            with ReplayWriter(out_dir) as writer:
                stats = replay(node, messages, writer, channel=args.channel, codec=codec)
        except ReplayError as exc:
            print(f"asr-gateway replay: {exc}", file=sys.stderr)
            return EXIT_USAGE
        if args.channel is not None and stats.other_channel == stats.frames_read:
            seen = ", ".join(sorted(stats.channels)) or "none"
            print(f"asr-gateway replay: {log}: no frames on channel {args.channel!r} "
                  f"(channels in the log: {seen})", file=sys.stderr)
            return EXIT_USAGE
        print(summary_text(log, stats, writer.findings, codec))
        print(f"  wrote {writer.csv_path} and {writer.events_path}")
        if not args.no_plot:
            _plot(writer.csv_path, out_dir / "replay.png", log.name)
    return EXIT_OK


def _plot(csv_path: Path, png_path: Path, title: str) -> None:
    missing = missing_sim_modules()
    if missing:
        # The plot is a convenience: without the extra the replay's results still stand.
        print(f"  no {png_path.name}: needs the simulation extra: pip install "
              f"'asr-gateway[sim]' (missing: {', '.join(missing)})")
        return
    from gateway.replay.plot import plot_replay  # noqa: PLC0415 - matplotlib only when plotting

    print(f"  wrote {plot_replay(csv_path, png_path, title)}")
