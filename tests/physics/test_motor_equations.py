"""Motor equations (12)-(14) as the core uses them, with the field weakening of (12)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import POWER_BALANCE_TOLERANCE_PCT, MotorConfig
from gateway.physics.motor_equations import (
    DQ_POWER_FACTOR,
    DqMotor,
    current_limit_torque_nm,
    field_weakening,
    iq_from_torque_a,
)

MOTOR = MotorConfig()
RPM = 2.0 * math.pi / 60.0
# A motor for hand calculation: no resistance, 1 mH on both axes, one pole pair, K_b 0.5.
# At 200 rad/s: w L = 0.2 Ohm, back-EMF 100 V.
HAND = DqMotor(resistance_ohm=0.0, d_inductance_h=0.001, q_inductance_h=0.001, pole_pairs=1,
               back_emf_v_s_per_rad=0.5, utilisation=1.0, peak_current_a=310.0)


def voltage_v(motor: DqMotor, id_a: float, iq_a: float, speed_rpm: float) -> float:
    """|v_dq| (V) from (12) at steady state, written out independently of the solver."""
    w_m = speed_rpm * RPM
    w_e = motor.pole_pairs * w_m
    v_d = motor.resistance_ohm * id_a - w_e * motor.q_inductance_h * iq_a
    v_q = (motor.resistance_ohm * iq_a + w_e * motor.d_inductance_h * id_a
           + motor.back_emf_v_s_per_rad * w_m)
    return math.hypot(v_d, v_q)


def test_iq_from_torque() -> None:
    """(13): 130 Nm at K_t = 0.65 Nm/A needs 200 A."""
    assert iq_from_torque_a(130.0, MOTOR) == pytest.approx(200.0)


def test_current_limit_torque() -> None:
    """K_t * I_peak = 0.65 * 420 = 273 Nm."""
    assert current_limit_torque_nm(MOTOR) == pytest.approx(273.0)


def test_default_constants_keep_the_power_balance() -> None:
    """Amplitude-invariant dq: K_t i_q w = 3/2 K_b w i_q, so K_t = 1.5 K_b (0.65 = 1.5 x 0.4333)."""
    assert DQ_POWER_FACTOR == 1.5
    off_pct = 100.0 * abs(MOTOR.torque_constant_nm_per_a
                          - DQ_POWER_FACTOR * MOTOR.back_emf_v_s_per_rad) / (
        MOTOR.torque_constant_nm_per_a)
    assert off_pct < 0.01 < POWER_BALANCE_TOLERANCE_PCT


def test_no_field_weakening_needed_at_low_speed() -> None:
    """2000 rpm, 400 V, 400 A: |v| = hypot(0.176 x 400, 7.2 + 90.75) = 120.6 V < 230.8 V."""
    id_a, required_v, feasible = field_weakening(400.0, 2000.0, 400.0, MOTOR)
    w_m = 2000.0 * RPM
    expected = math.hypot(4 * w_m * 0.00021 * 400.0, 0.018 * 400.0 + 0.4333 * w_m)
    assert id_a == 0.0
    assert feasible
    assert required_v == pytest.approx(expected)
    assert required_v == pytest.approx(120.6, abs=0.1)


def test_hand_computed_field_weakening_point() -> None:
    """R = 0, w L = 0.2 Ohm, e = 100 V, V = 80 V, i_q = 240 A.

    v_d = -48 V, so v_q may be sqrt(80^2 - 48^2) = 64 V: i_d = (64 - 100) / 0.2 = -180 A,
    and |i| = hypot(180, 240) = 300 A, inside the 310 A circle.
    """
    speed_rpm = 200.0 / RPM
    ellipse = HAND.at(speed_rpm, 80.0)
    id_a, required_v, feasible = ellipse.solve(240.0)
    assert id_a == pytest.approx(-180.0)
    assert required_v == pytest.approx(80.0)
    assert feasible
    assert ellipse.min_id_a(240.0) == pytest.approx(-180.0)


def test_hand_computed_point_outside_the_current_circle() -> None:
    """The same point with a 290 A peak: -180 A would need 300 A, so i_d is clipped to the
    circle, -sqrt(290^2 - 240^2) = -162.8 A, where |v| = hypot(48, 100 - 32.56) = 82.8 V."""
    small = DqMotor(resistance_ohm=0.0, d_inductance_h=0.001, q_inductance_h=0.001,
                    pole_pairs=1, back_emf_v_s_per_rad=0.5, utilisation=1.0,
                    peak_current_a=290.0)
    id_a, required_v, feasible = small.at(200.0 / RPM, 80.0).solve(240.0)
    assert not feasible
    assert id_a == pytest.approx(-math.sqrt(290.0**2 - 240.0**2))
    assert required_v == pytest.approx(math.hypot(48.0, 100.0 + 0.2 * id_a))
    assert required_v == pytest.approx(82.8, abs=0.05)


def test_unreachable_voltage_has_no_field_weakening_current() -> None:
    """When no i_d <= 0 meets the ellipse (back-EMF far above the DC link), min_id_a is NaN."""
    ellipse = HAND.at(200.0 / RPM, 10.0)  # w L i_q alone is 48 V > 10 V
    assert math.isnan(ellipse.min_id_a(240.0))
    id_a, required_v, feasible = ellipse.solve(240.0)
    assert not feasible
    assert id_a == pytest.approx(-math.sqrt(310.0**2 - 240.0**2))  # the most the circle allows
    assert required_v > 10.0


def test_default_map_corner_and_top_speed_need_field_weakening() -> None:
    """With consistent constants the back-EMF meets the voltage limit near the map's corner:
    260 Nm at 3,670 rpm needs i_d < 0 at 330 V, and 79 Nm at 12,000 rpm fits in 420 A."""
    corner = field_weakening(400.0, 3670.0, 330.0, MOTOR)
    top = field_weakening(79.0 / 0.65, 12000.0, 330.0, MOTOR)
    for id_a, required_v, feasible in (corner, top):
        assert feasible
        assert id_a < 0.0
        assert required_v == pytest.approx(0.577 * 330.0)
    assert math.hypot(top[0], 79.0 / 0.65) <= 420.0


def test_issue_repro_point_is_feasible() -> None:
    """9,000 rpm, 400 V, 53 Nm (ASR 50 % of the map): feasible with about -239 A of i_d."""
    id_a, required_v, feasible = field_weakening(53.0 / 0.65, 9000.0, 400.0, MOTOR)
    assert feasible
    assert id_a == pytest.approx(-239.4, abs=0.5)
    assert required_v == pytest.approx(0.577 * 400.0)


def test_regeneration_needs_less_voltage_than_motoring() -> None:
    """R i_q lowers v_q when regenerating: less field weakening for the same |i_q|."""
    motoring, _, _ = field_weakening(200.0, 6000.0, 330.0, MOTOR)
    regen, _, _ = field_weakening(-200.0, 6000.0, 330.0, MOTOR)
    assert motoring < regen <= 0.0


def test_reverse_rotation_is_symmetric() -> None:
    """Reverse: (-w, -i_q) needs the same i_d as (w, i_q)."""
    forward = field_weakening(150.0, 8000.0, 330.0, MOTOR)
    reverse = field_weakening(-150.0, -8000.0, 330.0, MOTOR)
    assert reverse[0] == pytest.approx(forward[0])
    assert reverse[1] == pytest.approx(forward[1])
    assert reverse[2] == forward[2]


MOTORS = st.builds(
    DqMotor,
    resistance_ohm=st.floats(0.001, 0.1),
    d_inductance_h=st.floats(0.00005, 0.001),
    q_inductance_h=st.floats(0.00005, 0.001),
    pole_pairs=st.integers(1, 8),
    back_emf_v_s_per_rad=st.floats(0.1, 1.0),
    utilisation=st.floats(0.5, 0.6),
    peak_current_a=st.floats(50.0, 600.0),
)


@settings(max_examples=400, deadline=None)
@given(motor=MOTORS, speed_rpm=st.floats(-14000.0, 14000.0), dc_v=st.floats(30.0, 500.0),
       share=st.floats(-1.0, 1.0))
def test_property_field_weakening_current_meets_circle_and_ellipse(
        motor: DqMotor, speed_rpm: float, dc_v: float, share: float) -> None:
    """A feasible i_d is <= 0, inside the circle and the ellipse, and no smaller |i_d| is;
    an infeasible answer means no i_d inside the circle meets the ellipse."""
    iq = share * motor.peak_current_a
    v_max = motor.utilisation * dc_v
    id_a, required_v, feasible = motor.at(speed_rpm, dc_v).solve(iq)
    tol_v = 1e-6 * max(v_max, 1.0) + 1e-9 * abs(motor.back_emf_v_s_per_rad * speed_rpm * RPM)
    assert id_a <= 0.0
    assert math.hypot(id_a, iq) <= motor.peak_current_a * (1.0 + 1e-9)
    assert required_v == pytest.approx(voltage_v(motor, id_a, iq, speed_rpm), rel=1e-9, abs=1e-9)
    if feasible:
        assert required_v <= v_max + tol_v
        if id_a < 0.0:  # minimal: a little less field weakening breaks the ellipse
            assert voltage_v(motor, id_a * (1.0 - 1e-6), iq, speed_rpm) > v_max - tol_v
    else:
        room = math.sqrt(max(motor.peak_current_a**2 - iq * iq, 0.0))
        grid = [-room * k / 400 for k in range(401)]
        assert min(voltage_v(motor, d, iq, speed_rpm) for d in grid) > v_max - tol_v
