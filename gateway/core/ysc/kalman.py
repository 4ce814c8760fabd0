"""Side-slip estimate of the upper level: a linear Kalman filter on the single-track model.

No production sensor measures the side slip beta (the optical ones are test equipment),
so the paper estimates it with a linear Kalman filter on model (1). The filter here:

* states x = [beta, r] (rad, rad/s), input u = delta (road-wheel angle, rad);
* measurements y = [r, a_y]: the ESP's yaw rate and lateral acceleration, with
  a_y = V (beta' + r), so ``C = [[0, 1], [V A11, V (A12 + 1)]]`` and ``D = [0, V B1]``.
  V A11 = -2 (C_fo + C_ro) / m does not depend on the speed: a_y carries beta through the
  tyre forces at every speed, which makes beta observable;
* scheduled with speed: A and B of (1) are taken at the measured V each step and
  discretised exactly for a zero-order hold on delta over the step (``Ad = exp(A dt)``,
  ``Bd = dt phi1(A dt) B``, :func:`expm_phi1_2x2`);
* full covariance propagation ``P = Ad P Ad' + Q dt``, the Joseph-form update
  ``P = (I - K C) P (I - K C)' + K R K'`` (stays positive definite under rounding), and P
  made symmetric after every step;
* below ``min_speed_mps`` it holds beta = 0 and restarts P: A has 1/V and 1/V^2 terms
  and the linear tyre has no meaning at parking speeds.

The noise values (``[ysc.estimator]``, :class:`~gateway.config.ysc_models.YscEstimatorConfig`):

* R of the yaw rate, 0.5 deg/s rms: the upper end of the noise of the MEMS yaw-rate
  sensor of a production ESP (0.3-0.5 deg/s rms).
* R of a_y, 0.4 m/s^2 rms: the accelerometer's own noise (0.1-0.3 m/s^2) plus what it
  reads from road bank and body roll, g sin(2 deg) = 0.34 m/s^2, added in quadrature.
  As a_y sees beta through 2 (C_fo + C_ro) / m (about 160 m/s^2 per rad for the van), a
  0.3 m/s^2 bank error biases beta by only about 0.1 deg.
* Q, white-noise intensities on beta' and r': how wrong the linear tyre is. Near the limit
  the linear tyre over-predicts the lateral force by about 15 % of 0.7 g, taken as
  1 m/s^2 rms with a correlation time of 0.5 s; as white noise of the same low-frequency
  power that is sqrt(2 sigma^2 tau): 0.05 rad/sqrt(s) on beta' (1 m/s^2 / V at 20 m/s)
  and 0.38 rad/s/sqrt(s) on r' (that force on the front axle, 1200 Nm, over I_z).
  Q enters as ``Q dt`` per step, exact to first order in ``dt |A|`` (at 10 ms about 0.1
  at 20 m/s, 0.2 at 10 m/s).

What a linear filter cannot do: past the tyres' limit the real lateral force saturates
while the model's grows with the slip angles, so beta is then mis-estimated (in a plough
the steering keeps growing and the estimate with it). The activation uses beta only with
thresholds far above the linear range, and the yaw-rate error carries the decision there.
"""

from __future__ import annotations

import math

from gateway.config.ysc_models import YscEstimatorConfig
from gateway.core.ysc.single_track import (
    Matrix2,
    SingleTrackParams,
    SingleTrackState,
    state_matrices,
)

# Taylor terms of phi1 after scaling: with |Y|_inf <= 0.25 the first omitted term is
# 0.25^12 / 13! < 1e-17, below double precision.
_TAYLOR_TERMS = 12
_SCALE_NORM = 0.25


