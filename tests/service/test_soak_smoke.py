"""The soak benchmark works: its shortest run writes its figures in the harness's JSON format."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.soak import MIN_DURATION_S
from lab.service_procs import REPO

pytestmark = pytest.mark.slow


def test_a_short_soak_writes_every_figure_as_json(tmp_path: Path) -> None:
    """``python -m benchmarks.soak --duration-s 5`` reports RSS drift and missed cycles."""
    out = tmp_path / "soak.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.soak", "--duration-s",
                           str(MIN_DURATION_S), "--out", str(out)], cwd=REPO,
                          capture_output=True, text=True, timeout=90, check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    results = {r["name"]: r for r in json.loads(out.read_text(encoding="utf-8"))}
    for name in ("soak_rss_drift_mb", "soak_missed_cycles", "soak_rss_mb",
                 "soak_latency_p99_ms", "soak_duration_s"):
        assert math.isfinite(results[name]["value"]), name
        assert set(results[name]) >= {"name", "value", "unit", "target", "better"}
    assert results["soak_rss_drift_mb"]["target"] == 1.0
    assert results["soak_duration_s"]["value"] >= MIN_DURATION_S
    assert 0.0 < results["soak_rss_mb"]["value"] < 200.0
