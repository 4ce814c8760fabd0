"""``--compare``: the gateway frames a replay recomputes against those recorded in the log.

A log recorded on the car (or from the simulation) holds the gateway's own output, the
messages the DBC says node ``GW`` sends. The replay recomputes them from the partner
frames; this module diffs the two streams frame by frame and signal by signal.

Pairing: per frame id, recorded and recomputed frames are paired in order, each with
the other stream's next unpaired frame of that id when their send times lie within
half a gateway cycle (:data:`PAIR_WINDOW_S`): the cycle's frames pair with the same
cycle's, an event send with the event send. A frame with no partner in that window is a
divergence of its own (``missing``: recorded but not recomputed; ``extra``: recomputed
but not recorded). Both streams arrive in time order and are paired as they come, so
only a window's worth of frames is held (memory stays flat on a long log).

Signals: every signal of a paired frame is decoded (cantools, physical values) and
compared within a tolerance, by default one LSB (the DBC scale of the signal). Skipped
by default, deliberately: the alive counters and CRCs (a recording that starts mid-run
has the recording gateway's counter history, the replay's counters start at 0, and the
CRC covers the counter; the payload under them is compared signal by signal), and
GW_Diagnostics' ``CycleTimeMax`` and ``CycleOverruns`` (the recording machine's
scheduling, which an offline replay cannot know). ``tolerances`` overrides any signal:
a number (in the signal's unit) or None to skip it.

Warm-up: a fresh node starts in INIT while a log may start mid-run, so frames sent
before ``from_s`` are counted as warm-up and not compared (the replay command sets it
to the first cycle the recomputed gateway is out of INIT, or later with ``--settle``).
"""

from __future__ import annotations

import csv
import math
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final, Self

import can

from gateway.core.events import CoreEvent
from gateway.core.gateway_core import CoreOutput
from gateway.node import GatewayNode, cycle_time_s
from gateway.replay.run import Inputs, ReplaySink, ReplayStats, replay
from gateway.wire.codec import Codec
from gateway.wire.frames import GatewayDiagnostics, GatewayState, TorqueFeedback

# The DBC node of the gateway: the messages it sends are what --compare diffs.
GATEWAY_SENDER: Final = "GW"
# Half of the gateway's 10 ms cycle: a frame one cycle away never pairs with another
# cycle's, and a recording's send latency (well under 5 ms on a loaded bus) still pairs.
PAIR_WINDOW_S: Final = 0.005
# Shell measurements of the recording machine, not functions of the frames in the log.
SHELL_SIGNALS: Final = frozenset({"CycleTimeMax", "CycleOverruns"})
# --compare looks this far into the log (s) for the recorded gateway's first cycle, to
# put the replay's grid on the recorded one; the gateway sends every 10 ms.
PHASE_SCAN_S: Final = 1.0
# Floating-point slack on top of a tolerance: two decodes of the same raw value are equal,
# but a tolerance of one LSB must admit a difference of exactly one LSB.
_FLOAT_SLACK: Final = 1e-9

Tolerances = Mapping[str, float | None]  # signal name -> tolerance (signal unit), None: skip

DIVERGENCE_COLUMNS: Final = ("time_s", "recomputed_time_s", "frame", "frame_id", "signal",
                             "recorded", "recomputed", "difference", "tolerance", "kind")


@dataclass(frozen=True, slots=True)
class Divergence:
    """One difference beyond tolerance.

    ``kind``: ``value`` (a signal differs), ``missing`` (recorded, not recomputed),
    ``extra`` (recomputed, not recorded) or ``undecodable`` (a recorded payload the DBC
    cannot decode). Times in log s; ``time_s`` is the recorded frame's time (the
    recomputed one's for ``extra``). Values are physical, in the signal's unit.
    """

    time_s: float
    recomputed_time_s: float | None
    frame: str
    frame_id: int
    signal: str
    recorded: float | None
    recomputed: float | None
    tolerance: float | None
    kind: str

    @property
    def difference(self) -> float | None:
        """Return recomputed - recorded (signal unit), None when a side is missing."""
        if self.recorded is None or self.recomputed is None:
            return None
        return self.recomputed - self.recorded

    def describe(self) -> str:
        """One line: frame, time, signal and both values."""
        where = f"{self.frame} (0x{self.frame_id:03X}) at {self.time_s:.6f} s"
        if self.kind == "missing":
            return f"{where}: recorded, but the replay sent none within the pairing window"
        if self.kind == "extra":
            return f"{where}: the replay sent one, the log has none within the pairing window"
        if self.kind == "undecodable":
            return f"{where}: the recorded payload does not decode: {self.signal}"
        return (f"{where}: {self.signal} recorded {self.recorded:g}, recomputed "
                f"{self.recomputed:g} (tolerance {self.tolerance:g})")


