"""Log replay speed, memory and fleet scaling (issue 11, part 8).

One synthetic drive (:mod:`lab.synth_log`: ESP, VCU and inverter frames at their DBC
cycle times through the project's codec, two ASR interventions) is written once per run
as candump ``-L``, Vector ASC and ASAM MF4 in one pass (python-can's candump and ASC
writers, :func:`lab.synth_log.log_writer`'s batched MF4 writer): an hour, 2.16 million
frames (two minutes with ``quick``). Every figure reuses these files.

* ``replay_fps_{candump,asc,mf4}``: frames/s of the replay as ``asr-gateway replay`` runs
  it (python-can's reader, the node on its 10 ms grid, ``replay.csv`` and
  ``events.jsonl`` written; no plot), each in a fresh child process. Baseline: python-can's
  bare reader iterating the same file in the same run.
* ``replay_vs_reader_*``: the replay's rate over the reader's (target >= 0.5: the
  gateway's work costs no more than reading the log).
* ``replay_rss_mb``: peak RSS of the replay of the long candump log minus that of a
  one-minute log (ten seconds with ``quick``), each child measuring itself (``VmHWM``
  of ``/proc/self/status``: ``ru_maxrss`` would not do, Linux carries the parent's RSS
  at the fork into it across the exec); flat within 10 MB means the replay streams.
* ``fleet_speedup_2``: wall time of ``--jobs 1`` over ``--jobs 2`` on 20 one-minute logs
  (ten seconds with ``quick``; copies of one log, so both runs do the same work).
  Target 1.6; it needs two idle cores.
"""

from __future__ import annotations

import json
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Final

import can

from benchmarks.result import BenchResult
from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.replay.fleet import plan, run_fleet
from gateway.replay.outputs import ReplayWriter
from gateway.replay.run import open_log, replay
from gateway.wire.codec import Codec
from lab.synth_log import log_writer, synth_messages

FORMATS: Final = (("candump", "log"), ("asc", "asc"), ("mf4", "mf4"))
LONG_S: Final = 3600.0  # the one-hour log: 2.16 million frames
QUICK_LONG_S: Final = 120.0
SHORT_S: Final = 60.0  # the one-minute log of the RSS comparison and the fleet
QUICK_SHORT_S: Final = 10.0
FLEET_LOGS: Final = 20
TARGET_VS_READER: Final = 0.5
TARGET_RSS_GROWTH_MB: Final = 10.0
TARGET_FLEET_SPEEDUP: Final = 1.6
KIB_PER_MB: Final = 1024.0  # VmHWM and ru_maxrss are in KiB on Linux


def _progress(text: str) -> None:
    print(f"[bench_replay] {text}", file=sys.stderr, flush=True)


def _write_logs(paths: list[Path], duration_s: float) -> dict[Path, float]:
    """Write the synthetic drive to every path in one pass; return each writer's time (s)."""
    spent = dict.fromkeys(paths, 0.0)
    loggers = [(p, log_writer(p)) for p in paths]
    try:
        for msg in synth_messages(duration_s):
            for path, logger in loggers:
                start = time.perf_counter()
                logger.on_message_received(msg)
                spent[path] += time.perf_counter() - start
    finally:
        for path, logger in loggers:
            start = time.perf_counter()
            logger.stop()
            spent[path] += time.perf_counter() - start
    return spent


def _reader_fps(path: Path) -> float:
    """Frames/s of python-can's own reader for the suffix, iterating the whole file."""
    start = time.perf_counter()
    count = 0
    with can.LogReader(path) as reader:
        for _ in reader:
            count += 1
    return count / (time.perf_counter() - start)


def replay_child(log: Path, out_dir: Path) -> dict[str, float]:
    """Replay ``log`` into ``out_dir`` here; return frames, wall time (s), peak RSS (MB)."""
    codec = Codec()
    start = time.perf_counter()
    node = GatewayNode(GatewayConfig(), codec)
    with ReplayWriter(out_dir) as writer:
        stats = replay(node, open_log(log), writer)
    wall = time.perf_counter() - start
    return {"frames": stats.frames_read, "wall_s": wall, "peak_rss_mb": _peak_rss_mb()}


