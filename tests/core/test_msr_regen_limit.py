"""A negative MSR floor over the bus: the gateway limits regeneration to it, and no more.

The frames cross the codec as on the vehicle (Transmitter -> Receiver, E2E checked), so
the signed MSR_Torque signal, its CRC and the core's handling are judged together.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace

from gateway.config import GatewayConfig
from gateway.core import CoreOutput, GatewayCore
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    InterventionState,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

CYCLE_S = 0.01
CODEC = Codec()
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)
COAST_REGEN_NM = -116.0  # full regeneration at 50 km/h (4,100 rpm, 50 kW charge limit)
SPEED_RPM = 4100.0


@dataclass
class Loop:
    """The core fed over the codec every 10 ms; the inverter applies the last command."""

    request: AsrRequest = NO_REQUEST
    core: GatewayCore = field(default_factory=lambda: GatewayCore(GatewayConfig()))
    tx: Transmitter = field(default_factory=lambda: Transmitter(CODEC))
    rx: Receiver = field(default_factory=lambda: Receiver(CODEC))
    t: float = 0.0
    actual_nm: float = 0.0
    outputs: list[CoreOutput] = field(default_factory=list)

    def cycle(self) -> CoreOutput:
        self.t += CYCLE_S
        frames: list[Frame] = [
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=COAST_REGEN_NM, accelerator_pedal_pct=0.0),
            InverterStatus(InverterState.RUNNING, SPEED_RPM, self.actual_nm,
                           self.actual_nm / 0.65, 0),
            InverterElectrical(380.0, -20.0, 60.0, 50.0, 100.0),
            self.request,
        ]
        for frame in frames:
            msg = self.tx.encode(frame)
            msg.timestamp = self.t
            result = self.rx.receive(msg)
            assert isinstance(result, Decoded), result
            self.core.on_frame(result, self.t)
        out = self.core.tick(self.t)
        self.actual_nm = out.inverter_command.torque_command_nm
        self.outputs.append(out)
        return out

    def run(self, seconds: float) -> list[CoreOutput]:
        return [self.cycle() for _ in range(round(seconds / CYCLE_S))]


def test_negative_msr_floor_limits_regeneration_to_it() -> None:
    """MSR -12 % of the reference: the command is that floor, acknowledged, no monitor trip."""
    loop = Loop()
    loop.run(1.0)  # start-up and the slew to the full coast regeneration
    assert loop.outputs[-1].inverter_command.torque_command_nm == COAST_REGEN_NM
    loop.request = replace(NO_REQUEST, msr_request=True, msr_torque_pct=-12.109375)
    outs = loop.run(1.0)
    ref = outs[-1].torque_limits.reference_torque_nm
    floor_nm = -12.109375 / 100.0 * ref
    assert COAST_REGEN_NM < floor_nm < 0.0  # a partial regeneration limit
    for out in outs[1:]:  # the first cycle still carries the frame's way in
        assert abs(out.inverter_command.torque_command_nm - floor_nm) < 0.3
    final = outs[-1]
    assert final.torque_feedback.msr_ack
    assert final.torque_feedback.intervention_state is InterventionState.INCREASE
    assert not final.faults.monitor_trip


def test_regeneration_returns_as_a_ramp_after_a_negative_floor() -> None:
    """When MSR ends the regeneration comes back at the recovery rate, never as a step."""
    loop = Loop()
    loop.run(1.0)
    loop.request = replace(NO_REQUEST, msr_request=True, msr_torque_pct=-12.109375)
    held = loop.run(0.5)[-1].inverter_command.torque_command_nm
    loop.request = NO_REQUEST
    outs = loop.run(1.0)
    rate = GatewayConfig().adaptation.recovery_rate_nm_per_s
    commands = [held] + [o.inverter_command.torque_command_nm for o in outs]
    steps = [a - b for a, b in itertools.pairwise(commands)]
    assert max(steps) <= rate * CYCLE_S + 1e-9  # regen deepens no faster than the ramp
    assert commands[-1] == COAST_REGEN_NM
    assert not outs[-1].faults.monitor_trip


def test_an_asr_request_that_replaces_msr_brings_regeneration_back_as_a_ramp() -> None:
    """MSR held regeneration at 0 Nm; an ASR request takes its place in the next frame.

    The reduction acts at once (the ceiling caps the torque), but the regeneration MSR
    held back fades in at the recovery rate, not as a step of drag torque, and the
    monitor, which expects that ramp, stays quiet.
    """
    loop = Loop()
    loop.run(1.0)
    loop.request = replace(NO_REQUEST, msr_request=True, msr_torque_pct=0.0)
    held = loop.run(0.3)[-1].inverter_command.torque_command_nm
    assert held == 0.0
    loop.request = replace(NO_REQUEST, asr_request=True, esp_intervention_active=True,
                           torque_reduction_fast_pct=0.0, torque_reduct_slow_pct=0.0)
    outs = loop.run(0.6)
    rate = GatewayConfig().adaptation.recovery_rate_nm_per_s
    commands = [held] + [o.inverter_command.torque_command_nm for o in outs]
    steps = [a - b for a, b in itertools.pairwise(commands)]
    assert max(steps) <= rate * CYCLE_S + 1e-9  # regen deepens no faster than the ramp
    assert max(commands) <= 0.0  # never above the 0 % ASR ceiling
    assert commands[-1] == COAST_REGEN_NM
    assert not any(o.faults.monitor_trip for o in outs)
