"""A hostile flood against a running gateway, and the GW_InverterCommand period under it.

One measurement for the flood benchmark (``benchmarks.bench_flood``, a gateway of its own)
and the soak's barrage phase (``benchmarks.soak``, the gateway that ran the soak). Three
processes besides the caller's gateway, all on its udp_loopback group (nothing leaves
``lo``): the partners (``lab.flood_peer partner``: ESP, VCU and inverter every 10 ms,
recording the kernel receive time of every GW_InverterCommand), the flood
(``lab.flood_peer flood``: garbage, malformed frames, frames with broken CRC, FD, remote,
wrong DLC, forged error frames, replayed ASR frames; bounded to rate x duration
datagrams) and the stall probe, whose sleepers run one real-time priority above the
gateway (where permitted), so that the flood's own load is not taken for machine stalls.
The partners run alone for a second first, so the drive is NORMAL before the flood starts.

Figures over the flood window (:class:`BarrageFigures`): the period between consecutive
commands (event sends are commands too) p99 and max, outside machine stalls (a period that
a stall of the probe overlaps, with the benchmarks' 15 ms margin, is left out and counted)
and of all periods; ``service_cpu_pct`` (utime + stime of the gateway over the window, %
of one core); the flood rate achieved, beside the rate asked; the machine stall share
and the hypervisor's steal time (a loaded host slows every process alike);
commands lost between the gateway and the recorder (alive-counter steps above one: such a
loss looks like a gap, so it should be 0).
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lab import unit_scheduling
from lab.service_procs import REPO, Bus, cpu_seconds, machine_steal_s, near_stall
from lab.stall_probe import Interval, StallProbe
from lab.stats import percentile

FLOOD_RATE_DPS = 50_000.0
# Issue 9, item 6: the command period under the flood, outside machine stalls (ms).
PERIOD_P99_TARGET_MS = 15.0
PERIOD_MAX_TARGET_MS = 30.0
# The flood counts as offered when it reached this share of the rate asked: it starts on
# a 1 ms tick and its first and last ticks are partial.
RATE_REACHED_SHARE = 0.98
PARTNERS_ALONE_S = 1.0  # before the flood: the drive comes up to NORMAL
AFTER_S = 0.5  # the partners go on briefly after the flood
PARTNERS_MARGIN_S = 5.0  # the partners' own bound beyond the run, should stopping fail
PROBE_PRIORITY_ABOVE = 1  # the probe's real-time priority above the gateway's
RESULT_TIMEOUT_S = 60.0
ALIVE_COUNTER_MODULO = 16  # the E2E alive counter of GW_InverterCommand (4 bits)


@dataclass(frozen=True, slots=True)
class PeriodFigures:
    """The command periods of one window (ms); ``p99_ms``/``max_ms`` outside machine stalls.

    Those two are None when every period lies in a stall (nothing left to judge).
    """

    p99_ms: float | None
    max_ms: float | None
    p99_all_ms: float
    max_all_ms: float
    periods: int
    periods_left_out: int
    commands: int
    lost_commands: int


@dataclass(frozen=True, slots=True)
class BarrageFigures:
    """What one barrage measured: the periods, the gateway's CPU and the flood's rate."""

    periods: PeriodFigures
    service_cpu_pct: float  # % of one core over the flood window
    rate_dps: float  # datagrams per second the flood sent
    asked_rate_dps: float
    forfeited: int  # datagrams the flood could not send in time (it was not run)
    stall_pct: float  # machine stalls, % of the flood window
    steal_pct: float  # CPU time the hypervisor took, % of the window on all CPUs
    probe_priority: int  # the probe's real-time priority (0: not raised)


def period_figures(command_times: Sequence[float], counters: Sequence[int], t0: float,
                   t1: float, stalls: Sequence[Interval]) -> PeriodFigures:
    """The periods of the commands received in [t0, t1] (monotonic s) and their losses.

    ``counters`` are the commands' alive counters (-1: none); a step above one between
    two commands is a command the recorder never saw. A period that a stall overlaps, or
    that starts or ends near one, is left out of ``p99_ms``/``max_ms``.

    :raises ValueError: with fewer than two commands in the window
    """
    stamped = [(t, c) for t, c in zip(command_times, counters, strict=True) if t0 <= t <= t1]
    if len(stamped) < 2:
        msg = f"{len(stamped)} commands in the flood window: no period to measure"
        raise ValueError(msg)
    times = [t for t, _ in stamped]
    periods = list(itertools.pairwise(times))
    lost = sum((b - a) % ALIVE_COUNTER_MODULO - 1 for (_, a), (_, b)
               in itertools.pairwise(stamped) if a >= 0 and b >= 0)
    stall_list = list(stalls)
    clean = [(b - a) * 1e3 for a, b in periods
             if not any(near_stall(t, stall_list) for t in (a, b))
             and not any(s < b and e > a for s, e in stall_list)]
    every = [(b - a) * 1e3 for a, b in periods]
    return PeriodFigures(
        p99_ms=percentile(clean, 0.99) if clean else None,
        max_ms=max(clean) if clean else None,
        p99_all_ms=percentile(every, 0.99),
        max_all_ms=max(every),
        periods=len(every),
        periods_left_out=len(every) - len(clean),
        commands=len(stamped),
        lost_commands=lost,
    )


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


def probe_above_the_load(probe: StallProbe) -> int:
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


def _start(role: str, bus: Bus, duration_s: float,
           extra: list[str] | None = None) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "lab.flood_peer", role, "--channel",
                             bus.channel, "--port", str(bus.port), "--duration-s",
                             str(duration_s), *(extra or [])],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert proc.stdout is not None
    proc.stdout.readline()  # "ready"
    return proc


def _result(proc: subprocess.Popen[str]) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=RESULT_TIMEOUT_S)
    value: dict[str, Any] = json.loads([ln for ln in out.splitlines() if ln.strip()][-1])
    return value


def run_barrage(gateway_pid: int, bus: Bus, flood_s: float,
                rate_dps: float = FLOOD_RATE_DPS) -> BarrageFigures:
    """Flood the gateway ``gateway_pid`` on ``bus`` for ``flood_s`` at ``rate_dps``.

    The gateway must be running on ``bus`` with no other partners: the barrage brings its
    own.
    """
    probe = StallProbe()
    try:
        probe_priority = probe_above_the_load(probe)
        partners = _start("partner", bus,
                          PARTNERS_ALONE_S + flood_s + AFTER_S + PARTNERS_MARGIN_S)
        time.sleep(PARTNERS_ALONE_S)
        cpu0 = cpu_seconds(gateway_pid)
        steal0 = machine_steal_s()
        t0 = time.monotonic()
        flood = _start("flood", bus, flood_s, ["--rate-dps", str(rate_dps)])
        flooded = _result(flood)
        t1 = time.monotonic()
        cpu1 = cpu_seconds(gateway_pid)
        steal1 = machine_steal_s()
        time.sleep(AFTER_S)
        partners.terminate()
        seen = _result(partners)
    finally:
        stalls = probe.stop()
    window_s = t1 - t0
    stalled_s = sum(max(0.0, min(e, t1) - max(s, t0)) for s, e in stalls)
    return BarrageFigures(
        periods=period_figures(seen["command_times"], seen["command_counters"], t0, t1,
                               stalls),
        service_cpu_pct=(cpu1 - cpu0) / window_s * 100.0,
        rate_dps=flooded["sent"] / flooded["seconds"],
        asked_rate_dps=rate_dps,
        forfeited=int(flooded["forfeited"]),
        stall_pct=stalled_s / window_s * 100.0,
        steal_pct=(steal1 - steal0) / (window_s * (os.cpu_count() or 1)) * 100.0,
        probe_priority=probe_priority,
    )
