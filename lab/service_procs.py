"""Processes of the service benchmarks: the gateway, the latency peer and the load peer.

Shared by ``bench_latency`` and ``soak``. Everything stays on loopback (udp_loopback)
or on a local vcan interface.
"""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab import unit_scheduling

REPO = Path(__file__).resolve().parents[1]
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
PAGE_KB = os.sysconf("SC_PAGE_SIZE") // 1024
LOAD_RATE_FPS = 2000.0  # background load of unrelated ids, frames per second
START_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class Bus:
    """Where the benchmark runs: udp_loopback group:port or socketcan on a vcan."""

    interface: str
    channel: str
    port: int = 43113

    @property
    def label(self) -> str:
        return "loopback" if self.interface == "udp_loopback" else self.channel

    def args(self) -> list[str]:
        return ["--interface", self.interface, "--channel", self.channel, "--port",
                str(self.port)]


def loopback_bus() -> Bus:
    """A udp_loopback bus on a group and port nobody else uses."""
    rng = random.SystemRandom()
    group = f"239.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}"
    return Bus("udp_loopback", group, rng.randrange(20000, 60000))


def vcan_buses() -> list[Bus]:
    """vcan0 where the kernel has it (no vcan on machines without CAN support)."""
    return [Bus("socketcan", "vcan0")] if Path("/sys/class/net/vcan0").exists() else []


def cpu_seconds(pid: int) -> float:
    """utime + stime of ``pid`` from /proc/<pid>/stat (s)."""
    text = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    fields = text[text.rindex(")") + 2:].split()
    # fields[0] is the state (field 3 of stat); utime and stime are fields 14 and 15.
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS_PER_S


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` from /proc/<pid>/status VmRSS (MiB)."""
    for line in Path(f"/proc/{pid}/status").read_text(encoding="ascii").splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    msg = f"no VmRSS in /proc/{pid}/status"
    raise RuntimeError(msg)


class Gateway:
    """``asr-gateway run`` on ``bus`` in its own process (info logs to a temp file)."""

    def __init__(self, bus: Bus) -> None:
        self._dir = tempfile.TemporaryDirectory(prefix="asr-gateway-bench-")
        cfg = Path(self._dir.name) / "gateway.toml"
        cfg.write_text(
            f'[can]\ninterface = "{bus.interface}"\nchannel = "{bus.channel}"\n'
            f'port = {bus.port}\n\n[adaptation]\nreference = "fixed"\n'
            'fixed_reference_torque_nm = 260.0\n\n[logging]\nlevel = "info"\nformat = "json"\n',
            encoding="utf-8")
        self.log_path = Path(self._dir.name) / "gateway.log"
        self._log = self.log_path.open("w", encoding="utf-8")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", "run", "--config", str(cfg)],
            stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO)
        # As the unit runs it: systemd would set this before the first instruction.
        self.scheduling = unit_scheduling.apply(self.proc.pid, unit_scheduling.unit_scheduling())
        deadline = time.monotonic() + START_TIMEOUT_S
        while '"gateway.ready"' not in self.log_path.read_text(encoding="utf-8"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                log = self.log_path.read_text(encoding="utf-8")  # stop() deletes it
                self.stop()
                msg = f"gateway did not become ready:\n{log}"
                raise RuntimeError(msg)
            time.sleep(0.05)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        self._dir.cleanup()
        return self.proc.returncode


def start_load(bus: Bus, duration_s: float) -> subprocess.Popen[str]:
    """The background load process (2,000 frames/s of ids the gateway does not use)."""
    return subprocess.Popen(
        [sys.executable, "-m", "lab.load_peer", *bus.args(), "--rate-fps",
         str(LOAD_RATE_FPS), "--duration-s", str(duration_s)],
        stdout=subprocess.PIPE, text=True, cwd=REPO)


def start_peer(bus: Bus, extra: list[str]) -> subprocess.Popen[str]:
    """The latency peer process; its first stdout line says it is ready."""
    proc = subprocess.Popen([sys.executable, "-m", "lab.latency_peer", *bus.args(),
                             *extra], stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert proc.stdout is not None
    proc.stdout.readline()
    return proc


def finish(proc: subprocess.Popen[str], timeout_s: float) -> dict[str, Any]:
    """Wait for a peer and parse the JSON object on its last stdout line."""
    out, _ = proc.communicate(timeout=timeout_s)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    result: dict[str, Any] = json.loads(lines[-1])
    return result


# A missed slot within this of a machine stall is the machine's, not the gateway's.
STALL_MARGIN_S = 0.015


def near_stall(t: float, stalls: list[tuple[float, float]]) -> bool:
    """Tell whether monotonic time ``t`` lies within a machine stall (with the margin)."""
    return any(s - STALL_MARGIN_S <= t <= e + STALL_MARGIN_S for s, e in stalls)


def unexplained(slot_times: list[float], stalls: list[tuple[float, float]]) -> int:
    """Missed cycles that no machine stall explains."""
    return sum(1 for t in slot_times if not near_stall(t, stalls))
