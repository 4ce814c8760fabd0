"""Stream a recorded CAN log through :class:`~gateway.node.GatewayNode` in log time.

The loop is the open-loop form of the service's bridge: each frame goes to
:meth:`GatewayNode.on_message` at its recorded timestamp, and the node's cycles run on
its own grid, ``first frame time + index * node.period_s``. A frame stamped at or before
a cycle's time counts for that cycle (as the service's pre-cycle drain does), and the
last cycle is the last grid point at or before the last frame: the node's own
:func:`~gateway.node.run_on_grid`, which the offline simulation uses too, over a stream
(the log is read one message at a time and never held in memory).

Formats: whatever python-can reads, chosen by the suffix (``.log`` candump ``-L``,
``.asc``, ``.blf``, ``.trc``, ``.csv``, ``.db``, ``.mf4``; ``NAME.SUFFIX.gz`` for a
gzip-compressed log of a suffix python-can can decompress) or by ``fmt``.

Channels: by default every frame counts, whatever its channel (a log of one bus).
``channel`` keeps the frames recorded on that channel (compared as text: ``vcan0`` for
candump, the reader's channel number for ASC and BLF) and frames with no channel in
the log (python-can's CSV and SQLite formats do not record one).
"""

from __future__ import annotations

import gzip
import importlib.util
import io
import math
from collections import Counter
from collections.abc import Callable, Generator, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final, Protocol

import can

from gateway.core.events import CoreEvent
from gateway.core.gateway_core import CoreOutput
from gateway.core.ysc.generic import YscStep
from gateway.node import GatewayNode, NodeStep, run_on_grid
from gateway.wire.frames import AsrRequest, InverterStatus, VcuDemand

# Format name -> python-can reader; the names are the suffixes without the dot.
READERS: Final[dict[str, Callable[..., Any]]] = {
    "log": can.CanutilsLogReader,
    "asc": can.ASCReader,
    "blf": can.BLFReader,
    "trc": can.TRCReader,
    "csv": can.CSVReader,
    "db": can.SqliteReader,
    "mf4": can.MF4Reader,
}
# How the messages name each format.
FORMAT_LABELS: Final[dict[str, str]] = {
    "log": "candump", "asc": "ASC", "blf": "BLF", "trc": "TRC", "csv": "CSV",
    "db": "SQLite", "mf4": "MF4",
}
# Formats python-can reads from a text stream; the others from a binary one. SQLite needs
# a real file, and MF4 is read by asammdf from a file: neither from a gzip stream.
_TEXT_FORMATS: Final = frozenset({"log", "asc", "trc", "csv"})
_BINARY_FORMATS: Final = frozenset({"blf"})
# How each binary format's file begins: checked before its reader opens the file, since
# a reader that fails on a foreign file may leave it open (MF4) or say little (SQLite).
_MAGIC: Final[dict[str, tuple[bytes, ...]]] = {
    "blf": (b"LOGG",),
    "mf4": (b"MDF     ", b"UnFinMF "),  # finished, and not finalised by its writer
    "db": (b"SQLite format 3\x00",),
}


class ReplayError(Exception):
    """A log that cannot be replayed; the message is one line naming the file."""


class ReplaySink(Protocol):
    """Where the replay loop puts what it sees; :mod:`gateway.replay.outputs` writes it."""

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        """Take one cycle of the node, run at ``now_s`` (s) with ``out``."""

    def on_event(self, event: CoreEvent) -> None:
        """Take an event the core reported."""

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        """Take a frame the node sent at ``now_s`` (s)."""


@dataclass
class Inputs:
    """The latest valid partner frames the gateway received (None: none yet)."""

    asr: AsrRequest | None = None
    vcu: VcuDemand | None = None
    inverter: InverterStatus | None = None
    # The generic yaw controller's step of this cycle (ysc.mode = "generic"; else None).
    ysc: YscStep | None = None


