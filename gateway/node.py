"""The gateway as one pure node: every frame rule between the bus and the core, once.

:class:`GatewayNode` owns the codec endpoints (a :class:`~gateway.wire.codec.Receiver`
with its alive-counter history, a :class:`~gateway.wire.codec.Transmitter` with its
counters) and the :class:`~gateway.core.GatewayCore`. It does no I/O, reads no clock and
logs nothing: every call gets the time, and returns the frames to send together with
what the shell may want to log. The service's asyncio bridge, the offline simulation
and a log replay are loops around it, so they send the same bytes at the same times
for the same input.

Rules:

* Acceptance: the node receives the messages whose DBC receivers name the gateway
  (:data:`GATEWAY_NODE`); :attr:`GatewayNode.accepted_ids` are their standard ids, for
  the shell's acceptance filter. Anything else handed in (another id, an extended id,
  an error frame: bus supervision is the shell's) is ignored and counted, as the
  kernel's filter would have dropped it.
* Receive: each accepted frame is checked by the codec (E2E, DLC, SNA, range) and goes
  to :meth:`GatewayCore.on_frame` at its receive time. The core's time never runs
  backwards: a frame stamped before the newest time the node has seen (it waited behind
  a cycle) is judged at that time.
* Event path: when a received frame changes the inverter command, the command is sent
  at once, at most once per DBC cycle time of that frame's sender (a sender that floods
  gets no more event sends than its rate; the newest command still goes out in the next
  cycle). Every cycle sends the command anyway.
* Cycle (:meth:`GatewayNode.cycle`): ``core.tick``, then GW_InverterCommand,
  GW_TorqueFeedback, GW_TorqueLimits; GW_Diagnostics on its own grid of cycle indices
  (every ``diagnostics cycle / command cycle`` indices), so a diagnostics frame due in a
  cycle the scheduler skipped goes out in the next cycle that runs.
* Generic yaw control (``ysc.mode = "generic"``, :mod:`gateway.core.ysc.generic`): the
  node also receives the ESP's sensor frames, which go to the yaw controller, not to the
  core. Each cycle first runs the controller, whose torque ceiling the core applies in
  that cycle, and then also sends GW_BrakeRequest.
* Graceful stop (:meth:`GatewayNode.request_stop`): from then on each cycle runs the
  core's shutdown ramp and no event sends go out; the last cycle (safe to stop, or the
  ramp's time is up) also sends GW_Diagnostics, so loggers see the final state.

Every cycle time comes from the DBC; a message without one fails at construction, as
does a message the core supervises that the DBC does not route to the gateway.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Final, NamedTuple

import can

from gateway.config import GatewayConfig
from gateway.core import CoreOutput, GatewayCore
from gateway.core.events import CoreEvent
from gateway.core.supervision import SUPERVISED
from gateway.core.ysc.gains import GainTable
from gateway.core.ysc.generic import INACTIVE_BRAKE_REQUEST, YSC_INPUT_FRAMES, GenericYsc
from gateway.wire.codec import FRAME_TABLE, Codec, EncodeError, Receiver, Transmitter
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import AsrRequest, Frame, GatewayDiagnostics, InverterCommand

# The gateway's node name in the DBC (BU_): the receivers of a message say whether it
# is the gateway's to receive.
GATEWAY_NODE: Final = "GW"
# The graceful stop ramps the torque through the core for at most this long; the unit's
# TimeoutStopSec (5 s) leaves room for the final frames and the exit.
STOP_RAMP_MAX_S: Final = 2.0
# Credit of a TokenBucket this close to one event counts as one: the elapsed times it is
# built from are differences of floats, and an event exactly one interval later must pass.
CREDIT_ROUNDING: Final = 1e-9


def cycle_time_s(codec: Codec, frame_type: type[Frame]) -> float:
    """Return the DBC cycle time (``GenMsgCycleTime``) of ``frame_type``'s message, in s.

    :raises ValueError: when the DBC gives the message no positive cycle time
    """
    cycle_ms = codec.cycle_time_ms(frame_type)
    if cycle_ms is None or cycle_ms <= 0:
        msg = (f"the DBC gives {codec.message_name(frame_type)} ({frame_type.__name__}) "
               "no cycle time (GenMsgCycleTime)")
        raise ValueError(msg)
    return cycle_ms / 1e3


def gateway_receives(codec: Codec, *, generic_ysc: bool = False) -> tuple[type[Frame], ...]:
    """Frame types whose DBC message lists the gateway (:data:`GATEWAY_NODE`) as receiver.

    The ESP's sensor frames are the generic yaw controller's inputs: without it
    (``generic_ysc`` False) the gateway does not receive them, and its acceptance filter
    keeps them out of user space.
    """
    db = codec.database
    return tuple(
        frame_type for frame_type, (name, _) in FRAME_TABLE.items()
        if GATEWAY_NODE in db.get_message_by_name(name).receivers
        and (generic_ysc or frame_type not in YSC_INPUT_FRAMES)
    )


class TokenBucket:
    """At most one event per ``interval_s`` in the long run, short bursts up to ``capacity``.

    Pure: the caller passes the time. Credit accrues continuously at one per interval up to
    ``capacity`` and each event taken costs one. A capacity of 1.5 lets an event through
    that comes up to half an interval early (jitter) without letting the rate exceed one
    per interval over any longer stretch.
    """

    def __init__(self, interval_s: float, capacity: float = 1.5) -> None:
        if not (interval_s > 0.0 and math.isfinite(interval_s)):
            msg = f"interval_s must be a positive finite number, got {interval_s!r}"
            raise ValueError(msg)
        if not capacity >= 1.0:
            msg = f"capacity must be at least 1, got {capacity!r}"
            raise ValueError(msg)
        self.interval_s = interval_s
        self.capacity = capacity
        self._credit = capacity
        self._last_s: float | None = None

    def take(self, now_s: float) -> bool:
        """Take one event at ``now_s`` (s) if the credit allows; False when over the rate."""
        if self._last_s is not None and now_s > self._last_s:
            self._credit = min(self.capacity,
                               self._credit + (now_s - self._last_s) / self.interval_s)
        if self._last_s is None or now_s > self._last_s:
            self._last_s = now_s
        if self._credit < 1.0 - CREDIT_ROUNDING:
            return False
        self._credit = max(0.0, self._credit - 1.0)
        return True


class CycleStats:
    """Longest period between consecutive wake-ups since the last report (s)."""

    def __init__(self) -> None:
        self._last_wake_s: float | None = None
        self._max_period_s = 0.0

    def record(self, wake_s: float) -> None:
        """Record a wake-up of the cyclic task at ``wake_s`` (monotonic s)."""
        if self._last_wake_s is not None:
            self._max_period_s = max(self._max_period_s, wake_s - self._last_wake_s)
        self._last_wake_s = wake_s

    def take_max_ms(self) -> float:
        """Longest period since the previous call (ms); resets the maximum."""
        out = self._max_period_s * 1e3
        self._max_period_s = 0.0
        return out


@dataclass(frozen=True, slots=True)
class ShellStatus:
    """What only the shell knows and GW_Diagnostics reports, as of this cycle.

    ``wake_s``: when the cyclic task woke for this cycle (monotonic s; None: the cycle's
    ``now_s``), for CycleTimeMax. ``bus_error``: the bus supervisor is in a fault
    episode now. ``bus_episodes``: fault episodes begun since start; one the diagnostics
    have not reported yet sets Fault_BusError even when it is already over (the first
    send on the re-opened bus ends it). ``bus_error_frames``: error frames the
    controller reported since start (added to RxErrorCount). ``cycle_overruns``: late
    wake-ups plus skipped cycles since start.
    """

    wake_s: float | None = None
    bus_error: bool = False
    bus_episodes: int = 0
    bus_error_frames: int = 0
    cycle_overruns: int = 0


# A shell without a bus of its own (the offline loop, a replay): no bus faults, exact cycles.
NO_SHELL: Final = ShellStatus()


@dataclass(frozen=True, slots=True)
class EncodeFailure:
    """A frame the node could not encode (a value the DBC cannot carry): not sent."""

    frame: str  # the frame type's name
    detail: str


class NodeStep(NamedTuple):
    """What one call of the node produced.

    ``frames``: to send now, in order (each stamped with ``now_s``). ``output``: the
    core's output of this call (its events are for the log), None when the core made
    none. ``rejected``: the codec's reason for rejecting the received frame.
    ``encode_failures``: frames that were not sent. ``now_s``: the time the node judged
    the call at (s). ``final``: the graceful stop has sent its final frames.
    ``received``: the received frame as the codec accepted it (None for a cycle, a
    frame not accepted and a rejected one), so a shell that shows the inputs need
    not decode the frame again.
    """

    frames: tuple[can.Message, ...]
    output: CoreOutput | None
    rejected: DecodeError | None
    encode_failures: tuple[EncodeFailure, ...]
    now_s: float
    final: bool = False
    received: Decoded[Frame] | None = None


@dataclass
class NodeCounters:
    """What the node counted since start (for status, diagnostics and tests)."""

    rx_frames: int = 0  # accepted frames handed to the codec and the core
    rx_ignored: int = 0  # frames not accepted (id, extended id, error frame)
    rx_errors: int = 0  # accepted frames the codec rejected ...
    rx_rejected: dict[DecodeErrorKind, int] = field(default_factory=dict)  # ... per reason
    event_sends: int = 0
    event_sends_limited: int = 0  # a changed command the rate limit left to the next cycle
    cycles: int = 0
    encode_errors: int = 0


class GatewayNode:
    """The gateway's frame rules around :class:`GatewayCore` (see the module notes).

    ``codec`` defaults to the project's DBC. ``stop_ramp_max_s`` bounds the graceful
    stop's ramp (s). The shell sends :attr:`NodeStep.frames` in order and reports a frame
    the bus refused with :meth:`send_failed`.
    """

    def __init__(self, cfg: GatewayConfig, codec: Codec | None = None, *,
                 stop_ramp_max_s: float = STOP_RAMP_MAX_S,
                 ysc_gains: GainTable | None = None) -> None:
        codec = codec if codec is not None else Codec()
        generic = cfg.ysc.mode == "generic"
        self.receives: tuple[type[Frame], ...] = gateway_receives(codec, generic_ysc=generic)
        self.accepted_ids: frozenset[int] = frozenset(codec.frame_id(t) for t in self.receives)
        cycle_times_s = {codec.message_name(t): cycle_time_s(codec, t) for t in self.receives}
        unrouted = [name for name in SUPERVISED if name not in cycle_times_s]
        if unrouted:
            msg = (f"the core supervises {unrouted}, but the DBC does not list "
                   f"{GATEWAY_NODE} among their receivers")
            raise ValueError(msg)
        self.core = GatewayCore(cfg, cycle_times_s)
        #: The generic yaw controller (``ysc.mode = "generic"``), None otherwise.
        self.ysc: GenericYsc | None = None
        if generic:
            if ysc_gains is None:
                msg = ("ysc.mode = generic needs the gain table (ysc.gain_table_file, "
                       "written by `asr-gateway ysc-gains`)")
                raise ValueError(msg)
            ysc_gains.check_matches(cfg.ysc, cfg.ysc.gain_table_file or "the gain table")
            self.ysc = GenericYsc(cfg, ysc_gains, cycle_times_s)
        self._codec = codec
        self._rx = Receiver(codec)
        self._tx = Transmitter(codec)
        #: The cycle of the cyclic frames (GW_InverterCommand's DBC cycle time), s.
        self.period_s = cycle_time_s(codec, InverterCommand)
        self._diag_every = max(1, round(cycle_time_s(codec, GatewayDiagnostics) / self.period_s))
        self._next_diag_index = 0  # diagnostics are due at the first cycle at or after this
        self._event_limits = {name: TokenBucket(s) for name, s in cycle_times_s.items()}
        limits = _diagnostics_limits(codec)
        self._cycle_time_max_ms = limits["cycle_time_max_ms"]
        self._overruns_max = int(limits["cycle_overruns"])
        self._rx_error_count_max = int(limits["rx_error_count"])
        self._stop_ramp_max_s = stop_ramp_max_s
        self._stop_started_s: float | None = None
        self._now_s = -math.inf  # the newest time given to the core
        self._stats = CycleStats()
        self._last_sent_command: InverterCommand | None = None
        self._reported_episodes = 0  # bus fault episodes a sent GW_Diagnostics reported
        # The latest command and bus-error diagnostics handed out, with what to restore
        # if the shell reports that the bus refused them.
        self._pending_command: tuple[can.Message, InverterCommand | None] | None = None
        self._pending_diag: tuple[can.Message, int] | None = None
        self.counters = NodeCounters()
        self.last_output: CoreOutput | None = None
        # The latest ESP request that passed the codec and the counter check, as the ESP
        # sent it (before supervision merges or drops it): for telemetry and logs.
        self.last_request: AsrRequest | None = None

    # --- state ----------------------------------------------------------------------

    @property
    def stopping(self) -> bool:
        """The graceful stop has begun."""
        return self._stop_started_s is not None

    @property
    def stop_started_s(self) -> float | None:
        """When the graceful stop began (s), None before."""
        return self._stop_started_s

    @property
    def now_s(self) -> float:
        """The newest time the core has been given (s; -inf before the first call)."""
        return self._now_s

    # --- inputs ---------------------------------------------------------------------

    def on_message(self, msg: can.Message, now_s: float) -> NodeStep:
        """Receive one frame at its receive time ``now_s`` (s); return what to send now."""
        counters = self.counters
        if (msg.is_extended_id or msg.is_error_frame
                or msg.arbitration_id not in self.accepted_ids):
            counters.rx_ignored += 1
            return NodeStep((), None, None, (), self._now_s)
        now_s = self._advance(now_s)
        counters.rx_frames += 1
        result = self._rx.receive(msg)
        rejected = None
        received = None
        if isinstance(result, DecodeError):
            rejected = result
            counters.rx_errors += 1
            counters.rx_rejected[result.kind] = counters.rx_rejected.get(result.kind, 0) + 1
        else:
            received = result
            if type(result.frame) is AsrRequest:
                self.last_request = result.frame
        if self.ysc is not None and self.ysc.record(result, now_s):
            # read at the next cycle
            return NodeStep((), None, rejected, (), now_s, received=received)
        out = self.core.on_frame(result, now_s)
        if out is None or self._stop_started_s is not None:
            # While stopping, the cycle's shutdown ramp is authoritative.
            return NodeStep((), out, rejected, (), now_s, received=received)
        self.last_output = out
        last_sent = self._last_sent_command
        if last_sent is not None and (out.inverter_command == last_sent
                                      or self._codec.same_on_wire(out.inverter_command,
                                                                  last_sent)):
            # Nothing new for the inverter. Compared as sent, not as computed: float noise
            # of the receive times (a log's rounded stamps) must not decide an event send.
            return NodeStep((), out, rejected, (), now_s, received=received)
        limit = self._event_limits.get(result.message_name or "")
        if limit is not None and not limit.take(now_s):
            counters.event_sends_limited += 1
            return NodeStep((), out, rejected, (), now_s, received=received)
        counters.event_sends += 1
        frames: list[can.Message] = []
        failures: list[EncodeFailure] = []
        self._emit_command(out.inverter_command, frames, failures)
        return NodeStep(tuple(frames), out, rejected, tuple(failures), now_s,
                        received=received)

    def cycle(self, now_s: float, index: int, shell: ShellStatus = NO_SHELL) -> NodeStep:
        """Run cycle ``index`` of the grid at ``now_s`` (s); return its frames.

        ``index`` is the cycle's grid index (it jumps over cycles the scheduler skipped);
        ``shell`` is what the shell knows for GW_Diagnostics. While the graceful stop runs,
        the cycle is a step of the core's shutdown ramp.
        """
        now_s = self._advance(now_s)
        self.counters.cycles += 1
        self._stats.record(shell.wake_s if shell.wake_s is not None else now_s)
        final = False
        ysc = self.ysc
        ysc_events: tuple[CoreEvent, ...] = ()
        if ysc is not None:
            last = self.last_output
            step = ysc.step(now_s, last.diagnostics.driver_demand_nm if last else None)
            self.core.set_yaw_ceiling(step.torque_ceiling_nm)
            ysc_events = step.events
        if self._stop_started_s is None:
            out = self.core.tick(now_s)
            diag = False
        else:
            out = self.core.shutdown(now_s)
            final = out.safe_to_stop or now_s - self._stop_started_s >= self._stop_ramp_max_s
            diag = final  # the last cycle also sends the diagnostics
        if ysc_events:  # the yaw controller's interventions go with the core's events
            out = dataclasses.replace(out, events=out.events + ysc_events)
        self.last_output = out
        frames, failures = self._cycle_frames(out, index, diag=diag, shell=shell)
        return NodeStep(frames, out, None, failures, now_s, final=final)

    def request_stop(self, now_s: float) -> bool:
        """Begin the graceful stop at ``now_s`` (s); False when it had begun already."""
        if self._stop_started_s is not None:
            return False
        self._stop_started_s = now_s
        return True

    def send_failed(self, msg: can.Message) -> None:
        """Record that the bus refused ``msg``, a frame of the last step: it was not sent.

        A command that was not sent does not count as the last one sent (the next change
        goes out again), and a diagnostics frame that did not go out has not reported the
        bus fault.
        """
        pending_command = self._pending_command
        if pending_command is not None and pending_command[0] is msg:
            self._last_sent_command = pending_command[1]
            self._pending_command = None
        pending_diag = self._pending_diag
        if pending_diag is not None and pending_diag[0] is msg:
            self._reported_episodes = pending_diag[1]
            self._pending_diag = None

    # --- sending --------------------------------------------------------------------

    def _advance(self, now_s: float) -> float:
        # The core's time never runs backwards: an older time is the newest one seen.
        self._now_s = max(self._now_s, now_s)
        return self._now_s

    def _cycle_frames(self, out: CoreOutput, index: int, *, diag: bool = False,
                      shell: ShellStatus = NO_SHELL,
                      ) -> tuple[tuple[can.Message, ...], tuple[EncodeFailure, ...]]:
        """Encode the frames of cycle ``index`` for ``out``; ``diag`` forces GW_Diagnostics."""
        frames: list[can.Message] = []
        failures: list[EncodeFailure] = []
        self._emit_command(out.inverter_command, frames, failures)
        self._emit(out.torque_feedback, frames, failures)
        self._emit(out.torque_limits, frames, failures)
        if self.ysc is not None:
            # While stopping no brake torque is requested: the gateway is going away, and
            # a request it can no longer refresh must not be the ESP's last word.
            last = self.ysc.last
            self._emit(last.brake_request if last is not None and self._stop_started_s is None
                       else INACTIVE_BRAKE_REQUEST, frames, failures)
        # On its own grid of cycle indices: when the scheduler skips the cycle a diagnostics
        # frame was due in, it goes out in the next cycle run instead of one period later.
        if diag or index >= self._next_diag_index:
            frame = self._diagnostics(out, shell)
            msg = self._emit(frame, frames, failures)
            if msg is not None and frame.faults.bus_error:
                self._pending_diag = (msg, self._reported_episodes)
                self._reported_episodes = max(self._reported_episodes, shell.bus_episodes)
            self._next_diag_index = (index // self._diag_every + 1) * self._diag_every
        return tuple(frames), tuple(failures)

    def _diagnostics(self, out: CoreOutput, shell: ShellStatus) -> GatewayDiagnostics:
        # A bus fault episode is usually over by the time a frame can go out again, so an
        # episode is reported until a diagnostics frame that says so has been sent.
        bus_error = (out.faults.bus_error or shell.bus_error
                     or shell.bus_episodes > self._reported_episodes)
        faults = (out.faults if bus_error == out.faults.bus_error
                  else dataclasses.replace(out.faults, bus_error=bus_error))
        return GatewayDiagnostics(
            state=out.gateway_state,
            faults=faults,
            cycle_time_max_ms=min(self._stats.take_max_ms(), self._cycle_time_max_ms),
            cycle_overruns=min(shell.cycle_overruns, self._overruns_max),
            # The core's count (codec rejections plus its own plausibility rejections) and
            # the error frames the controller reported.
            rx_error_count=min(out.diagnostics.rx_error_count + shell.bus_error_frames,
                               self._rx_error_count_max),
        )

    def _emit_command(self, cmd: InverterCommand, frames: list[can.Message],
                      failures: list[EncodeFailure]) -> None:
        msg = self._emit(cmd, frames, failures)
        if msg is not None:
            self._pending_command = (msg, self._last_sent_command)
            self._last_sent_command = cmd

    def _emit(self, frame: Frame, frames: list[can.Message],
              failures: list[EncodeFailure]) -> can.Message | None:
        try:
            msg = self._tx.encode(frame)
        except EncodeError as exc:
            # Our own output out of the DBC's range is a defect; counted and reported, and
            # the other frames of the cycle still go out.
            self.counters.encode_errors += 1
            failures.append(EncodeFailure(type(frame).__name__, str(exc)))
            return None
        msg.timestamp = self._now_s
        frames.append(msg)
        return msg


class GridEvent(NamedTuple):
    """One call :func:`run_on_grid` made: a received frame (``msg``) or a cycle (its index)."""

    msg: can.Message | None
    cycle: int | None
    step: NodeStep


def run_on_grid(node: GatewayNode, frames: Iterable[tuple[float, can.Message]], *,
                start_s: float | None = None, end_s: float | None = None,
                stop_s: float | None = None) -> Iterator[GridEvent]:
    """Drive ``node`` open loop on timed ``frames`` (receive time s, message), lazily.

    The node's cycles run on its grid, ``start_s + index * node.period_s`` (``start_s``
    defaults to the first frame's time), up to ``end_s`` (default: the newest frame's
    time). A frame received at or before a cycle's time counts for that cycle, as the
    service's pre-cycle drain does. At ``stop_s`` the graceful stop begins; the run then
    ends with its final cycle. Frames are read one at a time, so a log of any length is
    streamed; they are handed over in their given order (an older time is judged at the
    newest the node has seen). The offline simulation and the log replay both use this.
    """
    pending = iter(frames)
    nxt = next(pending, None)
    if start_s is None:
        if nxt is None:
            return
        start_s = nxt[0]
    newest_s = -math.inf
    index = 0
    while True:
        cycle_s = start_s + index * node.period_s
        if end_s is not None and cycle_s > end_s:
            return
        while nxt is not None and nxt[0] <= cycle_s:
            at_s, msg = nxt
            newest_s = max(newest_s, at_s)
            if stop_s is not None and stop_s <= at_s:
                node.request_stop(stop_s)
            yield GridEvent(msg, None, node.on_message(msg, at_s))
            nxt = next(pending, None)
        if end_s is None and nxt is None and cycle_s > newest_s:
            return
        if stop_s is not None and stop_s <= cycle_s:
            node.request_stop(stop_s)
        step = node.cycle(cycle_s, index)
        yield GridEvent(None, index, step)
        if step.final:
            return
        index += 1


def _diagnostics_limits(codec: Codec) -> dict[str, float]:
    """Saturation values of GW_Diagnostics' statistics: the DBC maxima of their signals.

    The raw value above each maximum is the signal's SNA, so a count saturates there.
    """
    message: Any = codec.database.get_message_by_name(codec.message_name(GatewayDiagnostics))
    fields = dict(FRAME_TABLE[GatewayDiagnostics][1])
    out: dict[str, float] = {}
    for name in ("cycle_time_max_ms", "cycle_overruns", "rx_error_count"):
        maximum = message.get_signal_by_name(fields[name]).maximum
        if maximum is None:
            msg = f"the DBC gives {fields[name]} no maximum"
            raise ValueError(msg)
        out[name] = float(maximum)
    return out