def expm_phi1_2x2(x: Matrix2) -> tuple[Matrix2, Matrix2]:
    """``(exp(X), phi1(X))`` of a 2x2 matrix, phi1(X) = sum X^k / (k + 1)! = int_0^1 exp(X s) ds.

    Scaling and squaring: X is halved k times until |X|_inf <= 0.25, phi1 is summed there
    by Horner's rule, exp(Y) = I + Y phi1(Y), and each squaring uses
    exp(2Y) = exp(Y)^2 and phi1(2Y) = (I + exp(Y)) phi1(Y) / 2.
    For the zero-order hold of x' = A x + B u over dt: ``Ad = exp(A dt)``,
    ``Bd = dt phi1(A dt) B``, also when A is singular.
    """
    (a, b), (c, d) = x
    norm = max(abs(a) + abs(b), abs(c) + abs(d))
    if not math.isfinite(norm):
        msg = f"matrix exponential of a matrix with a non-finite entry: {x!r}"
        raise ValueError(msg)
    squarings = 0
    if norm > _SCALE_NORM:
        squarings = math.ceil(math.log2(norm / _SCALE_NORM))
        scale = 2.0 ** -squarings
        a, b, c, d = a * scale, b * scale, c * scale, d * scale
    p11, p12, p21, p22 = 1.0, 0.0, 0.0, 1.0
    for j in range(_TAYLOR_TERMS, 1, -1):  # P = I + Y P / j, innermost term first
        p11, p12, p21, p22 = (
            1.0 + (a * p11 + b * p21) / j, (a * p12 + b * p22) / j,
            (c * p11 + d * p21) / j, 1.0 + (c * p12 + d * p22) / j,
        )
    e11, e12 = 1.0 + a * p11 + b * p21, a * p12 + b * p22
    e21, e22 = c * p11 + d * p21, 1.0 + c * p12 + d * p22
    for _ in range(squarings):
        p11, p12, p21, p22 = (
            0.5 * ((1.0 + e11) * p11 + e12 * p21), 0.5 * ((1.0 + e11) * p12 + e12 * p22),
            0.5 * (e21 * p11 + (1.0 + e22) * p21), 0.5 * (e21 * p12 + (1.0 + e22) * p22),
        )
        e11, e12, e21, e22 = (
            e11 * e11 + e12 * e21, e11 * e12 + e12 * e22,
            e21 * e11 + e22 * e21, e21 * e12 + e22 * e22,
        )
    return ((e11, e12), (e21, e22)), ((p11, p12), (p21, p22))


def expm_2x2(x: Matrix2) -> Matrix2:
    """exp(X) of a 2x2 matrix (see :func:`expm_phi1_2x2`)."""
    return expm_phi1_2x2(x)[0]


def zoh_discretise(
    a: Matrix2, b: tuple[float, float], dt_s: float
) -> tuple[Matrix2, tuple[float, float]]:
    """Exact zero-order-hold discretisation of x' = A x + B u over ``dt_s`` (s): (Ad, Bd)."""
    (a11, a12), (a21, a22) = a
    e, phi = expm_phi1_2x2(((a11 * dt_s, a12 * dt_s), (a21 * dt_s, a22 * dt_s)))
    (f11, f12), (f21, f22) = phi
    b1, b2 = b
    return e, (dt_s * (f11 * b1 + f12 * b2), dt_s * (f21 * b1 + f22 * b2))


