"""The lower level: Table 2 (in its own sign convention, row 5 corrected), (26)/(27), loads."""

from __future__ import annotations

import math

import pytest

from gateway.config.ysc_models import YscVehicleConfig
from gateway.core.ysc.lower import (
    CASE_WHEEL,
    MIN_LEVER_M,
    NO_BRAKING,
    Wheel,
    brake_lever_m,
    brake_torque_limit_nm,
    brake_torque_nm,
    braked_wheel,
    lower_level,
    table2_case,
    wheel_loads_n,
    yaw_moment_sign,
)
from gateway.core.ysc.reference import GRAVITY_MPS2

VEHICLE = YscVehicleConfig()
# The default [ysc.vehicle], written out for the hand computations.
LF, LR, TRACK_F, TRACK_R, RW = 1.239, 1.516, 1.52, 1.52, 0.31
M_KG, H = 1800.0, 0.62


def test_default_vehicle_is_the_one_written_out_here() -> None:
    v = VEHICLE
    assert (v.cg_to_front_axle_m, v.cg_to_rear_axle_m, v.track_front_m, v.track_rear_m) == (
        LF, LR, TRACK_F, TRACK_R)
    assert (v.wheel_radius_m, v.mass_kg, v.cg_height_m) == (RW, M_KG, H)


def _iso(r_sae: float, r_nom_sae: float) -> tuple[float, float]:
    """Table 2 is written clockwise positive; the functions take ISO (counter-clockwise)."""
    return -r_sae, -r_nom_sae


# (case, r, r_nom) in the TABLE's convention (clockwise positive), incl. every boundary.
TABLE2_POINTS = [
    (1, 0.3, 0.1), (1, 0.3, 0.0),            # r > 0, r_nom >= 0, r_nom < r
    (2, 0.1, 0.3), (2, 0.0, 0.3),            # r >= 0, r_nom > 0, r_nom > r
    (3, -0.1, 0.2), (3, -0.1, 0.0),          # r < 0, r_nom >= 0, r_nom > r
    (4, 0.1, -0.2), (4, 1e-9, -1e-9),        # r > 0, r_nom < 0 (then always r_nom < r)
    (5, -0.1, -0.3), (5, 0.0, -0.3),         # r <= 0, r_nom < 0, r_nom < r
    (6, -0.3, -0.1),                         # r < 0, r_nom < 0, r_nom > r
]


@pytest.mark.parametrize(("case", "r_sae", "r_nom_sae"), TABLE2_POINTS)
def test_every_row_of_table_2(case: int, r_sae: float, r_nom_sae: float) -> None:
    assert table2_case(*_iso(r_sae, r_nom_sae)) == case


@pytest.mark.parametrize(("r", "r_nom"), [(0.0, 0.0), (0.2, 0.2), (-0.1, -0.1),
                                          (math.nan, 0.1), (0.1, math.nan)])
def test_no_row_without_an_error(r: float, r_nom: float) -> None:
    """r == r_nom (also both 0) is no error; a NaN matches no row."""
    assert table2_case(r, r_nom) is None
    assert braked_wheel(r, r_nom) is None


def test_wheels_of_table_2_with_row_5_corrected() -> None:
    """Printed: FL, RR, FR, FL, "Right Left", FR; row 5 is the mirror of row 2: Rear Left."""
    assert CASE_WHEEL == {1: Wheel.FL, 2: Wheel.RR, 3: Wheel.FR, 4: Wheel.FL, 5: Wheel.RL,
                          6: Wheel.FR}
    # row 5 mirrors row 2: negate both yaw rates and the wheel goes to the other side
    r, r_nom = _iso(0.1, 0.3)
    assert table2_case(r, r_nom) == 2
    assert table2_case(-r, -r_nom) == 5
    assert braked_wheel(-r, -r_nom) is Wheel.RL


def test_wheel_order_of_the_tuples() -> None:
    assert [w.name for w in Wheel] == ["FL", "FR", "RL", "RR"]
    assert [int(w) for w in Wheel] == [0, 1, 2, 3]


GRID = [-0.6, -0.3, -0.1, -0.02, 0.0, 0.02, 0.1, 0.3, 0.6]


@pytest.mark.parametrize("r", GRID)
@pytest.mark.parametrize("r_nom", GRID)
def test_the_physical_rule_of_the_table(r: float, r_nom: float) -> None:
    """ISO: the braked wheel's moment has the sign of r_nom - r; front when over-rotating."""
    wheel = braked_wheel(r, r_nom)
    if r == r_nom:
        assert wheel is None
        return
    assert wheel is not None
    assert yaw_moment_sign(wheel) == math.copysign(1.0, r_nom - r)
    over_rotating = abs(r) > abs(r_nom) or r * r_nom < 0.0
    assert (wheel in (Wheel.FL, Wheel.FR)) == over_rotating


