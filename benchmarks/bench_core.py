"""Core figures: one full core cycle for one ESP frame, and all of the core's work per 10 ms.

``core_cycle_us`` times ``GatewayCore.on_frame(asr, now)``.

That call runs receive supervision, the fault reactions, the adaptation step, the
torque monitor, the intervention state machine and builds the feedback frames. The
core is kept in steady driving: between two timed ASR frames the VCU and inverter
frames of the same 10 ms cycle are delivered untimed, and the ASR requests cycle
through 16 different reductions so no output can be reused from the cycle before.

Each call is timed on its own (``time.perf_counter_ns``, garbage collector paused as
``timeit`` does); the figure is the median, less the median cost of the timer call
itself. The baseline, ``Codec().decode`` of the same ASR frames, is timed the same
way in the same loop, so both see the same machine state.

``core_frames_cycle_us`` times everything the core does in one 10 ms cycle of the
service or the closed-loop simulation: ``on_frame`` for ASR, VCU_Demand, INV_Status
and INV_Electrical, then ``tick`` (the frames are built before the timer starts). It is
reported against five times the per-call target: each of the five calls within it.
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable

import can

from benchmarks.result import BenchResult
from gateway.config import GatewayConfig
from gateway.core import GatewayCore
from gateway.wire.codec import Codec
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

# The 10 ms control cycle also carries decoding ~11 frames, sending 4, logging and
# MQTT on a 2-core gateway; a quarter of a percent of the cycle for the core keeps
# the event path (ESP frame in -> inverter command out) far inside one cycle.
CORE_CYCLE_TARGET_US = 25.0
# Four on_frame calls and one tick per cycle, each held to the per-call target.
CALLS_PER_CYCLE = 5
FRAMES_CYCLE_TARGET_US = CALLS_PER_CYCLE * CORE_CYCLE_TARGET_US
CYCLE_S = 0.010
NS_PER_US = 1000.0
VARIANTS = 16  # different ASR requests, one per alive counter value
WARMUP_CYCLES = 200  # start-up ramp and supervision recovery before timing
FULL_CYCLES = 20_000
QUICK_CYCLES = 2_000


def _asr_messages(codec: Codec) -> list[can.Message]:
    """Encoded ASR frames with 16 different reductions (fast 20..50 %, slow 30..60 %)."""
    return [codec.encode(AsrRequest(
        asr_request=True, msr_request=False, esp_intervention_active=True,
        torque_reduction_fast_pct=20.0 + 2 * 0.390625 * i,
        torque_reduct_slow_pct=30.0 + 2 * 0.390625 * i,
        msr_torque_pct=0.0), counter=i) for i in range(VARIANTS)]


def _other_frames(cycle: int, actual_nm: float) -> list[DecodeResult]:
    """The VCU and inverter frames of one cycle (speed drifting, like real driving)."""
    speed = 2000.0 + 5.0 * (cycle % 200)
    return [
        Decoded("VCU_Demand", 0xC0, VcuDemand(
            DriveDirection.FORWARD, brake_pedal_pressed=False,
            driver_torque_demand_nm=180.0, accelerator_pedal_pct=60.0), cycle % 16, 0.0),
        Decoded("INV_Status", 0x110, InverterStatus(
            InverterState.RUNNING, speed, actual_nm, actual_nm / 0.65, 0), cycle % 16, 0.0),
        Decoded("INV_Electrical", 0x111, InverterElectrical(
            dc_voltage_v=380.0, dc_current_a=60.0, motor_temperature_c=70.0,
            inverter_temperature_c=55.0, torque_available_pct=100.0), cycle % 16, 0.0),
    ]


def _timer_overhead_ns(samples: int) -> float:
    """Median cost (ns) of the two perf_counter_ns calls around nothing."""
    clock = time.perf_counter_ns
    costs = []
    for _ in range(samples):
        start = clock()
        costs.append(clock() - start)
    return statistics.median(costs)


def _steady_core(decoded: list[DecodeResult]) -> tuple[GatewayCore, float]:
    """A core after the start-up ramp, in steady driving; (core, last torque command Nm)."""
    db = load_database()
    times = {m.name: m.cycle_time / 1000.0 for m in db.messages if m.cycle_time}
    core = GatewayCore(GatewayConfig(), times)
    actual = 0.0
    for cycle in range(WARMUP_CYCLES):
        now = cycle * CYCLE_S
        for frame in _other_frames(cycle, actual):
            core.on_frame(frame, now)
        core.on_frame(decoded[cycle % VARIANTS], now)
        actual = core.tick(now).inverter_command.torque_command_nm
    return core, actual


def measure(cycles: int) -> tuple[float, float]:
    """(core cycle us, codec decode us): medians over ``cycles`` timed calls of each."""
    codec = Codec()
    messages = _asr_messages(codec)
    decoded = [codec.decode(m) for m in messages]
    core, actual = _steady_core(decoded)
    clock = time.perf_counter_ns
    decode: Callable[[can.Message], DecodeResult] = codec.decode
    core_ns: list[int] = []
    codec_ns: list[int] = []
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for cycle in range(WARMUP_CYCLES, WARMUP_CYCLES + cycles):
            now = cycle * CYCLE_S
            for frame in _other_frames(cycle, actual):
                core.on_frame(frame, now)
            k = cycle % VARIANTS
            start = clock()
            decode(messages[k])
            codec_ns.append(clock() - start)
            result = decoded[k]
            start = clock()
            out = core.on_frame(result, now + 0.002)
            core_ns.append(clock() - start)
            assert out is not None
            actual = core.tick(now + CYCLE_S / 2).inverter_command.torque_command_nm
    finally:
        if gc_was_enabled:
            gc.enable()
    overhead = _timer_overhead_ns(cycles)
    return ((statistics.median(core_ns) - overhead) / NS_PER_US,
            (statistics.median(codec_ns) - overhead) / NS_PER_US)


def measure_frames_cycle(cycles: int) -> float:
    """Median us of one 10 ms cycle: on_frame for the four received frames, then tick."""
    codec = Codec()
    decoded = [codec.decode(m) for m in _asr_messages(codec)]
    core, actual = _steady_core(decoded)
    clock = time.perf_counter_ns
    cycle_ns: list[int] = []
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        for cycle in range(WARMUP_CYCLES, WARMUP_CYCLES + cycles):
            now = cycle * CYCLE_S
            asr = decoded[cycle % VARIANTS]
            vcu, status, electrical = _other_frames(cycle, actual)
            start = clock()
            core.on_frame(asr, now + 0.001)
            core.on_frame(vcu, now + 0.002)
            core.on_frame(status, now + 0.003)
            core.on_frame(electrical, now + 0.003)
            out = core.tick(now + CYCLE_S / 2)
            cycle_ns.append(clock() - start)
            actual = out.inverter_command.torque_command_nm
    finally:
        if gc_was_enabled:
            gc.enable()
    return (statistics.median(cycle_ns) - _timer_overhead_ns(cycles)) / NS_PER_US


def run(quick: bool) -> list[BenchResult]:
    """``core_cycle_us`` (baseline: codec decode of the same frame), ``core_frames_cycle_us``."""
    cycles = QUICK_CYCLES if quick else FULL_CYCLES
    core_us, codec_us = measure(cycles)
    frames_us = measure_frames_cycle(cycles)
    return [
        BenchResult(name="core_cycle_us", value=core_us, unit="us", target=CORE_CYCLE_TARGET_US,
                    better="lower", baseline=codec_us,
                    baseline_name="Codec().decode of the same ASR frame"),
        BenchResult(name="core_frames_cycle_us", value=frames_us, unit="us",
                    target=FRAMES_CYCLE_TARGET_US, better="lower"),
    ]
