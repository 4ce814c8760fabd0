"""The simulation trace: one row per 10 ms, the columns of ``trace.csv``.

:data:`COLUMNS` is the one list of columns, with unit and meaning. The simulation page's column
reference is generated from it, and the recorder refuses a row that misses a column
or adds an unknown one.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gateway.sim.models.double_track import VehicleState

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Column:
    """One trace column: CSV header name, unit ("-" for a ratio or flag) and meaning."""

    name: str
    unit: str
    meaning: str


_W = ("fl", "fr", "rl", "rr")
_WN = {"fl": "front left", "fr": "front right", "rl": "rear left", "rr": "rear right"}

COLUMNS: tuple[Column, ...] = (
    Column("t_s", "s", "simulation time"),
    Column("x_m", "m", "position of the centre of gravity, earth-fixed x (initial heading)"),
    Column("y_m", "m", "position of the centre of gravity, earth-fixed y (to the left)"),
    Column("psi_rad", "rad", "yaw angle (heading), counter-clockwise positive"),
    Column("vx_mps", "m/s", "longitudinal velocity, vehicle frame"),
    Column("vy_mps", "m/s", "lateral velocity, vehicle frame (to the left)"),
    Column("yaw_rate_radps", "rad/s", "yaw rate r, counter-clockwise positive"),
    Column("ax_mps2", "m/s^2", "longitudinal acceleration, vehicle frame"),
    Column("ay_mps2", "m/s^2", "lateral acceleration, vehicle frame (to the left)"),
    Column("beta_rad", "rad", "vehicle side slip angle atan(vy/vx)"),
    Column("steer_wheel_deg", "deg", "steering wheel angle, positive to the left"),
    Column("delta_rad", "rad", "front road-wheel steer angle (steering wheel / ratio)"),
    *(Column(f"wheel_speed_{w}_kph", "km/h", f"wheel speed {_WN[w]} (omega * R_w)") for w in _W),
    *(Column(f"slip_{w}", "-", f"longitudinal slip ratio {_WN[w]}, eq. (9)") for w in _W),
    *(Column(f"brake_torque_{w}_nm", "Nm",
             f"friction brake torque {_WN[w]} (caliper pressure * gain)") for w in _W),
    *(Column(f"esp_brake_request_{w}_bar", "bar",
             f"ESP brake pressure request {_WN[w]} (traction/yaw control)") for w in _W),
    Column("pedal_pct", "%", "accelerator pedal position"),
    Column("brake_pedal_bar", "bar", "driver's master cylinder pressure"),
    Column("driver_demand_nm", "Nm", "driver torque demand of the VCU (motor shaft)"),
    Column("torque_command_nm", "Nm", "gateway's motor torque command (GW_InverterCommand)"),
    Column("inverter_request_nm", "Nm",
           "torque the inverter ECU asks of its current controller (command after its own "
           "limits, enable, timeout ramp and derating)"),
    Column("inverter_enabled", "-", "1 = the latest command enables the power stage in "
           "torque mode"),
    Column("motor_torque_nm", "Nm", "actual motor torque (air-gap torque of the motor model)"),
    Column("motor_speed_rpm", "rpm", "motor shaft speed"),
    Column("iq_command_a", "A", "q-axis current command of the gateway"),
    Column("iq_actual_a", "A", "q-axis current of the motor model"),
    Column("TorqueReductionFast_pct", "%",
           "ESP fast-path torque target, % of the advertised reference (100 = no limit)"),
    Column("TorqueReductSlow_pct", "%",
           "ESP slow-path torque target, % of the advertised reference (100 = no limit)"),
    Column("asr_request", "-", "ESP ASR_Request bit (1 = torque intervention requested)"),
    Column("msr_request", "-", "ESP MSR_Request bit"),
    Column("msr_torque_pct", "%", "ESP MSR_Torque, the floor, % of the advertised "
           "reference (negative: a regeneration limit)"),
    Column("asr_ack", "-", "gateway's ASR_Ack as the ESP last received it"),
    Column("reference_torque_nm", "Nm", "reference torque advertised in GW_TorqueLimits"),
    Column("intervention_state", "-",
           "gateway InterventionState (0 none, 1 reduction, 2 increase, 3 limited, 4 fault)"),
    Column("gateway_state", "-", "gateway state (0 init, 1 normal, 2 degraded, 3 fault)"),
    Column("gateway_faults", "-",
           "fault bits of GW_Diagnostics as one integer, bit 0 = Fault_EspRequestLost up to "
           "bit 9 = Fault_VoltageLimited, in the DBC's order"),
    Column("gateway_cycle_overruns", "-",
           "the gateway's count of cyclic sends that missed their deadline (GW_Diagnostics)"),
    Column("esp_brake_intervention", "-", "1 = ESP brake intervention (traction/yaw)"),
    Column("esp_degraded", "-", "1 = ESP without engine intervention (degraded)"),
    Column("r_nom_radps", "rad/s", "nominal yaw rate of eq. (21) for delta and vx, limited by "
           "(22) with the road's friction"),
    Column("beta_nom_rad", "rad", "nominal side slip of eq. (23) for delta and vx, limited by "
           "(24) with the road's friction"),
    Column("yaw_rate_single_track_radps", "rad/s",
           "yaw rate of the linear single-track model (1) driven with the same delta and vx"),
    Column("ay_single_track_mps2", "m/s^2", "lateral acceleration of the single-track model"),
    *(Column(f"fx_{w}_n", "N", f"longitudinal tyre force {_WN[w]}, wheel frame (+ forward)")
      for w in _W),
    *(Column(f"fy_{w}_n", "N", f"lateral tyre force {_WN[w]}, wheel frame (+ left)")
      for w in _W),
    *(Column(f"fz_{w}_n", "N", f"vertical tyre load {_WN[w]} (static, pitch and roll "
             "load transfer)") for w in _W),
    *(Column(f"slip_angle_{w}_rad", "rad", f"slip angle {_WN[w]}, eqs. (5)-(8), from the "
             "contact-point velocity") for w in _W),
    *(Column(f"tyre_slip_ratio_{w}", "-", f"slip ratio {_WN[w]} the tyre model evaluated "
             "(relaxation-length state with the low-speed damping)") for w in _W),
    *(Column(f"tyre_slip_angle_{w}_rad", "rad", f"slip angle {_WN[w]} the tyre model "
             "evaluated (relaxation-length state with the low-speed damping)") for w in _W),
    *(Column(f"wheel_lift_{w}", "-", f"1 = wheel {_WN[w]} lifted: its load reached 0")
      for w in _W),
    Column("roll_rad", "rad", "body roll angle, positive right side down (ISO 8855)"),
    Column("ysc_active", "-", "1 = the yaw stability controller intervenes (in the ESP or "
           "the gateway's generic mode; 0 without one)"),
    Column("ysc_yaw_moment_nm", "Nm", "corrective yaw moment M = K e of eq. (25), "
           "counter-clockwise positive"),
    Column("ysc_side_slip_estimate_rad", "rad", "the controller's Kalman estimate of the side "
           "slip beta"),
    Column("ysc_case", "-", "the row of the paper's Table 2 that chose the braked wheel "
           "(0: none)"),
)

YSC_COLUMN_NAMES: tuple[str, ...] = ("ysc_active", "ysc_yaw_moment_nm",
                                     "ysc_side_slip_estimate_rad", "ysc_case")
"""The yaw stability controller's columns."""

