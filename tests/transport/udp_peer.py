"""One process on a udp_loopback bus: send numbered frames, collect the other side's frames.

Protocol with the parent: prints ``ready`` once the bus is open, waits for one line on
stdin, sends ``--count`` frames with ``--send-id``, receives until it has ``--expect``
frames with ``--expect-id`` or ``--timeout-s`` has passed, then prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import can

from gateway.transport.udp_loopback import UdpLoopbackBus


def frame_payload(index: int) -> bytes:
    """Data of frame number ``index``: its number in two bytes, then 0..5 filler bytes."""
    return index.to_bytes(2, "big") + bytes(range(0xA0, 0xA0 + index % 7))


def main() -> int:
    """Run the peer; exit code 0 when every expected frame arrived."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--group", required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--send-id", type=lambda s: int(s, 0), required=True)
    parser.add_argument("--count", type=int, required=True)
    parser.add_argument("--expect-id", type=lambda s: int(s, 0), required=True)
    parser.add_argument("--expect", type=int, required=True)
    parser.add_argument("--timeout-s", type=float, default=10.0)
    args = parser.parse_args()

    with UdpLoopbackBus(channel=args.group, port=args.port) as bus:
        print("ready", flush=True)
        sys.stdin.readline()
        for i in range(args.count):
            bus.send(can.Message(arbitration_id=args.send_id, data=frame_payload(i),
                                 is_extended_id=False, is_fd=False))
        received: list[dict[str, object]] = []
        deadline = time.monotonic() + args.timeout_s
        while len(received) < args.expect and time.monotonic() < deadline:
            msg = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
            if msg is None or msg.arbitration_id != args.expect_id:
                continue
            received.append({"id": msg.arbitration_id, "dlc": msg.dlc,
                             "data": bytes(msg.data).hex(), "is_rx": msg.is_rx})
    print(json.dumps({"received": received}), flush=True)
    return 0 if len(received) == args.expect else 1


if __name__ == "__main__":
    sys.exit(main())
