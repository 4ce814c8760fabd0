"""`make demo`: gateway and vehicle as two processes, with and without ASR."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lab.service_procs import REPO, loopback_bus

DEMO_BUDGET_S = 90.0


@pytest.mark.slow
def test_demo_runs_both_modes_and_exits_0(tmp_path: Path) -> None:
    """The demo completes both runs, stops both processes cleanly and writes its outputs."""
    bus = loopback_bus()
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "gateway.commands.demo", "--out", str(tmp_path),
         "--group", bus.channel, "--port", str(bus.port)],
        cwd=REPO, capture_output=True, text=True, timeout=DEMO_BUDGET_S, check=False)
    took = time.monotonic() - start
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert took < DEMO_BUDGET_S
    assert "with ASR" in proc.stdout
    assert "without ASR (--no-asr)" in proc.stdout
    assert "gateway exit 0 after SIGTERM" in proc.stdout
    summaries = {}
    for run in ("with-asr", "without-asr"):
        for name in ("trace.csv", "summary.json", "launch.png", "gateway.log", "vehicle.log"):
            assert (tmp_path / run / name).is_file(), f"{run}/{name}"
        summaries[run] = json.loads((tmp_path / run / "summary.json").read_text())
        assert summaries[run]["run"]["mode"] == "realtime"
    assert (tmp_path / "launch_comparison.png").stat().st_size > 20_000
    mean = {}
    for run, summary in summaries.items():
        slip = next(c for c in summary["criteria"] if c["name"].startswith("peak drive-wheel"))
        mean[run] = float(str(slip["note"]).removeprefix("mean ").removesuffix(" %"))
    # Honouring ASR holds the slip, whatever the machine's scheduling did to the run.
    assert mean["with-asr"] < 0.5 * mean["without-asr"]
    assert summaries["with-asr"]["run"]["asr_honoured"] is True
    assert summaries["without-asr"]["run"]["asr_honoured"] is False
