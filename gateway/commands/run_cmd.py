"""``asr-gateway run --config FILE``: the gateway service (the CAN bridge).

``--record FILE`` also records the bus traffic (what the service receives and sends) in
rotating files (:mod:`gateway.service.recording`).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import sys
from pathlib import Path

from gateway.commands.ysc_table import load_ysc_gains
from gateway.config import ConfigError, load_config
from gateway.service.logs import configure_logging

EXIT_CONFIG_ERROR = 2
# The recorder's defaults, repeated here so that --help needs no python-can import; a test
# holds them equal to gateway.service.recording's.
DEFAULT_RECORD_MAX_BYTES = 16 * 1024 * 1024
DEFAULT_RECORD_KEEP = 8
SIZE_UNITS = {"": 1, "k": 1024, "m": 1024**2, "g": 1024**3}  # binary units, bytes


def size_arg(text: str) -> int:
    """Parse ``--record-max-bytes``: bytes, or with a binary unit (512k, 16M, 1G)."""
    match = re.fullmatch(r"\s*(\d+)\s*([kKmMgG]?)i?[bB]?\s*", text)
    if match is None:
        msg = f"not a size in bytes: {text!r} (e.g. 16M, 512k, 1048576)"
        raise argparse.ArgumentTypeError(msg)
    return int(match.group(1)) * SIZE_UNITS[match.group(2).lower()]


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``run`` subcommand."""
    p = sub.add_parser(
        "run",
        help="run the gateway service (the asyncio CAN bridge)",
        description=(
            "Run the gateway: read the ESP's ASR/MSR requests, the VCU demand and the "
            "inverter status from CAN, send the inverter command and the ESP feedback every "
            "10 ms. Under systemd (Type=notify) it reports READY, STATUS and watchdog pings. "
            "SIGTERM or SIGINT ramps the torque to a safe value and exits 0; a broken "
            "configuration exits 2."
        ),
    )
    p.add_argument("--config", type=Path, required=True,
                   help="the TOML configuration file, e.g. /etc/asr-gateway/gateway.toml")
    p.add_argument("--record", type=Path, default=None, metavar="FILE",
                   help="also record every frame the service receives (Rx) and sends (Tx), "
                        "with wall-clock timestamps, in FILE: .log (candump -L), .asc, .blf "
                        "or .csv. A full file is renamed STEM_<date>T<time>_#NNN.SUFFIX and a "
                        "new one begun; only the --record-keep newest are kept. A write "
                        "error (a full disk) is logged once and ends the recording, never "
                        "the control")
    p.add_argument("--record-max-bytes", type=size_arg, default=DEFAULT_RECORD_MAX_BYTES,
                   metavar="SIZE",
                   help="size at which the recording file rotates: bytes or 512k, 16M, 1G "
                        "(default 16M)")
    p.add_argument("--record-keep", type=int, default=DEFAULT_RECORD_KEEP, metavar="N",
                   help="rotated files kept besides the open one; older ones are deleted, so "
                        "the recording takes at most about (N + 1) x SIZE of disk (default 8)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the configuration (2 with the error on stderr if broken) and serve until stopped."""
    path: Path = args.config
    try:
        cfg = load_config(path)
        ysc_gains = load_ysc_gains(cfg, path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    configure_logging(cfg.logging.level, cfg.logging.format)
    # Imported here so `asr-gateway --help` and check-config stay fast and light.
    from gateway.service.recording import RecordingError, RecordingOptions  # noqa: PLC0415
    from gateway.service.runner import serve  # noqa: PLC0415

    recording = None
    if args.record is not None:
        try:
            recording = RecordingOptions(args.record, max_bytes=args.record_max_bytes,
                                         keep=args.record_keep)
        except RecordingError as exc:
            print(f"asr-gateway run: {exc}", file=sys.stderr)
            return EXIT_CONFIG_ERROR
    return asyncio.run(serve(cfg, path, dict(os.environ), recording, ysc_gains=ysc_gains))
