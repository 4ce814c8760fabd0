"""Motor (12)-(14), the inverter's current controller, its torque envelope and the battery."""

from __future__ import annotations

import math

import pytest

from gateway.config import MotorConfig
from gateway.physics.motor_equations import field_weakening
from gateway.sim.models.battery import terminal_voltage_v
from gateway.sim.models.inverter_model import InverterModel
from gateway.sim.models.motor import (
    current_decay,
    drive_torque_nm,
    electrical_step,
    steady_state_voltage_v,
)
from gateway.sim.models.torque_map import SpeedTorqueEnvelope
from gateway.sim.params import VehicleParams, default_vehicle_params

P = default_vehicle_params()
M = P.motor
DT = 0.001
RPM = 2.0 * math.pi / 60.0


def inverter(params: VehicleParams = P) -> InverterModel:
    return InverterModel(params.motor, params.inverter, params.battery, params.speed_torque_map)


def test_electrical_steady_state_is_vq_equals_r_i_plus_kb_w() -> None:
    """Held V_q at a held speed: i_q settles where V_q = R_q i_q + K_b w_m."""
    speed = 300.0
    vq = 120.0
    decay = current_decay(M.q_resistance_ohm, M.q_inductance_h, DT)
    iq = 0.0
    for _ in range(400):  # 34 electrical time constants
        iq = electrical_step(iq, vq, M.back_emf_v_s_per_rad * speed, M.q_resistance_ohm, decay)
    assert steady_state_voltage_v(iq, speed, M.q_resistance_ohm, M.back_emf_v_s_per_rad) == (
        pytest.approx(vq, rel=1e-9))
    assert iq == pytest.approx((vq - M.back_emf_v_s_per_rad * speed) / M.q_resistance_ohm)


def test_electrical_step_is_the_exact_solution() -> None:
    """One step of any length equals the analytic first-order response of (12)."""
    tau = M.q_inductance_h / M.q_resistance_ohm
    final = 100.0 / M.q_resistance_ohm
    for dt in (1e-5, 1e-3, 5e-3):
        decay = current_decay(M.q_resistance_ohm, M.q_inductance_h, dt)
        i1 = electrical_step(50.0, 100.0, 0.0, M.q_resistance_ohm, decay)
        assert i1 == pytest.approx(final + (50.0 - final) * math.exp(-dt / tau), rel=1e-12)


def test_transmission_loses_efficiency_in_both_directions() -> None:
    """(14): motoring T_d = T_m eta k; regenerating the wheels see T_m k / eta."""
    k, eta = P.transmission.reduction_ratio, P.transmission.efficiency
    assert drive_torque_nm(100.0, 500.0, k, eta) == pytest.approx(100.0 * eta * k)
    assert drive_torque_nm(100.0, 0.0, k, eta) == pytest.approx(100.0 * eta * k)
    assert drive_torque_nm(-100.0, 500.0, k, eta) == pytest.approx(-100.0 * k / eta)
    assert drive_torque_nm(-100.0, -500.0, k, eta) == pytest.approx(-100.0 * eta * k)


def test_field_weakening_reaches_the_map_above_base_speed() -> None:
    """95 Nm at 9,000 rpm: the back-EMF (408 V) is above the voltage, so the inverter
    weakens the field (i_d < 0) and reaches the torque without saturating its voltage."""
    inv = inverter()
    speed = 9000.0 * RPM
    for _ in range(100):
        inv.step(95.0, speed, DT)
    assert M.back_emf_v_s_per_rad * speed > P.inverter.voltage_utilisation * inv.dc_voltage_v
    assert inv.id_a < 0.0
    assert math.hypot(inv.id_a, inv.iq_a) <= M.peak_current_a
    assert not inv.voltage_limited
    assert inv.torque_nm == pytest.approx(95.0, rel=1e-3)


def test_field_weakening_uses_the_gateways_equations_and_constants() -> None:
    """The inverter's d-axis current is the gateway's field weakening (same convention, same
    motor constants) at the share of the voltage it keeps for field weakening."""
    inv = inverter()
    speed_rpm = 7000.0
    for _ in range(100):
        inv.step(120.0, speed_rpm * RPM, DT)
    aimed_v = P.inverter.field_weakening_voltage_fraction * inv.dc_voltage_v
    expected, _, feasible = field_weakening(inv.iq_ref_a, speed_rpm, aimed_v, MotorConfig())
    assert feasible
    assert expected < 0.0
    assert inv.id_a == pytest.approx(expected, rel=1e-6)


def test_current_controller_tracks_a_step_within_5_ms() -> None:
    """A 200 Nm step at 2,000 rpm: 90 % of i_q* within 5 ms, no overshoot, no steady error."""
    inv = inverter()
    speed = 2000.0 * RPM
    history = []
    for _ in range(50):
        inv.step(200.0, speed, DT)
        history.append(inv.iq_a)
    target = 200.0 / M.torque_constant_nm_per_a
    assert inv.iq_ref_a == pytest.approx(target)
    assert history[4] >= 0.9 * target  # after 5 steps = 5 ms
    assert max(history) <= target * 1.001
    assert history[-1] == pytest.approx(target, rel=1e-6)
    assert inv.torque_nm == pytest.approx(200.0, rel=1e-6)


