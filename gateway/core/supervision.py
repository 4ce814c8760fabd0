"""Receive supervision: freshness, bounded error counts and recovery, per sender.

The codec has already checked each frame's DLC, CRC, alive counter, SNA and range
(a :class:`~gateway.wire.decode_result.DecodeError` says which failed). Here each
supervised message gets a :class:`Channel` that decides whether its sender counts
as *valid* or *lost*:

- lost when no accepted frame came for more than ``timeout_cycles`` + half a cycle
  of jitter allowance times the message's DBC cycle time;
- lost when more than ``error_bound`` of its last :data:`ERROR_WINDOW_FRAMES`
  frames were rejected (E2E errors and implausible values alike);
- every channel starts lost (never received);
- lost when its frames come faster than its sender sends them (a *flood*, see below;
  an ASR flood holds the request instead);
- a lost channel becomes valid again, without a power cycle, after
  ``recovery_good_frames`` accepted frames in a row, each within the timeout of
  the one before, spread over at least :attr:`Channel.recovery_s`: a burst of good
  frames cannot recover a channel, only good traffic over time; any rejected frame
  restarts the count.

Implausible frames (SNA, out of range, or failing the content checks of
:data:`PLAUSIBILITY`) are discarded and counted, and mark the channel ``invalid``
while one of them is among its last :data:`ERROR_WINDOW_FRAMES` frames.

Arrival rate (the timing supervision of AUTOSAR E2E, beside the codec's bounded
counter window). On classic CAN without SecOC a replay of captured frames carries
valid CRCs and, sent in order, valid counters: only its timing gives it away. A
sender whose frames are each delayed by at most :data:`RATE_JITTER_CYCLES` of its
cycles, on a clock within :data:`SENDER_CLOCK_TOLERANCE`, never puts more than
``k + RATE_JITTER_CYCLES`` frames into ``k`` of its cycles. More accepted frames
than that, for ``k`` in :data:`RATE_WINDOWS_CYCLES` (more than 2 within one cycle,
more than 11 within ten), is a flood of that stream. It is judged at the frames'
receive times. While the flood lasts, and until ``recovery_good_frames`` frames at
a plausible rate have come over :attr:`Channel.recovery_s`:

- a stream with a merge rule (ASR, :data:`MERGE`) keeps the most restrictive
  request among what was in force and every frame of the flood: its content can
  tighten the request, never relax it, so a replay cannot cancel a reduction. Each
  excess frame counts as implausible (the stream's ``invalid`` fault, degraded) but
  not towards the error bound: its lost row would release the reduction;
- any other stream counts as lost, as after a timeout (reason ``FLOOD``); the
  excess frames are not taken. Its lost reaction is the restrictive one (demand
  or drive ramps to 0), and a replayed INV_Status never reaches the monitor.

Conflicting requests: the ASR frames accepted within one cycle of the newest one
(closer than the sender's shortest cycle, its clock tolerance off) are merged
(:func:`merge_asr`) into the more restrictive request, never the less. A sender's
own frames are a cycle apart; jitter can bring two closer, and then a release takes
effect one cycle later, never a tightening.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import replace
from enum import StrEnum

from gateway.config import SupervisionConfig
from gateway.wire.decode_result import DecodeError, DecodeErrorKind, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    Frame,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

# 200 ms of a 10 ms frame: a burst of errors is seen within one ESP control period,
# while sporadic single errors leave the window again.
ERROR_WINDOW_FRAMES: int = 20
_WINDOW_MASK: int = (1 << ERROR_WINDOW_FRAMES) - 1
# A frame due at N cycles may arrive up to half a cycle late without counting as missed.
FRESHNESS_JITTER_CYCLES: float = 0.5
# RxErrorCount in GW_Diagnostics saturates below its SNA value 0xFFFF.
RX_ERROR_COUNT_MAX: int = 65534
# A sender's frame may be delayed by up to one of its cycles (arbitration, its own task
# scheduling) without its stream counting as flooded: three frames within one cycle, or
# twelve within ten, then cannot come from that sender alone.
RATE_JITTER_CYCLES: int = 1
# Windows of the arrival-rate check, in cycles of the message: one cycle sees a burst at
# once, ten cycles a steady excess of more than about 12 % over the sender's rate.
RATE_WINDOWS_CYCLES: tuple[int, ...] = (1, 10)
# Cycle timers run on the sender's oscillator; CAN bit timing itself tolerates at most
# 1.58 % deviation in any node, so a sender's cycle is never more than this much short.
SENDER_CLOCK_TOLERANCE: float = 0.02

ASR = "ASR"
VCU_DEMAND = "VCU_Demand"
INV_STATUS = "INV_Status"
INV_ELECTRICAL = "INV_Electrical"
SUPERVISED: tuple[str, ...] = (ASR, VCU_DEMAND, INV_STATUS, INV_ELECTRICAL)
DEFAULT_CYCLE_TIME_S: float = 0.010

# Rejections that say the content is unusable although the frame itself is genuine.
IMPLAUSIBLE_KINDS: frozenset[DecodeErrorKind] = frozenset({DecodeErrorKind.SNA,
                                                           DecodeErrorKind.RANGE})

FRAME_TYPES: Mapping[str, type[Frame]] = {
    ASR: AsrRequest, VCU_DEMAND: VcuDemand, INV_STATUS: InverterStatus,
    INV_ELECTRICAL: InverterElectrical,
}


def _asr_plausible(frame: Frame) -> str | None:
    assert isinstance(frame, AsrRequest)
    if frame.asr_request and frame.msr_request:
        # An engine cannot reduce and raise its torque at once; the ESP's own
        # arbitration never asks for both, so the frame's content is not trustworthy.
        return "ASR_Request and MSR_Request both set"
    return None


# Content checks beyond the DBC ranges, per message: a reason string when implausible.
PLAUSIBILITY: Mapping[str, Callable[[Frame], str | None]] = {ASR: _asr_plausible}


def merge_asr(a: Frame, b: Frame) -> AsrRequest:
    """Return the more restrictive of two ASR requests: the one with the lower torque.

    ASR over no ASR, the lower fast and slow targets (%) of those that ask for ASR; an
    MSR floor only when both ask for MSR (an MSR floor raises the torque), then the
    lower one; ``ESP_InterventionActive`` when either says so. Without any ASR or MSR
    the newer frame ``b`` stands. The result never has ASR and MSR both set.
    """
    assert isinstance(a, AsrRequest)
    assert isinstance(b, AsrRequest)
    if a == b:
        return b
    active = a.esp_intervention_active or b.esp_intervention_active
    if a.asr_request or b.asr_request:
        asking = [r for r in (a, b) if r.asr_request]
        return replace(
            b, asr_request=True, msr_request=False, esp_intervention_active=active,
            torque_reduction_fast_pct=min(r.torque_reduction_fast_pct for r in asking),
            torque_reduct_slow_pct=min(r.torque_reduct_slow_pct for r in asking))
    if a.msr_request and b.msr_request:
        return replace(b, esp_intervention_active=active,
                       msr_torque_pct=min(a.msr_torque_pct, b.msr_torque_pct))
    return replace(b, msr_request=False, esp_intervention_active=active)


# Messages whose conflicting frames within one cycle merge into the more restrictive
# request, and whose flood keeps that request rather than counting as lost.
MERGE: Mapping[str, Callable[[Frame, Frame], Frame]] = {ASR: merge_asr}


# How a supervised message's frames are recorded: channel, frame type, content check.
_Route = tuple["Channel", type[Frame], Callable[[Frame], str | None] | None]


class LossReason(StrEnum):
    """Why a channel counts as lost."""

    NONE = "none"
    NEVER_RECEIVED = "never received"
    TIMEOUT = "timeout"
    ERRORS = "error bound exceeded"
    FLOOD = "more frames than the sender sends"


class Channel:
    """Supervision state of one received message (mutable, no I/O).

    ``cycle_s`` is the message's cycle time (s); ``merge``, when given, combines two
    frames into the more restrictive one (conflicts within a cycle, floods: see the
    module docstring).
    """

    __slots__ = ("_arrivals", "_bound", "_merge", "_merge_window_s", "_rate_limits", "_recent",
                 "_recovery", "_streak_start_s", "ever_valid", "flooded", "frame", "history",
                 "invalid_history", "last_good_s", "last_reject", "lost", "name", "reason",
                 "recovery_s", "rejected_total", "streak", "timeout_s")

    def __init__(self, name: str, timeout_s: float, error_bound: int,
                 recovery_good_frames: int, *, cycle_s: float = DEFAULT_CYCLE_TIME_S,
                 merge: Callable[[Frame, Frame], Frame] | None = None) -> None:
        self.name = name
        self.timeout_s = timeout_s  # age (s) beyond which the last accepted frame is stale
        self._bound = error_bound
        self._recovery = recovery_good_frames
        self._merge = merge
        # (frames allowed, window s) per rate window. The first and the last of k + J + 1
        # frames of the sender are at least (k + J) of its cycles apart less J nominal
        # cycles of jitter, and its cycles are at most SENDER_CLOCK_TOLERANCE short.
        short_cycle_s = cycle_s * (1.0 - SENDER_CLOCK_TOLERANCE)
        # Two frames on the sender's schedule are never closer than its shortest cycle:
        # closer ones are within one cycle of each other, and merge.
        self._merge_window_s = short_cycle_s
        self._rate_limits = tuple(
            (k + RATE_JITTER_CYCLES, (k + RATE_JITTER_CYCLES) * short_cycle_s
             - RATE_JITTER_CYCLES * cycle_s) for k in RATE_WINDOWS_CYCLES)
        # Receive times (s) of the last frames that passed every check (excess ones too),
        # as many as the widest window needs.
        self._arrivals: deque[float] = deque(
            maxlen=max(n for n, _ in self._rate_limits) + 1)
        # Shortest time (s) from the first to the last of the frames that recover the
        # channel: what the sender needs for them, less the jitter of the last one.
        self.recovery_s = max(0.0, (recovery_good_frames - 1) * short_cycle_s
                              - FRESHNESS_JITTER_CYCLES * cycle_s)
        self.lost = True
        self.reason = LossReason.NEVER_RECEIVED
        self.ever_valid = False
        self.flooded = False  # frames came faster than the sender sends, not yet recovered
        self.last_good_s = -math.inf
        self.frame: Frame | None = None  # latest accepted frame (also while lost), merged
        self._recent: list[tuple[float, Frame]] = []  # (s, frame) merged into ``frame``
        self.history = 0  # bit i set: the i-th last frame was rejected
        self.invalid_history = 0  # bit i set: the i-th last frame was implausible
        self.streak = 0  # accepted frames in a row while lost or flooded
        self._streak_start_s = -math.inf  # receive time (s) of the first of them
        self.rejected_total = 0
        self.last_reject: str = ""

    @property
    def valid(self) -> bool:  # the per-cycle path reads ``lost`` directly
        """The sender is present and its frames are usable."""
        return not self.lost

    @property
    def invalid(self) -> bool:
        """An implausible frame is among the last :data:`ERROR_WINDOW_FRAMES` frames."""
        return self.invalid_history != 0

    def errors_in_window(self) -> int:
        """Rejected frames among the last :data:`ERROR_WINDOW_FRAMES`."""
        return self.history.bit_count()

    def _excess(self, t_s: float) -> str | None:
        """Why a frame received at ``t_s`` (s) is one more than the sender sends, or None."""
        arrivals = self._arrivals
        if arrivals and t_s < arrivals[-1]:
            arrivals.clear()  # the receive clock stepped back: its history says nothing
        arrivals.append(t_s)
        count = len(arrivals)
        for allowed, window_s in self._rate_limits:
            if count > allowed and t_s - arrivals[-allowed - 1] < window_s:
                return (f"{self.name}: {allowed + 1} frames within "
                        f"{(t_s - arrivals[-allowed - 1]) * 1e3:.3g} ms, the sender sends at "
                        f"most {allowed} in {window_s * 1e3:.3g} ms")
        return None

    def accept(self, frame: Frame, t_s: float, arrival_s: float | None = None) -> bool:
        """Record a frame that passed every check at core time ``t_s`` (s).

        ``arrival_s`` is its receive stamp (s, any clock, the same for every frame of
        the stream; None: ``t_s``). The arrival rate, the merge window and the spread
        of a recovery are judged on it: frames that waited in a queue and reach the core
        together are still as far apart as they arrived. Freshness is judged in core time.
        False when it is one more than the sender sends (a flood): then it is not
        taken, except that a merging channel lets it tighten the request in force.
        """
        arrival = t_s if arrival_s is None else arrival_s
        why = self._excess(arrival)
        if why is not None:
            self._flood(frame, t_s, arrival, why)
            return False
        self.history = (self.history << 1) & _WINDOW_MASK
        self.invalid_history = (self.invalid_history << 1) & _WINDOW_MASK
        if self.lost or self.flooded:
            if self.streak and t_s - self.last_good_s <= self.timeout_s:
                self.streak += 1
            else:
                self.streak = 1
                self._streak_start_s = arrival
            if (self.streak >= self._recovery
                    and arrival - self._streak_start_s >= self.recovery_s):
                if self.lost:
                    self.lost = False
                    self.reason = LossReason.NONE
                    self.ever_valid = True
                    self.history = 0
                self.flooded = False
                self.streak = 0
        self.last_good_s = t_s
        merge = self._merge
        if merge is None:
            self.frame = frame
            return True
        # The frames of the last cycle (all of the flood while it lasts) merge into one.
        recent = self._recent
        if self.flooded and self.frame is not None:
            frame = merge(self.frame, frame)
            recent.clear()
        else:
            since_s = arrival - self._merge_window_s
            recent[:] = [(t, f) for t, f in recent if since_s < t <= arrival]
            for _, older in reversed(recent):
                frame = merge(older, frame)
        recent.append((arrival, frame))
        self.frame = frame
        return True

    def _flood(self, frame: Frame, t_s: float, arrival_s: float, why: str) -> None:
        """Record an excess frame: the stream is flooded until it recovers by time.

        ``t_s``: core time (s); ``arrival_s``: its receive stamp (s), see :meth:`accept`.
        """
        self.flooded = True
        self.streak = 0
        self.rejected_total += 1
        self.last_reject = why
        if self._merge is None:
            if not self.lost:
                self.lost = True
                self.reason = LossReason.FLOOD
            return
        # Implausible (the stream's invalid fault), but no E2E error: the error bound
        # would make the stream lost, and its lost row would release the reduction.
        self.history = (self.history << 1) & _WINDOW_MASK
        self.invalid_history = ((self.invalid_history << 1) | 1) & _WINDOW_MASK
        self.last_good_s = t_s
        held = frame if self.frame is None else self._merge(self.frame, frame)
        self._recent[:] = [(arrival_s, held)]
        self.frame = held

    def reject(self, *, implausible: bool, why: str) -> None:
        """Record a rejected frame; past the error bound the sender counts as lost."""
        self.history = ((self.history << 1) | 1) & _WINDOW_MASK
        self.invalid_history = ((self.invalid_history << 1) | implausible) & _WINDOW_MASK
        self.streak = 0
        self.rejected_total += 1
        self.last_reject = why
        if not self.lost and self.history.bit_count() > self._bound:
            self.lost = True
            self.reason = LossReason.ERRORS

    def check_fresh(self, t_s: float) -> None:
        """Declare the sender lost when its last accepted frame is older than the timeout."""
        if not self.lost and t_s - self.last_good_s > self.timeout_s:
            self.lost = True
            self.reason = LossReason.TIMEOUT


class Supervision:
    """All supervised channels plus the rejected-frame counter and the inverter's own fault."""

    __slots__ = (
        "_all",
        "_inv_clear_streak",
        "_recovery",
        "_routes",
        "asr",
        "channels",
        "elec",
        "inv",
        "inverter_fault_reported",
        "rx_error_count",
        "vcu",
    )

    def __init__(self, cfg: SupervisionConfig, cycle_times_s: Mapping[str, float]) -> None:
        timeouts = {ASR: cfg.esp_timeout_cycles, VCU_DEMAND: cfg.vcu_timeout_cycles,
                    INV_STATUS: cfg.inverter_timeout_cycles,
                    INV_ELECTRICAL: cfg.inverter_timeout_cycles}
        self.channels: dict[str, Channel] = {}
        for name in SUPERVISED:
            cycle_s = cycle_times_s[name]
            timeout_s = (timeouts[name] + FRESHNESS_JITTER_CYCLES) * cycle_s
            self.channels[name] = Channel(name, timeout_s, cfg.error_bound,
                                          cfg.recovery_good_frames, cycle_s=cycle_s,
                                          merge=MERGE.get(name))
        self.asr = self.channels[ASR]
        self.vcu = self.channels[VCU_DEMAND]
        self.inv = self.channels[INV_STATUS]
        self.elec = self.channels[INV_ELECTRICAL]
        # Per message, looked up once per frame: its channel, the frame type it must carry
        # and its content check (None: the DBC ranges suffice).
        self._routes: dict[str, _Route] = {
            name: (channel, FRAME_TYPES[name], PLAUSIBILITY.get(name))
            for name, channel in self.channels.items()}
        self._recovery = cfg.recovery_good_frames
        self.rx_error_count = 0
        self.inverter_fault_reported = False
        self._inv_clear_streak = 0

    def record(self, result: DecodeResult, t_s: float) -> Channel | None:
        """Account one receive result at core time ``t_s`` (s); the channel it touched.

        The result's own receive stamp (``timestamp_s``, when it is a positive finite
        number) times the arrival-rate checks (see :meth:`Channel.accept`).
        """
        if isinstance(result, DecodeError):
            self.rx_error_count = min(self.rx_error_count + 1, RX_ERROR_COUNT_MAX)
            channel = self.channels.get(result.message_name or "")
            if channel is not None:
                channel.reject(implausible=result.kind in IMPLAUSIBLE_KINDS,
                               why=result.describe())
            return channel
        route = self._routes.get(result.message_name)
        if route is None:
            return None
        channel, frame_type, check = route
        frame = result.frame
        if type(frame) is not frame_type:
            self.rx_error_count = min(self.rx_error_count + 1, RX_ERROR_COUNT_MAX)
            channel.reject(implausible=False,
                           why=f"{channel.name}: got a {type(frame).__name__} frame")
            return channel
        if check is not None:
            reason = check(frame)
            if reason is not None:
                self.rx_error_count = min(self.rx_error_count + 1, RX_ERROR_COUNT_MAX)
                channel.reject(implausible=True, why=f"{channel.name}: {reason}")
                return channel
        stamp = result.timestamp_s
        arrival = stamp if 0.0 < stamp < math.inf else None
        if not channel.accept(frame, t_s, arrival):
            self.rx_error_count = min(self.rx_error_count + 1, RX_ERROR_COUNT_MAX)
        elif isinstance(frame, InverterStatus):
            self._track_inverter_fault(frame)
        return channel

    def _track_inverter_fault(self, status: InverterStatus) -> None:
        """Latch the inverter's reported fault; clear it after N fault-free frames in a row."""
        if status.state == InverterState.FAULT or status.fault_code != 0:
            self.inverter_fault_reported = True
            self._inv_clear_streak = 0
        elif self.inverter_fault_reported:
            self._inv_clear_streak += 1
            if self._inv_clear_streak >= self._recovery:
                self.inverter_fault_reported = False
                self._inv_clear_streak = 0

    def check_fresh(self, t_s: float) -> None:
        """Run the freshness check of every channel at ``t_s`` (s)."""
        for channel in self.channels.values():
            channel.check_fresh(t_s)