class SideSlipEstimator:
    """Kalman estimate of the side slip beta (rad) on model (1), scheduled with speed.

    ``p`` is the design model, ``noise`` the filter's covariances (see the module). One
    :meth:`step` per sensor sample; time comes in as ``dt_s``.
    """

    def __init__(self, p: SingleTrackParams, noise: YscEstimatorConfig) -> None:
        self._p = p
        self._min_speed_mps = noise.min_speed_mps
        self._r_yaw = noise.yaw_rate_noise_rms_radps ** 2
        self._r_ay = noise.lat_accel_noise_rms_mps2 ** 2
        self._q_beta = noise.side_slip_process_noise_rad_per_sqrt_s ** 2
        self._q_yaw = noise.yaw_rate_process_noise_radps_per_sqrt_s ** 2
        self._p0_beta = noise.initial_side_slip_std_rad ** 2
        self._started = False
        self._beta = 0.0
        self._r = 0.0
        self._p11 = self._p0_beta
        self._p12 = 0.0
        self._p22 = self._r_yaw

    @property
    def state(self) -> SingleTrackState:
        """The filter's current [beta (rad), r (rad/s)]."""
        return SingleTrackState(self._beta, self._r)

    @property
    def covariance(self) -> Matrix2:
        """The filter's current P (rad^2, rad^2/s, rad^2/s^2), symmetric."""
        return (self._p11, self._p12), (self._p12, self._p22)

    def reset(self) -> None:
        """Forget everything: the next step starts again from beta = 0 and the measured r."""
        self._started = False
        self._hold(0.0)

    def _hold(self, yaw_rate_radps: float) -> None:
        self._beta, self._r = 0.0, yaw_rate_radps
        self._p11, self._p12, self._p22 = self._p0_beta, 0.0, self._r_yaw

    def step(self, dt_s: float, speed_mps: float, delta_rad: float,
             yaw_rate_radps: float, lat_accel_mps2: float) -> float:
        """Advance by ``dt_s`` (s >= 0) and take the measurements; return beta (rad).

        ``dt_s`` = 0 (two samples at one time stamp) is a measurement update alone.

        ``speed_mps`` V (m/s), ``delta_rad`` the road-wheel angle (rad, left positive),
        ``yaw_rate_radps`` r (rad/s), ``lat_accel_mps2`` a_y (m/s^2), ISO 8855 signs.
        """
        if not dt_s >= 0.0:
            msg = f"dt_s = {dt_s!r}: the filter's time step cannot be negative"
            raise ValueError(msg)
        if not math.isfinite(speed_mps + delta_rad + yaw_rate_radps + lat_accel_mps2):
            self._raise_non_finite(speed_mps, delta_rad, yaw_rate_radps, lat_accel_mps2)
        if speed_mps < self._min_speed_mps:
            self._started = False
            self._hold(yaw_rate_radps)
            return 0.0
        if not self._started:  # the gyro gives r; beta starts at 0 with P0
            self._started = True
            self._hold(yaw_rate_radps)
        v = speed_mps
        a, bvec = state_matrices(self._p, v)
        ad, (bd1, bd2) = zoh_discretise(a, bvec, dt_s)
        (ad11, ad12), (ad21, ad22) = ad
        # Predict.
        beta = ad11 * self._beta + ad12 * self._r + bd1 * delta_rad
        r = ad21 * self._beta + ad22 * self._r + bd2 * delta_rad
        p11, p12, p22 = self._p11, self._p12, self._p22
        # Ad P (P symmetric), then (Ad P) Ad' + Q dt.
        m11, m12 = ad11 * p11 + ad12 * p12, ad11 * p12 + ad12 * p22
        m21, m22 = ad21 * p11 + ad22 * p12, ad21 * p12 + ad22 * p22
        p11 = m11 * ad11 + m12 * ad12 + self._q_beta * dt_s
        p12 = m11 * ad21 + m12 * ad22
        p22 = m21 * ad21 + m22 * ad22 + self._q_yaw * dt_s
        # Update with y = [r, a_y]: C = [[0, 1], [h1, h2]], D = [0, d2].
        (a11, a12), _ = a
        h1, h2, d2 = v * a11, v * (a12 + 1.0), v * bvec[0]
        nu1 = yaw_rate_radps - r
        nu2 = lat_accel_mps2 - (h1 * beta + h2 * r + d2 * delta_rad)
        # P C' (2x2): columns C row 1 = [0, 1] and C row 2 = [h1, h2].
        g11, g21 = p12, p22
        g12, g22 = p11 * h1 + p12 * h2, p12 * h1 + p22 * h2
        s11 = p22 + self._r_yaw
        s12 = g22  # C row 1 P C row 2'
        s22 = h1 * g12 + h2 * g22 + self._r_ay
        det = s11 * s22 - s12 * s12
        i11, i12, i22 = s22 / det, -s12 / det, s11 / det
        k11, k12 = g11 * i11 + g12 * i12, g11 * i12 + g12 * i22
        k21, k22 = g21 * i11 + g22 * i12, g21 * i12 + g22 * i22
        self._beta = beta + k11 * nu1 + k12 * nu2
        self._r = r + k21 * nu1 + k22 * nu2
        # Joseph form: (I - K C) P (I - K C)' + K R K'.
        j11, j12 = 1.0 - k12 * h1, -k11 - k12 * h2
        j21, j22 = -k22 * h1, 1.0 - k21 - k22 * h2
        n11, n12 = j11 * p11 + j12 * p12, j11 * p12 + j12 * p22
        n21, n22 = j21 * p11 + j22 * p12, j21 * p12 + j22 * p22
        ry, ra = self._r_yaw, self._r_ay
        q11 = n11 * j11 + n12 * j12 + k11 * k11 * ry + k12 * k12 * ra
        q12 = n11 * j21 + n12 * j22 + k11 * k21 * ry + k12 * k22 * ra
        q21 = n21 * j11 + n22 * j12 + k21 * k11 * ry + k22 * k12 * ra
        q22 = n21 * j21 + n22 * j22 + k21 * k21 * ry + k22 * k22 * ra
        self._p11, self._p12, self._p22 = q11, 0.5 * (q12 + q21), q22
        return self._beta

    @staticmethod
    def _raise_non_finite(speed_mps: float, delta_rad: float, yaw_rate_radps: float,
                          lat_accel_mps2: float) -> None:
        for name, value in (("speed_mps", speed_mps), ("delta_rad", delta_rad),
                            ("yaw_rate_radps", yaw_rate_radps),
                            ("lat_accel_mps2", lat_accel_mps2)):
            if not math.isfinite(value):
                msg = f"{name} = {value!r}: the side-slip filter needs finite measurements"
                raise ValueError(msg)
        msg = "the side-slip filter's measurements overflow when added"
        raise ValueError(msg)
