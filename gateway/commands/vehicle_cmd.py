"""``asr-gateway vehicle --config FILE``: the simulated vehicle in real time on the CAN bus.

Physics, ESP/ASR ECU, VCU and inverter run at 1 kHz with frames at the DBC cycle times,
against a separately running ``asr-gateway run`` on the configured bus. Exit status:
0 when every judged criterion passed (or the run was stopped by SIGTERM/SIGINT, then
reported as partial), 1 when a criterion failed, 2 for a usage, configuration or bus
error or when the ``sim`` extra is not installed, 3 when the gateway did not answer.
"""

from __future__ import annotations

import argparse
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from gateway.commands.extras import require_sim_extra
from gateway.commands.sim_cmd import SCENARIO_NAMES, add_scenario_options, load_gateway_config
from gateway.config import ConfigError, GatewayConfig

if TYPE_CHECKING:  # the simulation is imported only when the command runs
    from gateway.sim.ecus.yaw_hook import YawController
    from gateway.sim.params import VehicleParams
    from gateway.sim.run.realtime import RealtimeResult
    from gateway.sim.scenarios.base import Scenario, ScenarioOptions
    from gateway.transport.logfile import BusLog

EXIT_PASS = 0
EXIT_CRITERION_FAILED = 1
EXIT_USAGE = 2
EXIT_NO_GATEWAY = 3
DEFAULT_SCENARIO = "launch-split-mu"


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``vehicle`` subcommand."""
    p = sub.add_parser(
        "vehicle",
        help="run the simulated vehicle in real time against a running gateway",
        description=(
            "Run the vehicle process (physics at 1 kHz, ESP/ASR ECU, VCU, inverter) on the "
            "configured CAN bus in real time, talking to a separately running "
            "'asr-gateway run' with the same bus settings. Waits for the gateway, runs the "
            "scenario, prints its criteria, results and the deadline statistics, and "
            "writes trace.csv, summary.json and plots when --out is given. Needs the sim "
            "extra (numpy, matplotlib)."
        ),
    )
    p.add_argument("--config", type=Path, required=True,
                   help="the gateway configuration file (its [can] section is the bus)")
    p.add_argument("--scenario", choices=SCENARIO_NAMES, default=DEFAULT_SCENARIO,
                   help=f"the scenario to drive (default {DEFAULT_SCENARIO})")
    p.add_argument("--duration-s", type=float, default=None,
                   help="stop after this much scenario time (default: when it ends)")
    p.add_argument("--out", type=Path, default=None,
                   help="write trace.csv, summary.json and plots here")
    p.add_argument("--connect-timeout-s", type=float, default=10.0,
                   help="how long to wait for the gateway's frames (default 10 s)")
    p.add_argument("--no-plots", action="store_true", help="write no PNG files")
    p.add_argument("--bus-log", type=Path, default=None, metavar="FILE",
                   help="record every frame the vehicle sends (as Rx: the gateway's partners) "
                        "and every gateway frame it receives (as Tx), stamped from the start "
                        "of the connect phase, in the format of the suffix: .log (candump -L), "
                        ".asc, .blf, .trc, .csv, .db, .mf4; .log.gz, .asc.gz, .trc.gz, .csv.gz")
    p.add_argument("--ysc", choices=("none", "esp"), default="none",
                   help="esp: the simulated production ESP runs its own yaw stability control "
                        "(brakes and ASR torque requests through the gateway); none: no yaw "
                        "control in the ESP (default). For the gateway's own controller set "
                        "ysc.mode = \"generic\" in the gateway's configuration: the ESP "
                        "executes the GW_BrakeRequest it sends either way")
    add_scenario_options(p)
    p.set_defaults(func=run)


@dataclass(frozen=True, slots=True)
class _Prepared:
    cfg: GatewayConfig
    params: VehicleParams
    scenario: Scenario
    options: ScenarioOptions
    text: list[str]
    yaw_controller: YawController | None


def _prepare(args: argparse.Namespace) -> _Prepared | int:
    """Load configuration, parameters and scenario options; an exit code when bad."""
    from gateway.sim.scenarios import SCENARIOS  # noqa: PLC0415
    from gateway.sim.scenarios.base import ScenarioError  # noqa: PLC0415
    from gateway.sim.scenarios.runner_support import (  # noqa: PLC0415
        load_params,
        options_from_args,
        resolve_swd_a,
    )
    from gateway.sim.ysc_setup import controller_setup  # noqa: PLC0415

    if args.duration_s is not None and not args.duration_s > 0.0:
        print(f"--duration-s must be positive, got {args.duration_s}", file=sys.stderr)
        return EXIT_USAGE
    try:
        cfg = load_gateway_config(args.config)
        params = load_params(args.params)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_USAGE
    scenario = SCENARIOS[args.scenario]
    try:
        options = resolve_swd_a(scenario.name, options_from_args(args), params, cfg,
                                report=print)
        setup = scenario.setup(options, params)
    except ScenarioError as exc:
        print(f"asr-gateway vehicle --scenario {args.scenario}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    yaw = controller_setup(args.ysc, params, cfg).yaw_controller
    return _Prepared(cfg, params, scenario, options, scenario.criteria_text(setup, params), yaw)


def _report(args: argparse.Namespace, prep: _Prepared, result: RealtimeResult) -> int:
    """Print the results and deadline statistics, write the outputs, return the exit code."""
    from gateway.sim.run.realtime import MISSED_TOLERANCE_S  # noqa: PLC0415
    from gateway.sim.scenarios.base import all_passed  # noqa: PLC0415
    from gateway.sim.scenarios.report import results_table, write_outputs  # noqa: PLC0415

    st = result.stats
    print()
    print(results_table(result.criteria))
    partial = result.stopped_early
    passed = all_passed(result.criteria)
    verdict = "PARTIAL (not judged)" if partial else ("PASS" if passed else "FAIL")
    print(f"\n{prep.scenario.name}: {verdict}; {result.sim_time_s:.2f} s simulated in "
          f"{result.wall_time_s:.2f} s wall, {st.steps} physics steps, "
          f"{st.missed_deadlines} missed deadlines (> {MISSED_TOLERANCE_S * 1e3:g} ms "
          f"late), max lateness {st.max_lateness_s * 1e3:.2f} ms, {st.frames_sent} frames "
          f"sent, {st.frames_received} received ({st.rx_errors} rejected)", flush=True)
    if args.out is not None:
        cfg = prep.cfg
        run_info: dict[str, object] = {
            "mode": "realtime",
            "bus": f"{cfg.can.interface} {cfg.can.channel}",
            "asr_honoured": prep.options.asr,
            "sim_time_s": round(result.sim_time_s, 4),
            "wall_time_s": round(result.wall_time_s, 4),
            "stopped_early": partial,
            "pacing": st.to_json(),
        }
        written = write_outputs(args.out, result.setup, prep.scenario.title,
                                criteria=result.criteria, criteria_text=prep.text,
                                trace=result.trace, params=prep.params, run=run_info,
                                plots=not args.no_plots)
        print("wrote " + ", ".join(str(p) for p in written))
    return EXIT_PASS if partial or passed else EXIT_CRITERION_FAILED


def run(args: argparse.Namespace) -> int:
    """Run the vehicle process; see the module docstring for the exit status."""
    if (missing := require_sim_extra("vehicle")) is not None:
        return missing
    from gateway.sim.run.realtime import (  # noqa: PLC0415
        GatewayNotFoundError,
        receive_ids,
        run_realtime,
    )
    from gateway.transport.bus import BusOpenError, open_bus  # noqa: PLC0415
    from gateway.wire.codec import Codec  # noqa: PLC0415

    prep = _prepare(args)
    if isinstance(prep, int):
        return prep
    stop = {"requested": False}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        del frame
        stop["requested"] = True
        print(f"vehicle: {signal.Signals(signum).name}, stopping", flush=True)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    cfg = prep.cfg
    bus_log = _start_bus_log(args.bus_log)
    if isinstance(bus_log, int):
        return bus_log
    try:
        bus = open_bus(cfg.can, receive_ids=receive_ids(Codec()))
    except BusOpenError as exc:
        print(str(exc), file=sys.stderr)
        if bus_log is not None:
            bus_log.close()
        return EXIT_USAGE
    where = f":{cfg.can.port}" if cfg.can.interface == "udp_loopback" else ""
    print(f"vehicle: {prep.scenario.name} on {cfg.can.interface} {cfg.can.channel}{where}, "
          "waiting for the gateway", flush=True)
    for line in prep.text:
        print(f"  {line}")
    try:
        result = run_realtime(bus, prep.scenario, prep.options, params=prep.params, cfg=cfg,
                              duration_s=args.duration_s,
                              connect_timeout_s=args.connect_timeout_s,
                              stop_requested=lambda: stop["requested"], bus_log=bus_log,
                              yaw_controller=prep.yaw_controller)
    except GatewayNotFoundError as exc:
        print(f"vehicle: {exc}", file=sys.stderr)
        return EXIT_NO_GATEWAY
    finally:
        bus.shutdown()
        if bus_log is not None:
            bus_log.close()
            print(f"vehicle: bus log {bus_log.path}")
    return _report(args, prep, result)


def _start_bus_log(path: Path | None) -> BusLog | int | None:
    """Open the ``--bus-log`` writer (None without one); EXIT_USAGE when it cannot be."""
    if path is None:
        return None
    from gateway.transport.logfile import BusLog, LogFileError  # noqa: PLC0415

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return BusLog(path)
    except (LogFileError, OSError) as exc:
        print(f"asr-gateway vehicle: --bus-log: {exc}", file=sys.stderr)
        return EXIT_USAGE
