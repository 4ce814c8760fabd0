"""The soak benchmark works: its shortest run writes its figures in the harness's JSON format."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from typing import Any

import pytest

from benchmarks.soak import MIN_BARRAGE_S, MIN_DURATION_S
from lab.barrage import (
    FLOOD_RATE_DPS,
    PERIOD_MAX_TARGET_MS,
    PERIOD_P99_TARGET_MS,
    RATE_REACHED_SHARE,
)
from lab.service_procs import REPO

pytestmark = pytest.mark.slow

BARRAGE = "soak_barrage_"
CLEAN = ("inverter_command_period_p99_ms", "inverter_command_period_max_ms")
ALWAYS = ("inverter_command_period_p99_ms_all", "inverter_command_period_max_ms_all",
          "inverter_commands", "periods_in_machine_stalls", "service_cpu_pct",
          "datagrams_per_s", "datagrams_forfeited", "machine_stall_time_pct",
          "commands_lost_in_transit", "rss_growth_mb")


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    """The figures of ``python -m benchmarks.soak`` at its shortest soak and barrage."""
    out = tmp_path_factory.mktemp("soak") / "soak.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.soak", "--duration-s",
                           str(MIN_DURATION_S), "--barrage-s", str(MIN_BARRAGE_S), "--out",
                           str(out)], cwd=REPO, capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "soak_barrage_datagrams_per_s" in proc.stdout  # the table shows the barrage too
    return {r["name"]: r for r in json.loads(out.read_text(encoding="utf-8"))}


def test_a_short_soak_writes_every_figure_as_json(results: dict[str, dict[str, Any]]) -> None:
    """``python -m benchmarks.soak --duration-s 5`` reports RSS drift and missed cycles."""
    for name in ("soak_rss_drift_mb", "soak_missed_cycles", "soak_rss_mb",
                 "soak_latency_p99_ms", "soak_duration_s"):
        assert math.isfinite(results[name]["value"]), name
        assert set(results[name]) >= {"name", "value", "unit", "target", "better"}
    assert results["soak_rss_drift_mb"]["target"] == 1.0
    assert results["soak_duration_s"]["value"] >= MIN_DURATION_S
    assert 0.0 < results["soak_rss_mb"]["value"] < 200.0


def test_the_barrage_reports_the_flood_figures_with_their_targets(
        results: dict[str, dict[str, Any]]) -> None:
    """The period under the flood, the service's CPU and the flood's rate, with targets."""
    value = {name: results[BARRAGE + name]["value"] for name in ALWAYS}
    assert all(math.isfinite(v) for v in value.values()), value
    commands = value["inverter_commands"]
    assert commands >= 2  # the gateway kept sending under the flood, and the recorder saw it
    assert 0 <= value["periods_in_machine_stalls"] <= commands - 1
    assert value["inverter_command_period_p99_ms_all"] > 0.0
    assert value["inverter_command_period_p99_ms_all"] <= value[
        "inverter_command_period_max_ms_all"]
    assert value["service_cpu_pct"] > 0.0  # the gateway worked on the flood
    assert value["datagrams_per_s"] > 0.0
    assert value["datagrams_forfeited"] >= 0
    assert value["commands_lost_in_transit"] >= 0
    assert 0.0 <= value["machine_stall_time_pct"] <= 100.0
    assert results[BARRAGE + "datagrams_per_s"]["target"] == pytest.approx(
        RATE_REACHED_SHARE * FLOOD_RATE_DPS)
    assert results[BARRAGE + "datagrams_per_s"]["better"] == "higher"
    # Outside machine stalls: present unless every period lay in one, and with the targets.
    if value["periods_in_machine_stalls"] < commands - 1:
        p99, worst = (results[BARRAGE + name] for name in CLEAN)
        assert (p99["target"], worst["target"]) == (PERIOD_P99_TARGET_MS, PERIOD_MAX_TARGET_MS)
        assert 0.0 < p99["value"] <= worst["value"] <= value[
            "inverter_command_period_max_ms_all"]
    else:
        assert not any(BARRAGE + name in results for name in CLEAN)
