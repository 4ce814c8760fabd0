"""A synthetic recorded drive: ESP, VCU and inverter frames at their DBC cycle times.

:func:`synth_messages` yields, every 10 ms (the DBC ``GenMsgCycleTime`` of each of them),
the ESP's ``ASR``, ``ESP_WheelSpeeds`` and ``ESP_Dynamics``, the VCU's ``VCU_Demand``
and the inverter's ``INV_Status`` and ``INV_Electrical``: six frames a cycle, 2.16
million in an hour, each encoded by the project's codec (counters and E2E CRC included).
The drive is a slow, deterministic pattern of pedal and speed, and the ESP asks for a
torque reduction (ASR) ``interventions`` times, spread evenly over the log. The
inverter's actual torque follows the gateway's latest torque command, as on a car: a
gateway node on the same 10 ms grid plays the recording car's gateway, so the log
replays without monitor trips. The gateway's own frames are not in the log (a log of
the partner side only, as a logger on the partners' bus records it).

:func:`write_synth_log` streams the frames into any format python-can writes, chosen by
the suffix (``.log`` candump ``-L``, ``.asc``, ``.blf``, ``.mf4`` with asammdf, ...).
Run as ``python -m lab.synth_log OUT.log --minutes 60`` to write one.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Final

import can
from can.io.generic import MessageWriter
from can.util import channel2int

from gateway.config import GatewayConfig
from gateway.node import GatewayNode, NodeStep
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    EspDynamics,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
    WheelSpeeds,
)

PERIOD_S: Final = 0.010  # the DBC cycle time of every frame in the log
FRAMES_PER_CYCLE: Final = 6
# Each sender's frame sits at its own offset after the grid point (s): distinct times, as
# on a bus, and 2 ms or more from a grid point, so the 1 us resolution of the text
# formats cannot move a frame across a cycle boundary.
OFFSETS_S: Final = (0.002, 0.003, 0.004, 0.005, 0.006, 0.007)
TORQUE_CONSTANT_NM_PER_A: Final = 0.65  # K_t of the default motor: the reported q-current
GEAR_RATIO: Final = 9.0  # motor to wheel, a typical single-speed EV reduction
WHEEL_RADIUS_M: Final = 0.31
MAX_DEMAND_NM: Final = 250.0  # pedal fully down, well inside the default motor's range
PEDAL_PERIOD_S: Final = 40.0  # the driver's slow pedal pattern
SPEED_PERIOD_S: Final = 300.0  # a speed wave between town and country road
INTERVENTION_S: Final = 1.5  # each ASR request lasts this long
INTERVENTION_PCT: Final = 10.0  # of the reference torque: well below the demand, a real cut
DC_VOLTAGE_V: Final = 380.0
CHANNEL: Final = "can0"

_NO_REQUEST: Final = AsrRequest(asr_request=False, msr_request=False,
                                esp_intervention_active=False,
                                torque_reduction_fast_pct=100.0,
                                torque_reduct_slow_pct=100.0, msr_torque_pct=0.0)
_REQUEST: Final = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                             torque_reduction_fast_pct=INTERVENTION_PCT,
                             torque_reduct_slow_pct=INTERVENTION_PCT, msr_torque_pct=0.0)


def frame_count(duration_s: float) -> int:
    """Frames :func:`synth_messages` yields for ``duration_s`` (s) of log."""
    return round(duration_s / PERIOD_S) * FRAMES_PER_CYCLE


def intervention_windows(duration_s: float, interventions: int) -> list[tuple[float, float]]:
    """(start, end) log times (s) of the ASR requests: evenly spread over the log."""
    return [((k + 1) * duration_s / (interventions + 1),
             (k + 1) * duration_s / (interventions + 1) + INTERVENTION_S)
            for k in range(interventions)]


def _speed_kph(t_s: float) -> float:
    return 70.0 + 40.0 * math.sin(2.0 * math.pi * t_s / SPEED_PERIOD_S)


def _pedal_pct(t_s: float) -> float:
    return 35.0 + 25.0 * math.sin(2.0 * math.pi * t_s / PEDAL_PERIOD_S)


def synth_messages(duration_s: float, *, interventions: int = 2, start_s: float = 0.0,
                   channel: str = CHANNEL, codec: Codec | None = None) -> Iterator[can.Message]:
    """Yield the frames of ``duration_s`` (s) of drive, stamped from ``start_s`` (s).

    See the module notes for what is in it. Deterministic: the same arguments give the
    same frames, byte for byte.
    """
    codec = codec if codec is not None else Codec()
    tx = Transmitter(codec)
    recorder = GatewayNode(GatewayConfig(), codec)
    command_id = codec.frame_id(InverterCommand)
    windows = intervention_windows(duration_s, interventions)
    actual_nm = 0.0

    def follow(step: NodeStep) -> None:
        nonlocal actual_nm
        for sent in step.frames:
            if sent.arbitration_id == command_id:
                decoded = codec.decode(sent)
                if isinstance(decoded, Decoded) and isinstance(decoded.frame, InverterCommand):
                    cmd = decoded.frame
                    actual_nm = cmd.torque_command_nm if cmd.enable else 0.0

    accepted = recorder.accepted_ids
    for k in range(round(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        follow(recorder.cycle(start_s + t, k))
        asking = any(a <= t < b for a, b in windows)
        kph = _speed_kph(t)
        pedal = _pedal_pct(t)
        rpm = kph / 3.6 / WHEEL_RADIUS_M * GEAR_RATIO * 60.0 / (2.0 * math.pi)
        accel = 2.0 * math.pi / SPEED_PERIOD_S * 40.0 / 3.6 * math.cos(
            2.0 * math.pi * t / SPEED_PERIOD_S)
        # Quantised to the DBC resolutions, so neighbouring frames repeat values as on a car.
        frames: tuple[Frame, ...] = (
            _REQUEST if asking else _NO_REQUEST,
            WheelSpeeds(round(kph, 1), round(kph, 1), round(kph * 0.99, 1),
                        round(kph * 0.99, 1)),
            EspDynamics(brake_active=False, yaw_rate_dps=0.0, lat_accel_mps2=0.0,
                        long_accel_mps2=round(accel, 2), brake_pressure_bar=0.0),
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=round(pedal / 100.0 * MAX_DEMAND_NM, 2),
                      accelerator_pedal_pct=round(pedal, 1)),
            InverterStatus(InverterState.RUNNING, round(rpm), actual_nm,
                           round(actual_nm / TORQUE_CONSTANT_NM_PER_A, 1), 0),
            InverterElectrical(DC_VOLTAGE_V,
                               round(actual_nm * rpm * 2.0 * math.pi / 60.0 / DC_VOLTAGE_V, 1),
                               60.0, 50.0, 100.0),
        )
        for frame, offset in zip(frames, OFFSETS_S, strict=True):
            msg = tx.encode(frame)
            msg.timestamp = round(start_s + t + offset, 6)
            msg.channel = channel
            if msg.arbitration_id in accepted:
                follow(recorder.on_message(msg, msg.timestamp))
            yield msg


# Frames per asammdf append of :func:`log_writer`'s MF4 writer: large enough that the
# per-call cost vanishes, small enough that the buffer stays a few MB (80 B a record).
MF4_BATCH: Final = 20_000


def log_writer(path: Path) -> MessageWriter:
    """Return python-can's writer for the suffix of ``path``; for ``.mf4`` a batched one.

    python-can's MF4Writer hands asammdf one record per frame, about 1 ms each here (an
    hour of log: over half an hour). The batched writer fills the same records (python-can's
    own ``STD_DTYPE`` layout, field for field as its ``on_message_received`` does) and
    appends them :data:`MF4_BATCH` at a time; python-can's MF4Reader reads the file back
    as the same frames (tests/replay/test_fleet.py checks it). It takes data frames only,
    which is all :func:`synth_messages` yields.
    """
    if path.suffix.lower() != ".mf4":
        return can.Logger(path)
    import numpy as np  # noqa: PLC0415 - asammdf needs numpy; only MF4 logs do
    from can.io import mf4  # noqa: PLC0415 - the record layout of python-can's writer

    class BatchedMF4Writer(mf4.MF4Writer):
        def __init__(self, file: Path) -> None:
            super().__init__(file)
            self._batch = np.zeros(MF4_BATCH, dtype=mf4.STD_DTYPE)
            self._stamps = np.zeros(MF4_BATCH, dtype="<f8")
            self._filled = 0

        def on_message_received(self, msg: can.Message) -> None:
            if msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
                raise ValueError(f"{path}: the batched MF4 writer takes classic data "
                                 f"frames only, got {msg}")
            row = self._batch[self._filled]
            channel = channel2int(msg.channel)
            row["CAN_DataFrame.BusChannel"] = 0 if channel is None else channel
            row["CAN_DataFrame.ID"] = msg.arbitration_id
            row["CAN_DataFrame.IDE"] = int(msg.is_extended_id)
            row["CAN_DataFrame.Dir"] = 0 if msg.is_rx else 1
            row["CAN_DataFrame.DataLength"] = len(msg.data)
            row["CAN_DataFrame.DataBytes"][:len(msg.data)] = msg.data
            row["CAN_DataFrame.DLC"] = msg.dlc
            self.last_timestamp = max(self.last_timestamp, msg.timestamp)
            self._stamps[self._filled] = msg.timestamp - self._start_time
            self._filled += 1
            if self._filled == MF4_BATCH:
                self._flush()

        def _flush(self) -> None:
            if self._filled:
                n = self._filled
                self._mdf.extend(0, [(self._stamps[:n].copy(), None),
                                     (self._batch[:n].copy(), None)])
                self._batch[:] = 0
                self._filled = 0

        def stop(self) -> None:
            self._flush()
            super().stop()

    return BatchedMF4Writer(path)


def write_synth_log(path: Path, duration_s: float, *, interventions: int = 2,
                    start_s: float = 0.0) -> int:
    """Write :func:`synth_messages` to ``path`` with :func:`log_writer`'s writer.

    Returns the number of frames written. The parent directory is created.
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    count = 0
    with log_writer(path) as logger:
        for msg in synth_messages(duration_s, interventions=interventions, start_s=start_s):
            logger.on_message_received(msg)
            count += 1
    return count


def main(argv: Sequence[str] | None = None) -> int:
    """Write one synthetic log; print its frame count and the time it took."""
    parser = argparse.ArgumentParser(prog="python -m lab.synth_log", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="the log to write (format from the suffix)")
    parser.add_argument("--minutes", type=float, default=60.0, help="log duration (min)")
    parser.add_argument("--interventions", type=int, default=2,
                        help="ASR requests, spread evenly over the log")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    count = write_synth_log(args.out, args.minutes * 60.0, interventions=args.interventions)
    print(f"{args.out}: {count} frames in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
