"""The Fig. 15-style comparison plot of runs with and without yaw stability control."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gateway.sim.plots import Trace
from gateway.sim.ysc_plots import FIG15_COLUMNS, plot_fig15

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def synthetic(gain: float, samples: int = 300) -> dict[str, np.ndarray]:
    """A lane-change-like response: the nominal a sine, the actual a scaled, lagged copy."""
    t = np.linspace(0.0, 3.0, samples)
    r_nom = 0.3 * np.sin(2.0 * np.pi * t / 3.0)
    beta_nom = -0.01 * np.sin(2.0 * np.pi * t / 3.0)
    return {"t_s": t, "yaw_rate_radps": gain * np.roll(r_nom, 10), "r_nom_radps": r_nom,
            "beta_rad": gain * np.roll(beta_nom, 10), "beta_nom_rad": beta_nom}


def test_fig15_writes_a_png_of_two_runs(tmp_path: Path) -> None:
    traces: dict[str, Trace] = {"without YSC": synthetic(1.4), "generic YSC": synthetic(1.05)}
    out = tmp_path / "fig15.png"
    assert plot_fig15(traces, out, title="double lane change, 80 km/h") == out
    data = out.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000  # two panels with curves, not an empty canvas


def test_fig15_takes_runs_of_different_lengths(tmp_path: Path) -> None:
    """Runs that end at different times share the time axis."""
    traces: dict[str, Trace] = {"without YSC": synthetic(1.4, 300),
                                "YSC in the ESP": synthetic(1.1, 250)}
    out = plot_fig15(traces, tmp_path / "fig15.png", title="t")
    assert out.read_bytes()[:8] == PNG_SIGNATURE


@pytest.mark.parametrize("column", FIG15_COLUMNS)
def test_fig15_names_a_missing_column_and_its_run(tmp_path: Path, column: str) -> None:
    broken = synthetic(1.05)
    del broken[column]
    traces: dict[str, Trace] = {"without YSC": synthetic(1.4), "generic YSC": broken}
    with pytest.raises(ValueError, match=rf"'generic YSC' has no column {column}"):
        plot_fig15(traces, tmp_path / "fig15.png", title="t")
    assert not (tmp_path / "fig15.png").exists()


def test_fig15_refuses_uneven_columns_and_no_runs(tmp_path: Path) -> None:
    uneven = synthetic(1.0)
    uneven["beta_rad"] = uneven["beta_rad"][:-1]
    with pytest.raises(ValueError, match=r"'short': column beta_rad does not have the 300"):
        plot_fig15({"short": uneven}, tmp_path / "fig15.png", title="t")
    with pytest.raises(ValueError, match="no traces"):
        plot_fig15({}, tmp_path / "fig15.png", title="t")
