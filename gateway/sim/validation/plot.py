"""``validate.png``: recorded against simulated yaw rate and lateral acceleration (Fig. 7-8).

matplotlib's object API on the Agg canvas: no pyplot state, no display. The caller checks
that matplotlib (the ``sim`` extra) is installed before importing this module.
"""

from __future__ import annotations

from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gateway.sim.trace import FloatArray
from gateway.sim.validation.compare import SignalMetrics, Validation

DPI = 110
FIGSIZE_IN = (10.0, 8.0)


def _compare(ax: Axes, t: FloatArray, recorded: FloatArray, simulated: FloatArray, *,
             m: SignalMetrics, ylabel: str) -> None:
    ax.plot(t, recorded, label="recorded (vehicle)", color="black", lw=1.4)
    ax.plot(t, simulated, label="double-track model", color="tab:red", lw=1.2, ls="--")
    ax.set_ylabel(ylabel)
    ax.set_title(f"{m.name}: RMS error {m.rms_error:.3g} {m.unit} ({m.rms_error_pct:.1f} % of "
                 f"the recorded RMS), peak error {m.peak_error:.3g} {m.unit}, "
                 f"lag {m.lag_ms:+.1f} ms", fontsize=9)
    ax.legend(loc="best")
    ax.grid(visible=True, alpha=0.3)


def plot_validation(v: Validation, png_path: Path, title: str) -> Path:
    """Draw ``v`` into ``png_path`` under ``title``; return the path.

    Top: the recorded steering-wheel angle, the model's input (the paper's Fig. 7).
    Middle: recorded and simulated yaw rate (Fig. 8). Bottom: lateral acceleration.
    """
    fig = Figure(figsize=FIGSIZE_IN, dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    steer, yaw, lat = fig.subplots(3, 1, sharex=True, height_ratios=(1, 2, 2))
    steer.plot(v.t_s, v.steer_wheel_deg, color="tab:blue")
    steer.set_ylabel("steering wheel [deg]")
    steer.grid(visible=True, alpha=0.3)
    steer.set_title(f"{title}: model validation - {'PASS' if v.passed else 'FAIL'}")
    _compare(yaw, v.t_s, v.yaw_recorded_dps, v.yaw_simulated_dps, m=v.yaw_rate,
             ylabel="yaw rate [deg/s]")
    _compare(lat, v.t_s, v.lat_recorded_mps2, v.lat_simulated_mps2, m=v.lat_accel,
             ylabel="lateral acceleration [m/s²]")
    lat.set_xlabel("time since the log's first frame [s]")
    fig.savefig(png_path)
    return png_path