@dataclass
class ReplayStats:
    """What the replay counted (times in log seconds)."""

    frames_read: int = 0  # every message the reader returned
    other_channel: int = 0  # dropped by the channel selection
    channels: Counter[str] = field(default_factory=Counter)  # frames per recorded channel
    accepted: int = 0  # handed to the node and accepted by it (its ids)
    not_accepted: Counter[int] = field(default_factory=Counter)  # per CAN id
    rejected: Counter[tuple[str, str]] = field(default_factory=Counter)  # (message, reason)
    encode_failures: int = 0
    backwards: int = 0  # frames stamped before the frame before them
    cycles: int = 0
    first_s: float | None = None
    last_s: float | None = None
    truncated: str | None = None  # the log ended early: where (see LogMessages.truncated)


def log_format(path: Path, fmt: str | None = None) -> str:
    """Return the format (a key of :data:`READERS`) of ``path``: ``fmt``, else its suffix.

    :raises ReplayError: for a suffix python-can does not read
    """
    if fmt is not None:
        if fmt not in READERS:
            msg = f"{path}: unknown format {fmt!r} (one of {', '.join(READERS)})"
            raise ReplayError(msg)
        return fmt
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    name = suffixes[-1].lstrip(".") if suffixes else ""
    if name not in READERS:
        msg = (f"{path}: unknown log format {''.join(path.suffixes) or '(no suffix)'!r}; "
               f"give --format ({', '.join(READERS)})")
        raise ReplayError(msg)
    return name


# A forward jump between two frames longer than this (s) is taken for a wrong timestamp:
# the node would run a cycle per 10 ms of it (an epoch stamp after relative ones would be
# 10^11 cycles). An hour is longer than any pause within one recording.
MAX_GAP_S: Final = 3600.0


class LogMessages(Iterator[can.Message]):
    """The messages of one log, read lazily; what :func:`open_log` returns.

    Beyond the iteration: :attr:`records` read so far, :meth:`fraction` of the file read
    (for a progress bar; None where the reader does not tell), and :attr:`truncated`,
    set when the log ended early (a gzip stream cut short, a last line cut mid-line, a
    BLF shorter than its header says): one line saying where, the messages read up to
    there stand.
    """

    def __init__(self, path: Path, name: str, reader: Any, *,
                 position: Callable[[], int] | None, lines: _Lines | None,
                 max_gap_s: float) -> None:
        self.path = path
        self.format = name
        self.records = 0
        self.truncated: str | None = None
        self._cut_at: str | None = None
        self._reader = reader
        self._position = position
        self._lines = lines
        self._size = path.stat().st_size
        self._max_gap_s = max_gap_s
        self._last_s: float | None = None
        self._it = self._messages()

    def __next__(self) -> can.Message:
        return next(self._it)

    def __iter__(self) -> Iterator[can.Message]:
        # The generator itself: a for loop over the log then skips __next__ per frame.
        return self._it

    def fraction(self) -> float | None:
        """Share of the file read so far (0..1), None when the reader does not tell."""
        if self._position is None or self._size <= 0:
            return None
        try:
            return min(1.0, self._position() / self._size)
        except (OSError, ValueError):  # a closed file at the end
            return 1.0

    def where(self) -> str:
        """Say where the record read last is: its line for text logs, else its number."""
        if self._lines is not None:
            return f"line {self._lines.number}"
        return f"record {self.records + 1}"

    def _fail(self, what: str) -> ReplayError:
        label = FORMAT_LABELS[self.format]
        return ReplayError(f"{self.path}: corrupt {label} log at {self.where()} "
                           f"(after {self.records} good records): {what}")

    def _messages(self) -> Iterator[can.Message]:
        max_gap_s = self._max_gap_s
        last_s = self._last_s
        isfinite = math.isfinite
        with self._reader:
            it = iter(self._reader)
            while True:
                try:
                    msg = next(it)
                except StopIteration:
                    break
                except EOFError:
                    # The compressed stream ended before its end marker: cut short.
                    self._truncate("the compressed stream ends early")
                    break
                except ReplayError:
                    raise
                except Exception as exc:  # noqa: BLE001 - a corrupt record raises whatever its parser hits
                    raise self._fail(_reason(exc)) from None
                # What _check_time checks, inline for the usual record: this loop runs for
                # every record of the log.
                at_s = float(msg.timestamp)
                if last_s is not None and isfinite(at_s) and at_s - last_s <= max_gap_s:
                    if at_s > last_s:
                        last_s = self._last_s = at_s
                else:
                    self._check_time(msg)  # the first record, and those it may refuse
                    last_s = self._last_s
                self.records += 1
                yield msg
            if self._lines is not None and self._lines.cut is not None:
                self._truncate(self._lines.cut)
            self._check_blf_size()
        if self.records == 0:
            if self._cut_at is not None:
                raise ReplayError(f"{self.path}: truncated log: {self._cut_at}, before its "
                                  "first frame")
            raise ReplayError(f"{self.path}: no CAN frames in the log")

    def _check_time(self, msg: can.Message) -> None:
        at_s = float(msg.timestamp)
        if not math.isfinite(at_s):
            raise self._fail(f"timestamp {msg.timestamp!r} is not a finite number")
        last = self._last_s
        if last is not None and at_s - last > self._max_gap_s:
            raise self._fail(
                f"the timestamp jumps {at_s - last:.6g} s forward (from {last:.6f} to "
                f"{at_s:.6f} s), more than the {self._max_gap_s:g} s a recording pauses: "
                "a wrong timestamp")
        self._last_s = at_s if last is None else max(last, at_s)

    def _check_blf_size(self) -> None:
        # A BLF cut mid-object reads as a shorter log: python-can stops at the cut without
        # a word. The header gives the file's size (0 from a writer that never finished).
        expected = getattr(self._reader, "file_size", 0) if self.format == "blf" else 0
        if expected and self.path.suffix.lower() != ".gz" and self._size < expected:
            self._truncate(f"the file has {self._size} bytes, its header gives {expected}")

    def _truncate(self, where: str) -> None:
        self._cut_at = where
        last = "" if self._last_s is None else f", last frame at {self._last_s:.6f} s"
        self.truncated = (f"{self.path}: truncated log: {where}; the results cover the "
                          f"{self.records} records read{last}")


