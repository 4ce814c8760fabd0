"""``asr-gateway sim SCENARIO``: run a scenario offline, closed loop with the gateway core.

Exit status: 0 when every judged criterion passed, 1 when one failed (the run itself
worked; its result is the failure), 2 for a usage, configuration or parameter error, or
when the ``sim`` extra is not installed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from gateway.commands.extras import require_sim_extra
from gateway.config import ConfigError, GatewayConfig, load_config

if TYPE_CHECKING:
    from gateway.transport.logfile import BusLog

EXIT_PASS = 0
EXIT_CRITERION_FAILED = 1
EXIT_USAGE = 2
# The names of ``gateway.sim.scenarios.SCENARIOS``, for the parsers of ``sim`` and
# ``vehicle``: importing the scenarios needs numpy, and ``--help`` must work on the base
# install. A test holds this list equal to the scenarios' own names.
SCENARIO_NAMES: tuple[str, ...] = (
    "dlc", "launch-low-mu", "launch-split-mu", "msr-low-mu", "sis", "swd")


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
    add_scenario_options(p)
    p.set_defaults(func=run)


def load_gateway_config(path: Path | None) -> GatewayConfig:
    """Load the gateway configuration (defaults without a file); raises ConfigError."""
    return GatewayConfig() if path is None else load_config(path)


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


def run(args: argparse.Namespace) -> int:
    """Run the scenario; see the module docstring for the exit status."""
    if (missing := require_sim_extra("sim")) is not None:
        return missing
    from gateway.sim.run.offline import run_offline  # noqa: PLC0415
    from gateway.sim.scenarios import SCENARIOS  # noqa: PLC0415
    from gateway.sim.scenarios.base import ScenarioError  # noqa: PLC0415
    from gateway.sim.scenarios.report import results_table, write_outputs  # noqa: PLC0415
    from gateway.sim.scenarios.runner_support import (  # noqa: PLC0415
        load_params,
        options_from_args,
        resolve_swd_a,
    )
    from gateway.sim.scenarios.swd import for_direction  # noqa: PLC0415

    try:
        cfg = load_gateway_config(args.config)
        params = load_params(args.params)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_USAGE
    scenario = SCENARIOS[args.scenario]
    out_dir: Path = args.out if args.out != Path("build/sim") else args.out / args.scenario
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
    except ScenarioError as exc:
        print(f"asr-gateway sim {args.scenario}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    text = scenario.criteria_text(setup, params)
    print(f"{scenario.name}: {scenario.title}")
    for line in text:
        print(f"  {line}")
    bus_log = start_bus_log(args)
    if isinstance(bus_log, int):
        return bus_log
    try:
        result = run_offline(scenario, options, params=params, cfg=cfg, bus_log=bus_log)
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
