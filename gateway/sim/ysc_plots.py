"""Figures that compare runs with and without yaw stability control, in the paper's style.

:func:`plot_fig15` draws Fig. 15 of the paper for any number of runs of the same
manoeuvre: yaw rate and side slip over time against their nominal values. It draws
with the figure helpers of :mod:`gateway.sim.plots` (Agg canvas, no pyplot state).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from gateway.sim.plots import Trace, _figure, _save

# Columns plot_fig15 reads from every trace.
FIG15_COLUMNS = ("t_s", "yaw_rate_radps", "r_nom_radps", "beta_rad", "beta_nom_rad")
# Figure height (in) of the two stacked panels: the paper's figure is about square.
FIG15_HEIGHT_IN = 7.5


def _check_traces(traces: Mapping[str, Trace], columns: tuple[str, ...]) -> None:
    """Refuse an empty mapping, a trace that lacks a column, or columns of unequal length."""
    if not traces:
        msg = "plot_fig15: no traces to plot"
        raise ValueError(msg)
    for label, trace in traces.items():
        missing = [name for name in columns if name not in trace]
        if missing:
            msg = f"plot_fig15: trace {label!r} has no column {', '.join(missing)}"
            raise ValueError(msg)
        samples = len(trace["t_s"])
        uneven = [name for name in columns if len(trace[name]) != samples]
        if uneven:
            msg = (f"plot_fig15: trace {label!r}: column {', '.join(uneven)} does not have "
                   f"the {samples} samples of t_s")
            raise ValueError(msg)


def plot_fig15(traces: Mapping[str, Trace], out: Path, *, title: str) -> Path:
    """Write the paper's Fig. 15 for the runs in ``traces`` (label -> trace) to ``out`` (PNG).

    Upper panel: the yaw rate (deg/s) of every run and, dashed, the nominal yaw rate
    ``r_nom_radps`` of the first run; lower panel: the side slip ``beta_rad`` (deg) of
    every run and, dashed, the nominal side slip ``beta_nom_rad`` of the first run. The
    runs share the time axis (s). Labels name the runs, e.g. "without YSC",
    "YSC in the ESP", "generic YSC". Returns ``out``.

    Raises ``ValueError`` naming the label and the column when a trace lacks one of
    :data:`FIG15_COLUMNS` or its columns differ in length, and when there is no trace.
    """
    _check_traces(traces, FIG15_COLUMNS)
    fig, (a_r, a_beta) = _figure(2, FIG15_HEIGHT_IN)
    fig.suptitle(title)
    for label, trace in traces.items():
        t = trace["t_s"]
        a_r.plot(t, np.degrees(trace["yaw_rate_radps"]), label=label)
        a_beta.plot(t, np.degrees(trace["beta_rad"]), label=label)
    first_label, first = next(iter(traces.items()))
    t = first["t_s"]
    a_r.plot(t, np.degrees(first["r_nom_radps"]), "k--", lw=1.0,
             label=f"nominal r_nom ({first_label})")
    a_beta.plot(t, np.degrees(first["beta_nom_rad"]), "k--", lw=1.0,
                label=f"nominal beta_nom ({first_label})")
    a_r.set_ylabel("yaw rate (deg/s)")
    a_beta.set_ylabel("side slip (deg)")
    a_beta.set_xlabel("time (s)")
    for ax in (a_r, a_beta):
        ax.axhline(0.0, color="black", lw=0.5)
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out)
