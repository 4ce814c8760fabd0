"""How the simulated ESP supervises its counterpart (the gateway in the engine ECU's role).

A production ESP that loses its engine ECU, or whose torque requests are not
acknowledged, stops asking for engine torque and falls back to brake-only traction
control, and it says so (a fault flag and a diagnostic trouble code). This module holds
that decision, counted in ESP cycles:

* feedback lost: no valid ``GW_TorqueFeedback`` or ``GW_TorqueLimits`` for more than
  ``feedback_timeout_cycles``; it clears after ``feedback_recovery_cycles`` cycles with
  both fresh again (not latched: a frame gap is not a broken counterpart);
* acknowledge missing: ASR (or MSR) requested and ``ASR_Ack`` (``MSR_Ack``) not set
  for more than ``ack_timeout_cycles`` in a row. The counterpart receives the
  requests and does not honour them, so this is latched for the rest of the drive
  cycle (until :meth:`GatewaySupervision.reset`, the next ignition);
* intervention impossible: the latest ``GW_TorqueFeedback`` reports
  ``InterventionState`` FAULT. The counterpart itself says it cannot act on a torque
  request, as VW's engine ECU sets ``Fehlerstatus_Brems_Momenteneingriff`` in
  ``Motor_1``; not latched, it follows the gateway's state;
* torque unknown: the actual or driver-demand torque, or the available torque range,
  is SNA (``None``). A torque controller cannot close its loop on a value it does not
  have; not latched either.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

from gateway.wire.frames import InterventionState, TorqueFeedback, TorqueLimits


class DegradedReason(Enum):
    """Why the ESP has no engine (motor) intervention."""

    NONE = "none"
    FEEDBACK_LOST = "gateway feedback lost"
    ASR_ACK_MISSING = "ASR requests not acknowledged"
    MSR_ACK_MISSING = "MSR requests not acknowledged"
    NO_REFERENCE = "no usable reference torque advertised"
    GATEWAY_FAULT = "gateway reports intervention impossible (FAULT)"
    TORQUE_UNKNOWN = "gateway torque values not available (SNA)"


@dataclass(frozen=True, slots=True)
class SupervisionTuning:
    """Time limits in ESP cycles (10 ms)."""

    # Five missed 10 ms frames: longer than any jitter, short enough that an
    # intervention does not rely on a dead counterpart.
    feedback_timeout_cycles: int = 5
    feedback_recovery_cycles: int = 10
    # 100 ms: the acknowledge needs a bus round trip and one gateway cycle (about
    # 20-30 ms); more than three times that is not latency any more.
    ack_timeout_cycles: int = 10


@dataclass(frozen=True, slots=True)
class SupervisionState:
    """The outcome of one cycle of supervision."""

    engine_intervention: bool  # torque and MSR requests allowed
    reason: DegradedReason  # first reason that holds, NONE when available
    latched: bool  # an acknowledge failure, kept until reset()
    feedback: TorqueFeedback | None  # latest valid frames (None before the first)
    limits: TorqueLimits | None


@dataclass(slots=True)
class GatewaySupervision:
    """Freshness of the gateway's frames and acknowledgement of the ESP's requests."""

    tuning: SupervisionTuning = field(default_factory=SupervisionTuning)
    feedback: TorqueFeedback | None = None
    limits: TorqueLimits | None = None
    _since_feedback: int = 1 << 30  # cycles since the last valid frame ("never" at start)
    _since_limits: int = 1 << 30
    _fresh_run: int = 0  # cycles in a row with both frames fresh
    _lost: bool = True
    _asr_unacked: int = 0
    _msr_unacked: int = 0
    _latched: DegradedReason = DegradedReason.NONE

    def on_feedback(self, frame: TorqueFeedback) -> None:
        """Take a valid ``GW_TorqueFeedback``."""
        self.feedback = frame
        self._since_feedback = 0

    def on_limits(self, frame: TorqueLimits) -> None:
        """Take a valid ``GW_TorqueLimits``."""
        self.limits = frame
        self._since_limits = 0

    def reset(self) -> None:
        """Start a new drive cycle (ignition on): forget latched failures and old frames."""
        self.feedback = None
        self.limits = None
        self._since_feedback = self._since_limits = 1 << 30
        self._fresh_run = 0
        self._lost = True
        self._asr_unacked = self._msr_unacked = 0
        self._latched = DegradedReason.NONE

    def cycle(self, asr_requested: bool, msr_requested: bool) -> SupervisionState:
        """Close one ESP cycle; ``*_requested``: what the ESP sent in the last cycle."""
        t = self.tuning
        fresh = max(self._since_feedback, self._since_limits) <= t.feedback_timeout_cycles
        self._fresh_run = self._fresh_run + 1 if fresh else 0
        if not fresh:
            self._lost = True
        elif self._lost and self._fresh_run >= t.feedback_recovery_cycles:
            self._lost = False
        self._since_feedback = min(self._since_feedback + 1, 1 << 30)
        self._since_limits = min(self._since_limits + 1, 1 << 30)

        fb = self.feedback
        if not self._lost and fb is not None:
            self._asr_unacked = self._asr_unacked + 1 if asr_requested and not fb.asr_ack else 0
            self._msr_unacked = self._msr_unacked + 1 if msr_requested and not fb.msr_ack else 0
        if self._latched is DegradedReason.NONE:
            if self._asr_unacked > t.ack_timeout_cycles:
                self._latched = DegradedReason.ASR_ACK_MISSING
            elif self._msr_unacked > t.ack_timeout_cycles:
                self._latched = DegradedReason.MSR_ACK_MISSING

        reason: DegradedReason
        if self._latched is not DegradedReason.NONE:
            reason = self._latched
        elif self._lost:
            reason = DegradedReason.FEEDBACK_LOST
        elif fb is not None and fb.intervention_state is InterventionState.FAULT:
            reason = DegradedReason.GATEWAY_FAULT
        elif _torque_unknown(fb, self.limits):
            reason = DegradedReason.TORQUE_UNKNOWN
        else:
            reason = DegradedReason.NONE
        return SupervisionState(
            engine_intervention=reason is DegradedReason.NONE,
            reason=reason,
            latched=self._latched is not DegradedReason.NONE,
            feedback=self.feedback,
            limits=self.limits,
        )


def _torque_unknown(feedback: TorqueFeedback | None, limits: TorqueLimits | None) -> bool:
    """Tell whether a torque value the controllers need is missing or SNA (None)."""
    if feedback is None or limits is None:
        return True
    values: tuple[float | None, ...] = (
        feedback.actual_torque_pct, feedback.driver_demand_pct,
        limits.max_torque_avail_pct, limits.min_torque_avail_pct)
    return any(v is None for v in values)
