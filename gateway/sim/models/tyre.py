"""Pacejka tyre, eqs. (19)-(20), with combined-slip coupling by normalised slip.

Pure slip (19)/(20): ``F = D sin(C atan(B x - E (B x - atan(B x)))) + S_v``, x = slip + S_h,
with D = mu(Fz) * Fz. The model uses S_h = S_v = 0 (a symmetric tyre: there is no conicity
or ply-steer data for this tyre); :func:`pacejka` keeps them for completeness.

Load sensitivity of the friction, as PAC2002's mu = lambda_mu (p_D1 + p_D2 dfz) with
dfz = (Fz - F_z0) / F_z0: :func:`friction_load_factor` is mu(Fz) / mu_road with
lambda_mu = mu_road / p_D1, so the road's mu is the friction at the data set's nominal
load. The lateral B follows from the cornering stiffness, B = C_alpha(Fz) / (C D(Fz)),
so the friction's load dependence does not change the cornering stiffness
(:func:`lateral_stiffness_factor`), as in MF, where K_y has parameters of its own. The
longitudinal B is held constant: the slip stiffness follows D (it falls by 7 % at twice
F_z0 with the shipped p_Dx2, where the data set's PKX2, PKX3 have it rise by 14 %; the
longitudinal slip stiffness is not what the limit handling turns on).

Combined slip: normalised slip ("friction ellipse by similarity"). Each slip is divided
by the slip at which its pure-slip force peaks, s_x = lambda / lambda_peak,
s_y = alpha / alpha_peak, s = |(s_x, s_y)|; each force is its pure-slip curve evaluated
at the combined magnitude, pointed along its share: F_x = F_x0(s lambda_peak) s_x / s,
F_y = F_y0(s alpha_peak) s_y / s. Why this and not MF's weighting functions G_xa, G_yk:
- it is exactly (19)/(20) when the other slip is zero, and exactly linear (uncoupled)
  in the linear range, so the single-track model stays the small-slip limit;
- when both directions slide, (F_x/D)^2 + (F_y/D)^2 -> 1: the friction ellipse, so a
  spinning or locked wheel loses side force the way ASR and ESP rely on;
- it needs no extra fitted coefficients (we have no combined-slip data for this tyre,
  and the G functions need four more) and costs one square root.

Sign convention (ISO 8855): F_x > 0 drives the wheel forward; slip ratio > 0 when the
wheel turns faster than it rolls; F_y > 0 points left, for a slip angle alpha > 0
(the wheel heading is to the left of its travel).
"""

from __future__ import annotations

import math


def pacejka(
    slip: float,
    stiffness_b: float,
    shape_c: float,
    peak_d: float,
    curvature_e: float,
    *,
    shift_h: float = 0.0,
    shift_v: float = 0.0,
) -> float:
    """Pure-slip Pacejka force (N) at a slip ratio (19) or slip angle in rad (20).

    ``peak_d`` is D (N), normally mu * Fz.
    """
    bx = stiffness_b * (slip + shift_h)
    return peak_d * math.sin(shape_c * math.atan(bx - curvature_e * (bx - math.atan(bx)))) + shift_v


def peak_argument(shape_c: float, curvature_e: float) -> float:
    """Return the value u = B*slip at which the pure-slip force peaks (dimensionless).

    The peak is where C * atan(u - E (u - atan u)) = pi / 2. Needs 1 < C < 2 and E <= 1,
    where the inner function is increasing, so bisection finds the unique root.
    """
    if not 1.0 < shape_c < 2.0:
        msg = f"shape factor C must lie in (1, 2) for a force peak, got {shape_c}"
        raise ValueError(msg)
    if curvature_e > 1.0:
        msg = f"curvature factor E must not exceed 1, got {curvature_e}"
        raise ValueError(msg)
    target = math.tan(math.pi / (2.0 * shape_c))
    lo, hi = 0.0, 1.0
    while hi - curvature_e * (hi - math.atan(hi)) < target:
        hi *= 2.0
    for _ in range(80):  # bisection to double precision
        mid = 0.5 * (lo + hi)
        if mid - curvature_e * (mid - math.atan(mid)) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def elastic_slip_limit(stiffness_b: float, shape_c: float) -> float:
    """Slip (dimensionless) at which the linear tyre, slope B C D, would carry the peak force D.

    A relaxation-length state kappa (tan alpha) is the deflection u / sigma, the carcass
    stiffness is B C D / sigma, so C_x u <= D means kappa <= 1 / (B C): the deflection
    at which the tyre slides.
    """
    return 1.0 / (stiffness_b * shape_c)