class _ByteStream(Protocol):
    """What the readers below need of a file: the methods a plain and a gzip file share."""

    def read(self, size: int = -1, /) -> bytes: ...
    def readline(self, size: int = -1, /) -> bytes: ...
    def tell(self) -> int: ...
    def close(self) -> None: ...


class _Lines:
    """A text log's lines, from its bytes: counts them and holds back a cut last line.

    python-can's text readers only iterate their file. Reading bytes keeps the position
    for the progress bar and the line number for errors; a last line without its newline
    (the file was cut mid-line) is not handed on (the reader would take a cut payload
    for a short frame) and is reported in :attr:`cut`.
    """

    def __init__(self, raw: _ByteStream, path: Path, name: str) -> None:
        self._raw = raw
        self._path = path
        self._format = name
        self.number = 0  # of the line handed out last
        self.cut: str | None = None
        self._gen = self._lines()

    def __iter__(self) -> Iterator[str]:
        # The generator itself: the readers' for loops then resume it instead of calling
        # __next__ per line (python-can's CSV reader takes its header with next()).
        return self._gen

    def __next__(self) -> str:
        return next(self._gen)

    def _lines(self) -> Iterator[str]:
        readline = self._raw.readline
        while data := readline():
            self.number += 1
            if not data.endswith(b"\n"):
                self.cut = (f"line {self.number} is cut off ({len(data)} bytes without its "
                            "newline)")
                return
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError as exc:
                msg = (f"{self._path}: line {self.number} is not text (byte {exc.start} of "
                       f"the line: {exc.reason}); a binary log named as "
                       f"{FORMAT_LABELS[self._format]}? Give --format")
                raise ReplayError(msg) from None
            yield text[:-2] + "\n" if text.endswith("\r\n") else text

    def close(self) -> None:
        """Close the file."""
        self._raw.close()


