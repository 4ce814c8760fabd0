"""What a scenario is: set-up (road, initial state, driver program) and pass/fail criteria.

A scenario is pure: :meth:`Scenario.setup` builds the run from the options and the
vehicle parameters, the runner (:mod:`gateway.sim.run.offline` or
:mod:`gateway.sim.run.realtime`) runs it, and :meth:`Scenario.evaluate` judges the trace.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

from gateway.sim.ecus.vcu import VcuTuning
from gateway.sim.ecus.wheels import Quad
from gateway.sim.models.road_loads import aero_drag_n
from gateway.sim.models.torque_map import SpeedTorqueEnvelope
from gateway.sim.params import GRAVITY_MPS2, RPM_TO_RADPS, VehicleParams
from gateway.sim.trace import FloatArray

Trace = Mapping[str, FloatArray]


class ScenarioError(ValueError):
    """Options that do not make a valid run of this scenario; the message says which."""


@dataclass(frozen=True, slots=True)
class Criterion:
    """One judged (or reported) quantity of a run.

    ``passed`` is None for a figure that is reported but not judged (e.g. the lateral
    displacement of an SWD run below 5 A, where FMVSS 126 sets no limit).
    """

    name: str
    requirement: str  # the limit as text, e.g. "<= 15 %"
    measured: float | None  # None: could not be measured (counts as failed if judged)
    unit: str
    passed: bool | None
    note: str = ""

    def to_json(self) -> dict[str, object]:
        """Return the summary.json object of this criterion."""
        finite = self.measured is not None and math.isfinite(self.measured)
        return {
            "name": self.name,
            "requirement": self.requirement,
            "measured": self.measured if finite else None,
            "unit": self.unit,
            "passed": self.passed,
            "note": self.note,
        }


@dataclass(frozen=True, slots=True)
class ScenarioOptions:
    """The command-line knobs; None means the scenario's default."""

    mu: tuple[float, ...] | None = None  # one value (every wheel) or left, right
    speed_kph: float | None = None
    amplitude: float | None = None  # SWD amplitude as a multiple of A
    swa_a_deg: float | None = None  # SWD: A from an earlier SIS (else the runner finds it)
    asr: bool = True  # False: the gateway does not get the ESP's requests (--no-asr)


@dataclass(frozen=True, slots=True)
class DriverView:
    """What the driver (or steering robot) sees at one physics step."""

    t_s: float  # scenario time (s), 0 at the start of the manoeuvre
    x_m: float
    y_m: float
    psi_rad: float
    vx_mps: float
    ay_mps2: float


@dataclass(frozen=True, slots=True)
class DriverCommand:
    """The driver's (robot's) inputs for one physics step."""

    pedal_pct: float
    brake_bar: float  # master cylinder pressure
    steer_wheel_deg: float


class DriverProgram(Protocol):
    """The driver of a scenario, called every physics step."""

    def step(self, dt_s: float, view: DriverView) -> DriverCommand:
        """Return the inputs for the step starting at ``view.t_s``."""
        ...

    def finished(self, view: DriverView) -> bool:
        """Tell whether the manoeuvre is over and the run may stop."""
        ...


@dataclass(frozen=True, slots=True)
class ScenarioSetup:
    """One run, ready for a runner."""

    name: str
    mu: Quad  # tyre-road friction per wheel (FL, FR, RL, RR)
    initial_speed_mps: float
    # The ECUs and the gateway start up and the driver settles the speed before t = 0;
    # the trace starts at 0.
    settle_s: float
    max_duration_s: float  # hard stop of the manoeuvre (scenario time)
    driver: DriverProgram
    settings: Mapping[str, float | str] = field(default_factory=dict)  # for summary.json
    start_x_m: float = 0.0  # earth-fixed x of the centre of gravity at the start
    # The VCU's calibration for this run (None: the default pedal map and coast regen).
    vcu_tuning: VcuTuning | None = None


