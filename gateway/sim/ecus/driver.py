"""The simulated driver: a speed controller and a path-following (preview) steering model.

Pure code, time passed in. The scenarios choose which parts drive: a launch holds the
pedal, SIS and SWD steer open loop (a steering robot) and hold speed, the double
lane change follows a path through the cones.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from gateway.sim.ecus.pi import PiController

RAD_TO_DEG = 180.0 / math.pi


@dataclass(frozen=True, slots=True)
class SpeedControlTuning:
    """PI from speed error to pedal, proportional braking above the target."""

    kp_pct_per_mps: float = 25.0
    ki_pct_per_mps_s: float = 10.0
    # Braking starts only this far above the target: small overshoots are coasted off.
    brake_deadband_mps: float = 0.5
    brake_kp_bar_per_mps: float = 8.0
    brake_max_bar: float = 60.0


class SpeedController:
    """Holds a target speed with the accelerator (and the brake when far too fast)."""

    def __init__(self, tuning: SpeedControlTuning | None = None,
                 initial_pedal_pct: float = 0.0) -> None:
        self.tuning = tuning or SpeedControlTuning()
        t = self.tuning
        self._pi = PiController(t.kp_pct_per_mps, t.ki_pct_per_mps_s, 0.0, 100.0)
        self._pi.reset(initial_pedal_pct)

    def step(self, dt_s: float, target_mps: float, speed_mps: float) -> tuple[float, float]:
        """Return ``(pedal_pct, brake_bar)`` for this step (``dt_s`` in s, speeds in m/s)."""
        t = self.tuning
        error = target_mps - speed_mps
        pedal = self._pi.step(error, dt_s)
        overspeed = -error - t.brake_deadband_mps
        brake = min(max(overspeed * t.brake_kp_bar_per_mps, 0.0), t.brake_max_bar)
        return (0.0 if brake > 0.0 else pedal), brake


# The transition's shape, the quintic smoothstep s(u) = 10 u^3 - 15 u^4 + 6 u^5 on
# u in [0, 1]: the lowest-order polynomial with s, s' and s'' matching the straight
# pieces at both ends (s = 0 / 1, s' = s'' = 0), so the path's offset, slope and
# curvature are continuous. The half cosine it replaces ends with a curvature step,
# which the driver's curvature feedforward turns into a kink of the steering wheel
# angle. Its peak |s''| is 5.77 (half cosine 4.93). The septic
# 35 u^4 - 84 u^5 + 70 u^6 - 20 u^7 would also make the curvature rate continuous, but
# its peak |s''| is 7.51: 30 % more lateral acceleration on the same length, which on
# the ISO 3888-1 track at 80 km/h leaves the body 0.03 m from the cones instead of
# 0.2 m. The curvature-rate step at the quintic's ends needs no cure: the driver's arm
# lag turns it into a step of the wheel's acceleration, the wheel's rate stays continuous.


def smoothstep(u: float) -> tuple[float, float, float]:
    """Return ``(s, ds/du, d2s/du2)`` of the quintic smoothstep at ``u`` (clamped to [0, 1])."""
    u = min(max(u, 0.0), 1.0)
    u2 = u * u
    return (u2 * u * (10.0 + u * (-15.0 + 6.0 * u)),
            30.0 * u2 * (1.0 - u) * (1.0 - u),
            60.0 * u * (1.0 - u) * (1.0 - 2.0 * u))


@dataclass(frozen=True, slots=True)
class Transition:
    """A lateral move of the path from ``y_from_m`` to ``y_to_m`` over ``[x_start_m, x_end_m]``."""

    x_start_m: float
    x_end_m: float
    y_from_m: float
    y_to_m: float

    @property
    def length_m(self) -> float:
        """Length of the transition along x (m)."""
        return self.x_end_m - self.x_start_m


class LanePath:
    """A path ``y(x)`` made of straight pieces joined by quintic-smoothstep transitions.

    Between transitions ``y`` holds; at every joint ``y``, ``dy/dx`` and ``d2y/dx2``
    are continuous (the path is C2), so its curvature has no steps.
    """

    def __init__(self, y_start_m: float, transitions: Sequence[Transition]) -> None:
        last_x = -math.inf
        last_y = y_start_m
        for i, tr in enumerate(transitions):
            if not tr.x_end_m > tr.x_start_m >= last_x:
                msg = f"transition {i}: x range [{tr.x_start_m}, {tr.x_end_m}] out of order"
                raise ValueError(msg)
            if tr.y_from_m != last_y:
                msg = f"transition {i} starts at y = {tr.y_from_m}, the path is at {last_y}"
                raise ValueError(msg)
            last_x, last_y = tr.x_end_m, tr.y_to_m
        self.y_start_m = y_start_m
        self.transitions = tuple(transitions)

    def _segment(self, x_m: float) -> tuple[Transition | None, float]:
        y = self.y_start_m
        for tr in self.transitions:
            if x_m < tr.x_start_m:
                return None, y
            if x_m <= tr.x_end_m:
                return tr, y
            y = tr.y_to_m
        return None, y

    def derivatives(self, x_m: float) -> tuple[float, float, float]:
        """Return ``(y, dy/dx, d2y/dx2)`` of the path at ``x_m`` (m, -, 1/m)."""
        tr, y_hold = self._segment(x_m)
        if tr is None:
            return y_hold, 0.0, 0.0
        length = tr.length_m
        rise = tr.y_to_m - tr.y_from_m
        s, ds, d2s = smoothstep((x_m - tr.x_start_m) / length)
        return tr.y_from_m + rise * s, rise * ds / length, rise * d2s / (length * length)

    def y(self, x_m: float) -> float:
        """Lateral position of the path at ``x_m`` (m)."""
        return self.derivatives(x_m)[0]

    def slope(self, x_m: float) -> float:
        """``dy/dx`` of the path at ``x_m``."""
        return self.derivatives(x_m)[1]

    def curvature(self, x_m: float) -> float:
        """Signed curvature of the path at ``x_m`` (1/m, positive turning left)."""
        _, d1, d2 = self.derivatives(x_m)
        return d2 / math.pow(1.0 + d1 * d1, 1.5)


@dataclass(frozen=True, slots=True)
class PathFollowerTuning:
    """Preview driver: curvature feedforward, error feedback, the driver's lag and rate limit."""

    # The driver steers for the path curvature this far ahead (s): it covers the arms'
    # lag and the vehicle's yaw build-up.
    feedforward_preview_s: float = 0.1
    # Feedback on the front axle's lateral distance from the path (Stanley's law):
    # delta_fb = heading error + atan(gain * e / v), gain in 1/s.
    lateral_gain_per_s: float = 2.0
    # Neuromuscular lag of the driver's arms, s.
    lag_s: float = 0.1
    # Fastest steering wheel speed a driver produces, deg/s.
    max_rate_dps: float = 800.0


