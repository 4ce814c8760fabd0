"""Closed loop on vcan0: the real-time vehicle process against the service, both on SocketCAN.

``asr-gateway vehicle --scenario launch-split-mu`` is the vehicle (physics, ESP, VCU,
inverter) as its own process, the service (``asr-gateway run``) another, and vcan0 the
bus between them, as on a laptop with vcan. The vehicle process judges the scenario's
criteria itself; its exit status is the verdict (0 passed, 1 a criterion failed, 3 no
gateway answered).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lab.service_procs import REPO, start_gateway, write_gateway_config
from tests.integration.vcan.support import VCAN0

# A real-time check as well (marker rt, like tests/sim/test_realtime.py on udp_loopback):
# the vehicle process keeps a 1 kHz physics grid, so a machine that stalls it for tens
# of ms makes the gateway rightly time the vehicle out and the criteria fail. A UML guest
# adds a host round trip to every system call. make test-vcan leaves it out; run it on a
# quiet machine with ``make test-vcan-rt``.
pytestmark = [pytest.mark.vcan, pytest.mark.rt, pytest.mark.slow]

SCENARIO = "launch-split-mu"
# The launch takes a few seconds of real time; interpreter start and imports in a UML
# guest (hostfs) take tens of seconds on a loaded machine.
VEHICLE_TIMEOUT_S = 240.0
CONNECT_TIMEOUT_S = 30.0


def test_launch_split_mu_passes_its_criteria_over_vcan0(tmp_path: Path) -> None:
    """The vehicle process exits 0: every criterion of launch-split-mu passed."""
    config = write_gateway_config(tmp_path / "gateway.toml", VCAN0)
    service = start_gateway(config)
    out = tmp_path / "sim"
    try:
        vehicle = subprocess.run(
            [sys.executable, "-m", "gateway.cli", "vehicle", "--config", str(config),
             "--scenario", SCENARIO, "--out", str(out), "--no-plots",
             "--connect-timeout-s", str(CONNECT_TIMEOUT_S)],
            capture_output=True, text=True, timeout=VEHICLE_TIMEOUT_S, cwd=REPO, check=False)
    finally:
        code = service.stop()
    report = vehicle.stdout + vehicle.stderr
    assert vehicle.returncode == 0, report
    assert code == 0, service.log_text()
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["run"]["mode"] == "realtime", summary["run"]
    assert summary["run"]["bus"] == "socketcan vcan0"
    assert not summary["run"]["stopped_early"]
    assert "PASS" in report
