"""The simulated inverter ECU: command in (E2E-checked), torque out, status reported."""

from __future__ import annotations

import pytest

from gateway.sim.ecus.inverter_ecu import (
    COMMAND_TIMEOUT_S,
    FAULT_COMMAND_TIMEOUT,
    TIMEOUT_RAMP_NM_PER_S,
    InverterEcu,
    limit_to_power_flow,
)
from gateway.sim.models.inverter_model import InverterModel
from gateway.sim.params import default_vehicle_params
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import InverterCommand, InverterMode, InverterState

DT = 0.001
SPEED_RADPS = 200.0  # about 1,900 rpm


def ecu() -> InverterEcu:
    p = default_vehicle_params()
    model = InverterModel(p.motor, p.inverter, p.battery, p.speed_torque_map)
    return InverterEcu(model, p.motor)


def command(torque: float, *, enable: bool = True, mode: InverterMode = InverterMode.TORQUE,
            motoring: float = 260.0, regen: float = 200.0) -> InverterCommand:
    return InverterCommand(mode, enable, torque, torque / 0.65, 0.0, motoring, regen)


def run(inv: InverterEcu, start_s: float, steps: int) -> float:
    """Step the ECU and its model; return the last torque."""
    torque = 0.0
    for i in range(steps):
        now = start_s + i * DT
        request = inv.torque_request(now, DT)
        torque = inv.model.step(request, SPEED_RADPS, DT)
        inv.after_step(DT, SPEED_RADPS)
    return torque


def send(inv: InverterEcu, frame: InverterCommand, now_s: float,
         tx: Transmitter, rx: Receiver) -> None:
    msg = tx.encode(frame)
    msg.timestamp = now_s
    inv.receive(rx.receive(msg), now_s)


def test_consumes_an_e2e_command_and_produces_the_torque() -> None:
    """An encoded GW_InverterCommand of 120 Nm yields 120 Nm within 20 ms."""
    codec = Codec()
    tx, rx = Transmitter(codec), Receiver(codec)
    inv = ecu()
    send(inv, command(120.0), 0.0, tx, rx)
    torque = run(inv, 0.0, 20)
    assert torque == pytest.approx(120.0, abs=1.0)
    assert inv.state(0.02) is InverterState.RUNNING


def test_command_is_clipped_to_its_own_limits() -> None:
    """TorqueCommand above MotoringTorqueLimit gives the limit, not the command."""
    inv = ecu()
    inv.receive(Decoded("GW_InverterCommand", 256, command(200.0, motoring=80.0), 0, 0.0), 0.0)
    assert inv.torque_request(0.0, DT) == pytest.approx(80.0)
    inv.receive(Decoded("GW_InverterCommand", 256, command(-150.0, regen=30.0), 1, 0.0), 0.0)
    assert inv.torque_request(0.001, DT) == pytest.approx(-30.0)


def test_standby_or_disabled_means_zero_torque_and_ready() -> None:
    """Mode standby or InverterEnable = 0: no torque, state READY."""
    inv = ecu()
    inv.receive(Decoded("GW_InverterCommand", 256,
                        command(100.0, mode=InverterMode.STANDBY), 0, 0.0), 0.0)
    assert inv.torque_request(0.0, DT) == 0.0
    assert inv.state(0.0) is InverterState.READY
    inv.receive(Decoded("GW_InverterCommand", 256, command(100.0, enable=False), 1, 0.0), 0.0)
    assert inv.torque_request(0.0, DT) == 0.0


def test_lost_commands_ramp_the_torque_down_and_report_a_fault() -> None:
    """No command for longer than the timeout: ramp at 500 Nm/s, fault code 0x10, READY."""
    inv = ecu()
    inv.receive(Decoded("GW_InverterCommand", 256, command(200.0), 0, 0.0), 0.0)
    run(inv, 0.0, 40)
    t_lost = COMMAND_TIMEOUT_S + 0.01
    first = inv.torque_request(t_lost, DT)
    assert first == pytest.approx(200.0 - TIMEOUT_RAMP_NM_PER_S * DT)  # a ramp, not a step
    status, _ = inv.cycle(t_lost)
    assert status.fault_code == FAULT_COMMAND_TIMEOUT
    assert status.state is InverterState.READY
    for i in range(1, 500):
        last = inv.torque_request(t_lost + i * DT, DT)
    assert last == 0.0


def test_status_frames_are_e2e_valid_and_carry_the_model_values() -> None:
    """INV_Status and INV_Electrical pass the receiver's checks with the model's values."""
    codec = Codec()
    tx, rx = Transmitter(codec), Receiver(codec)
    inv = ecu()
    send(inv, command(150.0), 0.0, tx, rx)
    run(inv, 0.0, 30)
    status, electrical = inv.cycle(0.03)
    for frame in (status, electrical):
        result = rx.receive(tx.encode(frame))
        assert isinstance(result, Decoded), result
    assert status.actual_torque_nm == pytest.approx(inv.model.torque_nm, abs=0.25)
    assert status.iq_actual_a == pytest.approx(inv.model.iq_a, abs=0.5)
    assert status.motor_speed_rpm == pytest.approx(SPEED_RADPS * 60 / 6.283185307, abs=1.0)
    assert electrical.dc_current_a > 0.0  # motoring draws from the battery
    assert electrical.torque_available_pct == 100.0


def test_winding_temperature_rises_with_current() -> None:
    """Copper losses heat the winding model; no current, no rise."""
    temps = []
    for torque in (0.0, 250.0):
        inv = ecu()
        for k in range(200):  # 2 s, a fresh command every 10 ms
            now = k * 0.01
            inv.receive(Decoded("GW_InverterCommand", 256, command(torque), k % 16, now), now)
            run(inv, now, 10)
        temps.append(inv.winding_c)
    assert temps[0] == pytest.approx(25.0)
    assert temps[1] > temps[0] + 0.5


def test_limits_follow_the_power_flow_when_turning_backwards() -> None:
    """Rolling backwards, forward torque is regen (RegenTorqueLimit), reverse torque motoring."""
    backwards_radps = -50.0
    hill_start = command(120.0, motoring=260.0, regen=40.0)
    assert limit_to_power_flow(hill_start, backwards_radps) == pytest.approx(40.0)
    assert limit_to_power_flow(hill_start, SPEED_RADPS) == pytest.approx(120.0)
    reversing = command(-150.0, motoring=100.0, regen=0.0)
    assert limit_to_power_flow(reversing, backwards_radps) == pytest.approx(-100.0)
    assert limit_to_power_flow(reversing, SPEED_RADPS) == pytest.approx(0.0)