def _moment_of_a_brake_force(wheel: Wheel, delta: float, force_n: float) -> float:
    """M_z = x F_y - y F_x of a force ``force_n`` backwards along the wheel's heading."""
    x = LF if wheel in (Wheel.FL, Wheel.FR) else -LR
    half = (TRACK_F if wheel in (Wheel.FL, Wheel.FR) else TRACK_R) / 2
    y = half if wheel in (Wheel.FL, Wheel.RL) else -half
    heading = delta if wheel in (Wheel.FL, Wheel.FR) else 0.0
    fx, fy = -force_n * math.cos(heading), -force_n * math.sin(heading)
    return x * fy - y * fx


@pytest.mark.parametrize("wheel", list(Wheel))
@pytest.mark.parametrize("delta_deg", [-20.0, -5.0, 0.0, 2.0, 5.0, 20.0])
def test_lever_is_the_moment_of_the_brake_force(wheel: Wheel, delta_deg: float) -> None:
    """The lever times the wheel's sign is the moment of a 1 N brake force, by cross product."""
    delta = math.radians(delta_deg)
    moment = _moment_of_a_brake_force(wheel, delta, 1.0)
    assert yaw_moment_sign(wheel) * brake_lever_m(VEHICLE, wheel, delta) == pytest.approx(
        moment, abs=1e-12)


def test_front_torque_is_26_by_hand() -> None:
    """(26) as printed at 2 deg left, M = 3000 Nm: the front-left wheel."""
    delta = math.radians(2.0)
    lever = math.sin(math.atan(TRACK_F / (2 * LF)) - delta) * math.sqrt(LF**2 + (TRACK_F / 2)**2)
    assert lever == pytest.approx(0.76 * math.cos(delta) - 1.239 * math.sin(delta), abs=1e-12)
    assert lever == pytest.approx(0.7163, abs=1e-4)
    expected = 3000.0 * RW / lever
    assert expected == pytest.approx(1298.4, abs=0.1)
    assert brake_torque_nm(VEHICLE, Wheel.FL, 3000.0, delta) == pytest.approx(expected, rel=1e-12)
    assert brake_torque_nm(VEHICLE, Wheel.FL, -3000.0, delta) == pytest.approx(expected, rel=1e-12)


def test_front_right_lever_has_the_steering_angle_added() -> None:
    """Front right: sin(atan(l_w1/(2 l_f)) + delta); steering left lengthens its lever."""
    delta = math.radians(2.0)
    lever = math.sin(math.atan(TRACK_F / (2 * LF)) + delta) * math.sqrt(LF**2 + (TRACK_F / 2)**2)
    assert lever == pytest.approx(0.76 * math.cos(delta) + 1.239 * math.sin(delta), abs=1e-12)
    assert brake_lever_m(VEHICLE, Wheel.FR, delta) == pytest.approx(lever, rel=1e-12)
    assert brake_torque_nm(VEHICLE, Wheel.FR, 3000.0, delta) == pytest.approx(
        3000.0 * RW / lever, rel=1e-12)
    # mirror image: the right wheel at +delta is the left wheel at -delta
    assert brake_lever_m(VEHICLE, Wheel.FR, delta) == pytest.approx(
        brake_lever_m(VEHICLE, Wheel.FL, -delta), rel=1e-12)
    assert brake_lever_m(VEHICLE, Wheel.FR, delta) > brake_lever_m(VEHICLE, Wheel.FL, delta)


@pytest.mark.parametrize("wheel", [Wheel.RL, Wheel.RR])
@pytest.mark.parametrize("delta_deg", [0.0, 10.0])
def test_rear_torque_is_27_by_hand(wheel: Wheel, delta_deg: float) -> None:
    """(27): the lever sin(atan(l_w2/(2 l_r))) sqrt(l_r^2 + (l_w2/2)^2) = l_w2/2, unsteered."""
    lever = math.sin(math.atan(TRACK_R / (2 * LR))) * math.sqrt(LR**2 + (TRACK_R / 2)**2)
    assert lever == pytest.approx(0.76, abs=1e-12)
    assert brake_torque_nm(VEHICLE, wheel, 3000.0, math.radians(delta_deg)) == pytest.approx(
        3000.0 * RW / lever, rel=1e-12)


@pytest.mark.parametrize("delta_deg", [30.0, 31.5, 32.0, 45.0])
def test_a_vanishing_lever_gives_no_torque(delta_deg: float) -> None:
    """Near atan(0.76/1.239) = 31.5 deg the front-left lever goes to 0 and then negative."""
    delta = math.radians(delta_deg)
    lever = brake_lever_m(VEHICLE, Wheel.FL, delta)
    torque = brake_torque_nm(VEHICLE, Wheel.FL, 3000.0, delta)
    if lever < MIN_LEVER_M:
        assert torque == 0.0
    else:
        assert torque == pytest.approx(3000.0 * RW / lever)
        assert torque <= 3000.0 * RW / MIN_LEVER_M
    assert brake_torque_nm(VEHICLE, Wheel.FL, 3000.0, math.radians(31.5)) == 0.0


def test_static_loads_by_hand() -> None:
    """No acceleration: m g l_r / L / 2 on each front wheel, m g l_f / L / 2 at the rear."""
    front = M_KG * 9.80665 * LR / (LF + LR) / 2
    rear = M_KG * 9.80665 * LF / (LF + LR) / 2
    assert front == pytest.approx(4857.0, abs=1.0)
    assert wheel_loads_n(VEHICLE, 0.0, 0.0) == pytest.approx((front, front, rear, rear))