def open_log(path: Path, fmt: str | None = None, *,
             max_gap_s: float = MAX_GAP_S) -> LogMessages:
    """Iterate the messages of the log at ``path`` lazily, in file order.

    ``fmt`` overrides the suffix. Every failure of the file or the reader is a
    :class:`ReplayError` with one line naming the file and the line (text formats) or
    record it failed at: a corrupt record, a timestamp that is not a number or jumps more
    than ``max_gap_s`` (s) forward. A log that ends early is not an error: see
    :attr:`LogMessages.truncated`.
    """
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayError(f"{path}: is a directory, not a log file")
    if path.stat().st_size == 0:
        raise ReplayError(f"{path}: empty file")
    name = log_format(path, fmt)
    if name in _MAGIC and path.suffix.lower() != ".gz":
        with path.open("rb") as f:
            head = f.read(max(len(m) for m in _MAGIC[name]))
        if not head.startswith(_MAGIC[name]):
            msg = (f"{path}: not a {FORMAT_LABELS[name]} file (it begins with {head[:8]!r}, "
                   f"not {_MAGIC[name][0]!r}); another format? Give --format")
            raise ReplayError(msg)
    if name == "mf4" and importlib.util.find_spec("asammdf") is None:
        msg = f"{path}: reading MF4 needs asammdf: pip install 'asr-gateway[logs]'"
        raise ReplayError(msg)
    gz = path.suffix.lower() == ".gz"
    if gz and name not in _TEXT_FORMATS | _BINARY_FORMATS:
        raise ReplayError(f"{path}: python-can cannot read a gzip-compressed {name} log")
    return _open_reader(path, name, gz=gz, max_gap_s=max_gap_s)


def _open_reader(path: Path, name: str, *, gz: bool, max_gap_s: float) -> LogMessages:
    raw: _ByteStream | None = None
    lines: _Lines | None = None
    position: Callable[[], int] | None = None
    try:
        if name in _TEXT_FORMATS | _BINARY_FORMATS:
            disk: IO[bytes] = path.open("rb")
            raw = _Closing(gzip.GzipFile(fileobj=disk, mode="rb"), disk) if gz else disk
            position = disk.tell
            if name in _TEXT_FORMATS:
                lines = _Lines(raw, path, name)
                reader = READERS[name](lines)
            else:
                reader = READERS[name](raw)
        else:
            reader = READERS[name](path)
    except ReplayError:
        if raw is not None:
            raw.close()
        raise
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise anything on a bad header
        if raw is not None:
            raw.close()
        where = f" at line {lines.number}" if lines is not None and lines.number else ""
        msg = f"{path}: cannot open as {FORMAT_LABELS[name]}{where}: {_reason(exc)}"
        raise ReplayError(msg) from None
    return LogMessages(path, name, reader, position=position, lines=lines,
                       max_gap_s=max_gap_s)


