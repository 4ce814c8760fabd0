"""Offline closed loop: the vehicle and the gateway node in one process, faster than real time.

The gateway is the same :class:`~gateway.node.GatewayNode` the service's bridge
(:mod:`gateway.service.bridge`) runs, with every frame rule. The only difference is the
bus: frames pass in memory instead of over CAN, and the loop's clock is the simulation's.

* Every frame crosses the bus as a ``can.Message``: encoded by the sender's
  :class:`~gateway.wire.codec.Transmitter` (alive counter, CRC) and checked and decoded by
  the receiver's :class:`~gateway.wire.codec.Receiver`.
* The gateway node is the only receiver on the in-memory bus, so the bus carries the
  frames it receives (:attr:`GatewayNode.receives`, from the DBC's receivers) to
  :meth:`GatewayNode.on_message`. The vehicle's other frames (ESP_WheelSpeeds,
  ESP_Dynamics, ESP_Steering: the VCU inside the vehicle model receives them) are not
  encoded at all, which keeps three encodes per cycle out of a loop that must run
  faster than real time; the real-time vehicle process sends them on the bus. What the
  node sends in reaction (a changed inverter command) reaches the vehicle at once.
* Every 10 ms :meth:`GatewayNode.cycle`: GW_InverterCommand, GW_TorqueFeedback and
  GW_TorqueLimits, GW_Diagnostics on its 100 ms grid.

Time: the physics steps at 1 kHz. The vehicle's ECUs send at the 10 ms boundaries. The
gateway's 10 ms grid is offset by ``gateway_phase_s`` (half a cycle by default): the
expected phase between two free-running ECU clocks.

``--no-asr`` (``ScenarioOptions.asr = False``): the ESP's ``ASR`` frames do not reach
the gateway, as if its receive path for them were cut. The gateway then cannot honour
any request. It reports no acknowledge, and the ESP goes to its degraded state
(brake-only traction control).

Recording (``bus_log``, ``asr-gateway sim --bus-log FILE``): every frame of the closed
loop goes to a :class:`~gateway.transport.logfile.BusLog` at the simulation's time (s from
the start of the run, settle phase included): the partner frames the gateway receives
(as received, ``Rx``), the vehicle's other frames (encoded for the log only, as the
real-time vehicle process sends them on its bus) and every frame the gateway sends
(``Tx``), in the order they cross. Under ``--no-asr`` the ESP's ``ASR`` frames are not on
the gateway's bus and not in the log, so a replay of the log sees what the gateway saw.

:func:`run_frames` is the open-loop form: a fixed, timed frame sequence (a recorded log,
a test's script) through a node, with the cycles on its grid.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import can

from gateway.config import GatewayConfig
from gateway.core.ysc.controller import YscOutput
from gateway.core.ysc.gains import GainTable
from gateway.node import GatewayNode, run_on_grid
from gateway.sim.ecus.vehicle import ECU_CYCLE_STEPS, PHYSICS_DT_S, SimVehicle
from gateway.sim.ecus.yaw_hook import YawController
from gateway.sim.params import VehicleParams, default_vehicle_params
from gateway.sim.scenarios.base import (
    Criterion,
    Scenario,
    ScenarioOptions,
    ScenarioSetup,
    all_passed,
)
from gateway.sim.trace import TraceRecorder
from gateway.transport.logfile import BusLog
from gateway.wire.codec import Codec, EncodeError, Receiver, Transmitter
from gateway.wire.frames import AsrRequest

DEFAULT_GATEWAY_PHASE_S = 0.005


@dataclass(frozen=True, slots=True)
class RunResult:
    """A finished run: its set-up, trace, criteria and timing."""

    scenario: Scenario
    setup: ScenarioSetup
    trace: TraceRecorder
    criteria: list[Criterion]
    sim_time_s: float  # simulated time including the settle phase
    wall_time_s: float
    physics_steps: int
    vehicle: SimVehicle
    gateway: GatewayNode
    # Vehicle frames left out of the bus log: outside their DBC range (never a gateway frame)
    bus_log_skipped: int = 0

    @property
    def passed(self) -> bool:
        """Every judged criterion passed."""
        return all_passed(self.criteria)

    @property
    def realtime_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0.0 else float("inf")


def run_offline(
    scenario: Scenario,
    options: ScenarioOptions,
    *,
    params: VehicleParams | None = None,
    cfg: GatewayConfig | None = None,
    yaw_controller: YawController | None = None,
    ysc_gains: GainTable | None = None,
    gateway_phase_s: float = DEFAULT_GATEWAY_PHASE_S,
    clock: Callable[[], float] = time.perf_counter,
    bus_log: BusLog | None = None,
    duration_s: float | None = None,
) -> RunResult:
    """Run ``scenario`` closed loop with the gateway node; return the judged result.

    ``clock`` measures the wall time only; the simulation never reads it. ``bus_log``
    records every frame (see the module notes); the caller closes it. ``duration_s``
    (s of scenario time) ends the run early; the criteria then judge the shorter trace.
    ``ysc_gains``: the gain table for ``cfg.ysc.mode = "generic"`` (see
    :mod:`gateway.sim.ysc_setup`).
    """
    params = params or default_vehicle_params()
    cfg = cfg or GatewayConfig()
    setup = scenario.setup(options, params)
    codec = Codec()
    vehicle = SimVehicle(params, cfg.speed_torque_map, setup, yaw_controller=yaw_controller)
    gateway = GatewayNode(cfg, codec, ysc_gains=ysc_gains)
    receives = gateway.receives
    v_tx, v_rx = Transmitter(codec), Receiver(codec)
    trace = TraceRecorder()
    phase = round(gateway_phase_s / PHYSICS_DT_S) % ECU_CYCLE_STEPS

    skipped = 0

    def deliver(messages: Iterable[can.Message], now_s: float) -> None:
        for msg in messages:
            if bus_log is not None:
                bus_log.record(msg, now_s, is_rx=False)
            vehicle.receive(v_rx.receive(msg), now_s)

    start = clock()
    k = 0
    cycle = 0  # the gateway's cycle index: the offline grid never skips one
    while True:
        vehicle.step(k * PHYSICS_DT_S)
        k += 1
        now_s = k * PHYSICS_DT_S
        slot = k % ECU_CYCLE_STEPS
        if slot == 0:
            for frame in vehicle.ecu_cycle(now_s):
                if not isinstance(frame, receives):
                    # No receiver on the in-memory bus: encoded only for the log.
                    if bus_log is not None:
                        try:
                            bus_log.record(v_tx.encode(frame), now_s, is_rx=True)
                        except EncodeError:
                            skipped += 1
                    continue
                if not options.asr and isinstance(frame, AsrRequest):
                    continue  # --no-asr: the gateway never gets the ESP's requests
                msg = v_tx.encode(frame)
                msg.timestamp = now_s
                if bus_log is not None:
                    bus_log.record(msg, now_s, is_rx=True)
                deliver(gateway.on_message(msg, now_s).frames, now_s)
            if vehicle.scenario_time(now_s) >= 0.0:
                trace.append(vehicle.trace_row(now_s, _ysc_output(gateway)))
                if vehicle.finished(now_s):
                    break
                if duration_s is not None and vehicle.scenario_time(now_s) >= duration_s:
                    break
        if slot == phase:
            deliver(gateway.cycle(now_s, cycle).frames, now_s)
            cycle += 1
    wall = clock() - start
    criteria = scenario.evaluate(trace.arrays(), setup, params)
    return RunResult(scenario, setup, trace, criteria, k * PHYSICS_DT_S, wall, k, vehicle,
                     gateway, skipped)


def _ysc_output(gateway: GatewayNode) -> YscOutput | None:
    """Return the gateway's latest yaw controller step (generic mode), for the trace."""
    last = gateway.ysc.last if gateway.ysc is not None else None
    return last.output if last is not None else None


def run_frames(
    node: GatewayNode,
    frames: Iterable[tuple[float, can.Message]],
    *,
    start_s: float,
    end_s: float,
    stop_s: float | None = None,
) -> list[tuple[float, can.Message]]:
    """Run ``node`` open loop on ``frames`` (receive time s, message); return what it sent.

    The node's cycles run on its grid, ``start_s + index * node.period_s``, up to
    ``end_s``; a frame received at or before a cycle's time counts for that cycle (as the
    service's pre-cycle drain does). At ``stop_s`` the graceful stop begins; the run then
    ends with its final cycle. ``frames`` must come in the order of their times.
    Returns (send time s, message) of every frame the node sent, in order.
    """
    return [(event.step.now_s, msg)
            for event in run_on_grid(node, frames, start_s=start_s, end_s=end_s, stop_s=stop_s)
            for msg in event.step.frames]
