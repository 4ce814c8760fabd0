"""Fleet replay: many logs on local processes or a Dask cluster give the serial results."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.util
import re
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.commands.replay_fleet import (
    EXIT_LOG_FAILED,
    EXIT_OK,
    EXIT_USAGE,
    add_fleet_arguments,
    run_fleet_command,
    wants_fleet,
)
from gateway.config import GatewayConfig
from gateway.replay.fleet import (
    FLEET_COLUMN_NAMES,
    FleetError,
    FleetRow,
    expand_logs,
    output_names,
    plan,
    run_fleet,
    write_fleet_csv,
)
from lab.synth_log import frame_count, synth_messages, write_synth_log

# (file name, log duration s, ASR interventions): each log differs from the others, and
# between them they cover a text format, a compressed one and a binary one.
LOGS = (("drive_a.log", 4.0, 1), ("drive_b.asc", 6.0, 2), ("drive_c.log.gz", 2.0, 0),
        ("drive_d.blf", 4.0, 1))
CORRUPT = "broken.log"
# The example logs of every format: a closed loop recorded with the gateway's own frames.
EXAMPLES = Path(__file__).resolve().parents[1] / "data"


def _args(*argv: str) -> argparse.Namespace:
    """Parse as the replay command does: its own options plus the fleet ones."""
    parser = argparse.ArgumentParser()
    parser.add_argument("logs", nargs="+", type=Path)
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--format", default=None)
    parser.add_argument("--channel", default=None)
    parser.add_argument("--no-plot", action="store_true")
    parser.add_argument("--quiet", action="store_true")
    add_fleet_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.fixture(scope="module")
def logs_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A directory of synthetic drives, one per format, and nothing else."""
    root = tmp_path_factory.mktemp("fleet_logs")
    for name, duration_s, interventions in LOGS:
        assert write_synth_log(root / name, duration_s,
                               interventions=interventions) == frame_count(duration_s)
    return root


@pytest.fixture
def with_corrupt(logs_dir: Path, tmp_path: Path) -> Path:
    """The drives plus a candump log whose third line is not a frame."""
    root = tmp_path / "with_corrupt"
    root.mkdir()
    for name, _, _ in LOGS:
        (root / name).write_bytes((logs_dir / name).read_bytes())
    lines = (logs_dir / "drive_a.log").read_text().splitlines(keepends=True)
    (root / CORRUPT).write_text("".join([*lines[:2], "this is not a candump line\n", *lines[2:]]))
    return root


def _logs(root: Path) -> list[Path]:
    return [root / name for name, _, _ in LOGS]


def _no_time(rows: list[FleetRow]) -> list[FleetRow]:
    return [dataclasses.replace(r, wall_s=0.0, out=Path(r.out).name) for r in rows]


def _outputs(out_dir: Path) -> dict[str, bytes]:
    """Every file each log's replay wrote, by relative path (fleet.csv left out)."""
    return {str(p.relative_to(out_dir)): p.read_bytes() for p in sorted(out_dir.rglob("*"))
            if p.is_file() and p.name != "fleet.csv"}


