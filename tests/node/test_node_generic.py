"""The node in ``ysc.mode = "generic"``: sensor frames in, GW_BrakeRequest out, ceiling applied."""

from __future__ import annotations

import itertools

import can
import pytest

from gateway.config import GatewayConfig, YscConfig
from gateway.core.events import CoreEvent, EventKind
from gateway.core.ysc.gains import GainTableError
from gateway.core.ysc.lqr_design import design_gain_table
from gateway.node import GatewayNode
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    BrakeRequest,
    DriveDirection,
    EspDynamics,
    EspSteering,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
    WheelSpeeds,
)
from tests.core.rig import NO_REQUEST

CODEC = Codec()
YSC = YscConfig(mode="generic", gain_table_file="ysc-gains.json")
CFG = GatewayConfig(ysc=YSC)
GAINS = design_gain_table(YSC)
PERIOD_S = 0.01
BRAKE_ID = CODEC.frame_id(BrakeRequest)
CMD_ID = CODEC.frame_id(InverterCommand)
SPEED_KPH = 80.0
DEMAND_NM = 120.0


class Vehicle:
    """ESP (requests and sensors), VCU and an inverter that follows the command."""

    def __init__(self) -> None:
        self.tx = Transmitter(CODEC)
        self.actual_nm = 0.0
        self.yaw_rate_dps = 0.0
        self.swa_deg = 0.0
        self.sensors = True

    def frames(self, t: float) -> list[can.Message]:
        frames: list[Frame] = [
            NO_REQUEST,
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=DEMAND_NM, accelerator_pedal_pct=40.0),
            InverterStatus(InverterState.RUNNING, 4000.0, self.actual_nm,
                           self.actual_nm / 0.65, 0),
            InverterElectrical(380.0, 20.0, 60.0, 50.0, 100.0),
        ]
        if self.sensors:
            frames += [
                WheelSpeeds(SPEED_KPH, SPEED_KPH, SPEED_KPH, SPEED_KPH),
                EspDynamics(brake_active=False, yaw_rate_dps=self.yaw_rate_dps,
                            lat_accel_mps2=0.0, long_accel_mps2=0.0, brake_pressure_bar=0.0),
                EspSteering(steering_wheel_angle_deg=self.swa_deg, steering_wheel_speed_dps=0.0),
            ]
        out = []
        for frame in frames:
            msg = self.tx.encode(frame)
            msg.timestamp = t
            out.append(msg)
        return out


def _run(node: GatewayNode, vehicle: Vehicle, cycles: int, first: int = 0,
         events: list[CoreEvent] | None = None,
         ) -> list[tuple[InverterCommand, BrakeRequest | None]]:
    """Cycles with the vehicle's frames 5 ms after each; (command, brake request) per cycle.

    ``events`` collects the events of the cycles' outputs.
    """
    seen = []
    for index in range(first, first + cycles):
        t = index * PERIOD_S
        step = node.cycle(t, index)
        if events is not None and step.output is not None:
            events.extend(step.output.events)
        decoded = [CODEC.decode(m) for m in step.frames]
        frames = [d.frame for d in decoded if isinstance(d, Decoded)]
        cmd = next(f for f in frames if isinstance(f, InverterCommand))
        brakes = [f for f in frames if isinstance(f, BrakeRequest)]
        assert len(brakes) <= 1
        if cmd.enable:
            vehicle.actual_nm = cmd.torque_command_nm
        seen.append((cmd, brakes[0] if brakes else None))
        for msg in vehicle.frames(t + 0.005):
            node.on_message(msg, t + 0.005)
    return seen


def test_generic_mode_accepts_the_sensor_frames_and_needs_a_matching_table() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    names = {CODEC.database.get_message_by_frame_id(i).name for i in node.accepted_ids}
    assert {"ESP_WheelSpeeds", "ESP_Dynamics", "ESP_Steering"} <= names
    with pytest.raises(ValueError, match="gain table"):
        GatewayNode(CFG, CODEC)
    other = GatewayConfig(ysc=YSC.model_copy(update={
        "vehicle": YSC.vehicle.model_copy(update={"mass_kg": 2500.0})}))
    with pytest.raises(GainTableError, match="does not match"):
        GatewayNode(other, CODEC, ysc_gains=GAINS)


def test_straight_driving_sends_an_inactive_request_every_cycle() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    seen = _run(node, Vehicle(), 150)
    assert all(b is not None for _, b in seen)  # GW_BrakeRequest is cyclic
    assert not any(b.active for _, b in seen if b is not None)
    assert seen[-1][0].torque_command_nm == pytest.approx(DEMAND_NM)


def test_a_spinning_vehicle_gets_braked_and_its_torque_cut() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    _run(node, vehicle, 150)
    # Steering straight while the yaw rate is 25 deg/s to the left: an over-rotation that
    # needs a clockwise moment, from a braked RIGHT wheel.
    vehicle.yaw_rate_dps = 25.0
    seen = _run(node, vehicle, 30, first=150)
    active = [b for _, b in seen if b is not None and b.active]
    assert active, "the yaw controller never braked"
    last = active[-1]
    assert last.fr_nm > 0.0 or last.rr_nm > 0.0
    assert last.fl_nm == last.rl_nm == 0.0
    assert min(c.torque_command_nm for c, _ in seen) < DEMAND_NM  # the torque decision


