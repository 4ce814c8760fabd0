"""Background load: unrelated CAN ids at a fixed rate, from its own process.

``python -m lab.load_peer --channel G --port P --rate-fps 2000 --duration-s 60``
sends ids 0x400..0x47F (none of them in the DBC) on absolute 1 ms deadlines, in bursts of
rate/1000 frames, and prints how many it sent. Time it was not run is made up at no more
than a real bus's rate (``MAX_FRAMES_PER_TICK``), so the average rate holds.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

import can

from gateway.config import CanConfig
from gateway.transport.bus import open_bus

FIRST_ID = 0x400  # above every id of dbc/asr_gateway.dbc except diagnostics (0x300)
ID_COUNT = 0x80
TICK_S = 0.001  # one burst per millisecond: sleep granularity allows no finer spacing
# After this process was not run for a while it catches up, but no faster than a CAN bus
# can carry frames: at 500 kbit/s an 8-byte standard frame takes about 0.25 ms, so four
# per millisecond. An unbounded catch-up would be a burst no real bus delivers.
MAX_FRAMES_PER_TICK = 4


def main() -> int:
    """Send until the duration has passed or SIGTERM; print the count."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", default="udp_loopback")
    parser.add_argument("--channel", required=True)
    parser.add_argument("--port", type=int, default=43113)
    parser.add_argument("--rate-fps", type=float, default=2000.0)
    parser.add_argument("--duration-s", type=float, default=60.0)
    args = parser.parse_args()
    stop = False

    def _stop(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, _stop)
    bus = open_bus(CanConfig(interface=args.interface, channel=args.channel, port=args.port))
    per_tick = args.rate_fps * TICK_S
    sent = 0
    owed = 0.0
    start = time.monotonic()
    k = 0
    while not stop and time.monotonic() - start < args.duration_s:
        k += 1
        owed += per_tick
        burst = 0
        while owed >= 1.0 and burst < MAX_FRAMES_PER_TICK:
            owed -= 1.0
            burst += 1
            msg = can.Message(arbitration_id=FIRST_ID + sent % ID_COUNT, is_extended_id=False,
                              data=sent.to_bytes(8, "little"))
            try:
                bus.send(msg)
                sent += 1
            except can.CanError:
                pass
        delay = start + k * TICK_S - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    elapsed = time.monotonic() - start
    bus.shutdown()
    print(json.dumps({"sent": sent, "elapsed_s": elapsed, "rate_fps": sent / elapsed}),
          flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
