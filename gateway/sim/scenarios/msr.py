"""Lift-off with full regeneration at 50 km/h on µ 0.1: MSR must limit the regen, not switch it.

The driver holds 50 km/h, then releases the pedal at t = 0 and coasts. The VCU is
calibrated for one-pedal driving: a released pedal asks for the full regenerative
torque of the map at every speed (at 50 km/h the battery's 50 kW charge limit, about
116 Nm at the motor). On µ 0.1 the front tyres carry about a quarter of that, so the
drive wheels lock unless the ESP's MSR limits the regeneration to what the road
takes, a partial (negative) MSR floor held as long as the driver's demand is deeper.

Criteria (issue table), from t = 0:

* front wheel slip (9) never below -12 %;
* at most one MSR on/off transition (an edge of ``MSR_Request``, either way) in any
  1 s window: the request is a continuous limit, not a toggle;
* regenerated energy at least 60 % of what the µ-limited wheel force allows.

The µ-limited bound is computed from the model, not measured. Each front tyre passes
at most its peak Pacejka force ``µ Fz``. A braking force ``F`` at the front contact
patches moves ``h F / L`` onto the front axle (the model's quasi-static load transfer,
:class:`~gateway.sim.models.load_transfer.LoadTransfer`), so the axle's limit solves
``F = µ Fz_front(F)``, ``Fz_front = m g lr / L + h F / L``. The bound at the tyres is
that force over the distance the vehicle travels, never more than the driver asked for::

    E_max = sum over trace steps of min(µ Fz_front, F_driver) * vx * dt
    F_driver = |driver demand| * k / (eta R)   (motor torque seen at the tyres in regen)

The regenerated energy is measured at the motor shaft, ``sum max(-T_m w_m, 0) dt``: the
driveline loss (eta) counts against the run, so a share of 60 % is conservative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.sim.ecus.driver import SpeedController
from gateway.sim.ecus.vcu import VcuTuning
from gateway.sim.ecus.wheels import KPH_PER_MPS
from gateway.sim.models.load_transfer import LoadTransfer
from gateway.sim.params import RPM_TO_RADPS, VehicleParams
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

DEFAULT_SPEED_KPH = 50.0
DEFAULT_MU = 0.1  # issue table: packed snow / ice under every wheel
SLIP_LIMIT = -0.12  # issue table: front wheel slip stays within -12 %
TRANSITIONS_PER_WINDOW_MAX = 1  # issue table: at most one MSR on/off transition ...
TRANSITION_WINDOW_S = 1.0  # ... per second
ENERGY_SHARE_MIN = 0.60  # regenerated energy >= 60 % of the µ-limited bound
# Five seconds of coasting: an on/off MSR toggles at about 2.3 Hz here, so a toggle
# shows ten times over; the van loses about 10 km/h meanwhile, regen stays available.
COAST_S = 5.0
# The speed controller settles the gateway (start-up slew) and the ESP (its counterpart
# check) at 50 km/h before the pedal is released.
SETTLE_S = 1.5
# Trace times are sums of 10 ms steps: 1 ns is far above their round-off, far below a step.
_TIME_ROUND_OFF_S = 1e-9
# The load transfer moves 2 % of the axle load for µ 0.1; ten rounds reach 1e-15.
_FIXED_POINT_ITERATIONS = 10


def full_regen_vcu(params: VehicleParams) -> VcuTuning:
    """VCU calibration whose released pedal asks for the map's full regeneration.

    The VCU caps its coast regeneration at the map's regen limit at the present speed
    (battery charge power, low-speed fade), so a coast torque of the map's largest
    regen torque is the full envelope everywhere.
    """
    deepest = max(p[2] for p in params.speed_torque_map.points)
    return VcuTuning(coast_regen_nm=deepest)


def mu_limited_front_force_n(params: VehicleParams, mu: float) -> float:
    """Largest braking force (N) of the front axle at friction ``mu`` (module docstring)."""
    loads = LoadTransfer(params.chassis)
    force = 0.0
    for _ in range(_FIXED_POINT_ITERATIONS):
        fl, fr, _, _ = loads.loads_n(-force, 0.0, 1.0)
        force = mu * (fl + fr)
    return force


def regen_bound_j(trace: Trace, params: VehicleParams, mu: float) -> float:
    """Regenerated energy (J) the µ-limited front force allows along ``trace``.

    Each step counts ``min(µ-limited force, driver's regen force) * vx * dt``: the force
    over the distance, never more than the driver asked for.
    """
    t = trace["t_s"]
    if t.size < 2:
        return 0.0
    tr = params.transmission
    to_tyre_n = tr.reduction_ratio / (tr.efficiency * params.wheels.effective_radius_m)
    driver_n = np.maximum(-trace["driver_demand_nm"], 0.0) * to_tyre_n
    force = np.minimum(mu_limited_front_force_n(params, mu), driver_n)
    power = force * np.maximum(trace["vx_mps"], 0.0)
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))


def regenerated_j(trace: Trace) -> float:
    """Mechanical energy (J) the motor took from the wheels: sum of max(-T w, 0) dt."""
    t = trace["t_s"]
    if t.size < 2:
        return 0.0
    power = np.maximum(-trace["motor_torque_nm"] * trace["motor_speed_rpm"] * RPM_TO_RADPS,
                       0.0)
    return float(np.sum(0.5 * (power[1:] + power[:-1]) * np.diff(t)))


def most_transitions_in_window(t: np.ndarray, flag: np.ndarray, window_s: float) -> int:
    """Largest number of edges of ``flag`` (0 -> 1 or 1 -> 0) within any ``window_s``."""
    on = flag > 0.5
    edges = t[1:][on[1:] != on[:-1]]
    if edges.size == 0:
        return 0
    # For each edge, the edges in [edge, edge + window): the window starting there. The
    # sample times carry float round-off; edges a window apart count as apart.
    ends = np.searchsorted(edges, edges + window_s - _TIME_ROUND_OFF_S, side="left")
    return int(np.max(ends - np.arange(edges.size)))


@dataclass(slots=True)
class LiftOff:
    """Hold the entry speed before t = 0, then release the pedal and coast straight."""

    target_mps: float
    speed: SpeedController = field(default_factory=SpeedController)

    def step(self, dt_s: float, view: DriverView) -> DriverCommand:
        """Speed control before t = 0; pedal and brake released from t = 0."""
        if view.t_s < 0.0:
            pedal, brake = self.speed.step(dt_s, self.target_mps, view.vx_mps)
            return DriverCommand(pedal, brake, 0.0)
        return DriverCommand(0.0, 0.0, 0.0)

    def finished(self, view: DriverView) -> bool:
        """Done after the coast."""
        return view.t_s >= COAST_S


@dataclass(frozen=True, slots=True)
class MsrLowMuScenario:
    """Coasting with full regeneration onto low friction."""

    name: str = "msr-low-mu"
    title: str = "lift-off with full regeneration on low friction (MSR as a regen limit)"

    def setup(self, options: ScenarioOptions, params: VehicleParams) -> ScenarioSetup:
        """Cruise at the entry speed (``--speed-kph``) on ``--mu``, pedal released at t = 0."""
        refuse_amplitude(options)
        mu = mu_from_options(options, (DEFAULT_MU, DEFAULT_MU))
        speed_kph = entry_speed_kph(options, self.name, DEFAULT_SPEED_KPH, 100.0)
        v = speed_kph / KPH_PER_MPS
        return ScenarioSetup(
            name=self.name,
            mu=mu,
            initial_speed_mps=v,
            settle_s=SETTLE_S,
            max_duration_s=COAST_S + 1.0,
            driver=LiftOff(v, SpeedController(initial_pedal_pct=cruise_pedal_pct(params, v))),
            settings={
                "speed_kph": speed_kph,
                "mu_left": mu.fl,
                "mu_right": mu.fr,
                "coast_s": COAST_S,
                "mu_limited_front_force_n": mu_limited_front_force_n(params,
                                                                     min(mu.fl, mu.fr)),
                "asr": "honoured" if options.asr else "not honoured (--no-asr)",
            },
            vcu_tuning=full_regen_vcu(params),
        )

    def criteria_text(self, setup: ScenarioSetup, params: VehicleParams) -> list[str]:
        """Describe the set-up and criteria in words."""
        del params
        s = setup.settings
        return [
            (f"set-up: {s['speed_kph']:g} km/h held on mu {s['mu_left']:g} left / "
             f"{s['mu_right']:g} right, pedal released at t = 0, coast for "
             f"{s['coast_s']:g} s with full regeneration (one-pedal VCU calibration)"),
            f"pass: front wheel slip (9) >= {SLIP_LIMIT * 100:g} % for t >= 0",
            (f"pass: at most {TRANSITIONS_PER_WINDOW_MAX} MSR on/off transition in any "
             f"{TRANSITION_WINDOW_S:g} s"),
            (f"pass: regenerated energy (motor shaft) >= {ENERGY_SHARE_MIN * 100:g} % of the "
             f"mu-limited bound: front axle force {float(s['mu_limited_front_force_n']):.0f} N "
             "(mu x the model's front axle load with load transfer) x distance, at most the "
             "driver's regen force"),
        ]

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Deepest front slip, MSR edges per second and the regenerated energy share."""
        t = trace["t_s"]
        coast = t >= 0.0
        tc = t[coast]
        sub = {name: column[coast] for name, column in trace.items()}
        if tc.size < 2:
            return [Criterion("coast recorded", ">= 2 samples", float(tc.size), "-",
                              passed=False)]
        slip = np.minimum(sub["slip_fl"], sub["slip_fr"])
        deepest = float(np.min(slip))
        criteria = [Criterion(
            "deepest front wheel slip", f">= {SLIP_LIMIT * 100:g}", deepest * 100.0, "%",
            deepest >= SLIP_LIMIT,
            note=f"mean {float(np.mean(slip)) * 100:.1f} %, at {float(tc[np.argmin(slip)]):.2f} s")]
        msr = sub["msr_request"]
        most = most_transitions_in_window(tc, msr, TRANSITION_WINDOW_S)
        edges = int(np.count_nonzero((msr[1:] > 0.5) != (msr[:-1] > 0.5)))
        duration = float(tc[-1] - tc[0])
        criteria.append(Criterion(
            f"MSR on/off transitions in any {TRANSITION_WINDOW_S:g} s",
            f"<= {TRANSITIONS_PER_WINDOW_MAX}", float(most), "-",
            most <= TRANSITIONS_PER_WINDOW_MAX,
            note=f"{edges} in {duration:.2f} s, MSR on {float(np.mean(msr > 0.5)) * 100:.0f} % "
                 "of the time"))
        mu = min(setup.mu.fl, setup.mu.fr)
        bound = regen_bound_j(sub, params, mu)
        got = regenerated_j(sub)
        share = got / bound if bound > 0.0 else math.nan
        criteria.append(Criterion(
            "regenerated energy (motor shaft)", f">= {ENERGY_SHARE_MIN * bound / 1e3:.2f}",
            got / 1e3, "kJ", bound > 0.0 and share >= ENERGY_SHARE_MIN,
            note=f"{share * 100:.1f} % of the mu-limited {bound / 1e3:.2f} kJ"))
        regen = sub["motor_torque_nm"]
        criteria.append(Criterion("mean motor torque while coasting", "reported",
                                  float(np.mean(regen)), "Nm", None,
                                  note=f"range {float(np.min(regen)):.1f} .. "
                                       f"{float(np.max(regen)):.1f} Nm"))
        return criteria


MSR_LOW_MU = MsrLowMuScenario()
