"""ISO 3888-1 double lane change at 80 km/h, driven by the path-following driver model.

Track (ISO 3888-1, Table 1), with b the vehicle width:

====  =========  ====================  ==================================
sect  length m   lane width m          lateral position
====  =========  ====================  ==================================
1     15         1.1 b + 0.25          entry lane
2     30         -                     (lane change)
3     25         b + 1                 offset 3.5 m to the left
4     25         -                     (lane change back)
5     15         1.3 b + 0.25          exit lane
6     15         1.3 b + 0.25          exit lane
====  =========  ====================  ==================================

The 3.5 m offset is taken between the right-hand cone lines of section 1 and
section 3 (how the standard's figure dimensions it). The exit lane shares its
right-hand cone line with the entry lane. The body is a rectangle (width b, front
and rear overhangs) around the wheelbase. A cone is hit when a body corner is outside
the lane of the section it is in.

The driver (:class:`gateway.sim.ecus.driver.PathFollower`) follows a path through
the lane centres with half-cosine transitions and holds the entry speed with the
accelerator. The run passes when no cone is hit. Reported with it: peak side slip,
peak yaw rate and lateral acceleration, and how well the yaw rate tracks the nominal
yaw rate of (21), limited by (22) (RMS and largest error). Fig. 14-15 of the paper show
the same quantities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.sim.ecus.driver import LanePath, PathFollower, SpeedController, Transition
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

DEFAULT_SPEED_KPH = 80.0
# Body of a Doblò-class van (estimates: width without mirrors 1.83 m, length 4.39 m on
# the 2.755 m wheelbase, overhangs 0.87 m front and 0.76 m rear). They matter only for
# the cones, so they live here and not in the physics parameters.
BODY_WIDTH_M = 1.83
FRONT_OVERHANG_M = 0.87
REAR_OVERHANG_M = 0.76
LANE_OFFSET_M = 3.5  # ISO 3888-1: lateral offset of section 3
APPROACH_M = 60.0  # straight run-up before the first cone (speed settles on it)
EXIT_RUN_M = 15.0  # after section 6 the run goes on this far
SETTLE_S = 1.0
# Yaw-rate limit (22): r_limit = 0.85 mu g / V.
YAW_LIMIT_FACTOR = 0.85


@dataclass(frozen=True, slots=True)
class Section:
    """One gated section of the track: x range and the lane's y range (m)."""

    number: int
    x_start_m: float
    x_end_m: float
    y_right_m: float
    y_left_m: float


def track(width_m: float = BODY_WIDTH_M) -> tuple[Section, ...]:
    """Lay out the gated sections of ISO 3888-1 for a vehicle of width ``width_m`` (m).

    The entry lane is centred on y = 0.
    """
    w1 = 1.1 * width_m + 0.25
    w3 = width_m + 1.0
    w5 = 1.3 * width_m + 0.25
    right1 = -0.5 * w1
    right3 = right1 + LANE_OFFSET_M
    return (
        Section(1, 0.0, 15.0, right1, right1 + w1),
        Section(3, 45.0, 70.0, right3, right3 + w3),
        Section(5, 95.0, 110.0, right1, right1 + w5),
        Section(6, 110.0, 125.0, right1, right1 + w5),
    )


def reference_path(sections: tuple[Section, ...]) -> LanePath:
    """Lane centres joined by half-cosine transitions that use part of sections 2 and 4.

    The transitions start before the gates end and end after the next gates begin: the
    lanes are wider than the vehicle, so a driver straightens out inside them. That
    keeps the lateral acceleration near 0.6 g at 80 km/h, where a transition confined
    to the 30 m gap would need about 1 g.
    """
    s1, s3, s5 = sections[0], sections[1], sections[2]
    y1 = 0.5 * (s1.y_right_m + s1.y_left_m)
    y3 = 0.5 * (s3.y_right_m + s3.y_left_m)
    y5 = 0.5 * (s5.y_right_m + s5.y_left_m)
    return LanePath(y1, (
        Transition(s1.x_end_m - 4.0, s3.x_start_m + 6.0, y1, y3),
        Transition(s3.x_end_m - 5.0, s5.x_start_m + 5.0, y3, y5),
    ))


def body_corners(x_m: np.ndarray, y_m: np.ndarray, psi_rad: np.ndarray,
                 params: VehicleParams) -> list[tuple[np.ndarray, np.ndarray]]:
    """Earth-fixed (x, y) of the four body corners over a trace (front-left first)."""
    c = params.chassis
    front = c.cg_to_front_axle_m + FRONT_OVERHANG_M
    rear = -(c.cg_to_rear_axle_m + REAR_OVERHANG_M)
    half = 0.5 * BODY_WIDTH_M
    cos_p, sin_p = np.cos(psi_rad), np.sin(psi_rad)
    out = []
    for bx, by in ((front, half), (front, -half), (rear, half), (rear, -half)):
        out.append((x_m + bx * cos_p - by * sin_p, y_m + bx * sin_p + by * cos_p))
    return out


def cone_margin_m(trace: Trace, params: VehicleParams) -> tuple[float, int | None]:
    """Smallest distance (m) of a body corner inside its lane; negative: a cone was hit.

    Also returns the section of the smallest margin (None if the body never entered a
    gated section).
    """
    corners = body_corners(trace["x_m"], trace["y_m"], trace["psi_rad"], params)
    best = math.inf
    where: int | None = None
    for section in track():
        for cx, cy in corners:
            inside = (cx >= section.x_start_m) & (cx <= section.x_end_m)
            if not np.any(inside):
                continue
            margin = float(np.min(np.minimum(cy[inside] - section.y_right_m,
                                             section.y_left_m - cy[inside])))
            if margin < best:
                best, where = margin, section.number
    return best, where


