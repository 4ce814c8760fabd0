"""Fault-injecting python-can buses for in-process tests of the bus supervision."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Callable
from typing import Any

import can


class FlakyBus(can.BusABC):
    """A python-can virtual bus whose sends can be made to fail (buffer full, link down)."""

    def __init__(self, channel: str, fail_sends: bool = False, **kwargs: Any) -> None:
        self._inner = can.Bus(interface="virtual", channel=channel, **kwargs)
        self.fail_sends = fail_sends
        self.channel_info = f"flaky virtual {channel}"
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_sends:
            raise can.CanOperationError("Transmit buffer full")
        self._inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self._inner.recv(timeout), False

    def shutdown(self) -> None:
        self._inner.shutdown()
        super().shutdown()


class FdBus(can.BusABC):
    """A bus with a real file descriptor (socketpair) whose receive can be made to fail.

    ``inject(msg)`` makes a frame readable; ``break_receive()`` makes the descriptor
    readable with ``recv`` raising, as SocketCAN does when the interface goes down.
    With a ``clock``, every send is recorded with its time in ``sent_at``; ``on_recv`` runs
    for every frame read (a test advances a virtual clock there: the cost of a read).
    """

    def __init__(self, clock: Callable[[], float] | None = None,
                 on_recv: Callable[[], None] | None = None) -> None:
        self._rx, self._tx = socket.socketpair()
        self._rx.setblocking(False)  # noqa: FBT003 (socket API)
        self._pending: list[can.Message] = []
        self._next = 0
        self._signalled = False
        self._broken = False
        self._clock = clock
        self._on_recv = on_recv
        self.sent: list[can.Message] = []
        self.sent_at: list[tuple[float, can.Message]] = []
        self.channel_info = "fd test bus"
        super().__init__(channel="fd")

    def fileno(self) -> int:
        return self._rx.fileno()

    def inject(self, msg: can.Message) -> None:
        self._pending.append(msg)
        if not self._signalled:  # one byte keeps the descriptor readable while frames wait
            self._tx.send(b"x")
            self._signalled = True

    def break_receive(self) -> None:
        self._broken = True
        self._tx.send(b"x")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)
        if self._clock is not None:
            self.sent_at.append((self._clock(), msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._broken:
            raise can.CanOperationError("Failed to receive: Network is down")
        if self._next >= len(self._pending):
            return None, False
        if self._on_recv is not None:
            self._on_recv()
        msg = self._pending[self._next]
        self._next += 1
        if self._next >= len(self._pending):
            self._pending.clear()
            self._next = 0
            with contextlib.suppress(BlockingIOError):
                self._rx.recv(1)
            self._signalled = False
        return msg, False

    def shutdown(self) -> None:
        self._rx.close()
        self._tx.close()
        super().shutdown()
