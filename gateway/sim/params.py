"""Vehicle parameters of the simulation: frozen pydantic models loaded from one TOML file.

Every parameter in the file is a table ``{ value = ..., source = "..." }`` whose source
starts with ``published:`` (followed by where it is published) or ``estimate:``
(followed by how it was estimated). The loader refuses a parameter without such a
marking, so the shipped file cannot silently mix measured data with guesses.

The shipped vehicle is a Doblò-class fully electric van
(``gateway/sim/params/doblo_fev.toml``, package data); :func:`default_vehicle_params`
loads it from the installed package or the source tree alike.

All values are SI with the unit in the field name; angles in rad unless named ``_deg``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from gateway.config import POWER_BALANCE_TOLERANCE_PCT, ConfigError, read_toml
from gateway.config.loading import parse_toml
from gateway.physics.motor_equations import DQ_TORQUE_PER_BACK_EMF

GRAVITY_MPS2 = 9.80665  # standard gravity (CGPM 1901): the loads are quoted against it
RPM_TO_RADPS = 2.0 * math.pi / 60.0
DEFAULT_PARAMS_RESOURCE = "params/doblo_fev.toml"  # inside the gateway.sim package
# Percent a map row may exceed the motor's peak power: measured curves are rounded.
MAP_POWER_TOLERANCE_PCT = 5.0

_SOURCE_RE = re.compile(r"^(published|estimate): (\S.*)$", re.DOTALL)
# A published value must say where: at least a few words, not just "published: yes".
_MIN_CITATION_CHARS = 12

Positive = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]
Fraction = Annotated[float, Field(gt=0.0, lt=1.0, allow_inf_nan=False)]
Finite = Annotated[float, Field(allow_inf_nan=False)]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=False)


class ChassisParams(_Frozen):
    """Mass, geometry and inertia of the body; lf + lr equals the wheelbase by construction."""

    mass_kg: Positive
    kerb_mass_kg: Positive
    wheelbase_m: Positive
    cg_to_front_axle_m: Positive
    track_front_m: Positive
    track_rear_m: Positive
    cg_height_m: Positive
    yaw_inertia_kg_m2: Positive
    # Body pitch settles with this time constant; the longitudinal load transfer lags the
    # tyre forces by it (the lateral one follows the roll degree of freedom).
    load_transfer_lag_s: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    # Roll: the body rolls about the axis through the roll centres; each axle's springs
    # and anti-roll bar (stiffness) and dampers carry the roll moment to its wheels.
    roll_stiffness_front_nm_per_rad: Positive
    roll_stiffness_rear_nm_per_rad: Positive
    roll_damping_front_nms_per_rad: NonNegative
    roll_damping_rear_nms_per_rad: NonNegative
    roll_centre_height_front_m: NonNegative
    roll_centre_height_rear_m: NonNegative
    # About the longitudinal axis through the CG; the model adds m h'^2 for the roll axis.
    roll_inertia_kg_m2: Positive

    @model_validator(mode="after")
    def _geometry(self) -> Self:
        if not 0.0 < self.cg_to_front_axle_m < self.wheelbase_m:
            msg = (
                f"cg_to_front_axle_m ({self.cg_to_front_axle_m}) must lie strictly inside the "
                f"wheelbase (0 .. {self.wheelbase_m} m)"
            )
            raise ValueError(msg)
        if self.mass_kg < self.kerb_mass_kg:
            msg = f"mass_kg ({self.mass_kg}) must not be below kerb_mass_kg ({self.kerb_mass_kg})"
            raise ValueError(msg)
        for name in ("roll_centre_height_front_m", "roll_centre_height_rear_m"):
            if getattr(self, name) >= self.cg_height_m:
                msg = (f"{name} ({getattr(self, name)}) must lie below cg_height_m "
                       f"({self.cg_height_m}): the body rolls about an axis under its CG")
                raise ValueError(msg)
        gravity_nm_per_rad = self.mass_kg * GRAVITY_MPS2 * self.roll_arm_m
        if self.roll_stiffness_nm_per_rad <= gravity_nm_per_rad:
            msg = (f"roll_stiffness_front_nm_per_rad + roll_stiffness_rear_nm_per_rad "
                   f"({self.roll_stiffness_nm_per_rad:g}) must exceed m g h' "
                   f"({gravity_nm_per_rad:.0f} N m/rad), or the body falls over")
            raise ValueError(msg)
        return self

    @property
    def roll_axis_height_m(self) -> float:
        """Height (m) of the roll axis under the CG, between the front and rear roll centres."""
        hf, hr = self.roll_centre_height_front_m, self.roll_centre_height_rear_m
        return hf + (hr - hf) * self.cg_to_front_axle_m / self.wheelbase_m

    @property
    def roll_arm_m(self) -> float:
        """Distance h' (m) from the roll axis up to the CG: the lever of the roll moment."""
        return self.cg_height_m - self.roll_axis_height_m

    @property
    def roll_stiffness_nm_per_rad(self) -> float:
        """Total roll stiffness (N m/rad) of both axles."""
        return self.roll_stiffness_front_nm_per_rad + self.roll_stiffness_rear_nm_per_rad

    @property
    def front_roll_stiffness_share(self) -> float:
        """Share of the steady-state lateral load transfer the front axle carries (0..1).

        In a steady turn the roll angle is m a_y h' / (K - m g h'); each axle transfers its
        springs' share K_i of that roll moment plus its own lateral force times its roll
        centre height, F_yi h_rci (F_yf = m a_y lr / L, F_yr = m a_y lf / L).
        """
        m, wheelbase = self.mass_kg, self.wheelbase_m
        roll_per_ay = m * self.roll_arm_m / (self.roll_stiffness_nm_per_rad
                                             - m * GRAVITY_MPS2 * self.roll_arm_m)
        front = (self.roll_stiffness_front_nm_per_rad * roll_per_ay
                 + m * self.cg_to_rear_axle_m / wheelbase * self.roll_centre_height_front_m)
        rear = (self.roll_stiffness_rear_nm_per_rad * roll_per_ay
                + m * self.cg_to_front_axle_m / wheelbase * self.roll_centre_height_rear_m)
        return front / (front + rear)

    @property
    def cg_to_rear_axle_m(self) -> float:
        """Distance lr from the CG to the rear axle (m): wheelbase - lf, so lf + lr = wheelbase."""
        return self.wheelbase_m - self.cg_to_front_axle_m

    @property
    def static_load_front_n(self) -> float:
        """Static vertical load of one front tyre on level ground (N)."""
        return self.mass_kg * GRAVITY_MPS2 * self.cg_to_rear_axle_m / (2.0 * self.wheelbase_m)

    @property
    def static_load_rear_n(self) -> float:
        """Static vertical load of one rear tyre on level ground (N)."""
        return self.mass_kg * GRAVITY_MPS2 * self.cg_to_front_axle_m / (2.0 * self.wheelbase_m)


