"""Run ``asr-gateway run`` as a real separate process and read its JSON log events."""

from __future__ import annotations

import itertools
import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can

from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.frames import GatewayDiagnostics, GatewayFaults
from lab import unit_scheduling

REPO = Path(__file__).resolve().parents[2]


def unique_udp() -> tuple[str, int]:
    """A multicast group and port no other test uses (the bus is per test)."""
    rng = random.SystemRandom()
    group = f"239.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}"
    return group, rng.randrange(20000, 60000)


def write_config(path: Path, interface: str, channel: str, port: int = 43113,
                 extra: str = "", level: str = "info") -> Path:
    """Write a gateway config for ``interface``/``channel`` with JSON logs."""
    path.write_text(
        f'[can]\ninterface = "{interface}"\nchannel = "{channel}"\nport = {port}\n\n'
        f'[logging]\nlevel = "{level}"\nformat = "json"\n\n' + extra,
        encoding="utf-8",
    )
    return path


class ServiceProcess:
    """``python -m gateway.cli run --config FILE`` in its own process, log lines collected."""

    def __init__(self, config: Path, env: dict[str, str] | None = None,
                 argv_prefix: list[str] | None = None) -> None:
        full_env = dict(os.environ)
        full_env.pop("NOTIFY_SOCKET", None)
        full_env.pop("WATCHDOG_USEC", None)
        full_env.update(env or {})
        cmd = [*(argv_prefix or []), sys.executable, "-m", "gateway.cli", "run",
               "--config", str(config)]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=full_env, cwd=REPO)
        # The service as deployed: the unit's real-time policy, where it is permitted.
        try:
            self.scheduling = unit_scheduling.apply(self.proc.pid,
                                                    unit_scheduling.unit_scheduling())
        except (FileNotFoundError, ProcessLookupError):
            self.scheduling = "exited before its scheduling was set"
        self.lines: list[dict[str, Any]] = []
        self.raw_stdout: list[str] = []
        self.stderr = ""
        self._lock = threading.Lock()
        self._err: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self._err_reader = threading.Thread(target=self._read_err, daemon=True)
        self._err_reader.start()

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        self._err.extend(self.proc.stderr)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._lock:
                self.raw_stdout.append(line)
                try:
                    obj = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(obj, dict):
                    self.lines.append(obj)

    def events(self, name: str) -> list[dict[str, Any]]:
        """Logged events named ``name`` so far."""
        with self._lock:
            return [e for e in self.lines if e.get("event") == name]

    def fault_raised(self, fault: str) -> bool:
        """Tell whether the log's last transition of ``fault`` is fault.raised."""
        last = ""
        with self._lock:
            for e in self.lines:
                if e.get("event") in ("fault.raised", "fault.cleared") and e.get("fault") == fault:
                    last = str(e["event"])
        return last == "fault.raised"

    def wait_fault(self, fault: str, *, raised: bool, timeout_s: float) -> None:
        """Wait until the log shows ``fault`` raised (or cleared); fail with the log."""
        deadline = time.monotonic() + timeout_s
        while self.fault_raised(fault) != raised:
            if time.monotonic() > deadline:
                what = "fault.raised" if raised else "fault.cleared"
                raise AssertionError(f"no {what} {fault} within {timeout_s} s; log:\n"
                                     f"{self.log_text()}")
            time.sleep(0.01)

    def wait_event(self, name: str, timeout_s: float = 10.0, **match: Any) -> dict[str, Any]:
        """Wait for an event ``name`` whose fields include ``match``; fail with the log."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for e in self.events(name):
                if all(e.get(k) == v for k, v in match.items()):
                    return e
            if self.proc.poll() is not None:
                break
            time.sleep(0.01)
        raise AssertionError(f"no {name} {match} within {timeout_s} s; log:\n{self.log_text()}")

    def log_text(self) -> str:
        with self._lock:
            return "".join(self.raw_stdout[-80:]) + self.stderr

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        """Send ``sig`` and wait for the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.wait(timeout_s)

    def wait(self, timeout_s: float = 10.0) -> int:
        """Wait for the process to exit by itself (killed after ``timeout_s``)."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5.0)
        self._err_reader.join(timeout=5.0)
        self.stderr = "".join(self._err)
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()
        return self.proc.returncode

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def open_peer_bus(group: str, port: int) -> can.BusABC:
    """The peer's side of the loopback bus."""
    return UdpLoopbackBus(channel=group, port=port)


# A gap this long is a missed cycle unless the machine itself stalled during it.
MAX_GAP_S = 0.025


def unexplained_gaps(times: list[float], stalls: list[tuple[float, float]],
                     max_gap_s: float = MAX_GAP_S) -> list[tuple[float, float]]:
    """Gaps longer than ``max_gap_s`` between ``times`` not covered by a machine stall.

    A gap is excused when a stall of the independent probe process overlaps it and the
    gap minus that stall is within ``max_gap_s``: the gateway could not have run either.
    """
    out = []
    for a, b in itertools.pairwise(times):
        gap = b - a
        if gap <= max_gap_s:
            continue
        stalled = sum(max(0.0, min(b, e) - max(a, s)) for s, e in stalls)
        if gap - stalled > max_gap_s:
            out.append((a, b))
    return out


# The stall probe sees stalls of 8 ms or more on each CPU; several shorter ones in a row
# can still add up to a gap no probe interval covers. One such short gap per stream in a
# few seconds is tolerated; a second one, or a long one, fails the test.
MAX_UNSEEN_GAPS = 1
MAX_UNSEEN_GAP_S = 0.05


def assert_no_unexplained_gaps(times: list[float], stalls: list[tuple[float, float]]) -> None:
    """Fail on gaps of ``times`` that neither a seen machine stall nor one unseen one explains."""
    gaps = unexplained_gaps(times, stalls)
    assert len(gaps) <= MAX_UNSEEN_GAPS, gaps
    assert all(b - a <= MAX_UNSEEN_GAP_S for a, b in gaps), gaps


# Frame timeouts only: a stalled sender looks lost to its receiver. A lost INV_Electrical
# sets inverter_invalid.
TIMEOUT_FAULTS = GatewayFaults(esp_request_lost=True, vcu_lost=True, inverter_lost=True,
                               inverter_invalid=True)
# A timeout fault clears after 5 good frames (50 ms) and GW_Diagnostics comes every
# 100 ms: up to this long after a stall a fault in the diagnostics is still the stall's.
STALL_EXPLAINS_S = 0.3


def assert_faults_only_after_stalls(diag: list[tuple[float, GatewayDiagnostics]],
                                    stalls: list[tuple[float, float]]) -> None:
    """Every GW_Diagnostics with a fault bit set shows timeouts only, right after a stall."""
    allowed = TIMEOUT_FAULTS.as_bits()
    for t, d in diag:
        bits = d.faults.as_bits()
        if bits == 0:
            continue
        assert bits & ~allowed == 0, f"fault bits {bits:#x} at {t:.3f}: {d.faults}"
        assert any(s <= t <= e + STALL_EXPLAINS_S for s, e in stalls), (
            f"faults at {t:.3f} with no stall before them: {d.faults}; stalls {stalls}")
