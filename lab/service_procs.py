"""Processes around the service: the gateway itself, its config, the latency and load peers.

One way to start ``asr-gateway run`` (:func:`start_gateway`, a :class:`ServiceProcess`
whose JSON log is read as it comes), one config writer (:func:`write_gateway_config`) and
one source of per-run loopback groups (:func:`random_group`), for the benchmarks and the
tests alike. Everything stays on loopback (udp_loopback) or on a local vcan interface.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gateway.config import load_config
from lab import unit_scheduling

REPO = Path(__file__).resolve().parents[1]
CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
LOAD_RATE_FPS = 2000.0  # background load of unrelated ids, frames per second
# Interpreter start, imports, the DBC and the first bus open on a loaded 2-core machine.
START_TIMEOUT_S = 20.0
# SIGTERM runs the graceful stop (at most 2 s of ramp) before the exit.
STOP_TIMEOUT_S = 10.0
# The reader threads end once the process has closed its pipes; bounded for a stuck child.
READER_JOIN_TIMEOUT_S = 5.0
LOG_TAIL_LINES = 80  # of the service's output in an error message
WAIT_POLL_S = 0.01
# Administratively scoped groups (239.0.0.0/8, RFC 2365): a random one per run, so that
# runs at the same time never hear each other. 0 and 255 stay out of every octet.
_OCTET = (1, 255)
# High ports, clear of the well-known and most registered services; with a random group
# as well, two runs meet only if both numbers clash.
_PORTS = (20000, 60000)
# What the benchmarks measure: the fixed 260 Nm reference of the product's default motor.
BENCH_SETTINGS = '[adaptation]\nreference = "fixed"\nfixed_reference_torque_nm = 260.0\n'


def random_group() -> str:
    """A random administratively scoped IPv4 multicast group (239.x.y.z) for one run."""
    rng = random.SystemRandom()
    return "239." + ".".join(str(rng.randrange(*_OCTET)) for _ in range(3))


def random_port() -> int:
    """A random UDP port for one run's loopback bus."""
    return random.SystemRandom().randrange(*_PORTS)


@dataclass(frozen=True)
class Bus:
    """Where the gateway runs: udp_loopback group:port, or socketcan on ``channel``."""

    interface: str
    channel: str
    port: int = 43113

    @property
    def label(self) -> str:
        """A short name for figures: ``loopback`` or the interface's name."""
        return "loopback" if self.interface == "udp_loopback" else self.channel

    def args(self) -> list[str]:
        """The ``--interface/--channel/--port`` arguments of the peers."""
        return ["--interface", self.interface, "--channel", self.channel, "--port",
                str(self.port)]


def loopback_bus() -> Bus:
    """A udp_loopback bus on a group and port nobody else uses."""
    return Bus("udp_loopback", random_group(), random_port())


def vcan_buses() -> list[Bus]:
    """vcan0 where the kernel has it (no vcan on machines without CAN support)."""
    return [Bus("socketcan", "vcan0")] if Path("/sys/class/net/vcan0").exists() else []


def write_gateway_config(path: Path, bus: Bus, *, level: str = "info", extra: str = "") -> Path:
    """Write a gateway config for ``bus`` with JSON logs at ``level``; ``extra`` is more TOML.

    The file is loaded back before it is returned, so a writer that drifted from the
    config schema fails here, naming the field, not later in the started service.
    """
    path.write_text(
        f"[can]\ninterface = {json.dumps(bus.interface)}\nchannel = {json.dumps(bus.channel)}\n"
        f"port = {bus.port}\n\n[logging]\nlevel = {json.dumps(level)}\nformat = \"json\"\n\n"
        + extra,
        encoding="utf-8",
    )
    load_config(path)
    return path


class GatewayProcessError(RuntimeError):
    """The gateway process did not do what was awaited; the message carries its log."""


