"""What a replay writes: ``replay.csv`` (one row per cycle), ``events.jsonl``, a summary.

:data:`COLUMNS` is the one list of ``replay.csv``'s columns, with unit and meaning; an
empty cell is a value the gateway had not received yet (no valid frame of that
partner so far). ``events.jsonl`` holds one JSON object per line:

* ``{"event": "intervention", "name": "asr"|"msr"|"ysc", "start_s", "end_s", "duration_s",
  "peak_nm"}``: an intervention, written when it ends; ``peak_nm`` is its peak torque
  reduction (ASR), increase (MSR) or, for the generic yaw controller (``ysc``), its
  peak corrective yaw moment |M|, all in Nm. One still running at the end of the log is
  written with ``"end_s": null`` and the duration up to the last cycle.
* ``{"event": KIND, "time_s", "name", "detail"}`` for every other event of the core:
  ``fault_raised``/``fault_cleared`` (name: the fault-table row), ``monitor_trip``,
  ``monitor_power_stage_off``, state changes, clock and shutdown events.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Final, Self

import can

from gateway.core.events import CoreEvent, EventKind
from gateway.core.gateway_core import CoreOutput
from gateway.core.ysc.generic import YscStep
from gateway.replay.run import Inputs, ReplayStats
from gateway.wire.codec import Codec


@dataclass(frozen=True, slots=True)
class Column:
    """One ``replay.csv`` column: header name, unit ("-" for a flag or state) and meaning."""

    name: str
    unit: str
    meaning: str


COLUMNS: Final[tuple[Column, ...]] = (
    Column("t_s", "s", "log time of the cycle (the gateway's 10 ms grid from the first frame)"),
    Column("cycle", "-", "cycle index on that grid"),
    Column("asr_request", "-", "ESP ASR_Request bit of the latest valid ASR frame"),
    Column("msr_request", "-", "ESP MSR_Request bit"),
    Column("torque_reduction_fast_pct", "%",
           "ESP fast-path torque target, % of the advertised reference"),
    Column("torque_reduct_slow_pct", "%", "ESP slow-path torque target, % of the reference"),
    Column("msr_torque_pct", "%", "ESP MSR floor, % of the reference"),
    Column("driver_demand_nm", "Nm", "VCU driver torque demand at the motor shaft"),
    Column("accelerator_pedal_pct", "%", "VCU accelerator pedal position"),
    Column("inverter_state", "-", "INV_Status state (0 off, 1 ready, 2 running, 3 fault)"),
    Column("motor_speed_rpm", "rpm", "INV_Status motor speed"),
    Column("actual_torque_nm", "Nm", "INV_Status actual motor torque"),
    Column("inverter_mode", "-", "GW_InverterCommand mode (0 standby, 1 torque)"),
    Column("inverter_enable", "-", "GW_InverterCommand enable bit"),
    Column("torque_command_nm", "Nm", "GW_InverterCommand torque command"),
    Column("iq_command_a", "A", "GW_InverterCommand q-axis current command"),
    Column("id_command_a", "A", "GW_InverterCommand d-axis (field-weakening) current"),
    Column("motoring_torque_limit_nm", "Nm", "GW_InverterCommand motoring torque limit"),
    Column("regen_torque_limit_nm", "Nm", "GW_InverterCommand regeneration torque limit"),
    Column("asr_ack", "-", "GW_TorqueFeedback ASR_Ack"),
    Column("msr_ack", "-", "GW_TorqueFeedback MSR_Ack"),
    Column("intervention_state", "-",
           "GW_TorqueFeedback InterventionState (0 none, 1 reduction, 2 increase, 3 limited, "
           "4 fault)"),
    Column("feedback_actual_torque_pct", "%",
           "GW_TorqueFeedback actual torque, % of the reference (empty: SNA)"),
    Column("feedback_driver_demand_pct", "%",
           "GW_TorqueFeedback driver demand, % of the reference (empty: SNA)"),
    Column("max_torque_avail_pct", "%", "GW_TorqueLimits maximum available torque"),
    Column("min_torque_avail_pct", "%", "GW_TorqueLimits minimum available torque"),
    Column("reference_torque_nm", "Nm", "GW_TorqueLimits reference torque"),
    Column("gateway_state", "-", "gateway state (0 init, 1 normal, 2 degraded, 3 fault)"),
    Column("gateway_faults", "-",
           "fault bits of GW_Diagnostics as one integer, bit 0 = Fault_EspRequestLost, in "
           "the DBC's order"),
    # The generic yaw controller (ysc.mode = "generic"); empty in the default mode.
    Column("ysc_inputs_valid", "-",
           "generic YSC: 1 = every ESP sensor stream valid (else the controller is reset)"),
    Column("ysc_active", "-", "generic YSC: 1 = it intervenes"),
    Column("ysc_yaw_moment_nm", "Nm",
           "generic YSC: corrective yaw moment M of eq. (25), counter-clockwise positive"),
    Column("ysc_side_slip_estimate_rad", "rad", "generic YSC: Kalman estimate of the side slip"),
    Column("ysc_torque_ceiling_nm", "Nm",
           "generic YSC: motor torque ceiling handed to the core (empty: none)"),
    *(Column(f"brake_request_{w.lower()}_nm", "Nm",
             f"generic YSC: GW_BrakeRequest BrakeTorque_{w} (0 while inactive)")
      for w in ("FL", "FR", "RL", "RR")),
)
COLUMN_NAMES: Final[tuple[str, ...]] = tuple(c.name for c in COLUMNS)


def column_reference_markdown() -> str:
    """Render the docs table of the ``replay.csv`` columns: name, unit, meaning."""
    lines = ["| column | unit | meaning |", "|---|---|---|"]
    lines.extend(f"| `{c.name}` | {c.unit} | {c.meaning} |" for c in COLUMNS)
    return "\n".join(lines)

Cell = float | int | None


def cycle_row(now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> tuple[Cell, ...]:
    """Return the ``replay.csv`` row of one cycle, in the order of :data:`COLUMNS`."""
    asr, vcu, inv = inputs.asr, inputs.vcu, inputs.inverter
    cmd, fb, lim = out.inverter_command, out.torque_feedback, out.torque_limits
    # One test per partner, not one per cell: this runs for every cycle of the log.
    return (
        now_s, index,
        *(_NO_ASR if asr is None else (
            int(asr.asr_request), int(asr.msr_request), asr.torque_reduction_fast_pct,
            asr.torque_reduct_slow_pct, asr.msr_torque_pct)),
        *(_NO_VCU if vcu is None else (vcu.driver_torque_demand_nm, vcu.accelerator_pedal_pct)),
        *(_NO_INVERTER if inv is None else (
            int(inv.state), inv.motor_speed_rpm, inv.actual_torque_nm)),
        int(cmd.mode), int(cmd.enable), cmd.torque_command_nm, cmd.iq_command_a,
        cmd.id_command_a, cmd.motoring_torque_limit_nm, cmd.regen_torque_limit_nm,
        int(fb.asr_ack), int(fb.msr_ack), int(fb.intervention_state),
        fb.actual_torque_pct, fb.driver_demand_pct,
        lim.max_torque_avail_pct, lim.min_torque_avail_pct, lim.reference_torque_nm,
        int(out.gateway_state), out.faults.as_bits(),
        *_ysc_cells(inputs.ysc),
    )


# The cells of a partner no valid frame has come from yet: empty.
_NO_ASR: Final[tuple[Cell, ...]] = (None,) * 5
_NO_VCU: Final[tuple[Cell, ...]] = (None,) * 2
_NO_INVERTER: Final[tuple[Cell, ...]] = (None,) * 3
_NO_YSC: Final[tuple[Cell, ...]] = (None,) * 9


def _ysc_cells(step: YscStep | None) -> tuple[Cell, ...]:
    """Return the generic YSC's columns of one cycle; empty cells without the controller."""
    if step is None:
        return _NO_YSC
    out, req = step.output, step.brake_request
    return (
        int(step.inputs_valid),
        None if out is None else int(out.active),
        None if out is None else out.yaw_moment_nm,
        None if out is None else out.beta_est_rad,
        step.torque_ceiling_nm,
        req.fl_nm, req.fr_nm, req.rl_nm, req.rr_nm,
    )


