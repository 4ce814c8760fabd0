"""The benchmark harness: runs a module, prints the table, writes the JSON schema."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.__main__ import format_table
from benchmarks.result import BenchResult

REPO = Path(__file__).resolve().parents[2]
REQUIRED = {"name": str, "value": float, "unit": str, "better": str}


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "benchmarks", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=300, check=False)


def test_quick_codec_run_writes_schema(tmp_path: Path) -> None:
    """--quick --only codec writes codec_decode_us with its same-run baseline, all positive."""
    out = tmp_path / "nested" / "bench.json"
    proc = _run("--out", str(out), "--quick", "--only", "codec")
    assert proc.returncode == 0, proc.stderr
    assert "bench_codec" in proc.stderr  # progress per module
    figures = json.loads(out.read_text())
    assert isinstance(figures, list)
    assert figures
    for figure in figures:
        for key, kind in REQUIRED.items():
            assert isinstance(figure[key], kind), (figure, key)
        assert figure["better"] in ("lower", "higher")
        assert figure["target"] is None or isinstance(figure["target"], float)
        assert set(figure) <= {*REQUIRED, "target", "baseline", "baseline_name"}
        assert ("baseline" in figure) == ("baseline_name" in figure)
        assert math.isfinite(figure["value"])
        assert figure["value"] > 0
    by_name = {f["name"]: f for f in figures}
    decode = by_name["codec_decode_us"]
    assert decode["unit"] == "us"
    assert decode["baseline"] > 0
    assert "decode_message" in decode["baseline_name"]
    assert "codec_decode_us" in proc.stdout  # the table


def test_no_matching_module_is_a_usage_error(tmp_path: Path) -> None:
    """--only with a substring that matches no module exits 2 and writes nothing."""
    out = tmp_path / "bench.json"
    proc = _run("--out", str(out), "--quick", "--only", "no-such-benchmark")
    assert proc.returncode == 2
    assert "no benchmark module matches" in proc.stderr
    assert not out.exists()


def test_target_direction_decides_pass() -> None:
    """meets_target respects 'lower' and 'higher', inclusive, and passes without a target."""
    assert BenchResult("t", 5.0, "us", 5.0, "lower").meets_target()
    assert not BenchResult("t", 5.1, "us", 5.0, "lower").meets_target()
    assert BenchResult("r", 10.0, "Hz", 10.0, "higher").meets_target()
    assert not BenchResult("r", 9.9, "Hz", 10.0, "higher").meets_target()
    assert BenchResult("x", 1.0, "us", None, "lower").meets_target()


def test_result_rejects_bad_values() -> None:
    """A NaN value, an unknown direction or a baseline without a name are refused."""
    with pytest.raises(ValueError, match="finite"):
        BenchResult("t", math.nan, "us", 1.0, "lower")
    with pytest.raises(ValueError, match="better"):
        BenchResult("t", 1.0, "us", 1.0, "faster")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="baseline"):
        BenchResult("t", 1.0, "us", 1.0, "lower", baseline=2.0)


def test_table_shows_ratio_and_status() -> None:
    """The table has the baseline ratio and PASS/MISS per figure, and names the baseline."""
    table = format_table([
        BenchResult("fast_us", 3.0, "us", 4.0, "lower", baseline=1.5, baseline_name="bare"),
        BenchResult("slow_us", 9.0, "us", 4.0, "lower"),
    ])
    lines = table.splitlines()
    assert "2.00x" in lines[2]
    assert lines[2].endswith("PASS")
    assert lines[3].endswith("MISS")
    assert "fast_us: baseline = bare" in table
