"""A progress bar for long logs: frames read, frames/s and the time left (ETA), on stderr.

Shown only when stderr is a terminal (and not with ``--quiet``): a script's or a CI
job's output stays plain. The share of the file read comes from the reader's position
(:meth:`~gateway.replay.run.LogMessages.fraction`); where a reader does not tell it
(SQLite, MF4), the bar shows the frames and their rate without an end.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from types import TracebackType
from typing import Final, Self

import can
from rich.console import Console
from rich.progress import (
    BarColumn,
    Progress,
    Task,
    TaskID,
    TextColumn,
    TimeRemainingColumn,
)
from rich.progress import ProgressColumn as _Column
from rich.text import Text

# The bar advances in thousandths of the file: fine enough for an hour-long log.
_STEPS: Final = 1000
# Frames between two looks at the clock: the bar costs nothing measurable per frame.
_CHECK_EVERY: Final = 1024
_BAR_WIDTH: Final = 20  # characters
# Seconds between two updates of the bar (rich redraws at most this often anyway).
_UPDATE_S: Final = 0.1


class _FrameRate(_Column):
    """Frames read and frames per second, from the task's ``frames`` field."""

    def render(self, task: Task) -> Text:
        frames = int(task.fields.get("frames", 0))
        elapsed = task.elapsed or 0.0
        rate = frames / elapsed if elapsed > 0.0 else 0.0
        return Text(f"{frames:,} frames  {rate:,.0f} frames/s")


class LogProgress:
    """One bar per log; use as a context manager and wrap the messages with :meth:`track`.

    ``console`` defaults to stderr; ``enabled=False`` makes it a no-op.
    """

    def __init__(self, *, enabled: bool, console: Console | None = None) -> None:
        self.enabled = enabled
        self._progress: Progress | None = None
        if enabled:
            # Narrow enough for an 80-column terminal: name, bar, share, frames, rate, ETA.
            self._progress = Progress(
                TextColumn("{task.description}"), BarColumn(bar_width=_BAR_WIDTH),
                TextColumn("{task.percentage:>3.0f}%"), _FrameRate(),
                TextColumn("ETA"), TimeRemainingColumn(),
                console=console if console is not None else Console(stderr=True),
            )

    def __enter__(self) -> Self:
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._progress is not None:
            self._progress.stop()

    def track(self, messages: Iterator[can.Message], label: str,
              fraction: Callable[[], float | None] | None = None) -> Iterator[can.Message]:
        """Yield ``messages``, advancing a bar named ``label`` by ``fraction()`` (0..1)."""
        progress = self._progress
        if progress is None:
            yield from messages
            return
        task = progress.add_task(label, total=_STEPS if fraction is not None else None,
                                 frames=0)
        frames = 0
        next_s = 0.0
        for msg in messages:
            frames += 1
            if frames % _CHECK_EVERY == 0 and (now := time.monotonic()) >= next_s:
                next_s = now + _UPDATE_S
                self._update(progress, task, frames, fraction)
            yield msg
        self._update(progress, task, frames, fraction, done=True)

    @staticmethod
    def _update(progress: Progress, task: TaskID, frames: int,
                fraction: Callable[[], float | None] | None, *, done: bool = False) -> None:
        if done:
            progress.update(task, total=_STEPS, completed=_STEPS, frames=frames)
            return
        share = None if fraction is None else fraction()
        if share is None:
            progress.update(task, frames=frames)
        else:
            progress.update(task, completed=share * _STEPS, frames=frames)