@dataclass(frozen=True, slots=True)
class Intervention:
    """One intervention: ``name`` asr or msr, times in log s, ``peak_nm`` (see module)."""

    name: str
    start_s: float
    end_s: float | None  # None: still running when the log ended
    duration_s: float
    peak_nm: float


@dataclass
class Findings:
    """What the summary reports besides the counts of :class:`ReplayStats`."""

    interventions: list[Intervention] = field(default_factory=list)
    faults_raised: Counter[str] = field(default_factory=Counter)
    monitor_trips: Counter[str] = field(default_factory=Counter)


class ReplayWriter:
    """A :class:`~gateway.replay.run.ReplaySink` writing ``replay.csv`` and ``events.jsonl``.

    Rows and events go to the files as they come, so memory stays flat on a long log.
    Use as a context manager; leaving it writes still-running interventions and closes
    the files.
    """

    def __init__(self, out_dir: Path) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        self.csv_path = out_dir / "replay.csv"
        self.events_path = out_dir / "events.jsonl"
        self._csv_file: IO[str] = self.csv_path.open("w", newline="", encoding="utf-8")
        self._events: IO[str] = self.events_path.open("w", encoding="utf-8")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(COLUMN_NAMES)
        self.findings = Findings()
        self._open: dict[str, float] = {}  # intervention name -> start time, s
        self._last_cycle_s: float | None = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        """Write the cycle's row."""
        self._csv.writerow(cycle_row(now_s, index, inputs, out))  # csv writes None as empty
        self._last_cycle_s = now_s

    def on_event(self, event: CoreEvent) -> None:
        """Write the event (an intervention when it ends) and note it for the summary."""
        kind = event.kind
        if kind is EventKind.INTERVENTION_STARTED:
            self._open[event.name] = event.time_s
            return
        if kind is EventKind.INTERVENTION_ENDED:
            # The start event's own time: end minus duration would carry float noise.
            start_s = self._open.pop(event.name, event.time_s - event.duration_s)
            self._intervention(Intervention(event.name, start_s, event.time_s,
                                            event.duration_s, event.peak_nm))
            return
        if kind is EventKind.FAULT_RAISED:
            self.findings.faults_raised[event.name] += 1
        elif kind is EventKind.MONITOR_TRIP:
            self.findings.monitor_trips[event.name] += 1
        self._write({"event": kind.value, "time_s": event.time_s, "name": event.name,
                     "detail": event.detail})

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        """Frames the node sent are not written here (the ``--compare`` step diffs them)."""

    def close(self) -> None:
        """Write the interventions still running, then close both files."""
        if not self._csv_file.closed:
            end_s = self._last_cycle_s
            for name, start_s in sorted(self._open.items(), key=lambda kv: kv[1]):
                duration = 0.0 if end_s is None else max(0.0, end_s - start_s)
                self._intervention(Intervention(name, start_s, None, duration, float("nan")))
            self._open.clear()
        self._csv_file.close()
        self._events.close()

    def _intervention(self, iv: Intervention) -> None:
        self.findings.interventions.append(iv)
        peak = None if math.isnan(iv.peak_nm) else iv.peak_nm  # NaN: not known yet
        self._write({"event": "intervention", "name": iv.name, "start_s": iv.start_s,
                     "end_s": iv.end_s, "duration_s": iv.duration_s, "peak_nm": peak})

    def _write(self, record: dict[str, object]) -> None:
        self._events.write(json.dumps(record, allow_nan=False) + "\n")