@pytest.fixture(scope="module")
def serial(logs_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[
        list[FleetRow], dict[str, bytes]]:
    """The serial run (--jobs 1, in this process): the reference of every other run."""
    out = tmp_path_factory.mktemp("serial")
    rows = run_fleet(plan(_logs(logs_dir), out, GatewayConfig()))
    return rows, _outputs(out)


def test_serial_run_is_the_single_log_replay(logs_dir: Path, tmp_path: Path,
                                             serial: tuple[list[FleetRow], dict[str, bytes]]
                                             ) -> None:
    rows, outputs = serial
    assert [r.error for r in rows] == [None] * len(LOGS)
    for (name, duration_s, interventions), row in zip(LOGS, rows, strict=True):
        assert row.log == str(logs_dir / name)
        assert row.frames == frame_count(duration_s)
        assert row.interventions == interventions
        # Each request ends before the log does: it has its peak (10 % asked, 35 % pedal).
        assert (row.peak_reduction_nm is not None) == (interventions > 0)
        assert row.monitor_trips == 0
        assert row.divergences is None
        assert row.wall_s > 0.0
        stem = name.split(".")[0]
        single = tmp_path / stem
        assert main(["replay", str(logs_dir / name), "--out", str(single), "--no-plot"]) == 0
        for out_file in ("replay.csv", "events.jsonl"):
            assert outputs[f"{stem}/{out_file}"] == (single / out_file).read_bytes()


def test_two_jobs_equal_one(logs_dir: Path, tmp_path: Path,
                            serial: tuple[list[FleetRow], dict[str, bytes]]) -> None:
    finished: list[int] = []
    rows = run_fleet(plan(_logs(logs_dir), tmp_path, GatewayConfig()), jobs=2,
                     on_row=lambda i, _row: finished.append(i))
    assert sorted(finished) == list(range(len(LOGS)))
    assert _no_time(rows) == _no_time(serial[0])
    assert _outputs(tmp_path) == serial[1]


def test_corrupt_log_is_an_error_row_and_the_others_complete(
        with_corrupt: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
        serial: tuple[list[FleetRow], dict[str, bytes]]) -> None:
    out = tmp_path / "out"
    code = run_fleet_command(_args(str(with_corrupt), "--out", str(out), "--no-plot",
                                   "--jobs", "2"), GatewayConfig())
    assert code == EXIT_LOG_FAILED
    with (out / "fleet.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    # Input order: the directory's log files sorted by name.
    assert [Path(r["log"]).name for r in table] == sorted([CORRUPT, *(n for n, _, _ in LOGS)])
    bad = table[0]
    assert Path(bad["log"]).name == CORRUPT
    assert CORRUPT in bad["error"]
    assert re.search(r"\b(line|record) 3\b", bad["error"])  # where it failed
    assert bad["frames"] == bad["interventions"] == bad["divergences"] == ""
    good = {Path(r["log"]).name: r for r in table[1:]}
    for name, duration_s, interventions in LOGS:
        assert good[name]["error"] == ""
        assert int(good[name]["frames"]) == frame_count(duration_s)
        assert int(good[name]["interventions"]) == interventions
    stdout = capsys.readouterr().out
    assert f"{CORRUPT}: FAILED" in stdout
    assert sum(line.startswith("[") for line in stdout.splitlines()) == len(LOGS) + 1
    assert "1 failed" in stdout
    written = _outputs(out)
    assert {k: v for k, v in written.items() if not k.startswith("broken/")} == serial[1]


def test_truncated_log_replays_with_its_warning(logs_dir: Path, tmp_path: Path) -> None:
    text = (logs_dir / "drive_a.log").read_text()
    cut = tmp_path / "cut.log"
    cut.write_text(text[: len(text) - 7])  # the last line cut mid-line
    [row] = run_fleet(plan([cut], tmp_path / "out", GatewayConfig()))
    assert row.error is None
    assert row.warning is not None
    assert "cut.log" in row.warning
    assert row.frames == frame_count(4.0) - 1


def test_quiet_prints_only_the_failures(with_corrupt: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    code = run_fleet_command(_args(str(with_corrupt / "*.log"), "--out", str(tmp_path),
                                   "--no-plot", "--quiet"), GatewayConfig())
    assert code == EXIT_LOG_FAILED
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert CORRUPT in captured.err


def test_every_log_replayed_exits_zero(logs_dir: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    code = run_fleet_command(_args(str(logs_dir / "drive_a.log"), "--jobs", "1", "--out",
                                   str(tmp_path), "--no-plot"), GatewayConfig())
    assert code == EXIT_OK
    assert (tmp_path / "drive_a" / "replay.csv").is_file()
    assert "1 logs, 1 replayed, 0 failed" in capsys.readouterr().out


def test_directory_and_glob_expansion(logs_dir: Path, tmp_path: Path) -> None:
    names = sorted(n for n, _, _ in LOGS)
    assert [p.name for p in expand_logs([logs_dir])] == names
    assert [p.name for p in expand_logs([str(logs_dir / "*.log*")])] == [
        "drive_a.log", "drive_c.log.gz"]
    # Arguments keep their order; a log named twice is replayed once.
    both = expand_logs([logs_dir / "drive_b.asc", str(logs_dir / "drive_*.log"), logs_dir])
    assert [p.name for p in both] == ["drive_b.asc", "drive_a.log", "drive_c.log.gz",
                                      "drive_d.blf"]
    nested = tmp_path / "fleet" / "car7" / "day2"
    nested.mkdir(parents=True)
    (nested / "run.log").write_bytes((logs_dir / "drive_a.log").read_bytes())
    (nested / "notes.txt").write_text("not a log\n")
    with pytest.raises(FleetError, match="no log files in the directory"):
        expand_logs([tmp_path / "fleet"])
    assert expand_logs([str(tmp_path / "fleet" / "**" / "*")]) == [nested / "run.log"]
    with pytest.raises(FleetError, match=r"no log files match"):
        expand_logs([str(tmp_path / "*.mf4")])
    # The output directory's replay.csv files would read as python-can CSV logs; a log
    # of the user's there is still a log.
    out = nested / "out"
    out.mkdir()
    (out / "replay.csv").write_text("t_s\n")
    (out / "fleet.csv").write_text("log\n")
    (out / "kept.csv").write_text("timestamp\n")
    assert expand_logs([str(tmp_path / "fleet" / "**" / "*")], exclude=nested) == [
        out / "kept.csv", nested / "run.log"]
    # A file named outright is kept even if missing: it becomes that log's error row.
    missing = tmp_path / "gone.log"
    assert expand_logs([missing]) == [missing]
    [row] = run_fleet(plan([missing], tmp_path / "o", GatewayConfig()))
    assert row.error == f"{missing}: no such file"


def test_batched_mf4_writer_reads_back_as_written(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    path = tmp_path / "drive.mf4"
    write_synth_log(path, 2.0)
    expected = list(synth_messages(2.0))
    with can.LogReader(path) as reader:
        got = list(reader)
    assert len(got) == len(expected) == frame_count(2.0)
    # MF4 numbers its channels: the synthetic drive's can0 reads back as 0.
    assert {m.channel for m in got} == {0}
    assert all(g.equals(e, timestamp_delta=1e-6, check_channel=False)
               for g, e in zip(got, expected, strict=True))


def test_shared_stems_get_their_own_directories() -> None:
    logs = [Path("day1/a.log"), Path("b.asc"), Path("day2/a.log"), Path("a.asc.gz")]
    assert output_names(logs) == ["a-1", "b", "a-2", "a-3"]


def test_wants_fleet(logs_dir: Path) -> None:
    assert not wants_fleet(_args(str(logs_dir / "drive_a.log")))
    assert wants_fleet(_args(str(logs_dir)))
    assert wants_fleet(_args(str(logs_dir / "*.asc")))
    assert wants_fleet(_args(str(logs_dir / "drive_a.log"), str(logs_dir / "drive_b.asc")))
    assert wants_fleet(_args(str(logs_dir / "drive_a.log"), "--jobs", "1"))
    assert wants_fleet(_args(str(logs_dir / "drive_a.log"), "--scheduler", "tcp://h:8786"))


def test_usage_errors_exit_2(logs_dir: Path, tmp_path: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    assert run_fleet_command(_args(str(tmp_path / "*.log"), "--out", str(tmp_path)),
                             GatewayConfig()) == EXIT_USAGE
    assert "no log files match" in capsys.readouterr().err
    assert run_fleet_command(_args(str(logs_dir), "--jobs", "0", "--out", str(tmp_path)),
                             GatewayConfig()) == EXIT_USAGE
    assert "--jobs must be at least 1" in capsys.readouterr().err
    assert not (tmp_path / "fleet.csv").exists()


def test_scheduler_without_dask_names_the_extra(logs_dir: Path, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "distributed" else real(name, *a))
    tasks = plan(_logs(logs_dir), tmp_path, GatewayConfig())
    with pytest.raises(FleetError, match=r"pip install 'asr-gateway\[fleet\]'"):
        run_fleet(tasks, scheduler="tcp://127.0.0.1:8786")


def test_unreachable_scheduler_is_a_usage_error(logs_dir: Path, tmp_path: Path) -> None:
    # Port 9 (discard) on loopback: nothing listens there, the connection is refused.
    tasks = plan(_logs(logs_dir), tmp_path, GatewayConfig())
    with pytest.raises(FleetError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1:9"):
        run_fleet(tasks, scheduler="tcp://127.0.0.1:9", connect_timeout_s=1.0)


def test_fleet_csv_header_and_cells(tmp_path: Path) -> None:
    row = FleetRow("a.log", "out/a", 10, 2, 1, 12.5, 0, 0, None, 0.25, None)
    bad = FleetRow("b.log", "out/b", None, None, None, None, None, None, None, 0.0,
                   "b.log: empty file")
    cut = dataclasses.replace(row, warning="c.log: truncated log: line 9 cut mid-line")
    path = write_fleet_csv(tmp_path / "fleet.csv", [row, bad, cut])
    with path.open(newline="") as f:
        table = list(csv.reader(f))
    assert tuple(table[0]) == FLEET_COLUMN_NAMES
    assert table[1] == ["a.log", "out/a", "10", "2", "1", "12.5", "0", "0", "", "0.25", "",
                        ""]
    assert table[2][-1] == "b.log: empty file"
    assert table[2][2:9] == [""] * 7
    assert table[3][-2:] == ["c.log: truncated log: line 9 cut mid-line", ""]


@pytest.fixture(scope="module")
def cluster() -> Iterator[str]:
    """A Dask LocalCluster of two worker processes on loopback; yields its address."""
    distributed = pytest.importorskip("distributed")
    dask = pytest.importorskip("dask")
    # A loaded two-core CI machine starts a worker process (it imports distributed and
    # the gateway) in more than the default 30 s connect timeout now and then.
    with (dask.config.set({"distributed.comm.timeouts.connect": "120s"}),
          distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                   host="127.0.0.1", dashboard_address=None) as local):
        yield local.scheduler_address


@pytest.mark.slow
def test_local_cluster_equals_the_serial_run(
        cluster: str, logs_dir: Path, tmp_path: Path,
        serial: tuple[list[FleetRow], dict[str, bytes]]) -> None:
    finished: list[int] = []
    rows = run_fleet(plan(_logs(logs_dir), tmp_path, GatewayConfig()), scheduler=cluster,
                     on_row=lambda i, _row: finished.append(i))
    assert sorted(finished) == list(range(len(LOGS)))
    assert _no_time(rows) == _no_time(serial[0])
    assert _outputs(tmp_path) == serial[1]


def _examples() -> list[Path]:
    found = expand_logs([str(EXAMPLES / "launch-low-mu.*")]) if EXAMPLES.is_dir() else []
    if not found:
        pytest.skip("no example logs in tests/data")
    return found


@pytest.fixture(scope="module")
def examples_serial(tmp_path_factory: pytest.TempPathFactory) -> tuple[
        list[FleetRow], dict[str, bytes]]:
    """The example logs replayed with --compare, serially."""
    out = tmp_path_factory.mktemp("examples_serial")
    rows = run_fleet(plan(_examples(), out, GatewayConfig(), compare=True))
    return rows, _outputs(out)


def test_examples_compare_without_divergences_in_parallel(
        tmp_path: Path, examples_serial: tuple[list[FleetRow], dict[str, bytes]]) -> None:
    rows, outputs = examples_serial
    assert {Path(r.log).suffix for r in rows} >= {".log", ".asc", ".blf", ".mf4"}
    for row in rows:
        assert row.error is None
        assert row.divergences == 0
        assert row.interventions == 1
    assert any(k.endswith("/divergences.csv") for k in outputs)
    parallel = run_fleet(plan(_examples(), tmp_path, GatewayConfig(), compare=True), jobs=2)
    assert _no_time(parallel) == _no_time(rows)
    assert _outputs(tmp_path) == outputs


def test_compare_on_a_log_without_gateway_frames_fails_that_log(logs_dir: Path,
                                                                tmp_path: Path) -> None:
    code = run_fleet_command(_args(str(logs_dir / "drive_a.log"), str(_examples()[0]),
                                   "--out", str(tmp_path), "--no-plot"),
                             GatewayConfig())
    assert code == EXIT_OK  # without --compare both replay
    args = _args(str(logs_dir / "drive_a.log"), str(_examples()[0]), "--out",
                 str(tmp_path), "--no-plot")
    args.compare, args.tolerance, args.settle = True, [], 0.0
    assert run_fleet_command(args, GatewayConfig()) == EXIT_LOG_FAILED
    with (tmp_path / "fleet.csv").open(newline="") as f:
        synthetic, example = list(csv.DictReader(f))
    assert "holds no gateway frames" in synthetic["error"]
    assert synthetic["divergences"] == ""
    assert example["error"] == ""
    assert example["divergences"] == "0"


@pytest.mark.slow
def test_local_cluster_examples_with_compare(
        cluster: str, tmp_path: Path,
        examples_serial: tuple[list[FleetRow], dict[str, bytes]]) -> None:
    rows = run_fleet(plan(_examples(), tmp_path, GatewayConfig(), compare=True),
                     scheduler=cluster)
    assert _no_time(rows) == _no_time(examples_serial[0])
    assert _outputs(tmp_path) == examples_serial[1]


@pytest.mark.slow
def test_local_cluster_through_the_command(cluster: str, with_corrupt: Path, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    code = run_fleet_command(_args(str(with_corrupt), "--scheduler", cluster, "--out",
                                   str(tmp_path), "--no-plot"), GatewayConfig())
    assert code == EXIT_LOG_FAILED
    with (tmp_path / "fleet.csv").open(newline="") as f:
        table = list(csv.DictReader(f))
    assert [bool(r["error"]) for r in table] == [True] + [False] * len(LOGS)
    assert f"the Dask cluster at {cluster}" in capsys.readouterr().out
