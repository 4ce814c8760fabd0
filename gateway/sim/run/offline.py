"""Offline closed loop: the vehicle and the gateway core in one process, faster than real time.

The gateway runs exactly as the service's bridge (:mod:`gateway.service.bridge`) drives
it. The only difference is the bus: frames pass in memory instead of over CAN.

* Every frame crosses the bus as a ``can.Message``: encoded by the sender's
  :class:`~gateway.wire.codec.Transmitter` (alive counter, CRC) and checked and decoded by
  the receiver's :class:`~gateway.wire.codec.Receiver`.
* The gateway receives only the frames the service's acceptance filter lets through
  (:data:`gateway.service.runner.RECEIVED_FRAMES`). The vehicle's other frames
  (ESP_WheelSpeeds, ESP_Dynamics, ESP_Steering) have no receiver in this loop and are
  not encoded at all; the real-time vehicle process sends them on the bus. Each
  received frame goes to
  :meth:`GatewayCore.on_frame`, and a changed inverter command is sent at once, as the
  bridge's rx task does.
* Every 10 ms :meth:`GatewayCore.tick`, then GW_InverterCommand, GW_TorqueFeedback and
  GW_TorqueLimits; GW_Diagnostics every 100 ms (the bridge's cyclic task).
* The core is built as :func:`gateway.service.runner.build_bridge` builds it (the DBC
  cycle times of the received frames).

Time: the physics steps at 1 kHz. The vehicle's ECUs send at the 10 ms boundaries. The
gateway's 10 ms grid is offset by ``gateway_phase_s`` (half a cycle by default): the
expected phase between two free-running ECU clocks.

``--no-asr`` (``ScenarioOptions.asr = False``): the ESP's ``ASR`` frames do not reach
the gateway, as if its receive path for them were cut. The gateway then cannot honour
any request. It reports no acknowledge, and the ESP goes to its degraded state
(brake-only traction control).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from gateway.config import GatewayConfig
from gateway.core import CoreOutput, GatewayCore
from gateway.service.runner import RECEIVED_FRAMES, receive_ids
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
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.frames import (
    AsrRequest,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
)

DEFAULT_GATEWAY_PHASE_S = 0.005
# GW_Diagnostics.CycleTimeMax in the offline loop: the schedule is exact.
OFFLINE_CYCLE_TIME_MS = 10.0


class InMemoryGateway:
    """The gateway core with the bridge's receive and send rules, on an in-memory bus."""

    def __init__(self, cfg: GatewayConfig, codec: Codec) -> None:
        cycle_times_s = {codec.message_name(t): (codec.cycle_time_ms(t) or 10) / 1e3
                         for t in RECEIVED_FRAMES}
        self.core = GatewayCore(cfg, cycle_times_s)
        self._codec = codec
        self._rx = Receiver(codec)
        self._tx = Transmitter(codec)
        self._accept = frozenset(receive_ids(codec))
        diag_ms = codec.cycle_time_ms(GatewayDiagnostics) or 100
        cmd_ms = codec.cycle_time_ms(InverterCommand) or 10
        self._diag_every = max(1, round(diag_ms / cmd_ms))
        self._last_sent: InverterCommand | None = None
        self._cycles = 0
        self.last_output: CoreOutput | None = None
        self.event_sends = 0

    def on_message(self, msg: can.Message, now_s: float) -> list[can.Message]:
        """Receive one frame from the bus; return the frames sent in reaction."""
        if msg.arbitration_id not in self._accept:
            return []
        out = self.core.on_frame(self._rx.receive(msg), now_s)
        if out is None:
            return []
        self.last_output = out
        if out.inverter_command == self._last_sent:
            return []
        self.event_sends += 1
        return [self._send(out.inverter_command, now_s)]

    def tick(self, now_s: float) -> list[can.Message]:
        """One cyclic step; return the frames of this cycle."""
        out = self.core.tick(now_s)
        self.last_output = out
        sent = [self._send(out.inverter_command, now_s),
                self._send(out.torque_feedback, now_s),
                self._send(out.torque_limits, now_s)]
        if self._cycles % self._diag_every == 0:
            sent.append(self._send(GatewayDiagnostics(
                state=out.gateway_state,
                faults=out.faults,
                cycle_time_max_ms=OFFLINE_CYCLE_TIME_MS,
                cycle_overruns=0,
                rx_error_count=min(out.diagnostics.rx_error_count, 65534),
            ), now_s))
        self._cycles += 1
        return sent

    def _send(self, frame: Frame, now_s: float) -> can.Message:
        msg = self._tx.encode(frame)
        msg.timestamp = now_s
        if isinstance(frame, InverterCommand):
            self._last_sent = frame
        return msg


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
    gateway: InMemoryGateway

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
    gateway_phase_s: float = DEFAULT_GATEWAY_PHASE_S,
    clock: Callable[[], float] = time.perf_counter,
) -> RunResult:
    """Run ``scenario`` closed loop with the gateway core; return the judged result.

    ``clock`` measures the wall time only; the simulation never reads it.
    """
    params = params or default_vehicle_params()
    cfg = cfg or GatewayConfig()
    setup = scenario.setup(options, params)
    codec = Codec()
    vehicle = SimVehicle(params, cfg.speed_torque_map, setup, yaw_controller=yaw_controller)
    gateway = InMemoryGateway(cfg, codec)
    v_tx, v_rx = Transmitter(codec), Receiver(codec)
    trace = TraceRecorder()
    phase = round(gateway_phase_s / PHYSICS_DT_S) % ECU_CYCLE_STEPS

    def deliver(messages: list[can.Message], now_s: float) -> None:
        for msg in messages:
            vehicle.receive(v_rx.receive(msg), now_s)

    start = clock()
    k = 0
    while True:
        vehicle.step(k * PHYSICS_DT_S)
        k += 1
        now_s = k * PHYSICS_DT_S
        slot = k % ECU_CYCLE_STEPS
        if slot == 0:
            for frame in vehicle.ecu_cycle(now_s):
                if not isinstance(frame, RECEIVED_FRAMES):
                    continue  # no receiver on the in-memory bus
                if not options.asr and isinstance(frame, AsrRequest):
                    continue  # --no-asr: the gateway never gets the ESP's requests
                msg = v_tx.encode(frame)
                msg.timestamp = now_s
                deliver(gateway.on_message(msg, now_s), now_s)
            if vehicle.scenario_time(now_s) >= 0.0:
                trace.append(vehicle.trace_row(now_s))
                if vehicle.finished(now_s):
                    break
        if slot == phase:
            deliver(gateway.tick(now_s), now_s)
    wall = clock() - start
    criteria = scenario.evaluate(trace.arrays(), setup, params)
    return RunResult(scenario, setup, trace, criteria, k * PHYSICS_DT_S, wall, k, vehicle,
                     gateway)
