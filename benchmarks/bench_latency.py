"""Latency from an ESP ASR frame to the inverter command that reflects it, through the service.

Three processes besides this one: the gateway (``asr-gateway run``), the latency peer
(plays ESP, VCU and inverter, sends the ASR steps, times the response) and a load peer
(2,000 frames/s of unrelated ids). Over the loopback bus, and over vcan0 where the kernel
has it. CPU is utime+stime of the gateway over the measurement (% of one core), RSS its
VmRSS at the end.

The gateway runs under its unit's scheduling (``deploy/asr-gateway.service``: SCHED_FIFO
20), applied as systemd would (``lab.unit_scheduling``); where that is not
permitted it runs with the default policy and ``service_rt_priority`` says 0.

A missed cycle is a 10 ms cycle whose GW_TorqueFeedback never reached the peer: the
gateway skipped it or it was lost (``lab.cycle_slots``). A frame that came late
but came is not missed; those are counted apart (``late_feedback_frames``, more than
half a period late) with the longest gap between frames. A fourth process
(``lab.stall_probe``, one sleeper pinned to each CPU) sleeps 1 ms in a loop and
records when the machine did not run it for 8 ms or more: on a virtual machine the host
deschedules the guest, for 100 ms and more. Missed cycles during such a stall are
reported apart, with the stall figures (``machine_stall_time_pct``: the share of the run
the machine was stalled), so the gateway's own misses stay visible. The same goes for
the latency: p50 and p99 of all samples (the targets of the issue), and beside them
(``*_not_machine_stall``) of the samples that no stall touched. A stall delays the
samples in flight and, through the backlog it leaves, the next few.

The peer times the gateway, not itself (see ``lab.latency_peer``): a frame's
arrival is its kernel receive timestamp, the send time is taken right before the send
call. How much later the peer's own Python saw the responses is reported beside the
latency (``peer_receive_delay_*``), and so are the ASR steps whose response did not
arrive before the next step was due (``latency_unmatched_steps``: they are not in the
percentiles) and the peer's own skipped send deadlines.
"""

from __future__ import annotations

import statistics
import time

from benchmarks.result import BenchResult
from lab.service_procs import (
    Bus,
    cpu_seconds,
    finish,
    gateway_on,
    loopback_bus,
    near_stall,
    rss_mb,
    start_load,
    start_peer,
    unexplained,
    vcan_buses,
)
from lab.stall_probe import StallProbe
from lab.stats import percentile
from lab.unit_scheduling import realtime_priority

SAMPLES = 10_000
QUICK_SAMPLES = 500
# About 1.25 samples per 10 ms cycle on average (the ramp back up is not timed).
SECONDS_PER_SAMPLE = 0.0125
TARGETS = {"p50": 0.5, "p99": 2.0, "missed": 0.0, "cpu": 25.0, "rss": 80.0}
PERIOD_S = 0.010  # the ASR step period (the peer's send cycle)


def measure(bus: Bus, samples: int) -> dict[str, float]:
    """Run the gateway, the load and the peer on ``bus``; the figures of one run."""
    budget_s = samples * SECONDS_PER_SAMPLE * 2 + 30
    probe = StallProbe()
    try:
        with gateway_on(bus) as gw:
            load = start_load(bus, budget_s)
            try:
                time.sleep(0.5)  # load running before the measurement starts
                cpu0, t0 = cpu_seconds(gw.pid), time.monotonic()
                peer = start_peer(bus, ["--samples", str(samples), "--timeout-s",
                                        str(budget_s)])
                result = finish(peer, budget_s + 30)
                cpu1, t1 = cpu_seconds(gw.pid), time.monotonic()
                rss = rss_mb(gw.pid)
                rt_priority = realtime_priority(gw.pid)
            finally:
                load.terminate()
                load.communicate(timeout=10)
            code = gw.stop()
    finally:
        stalls = probe.stop()
    lat = result["latencies_ms"]
    # The same samples without those sent within a machine stall (or its margin): what the
    # gateway does while the machine runs it. Reported beside the figures of all samples.
    clear = [ms for ms, t in zip(lat, result["latency_send_times"], strict=True)
             if not near_stall(t + ms / 2e3, stalls)]
    stall_ms = [(e - s) * 1e3 for s, e in stalls if s >= t0]
    if len(lat) < samples:
        msg = f"{bus.label}: only {len(lat)} of {samples} samples ({result})"
        raise RuntimeError(msg)
    if code != 0:
        msg = f"{bus.label}: gateway exited {code} after SIGTERM"
        raise RuntimeError(msg)
    return {
        "p50": percentile(lat, 0.50),
        "p50_clear": percentile(clear, 0.50),
        "p99_clear": percentile(clear, 0.99),
        "near_stall": float(len(lat) - len(clear)),
        "p99": percentile(lat, 0.99),
        "p999": percentile(lat, 0.999),
        "max": max(lat),
        "mean": statistics.fmean(lat),
        "missed": float(result["missed_cycles"]),
        "missed_unexplained": float(unexplained(result["missed_slot_times"], stalls)),
        "late": float(result["late_feedback_frames"]),
        "max_gap": float(result["max_feedback_gap_ms"]),
        "rt_priority": float(rt_priority),
        "stall_max": max(stall_ms, default=0.0),
        "stalls_per_min": 60.0 * len(stall_ms) / (t1 - t0),
        "stall_pct": 100.0 * sum(stall_ms) / 1e3 / (t1 - t0),
        "cycles": float(result["feedback_cycles"]),
        "cpu": 100.0 * (cpu1 - cpu0) / (t1 - t0),
        "rss": rss,
        "unmatched": float(result["unmatched"]),
        # The response to a step sent at t was due in [t, t + one period].
        "unmatched_unexplained": float(unexplained(
            [t + PERIOD_S / 2 for t in result["unmatched_times"]], stalls)),
        "receive_delay_p50": float(result["receive_delay_p50_ms"] or 0.0),
        "receive_delay_p99": float(result["receive_delay_p99_ms"] or 0.0),
        "peer_skipped": float(result["peer_skipped_cycles"]),
    }