def _peak_rss_mb() -> float:
    """This process's own peak RSS (MB), from its exec on."""
    status = Path("/proc/self/status")
    if status.exists():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / KIB_PER_MB
    # Elsewhere the best there is; it may include the parent's RSS at the fork.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / KIB_PER_MB


def _replay_in_child(log: Path, out_dir: Path) -> dict[str, float]:
    # A fresh interpreter per measurement: its peak RSS is its own, and no run warms the
    # caches of the next.
    done = subprocess.run([sys.executable, "-m", "benchmarks.bench_replay", str(log),
                           str(out_dir)], check=True, capture_output=True, text=True)
    result: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return result


def _fleet_wall(logs: list[Path], out_dir: Path, jobs: int) -> float:
    tasks = plan(logs, out_dir, GatewayConfig())
    start = time.perf_counter()
    rows = run_fleet(tasks, jobs=jobs)
    wall = time.perf_counter() - start
    failed = [r.error for r in rows if r.error is not None]
    if failed:
        msg = f"fleet run with --jobs {jobs} failed: {failed[0]}"
        raise RuntimeError(msg)
    return wall


def run(quick: bool) -> list[BenchResult]:
    """Generate the logs, measure every figure of the module notes."""
    long_s = QUICK_LONG_S if quick else LONG_S
    short_s = QUICK_SHORT_S if quick else SHORT_S
    results: list[BenchResult] = []
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        root = Path(tmp)
        long_logs = {name: root / f"drive.{suffix}" for name, suffix in FORMATS}
        _progress(f"writing a {long_s:.0f} s drive as {', '.join(long_logs)} ...")
        start = time.perf_counter()
        spent = _write_logs(list(long_logs.values()), long_s)
        _progress(f"  {time.perf_counter() - start:.1f} s in all; writers: " + ", ".join(
            f"{name} {spent[path]:.1f} s" for name, path in long_logs.items()))
        long_peak = 0.0
        for name, path in long_logs.items():
            reader = _reader_fps(path)
            _progress(f"{name}: python-can reader {reader:,.0f} frames/s; replaying ...")
            child = _replay_in_child(path, root / f"out_{name}")
            fps = child["frames"] / child["wall_s"]
            _progress(f"{name}: replay {fps:,.0f} frames/s ({child['frames']:.0f} frames in "
                      f"{child['wall_s']:.1f} s, peak RSS {child['peak_rss_mb']:.1f} MB)")
            results.append(BenchResult(
                f"replay_fps_{name}", fps, "frames/s", None, "higher", baseline=reader,
                baseline_name=f"python-can's bare reader on the same {name} file"))
            results.append(BenchResult(f"replay_vs_reader_{name}", fps / reader, "x",
                                       TARGET_VS_READER, "higher"))
            if name == "candump":
                long_peak = child["peak_rss_mb"]

        short_log = root / "short.log"
        _write_logs([short_log], short_s)
        short = _replay_in_child(short_log, root / "out_short")
        _progress(f"peak RSS: {short['peak_rss_mb']:.1f} MB for {short_s:.0f} s of log, "
                  f"{long_peak:.1f} MB for {long_s:.0f} s")
        results.append(BenchResult("replay_rss_mb", long_peak - short["peak_rss_mb"], "MB",
                                   TARGET_RSS_GROWTH_MB, "lower"))

        fleet_dir = root / "fleet"
        fleet_dir.mkdir()
        fleet_logs = [fleet_dir / f"car{k:02d}.log" for k in range(FLEET_LOGS)]
        for path in fleet_logs:
            shutil.copyfile(short_log, path)
        _progress(f"fleet: {FLEET_LOGS} logs of {short_s:.0f} s, --jobs 1 ...")
        one = _fleet_wall(fleet_logs, root / "fleet_out1", jobs=1)
        _progress(f"fleet: --jobs 1 {one:.1f} s; --jobs 2 ...")
        two = _fleet_wall(fleet_logs, root / "fleet_out2", jobs=2)
        _progress(f"fleet: --jobs 2 {two:.1f} s")
        results.append(BenchResult("fleet_speedup_2", one / two, "x", TARGET_FLEET_SPEEDUP,
                                   "higher"))
    return results


if __name__ == "__main__":
    # The child of _replay_in_child: one replay, its figures as one JSON line.
    print(json.dumps(replay_child(Path(sys.argv[1]), Path(sys.argv[2]))))