def test_lost_sensor_frames_withdraw_the_service_without_a_torque_step() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    _run(node, vehicle, 150)
    vehicle.yaw_rate_dps = 25.0
    _run(node, vehicle, 30, first=150)
    vehicle.sensors = False
    seen = _run(node, vehicle, 100, first=180)
    last_request = seen[-1][1]
    assert last_request is not None
    assert not last_request.active
    commands = [c.torque_command_nm for c, _ in seen]
    rate = CFG.adaptation.recovery_rate_nm_per_s * PERIOD_S
    assert max(b - a for a, b in itertools.pairwise(commands)) <= rate + 1e-6
    assert commands[-1] == pytest.approx(DEMAND_NM)
    assert node.ysc is not None
    assert not node.ysc.inputs_valid


def test_the_graceful_stop_sends_an_inactive_request() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    _run(node, vehicle, 150)
    vehicle.yaw_rate_dps = 25.0
    _run(node, vehicle, 30, first=150)
    node.request_stop(1.8)
    seen = _run(node, vehicle, 3, first=181)
    assert all(b is not None and not b.active for _, b in seen)


def test_esp_mode_ignores_the_sensor_frames() -> None:
    node = GatewayNode(GatewayConfig(), CODEC)
    vehicle = Vehicle()
    vehicle.yaw_rate_dps = 25.0
    before = node.counters.rx_ignored
    for msg in vehicle.frames(0.005):
        node.on_message(msg, 0.005)
    assert node.counters.rx_ignored - before == 3
    assert node.ysc is None
    assert not any(m.arbitration_id == BRAKE_ID for m in node.cycle(0.01, 1).frames)


def test_a_flood_of_sensor_frames_withdraws_the_yaw_control() -> None:
    """Frames faster than the ESP sends them (a replay, a babbling node): not honoured.

    The flooded stream counts as lost, as after a timeout: the brake request goes out
    inactive although the flood claims a yaw rate that would brake, and it stays so until
    the sender's own rate is back for the recovery time.
    """
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    _run(node, vehicle, 150)
    hostile = Transmitter(CODEC)
    spin = EspDynamics(brake_active=False, yaw_rate_dps=40.0, lat_accel_mps2=0.0,
                       long_accel_mps2=0.0, brake_pressure_bar=0.0)
    seen: list[DecodeResult] = []
    for index in range(150, 170):
        t = index * PERIOD_S
        step = node.cycle(t, index)
        seen.extend(CODEC.decode(m) for m in step.frames if m.arbitration_id == BRAKE_ID)
        for msg in vehicle.frames(t + 0.005):
            node.on_message(msg, t + 0.005)
        for k in range(5):  # five extra frames per cycle, each with a valid CRC and counter
            msg = hostile.encode(spin)
            msg.timestamp = t + 0.006 + k * 0.0005
            node.on_message(msg, msg.timestamp)
    requests = [d.frame for d in seen if isinstance(d, Decoded)]
    assert len(requests) == 20
    assert not any(isinstance(f, BrakeRequest) and f.active for f in requests)
    assert node.ysc is not None
    assert node.ysc.channels["ESP_Dynamics"].flooded


def test_an_intervention_is_reported_with_its_peak_moment_and_wheels() -> None:
    """INTERVENTION_STARTED and _ENDED named ysc, as ASR and MSR ones are reported."""
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    events: list[CoreEvent] = []
    _run(node, vehicle, 150, events=events)
    assert not [e for e in events if e.name == "ysc"]
    vehicle.yaw_rate_dps = 25.0
    _run(node, vehicle, 30, first=150, events=events)
    vehicle.yaw_rate_dps = 0.0
    _run(node, vehicle, 100, first=180, events=events)
    ysc = [e for e in events if e.name == "ysc"]
    assert [e.kind for e in ysc] == [EventKind.INTERVENTION_STARTED,
                                     EventKind.INTERVENTION_ENDED]
    start, end = ysc
    assert 1.5 <= start.time_s <= 1.55  # the first cycle after the spin began
    assert end.duration_s == pytest.approx(end.time_s - start.time_s)
    assert end.peak_nm > 1000.0  # |M| of a 25 deg/s error at 22 m/s
    assert "braked FR" in end.detail or "braked RR" in end.detail
    assert "FL" not in end.detail
    assert "RL" not in end.detail


def test_an_intervention_ended_by_lost_inputs_says_so() -> None:
    node = GatewayNode(CFG, CODEC, ysc_gains=GAINS)
    vehicle = Vehicle()
    events: list[CoreEvent] = []
    _run(node, vehicle, 150)
    vehicle.yaw_rate_dps = 25.0
    _run(node, vehicle, 30, first=150, events=events)
    vehicle.sensors = False
    _run(node, vehicle, 10, first=180, events=events)
    end = [e for e in events if e.name == "ysc" and e.kind is EventKind.INTERVENTION_ENDED]
    assert len(end) == 1
    assert end[0].detail.endswith("ended: inputs lost")
