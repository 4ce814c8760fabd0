"""``asr-gateway map --config FILE [--out map.png]``: the speed-torque map as a table and a plot.

The table comes from the scalar per-cycle curves and works on the base install; the
plot needs numpy and matplotlib (the ``sim`` extra), imported only for ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gateway.commands.extras import require_sim_extra
from gateway.config import ConfigError, SpeedTorqueMapConfig, load_config
from gateway.core.map_regions import base_speed_rpm, regen_limit_at, region_at
from gateway.core.speed_torque_map import RPM_TO_RAD_PER_S, W_PER_KW, SpeedTorqueMap

EXIT_CONFIG_ERROR = 2
EXIT_WRITE_ERROR = 1
# Speeds sampled for the plot and for finding where the battery starts to limit regen.
PLOT_SAMPLES = 2001
# Regen below the table by more than this (Nm) is limited, not a rounding difference.
LIMITED_TOLERANCE_NM = 1e-9
# The plot reaches a little past the top speed so the drop to 0 Nm is visible.
PLOT_MARGIN = 1.05


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``map`` subcommand."""
    p = sub.add_parser(
        "map",
        help="print (and draw) the motor's speed-torque envelopes",
        description=(
            "Print the motoring and regenerative torque envelopes of the configured "
            "speed-torque map as a table: speed, largest motoring torque, largest regen "
            "torque after the battery's charge-power limit and the low-speed fade, power, "
            "region and what limits regen. With --out, also draw them (both directions of "
            "rotation) to a PNG file."),
    )
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="the gateway TOML configuration file")
    p.add_argument("--out", type=Path, metavar="PNG",
                   help="write the plot to this PNG file (needs the sim extra)")
    p.set_defaults(func=run)


def battery_knee_rpm(cfg: SpeedTorqueMapConfig) -> float | None:
    """Lowest speed (rpm) where the battery's charge power limits regen, None if nowhere.

    Sampled on the plot's grid: the table rounds the knee to 10 rpm anyway.
    """
    curves = SpeedTorqueMap(cfg)
    for i in range(PLOT_SAMPLES):
        speed = cfg.max_speed_rpm * i / (PLOT_SAMPLES - 1)
        if speed >= cfg.regen_fade_start_rpm and (
                curves.regen_limit_nm(speed)
                < curves.regen_curve_nm(speed) - LIMITED_TOLERANCE_NM):
            return speed
    return None


def table_speeds(cfg: SpeedTorqueMapConfig) -> list[float]:
    """Table rows, the fade corners and the battery knee, sorted (rpm)."""
    speeds = {p.speed_rpm for p in cfg.points}
    speeds |= {cfg.regen_fade_end_rpm, cfg.regen_fade_start_rpm}
    knee = battery_knee_rpm(cfg)
    if knee is not None:
        speeds.add(round(knee, -1))
    return sorted(s for s in speeds if 0.0 <= s <= cfg.max_speed_rpm)


def format_table(cfg: SpeedTorqueMapConfig) -> str:
    """Render the envelope table as text: one line per speed."""
    header = ("speed rpm", "motoring Nm", "regen Nm", "motoring kW", "regen kW", "region",
              "regen limited by")
    rows = [header]
    curves = SpeedTorqueMap(cfg)
    for speed in table_speeds(cfg):
        motoring, regen = curves.motoring_curve_nm(speed), curves.regen_limit_nm(speed)
        omega = speed * RPM_TO_RAD_PER_S
        rows.append((
            f"{speed:.0f}", f"{motoring:.1f}", f"{regen:.1f}",
            f"{motoring * omega / W_PER_KW:.1f}", f"{regen * omega / W_PER_KW:.1f}",
            str(region_at(cfg, speed)), str(regen_limit_at(cfg, speed))))
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    lines.append(
        f"base speed {base_speed_rpm(cfg):.0f} rpm, top speed {cfg.max_speed_rpm:.0f} rpm, "
        f"battery charge limit {cfg.battery_charge_power_max_kw:g} kW, regen fades "
        f"{cfg.regen_fade_start_rpm:g} -> {cfg.regen_fade_end_rpm:g} rpm; "
        "negative speeds (reverse) mirror these.")
    return "\n".join(lines)


