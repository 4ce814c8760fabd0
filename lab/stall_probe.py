"""Machine stall probe: how long this machine stops running a process that wants to run.

``python -m lab.stall_probe`` sleeps 1 ms in a loop and, on SIGTERM,
prints the JSON list of [start, end] monotonic intervals where a 1 ms sleep took more
than ``STALL_THRESHOLD_S``. On a virtual machine the host can deschedule the guest for
100 ms and more; the benchmarks (``make bench``, ``make soak``) report how much of a run
the machine was stalled, and their figures outside those stalls beside the figures of
the whole run. It is a measuring tool: no pass/fail test excuses itself by it.

The host stalls each virtual CPU on its own: mostly together, but one may come back tens
of ms after the other. A process on the CPU that stayed stalled longer sees more of the
stall than a probe on the other one. So the probe runs one sleeper per CPU, each pinned
to its CPU (``--cpu N`` runs one sleeper only), and reports the union of their stalls.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

SLEEP_S = 0.001
STALL_THRESHOLD_S = 0.008  # a 1 ms sleep that takes 8 ms: the process was not scheduled
CHILD_STOP_TIMEOUT_S = 10.0
REPO = Path(__file__).resolve().parents[1]  # ``-m lab.stall_probe`` runs from here

Interval = tuple[float, float]


def union(intervals: list[Interval]) -> list[Interval]:
    """Merge overlapping [start, end] intervals; sorted by start."""
    merged: list[Interval] = []
    for start, end in sorted(intervals):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], end))
        else:
            merged.append((start, end))
    return merged


def _stop_on_sigterm() -> threading.Event:
    """An event that SIGTERM sets."""
    stopped = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopped.set())
    return stopped


def _sleep_and_watch(cpu: int | None) -> int:
    stopped = _stop_on_sigterm()
    if cpu is not None:
        os.sched_setaffinity(0, {cpu})
    stalls: list[Interval] = []
    print("ready", flush=True)
    # Each interval runs from the end of the last one, not from the start of the sleep:
    # a stop that falls between two sleeps (in the loop's own bytecodes) is a stall too.
    last = time.monotonic()
    while not stopped.is_set():
        time.sleep(SLEEP_S)
        end = time.monotonic()
        if end - last > STALL_THRESHOLD_S:
            stalls.append((last, end))
        last = end
    print(json.dumps(stalls), flush=True)
    return 0


def _probe_every_cpu() -> int:
    stopped = _stop_on_sigterm()
    children = [subprocess.Popen([sys.executable, "-m", "lab.stall_probe",
                                  "--cpu", str(cpu)], stdout=subprocess.PIPE, text=True)
                for cpu in sorted(os.sched_getaffinity(0))]
    for child in children:
        assert child.stdout is not None
        child.stdout.readline()
    print("ready", flush=True)
    while not stopped.is_set():
        time.sleep(0.05)
    stalls: list[Interval] = []
    for child in children:
        child.terminate()
        out, _ = child.communicate(timeout=CHILD_STOP_TIMEOUT_S)
        stalls += [(float(s), float(e)) for s, e in json.loads(out.strip().splitlines()[-1])]
    print(json.dumps(union(stalls)), flush=True)
    return 0


class StallProbe:
    """This probe in its own process; :meth:`stop` returns the stall intervals it saw."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "lab.stall_probe"],
                                     stdout=subprocess.PIPE, text=True, cwd=REPO)
        assert self.proc.stdout is not None
        self.proc.stdout.readline()  # "ready": every sleeper is running
        self.stalls: list[Interval] = []

    def stop(self) -> list[Interval]:
        """Stop probing; the [start, end] monotonic intervals of the stalls (s)."""
        if self.proc.poll() is None:
            self.proc.terminate()
        out, _ = self.proc.communicate(timeout=CHILD_STOP_TIMEOUT_S + 5.0)
        self.stalls = [(float(s), float(e)) for s, e in json.loads(out.strip().splitlines()[-1])]
        return self.stalls


def main(argv: list[str] | None = None) -> int:
    """Probe until SIGTERM; print the stall intervals."""
    parser = argparse.ArgumentParser(prog="python -m lab.stall_probe")
    parser.add_argument("--cpu", type=int, help="one sleeper pinned to this CPU only")
    args = parser.parse_args(argv)
    if args.cpu is not None:
        return _sleep_and_watch(args.cpu)
    return _probe_every_cpu()


if __name__ == "__main__":
    sys.exit(main())
