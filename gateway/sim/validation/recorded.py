"""The recorded drive: the frames of a CAN log that the model validation needs, decoded.

Four messages of the project's DBC carry what the validation uses:

==================  ==========  ====================================================
message             id          signals used
==================  ==========  ====================================================
``ESP_Steering``    0x0B2       ``SteeringWheelAngle`` (model input)
``ESP_WheelSpeeds`` 0x0B0       ``WheelSpeed_RL``/``_RR`` (initial and reference speed)
``ESP_Dynamics``    0x0B1       ``YawRate``, ``LatAccel`` (compared), ``BrakePressure``
                                (driver's master cylinder, model input)
``INV_Status``      0x110       ``ActualTorque`` (model input)
==================  ==========  ====================================================

Every frame goes through :meth:`gateway.wire.codec.Codec.decode`: the stateless check
(DLC, CRC, SNA, range) without the alive-counter sequence, which a log cut out of a
longer recording would break at its first frame. A rejected frame is counted per
message and reason and left out. The other frames of the log are counted, not used.

The decoded values are held in memory as flat arrays of doubles (about 40 MB per hour of
log: four messages every 10 ms, 13 numbers each), because the model run needs each
input's next sample to interpolate; no frame objects are kept. Times are
seconds since the first frame of the log (``log_start_s``, the log's own timestamp).
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Final

import can
import numpy as np

from gateway.sim.trace import FloatArray
from gateway.wire.codec import Codec
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import EspDynamics, EspSteering, Frame, InverterStatus, WheelSpeeds

# The frame types the validation needs, in the order the error message names them.
NEEDED: Final[tuple[type[Frame], ...]] = (EspSteering, WheelSpeeds, EspDynamics, InverterStatus)
WHAT_FOR: Final[dict[type[Frame], str]] = {
    EspSteering: "the steering-wheel angle",
    WheelSpeeds: "the wheel speeds",
    EspDynamics: "the recorded yaw rate and lateral acceleration",
    InverterStatus: "the motor torque",
}
# Two samples are the least an input can be interpolated between.
MIN_SAMPLES: Final = 2


class ValidationError(Exception):
    """A log the validation cannot use; the message is one line naming the file."""


@dataclass
class ReadStats:
    """What reading the log counted."""

    frames_read: int = 0
    other_channel: int = 0  # dropped by the channel selection
    channels: Counter[str] = field(default_factory=Counter)
    used: Counter[str] = field(default_factory=Counter)  # valid frames per message name
    rejected: Counter[tuple[str, str]] = field(default_factory=Counter)  # (message, reason)
    other_frames: int = 0  # frames of other ids (and error, remote, extended frames)
    backwards: int = 0  # frames stamped before the frame before them


@dataclass(frozen=True)
class RecordedDrive:
    """The decoded samples of one log (times in s since ``log_start_s``), sorted by time."""

    source: str
    log_start_s: float  # timestamp of the log's first frame (the log's own time base)
    steer_t_s: FloatArray
    steer_wheel_deg: FloatArray  # + left
    wheel_t_s: FloatArray
    wheel_speed_kph: FloatArray  # shape (n, 4): FL, FR, RL, RR
    dyn_t_s: FloatArray
    yaw_rate_dps: FloatArray  # + counter-clockwise (ISO 8855)
    lat_accel_mps2: FloatArray  # + left
    brake_pressure_bar: FloatArray  # the driver's master-cylinder pressure
    torque_t_s: FloatArray
    motor_torque_nm: FloatArray  # inverter-reported actual torque, + forward
    stats: ReadStats

    @property
    def reference_speed_kph(self) -> FloatArray:
        """Mean of the non-driven rear wheels (km/h): free-rolling, no drive slip."""
        return 0.5 * (self.wheel_speed_kph[:, 2] + self.wheel_speed_kph[:, 3])


def read_drive(messages: Iterable[can.Message], *, source: str, channel: str | None = None,
               codec: Codec | None = None) -> RecordedDrive:
    """Decode the frames the validation needs from ``messages`` (timestamps in s).

    ``source`` names the log in errors. ``channel`` keeps the frames of that bus channel
    (compared as text) and those the log records without a channel.

    :raises ValidationError: no frames, no frames on ``channel``, or fewer than two
        valid frames of a needed message (the message names each missing one and why)
    """
    codec = codec if codec is not None else Codec()
    by_id = {codec.frame_id(t): codec.message_name(t) for t in NEEDED}
    stats = ReadStats()
    # Per message: time then the used values, flat, as doubles (no frame objects kept).
    rows: dict[str, array[float]] = {name: array("d") for name in by_id.values()}
    first_s: float | None = None
    last_s = -math.inf
    for msg in messages:
        stats.frames_read += 1
        if msg.channel is not None:
            stats.channels[str(msg.channel)] += 1
        if channel is not None and msg.channel is not None and str(msg.channel) != channel:
            stats.other_channel += 1
            continue
        at_s = float(msg.timestamp)
        if first_s is None:
            first_s = at_s
        if at_s < last_s:
            stats.backwards += 1
        last_s = max(last_s, at_s)
        name = by_id.get(msg.arbitration_id)
        if name is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            stats.other_frames += 1
            continue
        result = codec.decode(msg)
        if isinstance(result, Decoded):
            stats.used[name] += 1
            rows[name].append(at_s)
            rows[name].extend(_values(result.frame))
        else:
            stats.rejected[(name, result.kind.name)] += 1
    if stats.frames_read == 0:
        raise ValidationError(f"{source}: no CAN frames in the log")
    if first_s is None:  # every frame was on another channel
        seen = ", ".join(sorted(stats.channels)) or "none"
        msg_ = f"{source}: no frames on channel {channel!r} (channels in the log: {seen})"
        raise ValidationError(msg_)
    _check_needed(source, codec, stats)
    return _arrays(source, first_s, codec, rows, stats)


def _values(frame: Frame) -> tuple[float, ...]:
    """Return the used values of a needed frame, in the column order of :func:`_arrays`."""
    if isinstance(frame, EspSteering):
        return (frame.steering_wheel_angle_deg,)
    if isinstance(frame, WheelSpeeds):
        return (frame.fl_kph, frame.fr_kph, frame.rl_kph, frame.rr_kph)
    if isinstance(frame, EspDynamics):
        return (frame.yaw_rate_dps, frame.lat_accel_mps2, frame.brake_pressure_bar)
    if isinstance(frame, InverterStatus):
        return (frame.actual_torque_nm,)
    msg = f"{type(frame).__name__} is not a frame the validation uses"
    raise TypeError(msg)


def _check_needed(source: str, codec: Codec, stats: ReadStats) -> None:
    missing: list[str] = []
    for frame_type in NEEDED:
        name = codec.message_name(frame_type)
        valid = stats.used[name]
        if valid >= MIN_SAMPLES:
            continue
        rejected = {kind: n for (msg, kind), n in stats.rejected.items() if msg == name}
        why = f"{valid} valid"
        if rejected:
            why += ", rejected: " + ", ".join(f"{n} {kind}" for kind, n in sorted(rejected.items()))
        missing.append(f"{name} (0x{codec.frame_id(frame_type):03X}, {why}) for "
                       f"{WHAT_FOR[frame_type]}")
    if missing:
        msg = (f"{source}: the log lacks the frames the validation needs: "
               f"{'; '.join(missing)} (at least {MIN_SAMPLES} valid frames of each)")
        raise ValidationError(msg)


def _table(flat: array[float], width: int, first_s: float) -> FloatArray:
    """Return rows of (time since ``first_s``, values...), sorted by time.

    The sort is stable: frames with the same stamp keep their file order.
    """
    table = np.frombuffer(flat, dtype=np.float64).reshape(-1, width + 1).copy()
    table = table[np.argsort(table[:, 0], kind="stable")]
    table[:, 0] -= first_s
    return table


def _arrays(source: str, first_s: float, codec: Codec, rows: dict[str, array[float]],
            stats: ReadStats) -> RecordedDrive:
    def of(frame_type: type[Frame], width: int) -> FloatArray:
        return _table(rows[codec.message_name(frame_type)], width, first_s)

    steer = of(EspSteering, 1)
    wheels = of(WheelSpeeds, 4)
    dyn = of(EspDynamics, 3)
    inv = of(InverterStatus, 1)
    return RecordedDrive(
        source=source,
        log_start_s=first_s,
        steer_t_s=steer[:, 0],
        steer_wheel_deg=steer[:, 1],
        wheel_t_s=wheels[:, 0],
        wheel_speed_kph=wheels[:, 1:5],
        dyn_t_s=dyn[:, 0],
        yaw_rate_dps=dyn[:, 1],
        lat_accel_mps2=dyn[:, 2],
        brake_pressure_bar=dyn[:, 3],
        torque_t_s=inv[:, 0],
        motor_torque_nm=inv[:, 1],
        stats=stats,
    )
