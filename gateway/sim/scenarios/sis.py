"""Slowly increasing steer (FMVSS 126 S7.6): finds A, the steering-wheel angle at 0.3 g.

At 80 km/h (held by the driver's speed controller) the steering robot turns the wheel
at 13.5 deg/s until the lateral acceleration reaches about 0.55 g. It then returns to
straight, lets the speed recover, and repeats to the other side. For each side, A is
the angle at 0.3 g of a straight line fitted to lateral acceleration over steering
angle, between 0.1 g and 0.375 g. The result is the mean of both sides, rounded to
0.1 deg. The model has no roll, so the standard's roll correction of the lateral
acceleration does not apply.

Criteria:

* A is found on both sides: 0.375 g is reached.
* A lies within 25 % of the linear single-track model's steady-state prediction
  (21): delta = a_y (L + K V^2) / V^2. Below 0.4 g both models should agree (the
  paper's Fig. 9-11), and load transfer, the degressive tyres and the driven front
  axle move A by a few percent, not by a quarter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.sim.ecus.driver import SpeedController
from gateway.sim.ecus.wheels import KPH_PER_MPS
from gateway.sim.models.single_track import single_track_params
from gateway.sim.params import GRAVITY_MPS2, VehicleParams
from gateway.sim.scenarios.base import (
    Criterion,
    DriverCommand,
    DriverView,
    ScenarioOptions,
    ScenarioSetup,
    Trace,
    cruise_pedal_pct,
    entry_speed_kph,
    mu_from_options,
    refuse_amplitude,
)

SIS_RATE_DPS = 13.5  # FMVSS 126 S7.6: steering rate of the slowly increasing steer
DEFAULT_SPEED_KPH = 80.0
STOP_G = 0.55  # the ramp ends at about 0.5 g (FMVSS 126); a margin above the fit range
FIT_LOW_G, FIT_HIGH_G = 0.1, 0.375  # fit range of the lateral acceleration
A_AT_G = 0.3  # A is the angle at 0.3 g
# Safety stop of a ramp that never reaches STOP_G (a low-friction road): the wheel is
# at the rack stop by then on this vehicle.
SWA_LIMIT_DEG = 540.0
RETURN_RATE_DPS = 90.0  # back to straight between the two ramps
RECOVER_S = 3.0  # straight running between the ramps: speed and yaw settle
SETTLE_S = 2.0
LINEAR_TOLERANCE = 0.25  # |A - A_linear| <= 25 % of A_linear


@dataclass(slots=True)
class Ramp:
    """One ramp of the run: scenario-time window and direction (+1 left, -1 right)."""

    sign: float
    start_s: float
    end_s: float | None = None


@dataclass(slots=True)
class SisDriver:
    """Steering robot plus speed controller for the slowly increasing steer."""

    target_mps: float
    speed: SpeedController = field(default_factory=SpeedController)
    ramps: list[Ramp] = field(default_factory=list)
    swa_deg: float = 0.0
    _phase: str = "ramp"
    _phase_start_s: float = 0.0
    _done_s: float | None = None

    def step(self, dt_s: float, view: DriverView) -> DriverCommand:
        """Hold the speed; ramp, return, recover, ramp the other way, return."""
        pedal, brake = self.speed.step(dt_s, self.target_mps, view.vx_mps)
        t = view.t_s
        if t < 0.0:
            return DriverCommand(pedal, brake, 0.0)
        if not self.ramps:
            self.ramps.append(Ramp(+1.0, 0.0))
        ramp = self.ramps[-1]
        if self._phase == "ramp":
            self.swa_deg = ramp.sign * SIS_RATE_DPS * (t - ramp.start_s)
            if abs(view.ay_mps2) >= STOP_G * GRAVITY_MPS2 or abs(self.swa_deg) >= SWA_LIMIT_DEG:
                ramp.end_s = t
                self._phase = "return"
        elif self._phase == "return":
            step = RETURN_RATE_DPS * dt_s
            self.swa_deg -= math.copysign(min(step, abs(self.swa_deg)), self.swa_deg)
            if self.swa_deg == 0.0:
                self._phase, self._phase_start_s = "recover", t
        elif self._phase == "recover" and t - self._phase_start_s >= RECOVER_S:
            if len(self.ramps) < 2:
                self.ramps.append(Ramp(-1.0, t))
                self._phase = "ramp"
            else:
                self._phase, self._done_s = "done", t
        return DriverCommand(pedal, brake, self.swa_deg)

    def finished(self, view: DriverView) -> bool:
        """Done after the second ramp and its recovery."""
        del view
        return self._done_s is not None


@dataclass(frozen=True, slots=True)
class SideResult:
    """The fit of one ramp."""

    sign: float
    a_deg: float | None
    slope_deg_per_g: float | None
    r_squared: float | None


def fit_side(trace: Trace, ramp: Ramp) -> SideResult:
    """Fit |a_y| (g) over |SWA| (deg) between 0.1 g and 0.375 g of one ramp; A at 0.3 g."""
    t = trace["t_s"]
    end = ramp.end_s if ramp.end_s is not None else math.inf
    window = (t >= ramp.start_s) & (t <= end)
    swa = np.abs(trace["steer_wheel_deg"][window])
    ay_g = np.abs(trace["ay_mps2"][window]) / GRAVITY_MPS2
    if ay_g.size == 0 or float(np.max(ay_g)) < FIT_HIGH_G:
        return SideResult(ramp.sign, None, None, None)
    sel = (ay_g >= FIT_LOW_G) & (ay_g <= FIT_HIGH_G)
    if int(np.count_nonzero(sel)) < 3:
        return SideResult(ramp.sign, None, None, None)
    slope, intercept = np.polyfit(swa[sel], ay_g[sel], 1)
    predicted = slope * swa[sel] + intercept
    residual = float(np.sum((ay_g[sel] - predicted) ** 2))
    total = float(np.sum((ay_g[sel] - np.mean(ay_g[sel])) ** 2))
    r2 = 1.0 - residual / total if total > 0.0 else 0.0
    if slope <= 0.0:
        return SideResult(ramp.sign, None, None, r2)
    a_deg = (A_AT_G - float(intercept)) / float(slope)
    return SideResult(ramp.sign, a_deg, 1.0 / float(slope), r2)


def linear_a_deg(params: VehicleParams, speed_mps: float, mu: float) -> float:
    """Steering-wheel angle (deg) for 0.3 g in steady state by (21): a_y (L + K V^2) / V^2."""
    st = single_track_params(params)
    k = st.understeer_coefficient_s2_per_m(mu)
    delta = A_AT_G * GRAVITY_MPS2 * (st.wheelbase_m + k * speed_mps ** 2) / speed_mps ** 2
    return math.degrees(delta) * params.steering.ratio


@dataclass(frozen=True, slots=True)
class SisScenario:
    """The slowly increasing steer."""

    name: str = "sis"
    title: str = "slowly increasing steer (FMVSS 126), finds A at 0.3 g"

    def setup(self, options: ScenarioOptions, params: VehicleParams) -> ScenarioSetup:
        """80 km/h straight, then a ramp to each side."""
        refuse_amplitude(options)
        mu = mu_from_options(options, (1.0, 1.0))
        speed_kph = entry_speed_kph(options, self.name, DEFAULT_SPEED_KPH, 150.0)
        v = speed_kph / KPH_PER_MPS
        return ScenarioSetup(
            name=self.name,
            mu=mu,
            initial_speed_mps=v,
            settle_s=SETTLE_S,
            max_duration_s=60.0,
            driver=SisDriver(v, SpeedController(initial_pedal_pct=cruise_pedal_pct(params, v))),
            settings={"speed_kph": speed_kph, "mu_left": mu.fl, "mu_right": mu.fr,
                      "steer_rate_dps": SIS_RATE_DPS},
        )

    def criteria_text(self, setup: ScenarioSetup, params: VehicleParams) -> list[str]:
        """Describe the set-up and criteria in words."""
        s = setup.settings
        a_lin = linear_a_deg(params, float(s["speed_kph"]) / KPH_PER_MPS, float(s["mu_left"]))
        return [
            (f"set-up: {s['speed_kph']:g} km/h held, steering ramp {SIS_RATE_DPS:g} deg/s "
             f"to {STOP_G:g} g, left then right"),
            (f"A: steering-wheel angle at {A_AT_G:g} g from a line fitted over "
             f"{FIT_LOW_G:g}-{FIT_HIGH_G:g} g"),
            "pass: A found on both sides",
            (f"pass: A within {LINEAR_TOLERANCE * 100:g} % of the single-track (21) "
             f"prediction {a_lin:.1f} deg"),
        ]

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Judge A per side, the mean A, and its agreement with the linear model."""
        driver = setup.driver
        assert isinstance(driver, SisDriver)
        sides = [fit_side(trace, ramp) for ramp in driver.ramps]
        found = [s.a_deg for s in sides if s.a_deg is not None]
        speed = float(setup.settings["speed_kph"]) / KPH_PER_MPS
        a_lin = linear_a_deg(params, speed, float(setup.settings["mu_left"]))
        both = len(found) == 2
        criteria = [Criterion("A found on both sides", "0.375 g reached left and right",
                              float(len(found)), "sides", both)]
        for s in sides:
            side = "left" if s.sign > 0 else "right"
            criteria.append(Criterion(
                f"A {side}", "reported", s.a_deg, "deg", None,
                note="" if s.r_squared is None else f"fit R^2 {s.r_squared:.4f}"))
        if found:
            a = round(float(np.mean(found)), 1)
            deviation = abs(a - a_lin) / a_lin
            criteria.append(Criterion(
                "A (mean of both sides)", f"within {LINEAR_TOLERANCE * 100:g} % of "
                f"{a_lin:.1f} (single-track)", a, "deg",
                both and deviation <= LINEAR_TOLERANCE,
                note=f"{deviation * 100:.1f} % from the single-track prediction"))
        else:
            criteria.append(Criterion("A (mean of both sides)", "found", None, "deg", passed=False))
        return criteria


SIS = SisScenario()


def a_from_criteria(criteria: list[Criterion]) -> float | None:
    """Return the A (deg) of an evaluated SIS run (None if it was not found)."""
    for c in criteria:
        if c.name == "A (mean of both sides)":
            return c.measured
    return None
