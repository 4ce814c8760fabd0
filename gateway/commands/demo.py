"""``asr-gateway demo`` (``make demo``): gateway and simulated vehicle as two processes.

``asr-gateway demo --out build/demo``, a mu-split launch:

1. writes a gateway configuration for the embedded default bus (udp_loopback) on a
   demo-only multicast group and port;
2. for each of "with ASR" and "without ASR" (``--no-asr``: the gateway never gets
   the ESP's requests), starts ``asr-gateway run`` and ``asr-gateway vehicle
   --scenario launch-split-mu`` as separate processes. The vehicle waits for the
   gateway, drives the launch in real time and exits. The gateway is then stopped
   with SIGTERM (it ramps the torque down and exits 0);
3. prints a comparison table (drive-wheel slip, acceleration, verdict, deadline
   statistics) and writes a comparison plot next to each run's trace, summary and
   plots.

No hardware, no root. Exit 0 when both runs completed and both processes stopped
cleanly, 1 otherwise, 2 when the ``sim`` extra is not installed. A failed criterion is a
result to show, not a demo failure.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.commands.extras import require_sim_extra

DEMO_GROUP = "239.74.163.9"  # administratively scoped, confined to lo by udp_loopback
DEMO_PORT = 43199  # not the default 43113: a demo next to a running gateway stays apart
SCENARIO = "launch-split-mu"
GATEWAY_STOP_TIMEOUT_S = 10.0  # the gateway's graceful stop takes at most about 2 s
VEHICLE_TIMEOUT_S = 60.0  # the launch takes about 5 s of real time after the connect
EXIT_OK = 0
EXIT_FAILED = 1


@dataclass(frozen=True, slots=True)
class Mode:
    """One run of the comparison."""

    label: str
    directory: str
    vehicle_args: tuple[str, ...]


MODES = (
    Mode("with ASR", "with-asr", ()),
    Mode("without ASR (--no-asr)", "without-asr", ("--no-asr",)),
)


def write_config(path: Path, group: str, port: int) -> Path:
    """Write the demo's gateway configuration: the udp_loopback bus, JSON logs."""
    path.write_text(
        "# Written by asr-gateway demo: the embedded default bus on a demo-only group.\n"
        f'[can]\ninterface = "udp_loopback"\nchannel = "{group}"\nport = {port}\n\n'
        '[logging]\nlevel = "info"\nformat = "json"\n',
        encoding="utf-8",
    )
    return path


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "gateway.cli", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # The demo's gateway is not a systemd service, whatever the shell it runs in.
    env.pop("NOTIFY_SOCKET", None)
    env.pop("WATCHDOG_USEC", None)
    return env


