"""``asr-gateway run --config FILE``: the gateway service (the CAN bridge)."""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
from pathlib import Path

from gateway.config import ConfigError, load_config
from gateway.service.logs import configure_logging

EXIT_CONFIG_ERROR = 2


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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Load the configuration (2 with the error on stderr if broken) and serve until stopped."""
    path: Path = args.config
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    configure_logging(cfg.logging.level, cfg.logging.format)
    # Imported here so `asr-gateway --help` and check-config stay fast and light.
    from gateway.service.runner import serve  # noqa: PLC0415

    return asyncio.run(serve(cfg, path, dict(os.environ)))
