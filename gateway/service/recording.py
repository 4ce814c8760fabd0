"""Record the service's bus traffic (``asr-gateway run --record FILE``), off the control loop.

:class:`Recorder` takes every frame the bridge receives and every frame it sends, and a
writer thread writes them with python-can's :class:`can.SizedRotatingLogger`: when the
file has reached ``max_bytes`` it is closed, renamed ``STEM_<date>T<time>_#NNN.SUFFIX``
(python-can's name: the local wall-clock time and a rollover count) and a new file is
begun. Only the ``keep`` newest renamed files of that name are kept (older ones, also
those of earlier runs, are deleted at each rotation), so the recording never takes more
than about ``(keep + 1) * max_bytes`` of disk, however long the car drives.

Formats (python-can's rotating writer): ``.log`` (candump ``-L``), ``.asc``, ``.blf``,
``.csv``. Each frame is recorded with its time on the wall clock (s since the epoch): a
received frame at its receive stamp (the kernel's on SocketCAN and udp_loopback), a sent
frame when it was handed to the bus; received frames as ``Rx``, sent ones as ``Tx``
(candump ``R``/``T``; CSV has no direction). The channel is the configured SocketCAN
interface (``can0``), or ``can0`` on the other interfaces (a multicast group is no CAN
channel name). ``asr-gateway replay`` reads the files.

The control loop never waits for the disk: :meth:`Recorder.received` and
:meth:`Recorder.sent` put the frame in a bounded queue and return; a frame that does not
fit (the writer is behind: a stalled disk) is dropped and counted. The first write error
(a full disk, a removed directory, a file that cannot be created) is reported once
through ``on_error`` and ends the recording; the gateway goes on controlling. The writer
flushes the file at most once a second when the queue runs empty, so a recording cut off
by a power loss still holds all but about its last second.
"""

from __future__ import annotations

import contextlib
import math
import os
import queue
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import can

from gateway.config import CanConfig
from gateway.service.events import (
    RECORDING_FAILED,
    RECORDING_STARTED,
    RECORDING_STOPPED,
    EventLog,
)
from gateway.transport.logfile import LogFileError, recorded, write_format

# The formats python-can's SizedRotatingLogger writes (its .txt is not readable back).
RECORD_FORMATS: Final = ("log", "asc", "blf", "csv")
# 16 MiB a file: about ten minutes of the service's traffic in candump (about 700 frames/s
# at 40 bytes), a size every CAN tool opens at once.
DEFAULT_MAX_BYTES: Final = 16 * 1024 * 1024
# Eight closed files and the open one: at most 144 MiB, the last hour and a half.
DEFAULT_KEEP: Final = 8
# Below this a file would rotate every few frames (a BLF header alone is 144 bytes).
MIN_MAX_BYTES: Final = 4096
# Ten seconds of the service's traffic: a disk that stalls longer loses frames, never
# the loop's time.
QUEUE_MAX_FRAMES: Final = 8192
# The writer flushes at most this often (s), and only when it has caught up.
FLUSH_INTERVAL_S: Final = 1.0
# The writer gets this long (s) to write what is queued at the stop: the unit's
# TimeoutStopSec (5 s) has room for it after the 2 s stop ramp.
CLOSE_TIMEOUT_S: Final = 2.0
# The writer gives up the interpreter lock after this many frames: a writer busy with a
# backlog would otherwise hold it for the interpreter's 5 ms switch interval at a time,
# and the loop waits for it. 64 candump lines take about 0.5 ms to format.
WRITE_BATCH_FRAMES: Final = 64
_STOP: Final = object()


class RecordingError(ValueError):
    """A ``--record`` option that cannot work; the message names the option and why."""


