"""Gateway configuration models: frozen pydantic models, one per TOML section.

Every field carries its unit in its name. Types are strict (a TOML string is never read
as a number, a number never as a boolean). Every field has a documented default, so an
empty file is a valid configuration. Loading and the error messages are in
:mod:`gateway.config.loading` and :mod:`gateway.config.errors`.
"""

from __future__ import annotations

import ipaddress
import math
import re
from typing import Annotated, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from gateway.config.errors import FieldCheckError
from gateway.config.ysc_models import YscConfig
from gateway.physics.motor_equations import DQ_TORQUE_PER_BACK_EMF, DqMotor
from gateway.wire import percent

# Percent of peak power (and of peak-current torque) a map row may exceed: published maps
# are measured curves and are rounded, so an exact bound would reject honest data.
DEFAULT_POWER_TOLERANCE_PCT = 5.0
RPM_TO_RAD_PER_S = 2.0 * math.pi / 60.0
W_PER_KW = 1e3
# Linux IFNAMSIZ is 16 bytes including the terminating NUL.
MAX_NETDEV_NAME_CHARS = 15
# Largest torque (Nm) motor.peak_current_a may give with motor.torque_constant_nm_per_a,
# eq. (13): ten times the largest road-vehicle traction motors (about 1,000 Nm). Above it
# the constants are a unit mistake, and the product stays far from float overflow (1e308
# A times 1e308 Nm/A is inf, and every torque is below inf).
MAX_CURRENT_LIMIT_TORQUE_NM = 10_000.0
# Largest peak power (kW, motor and battery): ten times the largest road-vehicle traction
# drives (about 1 MW). Above it the value is a unit mistake (W for kW), and the power
# checks (kW * 1e3 * tolerance) stay finite.
MAX_POWER_KW = 10_000.0
# How far K_t may be from 1.5 K_b, percent of K_t: the two are measured by different tests
# (torque per ampere on a dynamometer, open-circuit back-EMF) and magnet temperature and
# saturation move them by one or two percent; a wrong convention or unit is 18 % or more.
POWER_BALANCE_TOLERANCE_PCT = 3.0
# Largest DC-link voltage (V) a traction drive has: 800 V systems reach about 1,000 V;
# above it the value is a unit mistake (mV).
MAX_DC_VOLTAGE_V = 2000.0
# Speeds checked between two map rows for field-weakening feasibility: the table is
# interpolated linearly, and a chord of the constant-power hyperbola lies above it, so the
# middle of a segment can be out of reach while both rows are not.
MAP_CHECK_POINTS_PER_SEGMENT = 8

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
PositiveFloat = Annotated[float, Field(gt=0.0, allow_inf_nan=False)]
NonNegativeFloat = Annotated[float, Field(ge=0.0, allow_inf_nan=False)]



class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


class CanConfig(_Frozen):
    """The CAN bus the gateway talks on (a python-can interface)."""

    interface: Literal["udp_loopback", "virtual", "socketcan"] = Field(
        "udp_loopback",
        description="python-can interface: udp_loopback (multi-process bus confined to this "
        "machine), virtual (in-process, for tests) or socketcan (vcan0, can0)",
    )
    channel: str = Field(
        "239.74.163.2",
        description="udp_loopback: IPv4 multicast group (224.0.0.0/4); socketcan: network "
        "interface name (vcan0, can0); virtual: any name shared by the buses to connect",
    )
    port: Annotated[int, Field(ge=1024, le=65535)] = Field(
        43113, description="UDP port of the udp_loopback bus (ignored by the other interfaces)"
    )
    bitrate_bps: Annotated[int, Field(ge=10_000, le=1_000_000)] = Field(
        500_000,
        description="nominal bus bitrate; must match the link (socketcan: set by ip link or "
        "systemd-networkd, not by the gateway) and the DBC's Baudrate",
    )

    @model_validator(mode="after")
    def _channel_fits_interface(self) -> Self:
        channel = self.channel
        if not channel.strip():
            raise FieldCheckError("channel", channel, "must not be empty")
        if self.interface == "udp_loopback":
            try:
                addr = ipaddress.ip_address(channel)
            except ValueError:
                raise FieldCheckError(
                    "channel", channel, "udp_loopback needs an IPv4 multicast group "
                    "(224.0.0.0/4), e.g. 239.74.163.2") from None
            if addr.version != 4 or not addr.is_multicast:
                raise FieldCheckError(
                    "channel", channel, "udp_loopback needs an IPv4 multicast group "
                    "(224.0.0.0/4), e.g. 239.74.163.2")
        elif self.interface == "socketcan" and not re.fullmatch(
                rf"[A-Za-z0-9_.\-]{{1,{MAX_NETDEV_NAME_CHARS}}}", channel):
            raise FieldCheckError(
                "channel", channel, "socketcan needs a network interface name of at most "
                f"{MAX_NETDEV_NAME_CHARS} characters (letters, digits, _ . -), e.g. can0")
        return self