@dataclass(slots=True)
class DlcDriver:
    """Path follower plus speed controller; done after the exit run."""

    target_mps: float
    follower: PathFollower
    speed: SpeedController = field(default_factory=SpeedController)
    end_x_m: float = 0.0

    def step(self, dt_s: float, view: DriverView) -> DriverCommand:
        """Hold the speed and follow the path."""
        pedal, brake = self.speed.step(dt_s, self.target_mps, view.vx_mps)
        swa = self.follower.step(dt_s, view.x_m, view.y_m, view.psi_rad, view.vx_mps)
        return DriverCommand(pedal, brake, swa)

    def finished(self, view: DriverView) -> bool:
        """Done once the exit run is behind the vehicle."""
        return view.x_m >= self.end_x_m


@dataclass(frozen=True, slots=True)
class DlcScenario:
    """The double lane change."""

    name: str = "dlc"
    title: str = "ISO 3888-1 double lane change with a path-following driver"

    def setup(self, options: ScenarioOptions, params: VehicleParams) -> ScenarioSetup:
        """Run-up at the entry speed, then the track."""
        refuse_amplitude(options)
        mu = mu_from_options(options, (1.0, 1.0))
        speed_kph = entry_speed_kph(options, self.name, DEFAULT_SPEED_KPH, 120.0)
        v = speed_kph / KPH_PER_MPS
        sections = track()
        single_track = single_track_params(params)
        follower = PathFollower(
            reference_path(sections),
            wheelbase_m=params.chassis.wheelbase_m,
            cg_to_front_axle_m=params.chassis.cg_to_front_axle_m,
            steering_ratio=params.steering.ratio,
            understeer_s2_per_m=single_track.understeer_coefficient_s2_per_m(mu.fl))
        end_x = sections[-1].x_end_m + EXIT_RUN_M
        return ScenarioSetup(
            name=self.name,
            mu=mu,
            initial_speed_mps=v,
            settle_s=SETTLE_S,
            max_duration_s=(end_x + APPROACH_M) / max(v, 1.0) * 2.0,
            driver=DlcDriver(v, follower,
                             SpeedController(initial_pedal_pct=cruise_pedal_pct(params, v)),
                             end_x_m=end_x),
            settings={"speed_kph": speed_kph, "mu_left": mu.fl, "mu_right": mu.fr,
                      "body_width_m": BODY_WIDTH_M, "lane_offset_m": LANE_OFFSET_M},
            start_x_m=-APPROACH_M - v * SETTLE_S,
        )

    def criteria_text(self, setup: ScenarioSetup, params: VehicleParams) -> list[str]:
        """Describe the set-up and criteria in words."""
        del params
        s = setup.settings
        return [
            (f"set-up: ISO 3888-1 track for a {BODY_WIDTH_M:g} m wide vehicle, entry "
             f"{s['speed_kph']:g} km/h held, mu {s['mu_left']:g}, path-following driver"),
            "pass: no cone hit (every body corner inside the lane of its section)",
            ("reported: peak side slip, peak yaw rate and lateral acceleration, yaw-rate "
             "tracking against (21) limited by (22)"),
        ]

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Cones, then the reported dynamics over the gated part of the track."""
        margin, section = cone_margin_m(trace, params)
        criteria = [Criterion(
            "smallest cone clearance", ">= 0 (no cone hit)",
            margin if math.isfinite(margin) else None, "m",
            math.isfinite(margin) and margin >= 0.0,
            note=f"in section {section}" if section is not None else "track not reached")]
        x = trace["x_m"]
        on_track = (x >= 0.0) & (x <= track()[-1].x_end_m)
        if not np.any(on_track):
            return criteria
        mu = float(setup.settings["mu_left"])
        v = np.maximum(trace["vx_mps"][on_track], 1.0)
        r = trace["yaw_rate_radps"][on_track]
        limit = YAW_LIMIT_FACTOR * mu * GRAVITY_MPS2 / v
        r_ref = np.clip(trace["r_nom_radps"][on_track], -limit, limit)
        error = r - r_ref
        criteria.extend([
            Criterion("peak side slip", "reported",
                      math.degrees(float(np.max(np.abs(trace["beta_rad"][on_track])))),
                      "deg", None),
            Criterion("peak yaw rate", "reported", math.degrees(float(np.max(np.abs(r)))),
                      "deg/s", None),
            Criterion("peak lateral acceleration", "reported",
                      float(np.max(np.abs(trace["ay_mps2"][on_track]))) / GRAVITY_MPS2,
                      "g", None),
            Criterion("yaw-rate tracking error (RMS) vs (21)/(22)", "reported",
                      math.degrees(float(np.sqrt(np.mean(error ** 2)))), "deg/s", None),
            Criterion("largest yaw-rate tracking error", "reported",
                      math.degrees(float(np.max(np.abs(error)))), "deg/s", None),
            Criterion("speed at the exit", "reported",
                      float(trace["vx_mps"][on_track][-1]) * KPH_PER_MPS, "km/h", None),
        ])
        return criteria


DLC = DlcScenario()