class PathFollower:
    """Steers along a :class:`LanePath`; returns the steering wheel angle (deg).

    Road-wheel angle: the steady-state angle for the path's curvature a little ahead,
    ``(L + K V^2) * kappa`` with the vehicle's understeer coefficient ``K`` (the driver
    knows the car), plus a feedback on the heading error and on the front axle's
    lateral error (the Stanley path-tracking law). The arms' lag and the largest
    steering rate then shape the steering wheel angle.
    """

    def __init__(self, path: LanePath, *, wheelbase_m: float, cg_to_front_axle_m: float,
                 steering_ratio: float, understeer_s2_per_m: float,
                 tuning: PathFollowerTuning | None = None) -> None:
        self.path = path
        self.wheelbase_m = wheelbase_m
        self.cg_to_front_axle_m = cg_to_front_axle_m
        self.steering_ratio = steering_ratio
        self.understeer_s2_per_m = understeer_s2_per_m
        self.tuning = tuning or PathFollowerTuning()
        self.swa_deg = 0.0

    def step(self, dt_s: float, x_m: float, y_m: float, psi_rad: float,
             speed_mps: float) -> float:
        """Advance by ``dt_s`` with the vehicle's pose; return the steering wheel angle (deg)."""
        t = self.tuning
        v = max(speed_mps, 1.0)
        xf = x_m + self.cg_to_front_axle_m * math.cos(psi_rad)
        yf = y_m + self.cg_to_front_axle_m * math.sin(psi_rad)
        kappa = self.path.curvature(xf + v * t.feedforward_preview_s)
        feedforward = (self.wheelbase_m + self.understeer_s2_per_m * v * v) * kappa
        heading_error = math.atan(self.path.slope(xf)) - psi_rad
        # Lateral error of the front axle, measured across the path (small path slopes).
        lateral_error = (self.path.y(xf) - yf) * math.cos(psi_rad)
        delta = feedforward + heading_error + math.atan(t.lateral_gain_per_s * lateral_error / v)
        target = delta * self.steering_ratio * RAD_TO_DEG
        lagged = self.swa_deg + (target - self.swa_deg) * min(dt_s / t.lag_s, 1.0)
        max_step = t.max_rate_dps * dt_s
        self.swa_deg += min(max(lagged - self.swa_deg, -max_step), max_step)
        return self.swa_deg