class MotorConfig(_Frozen):
    """Traction motor and transmission constants, eqs. (12)-(14) of the paper.

    dq quantities are amplitude-invariant (phase peak values, P = 3/2 (v_d i_d + v_q i_q);
    see :mod:`gateway.physics.motor_equations`), so the power balance is K_t = 1.5 K_b.
    """

    torque_constant_nm_per_a: PositiveFloat = Field(
        0.65, description="K_t in T_m = K_t * i_q, eq. (13); amplitude-invariant dq: "
        "K_t = 1.5 p psi_m = 1.5 * back_emf_v_s_per_rad (estimate: 260 Nm at 400 A of the "
        "420 A peak)")
    q_resistance_ohm: PositiveFloat = Field(
        0.018, description="R_q, phase resistance in eq. (12) (both axes)")
    q_inductance_h: PositiveFloat = Field(
        0.00021, description="L_q, q-axis inductance in eq. (12) (estimate: see "
        "d_inductance_h)")
    d_inductance_h: Annotated[float, Field(gt=0.0, le=1.0, allow_inf_nan=False)] = Field(
        0.00021, description="L_d, d-axis inductance of the field weakening, v_q = R i_q + "
        "w_e L_d i_d + K_b w_m (estimate: surface magnets, L_d = L_q, so T_m = K_t i_q holds "
        "with field weakening; the value lets the 100 kW map be delivered down to "
        "dc_voltage_min_v within peak_current_a)")
    pole_pairs: Annotated[int, Field(ge=1, le=32)] = Field(
        4, description="p, electrical per mechanical speed w_e = p w_m (estimate: 8 poles, "
        "usual for traction PMSMs of 12,000 rpm)")
    back_emf_v_s_per_rad: PositiveFloat = Field(
        0.4333, description="K_b in eq. (12): peak phase back-EMF per mechanical rad/s "
        "(p psi_m); must be torque_constant_nm_per_a / 1.5 within "
        f"{POWER_BALANCE_TOLERANCE_PCT:g} % (power balance)")
    reduction_ratio: PositiveFloat = Field(
        9.6, description="k, motor to wheel speed ratio in T_d = T_m * eta_t * k, eq. (14)")
    transmission_efficiency: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.95, description="eta_t in eq. (14), 0 < eta_t <= 1")
    rated_current_a: PositiveFloat = Field(
        220.0, description="continuous phase current amplitude sqrt(i_d^2 + i_q^2)")
    peak_current_a: PositiveFloat = Field(
        420.0, description="largest phase current amplitude sqrt(i_d^2 + i_q^2) the "
        "inverter may be asked for (the current circle); must not be below rated_current_a")
    peak_power_kw: Annotated[float, Field(gt=0.0, le=MAX_POWER_KW, allow_inf_nan=False)] = Field(
        100.0, description="peak mechanical power; every map row must stay within it "
        "(plus speed_torque_map.power_tolerance_pct)")
    voltage_utilisation: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.577, description="largest dq voltage amplitude sqrt(v_d^2 + v_q^2) per DC-link "
        "volt (space-vector modulation gives 1/sqrt(3) in amplitude-invariant dq)")
    dc_voltage_min_v: Annotated[float, Field(gt=0.0, le=MAX_DC_VOLTAGE_V,
                                             allow_inf_nan=False)] = Field(
        330.0, description="lowest DC-link voltage the speed-torque map must hold at: "
        "every map torque must be reachable there within the voltage and current limits, "
        "with field weakening; also the voltage the i_d command assumes while no "
        "INV_Electrical is known (estimate: the 350 V nominal battery low and under load)")

    @model_validator(mode="after")
    def _peak_not_below_rated(self) -> Self:
        if self.peak_current_a < self.rated_current_a:
            raise FieldCheckError(
                "peak_current_a", self.peak_current_a,
                f"must not be below rated_current_a ({self.rated_current_a})")
        return self

    @model_validator(mode="after")
    def _current_limit_torque_bounded(self) -> Self:
        # Checked as a product: each factor alone may be finite while K_t * I_peak is inf,
        # and an inf limit would let every map row through.
        torque_nm = self.torque_constant_nm_per_a * self.peak_current_a
        if not torque_nm <= MAX_CURRENT_LIMIT_TORQUE_NM:
            raise FieldCheckError(
                "peak_current_a", self.peak_current_a,
                f"with torque_constant_nm_per_a = {self.torque_constant_nm_per_a:g} it gives "
                f"{torque_nm:g} Nm (eq. 13), above the {MAX_CURRENT_LIMIT_TORQUE_NM:g} Nm "
                "any traction motor reaches (a unit mistake?)")
        return self

    @model_validator(mode="after")
    def _power_balance(self) -> Self:
        kt, kb = self.torque_constant_nm_per_a, self.back_emf_v_s_per_rad
        balanced_kb = kt / DQ_TORQUE_PER_BACK_EMF
        off_pct = 100.0 * abs(kt - DQ_TORQUE_PER_BACK_EMF * kb) / kt
        if not off_pct <= POWER_BALANCE_TOLERANCE_PCT:
            raise FieldCheckError(
                "back_emf_v_s_per_rad", kb,
                f"breaks the power balance with torque_constant_nm_per_a = {kt:g}: "
                f"amplitude-invariant dq needs K_t = {DQ_TORQUE_PER_BACK_EMF:g} K_b "
                f"(K_b = {balanced_kb:.4g} V·s/rad for this K_t), off by {off_pct:.1f} % "
                f"(tolerance {POWER_BALANCE_TOLERANCE_PCT:g} %)")
        return self