class ServiceProcess:
    """``python -m gateway.cli run --config FILE`` in its own process, its log lines collected.

    The environment is this process's without the systemd variables (``NOTIFY_SOCKET``,
    ``WATCHDOG_USEC``), plus ``env``; ``argv_prefix`` runs the command under another one
    (``unshare``, ``nice``); ``args`` are more options of ``run`` (``--record FILE``).
    The process gets its unit's scheduling, as systemd would give it, where that is
    permitted (``scheduling`` says what it got).
    """

    def __init__(self, config: Path, *, env: Mapping[str, str] | None = None,
                 argv_prefix: list[str] | None = None, args: Sequence[str] = ()) -> None:
        full_env = dict(os.environ)
        full_env.pop("NOTIFY_SOCKET", None)
        full_env.pop("WATCHDOG_USEC", None)
        full_env.update(env or {})
        cmd = [*(argv_prefix or []), sys.executable, "-m", "gateway.cli", "run",
               "--config", str(config), *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=full_env, cwd=REPO)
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

    @property
    def pid(self) -> int:
        """The service's process id."""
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

    def _read_err(self) -> None:
        assert self.proc.stderr is not None
        self._err.extend(self.proc.stderr)

    def line_count(self) -> int:
        """How many JSON log lines have been read so far (a mark for :meth:`wait_event`)."""
        with self._lock:
            return len(self.lines)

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
        """Wait until the log shows ``fault`` raised (or cleared) (s)."""
        deadline = time.monotonic() + timeout_s
        while self.fault_raised(fault) != raised:
            if time.monotonic() > deadline or self._exited():
                what = "fault.raised" if raised else "fault.cleared"
                msg = f"no {what} {fault} within {timeout_s} s; log:\n{self.log_text()}"
                raise GatewayProcessError(msg)
            time.sleep(WAIT_POLL_S)

    def wait_event(self, name: str, timeout_s: float = 10.0, *, after: int = 0,
                   **match: Any) -> dict[str, Any]:
        """Wait (s) for an event ``name`` whose fields include ``match``; return it.

        Only log lines from index ``after`` on count (see :meth:`line_count`).
        """
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                found = next((e for e in self.lines[after:] if e.get("event") == name
                              and all(e.get(k) == v for k, v in match.items())), None)
            if found is not None:
                return found
            if self._exited():
                break
            time.sleep(WAIT_POLL_S)
        msg = f"no {name} {match} within {timeout_s} s; log:\n{self.log_text()}"
        raise GatewayProcessError(msg)

    def _exited(self) -> bool:
        """Tell whether the process has exited; if so, its output has been read to the end."""
        if self.proc.poll() is None:
            return False
        self.wait()
        return True

    def log_text(self) -> str:
        """The last lines of the service's output and what it wrote to stderr."""
        with self._lock:
            return "".join(self.raw_stdout[-LOG_TAIL_LINES:]) + self.stderr + "".join(self._err)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Send ``sig`` and wait (s) for the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        return self.wait(timeout_s)

    def wait(self, timeout_s: float = STOP_TIMEOUT_S) -> int:
        """Wait (s) for the process to exit by itself (killed after ``timeout_s``)."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=READER_JOIN_TIMEOUT_S)
        self._err_reader.join(timeout=READER_JOIN_TIMEOUT_S)
        self.stderr += "".join(self._err)  # a second wait() adds nothing
        self._err.clear()
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()
        return self.proc.returncode


def start_gateway(config_path: Path, *, env: Mapping[str, str] | None = None,
                  argv_prefix: list[str] | None = None, args: Sequence[str] = (),
                  ready_timeout_s: float | None = START_TIMEOUT_S) -> ServiceProcess:
    """Start ``asr-gateway run --config config_path``; wait (s) until it logs gateway.ready.

    ``ready_timeout_s=None`` returns at once (a start that is meant to fail).

    :raises GatewayProcessError: when it exits or is not ready in time (it is stopped)
    """
    service = ServiceProcess(config_path, env=env, argv_prefix=argv_prefix, args=args)
    if ready_timeout_s is not None:
        try:
            service.wait_event("gateway.ready", ready_timeout_s)
        except GatewayProcessError:
            service.stop()
            raise
    return service


@contextlib.contextmanager
def gateway_on(bus: Bus, *, level: str = "info",
               extra: str = BENCH_SETTINGS) -> Iterator[ServiceProcess]:
    """The gateway on ``bus`` with a config in a temporary directory; stopped on exit."""
    with tempfile.TemporaryDirectory(prefix="asr-gateway-") as tmp:
        config = write_gateway_config(Path(tmp) / "gateway.toml", bus, level=level,
                                      extra=extra)
        service = start_gateway(config)
        try:
            yield service
        finally:
            service.stop()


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
    """Wait (s) for a peer and parse the JSON object on its last stdout line."""
    out, _ = proc.communicate(timeout=timeout_s)
    lines = [ln for ln in out.splitlines() if ln.strip()]
    result: dict[str, Any] = json.loads(lines[-1])
    return result


# A missed slot within this of a machine stall is the machine's, not the gateway's (s).
STALL_MARGIN_S = 0.015


def near_stall(t: float, stalls: list[tuple[float, float]]) -> bool:
    """Tell whether monotonic time ``t`` (s) lies within a machine stall (with the margin)."""
    return any(s - STALL_MARGIN_S <= t <= e + STALL_MARGIN_S for s, e in stalls)


def unexplained(slot_times: list[float], stalls: list[tuple[float, float]]) -> int:
    """Missed cycles that no machine stall explains (benchmark figures, never a test)."""
    return sum(1 for t in slot_times if not near_stall(t, stalls))


def machine_steal_s() -> float:
    """CPU time the hypervisor took from this machine's CPUs since boot, all CPUs (s).

    The ``steal`` column of /proc/stat's ``cpu`` line: time a virtual CPU wanted to run
    and the host ran something else. It comes in slices too short for the stall probe,
    and slows every process of a benchmark alike.
    """
    fields = Path("/proc/stat").read_text(encoding="ascii").splitlines()[0].split()
    return int(fields[8]) / CLOCK_TICKS_PER_S
