"""The example logs in ``tests/data/``: every format replays to the same commands.

The logs come from ``python -m lab.make_example_logs`` (the ``launch-low-mu`` closed loop
recorded with ``sim --bus-log``). Every format python-can writes keeps microseconds or
finer, so no format is coarse enough to move a frame across a cycle: the command
sequence is the same from each, frame for frame. ASC and BLF read back relative to the
first frame, so times are compared relative to it.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from gateway.config import GatewayConfig
from gateway.core.events import CoreEvent, EventKind
from gateway.core.gateway_core import CoreOutput
from gateway.node import GatewayNode
from gateway.replay.run import Inputs, open_log, replay
from gateway.wire.codec import Codec
from lab import make_example_logs as mk

pytest.importorskip("asammdf")

CODEC = Codec()
MAX_EXAMPLE_BYTES = 1024 * 1024  # "well under": each is a quarter of it at most
TIME_RESOLUTION_S = 1e-6
Frame = tuple[float, int, bytes]  # time relative to the log's first frame, id, data


class Kept:
    """A replay sink keeping the sent frames and the core's events."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, can.Message]] = []
        self.events: list[CoreEvent] = []

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        """Take one cycle (not needed here)."""

    def on_event(self, event: CoreEvent) -> None:
        """Keep one core event."""
        self.events.append(event)

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        """Keep one sent frame."""
        self.sent.append((now_s, msg))


def replayed(path: Path) -> tuple[list[can.Message], Kept]:
    messages = list(open_log(path))
    sink = Kept()
    replay(GatewayNode(GatewayConfig(), CODEC), iter(messages), sink)
    return messages, sink


def relative(frames: list[tuple[float, can.Message]], t0: float) -> list[Frame]:
    return [(round(t - t0, 6), m.arbitration_id, bytes(m.data)) for t, m in frames]


@pytest.fixture(scope="module")
def candump() -> tuple[list[can.Message], Kept]:
    return replayed(mk.example_path(mk.DATA_DIR, ".log"))


@pytest.mark.parametrize("suffix", mk.SUFFIXES)
def test_every_format_replays_to_the_same_commands(
        suffix: str, candump: tuple[list[can.Message], Kept]) -> None:
    path = mk.example_path(mk.DATA_DIR, suffix)
    assert path.stat().st_size < MAX_EXAMPLE_BYTES / 4
    messages, sink = replayed(path)
    ref_messages, ref = candump
    assert len(messages) == len(ref_messages)
    assert relative(sink.sent, messages[0].timestamp) == \
        relative(ref.sent, ref_messages[0].timestamp)
    assert [(e.kind, e.name) for e in sink.events] == [(e.kind, e.name) for e in ref.events]
    if suffix not in (".csv", ".db"):  # the two formats that record no direction
        recorded = [(m.timestamp, m) for m in messages if not m.is_rx]
        assert relative(recorded, messages[0].timestamp) == \
            relative(sink.sent, messages[0].timestamp)


def test_the_examples_hold_an_asr_intervention_and_the_start_up_timeouts(
        candump: tuple[list[can.Message], Kept]) -> None:
    _, sink = candump
    kinds = {(e.kind, e.name) for e in sink.events}
    assert (EventKind.INTERVENTION_STARTED, "asr") in kinds
    # The gateway's first cycle comes before the partners' first frames.
    assert (EventKind.FAULT_RAISED, "esp_request_lost") in kinds
    assert (EventKind.FAULT_CLEARED, "esp_request_lost") in kinds


def frames_of(path: Path) -> list[tuple[float, int, bytes, bool, object]]:
    return [(round(m.timestamp, 6), m.arbitration_id, bytes(m.data), m.is_rx, m.channel)
            for m in open_log(path)]


@pytest.mark.slow
def test_the_script_reproduces_the_committed_logs(tmp_path: Path) -> None:
    for path in mk.write_examples(tmp_path):
        committed = mk.example_path(mk.DATA_DIR, path.suffix)
        if path.suffix in mk.BYTE_DETERMINISTIC:
            assert path.read_bytes() == committed.read_bytes(), path.name
        else:  # a wall-clock date inside: the frames are the same
            assert frames_of(path) == frames_of(committed), path.name
