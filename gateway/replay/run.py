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
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

import can

from gateway.core.events import CoreEvent
from gateway.core.gateway_core import CoreOutput
from gateway.node import GatewayNode, run_on_grid
from gateway.wire.codec import Codec
from gateway.wire.decode_result import Decoded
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
# Formats python-can reads from a text stream; the others from a binary one. SQLite needs
# a real file, and MF4 is read by asammdf from a file: neither from a gzip stream.
_TEXT_FORMATS: Final = frozenset({"log", "asc", "trc", "csv"})
_BINARY_FORMATS: Final = frozenset({"blf"})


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


def open_log(path: Path, fmt: str | None = None) -> Iterator[can.Message]:
    """Iterate the messages of the log at ``path`` lazily, in file order.

    ``fmt`` overrides the suffix. Every failure of the file or the reader is a
    :class:`ReplayError` with one line naming the file (and the record it failed at).
    """
    if not path.exists():
        raise ReplayError(f"{path}: no such file")
    if path.is_dir():
        raise ReplayError(f"{path}: is a directory, not a log file")
    if path.stat().st_size == 0:
        raise ReplayError(f"{path}: empty file")
    name = log_format(path, fmt)
    if name == "mf4" and importlib.util.find_spec("asammdf") is None:
        raise ReplayError(f"{path}: reading MF4 needs asammdf (pip install asammdf)")
    gz = path.suffix.lower() == ".gz"
    if gz and name not in _TEXT_FORMATS | _BINARY_FORMATS:
        raise ReplayError(f"{path}: python-can cannot read a gzip-compressed {name} log")
    try:
        if fmt is None:
            reader = can.LogReader(path)
        elif gz:
            stream = gzip.open(path, "rt" if name in _TEXT_FORMATS else "rb")  # noqa: SIM115 - the reader closes it
            reader = READERS[name](stream)
        else:
            reader = READERS[name](path)
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise anything on a bad header
        raise ReplayError(f"{path}: cannot open as {name}: {_reason(exc)}") from None
    return _messages(path, name, reader)


def _messages(path: Path, name: str, reader: Any) -> Iterator[can.Message]:
    count = 0
    with reader:
        it = iter(reader)
        while True:
            try:
                msg = next(it)
            except StopIteration:
                break
            except Exception as exc:  # noqa: BLE001 - a corrupt record raises whatever its parser hits
                msg = (f"{path}: corrupt {name} log at record {count + 1} "
                       f"(after {count} good ones): {_reason(exc)}")
                raise ReplayError(msg) from None
            count += 1
            yield msg
    if count == 0:
        raise ReplayError(f"{path}: no CAN frames in the log")


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def replay(node: GatewayNode, messages: Iterable[can.Message], sink: ReplaySink, *,
           channel: str | None = None, codec: Codec | None = None) -> ReplayStats:
    """Feed ``messages`` (timestamps in s) to ``node`` on its grid; report to ``sink``.

    ``channel`` selects one bus (see the module notes). ``codec`` decodes the accepted
    frames once more, statelessly, for the inputs of each cycle's row (default: the
    project's DBC). Returns the counts; a frame stamped before its predecessor is judged
    at the newest time the node has seen (the node's rule) and counted.
    """
    codec = codec if codec is not None else Codec()
    accepted = node.accepted_ids
    stats = ReplayStats()
    inputs = Inputs()

    def timed() -> Iterator[tuple[float, can.Message]]:
        for msg in messages:
            stats.frames_read += 1
            if msg.channel is not None:
                stats.channels[str(msg.channel)] += 1
            if channel is not None and msg.channel is not None and str(msg.channel) != channel:
                stats.other_channel += 1
                continue
            at_s = float(msg.timestamp)
            if stats.first_s is None:
                stats.first_s = at_s
            elif stats.last_s is not None and at_s < stats.last_s:
                stats.backwards += 1
            stats.last_s = at_s if stats.last_s is None else max(stats.last_s, at_s)
            yield at_s, msg

    for event in run_on_grid(node, timed()):
        step, msg = event.step, event.msg
        for sent in step.frames:
            sink.on_sent(step.now_s, sent)
        if step.output is not None:
            for core_event in step.output.events:
                sink.on_event(core_event)
        stats.encode_failures += len(step.encode_failures)
        if msg is None:
            if step.output is not None:
                sink.on_cycle(step.now_s, event.cycle or 0, inputs, step.output)
            stats.cycles += 1
        elif (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame
              or msg.arbitration_id not in accepted):
            stats.not_accepted[msg.arbitration_id] += 1
        else:
            stats.accepted += 1
            if step.rejected is not None:
                stats.rejected[(step.rejected.message_name or f"0x{msg.arbitration_id:03X}",
                                step.rejected.kind.name)] += 1
            else:
                _remember(codec, msg, inputs)
    return stats


def _remember(codec: Codec, msg: can.Message, inputs: Inputs) -> None:
    decoded = codec.decode(msg)
    if not isinstance(decoded, Decoded):
        return
    frame = decoded.frame
    if isinstance(frame, AsrRequest):
        inputs.asr = frame
    elif isinstance(frame, VcuDemand):
        inputs.vcu = frame
    elif isinstance(frame, InverterStatus):
        inputs.inverter = frame
