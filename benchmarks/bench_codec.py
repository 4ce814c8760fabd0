"""Codec figures: receive path (decode + E2E CRC + counter check) and send path of one frame.

Each figure is the median over batches of the mean time per call within a batch
(``time.perf_counter_ns``, garbage collector paused as ``timeit`` does). The baseline,
cantools' bare call on the same bytes, is measured in batches interleaved with ours,
so both see the same machine state.
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable
from typing import Any

import can

from benchmarks.result import BenchResult
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import AsrRequest, InverterCommand, InverterMode

# At 500 kbit/s a full 8-byte frame occupies the bus for about 250 us, so the bus can
# carry at most ~4000 frames/s. At 60 us per frame, decoding a fully loaded bus costs
# 24 % of one core, and our schedule (11 frames per 10 ms) costs 6.6 %. That leaves the
# 10 ms control cycle for the adaptation step and the monitor on a 2-core gateway.
DECODE_TARGET_US = 60.0
# The gateway sends 3-4 frames per 10 ms cycle; the same per-frame budget applies.
ENCODE_TARGET_US = 60.0
COUNTER_CYCLE = 16  # batches are whole counter cycles, so every step is +1
NS_PER_US = 1000.0

ASR_FRAME = AsrRequest(
    asr_request=True,
    msr_request=False,
    esp_intervention_active=True,
    torque_reduction_fast_pct=42.96875,
    torque_reduct_slow_pct=60.15625,
    msr_torque_pct=0.0,
)
INVERTER_COMMAND = InverterCommand(
    mode=InverterMode.TORQUE,
    enable=True,
    torque_command_nm=123.25,
    iq_command_a=190.0,
    id_command_a=-120.0,
    motoring_torque_limit_nm=260.0,
    regen_torque_limit_nm=180.0,
)


def _batch_us(call: Callable[[int], object], calls: int) -> float:
    start = time.perf_counter_ns()
    for i in range(calls):
        call(i)
    return (time.perf_counter_ns() - start) / calls / NS_PER_US


def _interleaved_medians(ours: Callable[[int], object], theirs: Callable[[int], object],
                         batches: int, calls: int) -> tuple[float, float]:
    """Median per-call time in us of ``ours`` and ``theirs``, batches alternating."""
    ours_us: list[float] = []
    theirs_us: list[float] = []
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(batches):
            ours_us.append(_batch_us(ours, calls))
            theirs_us.append(_batch_us(theirs, calls))
    finally:
        if was_enabled:
            gc.enable()
    return statistics.median(ours_us), statistics.median(theirs_us)


def _decode_figure(codec: Codec, db: Any, batches: int, calls: int) -> BenchResult:
    transmitter = Transmitter(codec)
    frames = [transmitter.encode(ASR_FRAME) for _ in range(COUNTER_CYCLE)]
    payloads = [bytes(m.data) for m in frames]
    frame_id = codec.frame_id(AsrRequest)
    receiver = Receiver(codec)
    # The figure is only meaningful for the accepting path: check it once up front.
    for i in range(2 * COUNTER_CYCLE):
        result = receiver.receive(frames[i % COUNTER_CYCLE])
        if not isinstance(result, Decoded) or result.frame != ASR_FRAME:
            msg = f"benchmark frame is rejected: {result!r}"
            raise RuntimeError(msg)

    def ours(i: int) -> object:
        return receiver.receive(frames[i % COUNTER_CYCLE])

    def theirs(i: int) -> object:
        return db.decode_message(frame_id, payloads[i % COUNTER_CYCLE])

    ours_us, theirs_us = _interleaved_medians(ours, theirs, batches, calls)
    last = receiver.receive(frames[0])  # the timed loop ended on counter 15
    if not isinstance(last, Decoded):
        msg = f"counter sequence broke during the benchmark: {last!r}"
        raise RuntimeError(msg)
    return BenchResult(
        name="codec_decode_us",
        value=ours_us,
        unit="us",
        target=DECODE_TARGET_US,
        better="lower",
        baseline=theirs_us,
        baseline_name="cantools Database.decode_message of the same ASR frame (no E2E checks)",
    )


def _encode_figure(codec: Codec, db: Any, batches: int, calls: int) -> BenchResult:
    transmitter = Transmitter(codec)
    frame_id = codec.frame_id(InverterCommand)
    signals = db.decode_message(frame_id, bytes(transmitter.encode(INVERTER_COMMAND).data),
                                decode_choices=False)

    def ours(_: int) -> can.Message:
        return transmitter.encode(INVERTER_COMMAND)

    def theirs(_: int) -> object:
        return db.encode_message(frame_id, signals, strict=True)

    ours_us, theirs_us = _interleaved_medians(ours, theirs, batches, calls)
    return BenchResult(
        name="codec_encode_us",
        value=ours_us,
        unit="us",
        target=ENCODE_TARGET_US,
        better="lower",
        baseline=theirs_us,
        baseline_name="cantools Database.encode_message(strict) of the same "
        "GW_InverterCommand signals (no CRC, no can.Message)",
    )


def run(quick: bool) -> list[BenchResult]:
    codec = Codec()
    db = codec.database
    batches, calls = (5, 10 * COUNTER_CYCLE) if quick else (41, 100 * COUNTER_CYCLE)
    return [
        _decode_figure(codec, db, batches, calls),
        _encode_figure(codec, db, batches, calls),
    ]
