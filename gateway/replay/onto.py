"""``--onto``: play a recorded log onto a live bus with its original timing.

python-can's :class:`can.MessageSync` paces the frames by their recorded timestamps;
``speed`` scales the log's time (2.0 plays twice as fast), and a pause in the log
longer than ``max_gap_s`` of playback is shortened to that (MessageSync's ``skip``), so
a logger that idled overnight does not stall the playback. ``only`` keeps the frames
of some DBC sender nodes (``--only esp,vcu,inv``: the partner side, so that a running
gateway reacts to them instead of hearing its own recorded frames).

Each frame goes out as a new message with the recorded id, flags and payload and no
channel (a recorded channel name means nothing on the bus it is played onto).
Error frames are not sent (a controller cannot send one). Ctrl-C (KeyboardInterrupt)
ends the playback between two frames: :func:`play` returns what it sent up to there,
marked ``interrupted``; the caller shuts the bus down.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Final

import can

from gateway.wire.codec import Codec

# --only names: the partners' DBC node names (BU_), plus the gateway's own frames.
PARTNERS: Final[dict[str, str]] = {"esp": "ESP", "vcu": "VCU", "inv": "INV", "gw": "GW"}
# A pause in the log longer than this plays as this long (s): python-can's default.
MAX_GAP_S: Final = 60.0


def sender_ids(names: Iterable[str], codec: Codec | None = None) -> frozenset[int]:
    """Return the ids the DBC has the partners ``names`` (keys of :data:`PARTNERS`) send.

    :raises ValueError: for a name that is not a partner
    """
    codec = codec if codec is not None else Codec()
    nodes: set[str] = set()
    for raw in names:
        name = raw.strip().lower()
        if name not in PARTNERS:
            msg = f"--only {raw!r}: not a partner (one of {', '.join(PARTNERS)})"
            raise ValueError(msg)
        nodes.add(PARTNERS[name])
    return frozenset(m.frame_id for m in codec.database.messages
                     if nodes.intersection(m.senders))


@dataclass
class PlayStats:
    """How far a playback got (times in log s)."""

    sent: int = 0
    skipped: int = 0  # not selected (--only, --channel) or an error frame
    send_errors: int = 0  # frames the bus refused
    first_s: float | None = None
    last_s: float | None = None  # log time of the last frame sent
    interrupted: bool = False  # Ctrl-C ended the playback

    @property
    def played_s(self) -> float:
        """Log time played, from the first frame to the last one sent (s)."""
        if self.first_s is None or self.last_s is None:
            return 0.0
        return self.last_s - self.first_s


def _selected(messages: Iterable[can.Message], stats: PlayStats, *,
              only: frozenset[int] | None, channel: str | None,
              speed: float) -> Iterator[can.Message]:
    t0: float | None = None
    for msg in messages:
        if ((channel is not None and msg.channel is not None and str(msg.channel) != channel)
                or msg.is_error_frame
                or (only is not None and (msg.is_extended_id
                                          or msg.arbitration_id not in only))):
            stats.skipped += 1
            continue
        at_s = float(msg.timestamp)
        if t0 is None:
            t0 = at_s
            stats.first_s = at_s
        out = can.Message(
            timestamp=t0 + (at_s - t0) / speed, arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
            dlc=msg.dlc, data=bytes(msg.data), is_fd=msg.is_fd,
            bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator,
        )
        yield out


def play(messages: Iterable[can.Message], bus: can.BusABC, *,
         only: frozenset[int] | None = None, channel: str | None = None,
         speed: float = 1.0, max_gap_s: float = MAX_GAP_S,
         on_sent: Callable[[PlayStats], None] | None = None) -> PlayStats:
    """Send ``messages`` onto ``bus`` with their recorded timing; return the counts.

    ``only``: ids to send (None: all); ``channel``: the recorded channel to play (None:
    every one; frames without a channel are played); ``speed``: log seconds per second
    of playback (> 0). ``on_sent`` sees the counts after each frame. A frame the bus
    refuses (its queue is full) is counted and the playback goes on. A
    KeyboardInterrupt ends it: the counts up to there come back with ``interrupted``.
    """
    if not (math.isfinite(speed) and speed > 0.0):
        text = f"speed must be a finite number > 0, got {speed!r}"
        raise ValueError(text)
    stats = PlayStats()
    timed = can.MessageSync(_selected(messages, stats, only=only, channel=channel,
                                      speed=speed), timestamps=True, skip=max_gap_s)
    try:
        for msg in timed:
            try:
                bus.send(msg)
            except can.CanError:
                stats.send_errors += 1
                continue
            stats.sent += 1
            if stats.first_s is not None:  # back from the scaled time to the log's
                stats.last_s = stats.first_s + (msg.timestamp - stats.first_s) * speed
            if on_sent is not None:
                on_sent(stats)
    except KeyboardInterrupt:
        stats.interrupted = True
    return stats