class MapPoint(_Frozen):
    """One row of the speed-torque map."""

    speed_rpm: NonNegativeFloat = Field(description="motor speed of this row")
    motoring_torque_nm: NonNegativeFloat = Field(
        description="largest motoring torque at this speed (magnitude)")
    regen_torque_nm: NonNegativeFloat = Field(
        description="largest regenerative torque at this speed (magnitude, before the "
        "battery charge power limit and the low-speed fade)")


def _default_map_points() -> tuple[MapPoint, ...]:
    # 260 Nm constant torque up to the 3,670 rpm base speed, then 100 kW constant power.
    rows = [
        (0, 260.0, 200.0),
        (1000, 260.0, 200.0),
        (2000, 260.0, 200.0),
        (3000, 260.0, 200.0),
        (3670, 260.0, 200.0),
        (4500, 212.0, 170.0),
        (6000, 159.0, 127.0),
        (7500, 127.0, 102.0),
        (9000, 106.0, 85.0),
        (10500, 91.0, 73.0),
        (12000, 79.0, 64.0),
    ]
    return tuple(
        MapPoint(speed_rpm=float(s), motoring_torque_nm=m, regen_torque_nm=r)
        for s, m, r in rows
    )


class SpeedTorqueMapConfig(_Frozen):
    """Motor speed (rpm) to max motoring and max regenerative torque (Nm), both magnitudes."""

    # strict=False on the table only: TOML arrays arrive as lists; the rows stay strict.
    points: tuple[MapPoint, ...] = Field(
        default_factory=_default_map_points, min_length=2, strict=False,
        description="the table, one [[speed_torque_map.points]] row per speed; speeds "
        "strictly increasing from 0 rpm, linear interpolation between rows, 0 Nm above "
        "the last row")
    power_tolerance_pct: Annotated[float, Field(ge=0.0, le=50.0)] = Field(
        DEFAULT_POWER_TOLERANCE_PCT,
        description="how far a row may exceed motor.peak_power_kw and the torque of "
        "motor.peak_current_a (rounded published curves)")
    battery_charge_power_max_kw: Annotated[
        float, Field(gt=0.0, le=MAX_POWER_KW, allow_inf_nan=False)] = Field(
        50.0, description="regeneration is also limited to this charge power")
    regen_fade_start_rpm: NonNegativeFloat = Field(
        600.0, description="below this speed regeneration fades linearly towards zero "
        "(near standstill a braking torque would reverse the vehicle)")
    regen_fade_end_rpm: NonNegativeFloat = Field(
        150.0, description="regeneration is zero below this speed; must not exceed "
        "regen_fade_start_rpm (equal values make the fade a step)")

    @field_validator("points")
    @classmethod
    def _speeds_strictly_increasing(cls, points: tuple[MapPoint, ...]) -> tuple[MapPoint, ...]:
        if points[0].speed_rpm != 0.0:
            raise FieldCheckError("[0].speed_rpm", points[0].speed_rpm,
                               "the first row must be at speed_rpm = 0")
        for i in range(1, len(points)):
            if points[i].speed_rpm <= points[i - 1].speed_rpm:
                raise FieldCheckError(
                    f"[{i}].speed_rpm", points[i].speed_rpm,
                    f"speeds must be strictly increasing, but row {i - 1} has "
                    f"{points[i - 1].speed_rpm}")
        return points

    @model_validator(mode="after")
    def _fade_order(self) -> Self:
        if self.regen_fade_end_rpm > self.regen_fade_start_rpm:
            raise FieldCheckError(
                "regen_fade_end_rpm", self.regen_fade_end_rpm,
                f"must not exceed regen_fade_start_rpm ({self.regen_fade_start_rpm})")
        return self

    @property
    def max_speed_rpm(self) -> float:
        """Highest speed in the table (rpm); above it the torque is 0."""
        return self.points[-1].speed_rpm


