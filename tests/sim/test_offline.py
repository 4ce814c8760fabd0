"""The offline closed loop: the gateway node as the service runs it, outputs, the sim CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.trace import COLUMN_NAMES, TraceError, TraceRecorder, read_csv

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
REQUIRED_COLUMNS = (
    "t_s", "x_m", "y_m", "psi_rad", "vx_mps", "vy_mps", "yaw_rate_radps", "ay_mps2",
    "steer_wheel_deg", "delta_rad", "torque_command_nm", "motor_torque_nm",
    "TorqueReductionFast_pct", "TorqueReductSlow_pct", "driver_demand_nm",
    *(f"wheel_speed_{w}_kph" for w in ("fl", "fr", "rl", "rr")),
    *(f"slip_{w}" for w in ("fl", "fr", "rl", "rr")),
    *(f"brake_torque_{w}_nm" for w in ("fl", "fr", "rl", "rr")),
)


def short_launch(asr: bool = True) -> ScenarioOptions:
    return ScenarioOptions(speed_kph=10.0, asr=asr)


def test_frames_cross_the_bus_through_the_codec_without_rejections() -> None:
    """Every frame the core gets decodes cleanly (counters, CRC); it leaves INIT for NORMAL."""
    result = run_offline(SCENARIOS["launch-low-mu"], short_launch())
    out = result.gateway.last_output
    assert out is not None
    assert out.diagnostics.rx_error_count == 0
    assert out.gateway_state.name == "NORMAL"
    assert result.vehicle.esp.rx_errors == 0
    assert result.vehicle.inverter.rx_errors == 0
    # The bridge's event path: changed commands go out on received frames too.
    assert result.gateway.counters.event_sends > 0


def test_runs_are_deterministic() -> None:
    """Two runs of the same scenario give identical traces, bit for bit."""
    first = run_offline(SCENARIOS["launch-split-mu"], short_launch()).trace.arrays()
    second = run_offline(SCENARIOS["launch-split-mu"], short_launch()).trace.arrays()
    for name in COLUMN_NAMES:
        assert np.array_equal(first[name], second[name]), name


def test_no_asr_keeps_the_requests_from_the_gateway() -> None:
    """With --no-asr the gateway reports the ESP request as lost; it never acknowledges."""
    result = run_offline(SCENARIOS["launch-low-mu"], short_launch(asr=False))
    out = result.gateway.last_output
    assert out is not None
    assert out.faults.esp_request_lost
    assert not out.torque_feedback.asr_ack


def test_trace_rows_every_10_ms_and_finite() -> None:
    """The trace has one finite row per 10 ms from t = 0 with the documented columns."""
    result = run_offline(SCENARIOS["launch-low-mu"], short_launch())
    a = result.trace.arrays()
    assert set(REQUIRED_COLUMNS) <= set(a)
    assert a["t_s"][0] == pytest.approx(0.0)
    assert np.allclose(np.diff(a["t_s"]), 0.01)
    for name, column in a.items():
        assert np.all(np.isfinite(column)), name


def test_trace_recorder_refuses_wrong_rows_and_round_trips(tmp_path: Path) -> None:
    """A row with a missing or unknown column is refused; the CSV reads back the same."""
    rec = TraceRecorder()
    row = dict.fromkeys(COLUMN_NAMES, 0.5)
    rec.append(row)
    with pytest.raises(TraceError, match="missing columns"):
        rec.append({k: v for k, v in row.items() if k != "x_m"})
    with pytest.raises(TraceError, match="unknown"):
        rec.append({**{k: v for k, v in row.items() if k != "x_m"}, "bogus": 1.0})
    path = tmp_path / "trace.csv"
    rec.write_csv(path)
    back = read_csv(path)
    assert list(back) == list(COLUMN_NAMES)
    assert back["x_m"][0] == 0.5


def test_sim_cli_writes_trace_summary_and_plots(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """`asr-gateway sim` prints criteria and results, writes its files and exits 0 on pass."""
    out = tmp_path / "run"
    rc = main(["sim", "launch-low-mu", "--out", str(out)])
    printed = capsys.readouterr().out
    assert rc == 0
    assert "pass: drive-wheel slip <= 15 %" in printed
    assert "PASS" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["passed"] is True
    assert {c["name"] for c in summary["criteria"]} >= {"peak drive-wheel slip after 0.5 s"}
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    assert set(REQUIRED_COLUMNS) <= set(header)
    png = out / "launch.png"
    assert png.read_bytes()[:8] == PNG_SIGNATURE
    assert png.stat().st_size > 20_000


def test_sim_cli_exits_1_on_a_failed_criterion(tmp_path: Path) -> None:
    """Without ASR the low-mu launch fails its slip criterion: exit 1, files still written."""
    out = tmp_path / "noasr"
    rc = main(["sim", "launch-low-mu", "--no-asr", "--speed-kph", "10", "--no-plots",
               "--out", str(out)])
    assert rc == 1
    assert json.loads((out / "summary.json").read_text())["passed"] is False


def test_sim_cli_exits_2_on_bad_options_and_config(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A friction out of range or a broken config file: exit 2 with the reason."""
    assert main(["sim", "launch-low-mu", "--mu", "7", "--out", str(tmp_path)]) == 2
    assert "--mu 7" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[adaptation]\nmode = 'sideways'\n")
    assert main(["sim", "launch-low-mu", "--config", str(bad), "--out", str(tmp_path)]) == 2
    assert "adaptation.mode" in capsys.readouterr().err


def test_sim_cli_finds_a_for_swd_with_a_sis_first(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """swd without --a-deg runs a sis first, once, and uses its A in both directions."""
    rc = main(["sim", "swd", "--amplitude", "1.5", "--no-plots", "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    assert printed.count("sis: A = ") == 1
    summaries = [json.loads((tmp_path / d / "summary.json").read_text())
                 for d in ("left", "right")]
    assert [s["settings"]["direction"] for s in summaries] == ["left", "right"]
    assert summaries[0]["settings"]["a_deg"] == summaries[1]["settings"]["a_deg"]
    assert 15.0 < summaries[0]["settings"]["a_deg"] < 45.0
    assert rc == (0 if all(s["passed"] for s in summaries) else 1)


@pytest.mark.parametrize("name", ["sis", "dlc"])
def test_lateral_plots_are_written(tmp_path: Path, name: str) -> None:
    """SIS and DLC write their paper-style figures (PNG)."""
    assert main(["sim", name, "--out", str(tmp_path)]) == 0
    expected = {"sis": ["sis.png", "models.png"],
                "dlc": ["dlc_path.png", "dlc_fig14.png", "dlc_fig15.png", "models.png"]}[name]
    for png in expected:
        assert (tmp_path / png).read_bytes()[:8] == PNG_SIGNATURE, png