TYRE_COLUMN_NAMES: tuple[str, ...] = (
    *(f"{q}_{w}{unit}" for q, unit in (("fx", "_n"), ("fy", "_n"), ("fz", "_n"),
                                       ("slip_angle", "_rad"), ("tyre_slip_ratio", ""),
                                       ("tyre_slip_angle", "_rad"), ("wheel_lift", ""))
      for w in _W),
    "roll_rad",
)
"""The columns :func:`tyre_columns` fills."""

COLUMN_NAMES: tuple[str, ...] = tuple(c.name for c in COLUMNS)
_INDEX = {name: i for i, name in enumerate(COLUMN_NAMES)}

Quad = tuple[float, float, float, float]


def tyre_columns(state: VehicleState, tyre_slips: tuple[Quad, Quad]) -> dict[str, float]:
    """Return the per-wheel tyre columns of a trace row: forces, loads, slips, lift; the roll.

    ``state`` is the vehicle's snapshot, ``tyre_slips`` the model's
    :attr:`~gateway.sim.models.double_track.VehicleModel.tyre_slips` of the same step.
    """
    ratios, angles = tyre_slips
    row: dict[str, float] = {"roll_rad": state.roll_rad}
    for i, w in enumerate(_W):
        row[f"fx_{w}_n"] = state.fx_n[i]
        row[f"fy_{w}_n"] = state.fy_n[i]
        row[f"fz_{w}_n"] = state.fz_n[i]
        row[f"slip_angle_{w}_rad"] = state.slip_angle_rad[i]
        row[f"tyre_slip_ratio_{w}"] = ratios[i]
        row[f"tyre_slip_angle_{w}_rad"] = angles[i]
        row[f"wheel_lift_{w}"] = 1.0 if state.wheel_lift[i] else 0.0
    return row