class AdaptationConfig(_Frozen):
    """How ESP percent requests become motor torque."""

    reference: Literal["available", "fixed"] = Field(
        "fixed",
        description="what the ESP's percentages refer to (and what is advertised back): "
        "fixed = fixed_reference_torque_nm, a constant as production ESPs normalise to "
        "(VW's normalisation torque, BMW's standard torque); available = the map's "
        "motoring torque at the present speed. Either way a request is converted with the "
        "reference last sent to the ESP")
    fixed_reference_torque_nm: PositiveFloat = Field(
        260.0, description="reference torque with reference = fixed (what the "
        "predecessor's engine advertised); 10..1000 Nm on the 0.5 Nm grid of the "
        "ReferenceTorque signal, checked whichever reference is chosen")
    mode: Literal["mimic", "direct"] = Field(
        "mimic",
        description="mimic = slow path through a first-order lag like an engine's air path; "
        "direct = fast and slow targets both applied in the same cycle")
    slow_path_time_constant_s: Annotated[float, Field(gt=0.0, le=5.0)] = Field(
        0.3, description="time constant of the slow-path lag in mimic mode (the air-path "
        "lag the ESP was tuned against)")
    recovery_rate_nm_per_s: Annotated[float, Field(gt=0.0, le=5000.0)] = Field(
        400.0, description="torque comes back at this rate after an intervention, never as "
        "a step (the wheel would spin again)")
    msr_max_positive_torque_nm: NonNegativeFloat = Field(
        30.0, description="largest positive torque an MSR request may ask for (overrun drag "
        "compensation only)")

    @field_validator("fixed_reference_torque_nm")
    @classmethod
    def _reference_fits_the_signal(cls, torque_nm: float) -> float:
        signal = (f"the ReferenceTorque signal carries {percent.REFERENCE_FLOOR_NM:g}.."
                  f"{percent.REFERENCE_MAX_NM:g} Nm in {percent.REFERENCE_BIT_NM:g} Nm steps")
        if torque_nm > percent.REFERENCE_MAX_NM:
            msg = f"above the {percent.REFERENCE_MAX_NM:g} Nm maximum: {signal}"
            raise ValueError(msg)
        if torque_nm < percent.REFERENCE_FLOOR_NM:
            msg = (f"below the {percent.REFERENCE_FLOOR_NM:g} Nm floor (the gateway would "
                   f"advertise {percent.REFERENCE_FLOOR_NM:g} Nm instead): {signal}")
            raise ValueError(msg)
        if not (torque_nm / percent.REFERENCE_BIT_NM).is_integer():
            msg = (f"not on the {percent.REFERENCE_BIT_NM:g} Nm grid (the gateway would "
                   f"advertise {percent.quantise_reference_nm(torque_nm):g} Nm instead): "
                   f"{signal}")
            raise ValueError(msg)
        return torque_nm


