"""The simulated vehicle: double-track model (2)-(9) with wheels, motor, inverter and brakes.

Sign conventions: ISO 8855. Body axes x forward, y left, z up; yaw psi and yaw rate r
positive counter-clockwise seen from above; steering and slip angles positive to the
left; wheel order FL, FR, RL, RR. The earth frame (x_m, y_m) starts at the origin with
the vehicle heading along +x.

Equations, with the tyre forces F_x, F_y in each wheel's frame and delta1 = delta2 = delta:
- (2), (3): m a_x = sum of body-x tyre forces - F_aero - m g sin(theta); m a_y = sum of
  body-y tyre forces, where the front forces are rotated by delta; v_x' = a_x + r v_y,
  v_y' = a_y - r v_x.
- (4): I_z r' = sum(x_i F_yi - y_i F_xi) over the wheel positions (x_i, y_i) = (l_f, +-t_f/2),
  (-l_r, +-t_r/2). (The paper's first bracket in (4) lacks its factor l_f; this is the
  moment balance it abbreviates.)
- (5)-(8): slip angles from the contact-point velocities v_i = (v_x - r y_i, v_y + r x_i),
  rotated into the wheel frame; (9): slip ratio. Both enter the tyre through the
  relaxation-length states of :mod:`gateway.sim.models.wheel`, which is what keeps the
  model finite at standstill and in a spin (no division by speed except through a floored
  speed). The states are bounded by the tyre's elastic deflection unless the tyre slides
  (:func:`gateway.sim.models.wheel.slip_state_bounds`), so a spin near standstill leaves
  no wound-up slip to unwind.
- Tyre forces: Pacejka (19), (20) with D = mu_i(Fz_i) Fz_i, the friction falling with
  the load as PAC2002's p_D1 + p_D2 dfz, and normalised-slip combined slip
  (:mod:`gateway.sim.models.tyre`); Fz from :mod:`gateway.sim.models.load_transfer`:
  longitudinally from the tyre forces of the previous step through a first-order lag
  (the body's pitch settling), laterally from the roll degree of freedom (roll stiffness
  and damping per axle, roll centre heights) and the axle forces of the previous step.
  The one-step delay breaks the algebraic loop load -> force -> load. A wheel whose load
  would fall below zero lifts (``VehicleState.wheel_lift``).
- (10): aero drag and grade on the body; rolling resistance at each wheel in (11).
- (11)-(14): wheels, open differential and brake friction (:mod:`.wheel`), the inverter's
  current controller and the motor (:mod:`.inverter_model`, :mod:`.motor`).

Integration: fixed step (1 ms nominal), semi-implicit (symplectic) Euler. Per step the
slip states are advanced implicitly from the current velocities, forces follow from the
new slip states, then velocities are advanced explicitly (the wheels take the low-speed
tyre damping implicitly), then positions with the new velocities.

Why not RK4: the stiff part of this model is the tyre/wheel slip dynamics; with
relaxation-length tyres it becomes a spring-mass pair (about 35 Hz at standstill, damping
|v_x| / sigma up to about 200 1/s at 150 km/h), which semi-implicit Euler integrates
stably at 1 ms with one force evaluation per step. RK4 costs four force evaluations (the
step must stay well under the closed-loop budget of about 30 us in CPython) and, with the
friction brakes and the clamps, the higher order buys nothing: the model is only piecewise
smooth. The step-size test shows the 1 ms result within a few per mille of a 0.25 ms run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from gateway.sim.models.brakes import BrakeHydraulics
from gateway.sim.models.inverter_model import InverterModel
from gateway.sim.models.load_transfer import Lifts, RollModel, lifted_loads
from gateway.sim.models.motor import drive_torque_nm
from gateway.sim.models.tyre import (
    FRICTION_FACTOR_MIN,
    elastic_slip_limit,
    friction_load_factor,
    peak_argument,
)
from gateway.sim.models.wheel import (
    KINEMATIC_FLOOR_MPS,
    ROLLING_STANDSTILL_MPS,
    front_axle_step,
    paper_slip_ratio,
    rear_wheel_step,
)
from gateway.sim.params import GRAVITY_MPS2, VehicleParams

Quad = tuple[float, float, float, float]  # one value per wheel: FL, FR, RL, RR

MAX_INITIAL_SPEED_MPS = 80.0  # above the vehicle's top speed with margin
MAX_STEP_S = 0.002  # the stability analysis above holds to 2 ms; refuse coarser steps
MU_MAX = 2.0  # above any road; larger values are input errors
GRADE_MAX_PCT = 60.0  # steeper than any road (31 degrees)
RADPS_TO_RPM = 60.0 / (2.0 * math.pi)
NO_LIFT: Lifts = (False, False, False, False)


def _check_quad(name: str, values: tuple[float, ...], low: float, high: float, *,
                low_inclusive: bool) -> None:
    if len(values) != 4:
        msg = f"VehicleInputs.{name} needs 4 values (FL, FR, RL, RR), got {len(values)}"
        raise ValueError(msg)
    for i, v in enumerate(values):
        ok = math.isfinite(v) and (v >= low if low_inclusive else v > low) and v <= high
        if not ok:
            side = "[" if low_inclusive else "("
            msg = (
                f"VehicleInputs.{name}[{('FL', 'FR', 'RL', 'RR')[i]}] = {v!r} is outside "
                f"{side}{low}, {high}]"
            )
            raise ValueError(msg)


@dataclass(frozen=True, slots=True)
class VehicleInputs:
    """What acts on the vehicle during one step.

    ``brake_pressure_bar`` is the pressure demanded at each wheel brake (driver master
    cylinder plus ESP build-up, bar); the hydraulics deliver it with their rate limits and
    lag. ``motor_torque_cmd_nm`` is the inverter's torque command (Nm, + forward); the
    inverter limits it by its map and runs the current controller. ``mu`` is the road's
    friction under each wheel (1.0 = dry asphalt). ``grade_pct`` is the road slope along
    the heading (percent, + uphill). Construction validates every field (it costs about
    a microsecond; reuse an instance while the inputs do not change).
    """

    steer_wheel_deg: float = 0.0
    motor_torque_cmd_nm: float = 0.0
    brake_pressure_bar: Quad = (0.0, 0.0, 0.0, 0.0)
    mu: Quad = (1.0, 1.0, 1.0, 1.0)
    grade_pct: float = 0.0

    def __post_init__(self) -> None:
        if not math.isfinite(self.steer_wheel_deg):
            msg = f"VehicleInputs.steer_wheel_deg = {self.steer_wheel_deg!r} is not finite"
            raise ValueError(msg)
        if not math.isfinite(self.motor_torque_cmd_nm):
            msg = f"VehicleInputs.motor_torque_cmd_nm = {self.motor_torque_cmd_nm!r} is not finite"
            raise ValueError(msg)
        if not (math.isfinite(self.grade_pct) and abs(self.grade_pct) <= GRADE_MAX_PCT):
            msg = f"VehicleInputs.grade_pct = {self.grade_pct!r} is outside [-60, 60] %"
            raise ValueError(msg)
        _check_quad("brake_pressure_bar", self.brake_pressure_bar, 0.0, 1000.0,
                    low_inclusive=True)
        _check_quad("mu", self.mu, 0.0, MU_MAX, low_inclusive=False)


class VehicleState(NamedTuple):
    """A snapshot of the vehicle after a step (units in the names, ISO 8855 signs)."""

    t_s: float
    x_m: float
    y_m: float
    psi_rad: float  # continuous (not wrapped to +-pi): a full spin reads 2 pi
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    ax_mps2: float  # body-frame v_x' - r v_y; an accelerometer reads this + g sin(grade)
    ay_mps2: float
    beta_rad: float  # vehicle side slip atan2(v_y, v_x)
    steer_wheel_deg: float
    delta_rad: float
    wheel_speed_radps: Quad
    wheel_slip: Quad  # the paper's slip ratio (9), [-1, 1]
    slip_angle_rad: Quad  # (5)-(8) from the contact-point velocities, [-pi/2, pi/2]
    fx_n: Quad  # tyre forces in each wheel's frame
    fy_n: Quad
    fz_n: Quad
    brake_pressure_bar: Quad
    brake_torque_nm: Quad  # capacity: pressure times gain (what a stopped wheel can hold)
    motor_speed_rpm: float
    motor_torque_cmd_nm: float  # the command after the inverter's envelope
    motor_torque_nm: float
    drive_torque_nm: float  # T_d at the differential (14)
    iq_a: float
    iq_ref_a: float
    vq_v: float
    dc_voltage_v: float
    dc_current_a: float
    roll_rad: float = 0.0  # body roll, positive right side down (ISO 8855)
    roll_rate_radps: float = 0.0
    wheel_lift: tuple[bool, bool, bool, bool] = (False, False, False, False)  # Fz reached 0


class _Constants(NamedTuple):
    """Parameters the step reads, gathered once (attribute lookups cost in the hot loop)."""

    steer_rad_per_deg: float
    delta_max_rad: float
    reduction: float
    efficiency: float
    radius_m: float
    inv_mass: float
    inv_yaw_inertia: float
    drag_coeff: float  # 0.5 rho Cd A
    rolling_torque_per_n: float  # f_r R: rolling-resistance torque per N of load
    inv_rolling_standstill: float
    inertia_front: float
    inertia_rear: float
    carrier_inertia: float  # J_m k^2
    v_low_mps: float
    inv_v_low: float
    inv_slip_speed_x: float
    inv_slip_speed_y: float
    b_x: float
    c_x: float
    e_x: float
    u_peak_x: float
    c_y: float
    e_y: float
    u_peak_y: float
    inv_u_peak_x: float
    inv_u_peak_y: float
    kappa_elastic: float  # |kappa| up to which the tyre deflects; beyond, it slides
    inv_c_y: float  # 1 / C_y: the lateral elastic limit is 1 / (B_y C_y) at each load
    load_sensitivity: float
    inv_fz0_mu: float  # 1 / F_z0 of the friction's load dependence
    mu_slope_x: float  # p_Dx2 / p_Dx1: friction change per unit dfz over the road's mu
    mu_slope_y: float  # p_Dy2 / p_Dy1
    wheel_x: Quad
    wheel_y: Quad
    b_y0: Quad  # lateral B at the nominal load of each wheel
    inv_fz0: Quad  # 1 / nominal load
    mu_y0: Quad  # lateral friction factor at each wheel's nominal load


def _constants(params: VehicleParams) -> _Constants:
    ch, lat, lon = params.chassis, params.tyres.lateral, params.tyres.longitudinal
    fz0_f, fz0_r = ch.static_load_front_n, ch.static_load_rear_n
    # Lateral B at nominal load from the per-tyre cornering stiffness: B C D = C_fo (C_ro).
    # With the friction's load dependence D = mu(Fz) Fz, so B = C_fo / (C mu(Fz0) Fz0).
    fz0_mu = params.tyres.friction_nominal_load_n
    muy_f = friction_load_factor(fz0_f, fz0_mu, lat.friction_pdy1, lat.friction_pdy2)
    muy_r = friction_load_factor(fz0_r, fz0_mu, lat.friction_pdy1, lat.friction_pdy2)
    by_f = lat.cornering_stiffness_front_n_per_rad / (lat.shape_factor_c * muy_f * fz0_f)
    by_r = lat.cornering_stiffness_rear_n_per_rad / (lat.shape_factor_c * muy_r * fz0_r)
    radius = params.wheels.effective_radius_m
    return _Constants(
        steer_rad_per_deg=math.pi / 180.0 / params.steering.ratio,
        delta_max_rad=params.steering.max_road_wheel_angle_rad,
        reduction=params.transmission.reduction_ratio,
        efficiency=params.transmission.efficiency,
        radius_m=radius,
        inv_mass=1.0 / ch.mass_kg,
        inv_yaw_inertia=1.0 / ch.yaw_inertia_kg_m2,
        drag_coeff=0.5 * params.road_loads.air_density_kg_m3 * params.road_loads.drag_area_m2,
        rolling_torque_per_n=params.road_loads.rolling_resistance_coefficient * radius,
        inv_rolling_standstill=1.0 / ROLLING_STANDSTILL_MPS,
        inertia_front=params.wheels.inertia_front_kg_m2,
        inertia_rear=params.wheels.inertia_rear_kg_m2,
        carrier_inertia=params.motor.rotor_inertia_kg_m2
        * params.transmission.reduction_ratio ** 2,
        v_low_mps=params.tyres.low_speed_limit_mps,
        inv_v_low=1.0 / params.tyres.low_speed_limit_mps,
        inv_slip_speed_x=1.0 / params.tyres.low_speed_slip_speed_longitudinal_mps,
        inv_slip_speed_y=1.0 / params.tyres.low_speed_slip_speed_lateral_mps,
        b_x=lon.stiffness_factor_b,
        c_x=lon.shape_factor_c,
        e_x=lon.curvature_factor_e,
        u_peak_x=peak_argument(lon.shape_factor_c, lon.curvature_factor_e),
        c_y=lat.shape_factor_c,
        e_y=lat.curvature_factor_e,
        u_peak_y=peak_argument(lat.shape_factor_c, lat.curvature_factor_e),
        inv_u_peak_x=1.0 / peak_argument(lon.shape_factor_c, lon.curvature_factor_e),
        inv_u_peak_y=1.0 / peak_argument(lat.shape_factor_c, lat.curvature_factor_e),
        kappa_elastic=elastic_slip_limit(lon.stiffness_factor_b, lon.shape_factor_c),
        inv_c_y=1.0 / lat.shape_factor_c,
        load_sensitivity=lat.load_sensitivity,
        inv_fz0_mu=1.0 / fz0_mu,
        mu_slope_x=lon.friction_pdx2 / lon.friction_pdx1,
        mu_slope_y=lat.friction_pdy2 / lat.friction_pdy1,
        wheel_x=(ch.cg_to_front_axle_m, ch.cg_to_front_axle_m,
                 -ch.cg_to_rear_axle_m, -ch.cg_to_rear_axle_m),
        wheel_y=(0.5 * ch.track_front_m, -0.5 * ch.track_front_m,
                 0.5 * ch.track_rear_m, -0.5 * ch.track_rear_m),
        b_y0=(by_f, by_f, by_r, by_r),
        inv_fz0=(1.0 / fz0_f, 1.0 / fz0_f, 1.0 / fz0_r, 1.0 / fz0_r),
        mu_y0=(muy_f, muy_f, muy_r, muy_r),
    )


class VehicleModel:
    """Double-track vehicle with wheels, open differential, motor, inverter, brakes and road loads.

    Usage: ``model = VehicleModel(params, initial_speed_mps=22.2)``, then per step
    ``model.step(inputs, dt_s)`` and, when needed, ``model.snapshot()``. The model is pure
    computation: no clock, no I/O; time advances only by the ``dt_s`` given. The public
    float attributes (``x``, ``y``, ``psi``, ``vx``, ``vy``, ``r``, ``ax``, ``ay``) are the
    body state for cheap reads every step; treat them as read-only.
    """

    __slots__ = (
        "_alpha",
        "_brakes",
        "_c",
        "_cos_sin_delta",
        "_delta",
        "_drive_torque",
        "_dt",
        "_dt_sigma_x",
        "_dt_sigma_y",
        "_fx",
        "_fx_lt",
        "_fy",
        "_fy_front",
        "_fy_rear",
        "_fz",
        "_inverter",
        "_kappa",
        "_lift",
        "_lifted",
        "_load",
        "_lt_alpha",
        "_omega",
        "_roll",
        "_roll_dyn_c",
        "_roll_loads_c",
        "_roll_rate",
        "_slip_angle",
        "_slip_ratio",
        "_steer_deg",
        "_steps",
        "_t_offset",
        "_vcx",
        "_vcy",
        "_wheels",
        "ax",
        "ay",
        "params",
        "psi",
        "r",
        "vx",
        "vy",
        "x",
        "y",
    )

    def __init__(
        self,
        params: VehicleParams,
        initial_speed_mps: float = 0.0,
        *,
        x_m: float = 0.0,
        y_m: float = 0.0,
        psi_rad: float = 0.0,
    ) -> None:
        if not math.isfinite(initial_speed_mps) or abs(initial_speed_mps) > MAX_INITIAL_SPEED_MPS:
            msg = (
                f"initial_speed_mps = {initial_speed_mps!r} must be finite and within "
                f"{MAX_INITIAL_SPEED_MPS} m/s"
            )
            raise ValueError(msg)
        for name, value in (("x_m", x_m), ("y_m", y_m), ("psi_rad", psi_rad)):
            if not math.isfinite(value):
                msg = f"{name} = {value!r} is not finite"
                raise ValueError(msg)
        self.params = params
        self._c = _constants(params)
        c = self._c
        # Per wheel: index, position (x, y), lateral B times the lateral friction factor
        # and 1/Fz at nominal load, steered.
        self._wheels = tuple(
            (i, c.wheel_x[i], c.wheel_y[i], c.b_y0[i] * c.mu_y0[i], c.inv_fz0[i], i < 2)
            for i in range(4)
        )
        self._brakes = BrakeHydraulics(params.brakes)
        self._inverter = InverterModel(params.motor, params.inverter, params.battery,
                                       params.speed_torque_map)
        self._load = RollModel(params.chassis)
        self._dt = -1.0
        self._dt_sigma_x = self._dt_sigma_y = self._lt_alpha = 0.0
        self._steps = 0
        self._t_offset = 0.0
        self.x, self.y, self.psi = x_m, y_m, psi_rad
        self.vx, self.vy, self.r = initial_speed_mps, 0.0, 0.0
        self.ax = self.ay = 0.0
        self._delta = 0.0
        self._cos_sin_delta = (1.0, 0.0)
        self._steer_deg = 0.0
        self._drive_torque = 0.0
        omega0 = initial_speed_mps / params.wheels.effective_radius_m
        self._omega = [omega0, omega0, omega0, omega0]
        self._kappa = [0.0, 0.0, 0.0, 0.0]
        self._alpha = [0.0, 0.0, 0.0, 0.0]  # transient tan(alpha)
        self._fx = [0.0, 0.0, 0.0, 0.0]
        self._slip_ratio = [0.0, 0.0, 0.0, 0.0]  # lambda the tyres saw last step
        self._slip_angle = [0.0, 0.0, 0.0, 0.0]  # alpha (rad) the tyres saw last step
        self._fy = [0.0, 0.0, 0.0, 0.0]
        self._fz = self._load.loads_n(0.0, 0.0, 0.0, 1.0)
        # The roll state lives here; the step inlines RollModel.loads_n and .advance.
        self._roll_loads_c = self._load.load_constants
        self._roll_dyn_c = self._load.dynamics_constants
        self._roll = self._roll_rate = 0.0
        self._lift: Lifts = NO_LIFT
        self._lifted = False
        self._vcx = [initial_speed_mps] * 4
        self._vcy = [0.0, 0.0, 0.0, 0.0]
        self._fx_lt = 0.0
        self._fy_front = self._fy_rear = 0.0

    @property
    def t_s(self) -> float:
        """Simulated time (s) since construction: the sum of the steps taken."""
        return self._t_offset + self._steps * self._dt if self._steps else self._t_offset

    @property
    def wheel_speed_radps(self) -> Quad:
        """Wheel speeds (rad/s), FL, FR, RL, RR."""
        w = self._omega
        return (w[0], w[1], w[2], w[3])

    @property
    def tyre_slips(self) -> tuple[Quad, Quad]:
        """Slip ratio lambda and slip angle alpha (rad) the tyres saw in the last step.

        These are the transient (relaxation-length) slips including the low-speed damping
        term, i.e. what the Pacejka curves were evaluated at; the snapshot's
        ``wheel_slip`` and ``slip_angle_rad`` are the kinematic (9) and (5)-(8).
        """
        lam, alp = self._slip_ratio, self._slip_angle
        return (lam[0], lam[1], lam[2], lam[3]), (alp[0], alp[1], alp[2], alp[3])

    @property
    def relaxation_states(self) -> tuple[Quad, Quad]:
        """Transient slip states kappa' and tan(alpha') of the four tyres after the last step.

        Each lies within +-1 / (B C) (the elastic deflection) or, while the tyre slides, up
        to its kinematic slip (:func:`gateway.sim.models.wheel.slip_state_bounds`).
        """
        k, a = self._kappa, self._alpha
        return (k[0], k[1], k[2], k[3]), (a[0], a[1], a[2], a[3])

    @property
    def contact_velocities(self) -> tuple[Quad, Quad]:
        """Contact-point velocities (v_cx, v_cy) in each wheel's frame (m/s) the last step used."""
        x, y = self._vcx, self._vcy
        return (x[0], x[1], x[2], x[3]), (y[0], y[1], y[2], y[3])

    @property
    def fz_nominal_n(self) -> Quad:
        """Static loads (N) at which the per-tyre cornering stiffnesses are quoted."""
        inv = self._c.inv_fz0
        return (1.0 / inv[0], 1.0 / inv[1], 1.0 / inv[2], 1.0 / inv[3])

    @property
    def lateral_stiffness_factors(self) -> Quad:
        """Lateral Pacejka B of each wheel at its nominal load (1/rad)."""
        return self._c.b_y0

    @property
    def friction_factors(self) -> tuple[Quad, Quad]:
        """Peak friction over the road's mu, longitudinal and lateral, per wheel, last step.

        PAC2002's (p_D1 + p_D2 dfz) / p_D1 at each wheel's load
        (:func:`gateway.sim.models.tyre.friction_load_factor`).
        """
        c, fz = self._c, self._fz
        f_min = FRICTION_FACTOR_MIN
        fx = [max(1.0 + c.mu_slope_x * (f * c.inv_fz0_mu - 1.0), f_min) for f in fz]
        fy = [max(1.0 + c.mu_slope_y * (f * c.inv_fz0_mu - 1.0), f_min) for f in fz]
        return (fx[0], fx[1], fx[2], fx[3]), (fy[0], fy[1], fy[2], fy[3])

    @property
    def roll_rad(self) -> float:
        """Body roll after the last step (rad), positive right side down (ISO 8855)."""
        return self._roll

    @property
    def roll_rate_radps(self) -> float:
        """Body roll rate after the last step (rad/s)."""
        return self._roll_rate

    @property
    def wheel_lift(self) -> Lifts:
        """Which wheels' load reached zero in the last step (FL, FR, RL, RR)."""
        return self._lift

    @property
    def inverter(self) -> InverterModel:
        """The simulated inverter (current controller and motor) inside the vehicle."""
        return self._inverter

    @property
    def brakes(self) -> BrakeHydraulics:
        """The brake hydraulics."""
        return self._brakes

    def _retune(self, dt_s: float) -> None:
        # Time so far is kept exactly even if the step size changes.
        self._t_offset = self.t_s
        self._steps = 0
        tyres = self.params.tyres
        self._dt_sigma_x = dt_s / tyres.longitudinal.relaxation_length_m
        self._dt_sigma_y = dt_s / tyres.lateral.relaxation_length_m
        self._lt_alpha = 1.0 - math.exp(-dt_s / self.params.chassis.load_transfer_lag_s)
        self._dt = dt_s

    # One flat function on purpose: the per-step budget (well under 30 us in CPython for
    # the whole closed loop) rules out splitting it into many small calls.
    def step(self, inputs: VehicleInputs, dt_s: float) -> None:  # noqa: PLR0912, PLR0915
        """Advance the vehicle by ``dt_s`` seconds (0 < dt_s <= 2 ms) under ``inputs``."""
        if not 0.0 < dt_s <= MAX_STEP_S:
            msg = f"dt_s = {dt_s!r} must lie in (0, {MAX_STEP_S}] s"
            raise ValueError(msg)
        if dt_s != self._dt:
            self._retune(dt_s)
        (steer_gain, delta_max, k, eta, radius, inv_mass, inv_iz, drag_coeff, rr_per_n,
         inv_rr_v, i_front, i_rear, j_carrier, v_low, inv_v_low, inv_vsx, inv_vsy,
         b_x, c_x, e_x, upx, c_y, e_y, upy, inv_upx, inv_upy, k_el, inv_c_y, eps_y,
         inv_fz0_mu, mu_sx, mu_sy, _wx, _wy, _by0, _inv_fz0, _muy0) = self._c

        # Steering (as steering.road_wheel_angle_rad) and brake hydraulics.
        delta = inputs.steer_wheel_deg * steer_gain
        if delta > delta_max:
            delta = delta_max
        elif delta < -delta_max:
            delta = -delta_max
        if delta != self._delta or self._steps == 0:
            # The steering changes at the ECU rate, not every step: reuse cos and sin.
            self._cos_sin_delta = (math.cos(delta), math.sin(delta))
        cos_d, sin_d = self._cos_sin_delta
        self._delta = delta
        self._steer_deg = inputs.steer_wheel_deg
        caps = self._brakes.step(inputs.brake_pressure_bar, dt_s)

        # Inverter and motor at the present motor speed (carrier speed times k), (12)-(14).
        omega = self._omega
        motor_speed = k * 0.5 * (omega[0] + omega[1])
        motor_torque = self._inverter.step(inputs.motor_torque_cmd_nm, motor_speed, dt_s)
        drive = drive_torque_nm(motor_torque, motor_speed, k, eta)
        self._drive_torque = drive

        # Vertical loads: the lagged longitudinal force, the roll state and the axle forces.
        grade = inputs.grade_pct
        if grade:
            theta = math.atan(grade / 100.0)
            cos_g, sin_g = math.cos(theta), math.sin(theta)
        else:
            cos_g, sin_g = 1.0, 0.0
        # Inlined copy of RollModel.loads_n (a test checks the two agree).
        (st_f, st_r, lon_lt, k_f, c_f, h_f, inv_tf, k_r, c_r, h_r,
         inv_tr) = self._roll_loads_c
        phi, phi_rate, fx_lt = self._roll, self._roll_rate, self._fx_lt
        front = st_f * cos_g - lon_lt * fx_lt
        rear = st_r * cos_g + lon_lt * fx_lt
        d_f = (k_f * phi + c_f * phi_rate + self._fy_front * h_f) * inv_tf
        d_r = (k_r * phi + c_r * phi_rate + self._fy_rear * h_r) * inv_tr
        fl, fr, rl, rr = front - d_f, front + d_f, rear - d_r, rear + d_r
        if fl > 0.0 and fr > 0.0 and rl > 0.0 and rr > 0.0:
            fz = (fl, fr, rl, rr)
            if self._lifted:
                self._lift, self._lifted = NO_LIFT, False
        else:
            fz, self._lift = lifted_loads((fl, fr, rl, rr), front, rear)
            self._lifted = True

        # Tyres: contact-point kinematics (5)-(9), relaxation states, forces (19)-(20).
        vx, vy, r = self.vx, self.vy, self.r
        kappa, alpha = self._kappa, self._alpha
        fx_t, fy_t, vcx_s, vcy_s = self._fx, self._fy, self._vcx, self._vcy
        mu = inputs.mu
        dts_x, dts_y = self._dt_sigma_x, self._dt_sigma_y
        atan, sin, sqrt = math.atan, math.sin, math.sqrt
        lam_s, alp_s = self._slip_ratio, self._slip_angle
        wheels = self._wheels
        bx_over_upx = b_x * inv_upx
        f_min = FRICTION_FACTOR_MIN
        mu_x0, mu_y0 = 1.0 - mu_sx, 1.0 - mu_sy
        mu_x1, mu_y1 = mu_sx * inv_fz0_mu, mu_sy * inv_fz0_mu
        fx_sum = fy_sum = mz = fy_front = 0.0
        loads = [0.0, 0.0, 0.0, 0.0]
        damping = [0.0, 0.0, 0.0, 0.0]
        for i, xi, yi, b_y_mu_nominal, inv_fz_nominal, steered in wheels:
            vxi = vx - r * yi
            vyi = vy + r * xi
            if steered:
                vcx = vxi * cos_d + vyi * sin_d
                vcy = vyi * cos_d - vxi * sin_d
            else:
                vcx, vcy = vxi, vyi
            vcx_s[i] = vcx
            vcy_s[i] = vcy
            abs_vcx = vcx if vcx >= 0.0 else -vcx
            wheel_speed = omega[i] * radius
            slip_speed = wheel_speed - vcx
            fzi = fz[i]
            # Friction falling with load (as tyre.friction_load_factor), PAC2002 p_D2.
            f_mx = mu_x0 + mu_x1 * fzi  # 1 + (p_Dx2 / p_Dx1) (Fz / F_z0 - 1)
            f_my = mu_y0 + mu_y1 * fzi
            f_mx = f_mx if f_mx > f_min else f_min
            f_my = f_my if f_my > f_min else f_min
            # Load-degressive cornering stiffness, independent of mu(Fz) (as
            # tyre.lateral_stiffness_factor).
            scale = 1.0 - eps_y * (fzi * inv_fz_nominal - 1.0)
            b_y = b_y_mu_nominal * (scale if scale > 0.2 else 0.2) / f_my
            # Relaxation states, implicit Euler (as wheel.relax_kappa, relax_tan_alpha), held
            # within the elastic deflection unless the kinematic slip lies beyond it (as
            # wheel.slip_state_bounds with wheel.kinematic_slip). Inside the elastic limit
            # no bound can act: the kinematic slip is needed only outside it.
            kap = (kappa[i] + dts_x * slip_speed) / (1.0 + dts_x * abs_vcx)
            if kap > k_el or kap < -k_el:
                kin = slip_speed / (abs_vcx if abs_vcx > KINEMATIC_FLOOR_MPS
                                    else KINEMATIC_FLOOR_MPS)
                if kap > k_el:
                    if kin < kap:
                        kap = kin if kin > k_el else k_el
                elif kin > kap:
                    kap = kin if kin < -k_el else -k_el
            tan_a = (alpha[i] - dts_y * vcy) / (1.0 + dts_y * abs_vcx)
            tb = tan_a * b_y  # compared with 1 / C_y: |tan_a| beyond 1 / (B_y C_y)
            if tb > inv_c_y or tb < -inv_c_y:
                t_el = inv_c_y / b_y
                kin = -vcy / (abs_vcx if abs_vcx > KINEMATIC_FLOOR_MPS else KINEMATIC_FLOOR_MPS)
                if tan_a > t_el:
                    if kin < tan_a:
                        tan_a = kin if kin > t_el else t_el
                elif tan_a < -t_el and kin > tan_a:
                    tan_a = kin if kin < -t_el else -t_el
            kappa[i] = kap
            alpha[i] = tan_a
            w = 0.0
            if abs_vcx < v_low:  # low-speed damping (as wheel.low_speed_weight)
                q = abs_vcx * inv_v_low
                q = 1.0 - q * q
                w = q * q
                kap += w * slip_speed * inv_vsx
                tan_a -= w * vcy * inv_vsy
            lam = kap / (1.0 + kap) if kap >= 0.0 else kap  # (9) from kappa
            alp = atan(tan_a)
            lam_s[i] = lam
            alp_s[i] = alp
            # Combined-slip Pacejka, inlined copy of tyre.combined_forces (a test checks
            # the two agree on every step of a manoeuvre).
            mu_fz = mu[i] * fzi
            d_i = mu_fz * f_mx
            d_y = mu_fz * f_my
            sx = lam * bx_over_upx
            sy = alp * b_y * inv_upy
            s_c = sqrt(sx * sx + sy * sy)
            if s_c < 1e-9:
                fxi = d_i * b_x * c_x * lam
                fyi = d_y * b_y * c_y * alp
            else:
                ux = s_c * upx
                uy = s_c * upy
                fxi = d_i * sin(c_x * atan(ux - e_x * (ux - atan(ux)))) * sx / s_c
                fyi = d_y * sin(c_y * atan(uy - e_y * (uy - atan(uy)))) * sy / s_c
            fx_t[i] = fxi
            fy_t[i] = fyi
            if steered:
                fxb = fxi * cos_d - fyi * sin_d
                fyb = fxi * sin_d + fyi * cos_d
                fy_front += fyb
            else:
                fxb, fyb = fxi, fyi
            fx_sum += fxb
            fy_sum += fyb
            mz += xi * fyb - yi * fxb
            # Load torque on the wheel, -(F_x R + F_r R) of (11); rolling resistance fades
            # out at standstill (as wheel.rolling_resistance_torque_nm).
            ratio = wheel_speed * inv_rr_v
            ratio = -1.0 if ratio < -1.0 else (1.0 if ratio > 1.0 else ratio)
            loads[i] = -(fxi * radius + rr_per_n * fzi * ratio)
            if w > 0.0:
                # d(F_x R)/d(omega) through the damping slip, with the secant F_x / kappa as
                # the slip stiffness (the slope at small slip, ~0 when sliding): the wheel
                # update takes it implicitly.
                stiff = fxi / kap if (kap > 1e-9 or kap < -1e-9) else d_i * b_x * c_x
                damping[i] = stiff * w * inv_vsx * radius * radius
        self._fz = fz

        # Body: (2)-(4) and (10) (aero and grade; rolling resistance acts in the wheels).
        ax = (fx_sum - drag_coeff * vx * abs(vx)) * inv_mass - GRAVITY_MPS2 * sin_g
        ay = fy_sum * inv_mass
        self.ax = ax
        self.ay = ay
        vx_new = vx + dt_s * (ax + r * vy)
        vy_new = vy + dt_s * (ay - r * vx)
        r_new = r + dt_s * mz * inv_iz
        psi_new = self.psi + dt_s * r_new
        cos_p, sin_p = math.cos(psi_new), math.sin(psi_new)
        self.x += dt_s * (vx_new * cos_p - vy_new * sin_p)
        self.y += dt_s * (vx_new * sin_p + vy_new * cos_p)
        self.vx = vx_new
        self.vy = vy_new
        self.r = r_new
        self.psi = psi_new

        # Wheels (11): open differential in front, independent rear; brake friction.
        omega[0], omega[1] = front_axle_step(
            omega[0], omega[1], drive, loads[0], loads[1], caps[0], caps[1],
            damping[0], damping[1], i_front, j_carrier, dt_s,
        )
        omega[2] = rear_wheel_step(omega[2], loads[2], caps[2], i_rear, damping[2], dt_s)
        omega[3] = rear_wheel_step(omega[3], loads[3], caps[3], i_rear, damping[3], dt_s)

        # Longitudinal load transfer follows the tyre forces with the body's pitch lag;
        # the roll degree of freedom carries the lateral one.
        self._fx_lt += (fx_sum - self._fx_lt) * self._lt_alpha
        self._fy_front = fy_front
        self._fy_rear = fy_sum - fy_front
        # Inlined copy of RollModel.advance.
        arm, k_roll, c_roll, inv_i_roll = self._roll_dyn_c
        phi_rate += dt_s * (arm * fy_sum - k_roll * phi - c_roll * phi_rate) * inv_i_roll
        self._roll_rate = phi_rate
        self._roll = phi + dt_s * phi_rate
        self._steps += 1

    def snapshot(self) -> VehicleState:
        """Return the state after the last step (a few us: call it at trace or ECU rate)."""
        radius = self._c.radius_m
        w, vcx, vcy = self._omega, self._vcx, self._vcy
        inv = self._inverter
        pressure = self._brakes.pressure_bar
        fx, fy, fz = self._fx, self._fy, self._fz
        atan2 = math.atan2
        w0, w1, w2, w3 = w
        v0, v1, v2, v3 = vcx
        # Positional construction: VehicleState's field order (keywords cost twice as much).
        return VehicleState(
            self.t_s, self.x, self.y, self.psi, self.vx, self.vy, self.r, self.ax, self.ay,
            atan2(self.vy, self.vx),
            self._steer_deg,
            self._delta,
            (w0, w1, w2, w3),
            (paper_slip_ratio(w0 * radius, v0), paper_slip_ratio(w1 * radius, v1),
             paper_slip_ratio(w2 * radius, v2), paper_slip_ratio(w3 * radius, v3)),
            # (5)-(8) as angles: atan2 of the lateral over the |longitudinal| velocity.
            (-atan2(vcy[0], abs(v0)), -atan2(vcy[1], abs(v1)),
             -atan2(vcy[2], abs(v2)), -atan2(vcy[3], abs(v3))),
            (fx[0], fx[1], fx[2], fx[3]),
            (fy[0], fy[1], fy[2], fy[3]),
            fz,
            (pressure[0], pressure[1], pressure[2], pressure[3]),
            self._brakes.torque_capacity_nm(),
            self._c.reduction * 0.5 * (w0 + w1) * RADPS_TO_RPM,
            inv.torque_cmd_limited_nm,
            inv.torque_nm,
            self._drive_torque,
            inv.iq_a,
            inv.iq_ref_a,
            inv.vq_v,
            inv.dc_voltage_v,
            inv.dc_current_a,
            self._roll,
            self._roll_rate,
            self._lift,
        )
