"""The side-slip Kalman filter: the 2x2 matrix exponential, the ZOH, convergence, scheduling."""

from __future__ import annotations

import math
import random
from collections.abc import Callable

import pytest

from gateway.config.ysc_models import YscConfig, YscEstimatorConfig
from gateway.core.ysc.kalman import SideSlipEstimator, expm_2x2, expm_phi1_2x2, zoh_discretise
from gateway.core.ysc.single_track import (
    Matrix2,
    SingleTrackParams,
    SingleTrackState,
    lateral_acceleration_mps2,
    single_track_step,
    state_matrices,
)

CFG = YscConfig()
P = SingleTrackParams.from_ysc(CFG.vehicle)
NOISE = CFG.estimator
DT = 0.01  # s, the ESP's sensor cycle
SUBSTEPS = 10  # the simulated car runs at 1 ms between two sensor samples


def _mul(x: Matrix2, y: Matrix2) -> Matrix2:
    return ((x[0][0] * y[0][0] + x[0][1] * y[1][0], x[0][0] * y[0][1] + x[0][1] * y[1][1]),
            (x[1][0] * y[0][0] + x[1][1] * y[1][0], x[1][0] * y[0][1] + x[1][1] * y[1][1]))


def _close(x: Matrix2, y: Matrix2, tol: float) -> bool:
    return all(abs(x[i][j] - y[i][j]) <= tol for i in range(2) for j in range(2))


# --- the matrix exponential -------------------------------------------------------------

def test_expm_of_zero_is_identity() -> None:
    e, phi = expm_phi1_2x2(((0.0, 0.0), (0.0, 0.0)))
    assert e == ((1.0, 0.0), (0.0, 1.0))
    assert phi == ((1.0, 0.0), (0.0, 1.0))


@pytest.mark.parametrize(("a", "d"), [(-0.3, 0.2), (-8.0, -0.5), (3.0, -12.0)])
def test_expm_of_a_diagonal_matrix(a: float, d: float) -> None:
    """exp(diag(a, d)) = diag(e^a, e^d); phi1 = diag((e^a - 1)/a, (e^d - 1)/d)."""
    e, phi = expm_phi1_2x2(((a, 0.0), (0.0, d)))
    assert _close(e, ((math.exp(a), 0.0), (0.0, math.exp(d))), 1e-12 * math.exp(max(a, d)))
    assert _close(phi, (((math.exp(a) - 1) / a, 0.0), (0.0, (math.exp(d) - 1) / d)), 1e-12)


@pytest.mark.parametrize("w", [0.1, 3.0, 20.0])
def test_expm_of_a_rotation_generator(w: float) -> None:
    """exp([[0, -w], [w, 0]]) is the rotation by w; large w goes through the squarings."""
    e = expm_2x2(((0.0, -w), (w, 0.0)))
    assert _close(e, ((math.cos(w), -math.sin(w)), (math.sin(w), math.cos(w))), 1e-11)


@pytest.mark.parametrize("a", [0.0, -2.0, 0.7])
def test_expm_of_a_jordan_block(a: float) -> None:
    """exp([[a, 1], [0, a]]) = e^a [[1, 1], [0, 1]]: repeated eigenvalues need no special case."""
    e = expm_2x2(((a, 1.0), (0.0, a)))
    ea = math.exp(a)
    assert _close(e, ((ea, ea), (0.0, ea)), 1e-13)


def test_phi1_of_a_singular_matrix() -> None:
    """phi1([[0, 1], [0, 0]]) = I + N / 2: the ZOH works when A is singular."""
    _, phi = expm_phi1_2x2(((0.0, 1.0), (0.0, 0.0)))
    assert _close(phi, ((1.0, 0.5), (0.0, 1.0)), 1e-15)


def _expm_by_eigenvalues(x: Matrix2) -> Matrix2:
    """Independent closed form: X = s I + N with N^2 = D I (Cayley-Hamilton)."""
    (a, b), (c, d) = x
    s = 0.5 * (a + d)
    disc = s * s - (a * d - b * c)
    if disc > 0.0:
        w = math.sqrt(disc)
        f0, f1 = math.cosh(w), math.sinh(w) / w
    else:
        w = math.sqrt(-disc)
        f0, f1 = math.cos(w), math.sin(w) / w
    es = math.exp(s)
    return ((es * (f0 + f1 * (a - s)), es * f1 * b), (es * f1 * c, es * (f0 + f1 * (d - s))))


@pytest.mark.parametrize("speed", [2.0, 8.0, 20.0, 45.0])
@pytest.mark.parametrize("dt", [0.001, 0.01, 0.05, 0.5])
def test_expm_of_the_vehicle_matches_the_eigenvalue_closed_form(speed: float, dt: float) -> None:
    """The single-track A dt over the speed range (real and complex eigenvalues)."""
    a, _ = state_matrices(P, speed)
    x = ((a[0][0] * dt, a[0][1] * dt), (a[1][0] * dt, a[1][1] * dt))
    assert _close(expm_2x2(x), _expm_by_eigenvalues(x), 1e-12)


