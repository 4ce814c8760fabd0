"""Vectorised speed-torque map (numpy) for the plots (``asr-gateway map --out``).

Same curves as :mod:`gateway.core.speed_torque_map`, evaluated over arrays of speed.
Signs here are physical for the four-quadrant picture: positive speed is forward
rotation with forward selected, negative speed is reverse rotation with reverse
selected; ``motoring_nm`` carries the sign of the rotation, ``regen_nm`` the opposite.

numpy comes with the ``sim`` extra, so nothing on the service's path imports this
module; the map's regions and the table's numbers are in :mod:`gateway.core.map_regions`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gateway.config import SpeedTorqueMapConfig

RPM_TO_RAD_PER_S: float = 2.0 * np.pi / 60.0
W_PER_KW: float = 1000.0

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class EnvelopeArrays:
    """The envelopes over a speed array (rpm), physical signs, Nm and kW."""

    speed_rpm: FloatArray
    motoring_nm: FloatArray  # sign of the rotation
    regen_nm: FloatArray  # opposite sign, after battery limit and fade
    regen_map_nm: FloatArray  # opposite sign, table only (before battery and fade)
    motoring_power_kw: FloatArray  # magnitude
    regen_power_kw: FloatArray  # magnitude, after limits


def envelope_arrays(cfg: SpeedTorqueMapConfig, speed_rpm: npt.ArrayLike) -> EnvelopeArrays:
    """Evaluate both envelopes at every speed (rpm, either sign)."""
    n = np.asarray(speed_rpm, dtype=np.float64)
    mag = np.abs(n)
    speeds = np.array([p.speed_rpm for p in cfg.points])
    motoring = np.interp(mag, speeds, np.array([p.motoring_torque_nm for p in cfg.points]))
    regen_map = np.interp(mag, speeds, np.array([p.regen_torque_nm for p in cfg.points]))
    above = mag > cfg.max_speed_rpm
    motoring = np.where(above, 0.0, motoring)
    regen_map = np.where(above, 0.0, regen_map)
    omega = mag * RPM_TO_RAD_PER_S
    with np.errstate(divide="ignore", over="ignore"):  # standstill: no battery limit
        battery = np.where(omega > 0.0, cfg.battery_charge_power_max_kw * W_PER_KW / omega,
                           np.inf)
    fade = _fade(cfg, mag)
    regen = np.minimum(regen_map, battery) * fade
    sign = np.where(n < 0.0, -1.0, 1.0)
    return EnvelopeArrays(
        speed_rpm=n,
        motoring_nm=sign * motoring,
        regen_nm=-sign * regen,
        regen_map_nm=-sign * regen_map,
        motoring_power_kw=motoring * omega / W_PER_KW,
        regen_power_kw=regen * omega / W_PER_KW,
    )


def _fade(cfg: SpeedTorqueMapConfig, mag: FloatArray) -> FloatArray:
    start, end = cfg.regen_fade_start_rpm, cfg.regen_fade_end_rpm
    if start <= end:
        return np.where(mag >= start, 1.0, 0.0)
    return np.clip((mag - end) / (start - end), 0.0, 1.0)
