"""``asr-gateway monitor`` under a pseudo-terminal against the test broker: what it shows."""

from __future__ import annotations

import fcntl
import os
import pty
import re
import select
import struct
import sys
import termios
import threading
import time
from collections.abc import Callable
from pathlib import Path

import paho.mqtt.publish as publish
import pytest

from gateway.service.telemetry import encode
from lab.mosquitto import Broker
from lab.service_procs import REPO
from tests.integration.mqtt.conftest import LIVENESS_S, mqtt_section, start_vehicle
from tests.integration.mqtt.test_telemetry_broker import _intervene

pytestmark = [pytest.mark.mqtt, pytest.mark.slow]

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][A-Z0-9]|\r")
COLUMNS, ROWS = 140, 50  # the terminal's size: room for the whole vehicle view
# How long the monitor watches the live gateway: its start (interpreter, imports) and an
# intervention (0.5 s) on a loaded machine fit; it exits by itself then.
WATCH_S = 10.0


def _under_pty(args: list[str], duration_s: float,
               when: tuple[str, Callable[[], None]] | None = None) -> str:
    """Run ``asr-gateway monitor ARGS --duration-s D`` on a pty; return what it drew.

    ``when`` = (text, action): once the monitor has drawn ``text``, ``action`` runs in a
    thread (something to happen while it watches).
    """
    pid, fd = pty.fork()
    if pid == 0:  # the child: the monitor on the terminal
        os.chdir(REPO)
        os.execv(sys.executable, [sys.executable, "-m", "gateway.cli", "monitor", *args,
                                  "--duration-s", str(duration_s)])
    fcntl.ioctl(fd, termios.TIOCSWINSZ, struct.pack("HHHH", ROWS, COLUMNS, 0, 0))
    chunks: list[bytes] = []
    deadline = time.monotonic() + duration_s + LIVENESS_S
    status = None
    worker: threading.Thread | None = None
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                data = os.read(fd, 65536)
            except OSError:  # EIO: the child closed the terminal
                data = b""
            if data:
                chunks.append(data)
                if when is not None and worker is None and when[0] in ANSI.sub(
                        "", b"".join(chunks).decode("utf-8", errors="replace")):
                    worker = threading.Thread(target=when[1], daemon=True)
                    worker.start()
                continue
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
    else:
        os.kill(pid, 9)
        os.waitpid(pid, 0)
    os.close(fd)
    if worker is not None:
        worker.join(timeout=LIVENESS_S)
    text = ANSI.sub("", b"".join(chunks).decode("utf-8", errors="replace"))
    assert status is not None, f"the monitor did not exit; it showed:\n{text[-3000:]}"
    assert os.waitstatus_to_exitcode(status) == 0, text[-3000:]
    return text


def test_without_a_vehicle_it_lists_the_vehicles_seen(broker: Broker) -> None:
    """Two vehicles' retained status: both listed, one online and one offline."""
    for vid, status in (("car-1", "online"), ("car-2", "offline")):
        publish.single(f"asr-gateway/{vid}/status", encode.status_json(vid, status, 10.0),
                       qos=1, retain=True, hostname=broker.host, port=broker.port)
    text = _under_pty(["--broker", broker.url], 2.0)
    assert "vehicles under asr-gateway/" in text
    rows = {line.split("│")[1].strip(): line for line in text.splitlines()
            if line.count("│") > 2 and "car-" in line}
    assert set(rows) == {"car-1", "car-2"}
    assert "online" in rows["car-1"]
    assert "offline" in rows["car-2"]


def test_with_a_vehicle_it_shows_state_torques_interventions_and_health(
        tmp_path: Path, broker: Broker) -> None:
    """The live gateway during an intervention: NORMAL, torque bars, the events, health."""
    vehicle = start_vehicle(tmp_path, mqtt_section(broker.port))
    try:
        vehicle.service.wait_event("mqtt.up", LIVENESS_S)
        # Events are not retained: the intervention starts once the monitor shows the car.
        text = _under_pty(["--broker", broker.url, "--vehicle", "test-car"], WATCH_S,
                          when=("test-car  online", lambda: _intervene(vehicle, 1)))
    finally:
        assert vehicle.stop() == 0, vehicle.service.log_text()
    assert "test-car" in text
    assert "online" in text
    assert "state NORMAL" in text
    assert "Torques" in text
    assert "█" in text  # a torque bar
    assert "intervention.start" in text
    assert "intervention.end" in text
    assert "Health" in text
    assert "cycle period max" in text
