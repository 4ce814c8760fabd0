"""Reading a bus in the transport tests."""

from __future__ import annotations

import time

import can


def recv_ids(bus: can.BusABC, timeout_s: float) -> list[int]:
    """Identifiers of the frames ``bus`` delivers within ``timeout_s`` (s), in order."""
    ids = []
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is None:
            break
        ids.append(msg.arbitration_id)
    return ids