def test_expm_matches_taylor_for_a_tiny_step() -> None:
    """For |A dt| < 4e-5, I + X + X^2/2 is exact to 1e-14 (the next term, X^3/6, < 1e-14)."""
    a, _ = state_matrices(P, 20.0)
    dt = 1e-6
    x = ((a[0][0] * dt, a[0][1] * dt), (a[1][0] * dt, a[1][1] * dt))
    x2 = _mul(x, x)
    taylor = ((1.0 + x[0][0] + 0.5 * x2[0][0], x[0][1] + 0.5 * x2[0][1]),
              (x[1][0] + 0.5 * x2[1][0], 1.0 + x[1][1] + 0.5 * x2[1][1]))
    assert _close(expm_2x2(x), taylor, 1e-14)


def test_expm_is_a_semigroup() -> None:
    """exp(X)^2 = exp(2X) for a matrix that needs several squarings."""
    x = ((-3.1, 2.2), (-0.7, 1.3))
    double = ((2 * x[0][0], 2 * x[0][1]), (2 * x[1][0], 2 * x[1][1]))
    assert _close(_mul(expm_2x2(x), expm_2x2(x)), expm_2x2(double), 1e-11)


def test_expm_rejects_a_non_finite_matrix() -> None:
    with pytest.raises(ValueError, match="non-finite"):
        expm_2x2(((math.nan, 0.0), (0.0, 1.0)))


def test_zoh_input_matrix_matches_integration() -> None:
    """Bd = int_0^dt exp(A s) ds B: the state after dt from 0 with u = 1 (RK4, 1 us steps)."""
    a, b = state_matrices(P, 3.0)
    dt = 0.05
    ad, bd = zoh_discretise(a, b, dt)
    (a11, a12), (a21, a22) = a

    def f(x1: float, x2: float) -> tuple[float, float]:
        return a11 * x1 + a12 * x2 + b[0], a21 * x1 + a22 * x2 + b[1]

    x1 = x2 = 0.0
    h = 1e-6
    for _ in range(round(dt / h)):
        k1 = f(x1, x2)
        k2 = f(x1 + 0.5 * h * k1[0], x2 + 0.5 * h * k1[1])
        k3 = f(x1 + 0.5 * h * k2[0], x2 + 0.5 * h * k2[1])
        k4 = f(x1 + h * k3[0], x2 + h * k3[1])
        x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
    assert bd[0] == pytest.approx(x1, rel=1e-9)
    assert bd[1] == pytest.approx(x2, rel=1e-9)
    # and for an invertible A, Bd = A^-1 (Ad - I) B
    det = a11 * a22 - a12 * a21
    m1, m2 = (ad[0][0] - 1) * b[0] + ad[0][1] * b[1], ad[1][0] * b[0] + (ad[1][1] - 1) * b[1]
    assert bd[0] == pytest.approx((a22 * m1 - a12 * m2) / det, rel=1e-10)
    assert bd[1] == pytest.approx((-a21 * m1 + a11 * m2) / det, rel=1e-10)


# --- the filter ---------------------------------------------------------------------------

def _drive(speed_of_t: Callable[[float], float], steer_amp_deg: float, steer_hz: float,
           duration_s: float, *, seed: int, noisy: bool = True, beta0_rad: float = 0.0,
           filter_speed_mps: float | None = None) -> tuple[list[float], list[float]]:
    """Run the single-track model itself with a steer sine; (true beta, estimate) after 1 s.

    The sensors are sampled every 10 ms with seeded gaussian noise of the filter's own R
    on r and a_y; ``filter_speed_mps`` feeds the filter a fixed speed (no scheduling).
    """
    rng = random.Random(seed)
    est = SideSlipEstimator(P, NOISE)
    x = SingleTrackState(beta0_rad, 0.0)
    truth: list[float] = []
    estimate: list[float] = []
    sigma_r = NOISE.yaw_rate_noise_rms_radps if noisy else 0.0
    sigma_ay = NOISE.lat_accel_noise_rms_mps2 if noisy else 0.0
    for k in range(round(duration_s / DT)):
        t = k * DT
        v = speed_of_t(t)
        delta = math.radians(steer_amp_deg) * math.sin(2 * math.pi * steer_hz * t)
        for _ in range(SUBSTEPS):
            x = single_track_step(P, x, delta, v, DT / SUBSTEPS)
        ay = lateral_acceleration_mps2(P, x, delta, v)
        beta = est.step(DT, v if filter_speed_mps is None else filter_speed_mps, delta,
                        x.yaw_rate_radps + rng.gauss(0.0, sigma_r), ay + rng.gauss(0.0, sigma_ay))
        if t + DT > 1.0:
            truth.append(x.beta_rad)
            estimate.append(beta)
    return truth, estimate


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_converges_on_noisy_sensors(seed: int) -> None:
    """20 m/s, a 4 deg 1 Hz steer sine, from a wrong start: RMS error after 1 s < 1/4 of |beta|."""
    truth, estimate = _drive(lambda t: 20.0, 4.0, 1.0, 6.0, seed=seed, beta0_rad=0.05)
    amplitude = max(abs(b) for b in truth)
    error = _rms([e - b for e, b in zip(estimate, truth, strict=True)])
    assert amplitude > 0.01
    assert error < 0.25 * amplitude
    assert error < 0.003  # rad: a sixth of a degree, against thresholds of several degrees


