"""The speed-torque map's regions and what bounds regen at one speed, in plain floats.

These answer the questions ``asr-gateway map`` prints per table row. They use the same
scalar curves as the per-cycle path (:mod:`gateway.core.speed_torque_map`), so the table
shows what the gateway enforces, and they need no numpy: the table works on a vehicle's
base install. :mod:`gateway.core.map_arrays` holds the vectorised curves for the plots.
"""

from __future__ import annotations

from enum import StrEnum

from gateway.config import SpeedTorqueMapConfig
from gateway.core.speed_torque_map import SpeedTorqueMap

# A row belongs to the constant-torque region while its motoring torque is within
# this share of the peak: published tables are rounded.
CONSTANT_TORQUE_SHARE: float = 0.99


class MapRegion(StrEnum):
    """Operating region of the map at one speed."""

    CONSTANT_TORQUE = "constant-torque"
    CONSTANT_POWER = "constant-power"
    FADE = "fade"
    ABOVE_MAX = "above-max"


class RegenLimit(StrEnum):
    """Which bound sets the regenerative torque at one speed."""

    MAP = "map"
    BATTERY = "battery"
    FADE = "fade"
    NONE = "none"


def base_speed_rpm(cfg: SpeedTorqueMapConfig) -> float:
    """End of the constant-torque region (rpm): last table speed at (nearly) peak torque."""
    peak = max(p.motoring_torque_nm for p in cfg.points)
    return max(p.speed_rpm for p in cfg.points
               if p.motoring_torque_nm >= CONSTANT_TORQUE_SHARE * peak)


def region_at(cfg: SpeedTorqueMapConfig, speed_rpm: float) -> MapRegion:
    """Region at one speed (rpm, either sign): regen fade first, then constant torque."""
    n = abs(speed_rpm)
    if n > cfg.max_speed_rpm:
        return MapRegion.ABOVE_MAX
    if n < cfg.regen_fade_start_rpm:
        return MapRegion.FADE
    if n <= base_speed_rpm(cfg):
        return MapRegion.CONSTANT_TORQUE
    return MapRegion.CONSTANT_POWER


def regen_limit_at(cfg: SpeedTorqueMapConfig, speed_rpm: float) -> RegenLimit:
    """Which bound sets the regenerative torque at one speed (rpm, either sign)."""
    curves = SpeedTorqueMap(cfg)
    table = curves.regen_curve_nm(speed_rpm)
    if table <= 0.0:
        return RegenLimit.NONE
    if abs(speed_rpm) < cfg.regen_fade_start_rpm:
        return RegenLimit.FADE
    if curves.regen_limit_nm(speed_rpm) < table:
        return RegenLimit.BATTERY
    return RegenLimit.MAP
