"""Regenerate the example CAN logs in ``tests/data/``: ``python -m lab.make_example_logs``.

One log per format python-can writes (candump ``.log``, Vector ``.asc`` and ``.blf``, PCAN
``.trc``, python-can ``.csv`` and ``.db``, ASAM ``.mf4``), each the bus of the same
closed loop: the first :data:`DURATION_S` of the ``launch-low-mu`` scenario (full pedal
from standstill on friction 0.2) recorded as ``asr-gateway sim --bus-log`` records it,
stamped with the simulation's time on channel ``can0``. The logs hold the gateway's
start-up (the partners' frames are missing for its first cycles: its timeouts raise and
clear), the ESP's ASR intervention from 0.1 s after the settle phase, and every frame the
gateway sends. No scenario has an MSR request in the same run as an ASR intervention
(``msr-low-mu`` is a coast-down), so the examples show the ASR path.

The simulation is deterministic, and so are the bytes of most files: ``.log``, ``.blf``,
``.trc``, ``.csv`` and ``.db`` come out the same on every run with the same python-can
and asammdf (the versions of ``constraints.txt``). Two formats embed the wall-clock time
of writing and differ in those bytes only: ``.asc`` (its ``date`` header line) and
``.mf4`` (the time of its file-history block); their frames are the same on every run.
``tests/replay/test_example_logs.py`` checks both.

``--out DIR`` writes elsewhere (the test regenerates into a temporary directory).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.transport.logfile import BusLog

REPO = Path(__file__).resolve().parents[1]
DATA_DIR = REPO / "tests" / "data"
SCENARIO = "launch-low-mu"
# Scenario time recorded (s), after the scenario's 0.5 s settle phase: the intervention
# begins at 0.1 s and is steady by 1 s; 2.5 s keeps each file well under 1 MB.
DURATION_S = 2.5
STEM = "launch-low-mu"
SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".db", ".mf4")
# The formats whose bytes are the same on every run (see the module notes).
BYTE_DETERMINISTIC = frozenset({".log", ".blf", ".trc", ".csv", ".db"})


def example_path(out_dir: Path, suffix: str) -> Path:
    """Return the example log of format ``suffix`` in ``out_dir``."""
    return out_dir / f"{STEM}{suffix}"


def write_example(path: Path) -> int:
    """Record the example closed loop into ``path`` (format from the suffix); return frames."""
    with BusLog(path) as bus_log:
        run_offline(SCENARIOS[SCENARIO], ScenarioOptions(), bus_log=bus_log,
                    duration_s=DURATION_S)
        return bus_log.frames


def write_examples(out_dir: Path) -> list[Path]:
    """Write every example log into ``out_dir``; return their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for suffix in SUFFIXES:
        path = example_path(out_dir, suffix)
        write_example(path)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    """Write the example logs and print their sizes."""
    parser = argparse.ArgumentParser(prog="python -m lab.make_example_logs",
                                     description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--out", type=Path, default=DATA_DIR,
                        help="output directory (default tests/data)")
    args = parser.parse_args(argv)
    for path in write_examples(args.out):
        same = "same bytes each run" if path.suffix in BYTE_DETERMINISTIC else \
            "same frames each run (wall-clock date inside)"
        print(f"{path}: {path.stat().st_size} bytes, {same}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