class SupervisionConfig(_Frozen):
    """Receive supervision: timeouts, E2E error bounds, recovery rules."""

    esp_timeout_cycles: Annotated[int, Field(ge=1, le=50)] = Field(
        3, description="ESP frames (10 ms cycle) missed before the ESP counts as lost")
    vcu_timeout_cycles: Annotated[int, Field(ge=1, le=50)] = Field(
        5, description="VCU frames (10 ms cycle) missed before the VCU counts as lost")
    inverter_timeout_cycles: Annotated[int, Field(ge=1, le=50)] = Field(
        5, description="inverter frames (10 ms cycle) missed before the inverter counts as lost")
    error_bound: Annotated[int, Field(ge=1, le=100)] = Field(
        3, description="bad frames (CRC, counter, DLC, range) tolerated in the error window "
        "before the sender counts as lost")
    recovery_good_frames: Annotated[int, Field(ge=1, le=1000)] = Field(
        5, description="good frames in a row needed before a lost sender counts as back")
    vcu_loss_ramp_nm_per_s: Annotated[float, Field(gt=0.0, le=5000.0)] = Field(
        300.0, description="ramp of the torque command to zero when the VCU is lost (the "
        "driver demand is unknown)")


class MonitorConfig(_Frozen):
    """Independent torque monitor (E-Gas level 2)."""

    tolerance_nm: Annotated[float, Field(gt=0.0, le=100.0)] = Field(
        10.0, description="command or actual torque may exceed the permissible torque by this "
        "much")
    debounce_s: Annotated[float, Field(gt=0.0, le=1.0)] = Field(
        0.02, description="for this long before the monitor clamps and latches a fault")
    inverter_response_time_s: Annotated[float, Field(gt=0.0, le=0.5)] = Field(
        0.03, description="time the inverter takes from receiving a torque command to "
        "reporting the torque (current loop and its own INV_Status scheduling); with one "
        "INV_Status cycle it is the window in which the actual torque may still follow "
        "an earlier, higher permissible torque")


# A topic level may not hold the separator or the wildcards (MQTT 3.1.1, 4.7.1); NUL is
# refused by every broker.
_TOPIC_FORBIDDEN = "+#\0"
# How long the gateway waits for the broker's CONNACK before it gives up on an attempt
# and backs off: a broker that accepts TCP and then says nothing must not hold the
# publisher longer than this.
DEFAULT_CONNECT_TIMEOUT_S = 5.0


