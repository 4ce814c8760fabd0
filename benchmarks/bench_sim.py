"""Closed-loop simulation speed: ``sim_realtime_factor``.

The offline closed loop (:func:`gateway.sim.run.offline.run_offline`) runs ``swd`` at 1 kHz
physics: vehicle model, simulated ESP/ASR ECU, VCU and inverter, the driver, the codec
with E2E on every frame that crosses the in-memory bus, and the gateway core exactly
as the service drives it. The figure is simulated seconds per wall second, best of
several runs. The baseline is the physics alone, measured in the same run: the
double-track model stepped at 1 kHz with the same sine-with-dwell steering, new inputs
every step and a snapshot every 10 ms, as :mod:`benchmarks.bench_model` measures it.

A is fixed at a value the SIS finds for the shipped vehicle (the benchmark measures
speed, not A), and the amplitude is 5 A.
"""

from __future__ import annotations

import math
import time

from benchmarks.result import BenchResult
from gateway.sim.models import VehicleInputs, VehicleModel
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.swd import SWD, completion_of_steer_s, steer_profile_deg

TARGET_RTF = 20.0  # issue 5: the closed loop at >= 20x real time
A_DEG = 26.7  # what `asr-gateway sim sis` finds for the shipped parameters
AMPLITUDE = 5.0
DT_S = 0.001
SNAPSHOT_STEPS = 10
# A run takes about 0.3 s; on the shared VM single runs of the same code spread from 15x
# to 22x with the host's load. The best of several is the machine's speed, not its noise
# (the minimum wall time, as timeit takes it).
REPEATS = 5


def _closed_loop_rtf() -> float:
    result = run_offline(SWD, ScenarioOptions(swa_a_deg=A_DEG, amplitude=AMPLITUDE))
    if not result.trace.arrays()["t_s"].size:
        msg = "the swd run produced no trace"
        raise RuntimeError(msg)
    return result.realtime_factor


def _physics_rtf(sim_s: float) -> float:
    params = default_vehicle_params()
    model = VehicleModel(params, 80.0 / 3.6)
    amplitude = AMPLITUDE * A_DEG
    steps = round(sim_s / DT_S)
    start = time.perf_counter()
    for i in range(steps):
        swa = steer_profile_deg(i * DT_S, amplitude)
        model.step(VehicleInputs(steer_wheel_deg=swa), DT_S)
        if i % SNAPSHOT_STEPS == SNAPSHOT_STEPS - 1:
            model.snapshot()
    wall = time.perf_counter() - start
    if not math.isfinite(model.vx):
        msg = "physics-only run went wrong"
        raise RuntimeError(msg)
    return sim_s / wall


def run(quick: bool) -> list[BenchResult]:
    """Measure the closed-loop real-time factor of swd and the physics-only baseline."""
    repeats = 1 if quick else REPEATS
    closed = max(_closed_loop_rtf() for _ in range(repeats))
    sim_s = completion_of_steer_s() + 4.0
    physics = max(_physics_rtf(sim_s) for _ in range(repeats))
    return [
        BenchResult("sim_realtime_factor", closed, "x", TARGET_RTF, "higher",
                    baseline=physics,
                    baseline_name="double-track physics alone, same steering, same run"),
    ]
