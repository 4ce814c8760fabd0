"""What a validation writes: ``validate.csv``, ``validate.json`` and the summary text.

:data:`COLUMNS` is the one list of ``validate.csv``'s columns, with unit and meaning:
one row per recorded ``ESP_Dynamics`` frame in the window. ``validate.json`` holds the
metrics, the thresholds, the verdict with each failure in words, the window and the frame
counts. The figure is :mod:`gateway.sim.validation.plot`.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Final

from gateway.sim.trace import Column
from gateway.sim.validation.compare import SignalMetrics, Validation

COLUMNS: Final[tuple[Column, ...]] = (
    Column("t_s", "s", "time of the recorded ESP_Dynamics frame, since the log's first frame"),
    Column("steer_wheel_deg", "deg", "recorded steering-wheel angle (model input), + left"),
    Column("motor_torque_nm", "Nm", "recorded actual motor torque (model input)"),
    Column("speed_recorded_kph", "km/h", "recorded mean rear-wheel speed"),
    Column("speed_simulated_kph", "km/h", "the model's mean rear-wheel speed"),
    Column("yaw_rate_recorded_dps", "deg/s", "recorded yaw rate, + counter-clockwise"),
    Column("yaw_rate_simulated_dps", "deg/s", "the model's yaw rate"),
    Column("lat_accel_recorded_mps2", "m/s^2", "recorded lateral acceleration, + left"),
    Column("lat_accel_simulated_mps2", "m/s^2", "the model's lateral acceleration"),
)


def column_reference_markdown() -> str:
    """Render the docs table of the ``validate.csv`` columns: name, unit, meaning."""
    lines = ["| column | unit | meaning |", "|---|---|---|"]
    lines.extend(f"| `{c.name}` | {c.unit} | {c.meaning} |" for c in COLUMNS)
    return "\n".join(lines)


def write_csv(path: Path, v: Validation) -> Path:
    """Write ``validate.csv`` (see :data:`COLUMNS`) to ``path``; return it."""
    series = (v.t_s, v.steer_wheel_deg, v.motor_torque_nm, v.speed_recorded_kph,
              v.speed_simulated_kph, v.yaw_recorded_dps, v.yaw_simulated_dps,
              v.lat_recorded_mps2, v.lat_simulated_mps2)
    with path.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow([c.name for c in COLUMNS])
        for row in zip(*series, strict=True):
            writer.writerow([f"{float(x):.6g}" for x in row])
    return path


def _signal(m: SignalMetrics) -> dict[str, object]:
    return {
        "unit": m.unit,
        "rms_error": m.rms_error,
        "rms_error_pct_of_recorded_rms": m.rms_error_pct,
        "peak_error": m.peak_error,
        "peak_error_pct_of_recorded_peak": m.peak_error_pct,
        "peak_error_at_s": m.peak_error_at_s,
        "recorded_peak": m.recorded_peak,
        "recorded_rms": m.recorded_rms,
        "phase_lag_ms": m.lag_ms,
    }


def metrics_dict(v: Validation, run: Mapping[str, object] | None = None) -> dict[str, object]:
    """Return the content of ``validate.json``; ``run`` adds the caller's (files, options)."""
    stats = v.drive.stats
    th = v.thresholds
    return {
        "log": v.drive.source,
        **(dict(run) if run else {}),
        "log_start_s": v.drive.log_start_s,
        "window_s": [v.start_s, v.end_s],
        "mu": v.mu,
        "initial_speed_kph": v.initial_speed_kph,
        "yaw_rate": _signal(v.yaw_rate),
        "lat_accel": _signal(v.lat_accel),
        "speed_error_max_kph": v.speed_error_max_kph,
        "thresholds": {
            "max_rms_pct": th.max_rms_pct,
            "max_peak_pct": th.max_peak_pct,
            "max_lag_ms": th.max_lag_ms,
            "max_speed_error_kph": th.max_speed_error_kph,
        },
        "passed": v.passed,
        "failures": list(v.failures),
        "frames": {
            "read": stats.frames_read,
            "used": dict(sorted(stats.used.items())),
            "rejected": {f"{name} {kind}": n for (name, kind), n in sorted(stats.rejected.items())},
            "other": stats.other_frames,
            "other_channel": stats.other_channel,
            "backwards": stats.backwards,
        },
    }


def write_json(path: Path, v: Validation, run: Mapping[str, object] | None = None) -> Path:
    """Write ``validate.json`` (:func:`metrics_dict`) to ``path``; return it."""
    path.write_text(json.dumps(metrics_dict(v, run), indent=2) + "\n", encoding="utf-8")
    return path


def summary_text(v: Validation) -> str:
    """Return a few lines for the terminal: window, metrics, verdict and each failure."""
    lines = [(f"{v.drive.source}: model against the recorded drive, {v.start_s:.2f} .. "
              f"{v.end_s:.2f} s, from {v.initial_speed_kph:.1f} km/h, mu {v.mu:g}")]
    lines.extend(
        f"  {m.name:<21} RMS error {m.rms_error:8.4f} {m.unit:<6} "
        f"({m.rms_error_pct:5.2f} % of the recorded RMS)  peak error {m.peak_error:8.4f} "
        f"({m.peak_error_pct:5.2f} % of the peak {m.recorded_peak:.3g})  "
        f"lag {m.lag_ms:+6.1f} ms"
        for m in (v.yaw_rate, v.lat_accel))
    lines.append(f"  speed                 largest error {v.speed_error_max_kph:.2f} km/h")
    rejected = sum(v.drive.stats.rejected.values())
    if rejected:
        lines.append(f"  {rejected} rejected frames left out (see validate.json)")
    lines.append(f"  verdict: {'PASS' if v.passed else 'FAIL'}")
    lines.extend(f"    {failure}" for failure in v.failures)
    return "\n".join(lines)