def draw(cfg: SpeedTorqueMapConfig, out: Path) -> None:
    """Draw both envelopes over both directions of rotation, regions shaded, to a PNG.

    Needs the ``sim`` extra (numpy, matplotlib); :func:`run` checks for it first.
    """
    # Imported here: only --out needs them, and they are not in the base install.
    import numpy as np  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    from gateway.core.map_arrays import envelope_arrays  # noqa: PLC0415

    top = cfg.max_speed_rpm * PLOT_MARGIN
    speeds = np.linspace(-top, top, PLOT_SAMPLES)
    env = envelope_arrays(cfg, speeds)
    base = base_speed_rpm(cfg)
    fig = Figure(figsize=(11, 8.5), layout="constrained")
    ax, axp = fig.subplots(2, 1, height_ratios=(3, 2))
    for sign in (-1.0, 1.0):
        lo, hi = sorted((sign * cfg.regen_fade_start_rpm, 0.0))
        ax.axvspan(*sorted((0.0, sign * base)), color="tab:green", alpha=0.08)
        ax.axvspan(*sorted((sign * base, sign * cfg.max_speed_rpm)), color="tab:orange",
                   alpha=0.08)
        ax.axvspan(lo, hi, color="tab:purple", alpha=0.15)
    ax.plot(speeds, env.motoring_nm, color="tab:blue", lw=2, label="motoring envelope")
    ax.plot(speeds, env.regen_nm, color="tab:red", lw=2,
            label="regen envelope (battery limit and fade applied)")
    ax.plot(speeds, env.regen_map_nm, color="tab:red", lw=1, ls="--",
            label="regen table (before battery limit and fade)")
    ax.axhline(0.0, color="black", lw=0.6)
    ax.axvline(0.0, color="black", lw=0.6)
    peak = max(p.motoring_torque_nm for p in cfg.points)
    for sign in (-1.0, 1.0):
        ax.text(sign * base / 2, peak * 1.06, "constant torque", ha="center", fontsize=9,
                color="tab:green")
        ax.text(sign * (base + cfg.max_speed_rpm) / 2, peak * 1.06, "constant power",
                ha="center", fontsize=9, color="tab:orange")
    ax.text(0.0, -peak * 1.12, f"regen fade below {cfg.regen_fade_start_rpm:g} rpm",
            ha="center", fontsize=9, color="tab:purple")
    ax.text(top * 0.98, peak * 0.55, "forward rotation,\nforward selected", ha="right",
            fontsize=8)
    ax.text(-top * 0.98, -peak * 0.55, "reverse rotation,\nreverse selected", ha="left",
            fontsize=8)
    ax.set_ylim(-peak * 1.2, peak * 1.45)
    ax.set_xlim(-top, top)
    ax.set_xlabel("motor speed (rpm)")
    ax.set_ylabel("motor torque (Nm)")
    ax.set_title("Speed-torque map: motoring and regenerative envelopes, both directions")
    ax.legend(loc="upper center", ncol=3, fontsize=8)
    ax.grid(alpha=0.3)

    pos = speeds >= 0.0
    axp.plot(speeds[pos], env.motoring_power_kw[pos], color="tab:blue", lw=2,
             label="motoring power")
    axp.plot(speeds[pos], env.regen_power_kw[pos], color="tab:red", lw=2,
             label="regen power")
    axp.axhline(cfg.battery_charge_power_max_kw, color="tab:red", ls=":", lw=1.2,
                label=f"battery charge limit {cfg.battery_charge_power_max_kw:g} kW")
    knee = battery_knee_rpm(cfg)
    if knee is not None:
        axp.axvline(knee, color="tab:red", ls=":", lw=0.8)
        axp.annotate(f"battery limits regen above {knee:.0f} rpm",
                     xy=(knee, cfg.battery_charge_power_max_kw),
                     xytext=(knee + 0.05 * top, cfg.battery_charge_power_max_kw * 0.45),
                     arrowprops={"arrowstyle": "->", "color": "tab:red"}, fontsize=9)
    axp.axvspan(0.0, base, color="tab:green", alpha=0.08)
    axp.axvspan(base, cfg.max_speed_rpm, color="tab:orange", alpha=0.08)
    axp.set_xlim(0.0, top)
    axp.set_xlabel("motor speed (rpm)")
    axp.set_ylabel("power (kW)")
    axp.legend(loc="lower right", fontsize=8)
    axp.grid(alpha=0.3)
    fig.savefig(out, dpi=110)


def run(args: argparse.Namespace) -> int:
    """Print the table, draw the plot when asked; 0 on success."""
    path: Path = args.config
    out: Path | None = args.out
    if out is not None and (missing := require_sim_extra("map --out")) is not None:
        return missing
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(format_table(cfg.speed_torque_map))
    if out is not None:
        try:
            draw(cfg.speed_torque_map, out)
        except OSError as exc:
            print(f"cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
            return EXIT_WRITE_ERROR
        print(f"wrote {out}")
    return 0