@dataclass
class CompareResult:
    """What a comparison found (see :class:`FrameComparer`)."""

    divergences: int = 0  # count of all divergences beyond tolerance
    first: Divergence | None = None
    paired: int = 0  # frame pairs compared signal by signal
    recorded: int = 0  # recorded gateway frames seen
    recomputed: int = 0  # recomputed gateway frames seen
    warmup: int = 0  # frames (either side) before from_s, not compared
    per_signal: Counter[str] = field(default_factory=Counter)  # divergences per FRAME.SIGNAL

    @property
    def passed(self) -> bool:
        """No divergence beyond tolerance."""
        return self.divergences == 0


def gateway_frame_ids(codec: Codec) -> frozenset[int]:
    """Return the ids of the messages the DBC has node ``GW`` send."""
    return frozenset(m.frame_id for m in codec.database.messages
                     if GATEWAY_SENDER in m.senders)


def default_tolerances(codec: Codec) -> dict[str, float | None]:
    """One LSB (the DBC scale) per gateway signal; None (skip) for counters, CRCs, shell."""
    out: dict[str, float | None] = {}
    for message in codec.database.messages:
        if GATEWAY_SENDER not in message.senders:
            continue
        for sig in message.signals:
            skip = (sig.name.endswith(("_CRC", "_Counter")) or sig.name in SHELL_SIGNALS)
            out[sig.name] = None if skip else float(sig.scale)
    return out


def parse_tolerances(items: Iterable[str], codec: Codec) -> dict[str, float | None]:
    """Return the default tolerances with ``SIGNAL=VALUE`` overrides (VALUE: a number or ``skip``).

    :raises ValueError: naming the item for an unknown signal or a bad value
    """
    out = default_tolerances(codec)
    for item in items:
        name, eq, value = item.partition("=")
        name, value = name.strip(), value.strip()
        if not eq or not name or not value:
            msg = f"--tolerance {item!r}: expected SIGNAL=VALUE (a number or skip)"
            raise ValueError(msg)
        if name not in out:
            msg = (f"--tolerance {item!r}: {name!r} is not a signal the gateway sends "
                   f"(e.g. {', '.join(sorted(n for n in out if out[n] is not None)[:4])})")
            raise ValueError(msg)
        if value.lower() == "skip":
            out[name] = None
            continue
        try:
            tol = float(value)
        except ValueError:
            msg = f"--tolerance {item!r}: {value!r} is neither a number nor skip"
            raise ValueError(msg) from None
        if not (math.isfinite(tol) and tol >= 0.0):
            msg = f"--tolerance {item!r}: the tolerance must be a finite number >= 0"
            raise ValueError(msg)
        out[name] = tol
    return out