def test_is_exact_without_noise() -> None:
    """Same model, no noise: the estimate follows beta to the model's integration error."""
    truth, estimate = _drive(lambda t: 20.0, 4.0, 1.0, 4.0, seed=0, noisy=False)
    assert max(abs(e - b) for e, b in zip(estimate, truth, strict=True)) < 1e-5


def _ramp(t: float) -> float:
    return 30.0 - 22.0 * t / 6.0  # 30 m/s down to 8 m/s in 6 s


def test_speed_schedule_follows_a_speed_ramp() -> None:
    """30 -> 8 m/s: the scheduled filter stays exact; one fixed at 30 m/s is biased."""
    truth, scheduled = _drive(_ramp, 2.0, 0.5, 6.0, seed=0, noisy=False)
    _, fixed = _drive(_ramp, 2.0, 0.5, 6.0, seed=0, noisy=False, filter_speed_mps=30.0)
    scheduled_error = _rms([e - b for e, b in zip(scheduled, truth, strict=True)])
    fixed_error = _rms([e - b for e, b in zip(fixed, truth, strict=True)])
    assert scheduled_error < 1e-5
    assert fixed_error > 100 * scheduled_error


def test_speed_ramp_with_noise() -> None:
    truth, estimate = _drive(_ramp, 3.0, 0.5, 6.0, seed=7)
    assert _rms([e - b for e, b in zip(estimate, truth, strict=True)]) < 0.003


def test_covariance_stays_symmetric_and_positive() -> None:
    est = SideSlipEstimator(P, NOISE)
    rng = random.Random(5)
    for k in range(2000):
        est.step(DT, 5.0 + 30.0 * rng.random(), 0.05 * math.sin(k / 30),
                 rng.gauss(0.0, 0.2), rng.gauss(0.0, 3.0))
        (p11, p12), (p21, p22) = est.covariance
        assert p12 == p21
        assert p11 > 0.0
        assert p22 > 0.0
        assert p11 * p22 - p12 * p21 > 0.0


def test_holds_zero_below_the_minimum_speed_and_restarts() -> None:
    """Below min_speed_mps: beta = 0, P back to its start, r taken from the gyro."""
    est = SideSlipEstimator(P, NOISE)
    for _ in range(100):
        est.step(DT, 20.0, 0.05, 0.3, 6.0)
    assert est.state.beta_rad != 0.0
    started = SideSlipEstimator(P, NOISE).covariance
    assert est.covariance != started
    assert est.step(DT, NOISE.min_speed_mps - 0.1, 0.05, 0.3, 6.0) == 0.0
    assert est.state == SingleTrackState(0.0, 0.3)
    assert est.covariance == started
    assert est.covariance == ((NOISE.initial_side_slip_std_rad ** 2, 0.0),
                              (0.0, NOISE.yaw_rate_noise_rms_radps ** 2))


def test_reset_gives_a_fresh_filter() -> None:
    est = SideSlipEstimator(P, NOISE)
    for _ in range(50):
        est.step(DT, 20.0, 0.05, 0.3, 6.0)
    est.reset()
    fresh = SideSlipEstimator(P, NOISE)
    for _ in range(20):
        assert est.step(DT, 15.0, -0.02, -0.1, -2.0) == fresh.step(DT, 15.0, -0.02, -0.1, -2.0)
    assert est.covariance == fresh.covariance


def test_a_zero_time_step_is_a_measurement_update() -> None:
    """Two samples at one time stamp: no prediction, the state moves toward the measurement."""
    est = SideSlipEstimator(P, NOISE)
    est.step(DT, 20.0, 0.0, 0.0, 0.0)
    before = est.state
    est.step(0.0, 20.0, 0.0, 0.2, 0.0)
    assert est.state.yaw_rate_radps > before.yaw_rate_radps


def test_rejects_a_negative_step_and_non_finite_inputs() -> None:
    est = SideSlipEstimator(P, NOISE)
    with pytest.raises(ValueError, match=r"dt_s = -0\.01"):
        est.step(-0.01, 20.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="lat_accel_mps2 = nan"):
        est.step(DT, 20.0, 0.0, 0.0, math.nan)
    with pytest.raises(ValueError, match="speed_mps = inf"):
        est.step(DT, math.inf, 0.0, 0.0, 0.0)


def test_more_gyro_noise_means_less_trust_in_the_gyro() -> None:
    """A noisier gyro (larger R) moves the yaw-rate estimate less toward its reading."""
    quiet = SideSlipEstimator(P, NOISE)
    noisy = SideSlipEstimator(P, YscEstimatorConfig(yaw_rate_noise_rms_radps=0.1))
    for est in (quiet, noisy):
        est.step(DT, 20.0, 0.0, 0.0, 0.0)
        est.step(DT, 20.0, 0.0, 0.2, 0.0)
    assert 0.0 < noisy.state.yaw_rate_radps < quiet.state.yaw_rate_radps