def summary_text(log: Path, stats: ReplayStats, findings: Findings,
                 codec: Codec | None = None) -> str:
    """Return the printed summary of one replay: counts, interventions, faults, rejected frames."""
    codec = codec if codec is not None else Codec()
    db = codec.database
    span = (0.0 if stats.first_s is None or stats.last_s is None
            else stats.last_s - stats.first_s)
    lines = [f"{log}: {stats.frames_read} frames, {span:.3f} s of log, {stats.cycles} cycles"]
    if stats.other_channel:
        lines.append(f"  other channels: {stats.other_channel} frames skipped")
    if stats.backwards:
        lines.append(f"  timestamps going backwards: {stats.backwards} frames")
    lines.append(f"  interventions: {len(findings.interventions)}")
    for iv in findings.interventions:
        end = "still running at the end" if iv.end_s is None else f"to {iv.end_s:.3f} s"
        peak = "" if math.isnan(iv.peak_nm) else f", peak {iv.peak_nm:.1f} Nm"
        lines.append(f"    {iv.name} from {iv.start_s:.3f} s {end} "
                     f"({iv.duration_s:.3f} s{peak})")
    raised = ", ".join(f"{n} x{c}" for n, c in sorted(findings.faults_raised.items()))
    lines.append(f"  faults raised: {raised or 'none'}")
    trips = ", ".join(f"{n} x{c}" for n, c in sorted(findings.monitor_trips.items()))
    lines.append(f"  monitor trips: {trips or 'none'}")
    rejected = ", ".join(f"{m} {k} x{c}" for (m, k), c in sorted(stats.rejected.items()))
    lines.append(f"  rejected frames (E2E, counter, DLC, range): {rejected or 'none'}")
    known, unknown = [], []
    for frame_id, count in sorted(stats.not_accepted.items()):
        try:
            known.append(f"{db.get_message_by_frame_id(frame_id).name} x{count}")
        except KeyError:
            unknown.append(f"0x{frame_id:03X} x{count}")
    if known:
        lines.append(f"  DBC frames not for the gateway: {', '.join(known)}")
    lines.append(f"  unknown ids: {', '.join(unknown) or 'none'}")
    if stats.encode_failures:
        lines.append(f"  frames the gateway could not encode: {stats.encode_failures}")
    return "\n".join(lines)
