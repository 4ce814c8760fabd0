"""The lower level of the generic YSC: which wheel to brake (Table 2) and how hard ((26)/(27)).

ISO 8855 signs throughout the interface: x forward, y left, yaw rate and steering angle
positive counter-clockwise (to the left). A brake force acts backwards at its wheel, so a
braked LEFT wheel turns the car counter-clockwise (positive yaw moment) and a braked
RIGHT wheel clockwise.

**Table 2 is printed with the yaw rate positive clockwise** (SAE J670, z down): only
then does it agree with the physics. Case 1 (r > 0, r_nom >= 0, r_nom < r, "Front
Left"): the car turns clockwise faster than it should; braking a left wheel makes a
counter-clockwise moment, which opposes that over-rotation, and over-rotation is
corrected at the front (the outer front wheel, here the left one, as oversteer is in
the paper's introduction). In ISO terms that row would ask for the moment that makes
the over-rotation worse. So :func:`table2_case` evaluates the rows on r_sae = -r_iso.

**Row 5 prints "Right Left"**, which names no wheel. Its condition, r <= 0, r_nom < 0,
r_nom < r (SAE), is a counter-clockwise turn that rotates too little (or not at all):
it needs more counter-clockwise moment, so a left wheel, and under-rotation is
corrected at the rear (the inner rear wheel, as row 2 does for the mirror case
r >= 0, r_nom > 0, r_nom > r with Rear Right). Row 5 is therefore Rear Left.

The rule the corrected table implies, in ISO terms: the braked wheel's yaw moment has
the sign of (r_nom - r), and the wheel is a front one when the car over-rotates
(|r| > |r_nom|, or r and r_nom of opposite signs) and a rear one when it under-rotates.

Brake torques: (26) for the front, (27) for the rear, T = |M| R_w / lever, bounded by
what the tyre can transmit, mu F_z R_w, with F_z from the quasi-static axle loads and
the load transfer of the measured accelerations (:func:`wheel_loads_n`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from enum import IntEnum
from typing import Final, NamedTuple

from gateway.config.ysc_models import YscVehicleConfig
from gateway.core.ysc.reference import GRAVITY_MPS2


class Wheel(IntEnum):
    """The four wheels, in the order of every 4-tuple here (FL, FR, RL, RR)."""

    FL = 0
    FR = 1
    RL = 2
    RR = 3


#: Table 2 with row 5 corrected (see the module): case number -> braked wheel.
CASE_WHEEL: Final[Mapping[int, Wheel]] = {
    1: Wheel.FL, 2: Wheel.RR, 3: Wheel.FR, 4: Wheel.FL, 5: Wheel.RL, 6: Wheel.FR}

# Below this lever (m) a braked wheel turns the car by about an eighth of what it does
# straight ahead (lever l_w/2, 0.76 m for the van) and mostly just slows it; (26) would
# then ask for a brake torque growing without bound as the lever goes to 0, or one of the
# wrong sign past it. Such a wheel is not braked.
MIN_LEVER_M: Final = 0.1

Loads = tuple[float, float, float, float]


# Table 2's conditions as printed, on (r, r_nom) positive CLOCKWISE (see the module).
_TABLE2_ROWS: Final[tuple[tuple[int, Callable[[float, float], bool]], ...]] = (
    (1, lambda r, n: r > 0.0 and n >= 0.0 and n < r),
    (2, lambda r, n: r >= 0.0 and n > 0.0 and n > r),
    (3, lambda r, n: r < 0.0 and n >= 0.0 and n > r),
    (4, lambda r, n: r > 0.0 and n < 0.0 and n < r),
    (5, lambda r, n: r <= 0.0 and n < 0.0 and n < r),
    (6, lambda r, n: r < 0.0 and n < 0.0 and n > r),
)


def table2_case(r_radps: float, r_nom_radps: float) -> int | None:
    """Return the row of Table 2 (1-6) for yaw rate ``r_radps`` and nominal ``r_nom_radps``.

    Both ISO, in rad/s, counter-clockwise positive; the table's rows are evaluated in its
    own clockwise-positive convention (see the module). None when r == r_nom (no error)
    or no row applies (a NaN).
    """
    r_sae, r_nom_sae = -r_radps, -r_nom_radps  # SAE J670: clockwise positive
    for case, condition in _TABLE2_ROWS:
        if condition(r_sae, r_nom_sae):
            return case
    return None


def braked_wheel(r_radps: float, r_nom_radps: float) -> Wheel | None:
    """Return the wheel Table 2 brakes for yaw rate ``r_radps``, nominal ``r_nom_radps``.

    ISO 8855, rad/s; None where :func:`table2_case` is None.
    """
    case = table2_case(r_radps, r_nom_radps)
    return None if case is None else CASE_WHEEL[case]


def yaw_moment_sign(wheel: Wheel) -> int:
    """Sign of the yaw moment (ISO) that braking ``wheel`` makes: +1 left, -1 right."""
    return 1 if wheel in (Wheel.FL, Wheel.RL) else -1


def brake_lever_m(vehicle: YscVehicleConfig, wheel: Wheel, delta_rad: float) -> float:
    """Yaw moment per unit brake force of ``wheel`` (m), in the sense of :func:`yaw_moment_sign`.

    ``delta_rad`` is the road-wheel angle (rad, left positive). A front wheel at
    (l_f, +-l_w1/2) with a brake force F backwards along its steered heading makes
    M = +F [(l_w1/2) cos(delta) - l_f sin(delta)] at the front left, the denominator of
    (26) as printed, = rho sin(atan(l_w1 / (2 l_f)) - delta) with
    rho = sqrt(l_f^2 + (l_w1/2)^2); at the front right M = -F [(l_w1/2) cos(delta) +
    l_f sin(delta)] = -F rho sin(atan(l_w1 / (2 l_f)) + delta). Steering left shortens the
    left lever and lengthens the right one. The rear lever (27) is
    rho_r sin(atan(l_w2 / (2 l_r))) = l_w2 / 2. Zero or negative: that wheel cannot make
    its moment at this steering angle.
    """
    if wheel in (Wheel.RL, Wheel.RR):
        half_track, lr = 0.5 * vehicle.track_rear_m, vehicle.cg_to_rear_axle_m
        return math.hypot(lr, half_track) * math.sin(math.atan(half_track / lr))
    half_track, lf = 0.5 * vehicle.track_front_m, vehicle.cg_to_front_axle_m
    angle = math.atan(half_track / lf)
    angle += -delta_rad if wheel is Wheel.FL else delta_rad
    return math.hypot(lf, half_track) * math.sin(angle)


def brake_torque_nm(vehicle: YscVehicleConfig, wheel: Wheel, yaw_moment_nm: float,
                    delta_rad: float) -> float:
    """Brake torque at ``wheel`` (Nm, >= 0) for the yaw moment ``yaw_moment_nm`` (Nm): (26)/(27).

    T = |M| R_w / lever (:func:`brake_lever_m`), unbounded by friction; 0 when the lever
    is below :data:`MIN_LEVER_M`.
    """
    lever = brake_lever_m(vehicle, wheel, delta_rad)
    if not lever >= MIN_LEVER_M:
        return 0.0
    return abs(yaw_moment_nm) * vehicle.wheel_radius_m / lever


def wheel_loads_n(vehicle: YscVehicleConfig, ax_mps2: float, ay_mps2: float) -> Loads:
    """Quasi-static vertical wheel loads (N, each >= 0), in the order FL, FR, RL, RR.

    Static axle loads m g l_r / L (front) and m g l_f / L (rear); ``ax_mps2`` (forward
    positive) moves m a_x h / L from the front axle to the rear; ``ay_mps2`` (left
    positive) moves each axle's share of m a_y h to its right wheels: the axle with
    mass share m_a carries the roll moment m_a a_y h over its track, as if the roll
    stiffness were split as the static load is (the configuration has no roll
    stiffnesses). A wheel lifted off the road carries 0.
    """
    m, h = vehicle.mass_kg, vehicle.cg_height_m
    lf, lr = vehicle.cg_to_front_axle_m, vehicle.cg_to_rear_axle_m
    wheelbase = lf + lr
    pitch_n = m * ax_mps2 * h / wheelbase
    front_n = m * GRAVITY_MPS2 * lr / wheelbase - pitch_n
    rear_n = m * GRAVITY_MPS2 * lf / wheelbase + pitch_n
    roll_front_n = m * (lr / wheelbase) * ay_mps2 * h / vehicle.track_front_m
    roll_rear_n = m * (lf / wheelbase) * ay_mps2 * h / vehicle.track_rear_m
    return (max(0.5 * front_n - roll_front_n, 0.0), max(0.5 * front_n + roll_front_n, 0.0),
            max(0.5 * rear_n - roll_rear_n, 0.0), max(0.5 * rear_n + roll_rear_n, 0.0))


def brake_torque_limit_nm(vehicle: YscVehicleConfig, mu: float, load_n: float) -> float:
    """Return mu F_z R_w (Nm): what a wheel with vertical load ``load_n`` (N) can brake."""
    return mu * load_n * vehicle.wheel_radius_m


class LowerLevelOutput(NamedTuple):
    """The lower level's decision: Table 2 row, braked wheel, brake torques (FL, FR, RL, RR, Nm)."""

    case: int | None
    wheel: Wheel | None  # None: no wheel braked this step
    brake_torque_nm: Loads


