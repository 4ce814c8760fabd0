"""Write CAN log files with python-can's writers: one helper for the simulation and the tools.

The format comes from the file's suffix, as :func:`can.Logger` picks its writer:

========== ============================== ===========================================
suffix     writer                         notes
========== ============================== ===========================================
``.log``   candump ``-L`` (CanutilsLog)   channel name as text, ``R``/``T`` direction
``.asc``   Vector ASC                     channel number, Rx/Tx; times relative to the
                                          first frame; a wall-clock ``date`` header
``.blf``   Vector BLF                     channel number, Rx/Tx; times relative
``.trc``   PCAN TRC 2.1                   channel number, Rx/Tx; 1 us resolution
``.csv``   python-can CSV                 no channel, no direction
``.db``    python-can SQLite              no channel, no direction
``.mf4``   ASAM MDF 4.10 (asammdf)        channel number, Rx/Tx
========== ============================== ===========================================

``NAME.SUFFIX.gz`` writes a gzip-compressed log for the formats python-can compresses
(``.log``, ``.asc``, ``.trc``, ``.csv``); ``.blf``, ``.db`` and ``.mf4`` have their own
containers and python-can refuses them.

Two writer settings are made here so that a log of simulated time is a good file:

* MF4 stores its times relative to the file's start time, which python-can takes from
  the wall clock: a log of simulation time (0 s at the start) would hold times of minus
  fifty years. :func:`open_writer` sets the start to the first frame's time instead.
* TRC names the file in its header by its absolute path: this names it by its file name,
  so a log does not carry the directory it was written in.
"""

from __future__ import annotations

import datetime
import time
from pathlib import Path
from types import TracebackType
from typing import Any, Final

import can
from can.io.generic import MessageWriter

__all__ = ["GZIP_FORMATS", "WRITE_FORMATS", "BusLog", "LogFileError", "open_writer",
           "recorded", "write_format"]

# Suffix (without the dot) -> what it is, for --help texts and error messages.
WRITE_FORMATS: Final[dict[str, str]] = {
    "log": "candump -L",
    "asc": "Vector ASC",
    "blf": "Vector BLF",
    "trc": "PCAN TRC",
    "csv": "python-can CSV",
    "db": "python-can SQLite",
    "mf4": "ASAM MDF4 (needs asammdf)",
}
# The formats python-can writes through gzip (NAME.SUFFIX.gz).
GZIP_FORMATS: Final = frozenset({"log", "asc", "trc", "csv"})


class LogFileError(ValueError):
    """A log file name python-can cannot write; the message names the file and the formats."""


