"""Soak: the gateway at full load for a long run, then a barrage; RSS drift, missed cycles.

``python -m benchmarks.soak --out build/soak.json [--duration-s 600] [--barrage-s 10]``
(``make soak``). Full load: the latency peer's ESP/VCU/inverter traffic with an ASR step
every 10 ms, and 2,000 frames/s of unrelated ids. RSS is sampled every few seconds; the
drift is the end value minus the value after the warm-up (imports, caches and the
allocator's arenas settle in the first minute). Missed cycles, late frames and the
gateway's scheduling are defined as in ``benchmarks.bench_latency``.

Then, on the same gateway process, the barrage (``soak_barrage_*``): a 50,000
datagrams/s hostile flood with its own partners (:func:`lab.barrage.run_barrage`, as in
``benchmarks.bench_flood``): the GW_InverterCommand period p99 and max outside machine
stalls and of all periods, ``service_cpu_pct``, the flood rate reached, with the targets
of issue 9, and how much the RSS grew under it. The gateway must still stop with exit
code 0 after it. Writes the same JSON list as ``python -m benchmarks``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks.__main__ import format_table
from benchmarks.bench_flood import barrage_results
from benchmarks.result import BenchResult
from lab.barrage import run_barrage
from lab.service_procs import (
    cpu_seconds,
    finish,
    gateway_on,
    loopback_bus,
    rss_mb,
    start_load,
    start_peer,
    unexplained,
)
from lab.stall_probe import StallProbe
from lab.stats import percentile
from lab.unit_scheduling import realtime_priority

DEFAULT_DURATION_S = 600.0
MIN_DURATION_S = 5.0  # below this the warm-up (a fifth of the run) leaves no drift to see
RSS_SAMPLE_INTERVAL_S = 2.0
MAX_WARMUP_S = 60.0  # warm-up is a fifth of the run, at most a minute
RSS_DRIFT_TARGET_MB = 1.0
MISSED_CYCLES_TARGET = 0.0
DEFAULT_BARRAGE_S = 10.0  # as long as the flood benchmark's
MIN_BARRAGE_S = 1.0  # a flood of 50k datagrams/s for a second: about 100 command periods


def soak(duration_s: float,
         barrage_s: float = DEFAULT_BARRAGE_S) -> tuple[list[BenchResult], dict[str, object]]:
    """Run the soak for ``duration_s``, then the barrage for ``barrage_s``.

    Returns the figures and the raw RSS samples of the soak phase.
    """
    bus = loopback_bus()
    warmup_s = min(MAX_WARMUP_S, duration_s / 5.0)
    rss: list[tuple[float, float]] = []
    with gateway_on(bus) as gw:
        # The soak's probe runs at default priority, as in the latency benchmark; the
        # barrage brings its own, above the flood's load.
        probe = StallProbe()
        try:
            load = start_load(bus, duration_s + 30)
            try:
                start = time.monotonic()
                cpu0 = cpu_seconds(gw.pid)
                peer = start_peer(bus, ["--duration-s", str(duration_s)])
                # Not peer.poll(): the peer's result (every latency) is larger than a pipe
                # buffer, so it only exits once finish() reads its output.
                while time.monotonic() - start < duration_s:
                    rss.append((time.monotonic() - start, rss_mb(gw.pid)))
                    time.sleep(RSS_SAMPLE_INTERVAL_S)
                result = finish(peer, 60)
                elapsed = time.monotonic() - start
                cpu_pct = 100.0 * (cpu_seconds(gw.pid) - cpu0) / elapsed
                rss.append((elapsed, rss_mb(gw.pid)))
                rt_priority = realtime_priority(gw.pid)
            finally:
                load.terminate()
                load.communicate(timeout=10)
        finally:
            stalls = probe.stop()
        rss_before_barrage = rss_mb(gw.pid)
        barrage = run_barrage(gw.pid, bus, barrage_s)
        rss_growth = rss_mb(gw.pid) - rss_before_barrage
        code = gw.stop()
    if code != 0:
        msg = f"gateway exited {code} after SIGTERM"
        raise RuntimeError(msg)
    after_warmup = next(v for t, v in rss if t >= warmup_s)
    drift = rss[-1][1] - after_warmup
    lat = result["latencies_ms"]
    results = [
        BenchResult("soak_rss_drift_mb", drift, "MiB", RSS_DRIFT_TARGET_MB, "lower"),
        BenchResult("soak_missed_cycles", float(result["missed_cycles"]), "cycles",
                    MISSED_CYCLES_TARGET, "lower"),
        BenchResult("soak_missed_cycles_not_machine_stall",
                    float(unexplained(result["missed_slot_times"], stalls)), "cycles",
                    MISSED_CYCLES_TARGET, "lower"),
        BenchResult("soak_late_feedback_frames", float(result["late_feedback_frames"]),
                    "frames", None, "lower"),
        BenchResult("soak_service_rt_priority", float(rt_priority), "SCHED_FIFO prio", None,
                    "higher"),
        BenchResult("soak_feedback_cycles", float(result["feedback_cycles"]), "cycles", None,
                    "higher"),
        BenchResult("soak_machine_stall_time_pct",
                    100.0 * sum(e - s for s, e in stalls if s >= start) / elapsed,
                    "% of the run", None, "lower"),
        BenchResult("soak_machine_stall_max_ms",
                    max(((e - s) * 1e3 for s, e in stalls), default=0.0), "ms", None, "lower"),
        BenchResult("soak_rss_mb", rss[-1][1], "MiB", None, "lower"),
        BenchResult("soak_service_cpu_pct", cpu_pct, "% of one core", None, "lower"),
        BenchResult("soak_latency_p99_ms", percentile(lat, 0.99), "ms", None, "lower"),
        BenchResult("soak_duration_s", elapsed, "s", None, "higher"),
        *barrage_results("soak_barrage", barrage),
        BenchResult("soak_barrage_rss_growth_mb", rss_growth, "MiB", None, "lower"),
    ]
    raw: dict[str, object] = {"rss_samples": rss, "warmup_s": warmup_s,
                              "max_feedback_gap_ms": result["max_feedback_gap_ms"],
                              "samples": len(lat)}
    return results, raw


def main(argv: Sequence[str] | None = None) -> int:
    """Run the soak, print the figures, write the JSON list."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--duration-s", type=float, default=DEFAULT_DURATION_S,
                        help="the soak phase (s)")
    parser.add_argument("--barrage-s", type=float, default=DEFAULT_BARRAGE_S,
                        help="the hostile flood after it (s)")
    args = parser.parse_args(argv)
    if args.duration_s < MIN_DURATION_S:
        parser.error(f"--duration-s must be at least {MIN_DURATION_S:g}")
    if args.barrage_s < MIN_BARRAGE_S:
        parser.error(f"--barrage-s must be at least {MIN_BARRAGE_S:g}")
    results, raw = soak(args.duration_s, args.barrage_s)
    print(format_table(results))
    samples = raw["rss_samples"]
    assert isinstance(samples, list)
    print(f"RSS samples: {len(samples)}, warm-up {raw['warmup_s']} s")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps([r.to_json() for r in results], indent=2) + "\n",
                        encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
