"""LQR design of the speed-scheduled gains of M = K e (25) on the single-track model (1).

Offline only: ``asr-gateway ysc-gains`` and the tests import this module, and it is the
one module of the package that imports scipy (the ``sim`` extra). Nothing the gateway
service imports may import it; the service reads the finished table with
:mod:`gateway.core.ysc.gains`, which needs no scipy.

Design model. The plant is (1) with a corrective yaw moment M (Nm) added to the yaw
equation only (a braked wheel's longitudinal force acts about the centre of gravity;
its effect on the lateral force balance is neglected, as in the paper):

    x' = A(V) x + E M,    E = [0, 1/I_z]

with x = actual - nominal, i.e. x = [beta - beta_nom, r - r_nom]. The actual state obeys
x_a' = A x_a + B delta + E M. The nominal values (21)/(23) are the steady state of the
same model for the present steering angle and speed, A x_nom + B delta = 0, and they are
quasi-static: delta and V change slowly against the closed loop's time constants (0.25 s
and less), so x_nom' ~ 0 and subtracting leaves the error dynamics with the same
A and no delta term. Where (22)/(24) limit the nominal values on a low-friction road,
A x_nom + B delta is no longer zero; it is a slowly varying disturbance the feedback works
against, not a change of the dynamics the gains were designed for.

Weights (Bryson's rule): Q = diag(1/beta_max^2, 1/r_max^2), R = 1/M_max^2 from
``[ysc.design]``: a side slip error of beta_max, a yaw rate error of r_max and a yaw
moment of M_max each cost the same. The LQR gain K_lqr = R^-1 E^T P (P from the
continuous algebraic Riccati equation) gives M = -K_lqr x = K_lqr e with
e = nominal - actual, so the table holds K_lqr as it is:
M = k_beta (beta_nom - beta) + k_r (r_nom - r), Nm, counter-clockwise positive (ISO 8855).

The design uses mu = 1 (the tyres at their nominal cornering stiffness): the table is
calibration data for the vehicle, not for one road, and ``ysc.road_friction`` is not part
of its hash. The LQR's classical margins hold at the plant input, not against lower
tyre stiffnesses; for those a test checks that the mu = 1 gains keep the linear closed
loop stable on a road of mu = 0.2 over the table's speeds (with the defaults they lose
stability only below mu = 0.15, above 44 m/s).
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import scipy.linalg

from gateway.config.ysc_models import YscConfig, YscDesignConfig
from gateway.core.ysc.gains import GainTable, design_hash, design_params
from gateway.core.ysc.single_track import Matrix2, SingleTrackParams, state_matrices

# The design model at the tyres' nominal stiffness (see the module docstring).
DESIGN_FRICTION = 1.0
# A last grid speed within this fraction of a step below speed_max is speed_max itself
# (float rounding of min + i * step), not a row of its own a hair away from it.
_GRID_TOLERANCE_STEPS = 1e-6


class DesignError(ValueError):
    """The LQR design failed for a configuration; the message names the speed."""


def design_speeds_mps(design: YscDesignConfig) -> tuple[float, ...]:
    """Return the table's speeds (m/s): speed_min, speed_min + step, ..., speed_max.

    When the range is not a whole number of steps, the last row is speed_max, closer to
    the row before it than one step.
    """
    lo, hi, step = design.speed_min_mps, design.speed_max_mps, design.speed_step_mps
    n_steps = math.floor((hi - lo) / step + _GRID_TOLERANCE_STEPS)
    speeds = [lo + i * step for i in range(n_steps + 1)]
    if hi - speeds[-1] > _GRID_TOLERANCE_STEPS * step:
        speeds.append(hi)
    else:
        speeds[-1] = hi
    return tuple(speeds)


def lqr_gains(p: SingleTrackParams, speed_mps: float,
              design: YscDesignConfig) -> tuple[float, float]:
    """(k_beta Nm/rad, k_r Nm s/rad) of the LQR at ``speed_mps`` (m/s), Bryson weights.

    Raises :class:`DesignError` when the Riccati equation has no stabilising solution
    or the closed loop it gives is not stable.
    """
    a, _ = state_matrices(p, speed_mps, DESIGN_FRICTION)
    a_mat = np.array(a, dtype=float)
    e_mat = np.array([[0.0], [1.0 / p.yaw_inertia_kg_m2]])
    q_mat = np.diag([1.0 / design.side_slip_error_max_rad ** 2,
                     1.0 / design.yaw_rate_error_max_radps ** 2])
    r_mat = np.array([[1.0 / design.yaw_moment_max_nm ** 2]])
    try:
        p_mat = scipy.linalg.solve_continuous_are(a_mat, e_mat, q_mat, r_mat)
    except (np.linalg.LinAlgError, ValueError) as exc:
        msg = f"LQR design at {speed_mps:g} m/s: the Riccati equation has no solution ({exc})"
        raise DesignError(msg) from None
    k = np.linalg.solve(r_mat, e_mat.T @ p_mat)[0]
    k_beta, k_r = float(k[0]), float(k[1])
    poles = closed_loop_poles(p, speed_mps, k_beta, k_r)
    if not (math.isfinite(k_beta) and math.isfinite(k_r)) or max(z.real for z in poles) >= 0:
        msg = (f"LQR design at {speed_mps:g} m/s: gains ({k_beta!r}, {k_r!r}) leave the closed "
               f"loop unstable (poles {poles[0]:.4g}, {poles[1]:.4g})")
        raise DesignError(msg)
    return k_beta, k_r


def design_gain_table(ysc: YscConfig) -> GainTable:
    """Design the gain table of ``[ysc.vehicle]`` and ``[ysc.design]``: one LQR per row."""
    p = SingleTrackParams.from_ysc(ysc.vehicle)
    speeds = design_speeds_mps(ysc.design)
    gains = [lqr_gains(p, v, ysc.design) for v in speeds]
    return GainTable(
        params_hash=design_hash(ysc),
        speeds_mps=speeds,
        k_side_slip_nm_per_rad=tuple(g[0] for g in gains),
        k_yaw_rate_nm_s_per_rad=tuple(g[1] for g in gains),
        params=design_params(ysc),
    )


def closed_loop_matrix(p: SingleTrackParams, speed_mps: float, k_beta: float,
                       k_r: float, *, mu: float = DESIGN_FRICTION) -> Matrix2:
    """Return A - E K of the error dynamics at ``speed_mps`` (m/s); gains Nm/rad, Nm s/rad.

    ``k_beta = k_r = 0`` gives the open loop A; ``mu`` is the road the loop runs on
    (the design's is 1).
    """
    (a11, a12), (a21, a22) = state_matrices(p, speed_mps, mu)[0]
    iz = p.yaw_inertia_kg_m2
    return (a11, a12), (a21 - k_beta / iz, a22 - k_r / iz)


def matrix_poles(m: Matrix2) -> tuple[complex, complex]:
    """Eigenvalues (1/s) of a 2x2 matrix, the one with the larger real part first."""
    (m11, m12), (m21, m22) = m
    half_trace = (m11 + m22) / 2.0
    root = cmath.sqrt(half_trace * half_trace - (m11 * m22 - m12 * m21))
    first, second = half_trace + root, half_trace - root
    return (first, second) if first.real >= second.real else (second, first)


def closed_loop_poles(p: SingleTrackParams, speed_mps: float, k_beta: float,
                      k_r: float, *, mu: float = DESIGN_FRICTION) -> tuple[complex, complex]:
    """Poles (1/s) of the closed loop :func:`closed_loop_matrix`, the slower one first."""
    return matrix_poles(closed_loop_matrix(p, speed_mps, k_beta, k_r, mu=mu))


def damping_ratio(m: Matrix2) -> float:
    """Return zeta of det(sI - m) = s^2 + 2 zeta w_n s + w_n^2 (> 1: two real poles).

    NaN when det(m) <= 0 (a pole at or right of the origin has no damping ratio).
    """
    (m11, m12), (m21, m22) = m
    det = m11 * m22 - m12 * m21
    if det <= 0.0:
        return math.nan
    return -(m11 + m22) / (2.0 * math.sqrt(det))
