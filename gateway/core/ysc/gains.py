"""The speed-scheduled gain table of M = K e (25): calibration data, as on a production ESP.

``asr-gateway ysc-gains`` designs the gains offline (an LQR on the single-track model,
with scipy: :mod:`gateway.core.ysc.lqr_design`) and writes them as JSON together with a
SHA-256 hash of the parameters they came from (:func:`design_hash`). The gateway reads the table
at start-up and refuses one whose hash differs from the hash of its own ``[ysc.vehicle]``
and ``[ysc.design]``: gains designed for another vehicle are never used. Reading and
using a table needs no scipy.

The file (``format`` ``asr-gateway-ysc-gains/1``)::

    {"format": ..., "params_hash": "<64 hex>", "params": {"vehicle": {...}, "design": {...}},
     "speeds_mps": [...], "k_side_slip_nm_per_rad": [...],
     "k_yaw_rate_nm_s_per_rad": [...]}

``M = k_side_slip * (beta_nom - beta) + k_yaw_rate * (r_nom - r)`` (Nm, counter-clockwise
positive, ISO 8855); between two speeds the gains are interpolated linearly, outside the
table its first or last row holds.
"""

from __future__ import annotations

import hashlib
import json
import math
from bisect import bisect_right
from dataclasses import dataclass
from typing import Any

from gateway.config.ysc_models import YscConfig

GAIN_TABLE_FORMAT = "asr-gateway-ysc-gains/1"
_HASH_HEX_CHARS = 64


class GainTableError(ValueError):
    """A gain table that cannot be used; the message names the source and the field."""


def design_params(ysc: YscConfig) -> dict[str, Any]:
    """Return the design inputs the table depends on: ``[ysc.vehicle]``, ``[ysc.design]``."""
    return {"vehicle": ysc.vehicle.model_dump(mode="json"),
            "design": ysc.design.model_dump(mode="json")}


def design_hash(ysc: YscConfig) -> str:
    """SHA-256 (hex) of the canonical JSON of :func:`design_params`."""
    text = json.dumps(design_params(ysc), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True, slots=True)
class GainTable:
    """Gains of (25) per speed: ascending speeds (m/s), Nm/rad and Nm s/rad."""

    params_hash: str
    speeds_mps: tuple[float, ...]
    k_side_slip_nm_per_rad: tuple[float, ...]
    k_yaw_rate_nm_s_per_rad: tuple[float, ...]
    params: dict[str, Any] | None = None  # the design inputs, for whoever reads the file

    def __post_init__(self) -> None:
        n = len(self.speeds_mps)
        if n == 0:
            msg = "speeds_mps: the table has no rows"
            raise GainTableError(msg)
        for name in ("k_side_slip_nm_per_rad", "k_yaw_rate_nm_s_per_rad"):
            column: tuple[float, ...] = getattr(self, name)
            if len(column) != n:
                msg = f"{name}: {len(column)} values for {n} speeds"
                raise GainTableError(msg)
        for name in ("speeds_mps", "k_side_slip_nm_per_rad", "k_yaw_rate_nm_s_per_rad"):
            for i, value in enumerate(getattr(self, name)):
                if not math.isfinite(value):
                    msg = f"{name}[{i}] = {value!r}: not a finite number"
                    raise GainTableError(msg)
        for i in range(1, n):
            if self.speeds_mps[i] <= self.speeds_mps[i - 1]:
                msg = (f"speeds_mps[{i}] = {self.speeds_mps[i]!r}: speeds must rise "
                       f"(the row before is {self.speeds_mps[i - 1]!r})")
                raise GainTableError(msg)

    def gains_at(self, speed_mps: float) -> tuple[float, float]:
        """(k_side_slip Nm/rad, k_yaw_rate Nm s/rad) at ``speed_mps``, interpolated."""
        speeds = self.speeds_mps
        if speed_mps <= speeds[0]:
            return self.k_side_slip_nm_per_rad[0], self.k_yaw_rate_nm_s_per_rad[0]
        if speed_mps >= speeds[-1]:
            return self.k_side_slip_nm_per_rad[-1], self.k_yaw_rate_nm_s_per_rad[-1]
        i = bisect_right(speeds, speed_mps)
        f = (speed_mps - speeds[i - 1]) / (speeds[i] - speeds[i - 1])
        kb, kr = self.k_side_slip_nm_per_rad, self.k_yaw_rate_nm_s_per_rad
        return kb[i - 1] + f * (kb[i] - kb[i - 1]), kr[i - 1] + f * (kr[i] - kr[i - 1])

    def check_matches(self, ysc: YscConfig, source: str) -> None:
        """Raise :class:`GainTableError` unless the table was designed for ``ysc``."""
        expected = design_hash(ysc)
        if self.params_hash != expected:
            msg = (f"{source}: params_hash {self.params_hash[:12]}... does not match the "
                   f"configuration's [ysc.vehicle] and [ysc.design] ({expected[:12]}...); "
                   "the table was designed for other parameters. Write a new one with "
                   "`asr-gateway ysc-gains --config FILE`")
            raise GainTableError(msg)

    def to_json(self) -> str:
        """Return the table as its JSON file text."""
        return json.dumps({
            "format": GAIN_TABLE_FORMAT,
            "params_hash": self.params_hash,
            "params": self.params,
            "speeds_mps": list(self.speeds_mps),
            "k_side_slip_nm_per_rad": list(self.k_side_slip_nm_per_rad),
            "k_yaw_rate_nm_s_per_rad": list(self.k_yaw_rate_nm_s_per_rad),
        }, indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str) -> GainTable:
        """Parse a table file's text; ``source`` (the file name) goes into every error."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            msg = f"{source}: not JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
            raise GainTableError(msg) from None
        if not isinstance(data, dict):
            msg = f"{source}: the table must be a JSON object"
            raise GainTableError(msg)
        if data.get("format") != GAIN_TABLE_FORMAT:
            msg = (f"{source}: format = {data.get('format')!r}, expected "
                   f"{GAIN_TABLE_FORMAT!r} (a file written by `asr-gateway ysc-gains`)")
            raise GainTableError(msg)
        params_hash = data.get("params_hash")
        if (not isinstance(params_hash, str) or len(params_hash) != _HASH_HEX_CHARS
                or any(c not in "0123456789abcdef" for c in params_hash)):
            msg = f"{source}: params_hash = {params_hash!r}: not a SHA-256 hex digest"
            raise GainTableError(msg)
        columns = []
        for name in ("speeds_mps", "k_side_slip_nm_per_rad", "k_yaw_rate_nm_s_per_rad"):
            values = data.get(name)
            if not isinstance(values, list) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in values):
                msg = f"{source}: {name} must be a list of numbers, got {values!r:.60}"
                raise GainTableError(msg)
            columns.append(tuple(float(v) for v in values))
        params = data.get("params")
        try:
            return cls(params_hash, columns[0], columns[1], columns[2],
                       params if isinstance(params, dict) else None)
        except GainTableError as exc:
            msg = f"{source}: {exc}"
            raise GainTableError(msg) from None
