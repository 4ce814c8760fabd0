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
import time
from pathlib import Path

from lab.service_procs import GatewayProcessError, ServiceProcess, start_gateway

READY_TIMEOUT_S = 20.0
DOWN_TIMEOUT_S = 3.0  # the first send on a downed lo fails within a cycle or two
UP_TIMEOUT_S = 10.0  # after 1 s down the next backoff delay is at most 1.6 s


def _ip(*args: str) -> None:
    subprocess.run(["ip", "link", "set", "lo", *args], check=True)


def _seen(service: ServiceProcess, name: str, timeout_s: float, after: int) -> bool:
    try:
        service.wait_event(name, timeout_s, after=after)
    except GatewayProcessError:
        return False
    return True


def main() -> int:
    """Run the scenario; print the result."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--config", required=True, type=Path)
    parser.add_argument("--down-s", type=float, default=1.0)
    args = parser.parse_args()
    _ip("up")
    service = start_gateway(args.config, ready_timeout_s=None)
    ok_ready = _seen(service, "gateway.ready", READY_TIMEOUT_S, 0)
    mark = service.line_count()
    _ip("down")
    ok_down = _seen(service, "bus.down", DOWN_TIMEOUT_S, mark)
    time.sleep(args.down_s)
    _ip("up")
    ok_up = _seen(service, "bus.up", UP_TIMEOUT_S, mark)
    code = service.stop()
    print(json.dumps({"ready": ok_ready, "down": ok_down, "up": ok_up, "code": code,
                      "events": service.lines, "log": service.log_text()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
