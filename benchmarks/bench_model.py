"""Vehicle model speed: ``model_realtime_factor`` and ``model_step_us``.

A 10 s sine steer at 80 km/h (0.5 Hz, 60 deg at the steering wheel, a little drive torque)
with the double-track model at 1 kHz, as the closed loop runs it: new inputs and one
snapshot every 10 ms (the ECU and trace rate), a step every 1 ms. The real-time factor
is simulated seconds per wall second, best of several runs; the baseline is the linear
single-track model stepped the same way in the same run. The target of 100 leaves room
for the gateway core, the simulated ECUs and the codec in the >= 20x closed loop.
"""

from __future__ import annotations

import math
import time

from benchmarks.result import BenchResult
from gateway.sim.models import VehicleInputs, VehicleModel
from gateway.sim.models.single_track import SingleTrackState, single_track_params, single_track_step
from gateway.sim.models.steering import road_wheel_angle_rad
from gateway.sim.params import default_vehicle_params

DT_S = 0.001  # 1 kHz physics
INPUT_PERIOD_STEPS = 10  # inputs change and a snapshot is taken every 10 ms
SPEED_MPS = 80.0 / 3.6
TARGET_RTF = 100.0  # the closed loop (>= 20x) needs the physics well under its budget


def _steer_deg(t_s: float) -> float:
    return 60.0 * math.sin(2.0 * math.pi * 0.5 * t_s)


def _double_track_rtf(sim_s: float) -> float:
    params = default_vehicle_params()
    model = VehicleModel(params, SPEED_MPS)
    steps = round(sim_s / DT_S)
    start = time.perf_counter()
    inputs = VehicleInputs()
    for i in range(steps):
        if i % INPUT_PERIOD_STEPS == 0:
            inputs = VehicleInputs(steer_wheel_deg=_steer_deg(i * DT_S), motor_torque_cmd_nm=30.0)
        model.step(inputs, DT_S)
        if i % INPUT_PERIOD_STEPS == INPUT_PERIOD_STEPS - 1:
            model.snapshot()
    wall = time.perf_counter() - start
    if not math.isfinite(model.vx) or model.vx < 0.5 * SPEED_MPS:
        msg = f"double-track run went wrong: vx = {model.vx}"
        raise RuntimeError(msg)
    return sim_s / wall


def _single_track_rtf(sim_s: float) -> float:
    params = default_vehicle_params()
    st_params = single_track_params(params)
    state = SingleTrackState(0.0, 0.0)
    steps = round(sim_s / DT_S)
    start = time.perf_counter()
    delta = 0.0
    for i in range(steps):
        if i % INPUT_PERIOD_STEPS == 0:
            delta = road_wheel_angle_rad(_steer_deg(i * DT_S), params.steering)
        state = single_track_step(st_params, state, delta, SPEED_MPS, DT_S)
    wall = time.perf_counter() - start
    if not math.isfinite(state.yaw_rate_radps):
        msg = "single-track run went wrong"
        raise RuntimeError(msg)
    return sim_s / wall


def run(quick: bool) -> list[BenchResult]:
    """Measure the model's real-time factor at 1 kHz (best of several 10 s runs)."""
    sim_s, repeats = (2.0, 1) if quick else (10.0, 5)
    double = max(_double_track_rtf(sim_s) for _ in range(repeats))
    single = max(_single_track_rtf(sim_s) for _ in range(repeats))
    step_us = 1e6 / (double / DT_S)
    single_step_us = 1e6 / (single / DT_S)
    return [
        BenchResult("model_realtime_factor", double, "x", TARGET_RTF, "higher",
                    baseline=single, baseline_name="single-track model (1), same run"),
        BenchResult("model_step_us", step_us, "us", 1e6 * DT_S / TARGET_RTF, "lower",
                    baseline=single_step_us, baseline_name="single-track model (1), same run"),
    ]