class TraceError(ValueError):
    """A row that does not match :data:`COLUMNS`."""


class TraceRecorder:
    """Collects rows in memory; writes ``trace.csv`` and hands out numpy columns."""

    def __init__(self) -> None:
        self._rows: list[list[float]] = []

    def __len__(self) -> int:
        return len(self._rows)

    def append(self, row: Mapping[str, float]) -> None:
        """Add one row; it must have exactly the columns of :data:`COLUMNS`."""
        if len(row) != len(COLUMN_NAMES):
            missing = sorted(set(COLUMN_NAMES) - set(row))
            extra = sorted(set(row) - set(COLUMN_NAMES))
            msg = f"trace row: missing columns {missing}, unknown columns {extra}"
            raise TraceError(msg)
        values = [0.0] * len(COLUMN_NAMES)
        for name, value in row.items():
            index = _INDEX.get(name)
            if index is None:
                msg = f"trace row: unknown column {name!r}"
                raise TraceError(msg)
            values[index] = float(value)
        self._rows.append(values)

    def arrays(self) -> dict[str, FloatArray]:
        """Every column as a float array (empty arrays for an empty trace)."""
        data = np.asarray(self._rows, dtype=np.float64).reshape(-1, len(COLUMN_NAMES))
        return {name: data[:, i].copy() for i, name in enumerate(COLUMN_NAMES)}

    def write_csv(self, path: Path) -> None:
        """Write ``path`` (header of column names, then one line per row)."""
        with path.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(COLUMN_NAMES)
            for values in self._rows:
                writer.writerow([_fmt(v) for v in values])


def _fmt(value: float) -> str:
    if not math.isfinite(value):
        return repr(value)
    if value == int(value) and abs(value) < 1e15:
        return str(int(value))
    return f"{value:.7g}"


def read_csv(path: Path) -> dict[str, FloatArray]:
    """Read a ``trace.csv`` back into columns (for plots of an earlier run and tests)."""
    with path.open(encoding="utf-8", newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        rows = [[float(v) for v in line] for line in reader]
    data = np.asarray(rows, dtype=np.float64).reshape(-1, len(header))
    return {name: data[:, i].copy() for i, name in enumerate(header)}


def column_reference_markdown() -> str:
    """Render the docs table of the trace columns: name, unit, meaning."""
    lines = ["| column | unit | meaning |", "|---|---|---|"]
    lines.extend(f"| `{c.name}` | {c.unit} | {c.meaning} |" for c in COLUMNS)
    return "\n".join(lines)