class FrameComparer:
    """Pair and diff two time-ordered streams of gateway frames as they come.

    Feed :meth:`recorded` and :meth:`recomputed` in the time order of each stream (the
    two may interleave in any way), then :meth:`finish`. ``on_divergence`` gets each
    divergence as it is found. ``from_s`` (log s) starts the comparison; it may be set
    later through :attr:`from_s`, before any frame of that time is final.
    """

    def __init__(self, tolerances: Tolerances, codec: Codec | None = None, *,
                 from_s: float | None = None, window_s: float = PAIR_WINDOW_S,
                 on_divergence: Callable[[Divergence], None] | None = None) -> None:
        self._codec = codec if codec is not None else Codec()
        self._db: Any = self._codec.database
        self._ids = gateway_frame_ids(self._codec)
        self._tolerances = dict(tolerances)
        self.from_s = from_s
        self._window_s = window_s
        self._on_divergence = on_divergence
        self._rec: dict[int, deque[tuple[float, can.Message]]] = {}
        self._new: dict[int, deque[tuple[float, can.Message]]] = {}
        self._rec_mark = -math.inf  # newest recorded time seen
        self._new_mark = -math.inf
        self.result = CompareResult()

    @property
    def frame_ids(self) -> frozenset[int]:
        """The gateway frame ids compared."""
        return self._ids

    def recorded(self, at_s: float, msg: can.Message) -> None:
        """Take a frame of the log at ``at_s`` (s); frames of other senders are ignored."""
        if msg.is_extended_id or msg.is_error_frame or msg.arbitration_id not in self._ids:
            return
        self.result.recorded += 1
        self._rec.setdefault(msg.arbitration_id, deque()).append((at_s, msg))
        self._rec_mark = max(self._rec_mark, at_s)
        self._settle(msg.arbitration_id)

    def recomputed(self, at_s: float, msg: can.Message) -> None:
        """Take a frame the replay's node sent at ``at_s`` (s)."""
        if msg.arbitration_id not in self._ids:
            return
        self.result.recomputed += 1
        self._new.setdefault(msg.arbitration_id, deque()).append((at_s, msg))
        self._new_mark = max(self._new_mark, at_s)
        for frame_id in self._ids:
            self._settle(frame_id)

    def finish(self) -> CompareResult:
        """Pair what is left (both streams have ended) and return the result."""
        self._rec_mark = self._new_mark = math.inf
        for frame_id in self._ids:
            self._settle(frame_id)
        return self.result

    def _settle(self, frame_id: int) -> None:
        rec = self._rec.get(frame_id)
        new = self._new.get(frame_id)
        w = self._window_s
        while rec or new:
            if rec and new:
                (tr, mr), (tn, mn) = rec[0], new[0]
                if abs(tr - tn) <= w:
                    rec.popleft()
                    new.popleft()
                    self._pair(tr, mr, tn, mn)
                elif tr < tn:
                    rec.popleft()  # every later recomputed frame is later still
                    self._alone(tr, mr, recorded=True)
                else:
                    new.popleft()
                    self._alone(tn, mn, recorded=False)
            elif rec:
                tr, mr = rec[0]
                if self._new_mark <= tr + w:
                    return  # a recomputed partner may still come
                rec.popleft()
                self._alone(tr, mr, recorded=True)
            elif new:
                tn, mn = new[0]
                if self._rec_mark <= tn + w:
                    return
                new.popleft()
                self._alone(tn, mn, recorded=False)

    def _warmup(self, at_s: float) -> bool:
        return self.from_s is None or at_s < self.from_s

    def _name(self, frame_id: int) -> str:
        return str(self._db.get_message_by_frame_id(frame_id).name)

    def _pair(self, tr: float, mr: can.Message, tn: float, mn: can.Message) -> None:
        if self._warmup(tr):
            self.result.warmup += 2
            return
        self.result.paired += 1
        frame_id = mr.arbitration_id
        name = self._name(frame_id)
        try:
            rec = self._db.decode_message(frame_id, bytes(mr.data), decode_choices=False)
        except Exception as exc:  # noqa: BLE001 - cantools raises several types on a bad payload
            self._report(Divergence(tr, tn, name, frame_id, f"{type(exc).__name__}: {exc}",
                                    None, None, None, "undecodable"))
            return
        new = self._db.decode_message(frame_id, bytes(mn.data), decode_choices=False)
        for signal, tol in self._tolerances_of(frame_id):
            a, b = float(rec[signal]), float(new[signal])
            if abs(a - b) > tol + _FLOAT_SLACK * max(1.0, abs(a), abs(b)):
                self._report(Divergence(tr, tn, name, frame_id, signal, a, b, tol, "value"))

    def _tolerances_of(self, frame_id: int) -> list[tuple[str, float]]:
        message = self._db.get_message_by_frame_id(frame_id)
        return [(s.name, tol) for s in message.signals
                if (tol := self._tolerances.get(s.name, float(s.scale))) is not None]

    def _alone(self, at_s: float, msg: can.Message, *, recorded: bool) -> None:
        if self._warmup(at_s):
            self.result.warmup += 1
            return
        name = self._name(msg.arbitration_id)
        self._report(Divergence(at_s, None if recorded else at_s, name, msg.arbitration_id,
                                "-", None, None, None, "missing" if recorded else "extra"))

    def _report(self, d: Divergence) -> None:
        result = self.result
        result.divergences += 1
        result.per_signal[f"{d.frame}.{d.signal}" if d.kind == "value" else
                          f"{d.frame} ({d.kind})"] += 1
        if result.first is None:
            result.first = d
        if self._on_divergence is not None:
            self._on_divergence(d)


