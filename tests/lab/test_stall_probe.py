"""The machine stall probe (lab.stall_probe) sees a process that is not run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from lab.stall_probe import StallProbe, union

REPO = Path(__file__).resolve().parents[2]
PAUSE_S = 0.06


def _start(*args: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen([sys.executable, "-m", "lab.stall_probe", *args],
                            stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    return proc


def _stop(proc: subprocess.Popen[str]) -> list[list[float]]:
    proc.terminate()
    out, _ = proc.communicate(timeout=15)
    assert proc.returncode == 0
    stalls: list[list[float]] = json.loads(out.strip().splitlines()[-1])
    return stalls


def test_union_merges_overlapping_intervals() -> None:
    assert union([(5.0, 6.0), (1.0, 2.0), (1.5, 3.0), (3.0, 4.0), (7.0, 7.5)]) == [
        (1.0, 4.0), (5.0, 6.0), (7.0, 7.5)]
    assert union([]) == []


def test_a_pinned_sleeper_reports_the_time_it_was_stopped() -> None:
    """SIGSTOP holds the process as a host stall would; the interval covers the pause."""
    cpu = min(os.sched_getaffinity(0))
    proc = _start("--cpu", str(cpu))
    time.sleep(0.1)
    before = time.monotonic()
    proc.send_signal(signal.SIGSTOP)
    time.sleep(PAUSE_S)
    proc.send_signal(signal.SIGCONT)
    after = time.monotonic()
    time.sleep(0.05)
    stalls = _stop(proc)
    covering = [(s, e) for s, e in stalls if s <= before + 0.002 and e >= before + PAUSE_S]
    assert covering, (before, after, stalls)
    assert all(e - s < 5.0 for s, e in stalls)


def test_the_default_probe_watches_every_cpu_and_reports_one_list() -> None:
    proc = _start()
    time.sleep(0.2)
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True,
                              check=False).stdout.split()
    assert len(children) == len(os.sched_getaffinity(0))
    os.kill(int(children[0]), signal.SIGSTOP)
    time.sleep(PAUSE_S)
    os.kill(int(children[0]), signal.SIGCONT)
    stalls = _stop(proc)
    assert any(e - s >= PAUSE_S for s, e in stalls), stalls
    assert stalls == [list(i) for i in union([(s, e) for s, e in stalls])]


def test_the_stall_probe_class_starts_and_stops_the_process() -> None:
    probe = StallProbe()
    time.sleep(0.1)
    stalls = probe.stop()
    assert probe.proc.returncode == 0
    assert stalls == probe.stalls
    assert all(isinstance(s, float) and isinstance(e, float) and e > s for s, e in stalls)
