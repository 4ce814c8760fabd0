"""A drive recorded with the gateway in generic yaw control mode, replayed and compared.

The simulation records the closed loop of a sine with dwell with ``ysc.mode = "generic"``
(``sim --ysc generic --bus-log``); ``replay --compare`` with the same configuration and
the gain table file must reproduce every gateway frame, GW_BrakeRequest included, and
report the yaw controller's intervention.
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from gateway.cli import main

REPO = Path(__file__).resolve().parents[2]


def test_generic_mode_replays_bit_for_bit_and_reports_the_yaw_intervention(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    shutil.copy(REPO / "deploy" / "ysc-gains.json", tmp_path / "ysc-gains.json")
    config = tmp_path / "generic.toml"
    config.write_text('[ysc]\nmode = "generic"\ngain_table_file = "ysc-gains.json"\n',
                      encoding="utf-8")
    log = tmp_path / "swd.log"
    assert main(["sim", "swd", "--a-deg", "27.2", "--direction", "left", "--ysc", "generic",
                 "--config", str(config), "--no-plots", "--out", str(tmp_path / "sim"),
                 "--bus-log", str(log)]) == 0
    out = tmp_path / "replay"
    assert main(["replay", str(log), "--config", str(config), "--compare", "--quiet",
                 "--out", str(out)]) == 0
    divergences = (out / "divergences.csv").read_text(encoding="utf-8").splitlines()
    assert len(divergences) == 1, divergences[:5]  # the header only
    records = [json.loads(line) for line in
               (out / "events.jsonl").read_text(encoding="utf-8").splitlines()]
    ysc = [r for r in records if r.get("event") == "intervention" and r["name"] == "ysc"]
    assert len(ysc) == 1
    assert ysc[0]["duration_s"] > 0.5
    assert ysc[0]["peak_nm"] > 1000.0
    with (out / "replay.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(r["ysc_inputs_valid"] == "1" for r in rows[-100:])
    braking = [r for r in rows if r["ysc_active"] == "1"
               and max(float(r[f"brake_request_{w}_nm"]) for w in ("fl", "fr", "rl", "rr")) > 0]
    assert len(braking) > 50  # cycles, of about 260 with the controller active

    # The same log with the built-in defaults (no yaw control in the gateway): the
    # brake requests are missing, and the report says which setting explains it.
    capsys.readouterr()
    assert main(["replay", str(log), "--compare", "--quiet", "--no-plot",
                 "--out", str(tmp_path / "defaults")]) == 1
    err = capsys.readouterr().err
    assert "GW_BrakeRequest (missing)" in err
    assert 'ysc.mode = "generic" (built-in defaults has another mode)' in err


def test_a_table_for_other_parameters_is_refused_before_the_replay(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A gain table whose hash does not match: a usage error naming the field, nothing run."""
    table = json.loads((REPO / "deploy" / "ysc-gains.json").read_text(encoding="utf-8"))
    table["params_hash"] = "0" * 64
    (tmp_path / "ysc-gains.json").write_text(json.dumps(table), encoding="utf-8")
    config = tmp_path / "generic.toml"
    config.write_text('[ysc]\nmode = "generic"\ngain_table_file = "ysc-gains.json"\n',
                      encoding="utf-8")
    log = REPO / "tests" / "data" / "launch-low-mu.log"
    assert main(["replay", str(log), "--config", str(config), "--quiet",
                 "--out", str(tmp_path / "replay")]) == 2
    assert not (tmp_path / "replay").exists()
    err = capsys.readouterr().err
    assert "ysc.gain_table_file" in err
    assert "does not match" in err


def test_the_yaw_controller_columns_are_empty_in_the_default_mode(tmp_path: Path) -> None:
    out = tmp_path / "replay"
    assert main(["replay", str(REPO / "tests" / "data" / "launch-low-mu.log"), "--quiet",
                 "--no-plot", "--out", str(out)]) == 0
    with (out / "replay.csv").open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows
    assert all(r["ysc_active"] == r["brake_request_fl_nm"] == "" for r in rows)
