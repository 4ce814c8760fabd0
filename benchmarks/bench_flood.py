"""The cycle under a hostile flood: GW_InverterCommand period at 50,000 datagrams/s.

Four processes besides this one, all on one udp_loopback group (nothing leaves ``lo``):
the gateway (``asr-gateway run`` under its unit's scheduling), the partners (ESP, VCU and
inverter every 10 ms, recording the kernel receive time of every GW_InverterCommand), the
flood (``lab.flood_peer flood``: garbage, malformed frames, frames with broken CRC,
FD, remote, wrong DLC, forged error frames, replayed ASR frames; bounded to rate x
duration datagrams) and the stall probe, whose sleepers run one real-time priority above
the gateway (where permitted), so that the flood's own load is not taken for machine
stalls. The partners run alone for a second first, so the drive is NORMAL before the
flood starts.

Figures over the flood window: the period between consecutive commands (event sends are
commands too) p99 and max, outside machine stalls (a period that a stall of the probe
overlaps, with the benchmarks' 15 ms margin, is left out and counted) and of all periods;
``service_cpu_pct`` (utime + stime of the gateway over the window, % of one core); the
flood rate achieved; the machine stall share; commands lost between the gateway and the
recorder (alive-counter steps above one: such a loss looks like a gap, so it should be 0).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.result import BenchResult
from lab import unit_scheduling
from lab.service_procs import REPO, cpu_seconds, gateway_on, loopback_bus, near_stall
from lab.stall_probe import StallProbe
from lab.stats import percentile
from lab.unit_scheduling import realtime_priority

FLOOD_RATE_DPS = 50_000.0
FLOOD_S = 10.0
QUICK_FLOOD_S = 3.0
PARTNERS_ALONE_S = 1.0  # before the flood: the drive comes up to NORMAL
AFTER_S = 0.5  # the partners go on briefly after the flood
TARGETS = {"p99": 15.0, "max": 30.0}
PROBE_PRIORITY_ABOVE = 1  # the probe's real-time priority above the gateway's
RESULT_TIMEOUT_S = 60.0


def _children(pid: int) -> list[int]:
    """Process ids whose parent is ``pid`` (from /proc/<n>/stat)."""
    out = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text(encoding="ascii")
        except OSError:
            continue  # it exited meanwhile
        if int(stat[stat.rindex(")") + 2:].split()[1]) == pid:
            out.append(int(entry.name))
    return out


def _probe_above_the_load(probe: StallProbe) -> int:
    """Run the probe's sleepers above the gateway's real-time priority; return it (0: not).

    Under a flood the machine is busy by design: a sleeper of default priority then waits
    for a CPU and reports the benchmark's own load as machine stalls. Above every process
    of the benchmark, what it still sees is time the machine itself did not run it.
    """
    priority = unit_scheduling.unit_scheduling().priority + PROBE_PRIORITY_ABOVE
    sleepers = [probe.proc.pid, *_children(probe.proc.pid)]
    try:
        for pid in sleepers:
            os.sched_setscheduler(pid, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return 0
    return priority


def _start(role: str, bus_args: list[str], duration_s: float,
           extra: list[str] | None = None) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "lab.flood_peer", role, *bus_args,
                             "--duration-s", str(duration_s), *(extra or [])],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert proc.stdout is not None
    proc.stdout.readline()  # "ready"
    return proc


def _result(proc: subprocess.Popen[str]) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=RESULT_TIMEOUT_S)
    value: dict[str, Any] = json.loads([ln for ln in out.splitlines() if ln.strip()][-1])
    return value


def measure(flood_s: float) -> dict[str, float]:
    """One run: the gateway, the partners, the flood; the figures of the flood window."""
    bus = loopback_bus()
    bus_args = ["--channel", bus.channel, "--port", str(bus.port)]
    probe = StallProbe()
    try:
        probe_priority = _probe_above_the_load(probe)
        with gateway_on(bus) as gw:
            partners = _start("partner", bus_args, PARTNERS_ALONE_S + flood_s + AFTER_S + 5.0)
            time.sleep(PARTNERS_ALONE_S)
            cpu0 = cpu_seconds(gw.pid)
            t0 = time.monotonic()
            flood = _start("flood", bus_args, flood_s, ["--rate-dps", str(FLOOD_RATE_DPS)])
            flooded = _result(flood)
            t1 = time.monotonic()
            cpu1 = cpu_seconds(gw.pid)
            rt_priority = realtime_priority(gw.pid)
            time.sleep(AFTER_S)
            partners.terminate()
            seen = _result(partners)
    finally:
        stalls = probe.stop()
    stamped = [(t, c) for t, c in zip(seen["command_times"], seen["command_counters"],
                                      strict=True) if t0 <= t <= t1]
    times = [t for t, _ in stamped]
    periods = [(a, b) for a, b in itertools.pairwise(times)]
    # Every command sent advances the alive counter by one: a larger step is a command the
    # gateway sent that the recorder never saw (lost on the way, not late).
    lost = sum((b - a) % 16 - 1 for (_, a), (_, b) in itertools.pairwise(stamped)
               if a >= 0 and b >= 0)
    clean = [(b - a) * 1e3 for a, b in periods
             if not any(near_stall(t, stalls) for t in (a, b))
             and not any(s < b and e > a for s, e in stalls)]
    every = [(b - a) * 1e3 for a, b in periods]
    window_s = t1 - t0
    stalled_s = sum(max(0.0, min(e, t1) - max(s, t0)) for s, e in stalls)
    return {
        "p99": percentile(clean, 0.99),
        "max": max(clean),
        "p99_all": percentile(every, 0.99),
        "max_all": max(every),
        "periods_left_out": float(len(every) - len(clean)),
        "cpu": (cpu1 - cpu0) / window_s * 100.0,
        "rate": flooded["sent"] / flooded["seconds"],
        "stall_pct": stalled_s / window_s * 100.0,
        "lost_commands": float(lost),
        "rt_priority": float(rt_priority),
        "probe_priority": float(probe_priority),
    }


def run(quick: bool) -> list[BenchResult]:
    """The flood figures (quick: a 3 s flood, else 10 s)."""
    m = measure(QUICK_FLOOD_S if quick else FLOOD_S)
    return [
        BenchResult("flood_inverter_command_period_p99_ms", m["p99"], "ms", TARGETS["p99"],
                    "lower"),
        BenchResult("flood_inverter_command_period_max_ms", m["max"], "ms", TARGETS["max"],
                    "lower"),
        BenchResult("flood_inverter_command_period_p99_ms_all", m["p99_all"], "ms", None,
                    "lower"),
        BenchResult("flood_inverter_command_period_max_ms_all", m["max_all"], "ms", None,
                    "lower"),
        BenchResult("flood_periods_in_machine_stalls", m["periods_left_out"], "periods",
                    None, "lower"),
        BenchResult("flood_service_cpu_pct", m["cpu"], "%", None, "lower"),
        BenchResult("flood_datagrams_per_s", m["rate"], "datagrams/s", None, "higher"),
        BenchResult("flood_machine_stall_time_pct", m["stall_pct"], "%", None, "lower"),
        BenchResult("flood_commands_lost_in_transit", m["lost_commands"], "frames", None,
                    "lower"),
        BenchResult("flood_service_rt_priority", m["rt_priority"], "priority", None, "higher"),
        BenchResult("flood_stall_probe_rt_priority", m["probe_priority"], "priority", None,
                    "higher"),
    ]
