"""The cycle under a hostile flood: GW_InverterCommand period at 50,000 datagrams/s.

The gateway (``asr-gateway run`` under its unit's scheduling) on a udp_loopback group of
its own, and :func:`lab.barrage.run_barrage` against it: partners every 10 ms, a flood of
hostile datagrams, a stall probe above the load. The module notes of ``lab.barrage`` say
what each figure is.

The flood's rate is a figure with a target too: the period targets only mean something
when the flood really offered its 50,000 datagrams/s.
"""

from __future__ import annotations

from benchmarks.result import BenchResult
from lab.barrage import (
    PERIOD_MAX_TARGET_MS,
    PERIOD_P99_TARGET_MS,
    RATE_REACHED_SHARE,
    BarrageFigures,
    run_barrage,
)
from lab.service_procs import gateway_on, loopback_bus
from lab.unit_scheduling import realtime_priority

FLOOD_S = 10.0
QUICK_FLOOD_S = 3.0


def measure(flood_s: float) -> tuple[BarrageFigures, int]:
    """One run: a gateway of its own under the barrage; the figures and its RT priority."""
    bus = loopback_bus()
    with gateway_on(bus) as gw:
        figures = run_barrage(gw.pid, bus, flood_s)
        return figures, realtime_priority(gw.pid)


def barrage_results(prefix: str, m: BarrageFigures) -> list[BenchResult]:
    """The barrage figures as benchmark results, names starting with ``prefix``.

    The two figures outside machine stalls are left out when every period lay in one.
    """
    p = m.periods
    out = []
    if p.p99_ms is not None and p.max_ms is not None:
        out += [
            BenchResult(f"{prefix}_inverter_command_period_p99_ms", p.p99_ms, "ms",
                        PERIOD_P99_TARGET_MS, "lower"),
            BenchResult(f"{prefix}_inverter_command_period_max_ms", p.max_ms, "ms",
                        PERIOD_MAX_TARGET_MS, "lower"),
        ]
    return [
        *out,
        BenchResult(f"{prefix}_inverter_command_period_p99_ms_all", p.p99_all_ms, "ms", None,
                    "lower"),
        BenchResult(f"{prefix}_inverter_command_period_max_ms_all", p.max_all_ms, "ms", None,
                    "lower"),
        BenchResult(f"{prefix}_inverter_commands", float(p.commands), "frames", None,
                    "higher"),
        BenchResult(f"{prefix}_periods_in_machine_stalls", float(p.periods_left_out),
                    "periods", None, "lower"),
        BenchResult(f"{prefix}_service_cpu_pct", m.service_cpu_pct, "% of one core", None,
                    "lower"),
        BenchResult(f"{prefix}_datagrams_per_s", m.rate_dps, "datagrams/s",
                    RATE_REACHED_SHARE * m.asked_rate_dps, "higher"),
        BenchResult(f"{prefix}_datagrams_forfeited", float(m.forfeited), "datagrams", None,
                    "lower"),
        BenchResult(f"{prefix}_machine_stall_time_pct", m.stall_pct, "%", None, "lower"),
        BenchResult(f"{prefix}_machine_steal_time_pct", m.steal_pct, "% of all CPUs", None,
                    "lower"),
        BenchResult(f"{prefix}_commands_lost_in_transit", float(p.lost_commands), "frames",
                    None, "lower"),
        BenchResult(f"{prefix}_stall_probe_rt_priority", float(m.probe_priority), "priority",
                    None, "higher"),
    ]


def run(quick: bool) -> list[BenchResult]:
    """The flood figures (quick: a 3 s flood, else 10 s) at 50,000 datagrams/s."""
    figures, rt_priority = measure(QUICK_FLOOD_S if quick else FLOOD_S)
    return [*barrage_results("flood", figures),
            BenchResult("flood_service_rt_priority", float(rt_priority), "priority", None,
                        "higher")]
