"""Linear single-track model (1), (15)-(18) and the reference values (21), (23)."""

from __future__ import annotations

import math

import pytest

from gateway.sim.models.single_track import (
    SingleTrackState,
    derivatives,
    lateral_acceleration_mps2,
    single_track_params,
    single_track_step,
    state_matrices,
    steady_state_side_slip_rad,
    steady_state_yaw_rate_radps,
)
from gateway.sim.params import default_vehicle_params

SP = single_track_params(default_vehicle_params())
V = 80.0 / 3.6


def test_matrices_use_axle_stiffness_twice_the_per_tyre_value() -> None:
    """A and B of (1) with C_fo, C_ro per tyre: every stiffness term carries the factor 2."""
    (a11, a12), (a21, a22) = state_matrices(SP, V)[0]
    b1, b2 = state_matrices(SP, V)[1]
    m, iz, lf, lr = SP.mass_kg, SP.yaw_inertia_kg_m2, SP.lf_m, SP.lr_m
    cf, cr = SP.c_front_per_tyre_n_per_rad, SP.c_rear_per_tyre_n_per_rad
    assert a11 == pytest.approx(-2 * (cf + cr) / (m * V))
    assert a12 == pytest.approx(-1 + 2 * (cr * lr - cf * lf) / (m * V * V))
    assert a21 == pytest.approx(2 * (cr * lr - cf * lf) / iz)
    assert a22 == pytest.approx(-2 * (cr * lr * lr + cf * lf * lf) / (iz * V))
    assert b1 == pytest.approx(2 * cf / (m * V))
    assert b2 == pytest.approx(2 * cf * lf / iz)


def test_matrices_follow_from_the_linear_tyres() -> None:
    """(1) is the force balance of (15)-(18): m V (beta' + r) = Ff + Fr, I r' = lf Ff - lr Fr."""
    beta, r, delta = 0.01, 0.05, 0.03
    state = SingleTrackState(beta, r)
    beta_dot, r_dot = derivatives(SP, state, delta, V)
    alpha_f = delta - (beta + SP.lf_m * r / V)  # (17)
    alpha_r = -(beta - SP.lr_m * r / V)  # (18)
    f_f = 2 * SP.c_front_per_tyre_n_per_rad * alpha_f  # (15), two tyres
    f_r = 2 * SP.c_rear_per_tyre_n_per_rad * alpha_r  # (16), two tyres
    assert SP.mass_kg * V * (beta_dot + r) == pytest.approx(f_f + f_r)
    assert SP.yaw_inertia_kg_m2 * r_dot == pytest.approx(SP.lf_m * f_f - SP.lr_m * f_r)


@pytest.mark.parametrize("speed_kph", [30.0, 80.0, 120.0])
@pytest.mark.parametrize("mu", [1.0, 0.4])
def test_steady_state_of_1_is_21_and_23(speed_kph: float, mu: float) -> None:
    """-A^-1 B delta equals the nominal yaw rate (21) and side slip (23)."""
    v = speed_kph / 3.6
    delta = 0.02
    (a11, a12), (a21, a22) = state_matrices(SP, v, mu)[0]
    b1, b2 = state_matrices(SP, v, mu)[1]
    det = a11 * a22 - a12 * a21
    beta = -(a22 * b1 - a12 * b2) * delta / det
    r = -(-a21 * b1 + a11 * b2) * delta / det
    assert r == pytest.approx(steady_state_yaw_rate_radps(SP, v, delta, mu), rel=1e-9)
    assert beta == pytest.approx(steady_state_side_slip_rad(SP, v, delta, mu), rel=1e-9)


def test_time_response_settles_on_21() -> None:
    """Stepping (1) at 1 kHz from rest settles on (21), and a_y on V r."""
    delta = 0.015
    state = SingleTrackState(0.0, 0.0)
    for _ in range(5000):
        state = single_track_step(SP, state, delta, V, 0.001)
    r_ss = steady_state_yaw_rate_radps(SP, V, delta)
    assert state.yaw_rate_radps == pytest.approx(r_ss, rel=1e-6)
    assert lateral_acceleration_mps2(SP, state, delta, V) == pytest.approx(V * r_ss, rel=1e-5)


def test_vehicle_understeers_moderately() -> None:
    """K > 0 with a characteristic speed sqrt(L / K) between 70 and 130 km/h."""
    k = SP.understeer_coefficient_s2_per_m()
    assert k > 0.0
    assert 70.0 <= math.sqrt(SP.wheelbase_m / k) * 3.6 <= 130.0


def test_speed_must_be_positive() -> None:
    """(1) is singular at V = 0: a clear error instead of a division by zero."""
    with pytest.raises(ValueError, match="forward speed > 0"):
        state_matrices(SP, 0.0)
