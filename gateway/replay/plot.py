"""``replay.png``: requested, commanded and actual torque with the state and the faults.

Drawn from ``replay.csv`` after the replay (one row per 10 ms cycle), on matplotlib's Agg
canvas: no pyplot state, no display. Needs matplotlib (the ``sim`` extra); the caller
checks that it is installed before importing this module.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 110
FIGSIZE_IN = (10.0, 7.0)


def _column(rows: list[dict[str, str]], name: str) -> list[float]:
    # An empty cell (not received yet, or SNA) is a gap in the line, not a zero.
    return [float(r[name]) if r[name] else math.nan for r in rows]


def plot_replay(csv_path: Path, png_path: Path, title: str) -> Path:
    """Draw ``replay.csv`` at ``csv_path`` into ``png_path`` under ``title``; return the path.

    Top: the driver demand, the ESP's ASR target (fast path, % of the reference torque
    in Nm, while ASR_Request is set), the gateway's command and the inverter's actual
    torque, all in Nm. Bottom: gateway state, intervention state and the fault bits.
    """
    with csv_path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    t = _column(rows, "t_s")
    reference = _column(rows, "reference_torque_nm")
    fast = _column(rows, "torque_reduction_fast_pct")
    asr = _column(rows, "asr_request")
    target = [p * r / 100.0 if a == 1.0 else math.nan
              for p, r, a in zip(fast, reference, asr, strict=True)]
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(2, 1))
    top.plot(t, _column(rows, "driver_demand_nm"), label="driver demand (VCU)", color="0.5")
    top.plot(t, _column(rows, "torque_command_nm"), label="command (gateway)", color="tab:blue")
    top.plot(t, _column(rows, "actual_torque_nm"), label="actual (inverter)", color="tab:green")
    # Drawn last: while the request is honoured it lies on the command.
    top.plot(t, target, label="ASR target (ESP)", color="tab:red", ls="--")
    top.set_ylabel("torque [Nm]")
    top.legend(loc="best")
    top.grid(visible=True, alpha=0.3)
    bottom.step(t, _column(rows, "gateway_state"), where="post", label="gateway state")
    bottom.step(t, _column(rows, "intervention_state"), where="post",
                label="intervention state")
    faults = _column(rows, "gateway_faults")
    bottom.step(t, [1.0 if f > 0 else 0.0 for f in faults], where="post",
                label="any fault", color="tab:red")
    bottom.set_ylabel("state")
    bottom.set_xlabel("log time [s]")
    bottom.legend(loc="best")
    bottom.grid(visible=True, alpha=0.3)
    top.set_title(title)
    fig.savefig(png_path)
    return png_path
