"""Speed-torque map: interpolation, battery limit, fade, directions, vectorised form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.config import GatewayConfig, MapPoint, SpeedTorqueMapConfig
from gateway.core.map_arrays import envelope_arrays
from gateway.core.map_regions import (
    MapRegion,
    RegenLimit,
    base_speed_rpm,
    regen_limit_at,
    region_at,
)
from gateway.core.speed_torque_map import RPM_TO_RAD_PER_S, SpeedTorqueMap

CFG = SpeedTorqueMapConfig()
MAP = SpeedTorqueMap(CFG)
NO_LIMIT = 1e9


def test_interpolates_linearly_between_rows() -> None:
    """Halfway between 4500 rpm (212 Nm) and 6000 rpm (159 Nm) the motoring torque is 185.5 Nm."""
    assert MAP.motoring_curve_nm(5250.0) == pytest.approx(185.5)


def test_table_rows_are_hit_exactly() -> None:
    """At a table speed the curve returns the table value."""
    assert MAP.motoring_curve_nm(3670.0) == 260.0
    assert MAP.regen_curve_nm(12000.0) == 64.0


def test_zero_above_max_speed() -> None:
    """Above the table's top speed both envelopes are 0, in both directions."""
    for speed in (12000.5, -12000.5, 20000.0):
        env = MAP.envelope(speed, 100.0, NO_LIMIT, reverse=speed < 0)
        assert env.drive_nm == 0.0
        assert env.brake_nm == 0.0


def test_negative_speed_mirrors_positive() -> None:
    """The curves depend on the speed magnitude only."""
    assert MAP.motoring_curve_nm(-5000.0) == MAP.motoring_curve_nm(5000.0)
    assert MAP.regen_limit_nm(-3000.0) == MAP.regen_limit_nm(3000.0)


def test_battery_limits_regen_at_high_speed() -> None:
    """At 6000 rpm regen is P_charge / w = 50 kW / 628.3 rad/s = 79.6 Nm, below the table's 127."""
    expected = 50_000.0 / (6000.0 * RPM_TO_RAD_PER_S)
    assert MAP.regen_limit_nm(6000.0) == pytest.approx(expected)
    assert expected < MAP.regen_curve_nm(6000.0)


def test_battery_does_not_limit_regen_at_low_speed() -> None:
    """At 1500 rpm the battery allows 318 Nm, so the table's 200 Nm applies."""
    assert MAP.regen_limit_nm(1500.0) == 200.0


def test_regen_fades_linearly_to_zero_at_low_speed() -> None:
    """Regen is full at 600 rpm, half at 375 rpm, zero at and below 150 rpm."""
    assert MAP.regen_limit_nm(600.0) == 200.0
    assert MAP.regen_limit_nm(375.0) == pytest.approx(100.0)
    assert MAP.regen_limit_nm(150.0) == 0.0
    assert MAP.regen_limit_nm(0.0) == 0.0


def test_fade_with_equal_start_and_end_is_a_cut() -> None:
    """With fade start = end the regen is full above that speed and zero below."""
    m = SpeedTorqueMap(CFG.model_copy(update={"regen_fade_start_rpm": 300.0,
                                              "regen_fade_end_rpm": 300.0}))
    assert m.fade_factor(300.0) == 1.0
    assert m.fade_factor(299.9) == 0.0


def test_forward_envelope_orientation() -> None:
    """Rolling forward with forward selected: drive = motoring curve, brake = limited regen."""
    env = MAP.envelope(2000.0, 100.0, NO_LIMIT, reverse=False)
    assert env.drive_nm == 260.0
    assert env.brake_nm == 200.0
    assert env.table_motoring_nm == 260.0


def test_reverse_envelope_orientation() -> None:
    """Reversing at -6000 rpm: drive torque is motoring, the braking side is battery limited."""
    env = MAP.envelope(-6000.0, 100.0, NO_LIMIT, reverse=True)
    assert env.drive_nm == pytest.approx(159.0)
    assert env.brake_nm == pytest.approx(MAP.regen_limit_nm(6000.0))


def test_rolling_back_keeps_full_drive_torque_for_hill_start() -> None:
    """Forward selected, rolling back at 50 rpm: full drive torque, no braking torque (fade)."""
    env = MAP.envelope(-50.0, 100.0, NO_LIMIT, reverse=False)
    assert env.drive_nm == 260.0
    assert env.brake_nm == 0.0