def slip_ratio_from_kappa(kappa: float) -> float:
    """Convert the SAE slip kappa = (omega R - V) / |V| into the paper's slip ratio (9).

    Driving (kappa >= 0) the paper divides by omega R: lambda = kappa / (1 + kappa), so a
    spinning wheel tends to 1 instead of infinity; braking it equals kappa.
    """
    if kappa >= 0.0:
        return kappa / (1.0 + kappa)
    return kappa


def combined_forces(
    slip_ratio: float,
    slip_angle_rad: float,
    mu_fz_n: float,
    *,
    b_x: float,
    c_x: float,
    e_x: float,
    u_peak_x: float,
    b_y: float,
    c_y: float,
    e_y: float,
    u_peak_y: float,
    mu_fz_lateral_n: float | None = None,
) -> tuple[float, float]:
    """Longitudinal and lateral tyre force (N, tyre frame) under combined slip.

    ``slip_ratio`` is the paper's lambda (9), ``slip_angle_rad`` alpha (5)-(8),
    ``mu_fz_n`` is D_x = mu_x(Fz) * Fz and ``mu_fz_lateral_n`` D_y = mu_y(Fz) * Fz (None:
    the same as D_x); ``u_peak_*`` come from :func:`peak_argument`. With D_x != D_y the
    sliding forces lie on the friction ellipse of semi-axes D_x, D_y.
    """
    d_y = mu_fz_n if mu_fz_lateral_n is None else mu_fz_lateral_n
    sx = slip_ratio * b_x / u_peak_x
    sy = slip_angle_rad * b_y / u_peak_y
    s = math.sqrt(sx * sx + sy * sy)
    if s < 1e-9:
        # Linear limit: both forces are their slope times the slip (no 0/0).
        return mu_fz_n * b_x * c_x * slip_ratio, d_y * b_y * c_y * slip_angle_rad
    ux = s * u_peak_x
    uy = s * u_peak_y
    fx0 = mu_fz_n * math.sin(c_x * math.atan(ux - e_x * (ux - math.atan(ux))))
    fy0 = d_y * math.sin(c_y * math.atan(uy - e_y * (uy - math.atan(uy))))
    return fx0 * sx / s, fy0 * sy / s


FRICTION_FACTOR_MIN = 0.1  # keeps D > 0 at loads far beyond any data set (dfz > 4)


def friction_load_factor(fz_n: float, fz_nominal_n: float, p_d1: float, p_d2: float) -> float:
    """Peak friction at load ``fz_n`` (N) over the road's mu: (p_D1 + p_D2 dfz) / p_D1.

    dfz = (Fz - F_z0) / F_z0 with ``fz_nominal_n`` = F_z0 (N), PAC2002's p_D1, p_D2
    (dimensionless); floored at :data:`FRICTION_FACTOR_MIN`.
    """
    factor = 1.0 + p_d2 / p_d1 * (fz_n / fz_nominal_n - 1.0)
    return max(factor, FRICTION_FACTOR_MIN)


def lateral_stiffness_factor(b_nominal: float, fz_n: float, fz_axle_n: float,
                             load_sensitivity: float, *, friction_factor: float,
                             friction_factor_axle: float) -> float:
    """Lateral B (1/rad) at load ``fz_n`` (N), cornering stiffness as load_scaled_stiffness.

    ``b_nominal`` is B at the axle's static load ``fz_axle_n`` (N), where the friction
    factor is ``friction_factor_axle``; dividing by the friction factor at ``fz_n``
    keeps the slope B C D, the cornering stiffness, independent of mu(Fz).
    """
    b = load_scaled_stiffness(b_nominal, fz_n, fz_axle_n, load_sensitivity)
    return b * friction_factor_axle / friction_factor


def load_scaled_stiffness(
    b_nominal: float, fz_n: float, fz_nominal_n: float, load_sensitivity: float
) -> float:
    """B at load Fz for a degressive cornering stiffness C(Fz) = C0 r (1 - e (r - 1)), r = Fz/Fz0.

    With D = mu Fz the slope B C D is proportional to B Fz, so B scales by (1 - e (r - 1)),
    kept at or above a fifth of nominal so the curve never turns over at extreme loads.
    """
    factor = 1.0 - load_sensitivity * (fz_n / fz_nominal_n - 1.0)
    return b_nominal * max(factor, 0.2)
