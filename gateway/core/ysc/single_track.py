"""Linear single-track (bicycle) model, eq. (1) with the linear tyres (15)-(18).

Pure code shared by the simulation (reference values, the model validation) and the
yaw stability controller (its design model, its Kalman filter, its nominal values).

State x = [beta, r] (side slip at the CG in rad, yaw rate in rad/s), input u = delta
(road-wheel angle, rad), speed V > 0 held constant. ISO 8855 signs: x forward, y left,
yaw and angles positive counter-clockwise.

The paper's C_fo and C_ro are PER TYRE; an axle has two tyres, so the axle cornering
stiffness is 2 C_fo (2 C_ro), and the matrices below carry that factor 2 explicitly:

    A = [[ -2 mu (C_fo + C_ro) / (m V),        -1 + 2 mu (C_ro l_r - C_fo l_f) / (m V^2) ],
         [  2 mu (C_ro l_r - C_fo l_f) / I_z,   -2 mu (C_ro l_r^2 + C_fo l_f^2) / (I_z V) ]]
    B = [  2 mu C_fo / (m V),                    2 mu C_fo l_f / I_z ]

derived from F_f = 2 mu C_fo alpha_f, F_r = 2 mu C_ro alpha_r with (17), (18):
m V (beta' + r) = F_f + F_r, I_z r' = l_f F_f - l_r F_r. (The paper prints A12 with
"C_ro l_r + C_fo l_f"; the derivation gives the difference, as used here, and only then
does the steady state equal (21) and (23) -- a test checks that.)

Lateral acceleration a_y = V (beta' + r).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from gateway.config.ysc_models import YscVehicleConfig


@dataclass(frozen=True, slots=True)
class SingleTrackParams:
    """What the single-track model needs; cornering stiffnesses per tyre (N/rad)."""

    mass_kg: float
    yaw_inertia_kg_m2: float
    lf_m: float
    lr_m: float
    c_front_per_tyre_n_per_rad: float  # C_fo
    c_rear_per_tyre_n_per_rad: float  # C_ro

    @classmethod
    def from_ysc(cls, vehicle: YscVehicleConfig) -> SingleTrackParams:
        """Take the single-track view of the gateway's ``[ysc.vehicle]`` configuration."""
        return cls(
            mass_kg=vehicle.mass_kg,
            yaw_inertia_kg_m2=vehicle.yaw_inertia_kg_m2,
            lf_m=vehicle.cg_to_front_axle_m,
            lr_m=vehicle.cg_to_rear_axle_m,
            c_front_per_tyre_n_per_rad=vehicle.cornering_stiffness_front_n_per_rad,
            c_rear_per_tyre_n_per_rad=vehicle.cornering_stiffness_rear_n_per_rad,
        )

    @property
    def wheelbase_m(self) -> float:
        """L = l_f + l_r (m)."""
        return self.lf_m + self.lr_m

    def understeer_coefficient_s2_per_m(self, mu: float = 1.0) -> float:
        """K in r = V delta / (L + K V^2) (s^2/m); K > 0 understeers. From (21)."""
        cf = mu * self.c_front_per_tyre_n_per_rad
        cr = mu * self.c_rear_per_tyre_n_per_rad
        return self.mass_kg * (self.lr_m * cr - self.lf_m * cf) / (2.0 * cf * cr * self.wheelbase_m)


class SingleTrackState(NamedTuple):
    """Side slip beta (rad) and yaw rate r (rad/s)."""

    beta_rad: float
    yaw_rate_radps: float


Matrix2 = tuple[tuple[float, float], tuple[float, float]]


def state_matrices(
    p: SingleTrackParams, speed_mps: float, mu: float = 1.0
) -> tuple[Matrix2, tuple[float, float]]:
    """Return A (2x2) and B (2) of (1) at speed V (m/s > 0), friction mu (per-tyre C, x2)."""
    if speed_mps <= 0.0:
        msg = f"the single-track model needs a forward speed > 0 m/s, got {speed_mps}"
        raise ValueError(msg)
    m, iz, lf, lr = p.mass_kg, p.yaw_inertia_kg_m2, p.lf_m, p.lr_m
    cf = 2.0 * mu * p.c_front_per_tyre_n_per_rad  # front axle
    cr = 2.0 * mu * p.c_rear_per_tyre_n_per_rad  # rear axle
    v = speed_mps
    a = (
        (-(cf + cr) / (m * v), -1.0 + (cr * lr - cf * lf) / (m * v * v)),
        ((cr * lr - cf * lf) / iz, -(cr * lr * lr + cf * lf * lf) / (iz * v)),
    )
    b = (cf / (m * v), cf * lf / iz)
    return a, b


def derivatives(
    p: SingleTrackParams, state: SingleTrackState, delta_rad: float, speed_mps: float,
    mu: float = 1.0,
) -> tuple[float, float]:
    """(beta', r') of (1) in rad/s and rad/s^2."""
    matrices = state_matrices(p, speed_mps, mu)
    (a11, a12), (a21, a22) = matrices[0]
    b1, b2 = matrices[1]
    beta, r = state
    return a11 * beta + a12 * r + b1 * delta_rad, a21 * beta + a22 * r + b2 * delta_rad


def lateral_acceleration_mps2(
    p: SingleTrackParams, state: SingleTrackState, delta_rad: float, speed_mps: float,
    mu: float = 1.0,
) -> float:
    """a_y = V (beta' + r) (m/s^2)."""
    beta_dot, _ = derivatives(p, state, delta_rad, speed_mps, mu)
    return speed_mps * (beta_dot + state.yaw_rate_radps)


def single_track_step(
    p: SingleTrackParams, state: SingleTrackState, delta_rad: float, speed_mps: float,
    dt_s: float, *, mu: float = 1.0,
) -> SingleTrackState:
    """Advance (1) by ``dt_s`` (s): semi-implicit Euler (r first, then beta with the new r)."""
    matrices = state_matrices(p, speed_mps, mu)
    (a11, a12), (a21, a22) = matrices[0]
    b1, b2 = matrices[1]
    beta, r = state
    r_new = r + dt_s * (a21 * beta + a22 * r + b2 * delta_rad)
    beta_new = beta + dt_s * (a11 * beta + a12 * r_new + b1 * delta_rad)
    return SingleTrackState(beta_new, r_new)


def steady_state_yaw_rate_radps(
    p: SingleTrackParams, speed_mps: float, delta_rad: float, mu: float = 1.0
) -> float:
    """Nominal yaw rate (21) (rad/s): V delta / (L + m V^2 (l_r C_ro - l_f C_fo) / (2 C_fo C_ro L)).

    ``mu`` scales both stiffnesses as in (1); mu = 1 is (21) as printed.
    """
    v = speed_mps
    return v * delta_rad / (p.wheelbase_m + p.understeer_coefficient_s2_per_m(mu) * v * v)


def steady_state_side_slip_rad(
    p: SingleTrackParams, speed_mps: float, delta_rad: float, mu: float = 1.0
) -> float:
    """Nominal side slip (23) (rad): (l_r - l_f m V^2 / (2 C_ro L)) delta / (L + K V^2)."""
    v = speed_mps
    big_l = p.wheelbase_m
    cr = mu * p.c_rear_per_tyre_n_per_rad
    numerator = p.lr_m - p.lf_m * p.mass_kg * v * v / (2.0 * cr * big_l)
    return numerator * delta_rad / (big_l + p.understeer_coefficient_s2_per_m(mu) * v * v)
