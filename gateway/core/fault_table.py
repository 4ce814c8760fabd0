"""The fault table: one row per fault, with its condition, reaction and recovery.

The rows are data the core acts on: each lasting fault that is active contributes
its reaction fields, and :func:`aggregate` combines them (the most severe gateway
state wins; any row that stops honouring the ESP, makes intervention impossible, or
ramps the demand or the drive to zero does so). ``per_frame`` rows describe what
happens to a single bad frame or call; they have no lasting state of their own.
:func:`render_markdown` prints the same table for docs/core.md.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass
from enum import StrEnum

from gateway.core.clock import MAX_CONTROL_STEP_S
from gateway.core.monitor import POWER_STAGE_OFF_AFTER_S
from gateway.core.supervision import (
    ERROR_WINDOW_FRAMES,
    RATE_JITTER_CYCLES,
    RATE_WINDOWS_CYCLES,
)
from gateway.wire.frames import GatewayState


class FaultId(StrEnum):
    """Stable fault names (events and logs use them)."""

    ESP_REQUEST_LOST = "esp_request_lost"
    ESP_REQUEST_INVALID = "esp_request_invalid"
    VCU_LOST = "vcu_lost"
    VCU_INVALID = "vcu_invalid"
    INVERTER_LOST = "inverter_lost"
    INVERTER_REPORTED = "inverter_reported"
    INVERTER_INVALID = "inverter_invalid"
    INVERTER_ELECTRICAL_LOST = "inverter_electrical_lost"
    MONITOR_TRIP = "monitor_trip"
    VOLTAGE_LIMITED = "voltage_limited"
    E2E_ERROR = "e2e_error"
    UNKNOWN_FRAME = "unknown_frame"
    CLOCK_BACKWARDS = "clock_backwards"


@dataclass(frozen=True, slots=True)
class FaultRow:
    """One fault: what detects it, what the core does, how it ends."""

    fault: FaultId
    flag: str | None  # GatewayFaults field it sets, None for per-frame rows
    condition: str
    reaction: str
    recovery: str
    gateway_state: GatewayState = GatewayState.NORMAL
    honour_esp: bool = True  # False: ASR/MSR requests are no longer applied
    intervention_possible: bool = True  # False: intervention state FAULT, acks 0
    demand_to_zero: bool = False  # driver demand ramps to 0 at vcu_loss_ramp_nm_per_s
    drive_to_zero: bool = False  # command ramps to 0, then the power stage is disabled
    per_frame: bool = False


_W = ERROR_WINDOW_FRAMES
_DEG = GatewayState.DEGRADED
_FLT = GatewayState.FAULT
# A flood (the arrival-rate check of the receive supervision), as the conditions say it.
_FLOOD = "more frames than the sender sends (" + " or ".join(
    f"more than {k + RATE_JITTER_CYCLES} within {k} of its cycles"
    for k in RATE_WINDOWS_CYCLES) + ", at the receive times)"
_IN_TIME = "spread over their cycle times (a burst does not count)"

FAULT_TABLE: tuple[FaultRow, ...] = (
    FaultRow(
        FaultId.ESP_REQUEST_LOST, "esp_request_lost",
        "no accepted ASR frame for more than esp_timeout_cycles (+ half a cycle) ASR cycle "
        f"times, or more than error_bound of the last {_W} ASR frames rejected",
        "stop honouring ASR/MSR; the torque ceiling ramps from the held limit (or the lower "
        "torque in effect) to the driver demand at recovery_rate_nm_per_s, an MSR floor ramps "
        "down at the same rate; "
        "ASR_Ack/MSR_Ack clear at once (the request is no longer executed); intervention "
        "state NONE",
        f"recovery_good_frames accepted ASR frames in a row, {_IN_TIME}",
        gateway_state=_DEG, honour_esp=False),
    FaultRow(
        FaultId.ESP_REQUEST_INVALID, "esp_request_invalid",
        "ASR frame with an SNA or out-of-range value, or ASR_Request and MSR_Request both "
        f"set; or a flood of ASR frames: {_FLOOD}",
        "discard the frame and count it (RxErrorCount, error window); the last accepted "
        "request stays in force only until its freshness runs out. In a flood the request "
        "in force only tightens: it is the most restrictive of itself and every frame of the "
        "flood (the lower torque, ASR over no ASR), so a replay cannot cancel a reduction; "
        "the excess frames count in RxErrorCount, not towards error_bound",
        f"no implausible frame among the last {_W} ASR frames (a flood's excess frames are "
        "implausible; its hold ends after recovery_good_frames frames in a row at the ESP's "
        f"rate, {_IN_TIME})",
        gateway_state=_DEG),
    FaultRow(
        FaultId.VCU_LOST, "vcu_lost",
        "no accepted VCU_Demand for more than vcu_timeout_cycles (+ half a cycle), or past "
        f"the error bound, or {_FLOOD}",
        "driver demand ramps from its last value to 0 at vcu_loss_ramp_nm_per_s; ASR/MSR "
        "still honoured",
        f"recovery_good_frames accepted frames in a row, {_IN_TIME}; the command then moves "
        "to the new demand at recovery_rate_nm_per_s (no step)",
        gateway_state=_DEG, demand_to_zero=True),
    FaultRow(
        FaultId.VCU_INVALID, "vcu_invalid",
        "VCU_Demand with an SNA or out-of-range value",
        "discard the frame and count it; the last accepted demand stays in force only "
        "until its freshness runs out",
        f"no implausible frame among the last {_W} VCU_Demand frames",
        gateway_state=_DEG),
    FaultRow(
        FaultId.INVERTER_LOST, "inverter_lost",
        "no accepted INV_Status for more than inverter_timeout_cycles (+ half a cycle), or "
        f"past the error bound, or {_FLOOD} (also at start-up until it is valid)",
        "intervention impossible: state FAULT, acks 0; without speed and actual torque "
        "neither the envelope nor the monitor can be trusted, so the command ramps to 0 at "
        "vcu_loss_ramp_nm_per_s (last known speed for the envelope), then the inverter is "
        "set to standby with the power stage disabled",
        f"recovery_good_frames accepted frames in a row, {_IN_TIME}; power stage enabled "
        "again, the command rises from 0 at recovery_rate_nm_per_s",
        gateway_state=_FLT, intervention_possible=False, drive_to_zero=True),
    FaultRow(
        FaultId.INVERTER_REPORTED, "inverter_reported",
        "INV_Status reports state FAULT or a fault code other than 0",
        "as inverter_lost: state FAULT, command ramps to 0, then standby and disabled",
        "recovery_good_frames INV_Status frames in a row without a fault",
        gateway_state=_FLT, intervention_possible=False, drive_to_zero=True),
    FaultRow(
        FaultId.INVERTER_INVALID, "inverter_invalid",
        "INV_Status or INV_Electrical with an SNA or out-of-range value",
        "discard the frame and count it; past the error bound the message counts as lost",
        f"no implausible frame among the last {_W} frames of both messages",
        gateway_state=_DEG),
    FaultRow(
        FaultId.INVERTER_ELECTRICAL_LOST, "inverter_invalid",
        "no accepted INV_Electrical for more than inverter_timeout_cycles (+ half a "
        f"cycle), or past the error bound, or {_FLOOD}",
        "keep the last derating (100 % before the first frame: the inverter enforces its "
        "own thermal limits, the gateway's derating only keeps the advertised limits "
        "honest); the voltage check (12) is skipped",
        f"recovery_good_frames accepted frames in a row, {_IN_TIME}",
        gateway_state=_DEG),
    FaultRow(
        FaultId.MONITOR_TRIP, "monitor_trip",
        "command or actual torque above the monitor's permissible torque by more than "
        "tolerance_nm for longer than debounce_s",
        "clamp the command to the permissible torque (rising at most at "
        "recovery_rate_nm_per_s), state FAULT; if the actual torque stays above it for "
        f"another {POWER_STAGE_OFF_AFTER_S * 1e3:g} ms, standby with the power stage disabled",
        "latched: only a restart of the gateway clears it",
        gateway_state=_FLT, intervention_possible=False),
    FaultRow(
        FaultId.VOLTAGE_LIMITED, "voltage_limited",
        "steady-state (12) with field weakening: no d-axis current inside the current "
        "circle (i_d <= 0, |i| <= peak_current_a) keeps the voltage of the commanded "
        "q-current within voltage_utilisation * V_dc",
        "report only: fault bit set; the intervention state follows the torque miss alone "
        "(LIMITED only when the actual torque misses the request, whatever the voltage "
        "check predicts); the inverter applies its own voltage limit",
        "as soon as the check passes",
        gateway_state=GatewayState.NORMAL),
    FaultRow(
        FaultId.E2E_ERROR, None,
        "frame rejected for CRC, alive counter (jump or repeat), DLC, a CAN FD or remote "
        "frame on a classic message, or undecodable content",
        "discard the frame and count it (RxErrorCount, error window); past error_bound in "
        "the window the sender counts as lost (its *_lost row)",
        "as the sender's *_lost row", per_frame=True),
    FaultRow(
        FaultId.UNKNOWN_FRAME, None,
        "frame id not in the database, extended id or error frame",
        "ignored; counted in RxErrorCount only (it cannot be attributed to a sender)",
        "-", per_frame=True),
    FaultRow(
        FaultId.CLOCK_BACKWARDS, None,
        "now_s smaller than in the previous call, or not finite",
        "that call advances no time (no ramp, filter, timeout or debounce moves, so no "
        "torque step); later calls measure from the new value; event clock_backwards or "
        "clock_invalid. A jump forward counts in full for timeouts (a stall makes senders "
        f"stale) but ramps and filters advance at most {MAX_CONTROL_STEP_S * 1e3:g} ms per "
        "cycle",
        "automatic", per_frame=True),
)

ROWS: dict[FaultId, FaultRow] = {row.fault: row for row in FAULT_TABLE}
FAULT_BIT: dict[FaultId, int] = {row.fault: 1 << i for i, row in enumerate(FAULT_TABLE)}
_SEVERITY = {GatewayState.NORMAL: 0, GatewayState.DEGRADED: 1, GatewayState.FAULT: 2,
             GatewayState.INIT: 3}


@dataclass(frozen=True, slots=True)
class Reaction:
    """The combined reaction of every active lasting fault."""

    gateway_state: GatewayState
    honour_esp: bool
    intervention_possible: bool
    demand_to_zero: bool
    drive_to_zero: bool
    flags: frozenset[str]


@functools.cache
def aggregate_mask(mask: int) -> Reaction:
    """Combine the reactions of a bit set of active faults (bits from :data:`FAULT_BIT`)."""
    return aggregate(row.fault for row in FAULT_TABLE if mask & FAULT_BIT[row.fault])


def aggregate(active: Iterable[FaultId]) -> Reaction:
    """Combine the reactions of the active lasting faults."""
    rows = [ROWS[f] for f in active if not ROWS[f].per_frame]
    state = GatewayState.NORMAL
    for row in rows:
        if _SEVERITY[row.gateway_state] > _SEVERITY[state]:
            state = row.gateway_state
    return Reaction(
        gateway_state=state,
        honour_esp=all(r.honour_esp for r in rows),
        intervention_possible=all(r.intervention_possible for r in rows),
        demand_to_zero=any(r.demand_to_zero for r in rows),
        drive_to_zero=any(r.drive_to_zero for r in rows),
        flags=frozenset(r.flag for r in rows if r.flag is not None),
    )


def render_markdown() -> str:
    """Render the fault table as Markdown (what docs/core.md shows)."""
    lines = [
        "| Fault | Condition | Reaction | Recovery | Gateway state | Fault bit |",
        "|-------|-----------|----------|----------|---------------|-----------|",
    ]
    for row in FAULT_TABLE:
        state = "-" if row.per_frame else row.gateway_state.name
        cells = (f"`{row.fault}`", row.condition, row.reaction, row.recovery, state,
                 row.flag or "-")
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines)