def run(quick: bool) -> list[BenchResult]:
    """The latency figures over the loopback bus (and vcan0 where present)."""
    samples = QUICK_SAMPLES if quick else SAMPLES
    out: list[BenchResult] = []
    for bus in [loopback_bus(), *vcan_buses()]:
        m = measure(bus, samples)
        suffix = "" if bus.interface == "udp_loopback" else f"_{bus.label}"
        out += [
            BenchResult(f"latency_p50_ms{suffix}", m["p50"], "ms", TARGETS["p50"], "lower"),
            BenchResult(f"latency_p99_ms{suffix}", m["p99"], "ms", TARGETS["p99"], "lower"),
            BenchResult(f"latency_p999_ms{suffix}", m["p999"], "ms", None, "lower"),
            BenchResult(f"latency_max_ms{suffix}", m["max"], "ms", None, "lower"),
            BenchResult(f"missed_cycles{suffix}", m["missed"], "cycles", TARGETS["missed"],
                        "lower"),
            BenchResult(f"missed_cycles_not_machine_stall{suffix}", m["missed_unexplained"],
                        "cycles", TARGETS["missed"], "lower"),
            BenchResult(f"late_feedback_frames{suffix}", m["late"], "frames", None, "lower"),
            BenchResult(f"max_feedback_gap_ms{suffix}", m["max_gap"], "ms", None, "lower"),
            BenchResult(f"machine_stall_max_ms{suffix}", m["stall_max"], "ms", None, "lower"),
            BenchResult(f"feedback_cycles{suffix}", m["cycles"], "cycles", None, "higher"),
            BenchResult(f"machine_stall_time_pct{suffix}", m["stall_pct"], "% of the run", None,
                        "lower"),
            BenchResult(f"machine_stalls_per_min{suffix}", m["stalls_per_min"], "1/min", None,
                        "lower"),
            BenchResult(f"service_cpu_pct{suffix}", m["cpu"], "% of one core", TARGETS["cpu"],
                        "lower"),
            BenchResult(f"service_rss_mb{suffix}", m["rss"], "MiB", TARGETS["rss"], "lower"),
            BenchResult(f"service_rt_priority{suffix}", m["rt_priority"], "SCHED_FIFO prio",
                        None, "higher"),
            BenchResult(f"latency_p50_ms_not_machine_stall{suffix}", m["p50_clear"], "ms",
                        TARGETS["p50"], "lower"),
            BenchResult(f"latency_p99_ms_not_machine_stall{suffix}", m["p99_clear"], "ms",
                        TARGETS["p99"], "lower"),
            BenchResult(f"latency_samples_near_machine_stall{suffix}", m["near_stall"],
                        "samples", None, "lower"),
            BenchResult(f"latency_unmatched_steps{suffix}", m["unmatched"], "steps", None,
                        "lower"),
            BenchResult(f"latency_unmatched_steps_not_machine_stall{suffix}",
                        m["unmatched_unexplained"], "steps", None, "lower"),
            BenchResult(f"peer_receive_delay_p50_ms{suffix}", m["receive_delay_p50"], "ms",
                        None, "lower"),
            BenchResult(f"peer_receive_delay_p99_ms{suffix}", m["receive_delay_p99"], "ms",
                        None, "lower"),
            BenchResult(f"peer_skipped_cycles{suffix}", m["peer_skipped"], "cycles", None,
                        "lower"),
        ]
    return out