class MqttConfig(_Frozen):
    """Telemetry side channel: the gateway subscribes to nothing, so it cannot change control.

    See docs/telemetry.md for the topics, the payloads and the reason for no subscriptions.
    """

    enabled: bool = Field(default=False, description="publish telemetry over MQTT")
    host: str = Field("127.0.0.1", min_length=1, description="MQTT broker host")
    port: Annotated[int, Field(ge=1, le=65535)] = Field(
        1883, description="MQTT broker port (8883 is the usual TLS port)")
    topic_prefix: str = Field(
        "asr-gateway", min_length=1, max_length=200,
        description="every topic starts with this prefix and a slash; no MQTT wildcards (+, #)")
    vehicle_id: str = Field(
        "vehicle-1", min_length=1, max_length=64,
        description="the vehicle's topic level, <topic_prefix>/<vehicle_id>/...; also the "
        "MQTT client id's suffix; no slash and no MQTT wildcards (+, #)")
    state_rate_hz: Annotated[float, Field(ge=1.0, le=50.0, allow_inf_nan=False)] = Field(
        10.0, description="rate of the state messages, Hz (1 to 50; health is 1 Hz, status "
        "and events are sent on change)")
    ca_file: str = Field(
        "", description="PEM file of the CA that signed the broker's certificate; set, the "
        "connection uses TLS and checks the broker's name; empty: plain TCP")
    client_cert_file: str = Field(
        "", description="PEM client certificate for brokers that require one (needs "
        "client_key_file and ca_file); empty: none")
    client_key_file: str = Field(
        "", description="PEM private key of client_cert_file; empty: none")
    credentials_file: str = Field(
        "", description="file with the MQTT username on its first line and the password "
        "on its second; must not be readable by others (check-config refuses it); empty: "
        "connect without credentials")
    event_queue_max: Annotated[int, Field(ge=1, le=100_000)] = Field(
        1000, description="events held while the broker is unreachable, published oldest "
        "first once it is back; beyond this the oldest are dropped and counted")
    reconnect_initial_s: Annotated[float, Field(ge=0.05, le=60.0, allow_inf_nan=False)] = Field(
        0.5, description="first wait before a reconnect; each failed attempt doubles it, "
        "with random jitter, up to reconnect_max_s")
    reconnect_max_s: Annotated[float, Field(ge=0.1, le=600.0, allow_inf_nan=False)] = Field(
        30.0, description="longest wait between reconnect attempts; must not be below "
        "reconnect_initial_s")
    connect_timeout_s: Annotated[float, Field(ge=0.5, le=60.0, allow_inf_nan=False)] = Field(
        DEFAULT_CONNECT_TIMEOUT_S, description="how long an attempt waits for the broker to "
        "accept the connection, and a publish for its acknowledgement")
    keepalive_s: Annotated[int, Field(ge=5, le=3600)] = Field(
        15, description="MQTT keep-alive: a broker that stops answering is noticed after "
        "1.5 times this, and the Last Will is published that long after a crash")

    @field_validator("topic_prefix")
    @classmethod
    def _no_wildcards(cls, prefix: str) -> str:
        if any(c in prefix for c in _TOPIC_FORBIDDEN):
            msg = "must not contain the MQTT wildcards + or # (or NUL): it is a publish topic"
            raise ValueError(msg)
        return prefix

    @field_validator("vehicle_id")
    @classmethod
    def _one_topic_level(cls, vehicle_id: str) -> str:
        if any(c in vehicle_id for c in _TOPIC_FORBIDDEN + "/") or not vehicle_id.strip():
            msg = ("must be one topic level: not blank, no slash, no MQTT wildcards + or # "
                   "(or NUL)")
            raise ValueError(msg)
        return vehicle_id

    @model_validator(mode="after")
    def _tls_and_backoff_consistent(self) -> Self:
        if bool(self.client_cert_file) != bool(self.client_key_file):
            given = "client_cert_file" if self.client_cert_file else "client_key_file"
            missing = "client_key_file" if self.client_cert_file else "client_cert_file"
            raise FieldCheckError(missing, "", f"must be set together with {given}")
        if self.client_cert_file and not self.ca_file:
            raise FieldCheckError("ca_file", "", "a client certificate needs TLS: set ca_file "
                                  "to the CA that signed the broker's certificate")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise FieldCheckError("reconnect_max_s", self.reconnect_max_s,
                                  f"must not be below reconnect_initial_s "
                                  f"({self.reconnect_initial_s:g})")
        return self


class LoggingConfig(_Frozen):
    """Structured logging."""

    level: Literal["debug", "info", "warning", "error"] = Field(
        "info", description="lowest level written")
    format: Literal["auto", "json", "console"] = Field(
        "auto", description="auto = JSON lines when stdout is not a TTY (journald), "
        "coloured console on a TTY; json; console")


