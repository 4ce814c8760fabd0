"""The ``asr-gateway`` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from gateway import __version__
from gateway.commands import (
    check_config,
    demo,
    map_cmd,
    monitor_cmd,
    replay_cmd,
    run_cmd,
    sim_cmd,
    validate_cmd,
    vehicle_cmd,
    ysc_gains_cmd,
)

# Each subcommand module exposes ``register(subparsers)`` which adds its parser and
# sets ``func``: a callable taking the parsed namespace and returning the exit code.
_COMMANDS: tuple[Callable[[argparse._SubParsersAction[argparse.ArgumentParser]], None], ...] = (
    check_config.register,
    demo.register,
    map_cmd.register,
    monitor_cmd.register,
    replay_cmd.register,
    run_cmd.register,
    sim_cmd.register,
    validate_cmd.register,
    vehicle_cmd.register,
    ysc_gains_cmd.register,
)

EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    """Build the top-level parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="asr-gateway",
        description=(
            "ASR-to-motor torque adaptation gateway for a fully electric vehicle: reads the "
            "production ESP's ASR/MSR engine torque requests from CAN, maps them through the "
            "motor speed-torque map to torque and current commands for the inverter, and "
            "answers the ESP as an engine ECU would."
        ),
        epilog="Run 'asr-gateway COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(title="commands", dest="command", metavar="COMMAND")
    for register in _COMMANDS:
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the arguments, run the chosen subcommand, return its exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] | None = getattr(args, "func", None)
    if func is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    return func(args)


if __name__ == "__main__":
    sys.exit(main())
