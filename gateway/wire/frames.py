"""Typed, frozen domain values of every frame in ``dbc/asr_gateway.dbc``.

These are what the pure core consumes and produces. Alive counters and CRCs are
not part of them: the codec (:mod:`gateway.wire.codec`) adds and checks those.
Units are in the field names; percentages are of the advertised reference torque.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from enum import IntEnum


class InterventionState(IntEnum):
    """What the gateway tells the ESP about the torque intervention (GW_TorqueFeedback)."""

    NONE = 0
    REDUCTION = 1
    INCREASE = 2
    LIMITED = 3
    FAULT = 4


class DriveDirection(IntEnum):
    """Selected drive direction (VCU_Demand)."""

    NEUTRAL = 0
    FORWARD = 1
    REVERSE = 2


class InverterMode(IntEnum):
    """Requested inverter mode (GW_InverterCommand)."""

    STANDBY = 0
    TORQUE = 1


class InverterState(IntEnum):
    """Reported inverter state (INV_Status)."""

    OFF = 0
    READY = 1
    RUNNING = 2
    FAULT = 3


class GatewayState(IntEnum):
    """Gateway state in GW_Diagnostics."""

    INIT = 0
    NORMAL = 1
    DEGRADED = 2
    FAULT = 3


@dataclass(frozen=True, slots=True)
class AsrRequest:
    """ESP -> GW ``ASR``: the engine torque intervention request.

    Torque percentages are oriented (positive = the selected drive direction).
    ``msr_torque_pct`` is the MSR floor, -100..100 %: negative is the deepest
    regeneration the ESP allows (a partial regen limit), 0 % no regeneration, positive
    a small drive torque (drag compensation). It is meaningful only while
    ``msr_request`` is set.
    """

    asr_request: bool
    msr_request: bool
    esp_intervention_active: bool
    torque_reduction_fast_pct: float
    torque_reduct_slow_pct: float
    msr_torque_pct: float


@dataclass(frozen=True, slots=True)
class TorqueFeedback:
    """GW -> ESP ``GW_TorqueFeedback``: what an engine ECU reports each cycle.

    ``None`` is a value the gateway does not know, sent as the signal's SNA value: the
    actual torque while the inverter's status is not valid, the driver demand while
    the VCU's is not.
    """

    asr_ack: bool
    msr_ack: bool
    intervention_state: InterventionState
    actual_torque_pct: float | None
    driver_demand_pct: float | None


@dataclass(frozen=True, slots=True)
class TorqueLimits:
    """GW -> ESP ``GW_TorqueLimits``: available torque range and the reference torque."""

    max_torque_avail_pct: float
    min_torque_avail_pct: float
    reference_torque_nm: float


@dataclass(frozen=True, slots=True)
class BrakeRequest:
    """GW -> ESP ``GW_BrakeRequest``: per-wheel brake torque (generic YSC), Nm at the wheel."""

    active: bool
    fl_nm: float
    fr_nm: float
    rl_nm: float
    rr_nm: float


@dataclass(frozen=True, slots=True)
class WheelSpeeds:
    """ESP ``ESP_WheelSpeeds``: wheel speed magnitudes, km/h."""

    fl_kph: float
    fr_kph: float
    rl_kph: float
    rr_kph: float


@dataclass(frozen=True, slots=True)
class EspDynamics:
    """ESP ``ESP_Dynamics``: yaw rate, accelerations, brake pressure."""

    brake_active: bool
    yaw_rate_dps: float
    lat_accel_mps2: float
    long_accel_mps2: float
    brake_pressure_bar: float


@dataclass(frozen=True, slots=True)
class EspSteering:
    """ESP ``ESP_Steering``: steering wheel angle and speed."""

    steering_wheel_angle_deg: float
    steering_wheel_speed_dps: float


@dataclass(frozen=True, slots=True)
class VcuDemand:
    """VCU -> GW ``VCU_Demand``: the driver torque demand at the motor shaft."""

    drive_direction: DriveDirection
    brake_pedal_pressed: bool
    driver_torque_demand_nm: float
    accelerator_pedal_pct: float


@dataclass(frozen=True, slots=True)
class InverterCommand:
    """GW -> INV ``GW_InverterCommand``: torque and dq current command with limits.

    ``id_command_a`` is the field-weakening d-axis current (A, <= 0) the gateway's voltage
    check found for the command; currents are amplitude-invariant dq values.
    """

    mode: InverterMode
    enable: bool
    torque_command_nm: float
    iq_command_a: float
    id_command_a: float
    motoring_torque_limit_nm: float
    regen_torque_limit_nm: float


@dataclass(frozen=True, slots=True)
class InverterStatus:
    """INV -> GW ``INV_Status``: speed, actual torque and current, state."""

    state: InverterState
    motor_speed_rpm: float
    actual_torque_nm: float
    iq_actual_a: float
    fault_code: int


@dataclass(frozen=True, slots=True)
class InverterElectrical:
    """INV -> GW ``INV_Electrical``: DC link, temperatures, derating."""

    dc_voltage_v: float
    dc_current_a: float
    motor_temperature_c: float
    inverter_temperature_c: float
    torque_available_pct: float


@dataclass(frozen=True, slots=True)
class GatewayFaults:
    """Fault bits of ``GW_Diagnostics``."""

    esp_request_lost: bool = False
    esp_request_invalid: bool = False
    vcu_lost: bool = False
    vcu_invalid: bool = False
    inverter_lost: bool = False
    inverter_invalid: bool = False
    inverter_reported: bool = False
    monitor_trip: bool = False
    bus_error: bool = False
    voltage_limited: bool = False

    def as_bits(self) -> int:
        """Return the faults as one integer: bit 0 is the first field, in the DBC's order."""
        return sum(1 << i for i, f in enumerate(fields(self)) if getattr(self, f.name))


@dataclass(frozen=True, slots=True)
class GatewayDiagnostics:
    """GW ``GW_Diagnostics``: state, fault bits, cycle-time statistics."""

    state: GatewayState
    faults: GatewayFaults
    cycle_time_max_ms: float
    cycle_overruns: int
    rx_error_count: int


Frame = (
    AsrRequest
    | TorqueFeedback
    | TorqueLimits
    | BrakeRequest
    | WheelSpeeds
    | EspDynamics
    | EspSteering
    | VcuDemand
    | InverterCommand
    | InverterStatus
    | InverterElectrical
    | GatewayDiagnostics
)