def compare_frames(recorded: Iterable[tuple[float, can.Message]],
                   recomputed: Iterable[tuple[float, can.Message]],
                   tolerances: Tolerances | None = None, *, codec: Codec | None = None,
                   from_s: float = -math.inf,
                   on_divergence: Callable[[Divergence], None] | None = None,
                   ) -> CompareResult:
    """Diff ``recomputed`` against ``recorded`` gateway frames, each (time s, message).

    Both in time order; frames of other senders in ``recorded`` are ignored.
    ``tolerances`` defaults to :func:`default_tolerances`; frames before ``from_s`` (s)
    are warm-up. Returns the count of divergences, the first, and the counts.
    """
    codec = codec if codec is not None else Codec()
    tols = default_tolerances(codec) if tolerances is None else tolerances
    comparer = FrameComparer(tols, codec, from_s=from_s, on_divergence=on_divergence)
    for at_s, msg in recorded:
        comparer.recorded(at_s, msg)
    for at_s, msg in recomputed:
        comparer.recomputed(at_s, msg)
    return comparer.finish()


class DivergenceWriter:
    """``divergences.csv``: one row per divergence, columns :data:`DIVERGENCE_COLUMNS`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] = path.open("w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._file)
        self._csv.writerow(DIVERGENCE_COLUMNS)

    def __call__(self, d: Divergence) -> None:
        """Write one divergence."""
        def cell(v: float | None) -> str | float:
            return "" if v is None else v

        self._csv.writerow([d.time_s, cell(d.recomputed_time_s), d.frame,
                            f"0x{d.frame_id:03X}", d.signal, cell(d.recorded),
                            cell(d.recomputed), cell(d.difference), cell(d.tolerance), d.kind])

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._file.close()


@dataclass(frozen=True, slots=True)
class RecordedIntervention:
    """An intervention the recorded gateway acknowledged (times in log s, peak in Nm)."""

    name: str
    start_s: float
    end_s: float | None
    duration_s: float
    peak_nm: float


class RecordedInterventions:
    """Interventions of the recorded gateway, from its frames, as the core reports its own.

    An intervention runs while the recorded GW_TorqueFeedback acknowledges ASR (or MSR).
    It starts (ends) at the first GW_InverterCommand since the feedback frame before the
    one that begins (ends) the acknowledge: the event send that reacted to the request,
    or that cycle's own command, as the core times its episodes by the frame. Its peak
    is the largest reduction (ASR: driver demand minus command) or increase (MSR: command
    minus demand) while it runs, from the latest recorded VCU_Demand and
    GW_InverterCommand, oriented by the drive direction (reverse flips both).
    """

    def __init__(self, codec: Codec | None = None) -> None:
        codec = codec if codec is not None else Codec()
        self._db: Any = codec.database
        self._ids = {self._db.get_message_by_name(n).frame_id: n for n in
                     ("VCU_Demand", "GW_InverterCommand", "GW_TorqueFeedback")}
        self._demand_nm: float | None = None
        self._sign = 1.0
        self._command_nm: float | None = None
        self._command_since_s: float | None = None  # first command after the last feedback
        self._open: tuple[str, float, float] | None = None  # name, start s, peak Nm
        self._last_s: float | None = None
        self.interventions: list[RecordedIntervention] = []

    def on_frame(self, at_s: float, msg: can.Message) -> None:
        """Take one recorded frame at ``at_s`` (s); other ids are ignored."""
        name = self._ids.get(msg.arbitration_id)
        if name is None or msg.is_extended_id or msg.is_error_frame:
            return
        try:
            values = self._db.decode_message(msg.arbitration_id, bytes(msg.data),
                                             decode_choices=False)
        except Exception:  # noqa: BLE001 - a bad payload is counted by the diff, not here
            return
        if name == "VCU_Demand":
            self._demand_nm = float(values["DriverTorqueDemand"])
            reverse = 2  # DriveDirection: 0 neutral, 1 forward, 2 reverse
            self._sign = -1.0 if int(values["DriveDirection"]) == reverse else 1.0
        elif name == "GW_InverterCommand":
            self._command_nm = float(values["TorqueCommand"])
            if self._command_since_s is None:
                self._command_since_s = at_s
        else:
            self._last_s = at_s
            asr, msr = bool(values["ASR_Ack"]), bool(values["MSR_Ack"])
            since = self._command_since_s
            self._command_since_s = None
            self._feedback(at_s if since is None else since, "asr" if asr else (
                "msr" if msr else None))

    def _feedback(self, at_s: float, kind: str | None) -> None:
        current = self._open
        if current is not None and current[0] != kind:
            self.interventions.append(RecordedIntervention(
                current[0], current[1], at_s, at_s - current[1], current[2]))
            current = None
        if kind is not None:
            delta = 0.0
            if self._demand_nm is not None and self._command_nm is not None:
                demand, command = self._sign * self._demand_nm, self._sign * self._command_nm
                delta = demand - command if kind == "asr" else command - demand
            if current is None:
                current = (kind, at_s, max(delta, 0.0))
            elif delta > current[2]:
                current = (kind, current[1], delta)
        self._open = current

    def finish(self) -> list[RecordedIntervention]:
        """Close an intervention still running at the end of the log; return them all."""
        if self._open is not None:
            name, start_s, peak = self._open
            end = self._last_s if self._last_s is not None else start_s
            self.interventions.append(RecordedIntervention(name, start_s, None,
                                                           end - start_s, peak))
            self._open = None
        return self.interventions


@dataclass(frozen=True, slots=True)
class InterventionSummary:
    """An intervention as the comparison table shows it (either side)."""

    name: str
    start_s: float
    duration_s: float
    peak_nm: float  # NaN: not known (still running at the end of a replay)


def intervention_table(recorded: list[InterventionSummary],
                       new: list[InterventionSummary]) -> str:
    """Render the recorded-vs-new table: counts per kind, then each intervention side by side.

    Interventions are paired by kind in order; one side's extra ones show ``-`` on the
    other side.
    """
    rows: list[tuple[str, str, str]] = []
    for kind in ("asr", "msr"):
        a = [i for i in recorded if i.name == kind]
        b = [i for i in new if i.name == kind]
        rows.append((f"{kind} interventions", str(len(a)), str(len(b))))
        for k in range(max(len(a), len(b))):
            ra = a[k] if k < len(a) else None
            rb = b[k] if k < len(b) else None

            def fmt(i: InterventionSummary | None, what: str) -> str:
                if i is None:
                    return "-"
                value = {"start": i.start_s, "duration": i.duration_s, "peak": i.peak_nm}[what]
                return "?" if math.isnan(value) else f"{value:.{1 if what == 'peak' else 3}f}"

            label = "reduction" if kind == "asr" else "increase"
            rows.append((f"  {kind} #{k + 1} start s", fmt(ra, "start"), fmt(rb, "start")))
            rows.append((f"  {kind} #{k + 1} duration s", fmt(ra, "duration"),
                         fmt(rb, "duration")))
            rows.append((f"  {kind} #{k + 1} peak {label} Nm", fmt(ra, "peak"),
                         fmt(rb, "peak")))
    width = max(len(r[0]) for r in rows)
    lines = [f"{'':{width}}  {'recorded':>10}  {'new':>10}"]
    lines.extend(f"{label:{width}}  {a:>10}  {b:>10}" for label, a, b in rows)
    return "\n".join(lines)


class CompareSink:
    """A replay sink passing everything on to ``sink``, the node's frames to ``comparer``.

    Sets the comparer's start (:attr:`FrameComparer.from_s`) at the first cycle the node
    is out of INIT and at least ``settle_s`` (s) after the first cycle.
    """

    def __init__(self, sink: ReplaySink, comparer: FrameComparer, settle_s: float = 0.0) -> None:
        self.sink = sink
        self.comparer = comparer
        self._settle_s = settle_s
        self._first_cycle_s: float | None = None

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        """Pass the cycle on; start the comparison once the node is out of INIT."""
        self.sink.on_cycle(now_s, index, inputs, out)
        if self._first_cycle_s is None:
            self._first_cycle_s = now_s
        if (self.comparer.from_s is None and out.gateway_state is not GatewayState.INIT
                and now_s >= self._first_cycle_s + self._settle_s):
            self.comparer.from_s = now_s

    def on_event(self, event: CoreEvent) -> None:
        """Pass the event on."""
        self.sink.on_event(event)

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        """Pass the frame on and to the comparer."""
        self.sink.on_sent(now_s, msg)
        self.comparer.recomputed(now_s, msg)


def recorded_grid_start(messages: Iterator[can.Message], codec: Codec, period_s: float,
                        channel: str | None = None,
                        ) -> tuple[Iterator[can.Message], float | None]:
    """Find the recorded gateway's cycle phase; return the messages (none lost) and a start.

    Looks up to :data:`PHASE_SCAN_S` of log time for the first recorded
    GW_TorqueFeedback (sent in every cycle and only there) and GW_Diagnostics. The start
    (s) is the feedback frame's time minus whole periods (``period_s``, s): the last such
    grid point at or before the first frame, moved back by whole periods (less than one
    diagnostics period) so that the replay's diagnostics, sent from its first cycle on
    their own grid, fall in the same cycles as the recorded ones. None when the scan
    found no feedback frame (the grid then starts at the first frame).
    """
    feedback_id = codec.frame_id(TorqueFeedback)
    diag_id = codec.frame_id(GatewayDiagnostics)
    diag_every = max(1, round(cycle_time_s(codec, GatewayDiagnostics) / period_s))
    buffered: list[can.Message] = []
    feedback_s: float | None = None
    diag_s: float | None = None
    for msg in messages:
        buffered.append(msg)
        at_s = float(msg.timestamp)
        if at_s - float(buffered[0].timestamp) > PHASE_SCAN_S:
            break
        if msg.is_extended_id or not (channel is None or msg.channel is None
                                      or str(msg.channel) == channel):
            continue
        if msg.arbitration_id == feedback_id and feedback_s is None:
            feedback_s = at_s
        elif msg.arbitration_id == diag_id and diag_s is None:
            diag_s = at_s
        if feedback_s is not None and diag_s is not None:
            break
    if feedback_s is None:
        return chain(buffered, messages), None
    first_s = float(buffered[0].timestamp)
    # A hair of slack: a recorded phase equal to the first frame's time stays it.
    start_s = feedback_s - math.ceil((feedback_s - first_s) / period_s - 1e-9) * period_s
    if diag_s is not None:
        start_s -= (round((diag_s - start_s) / period_s) % diag_every) * period_s
    return chain(buffered, messages), start_s


def replay_compared(node: GatewayNode, messages: Iterable[can.Message], sink: ReplaySink,
                    tolerances: Tolerances | None = None, *, codec: Codec | None = None,
                    channel: str | None = None, settle_s: float = 0.0,
                    on_divergence: Callable[[Divergence], None] | None = None,
                    ) -> tuple[ReplayStats, CompareResult, list[RecordedIntervention]]:
    """Replay ``messages`` through ``node`` into ``sink`` and diff its gateway frames.

    The grid is put on the recorded gateway's (:func:`recorded_grid_start`); the
    comparison starts at the first cycle out of INIT, ``settle_s`` (s) after the first
    cycle at the earliest. Returns the replay's counts, the comparison and the recorded
    gateway's interventions.
    """
    codec = codec if codec is not None else Codec()
    tols = default_tolerances(codec) if tolerances is None else tolerances
    comparer = FrameComparer(tols, codec, on_divergence=on_divergence)
    recorded_iv = RecordedInterventions(codec)

    def tap(msg: can.Message) -> None:
        comparer.recorded(float(msg.timestamp), msg)
        recorded_iv.on_frame(float(msg.timestamp), msg)

    stream, start_s = recorded_grid_start(iter(messages), codec, node.period_s, channel)
    stats = replay(node, stream, CompareSink(sink, comparer, settle_s), channel=channel,
                   start_s=start_s, tap=tap)
    if stats.truncated is None:
        stats.truncated = getattr(messages, "truncated", None)
    return stats, comparer.finish(), recorded_iv.finish()