def run_mode(mode: Mode, config: Path, out_dir: Path) -> tuple[int | None, int | None, str]:
    """Run one mode; return (gateway exit, vehicle exit, problem text or "")."""
    run_dir = out_dir / mode.directory
    run_dir.mkdir(parents=True, exist_ok=True)
    with (run_dir / "gateway.log").open("w", encoding="utf-8") as gw_log, \
            (run_dir / "vehicle.log").open("w", encoding="utf-8") as v_log:
        # Fixed argv: this interpreter running the project's own CLI.
        gateway = subprocess.Popen(_cli("run", "--config", str(config)),  # noqa: S603
                                   stdout=gw_log, stderr=subprocess.STDOUT, env=_env())
        problem = ""
        vehicle_rc: int | None = None
        try:
            vehicle = subprocess.Popen(  # noqa: S603 - fixed argv, as above
                _cli("vehicle", "--config", str(config), "--scenario", SCENARIO,
                     "--out", str(run_dir), *mode.vehicle_args),
                stdout=v_log, stderr=subprocess.STDOUT, env=_env())
            try:
                vehicle_rc = vehicle.wait(timeout=VEHICLE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                vehicle.send_signal(signal.SIGTERM)
                vehicle_rc = vehicle.wait(timeout=GATEWAY_STOP_TIMEOUT_S)
                problem = f"the vehicle did not finish within {VEHICLE_TIMEOUT_S:g} s"
        finally:
            gateway.send_signal(signal.SIGTERM)
            try:
                gateway_rc: int | None = gateway.wait(timeout=GATEWAY_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                gateway.kill()
                gateway.wait()
                gateway_rc = None
                problem = problem or "the gateway did not stop after SIGTERM"
    if not problem and gateway_rc != 0:
        problem = f"the gateway exited with {gateway_rc} (see {run_dir / 'gateway.log'})"
    if not problem and vehicle_rc not in (0, 1):
        problem = f"the vehicle exited with {vehicle_rc} (see {run_dir / 'vehicle.log'})"
    return gateway_rc, vehicle_rc, problem


def _criterion(summary: dict[str, Any], prefix: str) -> dict[str, Any]:
    for c in summary["criteria"]:
        if str(c["name"]).startswith(prefix):
            return dict(c)
    return {}


def comparison_table(rows: Sequence[tuple[str, dict[str, Any]]]) -> str:
    """Format the demo's table: one line per mode from its summary.json."""
    header = ("run", "peak slip >0.5 s", "mean slip", "mean accel 0-30", "share of max",
              "result", "missed deadlines", "stalls")
    lines = [header]
    for label, s in rows:
        slip = _criterion(s, "peak drive-wheel slip")
        accel = _criterion(s, "mean acceleration")
        pacing = s.get("run", {}).get("pacing", {})
        peak = "-" if slip.get("measured") is None else f"{slip['measured']:.1f} %"
        mean = str(slip.get("note", "-")).removeprefix("mean ")
        a = "-" if accel.get("measured") is None else f"{accel['measured']:.2f} m/s^2"
        share = str(accel.get("note", "-")).split(" of ")[0]
        lines.append((label, peak, mean, a, share, "PASS" if s.get("passed") else "FAIL",
                      str(pacing.get("missed_deadlines", "-")), str(pacing.get("stalls", "-"))))
    widths = [max(len(r[i]) for r in lines) for i in range(len(header))]
    out = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
           for r in lines]
    out.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(out)


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("build/demo"),
                        help="output directory (default: build/demo)")
    parser.add_argument("--group", default=DEMO_GROUP, help="udp_loopback multicast group")
    parser.add_argument("--port", type=int, default=DEMO_PORT, help="udp_loopback port")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``demo`` subcommand."""
    p = sub.add_parser("demo", help="closed-loop demo: gateway and simulated vehicle processes",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(p)
    p.set_defaults(func=run)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo from ``python -m gateway.commands.demo``; see the module docstring."""
    parser = argparse.ArgumentParser(prog="python -m gateway.commands.demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_arguments(parser)
    return run(parser.parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """Run both modes, print the comparison and write the plots: 0 when both completed."""
    if (missing := require_sim_extra("demo")) is not None:
        return missing
    out_dir: Path = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    config = write_config(out_dir / "demo-gateway.toml", args.group, args.port)
    print(f"demo: gateway and vehicle on udp_loopback {args.group}:{args.port}, "
          f"scenario {SCENARIO}, output in {out_dir}", flush=True)
    rows: list[tuple[str, dict[str, Any]]] = []
    problems: list[str] = []
    for mode in MODES:
        start = time.monotonic()
        print(f"demo: {mode.label}: starting asr-gateway run and asr-gateway vehicle",
              flush=True)
        gateway_rc, vehicle_rc, problem = run_mode(mode, config, out_dir)
        took = time.monotonic() - start
        print(f"demo: {mode.label}: vehicle exit {vehicle_rc}, gateway exit {gateway_rc} "
              f"after SIGTERM, {took:.1f} s", flush=True)
        summary_path = out_dir / mode.directory / "summary.json"
        if problem or not summary_path.is_file():
            problems.append(f"{mode.label}: {problem or 'no summary.json written'}")
            continue
        rows.append((mode.label, json.loads(summary_path.read_text(encoding="utf-8"))))
    if rows:
        print()
        print(comparison_table(rows))
    if len(rows) == len(MODES):
        from gateway.sim.plots import plot_launch_comparison  # noqa: PLC0415
        from gateway.sim.trace import read_csv  # noqa: PLC0415

        traces = [(m.label, read_csv(out_dir / m.directory / "trace.csv")) for m in MODES]
        path = plot_launch_comparison(traces, out_dir, f"{SCENARIO}: with and without the "
                                      "gateway honouring ASR (real time, two processes)")
        print(f"\ndemo: wrote {path} and per-run trace.csv, summary.json, launch.png in "
              f"{', '.join(str(out_dir / m.directory) for m in MODES)}")
    for p in problems:
        print(f"demo: {p}", file=sys.stderr)
    return EXIT_OK if not problems else EXIT_FAILED


if __name__ == "__main__":
    sys.exit(main())