class RoadLoadParams(_Frozen):
    """Aerodynamic drag and rolling resistance, eq. (10)."""

    air_density_kg_m3: Positive
    drag_area_m2: Positive  # Cd * A
    rolling_resistance_coefficient: Annotated[float, Field(ge=0.0, lt=0.1, allow_inf_nan=False)]


class WheelParams(_Frozen):
    """Wheel and tyre size and rotating inertia, eq. (11)."""

    tyre_size: str
    effective_radius_m: Positive
    # Front includes half-shaft and CV joints; the motor rotor is separate (motor params).
    inertia_front_kg_m2: Positive
    inertia_rear_kg_m2: Positive


# PAC2002's p_D2: friction change per unit dfz; beyond +-1 the friction would turn
# negative within the loads a tyre sees.
FrictionLoadVariation = Annotated[float, Field(gt=-1.0, lt=1.0, allow_inf_nan=False)]


class LongitudinalTyreParams(_Frozen):
    """Pacejka (19) for the longitudinal force, D = mu(Fz) * Fz.

    ``friction_pdx1`` and ``friction_pdx2`` are PAC2002's p_Dx1, p_Dx2: the friction
    falls with the load as (p_Dx1 + p_Dx2 dfz) / p_Dx1 times the road's mu.
    """

    stiffness_factor_b: Positive
    shape_factor_c: Annotated[float, Field(gt=1.0, lt=2.0, allow_inf_nan=False)]
    curvature_factor_e: Annotated[float, Field(ge=-5.0, le=1.0, allow_inf_nan=False)]
    friction_pdx1: Positive
    friction_pdx2: FrictionLoadVariation
    relaxation_length_m: Positive


