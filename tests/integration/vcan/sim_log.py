"""A candump ``-L`` log of ESP, VCU and inverter frames, recorded from the simulation.

Two closed-loop runs of the vehicle with the gateway node in the loop, as
:func:`gateway.sim.run.offline.run_offline` runs them, with every frame the vehicle's
ECUs send recorded at its send time: ``msr-low-mu`` (cruise, then the lift-off on ice
that makes the ESP ask for MSR) and then ``launch-split-mu`` (a launch on split µ that
makes it ask for an ASR reduction), after :data:`SEGMENT_GAP_S` of silence. In the
launch the inverter falls silent for :data:`INVERTER_SILENT_S` (a partner timeout) and
comes back. One transmitter encodes them all, so the alive counters run on across the
two runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import can

from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.sim.ecus.vehicle import ECU_CYCLE_STEPS, PHYSICS_DT_S, SimVehicle
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import DEFAULT_GATEWAY_PHASE_S
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.frames import Frame, InverterElectrical, InverterStatus

MSR_RUN_S = 3.0  # 1.5 s cruise (the scenario's settle) and 1.5 s of the lift-off
LAUNCH_RUN_S = 3.0  # 0.5 s settle, the launch with its ASR reduction
# Silence between the two runs: every partner times out and the gateway ramps to its
# safe state, so that no cycle of the gateway mixes frames of the two vehicles (the
# end of a coast and a standstill) and the launch starts from a clean recovery.
SEGMENT_GAP_S = 0.3
# The inverter's frames are left out from this time of the launch run on (s), for this
# long: far beyond its receive timeout (a few cycles), so the gateway reports it lost.
INVERTER_SILENT_FROM_S = 2.2
INVERTER_SILENT_S = 0.3


@dataclass(frozen=True)
class Segment:
    """One recorded run: scenario, length (s), and a window with no inverter frames."""

    scenario: str
    duration_s: float
    silent_from_s: float | None = None
    silent_s: float = 0.0


SEGMENTS = (Segment("msr-low-mu", MSR_RUN_S),
            Segment("launch-split-mu", LAUNCH_RUN_S, INVERTER_SILENT_FROM_S,
                    INVERTER_SILENT_S))


def record(segment: Segment, cfg: GatewayConfig) -> list[tuple[float, Frame]]:
    """The vehicle's frames of one closed-loop run (send time s from the run's start)."""
    params = default_vehicle_params()
    setup = SCENARIOS[segment.scenario].setup(ScenarioOptions(), params)
    codec = Codec()
    vehicle = SimVehicle(params, cfg.speed_torque_map, setup)
    node = GatewayNode(cfg, codec)
    v_tx, v_rx = Transmitter(codec), Receiver(codec)
    phase = round(DEFAULT_GATEWAY_PHASE_S / PHYSICS_DT_S) % ECU_CYCLE_STEPS
    out: list[tuple[float, Frame]] = []
    k = cycle = 0
    while k * PHYSICS_DT_S < segment.duration_s:
        vehicle.step(k * PHYSICS_DT_S)
        k += 1
        now_s = k * PHYSICS_DT_S
        slot = k % ECU_CYCLE_STEPS
        if slot == 0:
            for frame in vehicle.ecu_cycle(now_s):
                out.append((now_s, frame))
                if isinstance(frame, node.receives):
                    msg = v_tx.encode(frame)
                    for sent in node.on_message(msg, now_s).frames:
                        vehicle.receive(v_rx.receive(sent), now_s)
        if slot == phase:
            for sent in node.cycle(now_s, cycle).frames:
                vehicle.receive(v_rx.receive(sent), now_s)
            cycle += 1
    return out


def write_log(path: Path, cfg: GatewayConfig | None = None, *, start_s: float = 0.0) -> Path:
    """Write the log of :data:`SEGMENTS` to ``path`` (candump -L, channel vcan0)."""
    cfg = cfg or GatewayConfig()
    tx = Transmitter(Codec())
    offset = start_s
    with can.CanutilsLogWriter(str(path), channel="vcan0") as writer:
        for segment in SEGMENTS:
            frames = record(segment, cfg)
            for t_s, frame in frames:
                if (segment.silent_from_s is not None
                        and isinstance(frame, InverterStatus | InverterElectrical)
                        and segment.silent_from_s <= t_s
                        < segment.silent_from_s + segment.silent_s):
                    continue
                msg = tx.encode(frame)
                msg.timestamp = offset + t_s
                msg.channel = "vcan0"
                writer.on_message_received(msg)
            offset += frames[-1][0] + SEGMENT_GAP_S
    return path
