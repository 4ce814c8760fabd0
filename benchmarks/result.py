"""One benchmark figure, as ``python -m benchmarks`` prints it and writes it to JSON."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class BenchResult:
    """A measured figure with its target and, optionally, a baseline from the same run.

    ``better`` says which direction is good: "lower" for a time, "higher" for a rate.
    ``target`` is the limit the figure must meet (None: reported only). ``baseline`` is
    something measured in the same run for comparison, ``baseline_name`` says what.
    ``environment`` says where a module that chooses measured the figure: "native" (this
    kernel) or "uml" (a User-Mode Linux guest: an upper bound); None when it does not say.
    """

    name: str
    value: float
    unit: str
    target: float | None
    better: Literal["lower", "higher"]
    baseline: float | None = None
    baseline_name: str | None = None
    environment: str | None = None

    def __post_init__(self) -> None:
        if self.better not in ("lower", "higher"):
            msg = f"{self.name}: better must be 'lower' or 'higher', got {self.better!r}"
            raise ValueError(msg)
        if not math.isfinite(self.value):
            msg = f"{self.name}: value {self.value!r} is not a finite number"
            raise ValueError(msg)
        if (self.baseline is None) != (self.baseline_name is None):
            msg = f"{self.name}: baseline and baseline_name go together"
            raise ValueError(msg)

    def meets_target(self) -> bool:
        """True when there is no target or the value is on the good side of it (inclusive)."""
        if self.target is None:
            return True
        if self.better == "lower":
            return self.value <= self.target
        return self.value >= self.target

    def ratio(self) -> float | None:
        """Value divided by the baseline (None without a usable baseline)."""
        if self.baseline is None or self.baseline == 0:
            return None
        return self.value / self.baseline

    def to_json(self) -> dict[str, object]:
        """The JSON object of ``build/bench.json``; baseline and environment only when present."""
        out: dict[str, object] = {
            "name": self.name,
            "value": self.value,
            "unit": self.unit,
            "target": self.target,
            "better": self.better,
        }
        if self.baseline is not None:
            out["baseline"] = self.baseline
            out["baseline_name"] = self.baseline_name
        if self.environment is not None:
            out["environment"] = self.environment
        return out