def test_voltage_limit_and_anti_windup() -> None:
    """With a low DC link the voltage saturates; once released the current does not overshoot."""
    weak = P.model_copy(update={"battery": P.battery.model_copy(
        update={"open_circuit_voltage_v": 120.0})})
    inv = inverter(weak)
    # Back-EMF 113 V against ~69 V: field weakening within the 420 A circle cannot close the
    # gap for 385 A of i_q.
    speed = 2500.0 * RPM
    saturated = 0
    for _ in range(300):
        v_dc = inv.dc_voltage_v  # the limit of a step uses the DC link measured before it
        inv.step(250.0, speed, DT)
        assert abs(inv.vq_v) <= weak.inverter.voltage_utilisation * v_dc + 1e-9
        saturated += inv.voltage_limited
    assert saturated > 250  # held at the limit: the command is out of reach
    assert inv.iq_a < 0.8 * inv.iq_ref_a
    reachable = inv.iq_a * 0.5
    trace = []
    for _ in range(100):
        inv.step(reachable * M.torque_constant_nm_per_a, speed, DT)
        trace.append(inv.iq_a)
    assert max(trace[5:]) <= reachable * 1.02  # a wound-up integrator would overshoot here
    assert trace[-1] == pytest.approx(reachable, rel=1e-3)


def test_dc_power_balance() -> None:
    """V_dc I_dc = T_m w_m + 3/2 R (i_d^2 + i_q^2), and V_dc = V_oc - R_b I_dc."""
    inv = inverter()
    speed = 5000.0 * RPM
    for _ in range(100):
        inv.step(150.0, speed, DT)
    assert inv.id_a < 0.0  # field weakening: its copper loss counts too
    mech = inv.torque_nm * speed
    loss = 1.5 * M.q_resistance_ohm * (inv.iq_a ** 2 + inv.id_a ** 2)
    assert inv.dc_voltage_v * inv.dc_current_a == pytest.approx(mech + loss, rel=1e-9)
    assert inv.dc_voltage_v == pytest.approx(
        P.battery.open_circuit_voltage_v - P.battery.internal_resistance_ohm * inv.dc_current_a)
    assert inv.dc_current_a > 0.0


def test_envelope_limits_the_command() -> None:
    """Motoring, regen (battery-limited, faded) and top-speed limits of the inverter's map."""
    env = SpeedTorqueEnvelope(P.speed_torque_map, P.battery.charge_power_max_kw)
    assert env.clamp_nm(400.0, 1000.0) == 260.0
    assert env.clamp_nm(400.0, 6000.0) == pytest.approx(159.0)
    assert env.clamp_nm(400.0, 5250.0) == pytest.approx((212.0 + 159.0) / 2)
    # Regen at 6000 rpm: the 127 Nm table value is above 50 kW / 628 rad/s = 79.6 Nm.
    assert env.clamp_nm(-400.0, 6000.0) == pytest.approx(-50e3 / (6000.0 * RPM))
    # Regen at 2000 rpm: the table's 200 Nm (the battery would allow 239 Nm).
    assert env.clamp_nm(-400.0, 2000.0) == pytest.approx(-200.0)
    # Fade from 600 rpm (full) to 150 rpm (none).
    assert env.clamp_nm(-400.0, 375.0) == pytest.approx(-100.0)
    assert env.clamp_nm(-400.0, 150.0) == 0.0
    assert env.clamp_nm(400.0, 12500.0) == 0.0
    # Reverse rotation: negative torque is motoring, positive is regen.
    assert env.clamp_nm(-400.0, -1000.0) == -260.0
    assert env.clamp_nm(400.0, -1000.0) == pytest.approx(200.0)


def test_holding_and_reversing_near_standstill() -> None:
    """Below the fade end, torque against the rotation grows to full torque at standstill."""
    env = SpeedTorqueEnvelope(P.speed_torque_map, P.battery.charge_power_max_kw)
    end = P.speed_torque_map.regen_fade_end_rpm
    assert env.clamp_nm(-400.0, 0.0) == -260.0  # reverse start
    assert env.clamp_nm(400.0, -0.5 * end) == pytest.approx(130.0)  # rolling back on a hill
    assert env.clamp_nm(-400.0, 0.5 * end) == pytest.approx(-130.0)
    # Continuous across the fade end and the fade start: no jump in the limit.
    for edge in (end, P.speed_torque_map.regen_fade_start_rpm):
        below = env.regen_limit_nm(edge - 1e-6)
        above = env.regen_limit_nm(edge + 1e-6)
        assert below == pytest.approx(above, abs=1e-3)


def test_inverter_applies_the_envelope() -> None:
    """The torque set-point follows the map at the motor's speed."""
    inv = inverter()
    for _ in range(20):
        inv.step(500.0, 9000.0 * RPM, DT)
    assert inv.torque_cmd_limited_nm == pytest.approx(106.0)
    assert inv.torque_nm == pytest.approx(106.0, rel=1e-3)


def test_battery_voltage() -> None:
    """No load: V_oc; discharging sags, charging rises, V I = P; beyond the maximum it holds."""
    ocv, r = 350.0, 0.1
    assert terminal_voltage_v(0.0, ocv, r) == ocv
    for power in (50e3, 100e3, -40e3):
        v = terminal_voltage_v(power, ocv, r)
        current = power / v
        assert v == pytest.approx(ocv - r * current)
    assert terminal_voltage_v(-40e3, ocv, r) > ocv
    assert terminal_voltage_v(1e9, ocv, r) == ocv / 2
