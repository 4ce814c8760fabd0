"""Pure pieces of the publisher: the drop-oldest queue and the jittered backoff.

Neither reads a clock or does I/O, so both are tested on exact numbers.
"""

from __future__ import annotations

import collections
import random
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

# Each failed attempt multiplies the wait by this (exponential backoff).
BACKOFF_FACTOR = 2.0
# The wait is drawn from [1 - JITTER, 1] of the exponential value ("equal jitter" would
# be 0.5): many vehicles that lost one broker at once spread their reconnects over the
# last quarter of each step instead of arriving together.
BACKOFF_JITTER = 0.25


class DropOldestQueue(Generic[T]):
    """A FIFO of at most ``maxlen`` items: a new item pushes the oldest out, and is counted.

    ``push`` never blocks and never fails, so the control loop can offer telemetry
    without waiting for anyone; ``dropped`` counts every item pushed out.
    """

    def __init__(self, maxlen: int) -> None:
        if maxlen < 1:
            msg = f"maxlen must be at least 1, got {maxlen}"
            raise ValueError(msg)
        self.maxlen = maxlen
        self._items: collections.deque[T] = collections.deque(maxlen=maxlen)
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._items)

    def push(self, item: T) -> None:
        """Append ``item``; when full, the oldest item is dropped first (and counted)."""
        if len(self._items) == self.maxlen:
            self.dropped += 1
        self._items.append(item)

    def peek(self) -> T:
        """Return the oldest item, left in the queue (IndexError when empty)."""
        return self._items[0]

    def pop(self) -> T:
        """Remove and return the oldest item (IndexError when empty)."""
        return self._items.popleft()

    def clear(self) -> int:
        """Drop every item without counting it as a drop; return how many there were."""
        n = len(self._items)
        self._items.clear()
        return n


class JitteredBackoff:
    """Waits between reconnect attempts (s): exponential from ``initial_s`` up to ``max_s``.

    The n-th wait after a success is drawn uniformly from
    ``[(1 - jitter) * b, b]`` with ``b = min(max_s, initial_s * factor ** n)``;
    ``uniform(a, b)`` is the random source (``random.uniform`` by default, a fixed one in
    tests).
    """

    def __init__(self, initial_s: float, max_s: float, *, factor: float = BACKOFF_FACTOR,
                 jitter: float = BACKOFF_JITTER,
                 uniform: Callable[[float, float], float] = random.uniform) -> None:
        if not (0.0 < initial_s <= max_s and factor >= 1.0 and 0.0 <= jitter < 1.0):
            msg = (f"need 0 < initial_s <= max_s, factor >= 1 and 0 <= jitter < 1, got "
                   f"{initial_s}, {max_s}, {factor}, {jitter}")
            raise ValueError(msg)
        self.initial_s = initial_s
        self.max_s = max_s
        self.factor = factor
        self.jitter = jitter
        self._uniform = uniform
        self._base_s = initial_s

    def next_delay_s(self) -> float:
        """Return the wait before the next attempt (s); the next one's ceiling grows."""
        base = self._base_s
        self._base_s = min(self.max_s, base * self.factor)
        return self._uniform((1.0 - self.jitter) * base, base)

    def reset(self) -> None:
        """Start over after a success: the next failure waits from ``initial_s`` again."""
        self._base_s = self.initial_s
