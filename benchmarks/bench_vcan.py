"""Latency of the service over SocketCAN vcan0: natively where the kernel has vcan, else in UML.

The same measurement as ``bench_latency`` (the gateway, the latency peer and the load
peer as three processes; see :func:`benchmarks.bench_latency.measure`), on socketcan
``vcan0``. Where this kernel has vcan it runs here (``environment`` "native"). Where
it has no CAN support it runs inside a User-Mode Linux guest (``lab.uml``; environment
"uml"): this module runs itself there (``python -m benchmarks.bench_vcan --guest
--out FILE``) and reads the figures back from the file. UML sends every system call of
the guest through the host (a ptrace round trip), so its figures are an upper bound of
what the service does on a native kernel, not that figure.

Where neither is possible the module reports nothing and says why on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks.result import BenchResult
from lab import uml
from lab.service_procs import REPO, Bus, finish, gateway_on, start_load, start_peer
from lab.stats import percentile

SAMPLES = 5_000
# In a guest every system call goes through the host: a run of 5,000 took 156 s there.
UML_SAMPLES = 2_000
QUICK_SAMPLES = 500
SECONDS_PER_SAMPLE = 0.0125  # as bench_latency: 1.25 samples per 10 ms cycle
LOAD_LEAD_S = 0.5  # the load runs before the measurement starts
# Boot, imports through hostfs and the run itself; the measurement takes about
# SAMPLES * 12.5 ms * 2, the guest's imports up to a minute on a loaded machine.
GUEST_TIMEOUT_S = 900.0
TARGETS = {"p50": 0.5, "p99": 2.0}  # the figures of bench_latency (ms)
VCAN0 = Bus("socketcan", "vcan0")


def measure_here(samples: int) -> dict[str, float]:
    """Run the latency measurement on vcan0 in this kernel; p50, p99 (ms), sample count.

    As ``bench_latency.measure`` runs it (the gateway, the 2,000 frames/s load, the
    peer), but the figures are those of the steps that were answered: in a UML guest
    some are not before the next step is due, and those are counted, not timed.
    """
    budget_s = samples * SECONDS_PER_SAMPLE * 2 + 30
    with gateway_on(VCAN0) as gw:
        load = start_load(VCAN0, budget_s)
        try:
            time.sleep(LOAD_LEAD_S)
            peer = start_peer(VCAN0, ["--samples", str(samples), "--timeout-s",
                                      str(budget_s)])
            result = finish(peer, budget_s + 30)
        finally:
            load.terminate()
            load.communicate(timeout=10)
        code = gw.stop()
    lat = result["latencies_ms"]
    if not lat or code != 0:
        msg = f"vcan0: {len(lat)} samples, gateway exit {code}"
        raise RuntimeError(msg)
    return {"p50": percentile(lat, 0.50), "p99": percentile(lat, 0.99),
            "samples": float(len(lat))}


def _results(figures: dict[str, float], environment: str) -> list[BenchResult]:
    return [
        BenchResult("latency_vcan_p50_ms", figures["p50"], "ms", TARGETS["p50"], "lower",
                    environment=environment),
        BenchResult("latency_vcan_p99_ms", figures["p99"], "ms", TARGETS["p99"], "lower",
                    environment=environment),
        BenchResult("latency_vcan_samples", figures["samples"], "samples", None, "higher",
                    environment=environment),
    ]


def run(quick: bool) -> list[BenchResult]:
    """The vcan latency figures, labelled with where they were measured."""
    if uml.host_has_vcan():
        return _results(measure_here(QUICK_SAMPLES if quick else SAMPLES), "native")
    samples = QUICK_SAMPLES if quick else UML_SAMPLES
    if not uml.uml_available():
        print("bench_vcan: no vcan0 here and no User-Mode Linux guest:\n"
              + uml.install_hint(), file=sys.stderr)
        return []
    # The result file must be on the host's side of the guest: the guest's /tmp is its own.
    (REPO / "build").mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench-vcan-", dir=REPO / "build") as tmp:
        out = Path(tmp) / "vcan.json"
        code = uml.run_in_guest([sys.executable, "-m", "benchmarks.bench_vcan", "--guest",
                                 "--samples", str(samples), "--out", str(out)],
                                GUEST_TIMEOUT_S, out=sys.stderr)
        if code != 0 or not out.exists():
            msg = f"the vcan latency run in the UML guest failed (exit {code})"
            raise RuntimeError(msg)
        figures = json.loads(out.read_text(encoding="utf-8"))
    return _results(figures, "uml")


def main(argv: Sequence[str] | None = None) -> int:
    """In the guest: measure on vcan0 and write the figures as JSON."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.bench_vcan")
    parser.add_argument("--guest", action="store_true", required=True,
                        help="measure here on vcan0 (what the UML guest runs)")
    parser.add_argument("--samples", type=int, default=SAMPLES)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    args.out.write_text(json.dumps(measure_here(args.samples)), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