@pytest.mark.parametrize(("ax", "ay"), [(0.0, 0.0), (3.0, 0.0), (-8.0, 0.0), (0.0, 6.0),
                                        (0.0, -6.0), (-5.0, 5.0), (2.0, -4.0)])
def test_loads_sum_to_the_weight_and_balance_the_moments(ax: float, ay: float) -> None:
    fl, fr, rl, rr = wheel_loads_n(VEHICLE, ax, ay)
    assert min(fl, fr, rl, rr) > 0.0
    assert fl + fr + rl + rr == pytest.approx(M_KG * GRAVITY_MPS2, rel=1e-12)
    # about the CG: pitch, rear axle x l_r - front axle x l_f = m a_x h; roll, right - left
    assert (rl + rr) * LR - (fl + fr) * LF == pytest.approx(M_KG * ax * H, abs=1e-6)
    assert ((fr - fl) * TRACK_F + (rr - rl) * TRACK_R) / 2 == pytest.approx(M_KG * ay * H,
                                                                          abs=1e-6)
    if ay > 0.0:  # turning left: the right (outer) wheels carry more
        assert fr > fl
        assert rr > rl
    if ax < 0.0:  # braking: the front carries more
        assert fl + fr > wheel_loads_n(VEHICLE, 0.0, ay)[0] + wheel_loads_n(VEHICLE, 0.0, ay)[1]


def test_a_lifted_wheel_carries_nothing() -> None:
    fl, fr, rl, rr = wheel_loads_n(VEHICLE, 0.0, 25.0)
    assert fl == 0.0
    assert rl == 0.0
    assert fr > 0.0
    assert rr > 0.0


def test_torque_is_saturated_at_mu_fz_rw() -> None:
    """A large moment asks more than the tyre transmits: the torque is mu F_z R_w of that wheel."""
    r, r_nom = 0.5, 0.2  # ISO: over-rotating to the left, brake the front right (case 6)
    ax, ay, mu = -2.0, 6.0, 0.8
    out = lower_level(VEHICLE, mu, r_radps=r, r_nom_radps=r_nom, yaw_moment_nm=-40_000.0,
                      delta_rad=0.03, ax_mps2=ax, ay_mps2=ay)
    assert out.case == 6
    assert out.wheel is Wheel.FR
    load = wheel_loads_n(VEHICLE, ax, ay)[Wheel.FR]
    assert out.brake_torque_nm[Wheel.FR] == pytest.approx(mu * load * RW, rel=1e-12)
    assert brake_torque_limit_nm(VEHICLE, mu, load) == pytest.approx(mu * load * RW)
    assert [t for i, t in enumerate(out.brake_torque_nm) if i != Wheel.FR] == [0.0, 0.0, 0.0]


def test_an_unsaturated_torque_is_26() -> None:
    out = lower_level(VEHICLE, 1.0, r_radps=0.5, r_nom_radps=0.45, yaw_moment_nm=-500.0,
                      delta_rad=0.03, ax_mps2=0.0, ay_mps2=5.0)
    assert out.wheel is Wheel.FR
    assert out.brake_torque_nm == (0.0, brake_torque_nm(VEHICLE, Wheel.FR, -500.0, 0.03),
                                   0.0, 0.0)


def test_no_braking_when_the_moment_has_the_other_sign() -> None:
    """The table's wheel can only push one way: a moment asking the other way brakes nothing."""
    out = lower_level(VEHICLE, 1.0, r_radps=0.5, r_nom_radps=0.2, yaw_moment_nm=+800.0,
                      delta_rad=0.0, ax_mps2=0.0, ay_mps2=0.0)
    assert out.case == 6
    assert out.wheel is None
    assert out.brake_torque_nm == NO_BRAKING


def test_no_braking_without_a_yaw_rate_error() -> None:
    out = lower_level(VEHICLE, 1.0, r_radps=0.2, r_nom_radps=0.2, yaw_moment_nm=800.0,
                      delta_rad=0.0, ax_mps2=0.0, ay_mps2=0.0)
    assert out == (None, None, NO_BRAKING)


@pytest.mark.parametrize("r", GRID)
@pytest.mark.parametrize("r_nom", GRID)
def test_at_most_one_wheel_pushing_toward_r_nom(r: float, r_nom: float) -> None:
    moment = 4000.0 * (r_nom - r)
    out = lower_level(VEHICLE, 1.0, r_radps=r, r_nom_radps=r_nom, yaw_moment_nm=moment,
                      delta_rad=0.02, ax_mps2=0.0, ay_mps2=0.0)
    braked = [w for w in Wheel if out.brake_torque_nm[w] > 0.0]
    assert braked == ([] if r == r_nom else [out.wheel])
    assert min(out.brake_torque_nm) >= 0.0
    if out.wheel is not None:
        assert yaw_moment_sign(out.wheel) * moment > 0.0
