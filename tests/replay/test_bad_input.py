"""Every format read, and every kind of bad log: truncated, corrupt, wrong timestamps."""

from __future__ import annotations

import csv
import gzip
import io
from pathlib import Path

import can
import pytest
from rich.console import Console

from gateway.cli import main
from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.replay.progress import LogProgress
from gateway.replay.run import MAX_GAP_S, ReplayError, open_log, replay
from tests.replay.test_replay import (
    CODEC,
    DURATION_S,
    PERIOD_S,
    UNKNOWN_ID,
    SentFrames,
    direct_run,
    same_frames,
    scenario_frames,
    write_log,
)


def cycle_rows(out: Path) -> list[dict[str, str]]:
    with (out / "replay.csv").open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("fmt", ["db", "mf4"])
def test_sqlite_and_mf4_replay_like_the_frames_fed_directly(tmp_path: Path, fmt: str) -> None:
    # The other formats are in test_replay.py; MF4 stores times as float32 (0.1 us here).
    log = write_log(tmp_path / f"drive.{fmt}", scenario_frames())
    sink = SentFrames()
    stats = replay(GatewayNode(GatewayConfig(), CODEC), open_log(log), sink)
    sent, _ = direct_run()
    same_frames(sink.sent, sent)
    assert stats.not_accepted == {UNKNOWN_ID: 1}
    assert stats.cycles == round(DURATION_S / PERIOD_S)


def _cut(path: Path, share: float = 2 / 3, extra: int = 3) -> Path:
    data = path.read_bytes()
    cut = path.with_name("cut-" + path.name)
    cut.write_bytes(data[: int(len(data) * share) + extra])
    return cut


def _blf_gz(tmp_path: Path) -> Path:
    plain = write_log(tmp_path / "drive.blf", scenario_frames())
    packed = tmp_path / "drive.blf.gz"
    packed.write_bytes(gzip.compress(plain.read_bytes()))
    return packed