class LateralTyreParams(_Frozen):
    """Pacejka (20) for the lateral force, D = mu * Fz; B follows from the cornering stiffness.

    The cornering stiffnesses are the paper's C_fo and C_ro: PER TYRE, at the static load
    of that axle; B = C / (C_shape * Fz) there, so the Pacejka slope B*C*D at the nominal
    load equals them by construction.
    """

    shape_factor_c: Annotated[float, Field(gt=1.0, lt=2.0, allow_inf_nan=False)]
    curvature_factor_e: Annotated[float, Field(ge=-5.0, le=1.0, allow_inf_nan=False)]
    cornering_stiffness_front_n_per_rad: Positive
    cornering_stiffness_rear_n_per_rad: Positive
    # Degression of the cornering stiffness with load: C(Fz) = C0 * r * (1 - e * (r - 1)),
    # r = Fz / Fz0. It is why load transfer lowers an axle's total cornering stiffness.
    load_sensitivity: Annotated[float, Field(ge=0.0, lt=0.5, allow_inf_nan=False)]
    # PAC2002's p_Dy1, p_Dy2: the lateral friction falls with the load as
    # (p_Dy1 + p_Dy2 dfz) / p_Dy1 times the road's mu.
    friction_pdy1: Positive
    friction_pdy2: FrictionLoadVariation
    relaxation_length_m: Positive


class TyreParams(_Frozen):
    """Both force directions plus the low-speed treatment of the relaxation-length tyre."""

    longitudinal: LongitudinalTyreParams
    lateral: LateralTyreParams
    # F_z0 of the friction's load dependence, dfz = (Fz - F_z0) / F_z0 (PAC2002 FNOMIN).
    friction_nominal_load_n: Positive
    # Below this contact-point speed the low-speed damping fades in (relaxation-length
    # tyres are undamped springs at standstill).
    low_speed_limit_mps: Positive
    # Slip speed that counts as full slip at standstill: damping = mu * C / this speed.
    low_speed_slip_speed_longitudinal_mps: Positive
    low_speed_slip_speed_lateral_mps: Positive


class MotorParams(_Frozen):
    """PMSM, eqs. (12)-(13), in amplitude-invariant dq as the gateway's ``MotorConfig``.

    K_t = 1.5 K_b (power balance), L_d the d axis of the field weakening, p the pole pairs.
    """

    peak_power_kw: Positive
    peak_torque_nm: Positive
    torque_constant_nm_per_a: Positive
    q_resistance_ohm: Positive
    q_inductance_h: Positive
    d_inductance_h: Positive
    pole_pairs: Annotated[int, Field(ge=1, le=32, strict=True)]
    back_emf_v_s_per_rad: Positive
    peak_current_a: Positive
    rotor_inertia_kg_m2: Positive

    @model_validator(mode="after")
    def _power_balance(self) -> Self:
        kt, kb = self.torque_constant_nm_per_a, self.back_emf_v_s_per_rad
        off_pct = 100.0 * abs(kt - DQ_TORQUE_PER_BACK_EMF * kb) / kt
        if not off_pct <= POWER_BALANCE_TOLERANCE_PCT:
            msg = (
                f"back_emf_v_s_per_rad = {kb} breaks the power balance with "
                f"torque_constant_nm_per_a = {kt}: amplitude-invariant dq needs K_t = "
                f"{DQ_TORQUE_PER_BACK_EMF:g} K_b, off by {off_pct:.1f} %"
            )
            raise ValueError(msg)
        return self

    @model_validator(mode="after")
    def _current_reaches_torque(self) -> Self:
        reachable_nm = self.torque_constant_nm_per_a * self.peak_current_a
        if reachable_nm < self.peak_torque_nm:
            msg = (
                f"torque_constant_nm_per_a * peak_current_a = {reachable_nm:.1f} Nm cannot reach "
                f"peak_torque_nm = {self.peak_torque_nm} Nm"
            )
            raise ValueError(msg)
        return self


class TransmissionParams(_Frozen):
    """Single reduction and open differential, eq. (14)."""

    reduction_ratio: Positive
    efficiency: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]


class InverterParams(_Frozen):
    """The simulated inverter's q-axis current controller."""

    current_loop_bandwidth_hz: Annotated[float, Field(gt=0.0, le=400.0, allow_inf_nan=False)]
    # Largest dq voltage amplitude per DC-link volt (space-vector modulation: 1/sqrt(3)).
    voltage_utilisation: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    # The field-weakening d-axis current is chosen for this share of the available voltage,
    # the rest is headroom for the q-axis current controller.
    field_weakening_voltage_fraction: Fraction