def write_format(path: Path) -> str:
    """Return the format (a key of :data:`WRITE_FORMATS`) of ``path`` from its suffix.

    :raises LogFileError: for a suffix python-can does not write, or a ``.gz`` of a format
        it cannot compress
    """
    suffixes = [s.lower() for s in path.suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    if gz:
        suffixes = suffixes[:-1]
    name = suffixes[-1].lstrip(".") if suffixes else ""
    if name not in WRITE_FORMATS:
        known = ", ".join(f".{s}" for s in WRITE_FORMATS)
        msg = (f"{path}: cannot write a CAN log with suffix "
               f"{''.join(path.suffixes) or '(none)'!r}; use one of {known} "
               f"(or .gz after {', '.join(f'.{s}' for s in sorted(GZIP_FORMATS))})")
        raise LogFileError(msg)
    if gz and name not in GZIP_FORMATS:
        msg = (f"{path}: python-can cannot write a gzip-compressed .{name} log; "
               f"compress only {', '.join(f'.{s}' for s in sorted(GZIP_FORMATS))}")
        raise LogFileError(msg)
    return name


def open_writer(path: Path, *, start_s: float | None = None) -> MessageWriter:
    """Open python-can's writer for ``path`` (format from the suffix, see the module notes).

    ``start_s`` (s, the clock of the frames' timestamps) is the log's start: an MF4 file
    stores its times relative to it. None keeps python-can's default (the wall clock).
    An existing file is replaced, in every format (python-can's SQLite writer would add
    to its table).

    :raises LogFileError: for a suffix python-can does not write, or MF4 without asammdf
    :raises OSError: when the file cannot be created
    """
    name = write_format(path)
    if name == "db":
        path.unlink(missing_ok=True)
    try:
        writer = can.Logger(path)
    except NotImplementedError as exc:  # MF4Writer without asammdf
        raise LogFileError(f"{path}: {exc}") from None
    if isinstance(writer, can.TRCWriter):
        # Public attribute, read when the header is written with the first frame.
        writer.filepath = path.name
    if name == "mf4" and start_s is not None:
        _set_mf4_start(writer, start_s)
    return writer


def _set_mf4_start(writer: Any, start_s: float) -> None:
    # python-can has no parameter for it: the start lives in the writer's MDF header and
    # in the offset it subtracts from each timestamp, both set from the wall clock at
    # construction, before any frame. The reader adds the header's start back.
    mdf = getattr(writer, "_mdf", None)
    if mdf is None or not hasattr(writer, "_start_time"):
        return  # a python-can that changed its MF4 writer: its own start still reads back
    mdf.header.start_time = datetime.datetime.fromtimestamp(start_s, tz=datetime.UTC)
    writer._start_time = start_s
    writer.last_timestamp = start_s


# python-can's SqliteWriter writes from a thread in batches of 500 frames, and on stop()
# finishes the batch it is in and drops what is still queued (python-can 4.6). Waiting for
# its queue to empty first keeps every frame. The bound is generous: the thread writes
# about 100,000 frames a second; a log that never drains in it is cut, as before.
_SQLITE_DRAIN_TIMEOUT_S = 60.0
_SQLITE_DRAIN_POLL_S = 0.01


def _drain(writer: can.SqliteWriter) -> None:
    deadline = time.monotonic() + _SQLITE_DRAIN_TIMEOUT_S
    while not writer.buffer.empty() and time.monotonic() < deadline:
        time.sleep(_SQLITE_DRAIN_POLL_S)


def recorded(msg: can.Message, at_s: float, *, channel: str, is_rx: bool) -> can.Message:
    """Return a copy of ``msg`` stamped ``at_s`` (s) on ``channel``, as received or sent.

    A copy, so that recording never changes a message the node or the bus still holds.
    """
    return can.Message(timestamp=at_s, arbitration_id=msg.arbitration_id,
                       is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                       is_error_frame=msg.is_error_frame, channel=channel, dlc=msg.dlc,
                       data=msg.data, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                       error_state_indicator=msg.error_state_indicator, is_rx=is_rx)


class BusLog:
    """A CAN log being written: every frame of one bus, in the order they are recorded.

    The file is created at once (a path that cannot be written fails before a run
    starts) and finished by :meth:`close` or on leaving the ``with`` block. ``start_s``
    (s) is the time the log starts at (see :func:`open_writer`). ``channel`` is the name
    each frame is recorded on (``can0``: candump writes it as is, the numbered formats as
    channel 1, which python-can's readers return as 0).

    :raises LogFileError: for a suffix python-can does not write
    :raises OSError: when the file cannot be created
    """

    def __init__(self, path: Path, *, start_s: float = 0.0, channel: str = "can0") -> None:
        self.path = path
        self.channel = channel
        self.frames = 0
        self._writer: MessageWriter | None = open_writer(path, start_s=start_s)

    def record(self, msg: can.Message, at_s: float, *, is_rx: bool) -> None:
        """Write ``msg`` as seen on the bus at ``at_s`` (s); ``is_rx``: sent by a partner.

        Times must not go backwards (the text formats clamp an older time to the newest).
        """
        if self._writer is None:
            msg_text = f"{self.path}: the log is closed"
            raise ValueError(msg_text)
        self._writer.on_message_received(
            recorded(msg, at_s, channel=self.channel, is_rx=is_rx))
        self.frames += 1

    def close(self) -> None:
        """Finish the file; a second call does nothing."""
        if self._writer is not None:
            if isinstance(self._writer, can.SqliteWriter):
                _drain(self._writer)
            self._writer.stop()
            self._writer = None

    def __enter__(self) -> BusLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
