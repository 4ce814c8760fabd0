"""The systemd unit: verify clean, exposure <= 2.0, and the settings the service relies on."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lab.unit_scheduling import unit_settings

REPO = Path(__file__).resolve().parents[2]
UNIT = REPO / "deploy" / "asr-gateway.service"
INSTALLED_EXEC = "/opt/asr-gateway/venv/bin/asr-gateway"
# Issue 13: at most 2.0 with the network access MQTT telemetry needs.
MAX_EXPOSURE = 2.0
EXPOSURE_RE = re.compile(r"Overall exposure level for asr-gateway\.service:\s*([0-9.]+)")


def _systemd_analyze() -> str:
    path = shutil.which("systemd-analyze")
    if path is None:
        if os.environ.get("CI"):
            pytest.fail("systemd-analyze is missing in CI: .ci/run must install systemd")
        pytest.skip("systemd-analyze not installed")
    return path


def _values(key: str) -> list[str]:
    return [v for _, k, v in unit_settings(UNIT) if k == key]


def test_verify_is_clean(tmp_path: Path) -> None:
    """systemd-analyze verify reports nothing for the unit (ExecStart pointed at a real script)."""
    tool = _systemd_analyze()
    script = Path(sys.executable).parent / "asr-gateway"
    assert script.is_file(), f"console script {script} not installed"
    text = UNIT.read_text(encoding="utf-8")
    assert INSTALLED_EXEC in text
    # verify checks that ExecStart exists; on this machine the console script lives in the
    # development venv instead of /opt/asr-gateway/venv. Nothing else is changed.
    copy = tmp_path / "asr-gateway.service"
    copy.write_text(text.replace(INSTALLED_EXEC, str(script)), encoding="utf-8")
    proc = subprocess.run([tool, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60, check=False)
    ours = [ln for ln in (proc.stdout + proc.stderr).splitlines() if "asr-gateway" in ln]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert ours == []


def test_verify_catches_a_broken_unit(tmp_path: Path) -> None:
    """The verify check can fail: a misspelt key in a copy of the unit is reported."""
    tool = _systemd_analyze()
    script = Path(sys.executable).parent / "asr-gateway"
    text = UNIT.read_text(encoding="utf-8").replace(INSTALLED_EXEC, str(script))
    copy = tmp_path / "asr-gateway.service"
    copy.write_text(text.replace("WatchdogSec=", "WatchdogSecs="), encoding="utf-8")
    proc = subprocess.run([tool, "verify", str(copy)], capture_output=True, text=True,
                          timeout=60, check=False)
    assert "WatchdogSecs" in proc.stdout + proc.stderr


def test_security_exposure_at_most_2_0() -> None:
    """systemd-analyze security --offline=yes rates the unit's exposure at or below 2.0."""
    tool = _systemd_analyze()
    proc = subprocess.run([tool, "security", "--offline=yes", "--no-pager", str(UNIT)],
                          capture_output=True, text=True, timeout=60, check=False)
    match = EXPOSURE_RE.search(proc.stdout + proc.stderr)
    assert match is not None, proc.stdout + proc.stderr
    assert float(match.group(1)) <= MAX_EXPOSURE


def test_notify_watchdog_and_restart_settings() -> None:
    """Type=notify with main-only access, a watchdog and restart on failure (not on exit 2)."""
    assert _values("Type") == ["notify"]
    assert _values("NotifyAccess") == ["main"]
    assert _values("WatchdogSec") == ["2s"]
    assert _values("Restart") == ["on-failure"]
    assert _values("RestartPreventExitStatus") == ["2"]
    assert _values("ExecStart") == [f"{INSTALLED_EXEC} run --config /etc/asr-gateway/gateway.toml"]


def test_unprivileged_without_capabilities() -> None:
    """The service runs as a dynamic user with an empty capability set (CAN_RAW needs none)."""
    assert _values("DynamicUser") == ["yes"]
    assert _values("CapabilityBoundingSet") == [""]
    assert _values("AmbientCapabilities") == [""]
    assert _values("NoNewPrivileges") == ["yes"]
    assert "CAP_NET_ADMIN" not in UNIT.read_text(encoding="utf-8").split("[Service]")[1]


def test_hardening_settings_from_the_issue() -> None:
    """ProtectSystem=strict, PrivateTmp, the address families, the syscall filter, a memory cap."""
    assert _values("ProtectSystem") == ["strict"]
    assert _values("PrivateTmp") == ["yes"]
    assert _values("RestrictAddressFamilies") == ["AF_CAN AF_UNIX AF_INET AF_INET6"]
    assert "@system-service" in _values("SystemCallFilter")
    assert _values("MemoryMax")


def test_ip_access_is_what_mqtt_telemetry_needs() -> None:
    """IP is denied but for loopback, link-local and the private ranges a vehicle broker uses."""
    assert _values("IPAddressDeny") == ["any"]
    allowed = " ".join(_values("IPAddressAllow")).split()
    assert {"localhost", "10.0.0.0/8", "172.16.0.0/12", "192.168.0.0/16"} <= set(allowed)
    assert "any" not in allowed
    assert "AF_INET" in _values("RestrictAddressFamilies")[0].split()


def test_networkd_brings_can0_up_at_the_dbc_bitrate() -> None:
    """The .network file matches can0 and sets the 500 kbit/s bitrate of the DBC."""
    text = (REPO / "deploy" / "80-can0.network").read_text(encoding="utf-8")
    assert re.search(r"^Name=can0$", text, re.MULTILINE)
    assert re.search(r"^BitRate=500K$", text, re.MULTILINE)
    dbc = (REPO / "dbc" / "asr_gateway.dbc").read_text(encoding="utf-8")
    assert 'BA_ "Baudrate" 500000;' in dbc
