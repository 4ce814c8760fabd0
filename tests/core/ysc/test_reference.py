"""Nominal yaw rate and side slip, eqs. (21)-(24), against the printed formulas by hand."""

from __future__ import annotations

import math

import pytest

from gateway.config.ysc_models import YscVehicleConfig
from gateway.core.ysc.reference import (
    GRAVITY_MPS2,
    REFERENCE_MIN_SPEED_MPS,
    nominal_side_slip_rad,
    nominal_yaw_rate_radps,
    side_slip_limit_rad,
    yaw_rate_limit_radps,
)
from gateway.core.ysc.single_track import SingleTrackParams

P = SingleTrackParams.from_ysc(YscVehicleConfig())
V = 22.2  # m/s, 80 km/h: the speed of the paper's Fig. 14-15
DELTA = math.radians(2.0)

# The default [ysc.vehicle], written out: m, l_f, l_r, C_fo, C_ro per tyre.
M_KG, LF, LR, CFO, CRO = 1800.0, 1.239, 1.516, 60_000.0, 85_000.0


def test_default_vehicle_is_the_one_written_out_here() -> None:
    """The hand computations below use these numbers; they must be the configuration's."""
    assert (P.mass_kg, P.lf_m, P.lr_m) == (M_KG, LF, LR)
    assert (P.c_front_per_tyre_n_per_rad, P.c_rear_per_tyre_n_per_rad) == (CFO, CRO)


def _denominator_21() -> float:
    # l_f + l_r + m V^2 (l_r C_ro - l_f C_fo) / (2 C_fo C_ro (l_f + l_r)), as printed
    return (LF + LR) + M_KG * V**2 * (LR * CRO - LF * CFO) / (2.0 * CFO * CRO * (LF + LR))


def test_nominal_yaw_rate_is_21_by_hand() -> None:
    """(21) at 22.2 m/s and 2 deg: 2.755 + 1800 * 492.84 * 54520 / 2.8101e10 = 4.476 m."""
    denominator = _denominator_21()
    assert denominator == pytest.approx(4.476, abs=1e-3)
    expected = V / denominator * DELTA
    assert expected == pytest.approx(0.1731, abs=1e-4)  # rad/s, about 9.9 deg/s
    assert nominal_yaw_rate_radps(P, V, DELTA, 1.0) == pytest.approx(expected, rel=1e-12)


def test_nominal_side_slip_is_23_by_hand() -> None:
    """(23) at 22.2 m/s and 2 deg: (1.516 - 1.239 * 1800 * 492.84 / (2 * 85000 * 2.755)) / 4.476."""
    numerator = LR - LF * M_KG * V**2 / (2.0 * CRO * (LF + LR))
    assert numerator == pytest.approx(-0.8308, abs=1e-4)
    expected = numerator / _denominator_21() * DELTA
    assert expected == pytest.approx(-0.006479, abs=1e-6)  # rad, tail out: about -0.37 deg
    assert nominal_side_slip_rad(P, V, DELTA, 1.0) == pytest.approx(expected, rel=1e-12)


def test_yaw_rate_limit_is_22() -> None:
    """(22): 0.85 mu g / V, 0.3755 rad/s on a dry road at 22.2 m/s."""
    assert yaw_rate_limit_radps(V, 1.0) == pytest.approx(0.85 * 1.0 * 9.80665 / 22.2, rel=1e-12)
    assert yaw_rate_limit_radps(V, 1.0) == pytest.approx(0.3755, abs=1e-4)
    assert yaw_rate_limit_radps(V, 0.3) == pytest.approx(0.85 * 0.3 * 9.80665 / 22.2, rel=1e-12)


def test_side_slip_limit_is_24_as_printed() -> None:
    """(24): atan(0.02 mu g) with g in m/s^2 taken as a number: 0.1936 rad (11.1 deg) dry."""
    assert side_slip_limit_rad(1.0) == pytest.approx(math.atan(0.02 * 1.0 * 9.80665), rel=1e-12)
    assert math.degrees(side_slip_limit_rad(1.0)) == pytest.approx(11.09, abs=0.01)
    assert math.degrees(side_slip_limit_rad(0.3)) == pytest.approx(3.37, abs=0.01)
    assert GRAVITY_MPS2 == 9.80665


def test_friction_only_enters_the_limits() -> None:
    """Below the limits mu does not change the references: (21)/(23) are at nominal stiffness."""
    for mu in (0.5, 1.0, 1.2):
        assert nominal_yaw_rate_radps(P, V, DELTA, mu) == nominal_yaw_rate_radps(P, V, DELTA, 1.0)
        assert nominal_side_slip_rad(P, V, DELTA, mu) == nominal_side_slip_rad(P, V, DELTA, 1.0)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_yaw_rate_is_limited_with_its_sign_kept(sign: float) -> None:
    """5 deg at 22.2 m/s asks (21) for 0.433 rad/s; (22) allows 0.3755 dry, 0.1127 on snow."""
    delta = sign * math.radians(5.0)
    unlimited = V / _denominator_21() * delta
    assert abs(unlimited) == pytest.approx(0.4328, abs=1e-4)
    assert nominal_yaw_rate_radps(P, V, delta, 1.0) == pytest.approx(
        sign * 0.85 * 9.80665 / V, rel=1e-12)
    assert nominal_yaw_rate_radps(P, V, delta, 0.3) == pytest.approx(
        sign * 0.85 * 0.3 * 9.80665 / V, rel=1e-12)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_side_slip_is_limited_with_its_sign_kept(sign: float) -> None:
    """At mu = 0.05 (24) allows atan(0.0098) = 0.0098 rad, below the 0.0162 rad (23) asks for."""
    delta = sign * math.radians(5.0)
    unlimited = (LR - LF * M_KG * V**2 / (2.0 * CRO * (LF + LR))) / _denominator_21() * delta
    assert abs(unlimited) == pytest.approx(0.0162, abs=1e-4)
    assert nominal_side_slip_rad(P, V, delta, 0.05) == pytest.approx(
        -sign * math.atan(0.02 * 0.05 * 9.80665), rel=1e-12)
    assert nominal_side_slip_rad(P, V, delta, 1.0) == pytest.approx(unlimited, rel=1e-12)


@pytest.mark.parametrize("speed", [0.0, 0.5, REFERENCE_MIN_SPEED_MPS, -3.0])
def test_references_are_zero_at_walking_pace(speed: float) -> None:
    """At and below 1 m/s (and reversing) the high-speed references ask for nothing."""
    delta = math.radians(20.0)
    assert nominal_yaw_rate_radps(P, speed, delta, 1.0) == 0.0
    assert nominal_side_slip_rad(P, speed, delta, 1.0) == 0.0
    assert yaw_rate_limit_radps(speed, 1.0) == 0.0


def test_just_above_the_minimum_speed_the_references_live() -> None:
    """At 1.5 m/s the car turns as (21) says, within the (large) limit of (22)."""
    delta = math.radians(10.0)
    v = 1.5
    denominator = (LF + LR) + M_KG * v**2 * (LR * CRO - LF * CFO) / (2.0 * CFO * CRO * (LF + LR))
    assert nominal_yaw_rate_radps(P, v, delta, 1.0) == pytest.approx(v / denominator * delta)