class BatteryParams(_Frozen):
    """A DC source with internal resistance."""

    open_circuit_voltage_v: Positive
    internal_resistance_ohm: Positive
    charge_power_max_kw: Positive


MapRow = tuple[NonNegative, NonNegative, NonNegative]


class SpeedTorqueMapParams(_Frozen):
    """Rows (speed_rpm, max motoring torque Nm, max regen torque Nm), both magnitudes."""

    points: Annotated[tuple[MapRow, ...], Field(min_length=2)]
    # Regen fades linearly from full at the start speed to zero at the end speed.
    regen_fade_start_rpm: NonNegative
    regen_fade_end_rpm: NonNegative

    @field_validator("points")
    @classmethod
    def _increasing(cls, points: tuple[MapRow, ...]) -> tuple[MapRow, ...]:
        if points[0][0] != 0.0:
            msg = f"the first row must be at 0 rpm, got {points[0][0]}"
            raise ValueError(msg)
        for i in range(1, len(points)):
            if points[i][0] <= points[i - 1][0]:
                msg = (
                    f"speeds must be strictly increasing: row {i} has {points[i][0]} rpm after "
                    f"{points[i - 1][0]} rpm"
                )
                raise ValueError(msg)
        return points

    @model_validator(mode="after")
    def _fade_order(self) -> Self:
        if self.regen_fade_end_rpm > self.regen_fade_start_rpm:
            msg = (
                f"regen_fade_end_rpm ({self.regen_fade_end_rpm}) must not exceed "
                f"regen_fade_start_rpm ({self.regen_fade_start_rpm})"
            )
            raise ValueError(msg)
        return self


class BrakeParams(_Frozen):
    """Per-wheel hydraulics: rate-limited build and dump, then a first-order lag."""

    gain_front_nm_per_bar: Positive
    gain_rear_nm_per_bar: Positive
    build_rate_bar_per_s: Positive
    dump_rate_bar_per_s: Positive
    lag_time_constant_s: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)]
    max_pressure_bar: Positive


class SteeringParams(_Frozen):
    """Steering-wheel angle to road-wheel angle; both front wheels equal (delta1 = delta2)."""

    ratio: Annotated[float, Field(ge=5.0, le=40.0, allow_inf_nan=False)]
    max_road_wheel_angle_rad: Annotated[float, Field(gt=0.0, lt=1.2, allow_inf_nan=False)]


class VehicleParams(_Frozen):
    """Every parameter of the simulated vehicle."""

    chassis: ChassisParams
    road_loads: RoadLoadParams
    wheels: WheelParams
    tyres: TyreParams
    motor: MotorParams
    transmission: TransmissionParams
    inverter: InverterParams
    battery: BatteryParams
    speed_torque_map: SpeedTorqueMapParams
    brakes: BrakeParams
    steering: SteeringParams

    @model_validator(mode="after")
    def _map_within_motor(self) -> Self:
        limit_w = self.motor.peak_power_kw * 1e3 * (1.0 + MAP_POWER_TOLERANCE_PCT / 100.0)
        for i, (speed_rpm, motoring_nm, regen_nm) in enumerate(self.speed_torque_map.points):
            for name, torque_nm in (("motoring", motoring_nm), ("regen", regen_nm)):
                if torque_nm > self.motor.peak_torque_nm:
                    msg = (
                        f"speed_torque_map.points[{i}] {name} torque {torque_nm} Nm exceeds "
                        f"motor.peak_torque_nm = {self.motor.peak_torque_nm} Nm"
                    )
                    raise ValueError(msg)
                power_w = speed_rpm * RPM_TO_RADPS * torque_nm
                if power_w > limit_w:
                    msg = (
                        f"speed_torque_map.points[{i}] {name} torque {torque_nm} Nm at "
                        f"{speed_rpm} rpm is {power_w / 1e3:.1f} kW, above motor.peak_power_kw "
                        f"= {self.motor.peak_power_kw} kW + {MAP_POWER_TOLERANCE_PCT} %"
                    )
                    raise ValueError(msg)
        return self


@dataclass(frozen=True, slots=True)
class ParamSource:
    """Where one parameter comes from, as the file states it."""

    path: str  # dotted, e.g. "chassis.mass_kg"
    value: Any
    kind: Literal["published", "estimate"]
    reason: str  # the citation (published) or how it was estimated (estimate)


