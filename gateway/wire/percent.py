"""Percent of the reference torque <-> Nm, on the CAN signals' grid (adaptation path).

All torque percentages on the bus (ASR requests, GW_TorqueFeedback, GW_TorqueLimits)
are multiples of one bit, 0.390625 % (= 100/256), and the reference torque itself
travels in 0.5 Nm steps. The core rounds to those grids itself, so what it reports
is exactly what goes on the wire and a replay compares bit for bit.

The torque monitor has its own conversion on purpose (see :mod:`gateway.core.monitor`).
"""

from __future__ import annotations

import math

# One bit of every torque-percent signal in the DBC (scale 0.390625 = 100/256).
PCT_BIT: float = 0.390625
# GW_TorqueFeedback / GW_TorqueLimits carry -100..100 %.
PCT_REPORT_MAX: float = 100.0
# ReferenceTorque is sent in 0.5 Nm steps, 0..1000 Nm.
REFERENCE_BIT_NM: float = 0.5
REFERENCE_MAX_NM: float = 1000.0
# Smallest reference ever advertised: above the map's top speed the available torque
# is 0, and a zero reference would make every percentage undefined. 10 Nm keeps one
# bit at 0.04 Nm, finer than the torque command's 0.25 Nm.
REFERENCE_FLOOR_NM: float = 10.0


def quantise_reference_nm(torque_nm: float) -> float:
    """Round a reference torque (Nm) to the 0.5 Nm grid within [floor, 1000] Nm."""
    if not math.isfinite(torque_nm):
        return REFERENCE_FLOOR_NM
    stepped = round(torque_nm / REFERENCE_BIT_NM) * REFERENCE_BIT_NM
    if stepped < REFERENCE_FLOOR_NM:
        return REFERENCE_FLOOR_NM
    return stepped if stepped < REFERENCE_MAX_NM else REFERENCE_MAX_NM


def pct_to_nm(pct: float, reference_nm: float) -> float:
    """Torque (Nm) that ``pct`` percent of ``reference_nm`` stands for."""
    return pct * reference_nm * 0.01


def nm_to_report_pct(torque_nm: float, reference_nm: float) -> float:
    """Torque (Nm) as a reported percentage: on the 1-bit grid, clipped to +-100 %.

    Non-finite torque reports 0 % (the caller's fault bits say why the value is absent).
    """
    pct = torque_nm * 100.0 / reference_nm
    if not -math.inf < pct < math.inf:  # also NaN
        return 0.0
    stepped = round(pct / PCT_BIT) * PCT_BIT
    if stepped > PCT_REPORT_MAX:
        return PCT_REPORT_MAX
    if stepped < -PCT_REPORT_MAX:
        return -PCT_REPORT_MAX
    return stepped
