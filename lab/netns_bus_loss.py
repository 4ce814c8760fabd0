"""Bus loss for real: run the service in a network namespace and take its ``lo`` down.

Run as ``unshare --net python -m lab.netns_bus_loss --config FILE``: brings ``lo``
up, starts ``asr-gateway run``, waits for it to be ready, sets ``lo`` down for
``--down-s`` seconds (the loopback bus's sends fail, re-opens fail), sets it up again,
waits for the service to report the bus back, stops it with SIGTERM and prints one JSON
object with the service's exit code and its log events.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import time
from typing import Any


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", "set", "lo", *args], check=True)


def main() -> int:
    """Run the scenario; print the result."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", required=True)
    parser.add_argument("--down-s", type=float, default=1.0)
    args = parser.parse_args()
    _ip("up")
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "run", "--config",
                             args.config], stdout=subprocess.PIPE, text=True)
    events: list[dict[str, Any]] = []

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            try:
                events.append(json.loads(line))
            except json.JSONDecodeError:
                continue

    reader = threading.Thread(target=read, daemon=True)
    reader.start()

    def wait(name: str, timeout_s: float, after: int = 0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(e.get("event") == name for e in events[after:]):
                return True
            time.sleep(0.01)
        return False

    ok_ready = wait("gateway.ready", 20.0)
    mark = len(events)
    _ip("down")
    ok_down = wait("bus.down", 3.0, mark)
    time.sleep(args.down_s)
    _ip("up")
    ok_up = wait("bus.up", 10.0, mark)
    proc.terminate()
    code = proc.wait(timeout=10)
    reader.join(timeout=5)
    print(json.dumps({"ready": ok_ready, "down": ok_down, "up": ok_up, "code": code,
                      "events": events}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
