"""The generic yaw stability controller of section 4.2: upper and lower level in one step.

Each step (10 ms in the gateway):

1. Upper level. The road-wheel angle is the steering wheel angle over the steering ratio;
   the nominal yaw rate and side slip come from (21)-(24)
   (:mod:`~gateway.core.ysc.reference`), the side slip estimate from the Kalman filter
   (:mod:`~gateway.core.ysc.kalman`), and the corrective yaw moment from (25):
   ``M = k_beta (beta_nom - beta) + k_r (r_nom - r)`` with the gains of the speed-scheduled
   table at the measured speed.
2. Activation, with hysteresis (``[ysc.activation]``): an intervention starts at or above
   ``min_speed_mps`` when |r_nom - r| exceeds ``yaw_rate_error_on_radps`` or |beta| exceeds
   ``side_slip_on_fraction_of_limit`` beta_limit (24). It ends when both have stayed below
   their off thresholds for ``off_hold_s``, and at once below ``exit_speed_mps``.
3. Motor torque decision (only while active). A reduction factor falls linearly from 1 at
   the on threshold to 0 at the full-cut threshold, for the yaw-rate error and for the
   side slip each; the smaller one counts. The motor-shaft torque ceiling is the driver's
   drive torque times that factor: ``min(driver, f * max(driver, 0))``. It never lies
   above the driver's torque, so it never raises the torque; a regenerative (negative)
   driver torque is left as it is, since taking braking away from a skidding car is not
   this controller's call. Without a driver torque the ceiling is 0 at a full cut and
   None (no reduction: nothing to scale) otherwise. None while inactive.
4. Lower level (only while active): the wheel of Table 2 braked with the torque of
   (26)/(27), bounded by mu F_z R_w (:mod:`~gateway.core.ysc.lower`).

The output reports M, the references and the estimate in every step, also while
inactive, so a log shows how close the car came to an intervention.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from gateway.config.ysc_models import YscConfig
from gateway.core.ysc.gains import GainTable
from gateway.core.ysc.kalman import SideSlipEstimator
from gateway.core.ysc.lower import NO_BRAKING, Loads, Wheel, lower_level
from gateway.core.ysc.reference import (
    nominal_side_slip_rad,
    nominal_yaw_rate_radps,
    side_slip_limit_rad,
)
from gateway.core.ysc.single_track import SingleTrackParams


@dataclass(frozen=True, slots=True)
class YscMeasurements:
    """One sample of the ESP's sensors, ISO 8855 signs (left / counter-clockwise positive)."""

    speed_mps: float  # V_x of the centre of gravity
    yaw_rate_radps: float
    lat_accel_mps2: float
    long_accel_mps2: float  # forward positive
    steering_wheel_angle_deg: float  # at the steering wheel; over the ratio at the road

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                msg = f"YscMeasurements.{f.name} = {value!r}: not a finite number"
                raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class YscOutput:
    """One step of the controller.

    ``brake_torque_nm``: FL, FR, RL, RR at the wheel (Nm, >= 0, at most one > 0);
    ``torque_limit_nm``: motor-shaft torque ceiling (Nm) while active, None = no reduction;
    ``yaw_moment_nm``: M of (25) (Nm, counter-clockwise positive), also while inactive;
    ``case``/``wheel``: the row of Table 2 and the braked wheel (None: none).
    """

    active: bool
    brake_torque_nm: Loads
    torque_limit_nm: float | None
    r_nom_radps: float
    beta_nom_rad: float
    beta_est_rad: float
    yaw_moment_nm: float
    case: int | None
    wheel: Wheel | None


def _reduction_factor(value: float, on: float, full: float) -> float:
    """1 at or below ``on``, 0 at or above ``full``, linear between."""
    if value <= on:
        return 1.0
    if value >= full:
        return 0.0
    return (full - value) / (full - on)


