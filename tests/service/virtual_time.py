"""An asyncio event loop on virtual time, for timing tests that never sleep for real.

``loop.time()`` is a :class:`VirtualClock`. When nothing is ready, the selector does not
wait: it moves the clock to the next timer at once. I/O is real (socketpairs, sockets) and
polled without waiting. Work "costs" time only where a test advances the clock, so a
test states what each step costs and checks what the code under test does with it.
"""

from __future__ import annotations

import asyncio
import selectors
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")
# The wall clock runs this far ahead of the monotonic one (an arbitrary date in 2026).
WALL_OFFSET_S = 1_780_000_000.0
# With neither a timer nor I/O the loop waits for real, briefly (a thread's wake-up).
IDLE_POLL_S = 0.001


class VirtualClock:
    """Monotonic (``now``) and wall-clock (``wall``) time that move only when told to."""

    def __init__(self, start_s: float = 100.0) -> None:
        self.t_s = start_s

    def now(self) -> float:
        """Monotonic time (s)."""
        return self.t_s

    def wall(self) -> float:
        """Wall-clock time (s), as kernel receive stamps are."""
        return self.t_s + WALL_OFFSET_S

    def advance(self, dt_s: float) -> None:
        """Move both clocks forward by ``dt_s`` (s): work, or a stall, took that long."""
        self.t_s += dt_s


class _VirtualSelector(selectors.DefaultSelector):
    def __init__(self, clock: VirtualClock) -> None:
        super().__init__()
        self._clock = clock

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready: list[tuple[selectors.SelectorKey, int]] = super().select(0)
        if ready:
            return ready
        if timeout is None:
            return list(super().select(IDLE_POLL_S))
        if timeout > 0:
            self._clock.advance(timeout)
        return ready


class VirtualTimeLoop(asyncio.SelectorEventLoop):
    """A selector event loop whose ``time()`` is ``clock`` and which never sleeps."""

    def __init__(self, clock: VirtualClock) -> None:
        super().__init__(_VirtualSelector(clock))
        self.clock = clock

    def time(self) -> float:
        return self.clock.now()


def run(clock: VirtualClock, main: Coroutine[Any, Any, T]) -> T:
    """Run ``main`` to completion on a fresh virtual-time loop, then close the loop."""
    loop = VirtualTimeLoop(clock)
    try:
        return loop.run_until_complete(main)
    finally:
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()