@dataclass(frozen=True, slots=True)
class RecordingOptions:
    """Where and how much to record: base file, bytes per file, closed files kept."""

    path: Path
    max_bytes: int = DEFAULT_MAX_BYTES
    keep: int = DEFAULT_KEEP

    def __post_init__(self) -> None:
        try:
            name = write_format(self.path)
        except LogFileError as exc:
            raise RecordingError(f"--record: {exc}") from None
        if name not in RECORD_FORMATS or self.path.suffix.lower() == ".gz":
            formats = ", ".join(f".{s}" for s in RECORD_FORMATS)
            msg = (f"--record: {self.path}: the rotating recorder writes {formats} only "
                   f"(python-can's SizedRotatingLogger)")
            raise RecordingError(msg)
        if self.max_bytes < MIN_MAX_BYTES:
            msg = (f"--record-max-bytes: {self.max_bytes} is below the minimum "
                   f"{MIN_MAX_BYTES} bytes")
            raise RecordingError(msg)
        if self.keep < 0:
            raise RecordingError(f"--record-keep: {self.keep} must be 0 or more")


def recording_channel(cfg: CanConfig) -> str:
    """Return the channel name frames are recorded on (see the module notes)."""
    return cfg.channel if cfg.interface == "socketcan" else "can0"


@dataclass(frozen=True, slots=True)
class RecordingStats:
    """What a recording did: frames written and dropped, rotations, files deleted."""

    frames_written: int
    frames_dropped: int  # the queue was full, or the recording had failed
    rotations: int
    files_deleted: int
    error: str | None  # the write error that ended it, if one did
    finished: bool  # the writer closed the file in time (else it was still writing)


def rotated_pattern(base: Path) -> re.Pattern[str]:
    """Return the pattern of the names python-can's rotating logger gives ``base``'s files."""
    stem = base.stem.split(".")[0]
    suffixes = "".join(base.suffixes[-2:])
    return re.compile(rf"{re.escape(stem)}_\d{{4}}-\d{{2}}-\d{{2}}T\d{{6}}_#\d{{3,}}"
                      rf"{re.escape(suffixes)}")


