"""What decoding one received CAN frame yields: a typed frame or a typed error.

The codec never raises into the caller's loop; it returns one of these. The pure
core's receive supervision consumes them.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

from gateway.wire.frames import Frame

F_co = TypeVar("F_co", bound=Frame, covariant=True)


class DecodeErrorKind(Enum):
    """Why a received frame was rejected."""

    UNKNOWN_ID = "unknown frame id"
    FD_FRAME = "CAN FD frame on a classic CAN message"
    REMOTE_FRAME = "remote frame (no data) on a data message"
    DLC = "wrong DLC"
    CRC = "CRC mismatch"
    COUNTER = "alive counter out of sequence"
    REPEATED = "alive counter repeated (frame repeated)"
    SNA = "signal not available (SNA value)"
    RANGE = "signal value out of range"
    MALFORMED = "frame could not be decoded"


@dataclass(frozen=True, slots=True)
class Decoded(Generic[F_co]):
    """A frame that passed DLC, E2E (CRC and counter), SNA and range checks."""

    message_name: str
    frame_id: int
    frame: F_co
    counter: int | None  # None for frames without an alive counter
    timestamp_s: float


@dataclass(frozen=True, slots=True)
class DecodeError:
    """A frame that was rejected, naming the frame, the reason and where."""

    message_name: str | None  # None for an unknown frame id
    frame_id: int
    kind: DecodeErrorKind
    detail: str
    timestamp_s: float
    signal: str | None = None

    def describe(self) -> str:
        """One line for a log: frame, id, reason, signal and detail."""
        name = self.message_name or "?"
        where = f" signal {self.signal}" if self.signal else ""
        return f"{name} (0x{self.frame_id:03X}){where}: {self.kind.value}: {self.detail}"


DecodeResult = Decoded[Frame] | DecodeError