NO_BRAKING: Final = (0.0, 0.0, 0.0, 0.0)


def lower_level(vehicle: YscVehicleConfig, mu: float, *, r_radps: float, r_nom_radps: float,
                yaw_moment_nm: float, delta_rad: float, ax_mps2: float,
                ay_mps2: float) -> LowerLevelOutput:
    """Brake the wheel Table 2 picks with the torque of (26)/(27), bounded by mu F_z R_w.

    ``r_radps``/``r_nom_radps`` the yaw rate and its nominal value (rad/s, ISO),
    ``yaw_moment_nm`` M of (25) (Nm, ISO); ``delta_rad`` the road-wheel angle (rad);
    ``ax_mps2``/``ay_mps2`` the measured accelerations for the wheel loads. The table
    picks the wheel from the yaw-rate error alone, and a braked wheel makes a moment of
    one sign only: when M has the other sign (its side-slip term outweighs the yaw-rate
    term), braking that wheel would push against the moment asked for, so no wheel is
    braked. At most one wheel has a torque > 0.
    """
    case = table2_case(r_radps, r_nom_radps)
    if case is None:
        return LowerLevelOutput(None, None, NO_BRAKING)
    wheel = CASE_WHEEL[case]
    if yaw_moment_nm * yaw_moment_sign(wheel) <= 0.0:
        return LowerLevelOutput(case, None, NO_BRAKING)
    torque = brake_torque_nm(vehicle, wheel, yaw_moment_nm, delta_rad)
    if torque > 0.0:
        load = wheel_loads_n(vehicle, ax_mps2, ay_mps2)[wheel]
        torque = min(torque, brake_torque_limit_nm(vehicle, mu, load))
    if not torque > 0.0:
        return LowerLevelOutput(case, None, NO_BRAKING)
    torques = [0.0, 0.0, 0.0, 0.0]
    torques[wheel] = torque
    return LowerLevelOutput(case, wheel, (torques[0], torques[1], torques[2], torques[3]))
