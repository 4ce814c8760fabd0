"""``asr-gateway ysc-gains --config FILE [--out FILE] [--plot PNG]``: design the YSC gain table.

The design (an LQR per speed on the single-track model, :mod:`gateway.core.ysc.lqr_design`)
needs scipy and the plot matplotlib, both of the ``sim`` extra; they are imported only
after the check for them, so the base install prints one line instead of a traceback and
``asr-gateway --help`` loads neither.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from pathlib import Path

from gateway.commands.ysc_table import gain_table_path
from gateway.config import ConfigError, load_config
from gateway.core.ysc.gains import GainTable
from gateway.core.ysc.single_track import SingleTrackParams

EXIT_CONFIG_ERROR = 2
EXIT_WRITE_ERROR = 1
# Same code as a usage or configuration error: installing the extra is the fix.
EXIT_MISSING_EXTRA = 2
DEFAULT_OUT = Path("ysc-gains.json")
MPS_TO_KMH = 3.6
# Speeds of the plot's curves (with the interpolated gains the gateway uses between rows).
PLOT_SAMPLES = 401
# The design's packages: numpy for the matrices, scipy for the Riccati equation.
DESIGN_MODULES = ("numpy", "scipy")
PLOT_MODULES = ("matplotlib",)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``ysc-gains`` subcommand."""
    p = sub.add_parser(
        "ysc-gains",
        help="design the yaw stability controller's gain table (needs the sim extra)",
        description=(
            "Design the speed-scheduled gain table of the generic yaw stability controller, "
            "M = k_beta (beta_nom - beta) + k_r (r_nom - r) (paper section 4.2, eq. 25): one "
            "LQR per speed on the linear single-track model of [ysc.vehicle] at mu = 1, with "
            "the speed grid and the Bryson weights of [ysc.design]. Writes the table as JSON "
            "together with a SHA-256 hash of [ysc.vehicle] and [ysc.design]; the gateway "
            "refuses a table whose hash does not match its own configuration, so after any "
            "change to those sections run this command again. Prints the gains and the "
            "open- and closed-loop poles per speed. Needs scipy (and matplotlib for --plot): "
            "pip install 'asr-gateway[sim]'."),
        epilog=("Exit codes: 0 table written; 1 a file cannot be written; 2 configuration or "
                "usage error, a failed design, or the sim extra missing."),
    )
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="the gateway TOML configuration file")
    p.add_argument("--out", type=Path, metavar="FILE",
                   help=("where to write the table (JSON); default: the configuration's "
                         "ysc.gain_table_file if set (a relative name is taken relative to "
                         f"the configuration file's folder, as the gateway reads it), else "
                         f"{DEFAULT_OUT}"))
    p.add_argument("--plot", type=Path, metavar="PNG",
                   help="also draw the gains and the poles against speed to this PNG file")
    p.set_defaults(func=run)


def _require(command: str, modules: tuple[str, ...], headline: str) -> int | None:
    """None when ``modules`` can be imported; else print one line and return 2."""
    # find_spec looks the package up without importing it.
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if not missing:
        return None
    print(f"asr-gateway {command}: needs {headline}: pip install 'asr-gateway[sim]' "
          f"(missing: {', '.join(missing)})", file=sys.stderr)
    return EXIT_MISSING_EXTRA


def format_poles(poles: tuple[complex, complex]) -> str:
    """Format a pole pair (1/s): ``-4.26 +/- 5.72j`` (complex), ``-4.55, -36.83`` (real)."""
    first, second = poles
    if first.imag != 0.0:
        return f"{first.real:.2f} +/- {abs(first.imag):.2f}j"
    return f"{first.real:.2f}, {second.real:.2f}"


