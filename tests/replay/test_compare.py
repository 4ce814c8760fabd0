"""``--compare``: a replay's gateway frames against those recorded in the log."""

from __future__ import annotations

import csv
from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.replay.compare import (
    DIVERGENCE_COLUMNS,
    compare_frames,
    default_tolerances,
    gateway_frame_ids,
    parse_tolerances,
    replay_compared,
)
from gateway.replay.run import open_log
from gateway.wire.codec import Codec
from gateway.wire.frames import InverterCommand, InverterMode
from tests.replay.test_replay import (
    CODEC,
    DURATION_S,
    PERIOD_S,
    SentFrames,
    scenario_frames,
    write_log,
)

# A calibration change the scenario shows: torque comes back 4x slower after the ASR
# intervention (and after the start), so commands differ from the first ramp on.
SLOW_RECOVERY = "[adaptation]\nrecovery_rate_nm_per_s = 100.0\n"
COMMAND = "GW_InverterCommand"


def recorded_log(tmp_path: Path, name: str = "drive.log") -> Path:
    """The scenario with the recording gateway's frames, written as ``name``."""
    return write_log(tmp_path / name, scenario_frames(with_gateway=True))


def gateway_frames(frames: list[can.Message]) -> list[tuple[float, can.Message]]:
    ids = gateway_frame_ids(CODEC)
    return [(m.timestamp, m) for m in frames if m.arbitration_id in ids]


