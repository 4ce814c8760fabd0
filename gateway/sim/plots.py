"""PNG figures of a run, in the style of the paper's Fig. 9-11 and 14-15, plus launch and MSR plots.

matplotlib's object API on the Agg canvas: no pyplot state, no display, safe in
tests and threads. Every function takes trace columns (:mod:`gateway.sim.trace`) and
returns the paths it wrote.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gateway.sim.params import GRAVITY_MPS2, VehicleParams
from gateway.sim.scenarios import dlc as dlc_track
from gateway.sim.scenarios import msr as msr_scenario
from gateway.sim.scenarios import swd as swd_scenario
from gateway.sim.scenarios.base import Criterion, ScenarioSetup
from gateway.sim.scenarios.launch import SLIP_GRACE_S, SLIP_LIMIT
from gateway.sim.scenarios.sis import FIT_HIGH_G, FIT_LOW_G, SisDriver
from gateway.sim.trace import FloatArray

Trace = Mapping[str, FloatArray]
DPI = 110
KPH_PER_MPS = 3.6
WHEELS = (("fl", "FL (driven)"), ("fr", "FR (driven)"), ("rl", "RL"), ("rr", "RR"))


def _figure(rows: int, height_in: float, width_in: float = 10.0) -> tuple[Figure, list[Axes]]:
    fig = Figure(figsize=(width_in, height_in), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)
    return fig, [ax for (ax,) in axes]


def _title(setup: ScenarioSetup, criteria: Sequence[Criterion], what: str) -> str:
    judged = [c for c in criteria if c.passed is not None]
    verdict = "PASS" if all(c.passed for c in judged) else "FAIL"
    return f"{setup.name}: {what} - {verdict}"


def _shade(ax: Axes, t: FloatArray, flag: FloatArray, label: str, color: str) -> None:
    """Shade the spans where ``flag`` is set."""
    on = flag > 0.5
    if not np.any(on):
        return
    edges = np.diff(on.astype(int))
    starts = list(t[1:][edges == 1]) if not on[0] else [t[0], *t[1:][edges == 1]]
    ends = list(t[1:][edges == -1])
    if on[-1]:
        ends.append(t[-1])
    for i, (a, b) in enumerate(zip(starts, ends, strict=False)):
        ax.axvspan(a, b, color=color, alpha=0.12, lw=0, label=label if i == 0 else None)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path)
    return path


# Where the panel helpers put their legend (matplotlib's names).
LegendLoc = Literal["upper left", "upper right", "lower left", "lower right"]


def _wheel_speeds(ax: Axes, trace: Trace, request: str, request_label: str, *, color: str,
                  loc: LegendLoc) -> None:
    """Four wheel speeds (driven ones bold), vehicle speed, the request shaded (km/h)."""
    t = trace["t_s"]
    for key, label in WHEELS:
        ax.plot(t, trace[f"wheel_speed_{key}_kph"], label=label,
                lw=1.6 if key in ("fl", "fr") else 1.0)
    ax.plot(t, trace["vx_mps"] * KPH_PER_MPS, "k--", lw=1.0, label="vehicle vx")
    _shade(ax, t, trace[request], request_label, color)
    ax.set_ylabel("speed (km/h)")
    ax.legend(loc=loc, ncol=3, fontsize=8)


def _motor_torques(ax: Axes, trace: Trace, loc: LegendLoc) -> None:
    """Driver demand, gateway command and actual motor torque (Nm)."""
    t = trace["t_s"]
    ax.plot(t, trace["driver_demand_nm"], label="driver demand (VCU)")
    ax.plot(t, trace["torque_command_nm"], label="gateway command")
    ax.plot(t, trace["motor_torque_nm"], "--", label="motor actual")
    ax.set_ylabel("motor torque (Nm)")
    ax.legend(loc=loc, fontsize=8)


def plot_launch(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
                out_dir: Path, stem: str = "launch") -> list[Path]:
    """Wheel speeds, slip, torques, ASR requests and brake torques of a launch."""
    t = trace["t_s"]
    fig, (a_speed, a_slip, a_torque, a_asr, a_brake) = _figure(5, 13.0)
    fig.suptitle(_title(setup, criteria, "full-pedal launch, mu "
                        f"{setup.mu.fl:g} left / {setup.mu.fr:g} right"))
    _wheel_speeds(a_speed, trace, "asr_request", "ASR_Request", color="tab:red",
                  loc="upper left")

    a_slip.plot(t, trace["slip_fl"] * 100, label="slip FL")
    a_slip.plot(t, trace["slip_fr"] * 100, label="slip FR")
    a_slip.axhline(SLIP_LIMIT * 100, color="tab:red", ls="--", lw=1,
                   label=f"limit {SLIP_LIMIT * 100:g} % (from {SLIP_GRACE_S:g} s)")
    a_slip.axvline(SLIP_GRACE_S, color="grey", ls=":", lw=1)
    a_slip.set_ylim(-20, 105)
    a_slip.set_ylabel("slip ratio (9) (%)")
    a_slip.legend(loc="upper right", fontsize=8)

    _motor_torques(a_torque, trace, "upper right")

    a_asr.plot(t, trace["TorqueReductionFast_pct"], label="TorqueReductionFast")
    a_asr.plot(t, trace["TorqueReductSlow_pct"], label="TorqueReductSlow")
    _shade(a_asr, t, trace["esp_degraded"], "ESP degraded (no engine intervention)", "grey")
    a_asr.set_ylim(-5, 110)
    a_asr.set_ylabel("ASR torque target (% ref)")
    a_asr.legend(loc="lower right", fontsize=8)

    a_brake.plot(t, trace["brake_torque_fl_nm"], label="brake FL")
    a_brake.plot(t, trace["brake_torque_fr_nm"], label="brake FR")
    a_brake.set_ylabel("brake torque (Nm)")
    a_brake.set_xlabel("time (s)")
    a_brake.legend(loc="upper right", fontsize=8)
    return [_save(fig, out_dir / f"{stem}.png")]


def plot_msr(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
             out_dir: Path) -> list[Path]:
    """Wheel speeds, front slip, torques and the MSR request of a lift-off on low friction."""
    t = trace["t_s"]
    fig, (a_speed, a_slip, a_torque, a_msr) = _figure(4, 11.0)
    fig.suptitle(_title(setup, criteria, "lift-off with full regen, mu "
                        f"{setup.mu.fl:g} left / {setup.mu.fr:g} right"))
    _wheel_speeds(a_speed, trace, "msr_request", "MSR_Request", color="tab:blue",
                  loc="upper right")

    a_slip.plot(t, trace["slip_fl"] * 100, label="slip FL")
    a_slip.plot(t, trace["slip_fr"] * 100, label="slip FR")
    a_slip.axhline(msr_scenario.SLIP_LIMIT * 100, color="tab:red", ls="--", lw=1,
                   label=f"limit {msr_scenario.SLIP_LIMIT * 100:g} %")
    a_slip.set_ylabel("slip ratio (9) (%)")
    a_slip.legend(loc="lower right", fontsize=8)

    _motor_torques(a_torque, trace, "lower right")

    a_msr.plot(t, trace["msr_torque_pct"], label="MSR_Torque")
    _shade(a_msr, t, trace["msr_request"], "MSR_Request", "tab:blue")
    _shade(a_msr, t, trace["esp_degraded"], "ESP degraded (no engine intervention)", "grey")
    a_msr.set_ylabel("MSR floor (% ref)")
    a_msr.set_xlabel("time (s)")
    a_msr.legend(loc="lower right", fontsize=8)
    return [_save(fig, out_dir / "msr.png")]


def plot_launch_comparison(runs: Sequence[tuple[str, Trace]], out_dir: Path,
                           title: str) -> Path:
    """Vehicle speed, drive-wheel slip and motor torque of several launches over time."""
    fig, (a_v, a_slip, a_torque) = _figure(3, 9.0)
    fig.suptitle(title)
    for label, tr in runs:
        t = tr["t_s"]
        line = a_v.plot(t, tr["vx_mps"] * KPH_PER_MPS, label=f"{label}: vehicle vx")[0]
        a_v.plot(t, np.maximum(tr["wheel_speed_fl_kph"], tr["wheel_speed_fr_kph"]), ":",
                 color=line.get_color(), label=f"{label}: faster drive wheel")
        a_slip.plot(t, np.maximum(tr["slip_fl"], tr["slip_fr"]) * 100, color=line.get_color(),
                    label=label)
        a_torque.plot(t, tr["motor_torque_nm"], color=line.get_color(), label=label)
    a_slip.axhline(SLIP_LIMIT * 100, color="tab:red", ls="--", lw=1, label="limit")
    a_slip.set_ylim(-20, 105)
    a_v.set_ylabel("speed (km/h)")
    a_slip.set_ylabel("largest drive-wheel slip (%)")
    a_torque.set_ylabel("motor torque (Nm)")
    a_torque.set_xlabel("time (s)")
    for ax in (a_v, a_slip, a_torque):
        ax.legend(loc="best", fontsize=8)
    return _save(fig, out_dir / "launch_comparison.png")


def plot_sis(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
             out_dir: Path) -> list[Path]:
    """Lateral acceleration over steering angle with the fits, and the run over time."""
    fig = Figure(figsize=(10, 9), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    a_fit, a_time = fig.subplots(2, 1)
    fig.suptitle(_title(setup, criteria, "slowly increasing steer, A at 0.3 g"))
    t = trace["t_s"]
    swa = trace["steer_wheel_deg"]
    ay_g = trace["ay_mps2"] / GRAVITY_MPS2
    driver = setup.driver
    if isinstance(driver, SisDriver):
        for ramp in driver.ramps:
            end = ramp.end_s if ramp.end_s is not None else t[-1]
            sel = (t >= ramp.start_s) & (t <= end)
            side = "left" if ramp.sign > 0 else "right"
            a_fit.plot(np.abs(swa[sel]), np.abs(ay_g[sel]), label=f"ramp {side}")
    a_fit.axhspan(FIT_LOW_G, FIT_HIGH_G, color="tab:green", alpha=0.08, label="fit range")
    a_fit.axhline(0.3, color="grey", ls=":", lw=1)
    a = next((c.measured for c in criteria if c.name == "A (mean of both sides)"), None)
    if a is not None:
        a_fit.axvline(a, color="tab:red", ls="--", lw=1, label=f"A = {a:.1f} deg")
    a_fit.set_xlabel("|steering wheel angle| (deg)")
    a_fit.set_ylabel("|lateral acceleration| (g)")
    a_fit.legend(loc="lower right", fontsize=8)
    a_time.plot(t, swa, label="steering wheel angle (deg)")
    a_time.plot(t, ay_g * 100, label="lateral acceleration (0.01 g)")
    a_time.plot(t, trace["vx_mps"] * KPH_PER_MPS, label="speed (km/h)")
    a_time.set_xlabel("time (s)")
    a_time.legend(loc="lower left", fontsize=8)
    return [_save(fig, out_dir / "sis.png")]


def _swd_yaw_panel(ax: Axes, trace: Trace, instants: swd_scenario.SteerInstants | None) -> None:
    """Yaw rate, the first peak and the one-sided FMVSS 126 limits at COS + 1 s / + 1.75 s."""
    t = trace["t_s"]
    r_dps = np.degrees(trace["yaw_rate_radps"])
    ax.plot(t, r_dps, label="yaw rate (double track)")
    ax.plot(t, np.degrees(trace["r_nom_radps"]), ":", label="nominal (21)")
    ax.axhline(0.0, color="black", lw=0.5)
    if instants is None:
        return
    t_cos = instants.cos_s
    peak = swd_scenario.first_peak_after(t, trace["yaw_rate_radps"], instants.sign_change_s,
                                         t_cos + 1.75, sign=instants.sign)
    if peak is None:
        return
    peak_dps = math.degrees(peak)
    t_peak = float(t[np.argmin(np.abs(r_dps - peak_dps))])
    ax.plot([t_peak], [peak_dps], "o", color="tab:purple",
            label=f"first peak after the sign change {peak_dps:.1f} deg/s")
    side = 1.0 if peak_dps > 0.0 else -1.0  # the limits bound the yaw rate on this side only
    reach = 1.3 * max(abs(peak_dps), float(np.max(np.abs(r_dps))))
    for delay, share, color in ((1.0, swd_scenario.RATIO_1S_MAX, "tab:red"),
                                (1.75, swd_scenario.RATIO_175S_MAX, "tab:orange")):
        t_check = t_cos + delay
        limit = share * peak_dps
        ax.fill_between([t_check - 0.07, t_check + 0.07], limit, limit + side * reach,
                        color=color, alpha=0.18, lw=0,
                        label=f"not allowed at COS + {delay:g} s: beyond {share * 100:g} % "
                              "of the peak, its side")
        ax.plot([t_check - 0.07, t_check + 0.07], [limit, limit], color=color, lw=2.0)
        if t_check <= t[-1]:
            measured = float(np.interp(t_check, t, r_dps))
            ax.plot([t_check], [measured], "x", color=color, ms=8, mew=2)
            ax.annotate(f"{100.0 * measured / peak_dps:.1f} %", (t_check, measured),
                        textcoords="offset points", xytext=(8, -side * 12), fontsize=8,
                        color=color)


def plot_swd(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
             out_dir: Path) -> list[Path]:
    """Steering, yaw rate with the FMVSS 126 limits, evaluated displacement, side slip.

    Every instant is the evaluator's (interpolated BOS and COS), the displacement is the
    one judged (from the straight path at BOS, towards the first steer), and the
    measured ratios and displacement are written on the figure.
    """
    t = trace["t_s"]
    instants = swd_scenario.steer_instants(trace) if t.size else None
    direction = str(setup.settings.get("direction", "left"))
    fig, (a_swa, a_r, a_y, a_beta) = _figure(4, 12.0)
    fig.suptitle(_title(setup, criteria, f"sine with dwell, {direction} first, "
                        f"{setup.settings['amplitude_multiple']:g} A = "
                        f"{float(setup.settings['amplitude_deg']):.0f} deg"))
    a_swa.plot(t, trace["steer_wheel_deg"], label="steering wheel angle")
    a_swa.set_ylabel("steering wheel (deg)")
    _swd_yaw_panel(a_r, trace, instants)
    a_r.set_ylabel("yaw rate (deg/s)")
    a_r.legend(loc="best", fontsize=7)
    if instants is not None:
        for ax in (a_swa, a_r, a_y, a_beta):
            ax.axvline(instants.bos_s, color="grey", ls="--", lw=0.8)
            ax.axvline(instants.cos_s, color="grey", ls=":", lw=1)
        a_swa.text(instants.bos_s, 0.0, " BOS", fontsize=8, va="bottom")
        a_swa.text(instants.cos_s, 0.0, " COS", fontsize=8, va="bottom")
        lateral = swd_scenario.lateral_displacement_m(trace, instants)
        a_y.plot(t, lateral, label=f"lateral displacement from the path at BOS, "
                                   f"towards the first steer ({direction})")
        t_d = instants.bos_s + swd_scenario.DISPLACEMENT_AT_S
        a_y.axvline(t_d, color="tab:red", ls=":", lw=1,
                    label=f"BOS + {swd_scenario.DISPLACEMENT_AT_S:g} s")
        a_y.axhline(swd_scenario.DISPLACEMENT_MIN_M, color="tab:red", ls="--", lw=1,
                    label=f"at least {swd_scenario.DISPLACEMENT_MIN_M:g} m (judged from "
                          f"{swd_scenario.DISPLACEMENT_FROM_AMPLITUDE:g} A)")
        if t_d <= t[-1]:
            measured = float(np.interp(t_d, t, lateral))
            a_y.plot([t_d], [measured], "x", color="tab:red", ms=8, mew=2)
            a_y.annotate(f"{measured:.2f} m", (t_d, measured), textcoords="offset points",
                         xytext=(8, -12), fontsize=8, color="tab:red")
    a_y.set_ylabel("lateral displacement (m)")
    a_y.legend(loc="best", fontsize=7)
    a_beta.plot(t, np.degrees(trace["beta_rad"]), label="side slip")
    a_beta.set_ylabel("side slip (deg)")
    a_speed = a_beta.twinx()
    a_speed.plot(t, trace["vx_mps"] * KPH_PER_MPS, color="tab:green", lw=0.9, label="speed")
    a_speed.set_ylabel("speed (km/h)", color="tab:green")
    a_beta.set_xlabel("time (s)")
    a_beta.legend(loc="upper left", fontsize=7)
    a_speed.legend(loc="upper right", fontsize=7)
    summary = [f"{c.name}: {_measured_text(c)} ({_verdict(c)})" for c in criteria
               if c.unit in ("%", "m") or c.name.startswith("wheel lift")]
    if summary:
        a_swa.text(0.99, 0.97, "\n".join(summary), transform=a_swa.transAxes, ha="right",
                   va="top", fontsize=8, family="monospace",
                   bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85})
    return [_save(fig, out_dir / "swd.png")]


def _measured_text(c: Criterion) -> str:
    if c.measured is None or not math.isfinite(c.measured):
        return "not measurable"
    return f"{c.measured:.1f} %" if c.unit == "%" else f"{c.measured:.2f} {c.unit}"


def _verdict(c: Criterion) -> str:
    if c.passed is None:
        return "reported"
    return "pass" if c.passed else "FAIL"


def plot_models(trace: Trace, setup: ScenarioSetup, out_dir: Path) -> Path:
    """Fig. 9-11 style: steering and speed, yaw rate and lateral acceleration of the models."""
    t = trace["t_s"]
    fig, (a_in, a_r, a_ay) = _figure(3, 9.5)
    fig.suptitle(f"{setup.name}: double-track vs linear single-track model (paper Fig. 9-11)")
    a_in.plot(t, trace["steer_wheel_deg"], label="steering wheel angle")
    a_in.set_ylabel("steering wheel (deg)")
    a_in.legend(loc="upper left", fontsize=8)
    a_v = a_in.twinx()  # speed on its own axis: one unit per axis
    a_v.plot(t, trace["vx_mps"] * KPH_PER_MPS, color="tab:green", lw=0.9, label="speed")
    a_v.set_ylabel("speed (km/h)", color="tab:green")
    a_v.legend(loc="upper right", fontsize=8)
    a_r.plot(t, np.degrees(trace["yaw_rate_radps"]), label="double track")
    a_r.plot(t, np.degrees(trace["yaw_rate_single_track_radps"]), "--", label="single track (1)")
    a_r.set_ylabel("yaw rate (deg/s)")
    a_r.legend(loc="upper right", fontsize=8)
    a_ay.plot(t, trace["ay_mps2"], label="double track")
    a_ay.plot(t, trace["ay_single_track_mps2"], "--", label="single track (1)")
    a_ay.set_ylabel("lateral acceleration (m/s^2)")
    a_ay.set_xlabel("time (s)")
    a_ay.legend(loc="upper right", fontsize=8)
    return _save(fig, out_dir / "models.png")


def plot_dlc(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
             params: VehicleParams, out_dir: Path) -> list[Path]:
    """Plot the path through the cones, and the paper's Fig. 14 and 15 for the lane change."""
    t = trace["t_s"]
    x = trace["x_m"]
    fig = Figure(figsize=(12, 4.5), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    ax.set_title(_title(setup, criteria, "ISO 3888-1 double lane change, path and cones"))
    for section in dlc_track.track():
        for y in (section.y_right_m, section.y_left_m):
            ax.plot([section.x_start_m, section.x_end_m], [y, y], "o-", color="tab:orange",
                    ms=3, lw=0.8)
    on = (x >= -10.0) & (x <= 140.0)
    ax.plot(x[on], trace["y_m"][on], "k", lw=1.2, label="centre of gravity")
    corners = dlc_track.body_corners(x, trace["y_m"], trace["psi_rad"], params)
    for (cx, cy), name in zip(corners, ("front left", "front right", "rear left",
                                        "rear right"), strict=True):
        ax.plot(cx[on], cy[on], lw=0.6, alpha=0.7, label=f"body {name}")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_xlim(-10, 140)
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    paths = [_save(fig, out_dir / "dlc_path.png")]

    fig14, (a_swa, a_v) = _figure(2, 7.0)
    fig14.suptitle(f"{setup.name}: steering angle and vehicle speed (paper Fig. 14)")
    a_swa.plot(t, trace["steer_wheel_deg"])
    a_swa.set_ylabel("steering wheel angle (deg)")
    a_v.plot(t, trace["vx_mps"] * KPH_PER_MPS)
    a_v.set_ylabel("vehicle speed (km/h)")
    a_v.set_xlabel("time (s)")
    paths.append(_save(fig14, out_dir / "dlc_fig14.png"))

    fig15, (a_beta, a_r) = _figure(2, 7.0)
    fig15.suptitle(f"{setup.name}: side slip and yaw rate against their nominal values "
                   "(paper Fig. 15)")
    a_beta.plot(t, np.degrees(trace["beta_rad"]), label="side slip")
    a_beta.plot(t, np.degrees(trace["beta_nom_rad"]), "--", label="nominal (23)")
    a_beta.set_ylabel("side slip (deg)")
    a_beta.legend(loc="upper right", fontsize=8)
    mu = setup.mu.fl
    v = np.maximum(trace["vx_mps"], 1.0)
    limit = dlc_track.YAW_LIMIT_FACTOR * mu * GRAVITY_MPS2 / v
    a_r.plot(t, np.degrees(trace["yaw_rate_radps"]), label="yaw rate")
    a_r.plot(t, np.degrees(np.clip(trace["r_nom_radps"], -limit, limit)), "--",
             label="nominal (21), limited by (22)")
    a_r.set_ylabel("yaw rate (deg/s)")
    a_r.set_xlabel("time (s)")
    a_r.legend(loc="upper right", fontsize=8)
    paths.append(_save(fig15, out_dir / "dlc_fig15.png"))
    return paths


def plot_run(trace: Trace, setup: ScenarioSetup, criteria: Sequence[Criterion],
             params: VehicleParams, out_dir: Path) -> list[Path]:
    """Every figure of a run of ``setup.name``; returns the files written."""
    name = setup.name
    if name.startswith("launch"):
        return plot_launch(trace, setup, criteria, out_dir)
    if name == "msr-low-mu":
        return plot_msr(trace, setup, criteria, out_dir)
    if name == "sis":
        return [*plot_sis(trace, setup, criteria, out_dir), plot_models(trace, setup, out_dir)]
    if name == "swd":
        return [*plot_swd(trace, setup, criteria, out_dir), plot_models(trace, setup, out_dir)]
    if name == "dlc":
        return [*plot_dlc(trace, setup, criteria, params, out_dir),
                plot_models(trace, setup, out_dir)]
    msg = f"no plots for scenario {name!r}"
    raise ValueError(msg)