def format_table(table: GainTable, p: SingleTrackParams) -> str:
    """Render one line per row: speed, gains, open- and closed-loop poles and damping."""
    from gateway.core.ysc.lqr_design import (  # noqa: PLC0415  (scipy: after the check)
        closed_loop_matrix,
        damping_ratio,
        matrix_poles,
    )

    header = ("speed m/s", "km/h", "k_beta Nm/rad", "k_r Nm s/rad", "open-loop poles 1/s",
              "zeta", "closed-loop poles 1/s", "zeta")
    rows = [header]
    for v, kb, kr in zip(table.speeds_mps, table.k_side_slip_nm_per_rad,
                         table.k_yaw_rate_nm_s_per_rad, strict=True):
        open_loop = closed_loop_matrix(p, v, 0.0, 0.0)
        closed = closed_loop_matrix(p, v, kb, kr)
        rows.append((f"{v:.1f}", f"{v * MPS_TO_KMH:.0f}", f"{kb:.0f}", f"{kr:.0f}",
                     format_poles(matrix_poles(open_loop)), f"{damping_ratio(open_loop):.2f}",
                     format_poles(matrix_poles(closed)), f"{damping_ratio(closed):.2f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append("M = k_beta (beta_nom - beta) + k_r (r_nom - r), Nm, counter-clockwise positive;")
    lines.append("poles of the single-track model at mu = 1; zeta > 1: two real poles.")
    lines.append(f"params_hash {table.params_hash}")
    return "\n".join(lines)


def draw(table: GainTable, p: SingleTrackParams, out: Path) -> None:
    """Draw the gains and the poles' real parts and damping against speed to a PNG."""
    from matplotlib.figure import Figure  # noqa: PLC0415  (sim extra: after the check)

    from gateway.core.ysc.lqr_design import (  # noqa: PLC0415
        closed_loop_matrix,
        damping_ratio,
        matrix_poles,
    )

    lo, hi = table.speeds_mps[0], table.speeds_mps[-1]
    speeds = [lo + (hi - lo) * i / (PLOT_SAMPLES - 1) for i in range(PLOT_SAMPLES)]
    gains = [table.gains_at(v) for v in speeds]
    open_loops = [closed_loop_matrix(p, v, 0.0, 0.0) for v in speeds]
    closed = [closed_loop_matrix(p, v, kb, kr) for v, (kb, kr) in zip(speeds, gains, strict=True)]
    fig = Figure(figsize=(10, 9), layout="constrained")
    ax_gain, ax_pole, ax_zeta = fig.subplots(3, 1, sharex=True)
    ax_gain.plot(speeds, [g[0] for g in gains], color="tab:blue", lw=2,
                 label="k_beta (Nm/rad)")
    ax_gain.plot(speeds, [g[1] for g in gains], color="tab:red", lw=2,
                 label="k_r (Nm s/rad)")
    ax_gain.plot(table.speeds_mps, table.k_side_slip_nm_per_rad, "o", color="tab:blue", ms=4)
    ax_gain.plot(table.speeds_mps, table.k_yaw_rate_nm_s_per_rad, "o", color="tab:red", ms=4,
                 label="table rows (interpolated between)")
    ax_gain.set_ylabel("gain")
    ax_gain.set_title("YSC gain table M = K e (LQR on the single-track model, mu = 1)")
    for matrices, style, name in ((open_loops, "--", "open loop"), (closed, "-", "closed loop")):
        poles = [matrix_poles(m) for m in matrices]
        ax_pole.plot(speeds, [z[0].real for z in poles], ls=style, color="tab:green", lw=2,
                     label=f"{name}, slower pole")
        ax_pole.plot(speeds, [z[1].real for z in poles], ls=style, color="tab:purple", lw=1.2,
                     label=f"{name}, faster pole")
        ax_zeta.plot(speeds, [damping_ratio(m) for m in matrices], ls=style, color="black",
                     lw=1.5, label=name)
    ax_pole.set_ylabel("real part of the poles (1/s)")
    ax_zeta.axhline(1.0, color="grey", lw=0.8, ls=":")
    ax_zeta.set_ylabel("damping ratio zeta")
    ax_zeta.set_xlabel("speed (m/s)")
    for ax in (ax_gain, ax_pole, ax_zeta):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(out, dpi=110)


def run(args: argparse.Namespace) -> int:
    """Design, print and write the table (and the plot); 0 on success."""
    path: Path = args.config
    plot: Path | None = args.plot
    command = "ysc-gains --plot" if plot is not None else "ysc-gains"
    needed = DESIGN_MODULES + (PLOT_MODULES if plot is not None else ())
    headline = "scipy and matplotlib" if plot is not None else "scipy"
    if (missing := _require(command, needed, headline)) is not None:
        return missing
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    out: Path = args.out if args.out is not None else (
        gain_table_path(cfg, path) if cfg.ysc.gain_table_file else DEFAULT_OUT)

    from gateway.core.ysc.lqr_design import (  # noqa: PLC0415  (scipy: after the check)
        DesignError,
        design_gain_table,
    )

    try:
        table = design_gain_table(cfg.ysc)
    except DesignError as exc:
        print(f"{path}: [ysc.vehicle]/[ysc.design]: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    p = SingleTrackParams.from_ysc(cfg.ysc.vehicle)
    print(format_table(table, p))
    try:
        out.write_text(table.to_json(), encoding="utf-8")
    except OSError as exc:
        print(f"cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_WRITE_ERROR
    print(f"wrote {out}")
    if plot is not None:
        try:
            draw(table, p, plot)
        except OSError as exc:
            print(f"cannot write {plot}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_WRITE_ERROR
        print(f"wrote {plot}")
    return 0