class Scenario(Protocol):
    """A manoeuvre with its criteria."""

    @property
    def name(self) -> str:
        """The scenario's name on the command line, e.g. ``launch-low-mu``."""
        ...

    @property
    def title(self) -> str:
        """One line saying what the manoeuvre is."""
        ...

    def setup(self, options: ScenarioOptions, params: VehicleParams) -> ScenarioSetup:
        """Build the run; raises :class:`ScenarioError` for options that do not fit."""
        ...

    def criteria_text(self, setup: ScenarioSetup, params: VehicleParams) -> list[str]:
        """Describe the set-up and pass criteria in words, printed before the results."""
        ...

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Judge the trace of a run made from ``setup``."""
        ...


def all_passed(criteria: list[Criterion]) -> bool:
    """Tell whether every judged criterion passed (reported-only ones do not count)."""
    return all(c.passed for c in criteria if c.passed is not None)


# Below this the lateral manoeuvres are meaningless and the driver models untuned.
MIN_ENTRY_SPEED_KPH = 20.0


def entry_speed_kph(options: ScenarioOptions, scenario: str, default_kph: float,
                    max_kph: float) -> float:
    """Entry speed (km/h) from ``--speed-kph`` or ``default_kph``; refused outside the range."""
    speed_kph = options.speed_kph if options.speed_kph is not None else default_kph
    if not MIN_ENTRY_SPEED_KPH <= speed_kph <= max_kph:
        msg = (f"--speed-kph {speed_kph} is outside {MIN_ENTRY_SPEED_KPH:g}..{max_kph:g} km/h "
               f"for {scenario}")
        raise ScenarioError(msg)
    return speed_kph


def refuse_amplitude(options: ScenarioOptions) -> None:
    """Raise :class:`ScenarioError` when ``--amplitude`` is given: only swd has one."""
    if options.amplitude is not None:
        msg = "--amplitude applies to swd only"
        raise ScenarioError(msg)


def mu_from_options(options: ScenarioOptions, default: tuple[float, float]) -> Quad:
    """Per-wheel friction from ``--mu``: one value for every wheel, or left and right.

    ``default`` is (left, right).
    """
    values = options.mu if options.mu is not None else default
    if len(values) == 1:
        left = right = values[0]
    elif len(values) == 2:
        left, right = values
    else:
        msg = f"--mu takes one value or two (left,right), got {len(values)}"
        raise ScenarioError(msg)
    for v in (left, right):
        if not 0.05 <= v <= 1.5:
            msg = f"--mu {v} is outside 0.05..1.5 (ice to racing slick)"
            raise ScenarioError(msg)
    return Quad(left, right, left, right)


def cruise_pedal_pct(params: VehicleParams, speed_mps: float,
                     vcu: VcuTuning | None = None) -> float:
    """Pedal (%) that holds ``speed_mps`` on a level road: the driver's feel for cruising.

    Inverts the VCU's pedal map for the road load (aero and rolling resistance), so a
    run that starts at speed does not first lose speed while the speed controller's
    integral builds up.
    """
    tuning = vcu or VcuTuning()
    road = params.road_loads
    force_n = (aero_drag_n(road, speed_mps)
               + road.rolling_resistance_coefficient * params.chassis.mass_kg * GRAVITY_MPS2)
    k = params.transmission.reduction_ratio
    r = params.wheels.effective_radius_m
    torque_nm = force_n * r / (k * params.transmission.efficiency)
    motor_rpm = speed_mps / r * k / RPM_TO_RADPS
    envelope = SpeedTorqueEnvelope(params.speed_torque_map, params.battery.charge_power_max_kw)
    available = envelope.motoring_limit_nm(motor_rpm)
    if available <= 0.0:
        return 100.0
    travel = math.pow(min(torque_nm / available, 1.0), 1.0 / tuning.pedal_exponent)
    return tuning.pedal_deadband_pct + travel * (100.0 - tuning.pedal_deadband_pct)