class _Closing(io.RawIOBase):
    """A gzip stream that also closes the file under it (GzipFile(fileobj=) leaves it open)."""

    def __init__(self, stream: _ByteStream, disk: _ByteStream) -> None:
        super().__init__()
        self._stream = stream
        self._disk = disk
        self.name = getattr(disk, "name", "")

    def readable(self) -> bool:
        return True

    def readline(self, size: int | None = -1) -> bytes:
        return self._stream.readline(-1 if size is None else size)

    def read(self, size: int | None = -1) -> bytes:
        return self._stream.read(-1 if size is None else size)

    def tell(self) -> int:
        return self._stream.tell()

    def close(self) -> None:
        self._stream.close()
        self._disk.close()
        super().close()


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def replay(node: GatewayNode, messages: Iterable[can.Message], sink: ReplaySink, *,
           channel: str | None = None, start_s: float | None = None,
           tap: Callable[[can.Message], None] | None = None) -> ReplayStats:
    """Feed ``messages`` (timestamps in s) to ``node`` on its grid; report to ``sink``.

    ``channel`` selects one bus (see the module notes). The inputs of each cycle's row are
    the frames the node accepted, as its codec decoded them
    (:attr:`~gateway.node.NodeStep.received`). ``start_s`` (s) places the grid (default: the
    first frame's time; it should not be later than that). ``tap`` sees every frame the
    channel selection kept, in log order, before the node does (``--compare`` takes the
    recorded gateway frames from it). Returns the counts; a frame stamped before its
    predecessor is judged at the newest time the node has seen (the node's rule) and
    counted. When ``messages`` is a :class:`LogMessages` that ended early,
    :attr:`ReplayStats.truncated` says where.
    """
    accepted = node.accepted_ids
    stats = ReplayStats()
    inputs = Inputs()
    on_sent, on_event, on_cycle = sink.on_sent, sink.on_event, sink.on_cycle
    not_accepted, rejected = stats.not_accepted, stats.rejected
    frames = _timed(messages, stats, channel, tap)
    n_accepted = encode_failures = cycles = 0
    # Once per frame and once per cycle: the counts stay in locals until the end.
    for msg, index, step in run_on_grid(node, frames, start_s=start_s):
        now_s = step.now_s
        for sent in step.frames:
            on_sent(now_s, sent)
        output = step.output
        if output is not None:
            for core_event in output.events:
                on_event(core_event)
        encode_failures += len(step.encode_failures)
        if msg is None:
            if output is not None:
                if node.ysc is not None:
                    inputs.ysc = node.ysc.last
                on_cycle(now_s, index or 0, inputs, output)
            cycles += 1
        elif (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame
              or msg.arbitration_id not in accepted):
            not_accepted[msg.arbitration_id] += 1
        else:
            n_accepted += 1
            _take_accepted(step, msg, inputs, rejected)
    frames.close()  # puts its counts into stats, had the grid stopped before the end
    stats.accepted = n_accepted
    stats.encode_failures = encode_failures
    stats.cycles = cycles
    if isinstance(messages, LogMessages):
        stats.truncated = messages.truncated
    return stats


def _timed(messages: Iterable[can.Message], stats: ReplayStats, channel: str | None,
           tap: Callable[[can.Message], None] | None,
           ) -> Generator[tuple[float, can.Message], None, None]:
    """Yield the messages the channel selection keeps with their times (s), counting them.

    The counts go into ``stats`` when the messages end or the generator is closed.
    """
    channels = stats.channels
    frames_read = other_channel = backwards = 0
    first_s: float | None = None
    last_s = 0.0  # the newest time so far, once first_s is set
    try:
        for msg in messages:
            frames_read += 1
            ch = msg.channel
            if ch is not None:
                name = str(ch)
                channels[name] += 1
                if channel is not None and name != channel:
                    other_channel += 1
                    continue
            at_s = float(msg.timestamp)
            if first_s is None:
                first_s = last_s = at_s
            else:
                if at_s < last_s:
                    backwards += 1
                last_s = max(last_s, at_s)
            if tap is not None:
                tap(msg)
            yield at_s, msg
    finally:
        stats.frames_read = frames_read
        stats.other_channel = other_channel
        stats.backwards = backwards
        stats.first_s = first_s
        stats.last_s = None if first_s is None else last_s


def _take_accepted(step: NodeStep, msg: can.Message, inputs: Inputs,
                   rejected: Counter[tuple[str, str]]) -> None:
    """Count the codec's rejection of an accepted frame, or keep the frame as an input."""
    reason = step.rejected
    if reason is not None:
        rejected[(reason.message_name or f"0x{msg.arbitration_id:03X}", reason.kind.name)] += 1
    elif step.received is not None:
        _remember(step.received.frame, inputs)


def _remember(frame: object, inputs: Inputs) -> None:
    """Keep ``frame`` as the latest valid one of its partner, if it is a row's input."""
    if isinstance(frame, AsrRequest):
        inputs.asr = frame
    elif isinstance(frame, VcuDemand):
        inputs.vcu = frame
    elif isinstance(frame, InverterStatus):
        inputs.inverter = frame