def test_rolling_against_direction_battery_limits_drive_side() -> None:
    """Forward selected but rolling back at 6000 rpm: the drive side generates, battery limited."""
    env = MAP.envelope(-6000.0, 100.0, NO_LIMIT, reverse=False)
    assert env.drive_nm == pytest.approx(50_000.0 / (6000.0 * RPM_TO_RAD_PER_S))


def test_derating_scales_both_sides() -> None:
    """A 50 % torque availability halves drive and brake torque."""
    env = MAP.envelope(2000.0, 50.0, NO_LIMIT, reverse=False)
    assert env.drive_nm == 130.0
    assert env.brake_nm == 100.0


def test_current_limit_caps_both_sides() -> None:
    """K_t * I_peak caps the envelope even where the map allows more."""
    env = MAP.envelope(2000.0, 100.0, 150.0, reverse=False)
    assert env.drive_nm == 150.0
    assert env.brake_nm == 150.0


def test_envelope_is_continuous_through_zero_speed() -> None:
    """Crossing zero speed in the same direction does not step the envelope."""
    a = MAP.envelope(-0.001, 100.0, NO_LIMIT, reverse=False)
    b = MAP.envelope(0.001, 100.0, NO_LIMIT, reverse=False)
    assert a.drive_nm == pytest.approx(b.drive_nm)
    assert a.brake_nm == pytest.approx(b.brake_nm)


@given(st.floats(min_value=-13000.0, max_value=13000.0, allow_nan=False))
def test_vectorised_form_matches_scalar(speed: float) -> None:
    """The numpy form gives the same envelopes as the per-cycle scalar form."""
    arrays = envelope_arrays(CFG, [speed])
    env = MAP.envelope(speed, 100.0, NO_LIMIT, reverse=speed < 0)
    assert abs(float(arrays.motoring_nm[0])) == pytest.approx(env.drive_nm, abs=1e-9)
    assert abs(float(arrays.regen_nm[0])) == pytest.approx(env.brake_nm, abs=1e-9)


def test_vectorised_signs_are_four_quadrant() -> None:
    """Motoring torque carries the sign of the rotation, regen the opposite sign."""
    arrays = envelope_arrays(CFG, np.array([-3000.0, 3000.0]))
    assert arrays.motoring_nm[0] < 0 < arrays.motoring_nm[1]
    assert arrays.regen_nm[0] > 0 > arrays.regen_nm[1]


def test_vectorised_power_is_torque_times_speed() -> None:
    """Power at 9000 rpm and 106 Nm is 99.9 kW."""
    arrays = envelope_arrays(CFG, [9000.0])
    assert float(arrays.motoring_power_kw[0]) == pytest.approx(106.0 * 9000 * math.pi / 30 / 1e3)


def test_regions_of_default_map() -> None:
    """Fade below 600 rpm, constant torque to the 3670 rpm base speed, constant power above."""
    assert base_speed_rpm(CFG) == 3670.0
    assert region_at(CFG, 300.0) is MapRegion.FADE
    assert region_at(CFG, 2000.0) is MapRegion.CONSTANT_TORQUE
    assert region_at(CFG, 8000.0) is MapRegion.CONSTANT_POWER
    assert region_at(CFG, 12500.0) is MapRegion.ABOVE_MAX


def test_regen_limit_reasons() -> None:
    """The bound setting the regen torque: fade, map, battery, none above top speed."""
    assert regen_limit_at(CFG, 300.0) is RegenLimit.FADE
    assert regen_limit_at(CFG, 1500.0) is RegenLimit.MAP
    assert regen_limit_at(CFG, 6000.0) is RegenLimit.BATTERY
    assert regen_limit_at(CFG, 12500.0) is RegenLimit.NONE


def test_custom_two_row_map() -> None:
    """A minimal two-row table interpolates and stops at its top speed."""
    cfg = GatewayConfig(speed_torque_map=SpeedTorqueMapConfig(points=(
        MapPoint(speed_rpm=0.0, motoring_torque_nm=100.0, regen_torque_nm=50.0),
        MapPoint(speed_rpm=1000.0, motoring_torque_nm=50.0, regen_torque_nm=25.0))))
    m = SpeedTorqueMap(cfg.speed_torque_map)
    assert m.motoring_curve_nm(500.0) == 75.0
    assert m.motoring_curve_nm(1000.1) == 0.0
