"""The benchmarks run the gateway under its unit's scheduling (lab.unit_scheduling)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from lab.unit_scheduling import Scheduling, apply, realtime_priority, unit_scheduling


def test_the_unit_asks_for_fifo_below_the_interrupt_threads() -> None:
    sched = unit_scheduling()
    assert sched.policy == "fifo"
    assert 1 <= sched.priority < 50  # threaded IRQ handlers run at 50
    assert sched.nice == -5


def test_a_unit_without_scheduling_settings_gives_the_default(tmp_path: Path) -> None:
    unit = tmp_path / "x.service"
    unit.write_text("[Unit]\nNice=3\n[Service]\nExecStart=/bin/true\n# Nice=7\n",
                    encoding="utf-8")
    assert unit_scheduling(unit) == Scheduling(None, 0, 0)


def test_an_unknown_policy_is_an_error_naming_the_unit(tmp_path: Path) -> None:
    unit = tmp_path / "y.service"
    unit.write_text("[Service]\nCPUSchedulingPolicy=deadline\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"y\.service: CPUSchedulingPolicy=deadline"):
        unit_scheduling(unit)


def test_apply_sets_every_thread_of_a_process() -> None:
    """A child with two threads gets the policy on both (needs root or CAP_SYS_NICE)."""
    code = ("import threading, time, sys\n"
            "threading.Thread(target=time.sleep, args=(5,), daemon=True).start()\n"
            "print('up', flush=True); time.sleep(5)\n")
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                          text=True) as proc:
        try:
            assert proc.stdout is not None
            assert proc.stdout.readline().strip() == "up"
            got = apply(proc.pid, Scheduling("fifo", 7, -2))
            tids = [int(t.name) for t in Path(f"/proc/{proc.pid}/task").iterdir()]
            assert len(tids) == 2
            if "not permitted" in got:
                assert os.geteuid() != 0, got
                pytest.skip(f"not permitted here: {got}")
            assert got == "SCHED_FIFO 7, nice -2"
            for tid in tids:
                assert os.sched_getscheduler(tid) == os.SCHED_FIFO
                assert os.sched_getparam(tid).sched_priority == 7
                assert os.getpriority(os.PRIO_PROCESS, tid) == -2
            assert realtime_priority(proc.pid) == 7
        finally:
            proc.kill()
            proc.wait()
    assert realtime_priority(os.getpid()) == 0
