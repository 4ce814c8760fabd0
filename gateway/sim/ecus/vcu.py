"""The simulated vehicle control unit: accelerator pedal -> driver torque demand.

Pedal map: the demand is ``(pedal / 100) ** PEDAL_EXPONENT`` times the motor's
motoring torque at the present speed (the VCU's copy of the speed-torque map), so
full pedal asks for all the motor has at every speed. Pedal released: a small coast
regeneration, as a combustion engine's drag in gear. Brake pedal pressed:
regeneration proportional to the master cylinder pressure, on top of the friction
brakes. Regeneration fades out at low speed like the map's regen limit. The demand
changes no faster than the driveability filter allows.

Pure code: the 10 ms cycle gets its inputs and the time as arguments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gateway.config import SpeedTorqueMapConfig
from gateway.core.speed_torque_map import SpeedTorqueMap
from gateway.wire.frames import DriveDirection, VcuDemand

VCU_CYCLE_S = 0.01  # DBC GenMsgCycleTime of VCU_Demand
# DBC range of DriverTorqueDemand (Nm) and AcceleratorPedal (%).
_DEMAND_NM_MAX = 500.0
_PEDAL_PCT_MAX = 100.0


@dataclass(frozen=True, slots=True)
class VcuTuning:
    """Calibration of the pedal map."""

    # > 1 gives fine control at small pedal travel (a progressive pedal map).
    pedal_exponent: float = 1.3
    # Pedal travel below this counts as released (pedal sensor offset band), %.
    pedal_deadband_pct: float = 2.0
    # Coast regeneration at the motor shaft, Nm: about the drag of the predecessor's
    # engine in gear (roughly 0.05 g in this vehicle).
    coast_regen_nm: float = 20.0
    # Regeneration per bar of master cylinder pressure, Nm/bar (parallel blending).
    brake_regen_nm_per_bar: float = 2.0
    # Driveability filter: the demand moves at most this fast, Nm/s (0 to 260 Nm in
    # about 0.13 s: no driveline shunt, still a brisk launch).
    demand_rate_nm_per_s: float = 2000.0
    # Master cylinder pressure above which the brake pedal counts as pressed, bar.
    brake_pressed_bar: float = 1.0


class Vcu:
    """Turns pedal, brake and motor speed into ``VCU_Demand`` every 10 ms."""

    def __init__(self, map_cfg: SpeedTorqueMapConfig, tuning: VcuTuning | None = None) -> None:
        self.tuning = tuning or VcuTuning()
        self._map = SpeedTorqueMap(map_cfg)
        self._demand_nm = 0.0

    @property
    def demand_nm(self) -> float:
        """The demand of the last cycle, after the driveability filter (Nm)."""
        return self._demand_nm

    def target_demand_nm(self, pedal_pct: float, brake_bar: float, motor_speed_rpm: float) -> float:
        """Unfiltered pedal-map torque (Nm at the motor shaft) for these inputs."""
        t = self.tuning
        pedal = min(max(pedal_pct, 0.0), _PEDAL_PCT_MAX)
        regen_limit = self._map.regen_limit_nm(motor_speed_rpm)
        if brake_bar > t.brake_pressed_bar:
            return -min(regen_limit, t.brake_regen_nm_per_bar * brake_bar)
        if pedal <= t.pedal_deadband_pct:
            return -min(regen_limit, t.coast_regen_nm)
        travel = (pedal - t.pedal_deadband_pct) / (_PEDAL_PCT_MAX - t.pedal_deadband_pct)
        return math.pow(travel, t.pedal_exponent) * self._map.motoring_curve_nm(motor_speed_rpm)

    def cycle(self, now_s: float, pedal_pct: float, brake_bar: float,
              motor_speed_rpm: float) -> VcuDemand:
        """One cycle at ``now_s`` (s): pedal (%), master cylinder (bar), motor speed (rpm)."""
        del now_s  # the cycle is fixed; the filter needs only its length
        t = self.tuning
        target = self.target_demand_nm(pedal_pct, brake_bar, motor_speed_rpm)
        step = t.demand_rate_nm_per_s * VCU_CYCLE_S
        self._demand_nm += min(max(target - self._demand_nm, -step), step)
        demand = min(max(self._demand_nm, -_DEMAND_NM_MAX), _DEMAND_NM_MAX)
        return VcuDemand(
            drive_direction=DriveDirection.FORWARD,
            brake_pedal_pressed=brake_bar > t.brake_pressed_bar,
            driver_torque_demand_nm=demand,
            accelerator_pedal_pct=min(max(pedal_pct, 0.0), _PEDAL_PCT_MAX),
        )
