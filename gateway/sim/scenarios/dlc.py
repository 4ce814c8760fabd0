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
the lane centres joined by quintic-smoothstep transitions (offset, slope and curvature
continuous: no steps in the steering) and holds the entry speed with the accelerator.
The run passes when no cone is hit. Reported with it (:func:`dlc_metrics`, over the
gated part of the track, x from 0 to the end of section 6): the cone clearance, the
peak side slip, peak yaw rate and lateral acceleration, and how well the yaw rate
tracks the nominal yaw rate r_nom of (21), limited by (22) (RMS and largest error).
Fig. 14-15 of the paper show the same quantities.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from gateway.core.ysc.reference import YAW_RATE_LIMIT_FRICTION_SHARE, yaw_rate_limit_radps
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
from gateway.sim.trace import FloatArray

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
# Yaw-rate limit (22): r_limit = 0.85 mu g / V, the yaw stability controller's own.
YAW_LIMIT_FACTOR = YAW_RATE_LIMIT_FRICTION_SHARE
# Where the reference path's transitions start and end, relative to the gates (m). The
# lanes are wider than the body, so the path may bend inside them: the first move starts
# 3 m before section 1 ends (its lane is the narrowest, 0.22 m each side of a centred
# body, so it starts late) and ends 8 m into section 3; the move back starts 8 m before
# section 3 ends and ends 8 m into section 5. Both are 41 m long, which keeps the peak
# lateral acceleration near 0.63 g at 80 km/h. Chosen from runs at 80 km/h: they leave
# about 0.2 m clearance in section 1 and more in sections 3 and 5.
FIRST_MOVE_BEFORE_GATE_END_M = 3.0
FIRST_MOVE_INTO_GATE_M = 8.0
SECOND_MOVE_BEFORE_GATE_END_M = 8.0
SECOND_MOVE_INTO_GATE_M = 8.0
# The paper's DLC (Fig. 14-15) is on a dry road; the metrics' default friction.
DRY_ROAD_MU = 1.0
# Columns :func:`dlc_metrics` reads.
METRIC_COLUMNS = ("x_m", "y_m", "psi_rad", "vx_mps", "yaw_rate_radps", "r_nom_radps",
                  "beta_rad")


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
    """Lane centres joined by quintic-smoothstep transitions across sections 2 and 4.

    The transitions start before the gates end and end after the next gates begin: the
    lanes are wider than the vehicle, so a driver straightens out inside them. That
    keeps the lateral acceleration near 0.63 g at 80 km/h, where a transition confined
    to the 30 m gap would need about 1.2 g. The path is C2 (see
    :class:`gateway.sim.ecus.driver.LanePath`).
    """
    s1, s3, s5 = sections[0], sections[1], sections[2]
    y1 = 0.5 * (s1.y_right_m + s1.y_left_m)
    y3 = 0.5 * (s3.y_right_m + s3.y_left_m)
    y5 = 0.5 * (s5.y_right_m + s5.y_left_m)
    return LanePath(y1, (
        Transition(s1.x_end_m - FIRST_MOVE_BEFORE_GATE_END_M,
                   s3.x_start_m + FIRST_MOVE_INTO_GATE_M, y1, y3),
        Transition(s3.x_end_m - SECOND_MOVE_BEFORE_GATE_END_M,
                   s5.x_start_m + SECOND_MOVE_INTO_GATE_M, y3, y5),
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


def _y_in_section(section: Section, cx: FloatArray, cy: FloatArray) -> FloatArray:
    """Lateral positions (m) of a corner inside ``section``: its samples and its crossings.

    The crossings of the section's ends are interpolated linearly between the two
    samples around them: at 80 km/h a 10 ms trace row moves 0.22 m, and the gate cones
    stand at the ends.
    """
    parts = [cy[(cx >= section.x_start_m) & (cx <= section.x_end_m)]]
    for edge in (section.x_start_m, section.x_end_m):
        beyond = cx >= edge
        i = np.flatnonzero(beyond[1:] != beyond[:-1])
        if i.size:
            share = (edge - cx[i]) / (cx[i + 1] - cx[i])
            parts.append(cy[i] + share * (cy[i + 1] - cy[i]))
    return np.concatenate(parts)


@dataclass(frozen=True, slots=True)
class ConeClearance:
    """The closest approach of the body to the cone lines.

    ``clearance_m``: smallest distance (m) of a body corner to a cone line of the section
    it is in, negative when it is outside the lane (a cone hit); NaN when the body never
    entered a gated section. ``section``: where it was smallest. ``lines_hit``: how many
    cone lines (a section's left or right line) a corner crossed.
    """

    clearance_m: float
    section: int | None
    lines_hit: int


def cone_clearance(trace: Trace, params: VehicleParams) -> ConeClearance:
    """Measure the body's clearance to the cone lines over a trace (see :class:`ConeClearance`)."""
    corners = body_corners(trace["x_m"], trace["y_m"], trace["psi_rad"], params)
    best = math.inf
    where: int | None = None
    lines_hit = 0
    for section in track():
        ys = [_y_in_section(section, cx, cy) for cx, cy in corners]
        y = np.concatenate(ys)
        if y.size == 0:
            continue
        to_right = float(np.min(y - section.y_right_m))
        to_left = float(np.min(section.y_left_m - y))
        lines_hit += int(to_right < 0.0) + int(to_left < 0.0)
        margin = min(to_right, to_left)
        if margin < best:
            best, where = margin, section.number
    return ConeClearance(best if math.isfinite(best) else math.nan, where, lines_hit)


@dataclass(frozen=True, slots=True)
class DlcMetrics:
    """What a double lane change is judged and compared by.

    Over the gated part of the track (x of the centre of gravity from 0 to the end of
    section 6); NaN where the trace never got there. The yaw-rate errors are
    ``yaw_rate_radps - r_nom`` with r_nom the trace's nominal yaw rate (21), limited by
    (22) at the run's friction.
    """

    yaw_rate_rms_error_radps: float
    yaw_rate_max_error_radps: float  # largest |error|
    peak_side_slip_rad: float  # largest |beta|
    cone_clearance_m: float  # see :class:`ConeClearance`; < 0: a cone was hit
    cones_hit: int  # cone lines a body corner crossed; 0 in a clean run
    cone_clearance_section: int | None = None  # where the clearance was smallest


def _require(trace: Trace, columns: Iterable[str]) -> None:
    missing = [name for name in columns if name not in trace]
    if missing:
        msg = f"double lane change metrics: the trace has no column {', '.join(missing)}"
        raise ValueError(msg)


def limited_nominal_yaw_rate_radps(trace: Trace, mu: float) -> FloatArray:
    """Return the trace's ``r_nom_radps`` (rad/s), its magnitude limited by (22) at ``mu``.

    A no-op where the column already holds the limited nominal; applying it keeps the
    metric right for traces that hold (21) alone.
    """
    limit = np.array([yaw_rate_limit_radps(float(v), mu) for v in trace["vx_mps"]])
    return np.clip(trace["r_nom_radps"], -limit, limit)


def dlc_metrics(trace: Trace, params: VehicleParams, *, mu: float = DRY_ROAD_MU) -> DlcMetrics:
    """Measure a double lane change (see :class:`DlcMetrics`); ``mu`` is the road's friction.

    Raises ``ValueError`` naming a column the trace lacks.
    """
    _require(trace, METRIC_COLUMNS)
    cones = cone_clearance(trace, params)
    x = trace["x_m"]
    on_track = (x >= 0.0) & (x <= track()[-1].x_end_m)
    if not np.any(on_track):
        return DlcMetrics(math.nan, math.nan, math.nan, cones.clearance_m, cones.lines_hit,
                          cones.section)
    error = (trace["yaw_rate_radps"] - limited_nominal_yaw_rate_radps(trace, mu))[on_track]
    return DlcMetrics(
        yaw_rate_rms_error_radps=float(np.sqrt(np.mean(error ** 2))),
        yaw_rate_max_error_radps=float(np.max(np.abs(error))),
        peak_side_slip_rad=float(np.max(np.abs(trace["beta_rad"][on_track]))),
        cone_clearance_m=cones.clearance_m,
        cones_hit=cones.lines_hit,
        cone_clearance_section=cones.section,
    )


def _measured(value: float) -> float | None:
    return value if math.isfinite(value) else None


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
            ("reported: cone clearance (smallest distance of a body corner to a cone "
             "line), peak side slip, peak yaw rate and lateral acceleration, yaw-rate "
             "tracking error (RMS and largest) against r_nom of (21) limited by (22)"),
        ]

    def evaluate(self, trace: Trace, setup: ScenarioSetup,
                 params: VehicleParams) -> list[Criterion]:
        """Cones, then the reported dynamics over the gated part of the track."""
        m = dlc_metrics(trace, params, mu=float(setup.settings["mu_left"]))
        clearance = m.cone_clearance_m
        note = "track not reached"
        if m.cone_clearance_section is not None:
            note = f"in section {m.cone_clearance_section}"
            if m.cones_hit:
                note += f"; {m.cones_hit} cone line(s) crossed"
        criteria = [Criterion(
            "smallest cone clearance (body corner to cone line)", ">= 0 (no cone hit)",
            _measured(clearance), "m", math.isfinite(clearance) and clearance >= 0.0,
            note=note)]
        x = trace["x_m"]
        on_track = (x >= 0.0) & (x <= track()[-1].x_end_m)
        if not np.any(on_track):
            return criteria
        r = trace["yaw_rate_radps"][on_track]
        criteria.extend([
            Criterion("peak side slip |beta|", "reported", math.degrees(m.peak_side_slip_rad),
                      "deg", None),
            Criterion("peak yaw rate", "reported", math.degrees(float(np.max(np.abs(r)))),
                      "deg/s", None),
            Criterion("peak lateral acceleration", "reported",
                      float(np.max(np.abs(trace["ay_mps2"][on_track]))) / GRAVITY_MPS2,
                      "g", None),
            Criterion("yaw-rate tracking error vs r_nom (21)/(22), RMS", "reported",
                      math.degrees(m.yaw_rate_rms_error_radps), "deg/s", None),
            Criterion("yaw-rate tracking error vs r_nom (21)/(22), largest", "reported",
                      math.degrees(m.yaw_rate_max_error_radps), "deg/s", None),
            Criterion("speed at the exit", "reported",
                      float(trace["vx_mps"][on_track][-1]) * KPH_PER_MPS, "km/h", None),
        ])
        return criteria


DLC = DlcScenario()