class Recorder:
    """Records received and sent frames from the loop's thread into rotating files.

    ``on_error`` gets one line when a write error ends the recording, once, from the
    writer thread; ``on_start`` gets the path of the first file once it is open.
    """

    def __init__(self, options: RecordingOptions, *, channel: str,
                 on_error: Callable[[str], None],
                 on_start: Callable[[Path], None] = lambda _path: None,
                 wall_clock: Callable[[], float] = time.time,
                 queue_max_frames: int = QUEUE_MAX_FRAMES) -> None:
        self.options = options
        self.channel = channel
        self._on_error = on_error
        self._on_start = on_start
        self._wall_clock = wall_clock
        self._queue: queue.Queue[object] = queue.Queue(maxsize=queue_max_frames)
        self._pattern = rotated_pattern(options.path)
        self._thread: threading.Thread | None = None
        self._failed = False
        self._error: str | None = None
        self._written = 0
        self._dropped = 0
        self._rotations = 0
        self._deleted = 0

    @property
    def failed(self) -> bool:
        """A write error has ended the recording."""
        return self._failed

    def start(self) -> None:
        """Start the writer thread; it opens the first file."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
            self._thread.start()

    def received(self, msg: can.Message) -> None:
        """Queue a frame the bus delivered, at its receive stamp (wall-clock s)."""
        stamp = msg.timestamp
        if not (isinstance(stamp, float | int) and math.isfinite(stamp) and stamp > 0.0):
            stamp = self._wall_clock()
        self._put(msg, float(stamp), is_rx=True)

    def sent(self, msg: can.Message) -> None:
        """Queue a frame handed to the bus now (wall-clock s)."""
        self._put(msg, self._wall_clock(), is_rx=False)

    def _put(self, msg: can.Message, at_s: float, *, is_rx: bool) -> None:
        if self._failed:
            self._dropped += 1
            return
        try:
            self._queue.put_nowait((msg, at_s, is_rx))
        except queue.Full:
            self._dropped += 1

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> RecordingStats:
        """Write what is queued (for at most ``timeout_s``), close the file, return the counts."""
        thread = self._thread
        if thread is not None and thread.is_alive():
            # The queue may be full: make room for the stop mark rather than block.
            while True:
                try:
                    self._queue.put(_STOP, timeout=timeout_s / 4)
                    break
                except queue.Full:
                    with contextlib.suppress(queue.Empty):
                        self._queue.get_nowait()
                        self._dropped += 1
            thread.join(timeout_s)
        finished = thread is None or not thread.is_alive()
        return RecordingStats(self._written, self._dropped, self._rotations, self._deleted,
                              self._error, finished)

    # --- writer thread ----------------------------------------------------------------

    def _run(self) -> None:
        try:
            logger = can.SizedRotatingLogger(self.options.path,
                                             max_bytes=self.options.max_bytes)
        except Exception as exc:  # noqa: BLE001 - any failure to open ends only the recording
            self._fail(f"cannot create {self.options.path}: {_reason(exc)}")
            return
        logger.rotator = self._rotate
        self._on_start(self.options.path)
        try:
            self._write(logger)
        except Exception as exc:  # noqa: BLE001 - a full disk raises OSError, a writer anything
            self._fail(f"writing {self.options.path}: {_reason(exc)}")
        finally:
            with contextlib.suppress(Exception):
                logger.stop()

    def _write(self, logger: can.SizedRotatingLogger) -> None:
        last_flush_s = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=FLUSH_INTERVAL_S)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if isinstance(item, tuple):
                msg, at_s, is_rx = item
                logger.on_message_received(
                    recorded(msg, at_s, channel=self.channel, is_rx=is_rx))
                self._written += 1
                self._rotations = logger.rollover_count
                if self._written % WRITE_BATCH_FRAMES == 0:
                    time.sleep(0)  # releases the lock: the loop runs first if it waits
            now_s = time.monotonic()
            if self._queue.empty() and now_s - last_flush_s >= FLUSH_INTERVAL_S:
                file = getattr(logger.writer, "file", None)
                if file is not None:
                    file.flush()
                last_flush_s = now_s

    def _rotate(self, source: str | os.PathLike[str], dest: str | os.PathLike[str]) -> None:
        """Rename the full file (python-can's default) and delete the oldest beyond ``keep``."""
        if Path(source).exists():
            Path(source).rename(dest)
        folder = Path(dest).parent
        closed = sorted((p for p in folder.iterdir() if self._pattern.fullmatch(p.name)),
                        key=lambda p: (p.stat().st_mtime_ns, p.name))
        for old in closed[:max(0, len(closed) - self.options.keep)]:
            old.unlink(missing_ok=True)
            self._deleted += 1

    def _fail(self, detail: str) -> None:
        self._failed = True
        self._error = detail
        self._on_error(detail)


def service_recorder(options: RecordingOptions, cfg: CanConfig, log: EventLog) -> Recorder:
    """Build the service's recorder for ``options`` on ``cfg``'s bus, logging to ``log``.

    Logs ``recording.started`` when the first file is open and ``recording.failed``
    (once, with the error) when a write error ends the recording.
    """
    return Recorder(
        options, channel=recording_channel(cfg),
        on_error=lambda detail: log.emit("error", RECORDING_FAILED, file=str(options.path),
                                         detail=detail),
        on_start=lambda path: log.emit("info", RECORDING_STARTED, file=str(path),
                                       channel=recording_channel(cfg),
                                       max_bytes=options.max_bytes, keep=options.keep),
    )


def stop_recorder(recorder: Recorder, log: EventLog) -> RecordingStats:
    """Close ``recorder`` (writing what is queued) and log ``recording.stopped``."""
    stats = recorder.close()
    trouble = stats.error or stats.frames_dropped or not stats.finished
    log.emit("warning" if trouble else "info", RECORDING_STOPPED,
             file=str(recorder.options.path), frames=stats.frames_written,
             dropped=stats.frames_dropped, rotations=stats.rotations,
             deleted=stats.files_deleted, failed=stats.error is not None,
             finished=stats.finished)
    return stats


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