class GatewayConfig(_Frozen):
    """The whole gateway configuration (one TOML file)."""

    can: CanConfig = Field(default_factory=CanConfig, description="the CAN bus")
    motor: MotorConfig = Field(default_factory=MotorConfig, description="motor constants")
    speed_torque_map: SpeedTorqueMapConfig = Field(
        default_factory=SpeedTorqueMapConfig, description="the speed-torque map")
    adaptation: AdaptationConfig = Field(
        default_factory=AdaptationConfig, description="percent requests to torque")
    supervision: SupervisionConfig = Field(
        default_factory=SupervisionConfig, description="timeouts and E2E error handling")
    monitor: MonitorConfig = Field(
        default_factory=MonitorConfig, description="independent torque monitor")
    mqtt: MqttConfig = Field(default_factory=MqttConfig, description="telemetry")
    ysc: YscConfig = Field(default_factory=YscConfig, description="yaw stability control")
    logging: LoggingConfig = Field(default_factory=LoggingConfig, description="logging")

    @model_validator(mode="after")
    def _map_within_motor(self) -> Self:
        stm = self.speed_torque_map
        mo = self.motor
        margin = 1.0 + stm.power_tolerance_pct / 100.0
        power_limit_w = mo.peak_power_kw * W_PER_KW * margin
        current_limit_nm = mo.torque_constant_nm_per_a * mo.peak_current_a * margin
        for i, p in enumerate(stm.points):
            omega = p.speed_rpm * RPM_TO_RAD_PER_S
            for name, torque in (("motoring_torque_nm", p.motoring_torque_nm),
                                 ("regen_torque_nm", p.regen_torque_nm)):
                where = f"speed_torque_map.points[{i}].{name}"
                power_w = omega * torque
                if power_w > power_limit_w:
                    raise FieldCheckError(
                        where, torque,
                        f"{torque:g} Nm at {p.speed_rpm:g} rpm is {power_w / W_PER_KW:.1f} kW, "
                        f"above motor.peak_power_kw = {mo.peak_power_kw:g} kW "
                        f"+ {stm.power_tolerance_pct:g} %")
                if torque > current_limit_nm:
                    raise FieldCheckError(
                        where, torque,
                        f"above the {mo.torque_constant_nm_per_a * mo.peak_current_a:.1f} Nm "
                        f"that motor.peak_current_a ({mo.peak_current_a:g} A) gives with "
                        f"motor.torque_constant_nm_per_a ({mo.torque_constant_nm_per_a:g}) "
                        f"+ {stm.power_tolerance_pct:g} %")
        return self

    @model_validator(mode="after")
    def _map_deliverable(self) -> Self:
        """Every map torque is reachable at motor.dc_voltage_min_v, with field weakening.

        The rows and points between them (the table is interpolated) are checked with the
        core's own equations, so the check judges the map as the gateway will run it.
        """
        stm = self.speed_torque_map
        mo = self.motor
        margin = 1.0 + stm.power_tolerance_pct / 100.0
        dq = DqMotor.from_config(mo)
        dq.peak_current_a *= margin  # the same rounding allowance as _map_within_motor
        points = stm.points
        steps = MAP_CHECK_POINTS_PER_SEGMENT
        for i, p in enumerate(points):
            following = points[i + 1] if i + 1 < len(points) else None
            for k in range(steps if following is not None else 1):
                if following is None or k == 0:
                    speed, motoring, regen = p.speed_rpm, p.motoring_torque_nm, p.regen_torque_nm
                else:
                    f = k / steps
                    speed = p.speed_rpm + f * (following.speed_rpm - p.speed_rpm)
                    motoring = p.motoring_torque_nm + f * (
                        following.motoring_torque_nm - p.motoring_torque_nm)
                    regen = p.regen_torque_nm + f * (following.regen_torque_nm - p.regen_torque_nm)
                ellipse = dq.at(speed, mo.dc_voltage_min_v)
                for name, torque, sign in (("motoring_torque_nm", motoring, 1.0),
                                           ("regen_torque_nm", regen, -1.0)):
                    iq = sign * torque / mo.torque_constant_nm_per_a
                    id_a, required_v, feasible = ellipse.solve(iq)
                    if feasible:
                        continue
                    kind = "motoring" if sign > 0 else "regenerative"
                    at = f"{kind} {torque:.4g} Nm at {speed:.5g} rpm" + (
                        "" if k == 0 else f" (interpolated between rows {i} and {i + 1})")
                    raise FieldCheckError(
                        f"speed_torque_map.points[{i}].{name}", p.motoring_torque_nm
                        if sign > 0 else p.regen_torque_nm,
                        f"{at} is out of the motor's reach at motor.dc_voltage_min_v "
                        f"= {mo.dc_voltage_min_v:g} V: i_q = {abs(iq):.0f} A with the most "
                        f"field weakening the current circle allows (i_d = {id_a:.0f} A, "
                        f"motor.peak_current_a = {mo.peak_current_a:g} A + "
                        f"{stm.power_tolerance_pct:g} %) needs {required_v:.0f} V, above the "
                        f"{ellipse.available_v:.0f} V of motor.voltage_utilisation x "
                        "dc_voltage_min_v")
        return self