class YawStabilityController:
    """The generic YSC: :meth:`step` once per sensor sample, time passed in as ``dt_s``.

    ``ysc`` is the ``[ysc]`` configuration, ``gains`` the gain table of (25) designed for it.
    """

    def __init__(self, ysc: YscConfig, gains: GainTable) -> None:
        self._vehicle = ysc.vehicle
        self._p = SingleTrackParams.from_ysc(ysc.vehicle)
        self._mu = ysc.road_friction
        self._gains = gains
        self._steering_ratio = ysc.vehicle.steering_ratio
        act = ysc.activation
        self._min_speed_mps = act.min_speed_mps
        self._exit_speed_mps = act.exit_speed_mps
        self._yaw_on, self._yaw_off = act.yaw_rate_error_on_radps, act.yaw_rate_error_off_radps
        self._yaw_full = act.yaw_rate_error_full_cut_radps
        beta_limit = side_slip_limit_rad(self._mu)  # mu is fixed by the configuration
        self._beta_on = act.side_slip_on_fraction_of_limit * beta_limit
        self._beta_off = act.side_slip_off_fraction_of_limit * beta_limit
        self._beta_full = act.side_slip_full_cut_fraction_of_limit * beta_limit
        self._hold_s = act.off_hold_s
        self._estimator = SideSlipEstimator(self._p, ysc.estimator)
        self._active = False
        self._quiet_s = 0.0

    @property
    def active(self) -> bool:
        """An intervention is in progress."""
        return self._active

    def reset(self) -> None:
        """Back to the start: no intervention, the side-slip filter restarted."""
        self._estimator.reset()
        self._active = False
        self._quiet_s = 0.0

    def step(self, dt_s: float, m: YscMeasurements,
             driver_torque_nm: float | None) -> YscOutput:
        """Advance by ``dt_s`` (s >= 0) with the sample ``m`` and return the decision.

        ``driver_torque_nm``: the driver's motor-shaft torque demand (Nm), None when unknown.
        """
        v = m.speed_mps
        delta = math.radians(m.steering_wheel_angle_deg) / self._steering_ratio
        beta = self._estimator.step(dt_s, v, delta, m.yaw_rate_radps, m.lat_accel_mps2)
        r_nom = nominal_yaw_rate_radps(self._p, v, delta, self._mu)
        beta_nom = nominal_side_slip_rad(self._p, v, delta, self._mu)
        k_beta, k_r = self._gains.gains_at(v)
        yaw_error = r_nom - m.yaw_rate_radps
        moment = k_beta * (beta_nom - beta) + k_r * yaw_error
        abs_yaw_error, abs_beta = abs(yaw_error), abs(beta)
        self._update_activation(dt_s, v, abs_yaw_error, abs_beta)
        if not self._active:
            return YscOutput(active=False, brake_torque_nm=NO_BRAKING, torque_limit_nm=None,
                             r_nom_radps=r_nom, beta_nom_rad=beta_nom, beta_est_rad=beta,
                             yaw_moment_nm=moment, case=None, wheel=None)
        low = lower_level(self._vehicle, self._mu, r_radps=m.yaw_rate_radps,
                          r_nom_radps=r_nom, yaw_moment_nm=moment, delta_rad=delta,
                          ax_mps2=m.long_accel_mps2, ay_mps2=m.lat_accel_mps2)
        factor = min(_reduction_factor(abs_yaw_error, self._yaw_on, self._yaw_full),
                     _reduction_factor(abs_beta, self._beta_on, self._beta_full))
        if driver_torque_nm is None:
            limit = 0.0 if factor == 0.0 else None
        else:
            limit = min(driver_torque_nm, factor * max(driver_torque_nm, 0.0))
        return YscOutput(active=True, brake_torque_nm=low.brake_torque_nm,
                         torque_limit_nm=limit, r_nom_radps=r_nom, beta_nom_rad=beta_nom,
                         beta_est_rad=beta, yaw_moment_nm=moment, case=low.case,
                         wheel=low.wheel)

    def _update_activation(self, dt_s: float, speed_mps: float, abs_yaw_error: float,
                           abs_beta: float) -> None:
        if speed_mps < self._exit_speed_mps:
            self._active = False
            self._quiet_s = 0.0
        elif not self._active:
            if speed_mps >= self._min_speed_mps and (
                    abs_yaw_error > self._yaw_on or abs_beta > self._beta_on):
                self._active = True
                self._quiet_s = 0.0
        elif abs_yaw_error < self._yaw_off and abs_beta < self._beta_off:
            self._quiet_s += dt_s
            if self._quiet_s >= self._hold_s:
                self._active = False
                self._quiet_s = 0.0
        else:
            self._quiet_s = 0.0