@pytest.mark.parametrize(("name", "where"), [
    ("drive.log", "line 321 is cut off"),  # candump cut mid-line
    ("drive.asc", "is cut off"),
    ("drive.trc", "is cut off"),
    ("drive.csv", "is cut off"),
    ("drive.blf", "the file has"),  # cut mid-object
    ("drive.log.gz", "the compressed stream ends early"),
    ("drive.asc.gz", "the compressed stream ends early"),
])
def test_a_truncated_log_gives_results_for_what_was_read_and_a_warning(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, where: str) -> None:
    log = _cut(write_log(tmp_path / name, scenario_frames()))
    out = tmp_path / "out"
    assert main(["replay", str(log), "--no-plot", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    warning = captured.err.strip()
    assert warning.startswith("asr-gateway replay: warning: ")
    assert str(log) in warning
    assert where in warning
    assert len(warning.splitlines()) == 1
    rows = cycle_rows(out)
    # About two thirds of the log's cycles, and the end of the log where it stopped.
    assert 0.5 * DURATION_S / PERIOD_S < len(rows) < 0.8 * DURATION_S / PERIOD_S
    last_s = float(warning.split("last frame at ")[1].split(" s")[0])
    assert float(rows[-1]["t_s"]) == pytest.approx(last_s, abs=PERIOD_S)
    assert "interventions: 1" in captured.out


def test_a_blf_gz_cut_before_its_first_frame_is_an_error(tmp_path: Path) -> None:
    log = _cut(_blf_gz(tmp_path), share=0.5, extra=0)
    with pytest.raises(ReplayError, match="before its first frame"):
        list(open_log(log))


def _insert(path: Path, at: int, line: str) -> Path:
    lines = path.read_text(encoding="utf-8").splitlines()
    path.write_text("\n".join([*lines[:at], line, *lines[at:]]) + "\n", encoding="utf-8")
    return path


@pytest.mark.parametrize(("line", "expected"), [
    ("(nan) vcan0 0A0#0011223344556677", "line 21 (after 20 good records): timestamp nan"),
    ("(99999999.000000) vcan0 0A0#0011223344556677",
     ("line 21 (after 20 good records): the timestamp jumps 1e+08 s forward (from 0.046000 "
      f"to 99999999.000000 s), more than the {MAX_GAP_S:g} s")),
    ("(0.050000) vcan0 0A0#zz11223344556677", "line 21"),  # not hex
    ("(0.050000) vcan0", "line 21"),
])
def test_a_corrupt_line_or_a_wrong_timestamp_names_the_file_and_the_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], line: str, expected: str) -> None:
    log = _insert(write_log(tmp_path / "drive.log", scenario_frames()), 20, line)
    assert main(["replay", str(log), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"asr-gateway replay: {log}: corrupt candump log at ")
    assert expected in err
    assert len(err.strip().splitlines()) == 1


def test_time_going_backwards_is_counted_and_judged_at_the_newest_time(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = scenario_frames()
    # Two frames swapped in time: the second is stamped 1 ms before the first.
    frames[100].timestamp, frames[101].timestamp = frames[101].timestamp, frames[100].timestamp
    log = write_log(tmp_path / "drive.log", frames)
    assert main(["replay", str(log), "--no-plot", "--out", str(tmp_path / "o")]) == 0
    assert "timestamps going backwards: 1 frames" in capsys.readouterr().out


@pytest.mark.parametrize("suffix", ["log", "asc", "trc", "csv"])
def test_a_binary_log_with_a_text_suffix_is_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], suffix: str) -> None:
    blf = write_log(tmp_path / "drive.blf", scenario_frames())
    wrong = tmp_path / f"drive.{suffix}"
    wrong.write_bytes(blf.read_bytes())
    assert main(["replay", str(wrong), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(wrong) in err
    assert "line 1 is not text" in err
    assert "Give --format" in err


@pytest.mark.parametrize("suffix", ["blf", "mf4", "db"])
def test_a_text_log_with_a_binary_suffix_is_a_clear_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], suffix: str) -> None:
    text = write_log(tmp_path / "drive.log", scenario_frames())
    wrong = tmp_path / f"drive.{suffix}"
    wrong.write_bytes(text.read_bytes())
    assert main(["replay", str(wrong), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{wrong}: not a " in err
    assert "Give --format" in err
    assert len(err.strip().splitlines()) == 1


def test_a_log_is_read_as_a_stream(tmp_path: Path) -> None:
    # Forty drives in one file: after its first frame only the reader's buffer is read
    # (BLF's is a container of about 128 kB of frames).
    frames = scenario_frames()
    span = DURATION_S + PERIOD_S
    many = [can.Message(timestamp=m.timestamp + k * span, arbitration_id=m.arbitration_id,
                        is_extended_id=False, data=m.data, channel=m.channel)
            for k in range(40) for m in frames]
    for name in ("drive.log", "drive.blf"):
        messages = open_log(write_log(tmp_path / name, many))
        next(messages)
        share = messages.fraction()
        assert share is not None
        assert share < 0.5, name
        assert sum(1 for _ in messages) == len(many) - 1
        assert messages.fraction() == 1.0


def test_the_progress_bar_shows_frames_per_second_on_a_terminal() -> None:
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    frames = scenario_frames()
    with LogProgress(enabled=True, console=console) as progress:
        got = list(progress.track(iter(frames), "drive.log", lambda: 0.5))
    assert got == frames
    text = out.getvalue()
    assert "drive.log" in text
    assert f"{len(frames)} frames" in text
    assert "frames/s" in text
    assert "100%" in text


def test_no_progress_bar_without_a_terminal_and_nothing_on_stdout_with_quiet(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    assert main(["replay", str(log), "--no-plot", "--out", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    assert "frames/s" not in captured.err
    assert captured.err == ""
    assert main(["replay", str(log), "--quiet", "--out", str(tmp_path / "b")]) == 0
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err == ""
    assert (tmp_path / "b" / "replay.csv").exists()
    assert (tmp_path / "b" / "replay.png").exists()  # the files are written all the same