PARAMS_KIND = "vehicle parameter"  # the first line of a bad file's message says so


def _is_leaf(node: object) -> bool:
    return isinstance(node, dict) and ("value" in node or "source" in node)


def _unwrap(
    node: dict[str, Any], prefix: str, sources: list[ParamSource], problems: list[str]
) -> dict[str, Any]:
    """Replace each ``{value, source}`` leaf by its value; collect the markings."""
    plain: dict[str, Any] = {}
    for key, child in node.items():
        path = f"{prefix}.{key}" if prefix else key
        if _is_leaf(child):
            extra = sorted(set(child) - {"value", "source"})
            if extra:
                problems.append(f"{path}: unexpected keys {extra}; a parameter has value, source")
            if "value" not in child:
                problems.append(f"{path}: has a source but no value")
                continue
            source = child.get("source")
            match = _SOURCE_RE.match(source) if isinstance(source, str) else None
            if match is None:
                problems.append(
                    f"{path}: source must be a string starting with 'published: ' or "
                    f"'estimate: ' followed by the reason, got {source!r}"
                )
            else:
                kind: Literal["published", "estimate"] = (
                    "published" if match.group(1) == "published" else "estimate"
                )
                reason = match.group(2).strip()
                if kind == "published" and len(reason) < _MIN_CITATION_CHARS:
                    problems.append(f"{path}: a published value must say where it is published")
                sources.append(ParamSource(path, child["value"], kind, reason))
            plain[key] = child["value"]
        elif isinstance(child, dict):
            plain[key] = _unwrap(child, path, sources, problems)
        else:
            problems.append(
                f"{path} = {child!r}: every parameter must be a table "
                "{ value = ..., source = \"published: <where>\" | \"estimate: <how>\" }"
            )
    return plain


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def parse_vehicle_params(
    data: dict[str, Any], origin: str = "<data>"
) -> tuple[VehicleParams, tuple[ParamSource, ...]]:
    """Validate parsed TOML data: the parameters and the source marking of each.

    Raises :class:`~gateway.config.ConfigError` listing every unmarked, unknown, missing or invalid
    parameter by its dotted path.
    """
    problems: list[str] = []
    sources: list[ParamSource] = []
    plain = _unwrap(data, "", sources, problems)
    if problems:
        raise ConfigError(origin, problems, PARAMS_KIND)
    try:
        params = VehicleParams.model_validate(plain)
    except ValidationError as exc:
        for err in exc.errors():
            where = _loc(tuple(err["loc"]))
            if err["type"] == "extra_forbidden":
                problems.append(f"{where}: unknown parameter")
            elif err["type"] == "missing":
                problems.append(f"{where}: required parameter is missing")
            else:
                reason = str(err["msg"]).removeprefix("Value error, ")
                problems.append(f"{where} = {err.get('input')!r}: {reason}")
        raise ConfigError(origin, problems, PARAMS_KIND) from None
    return params, tuple(sources)


def load_vehicle_params_with_sources(path: Path) -> tuple[VehicleParams, tuple[ParamSource, ...]]:
    """Load a parameter file: the parameters and the source marking of each.

    The file is read as the gateway configuration is (:func:`gateway.config.read_toml`):
    bounded, UTF-8, each problem on its own line under the file name.
    """
    return parse_vehicle_params(read_toml(path, PARAMS_KIND), str(path))


def load_vehicle_params(path: Path) -> VehicleParams:
    """Load and validate a vehicle parameter file (TOML); see the module docstring."""
    return load_vehicle_params_with_sources(path)[0]


def default_params_text() -> str:
    """Return the shipped Doblò-class FEV parameter file, read from the package data."""
    return resources.files("gateway.sim").joinpath(DEFAULT_PARAMS_RESOURCE).read_text("utf-8")


@lru_cache(maxsize=1)
def default_vehicle_params_with_sources() -> tuple[VehicleParams, tuple[ParamSource, ...]]:
    """Return the shipped parameters and their source markings (parsed once, immutable)."""
    origin = f"gateway.sim/{DEFAULT_PARAMS_RESOURCE}"
    return parse_vehicle_params(parse_toml(default_params_text(), origin, PARAMS_KIND), origin)


def default_vehicle_params() -> VehicleParams:
    """Return the shipped Doblò-class FEV parameters."""
    return default_vehicle_params_with_sources()[0]
