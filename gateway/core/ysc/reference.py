"""Nominal yaw rate and side slip of the upper level, eqs. (21)-(24) of the paper.

The driver's intent, read from the road-wheel angle, is the steady-state response of the
linear single-track model (21), (23), with the cornering stiffnesses at nominal (mu = 1,
as the equations are printed). Friction enters only the limits: the yaw rate a road of
friction mu can carry (22) and the side slip a driver can still handle (24). ISO 8855
signs (counter-clockwise positive); limiting keeps the sign.
"""

from __future__ import annotations

import math

from gateway.core.ysc.single_track import (
    SingleTrackParams,
    steady_state_side_slip_rad,
    steady_state_yaw_rate_radps,
)

# Standard gravity (m/s^2): the ``g`` of (22), (24) and of the wheel loads.
GRAVITY_MPS2: float = 9.80665
# (22): the share of the friction-limited lateral acceleration mu g that the reference may
# ask for; the rest is the margin the tyres need to still respond to a correction.
YAW_RATE_LIMIT_FRICTION_SHARE: float = 0.85
# (24) as printed: beta_limit = atan(0.02 mu g). The 0.02 carries s^2/m (the paper takes
# g in m/s^2 and the argument as a pure number), so the limit is 0.1936 rad (11.1 deg) on
# a dry road (mu = 1) and 0.0588 rad (3.4 deg) on snow (mu = 0.3).
SIDE_SLIP_LIMIT_S2_PER_M: float = 0.02
# At and below this speed both references are 0: (22) grows as 1/V and the steady-state
# model (21)/(23) is a high-speed model; at walking pace there is no skid to control.
REFERENCE_MIN_SPEED_MPS: float = 1.0


def yaw_rate_limit_radps(speed_mps: float, mu: float) -> float:
    """r_limit of (22) (rad/s, >= 0): 0.85 mu g / V; 0 at or below the minimum speed."""
    if speed_mps <= REFERENCE_MIN_SPEED_MPS:
        return 0.0
    return YAW_RATE_LIMIT_FRICTION_SHARE * mu * GRAVITY_MPS2 / speed_mps


def side_slip_limit_rad(mu: float) -> float:
    """beta_limit of (24) (rad, >= 0): atan(0.02 mu g), 0.1936 rad (11.1 deg) at mu = 1."""
    return math.atan(SIDE_SLIP_LIMIT_S2_PER_M * mu * GRAVITY_MPS2)


def _clip(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


def nominal_yaw_rate_radps(
    p: SingleTrackParams, speed_mps: float, delta_rad: float, mu: float
) -> float:
    """r_nom (rad/s): (21) at nominal stiffness, its magnitude limited by (22).

    ``speed_mps`` is V_x (m/s), ``delta_rad`` the road-wheel angle (rad, left positive),
    ``mu`` the road friction of the limit. 0 at or below :data:`REFERENCE_MIN_SPEED_MPS`.
    """
    if speed_mps <= REFERENCE_MIN_SPEED_MPS:
        return 0.0
    r = steady_state_yaw_rate_radps(p, speed_mps, delta_rad)
    return _clip(r, yaw_rate_limit_radps(speed_mps, mu))


def nominal_side_slip_rad(
    p: SingleTrackParams, speed_mps: float, delta_rad: float, mu: float
) -> float:
    """beta_nom (rad): (23) at nominal stiffness, its magnitude limited by (24).

    Arguments as :func:`nominal_yaw_rate_radps`; 0 at or below the minimum speed.
    """
    if speed_mps <= REFERENCE_MIN_SPEED_MPS:
        return 0.0
    beta = steady_state_side_slip_rad(p, speed_mps, delta_rad)
    return _clip(beta, side_slip_limit_rad(mu))