def divergence_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("fmt", ["log", "asc", "blf", "mf4"])
def test_the_same_config_reproduces_the_recorded_frames(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], fmt: str) -> None:
    log = recorded_log(tmp_path, f"drive.{fmt}")
    out = tmp_path / "out"
    assert main(["replay", str(log), "--compare", "--no-plot", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert ", 0 divergences beyond tolerance" in printed
    assert divergence_rows(out / "divergences.csv") == []
    assert (out / "divergences.csv").read_text(encoding="utf-8").startswith(
        ",".join(DIVERGENCE_COLUMNS))
    # Every recorded gateway frame was paired with a recomputed one.
    pairs = int(printed.split("compare: ")[1].split(" frame pairs")[0])
    warmup = int(printed.split("compared, ")[1].split(" frames of warm-up")[0])
    recorded = len(gateway_frames(scenario_frames(with_gateway=True)))
    assert 2 * pairs + warmup == 2 * recorded


def test_a_changed_calibration_fails_naming_the_first_divergence(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = recorded_log(tmp_path)
    new = tmp_path / "new.toml"
    new.write_text(SLOW_RECOVERY, encoding="utf-8")
    out = tmp_path / "out"
    assert main(["replay", str(log), "--compare", "--config", str(new), "--no-plot",
                 "--out", str(out)]) == 1
    captured = capsys.readouterr()
    rows = divergence_rows(out / "divergences.csv")
    assert rows
    first = rows[0]
    line = next(ln for ln in captured.err.splitlines() if "first:" in ln)
    assert f"{len(rows)} divergences beyond tolerance" in line
    assert first["frame"] in line
    assert f"{float(first['time_s']):.6f} s" in line
    if first["kind"] == "value":
        assert first["signal"] in line
        assert f"recorded {float(first['recorded']):g}" in line
        assert f"recomputed {float(first['recomputed']):g}" in line
    assert any(r["frame"] == COMMAND and r["signal"] == "TorqueCommand" for r in rows)
    # The table puts the recorded peak reduction next to the new one.
    table = captured.out.split("interventions: recorded gateway vs this replay")[1]
    peaks = next(ln for ln in table.splitlines() if "asr #1 peak reduction Nm" in ln).split()
    recorded_peak, new_peak = float(peaks[-2]), float(peaks[-1])
    assert new_peak > recorded_peak + 10.0  # the slow recovery keeps the torque down longer


def test_the_table_shows_the_recorded_interventions_as_the_core_reports_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = recorded_log(tmp_path)
    assert main(["replay", str(log), "--compare", "--no-plot", "--out",
                 str(tmp_path / "o")]) == 0
    table = capsys.readouterr().out.split("interventions: recorded gateway vs this replay")[1]
    for label in ("asr interventions", "asr #1 start s", "asr #1 duration s",
                  "asr #1 peak reduction Nm", "msr interventions"):
        row = next(ln for ln in table.splitlines() if label in ln).split()
        assert row[-2] == row[-1], label


def test_a_log_that_starts_mid_run_needs_settling_and_then_matches(tmp_path: Path) -> None:
    # The recording gateway runs at 150 Nm; a fresh node ramps up from 0 first.
    frames = scenario_frames(with_gateway=True, duration_s=2.0, asr_s=(1.3, 1.6))
    log = write_log(tmp_path / "mid.log", [m for m in frames if m.timestamp >= 0.5035])
    args = ["replay", str(log), "--compare", "--no-plot", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 1
    assert main([*args, "--settle", "0.5", "--out", str(tmp_path / "b")]) == 0


def test_tolerances_default_to_one_lsb_and_skip_counters_crcs_and_shell_figures() -> None:
    tols = default_tolerances(CODEC)
    assert tols["TorqueCommand"] == 0.25
    assert tols["ReferenceTorque"] == 0.5
    assert tols["ASR_Ack"] == 1.0
    for skipped in ("GW_InverterCommand_Counter", "GW_InverterCommand_CRC",
                    "GW_Diagnostics_Counter", "CycleTimeMax", "CycleOverruns"):
        assert tols[skipped] is None
    assert "DriverTorqueDemand" not in tols  # the VCU's, not the gateway's
    custom = parse_tolerances(["TorqueCommand=2", "ASR_Ack=skip"], CODEC)
    assert custom["TorqueCommand"] == 2.0
    assert custom["ASR_Ack"] is None


@pytest.mark.parametrize(("item", "expected"), [
    ("TorqueCommand", "SIGNAL=VALUE"),
    ("Nope=1", "'Nope' is not a signal the gateway sends"),
    ("TorqueCommand=abc", "neither a number nor skip"),
    ("TorqueCommand=-1", ">= 0"),
])
def test_a_bad_tolerance_is_exit_2_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             item: str, expected: str) -> None:
    log = recorded_log(tmp_path)
    assert main(["replay", str(log), "--compare", "--tolerance", item, "--out",
                 str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert item in err
    assert expected in err


def _command(torque_nm: float, counter: int) -> can.Message:
    cmd = InverterCommand(mode=InverterMode.TORQUE, enable=True, torque_command_nm=torque_nm,
                          iq_command_a=10.0, id_command_a=0.0, motoring_torque_limit_nm=200.0,
                          regen_torque_limit_nm=100.0)
    return CODEC.encode(cmd, counter)


def test_compare_frames_pairs_by_time_and_applies_the_tolerances() -> None:
    rec = [(k * 0.01, _command(100.0, k % 16)) for k in range(10)]
    # Other counters (and so CRCs) on the same payloads: skipped, no divergence.
    same = [(k * 0.01 + 0.001, _command(100.0, (k + 5) % 16)) for k in range(10)]
    assert compare_frames(rec, same).divergences == 0
    one_lsb = [(t, _command(100.25 if k == 3 else 100.0, k % 16))
               for k, (t, _) in enumerate(rec)]
    assert compare_frames(rec, one_lsb).passed
    two_lsb = [(t, _command(100.5 if k == 3 else 100.0, k % 16)) for k, (t, _) in enumerate(rec)]
    result = compare_frames(rec, two_lsb)
    assert result.divergences == 1
    assert result.first is not None
    assert (result.first.signal, result.first.recorded, result.first.recomputed) == (
        "TorqueCommand", 100.0, 100.5)
    assert result.first.time_s == pytest.approx(0.03)
    tols = parse_tolerances(["TorqueCommand=0.5"], CODEC)
    assert compare_frames(rec, two_lsb, tols).passed


def test_compare_frames_reports_missing_and_extra_frames() -> None:
    rec = [(k * 0.01, _command(100.0, k % 16)) for k in range(10)]
    dropped = [p for k, p in enumerate(rec) if k != 4]
    missing = compare_frames(rec, dropped)
    assert missing.divergences == 1
    assert missing.first is not None
    assert missing.first.kind == "missing"
    assert missing.first.time_s == pytest.approx(0.04)
    extra = compare_frames(dropped, rec)
    assert extra.first is not None
    assert extra.first.kind == "extra"
    # Up to half a cycle apart is the same cycle; more is the next cycle's frame, which
    # leaves the first recorded frame and the last recomputed one without a partner.
    assert compare_frames(rec, [(t + 0.004, m) for t, m in rec]).passed
    late = compare_frames(rec, [(t + 0.006, m) for t, m in rec])
    assert late.paired == len(rec) - 1
    assert sorted(late.per_signal) == ["GW_InverterCommand (extra)",
                                       "GW_InverterCommand (missing)"]


def test_compare_frames_counts_warmup_and_ignores_other_senders() -> None:
    frames = scenario_frames(with_gateway=True)
    node = GatewayNode(GatewayConfig(), CODEC)
    sink = SentFrames()
    stats, result, recorded = replay_compared(node, frames, sink, codec=CODEC)
    assert stats.cycles == round(DURATION_S / PERIOD_S)
    assert result.passed
    assert result.recorded == len(gateway_frames(frames))
    assert [i.name for i in recorded] == ["asr"]
    # Every frame of the log, partners' too: only the gateway's are compared.
    again = compare_frames([(m.timestamp, m) for m in frames], sink.sent, from_s=0.5)
    assert again.passed
    assert again.warmup > 0
    assert again.paired < result.paired


def test_a_log_without_gateway_frames_cannot_be_compared(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "partners.log", scenario_frames())
    assert main(["replay", str(log), "--compare", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(log) in err
    assert "no gateway frames" in err


def test_replay_compared_streams_a_log(tmp_path: Path) -> None:
    log = recorded_log(tmp_path, "drive.blf")
    node = GatewayNode(GatewayConfig(), Codec())
    stats, result, _ = replay_compared(node, open_log(log), SentFrames())
    assert result.passed
    assert result.paired > 0
    assert stats.truncated is None
