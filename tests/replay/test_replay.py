"""Replay of recorded logs: every format gives what the frames fed directly give."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Any

import can
import pytest

from gateway.cli import main
from gateway.config import GatewayConfig
from gateway.core.events import CoreEvent, EventKind
from gateway.core.gateway_core import CoreOutput
from gateway.node import GatewayNode, NodeStep, ShellStatus
from gateway.replay.outputs import COLUMN_NAMES, ReplayWriter
from gateway.replay.run import Inputs, ReplayError, open_log, replay
from gateway.sim.run.offline import run_frames
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

CODEC = Codec()
PERIOD_S = 0.010
DEMAND_NM = 150.0
DURATION_S = 1.2
ASR_FROM_S, ASR_TO_S = 0.3, 0.8  # the ESP asks for 30 % in between
# Partner frames sit 2..8 ms after the grid points, so a log's timestamp resolution (1 us
# for candump and ASC) cannot move one across a cycle boundary.
OFFSETS_S = (0.002, 0.004, 0.006, 0.008)
UNKNOWN_ID = 0x7FF  # not in the DBC: counted, never fatal
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)
REQUEST = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                     torque_reduction_fast_pct=30.0, torque_reduct_slow_pct=30.0,
                     msr_torque_pct=0.0)
FORMATS = ("log", "asc", "blf", "csv", "trc")


def scenario_frames(offsets_s: tuple[float, ...] = OFFSETS_S, *, with_gateway: bool = False,
                    cfg: GatewayConfig | None = None, duration_s: float = DURATION_S,
                    asr_s: tuple[float, float] = (ASR_FROM_S, ASR_TO_S)) -> list[can.Message]:
    """An ASR intervention at 30 % for 0.5 s under a 150 Nm demand, all through the codec.

    ``duration_s`` and ``asr_s`` (from, to) move the end of the log and the intervention.

    Recorded as on a car: the inverter's actual torque follows the gateway's latest
    command one frame later (a recording node on the same grid, with ``cfg``), so the
    monitor is content. ``with_gateway``: the log holds the recording node's own frames
    too, stamped when it sent them (as a logger on the bus records them).
    """
    tx = Transmitter(CODEC)
    recorder = GatewayNode(cfg if cfg is not None else GatewayConfig(), CODEC)
    command_id = CODEC.frame_id(InverterCommand)
    actual_nm = 0.0
    out: list[can.Message] = []

    def follow(step: NodeStep) -> None:
        nonlocal actual_nm
        for sent in step.frames:
            if with_gateway:
                sent.channel = "vcan0"
                out.append(sent)
            if sent.arbitration_id == command_id:
                decoded = CODEC.decode(sent)
                assert isinstance(decoded, Decoded)
                cmd = decoded.frame
                assert isinstance(cmd, InverterCommand)
                actual_nm = cmd.torque_command_nm if cmd.enable else 0.0

    first = can.Message(timestamp=0.0, arbitration_id=UNKNOWN_ID, is_extended_id=False,
                        data=bytes(8), channel="vcan0")
    out.append(first)
    for k in range(round(duration_s / PERIOD_S)):
        t = k * PERIOD_S
        follow(recorder.cycle(t, k))
        request = REQUEST if asr_s[0] <= t < asr_s[1] else NO_REQUEST
        frames: list[Frame] = [
            request,
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=DEMAND_NM, accelerator_pedal_pct=50.0),
            InverterStatus(InverterState.RUNNING, 1500.0, actual_nm, actual_nm / 0.65, 0),
            InverterElectrical(380.0, 20.0, 60.0, 50.0, 100.0),
        ]
        for frame, offset in zip(frames, offsets_s, strict=True):
            msg = tx.encode(frame)
            msg.timestamp = t + offset if offset == 0.0 else round(t + offset, 6)
            msg.channel = "vcan0"
            out.append(msg)
            follow(recorder.on_message(msg, msg.timestamp))
    return out


def write_log(path: Path, messages: list[can.Message]) -> Path:
    """Write ``messages`` with python-can's own writer for the suffix of ``path``."""
    with can.Logger(path) as logger:
        for msg in messages:
            logger.on_message_received(msg)
    return path


class RecordingNode(GatewayNode):
    """The node, keeping every core event of its steps (for the direct run)."""

    def __init__(self, cfg: GatewayConfig) -> None:
        super().__init__(cfg, CODEC)
        self.events: list[CoreEvent] = []

    def _keep(self, step: NodeStep) -> NodeStep:
        if step.output is not None:
            self.events.extend(step.output.events)
        return step

    def on_message(self, msg: can.Message, now_s: float) -> NodeStep:
        return self._keep(super().on_message(msg, now_s))

    def cycle(self, now_s: float, index: int, shell: ShellStatus | None = None) -> NodeStep:
        return self._keep(super().cycle(now_s, index) if shell is None
                          else super().cycle(now_s, index, shell))


def direct_run(frames: list[can.Message] | None = None,
               ) -> tuple[list[tuple[float, can.Message]], list[CoreEvent]]:
    frames = scenario_frames() if frames is None else frames
    node = RecordingNode(GatewayConfig())
    sent = run_frames(node, ((m.timestamp, m) for m in frames),
                      start_s=frames[0].timestamp, end_s=frames[-1].timestamp)
    return sent, node.events


class ListSink(ReplayWriter):
    """The file writer, also keeping what the node sent."""

    def __init__(self, out_dir: Path) -> None:
        super().__init__(out_dir)
        self.sent: list[tuple[float, can.Message]] = []

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        self.sent.append((now_s, msg))


class SentFrames:
    """A replay sink keeping only what the node sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, can.Message]] = []

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        pass

    def on_event(self, event: CoreEvent) -> None:
        pass

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        self.sent.append((now_s, msg))


def replay_file(path: Path, out: Path, **kwargs: Any) -> tuple[ListSink, Any]:
    node = GatewayNode(GatewayConfig(), CODEC)
    with ListSink(out) as sink:
        stats = replay(node, open_log(path), sink, **kwargs)
    return sink, stats


def same_frames(a: list[tuple[float, can.Message]], b: list[tuple[float, can.Message]]) -> None:
    assert len(a) == len(b)
    for (ta, ma), (tb, mb) in zip(a, b, strict=True):
        assert ta == pytest.approx(tb, abs=2e-6)
        assert (ma.arbitration_id, bytes(ma.data)) == (mb.arbitration_id, bytes(mb.data))


def test_the_scenario_has_one_asr_intervention() -> None:
    _, events = direct_run()
    ended = [e for e in events if e.kind is EventKind.INTERVENTION_ENDED]
    assert [e.name for e in ended] == ["asr"]
    assert ended[0].peak_nm > 0.0
    assert ended[0].duration_s == pytest.approx(ASR_TO_S - ASR_FROM_S, abs=0.05)


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("gz", [False, True])
def test_each_format_replays_like_the_frames_fed_directly(tmp_path: Path, fmt: str,
                                                          gz: bool) -> None:
    if gz and fmt == "blf":
        # python-can's Logger writes .gz for text formats only; the reader takes BLF too.
        path = tmp_path / "drive.blf.gz"
        plain = write_log(tmp_path / "drive.blf", scenario_frames())
        path.write_bytes(gzip.compress(plain.read_bytes()))
    else:
        path = write_log(tmp_path / (f"drive.{fmt}.gz" if gz else f"drive.{fmt}"),
                         scenario_frames())
    sent, events = direct_run()
    sink, stats = replay_file(path, tmp_path / "out")
    same_frames(sink.sent, sent)
    ended = [e for e in events if e.kind is EventKind.INTERVENTION_ENDED]
    got = sink.findings.interventions
    assert [iv.name for iv in got] == [e.name for e in ended]
    for iv, e in zip(got, ended, strict=True):
        assert iv.end_s == pytest.approx(e.time_s, abs=2e-6)
        assert iv.peak_nm == pytest.approx(e.peak_nm)
        assert iv.duration_s == pytest.approx(e.duration_s, abs=2e-6)
    assert stats.not_accepted == {UNKNOWN_ID: 1}
    assert stats.cycles == round(DURATION_S / PERIOD_S)


def test_a_frame_on_a_grid_point_counts_for_that_cycle() -> None:
    # In memory, so the timestamps are exactly the grid's: the ASR frames land on it.
    frames = scenario_frames((0.0, 0.004, 0.006, 0.008))
    sent, _ = direct_run(frames)
    sink = SentFrames()
    replay(GatewayNode(GatewayConfig(), CODEC), frames, sink)
    same_frames(sink.sent, sent)


def test_replay_csv_has_one_row_per_cycle_and_events_jsonl_the_intervention(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    out = tmp_path / "out"
    assert main(["replay", str(log), "--out", str(out)]) == 0
    rows = (out / "replay.csv").read_text(encoding="utf-8").splitlines()
    assert rows[0].split(",") == list(COLUMN_NAMES)
    assert len(rows) - 1 == round(DURATION_S / PERIOD_S)
    records = [json.loads(line) for line in
               (out / "events.jsonl").read_text(encoding="utf-8").splitlines()]
    interventions = [r for r in records if r["event"] == "intervention"]
    assert len(interventions) == 1
    iv = interventions[0]
    assert iv["name"] == "asr"
    assert iv["start_s"] == pytest.approx(ASR_FROM_S, abs=0.02)
    assert iv["end_s"] - iv["start_s"] == pytest.approx(iv["duration_s"])
    printed = capsys.readouterr().out
    assert (out / "replay.png").read_bytes().startswith(b"\x89PNG")
    assert "interventions: 1" in printed
    assert "0x7FF x1" in printed


def test_the_channel_option_keeps_one_bus(tmp_path: Path) -> None:
    clean = scenario_frames()
    # A second bus with the same ids and garbage payloads: E2E errors if it were replayed.
    noise = [can.Message(timestamp=m.timestamp + 0.0005, arbitration_id=m.arbitration_id,
                         is_extended_id=False, data=bytes(8), channel="vcan1")
             for m in clean[1:]]
    mixed = sorted(clean + noise, key=lambda m: m.timestamp)
    log = write_log(tmp_path / "two.log", mixed)
    sent, _ = direct_run()
    sink, stats = replay_file(log, tmp_path / "one", channel="vcan0")
    same_frames(sink.sent, sent)
    assert stats.other_channel == len(noise)
    assert not stats.rejected
    _, both = replay_file(log, tmp_path / "both")
    assert sum(both.rejected.values()) > 0


def test_a_channel_that_is_not_in_the_log_is_exit_2_naming_the_channels(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    assert main(["replay", str(log), "--channel", "can7", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert str(log) in err
    assert "'can7'" in err
    assert "vcan0" in err


def test_a_format_option_overrides_the_suffix(tmp_path: Path) -> None:
    log = write_log(tmp_path / "drive.asc", scenario_frames())
    renamed = log.rename(tmp_path / "drive.txt")
    assert main(["replay", str(renamed), "--format", "asc", "--out",
                 str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "replay.csv").exists()


def _corrupt_candump(path: Path) -> Path:
    good = write_log(path, scenario_frames()).read_text(encoding="utf-8").splitlines()
    path.write_text("\n".join([*good[:10], "this is not a candump line", *good[10:]]) + "\n",
                    encoding="utf-8")
    return path


@pytest.mark.parametrize(("make", "expected"), [
    (lambda p: p / "missing.log", "no such file"),
    (lambda p: p, "no log files in the directory"),  # a directory is a fleet: of none
    (lambda p: (p / "empty.log").touch() or p / "empty.log", "empty file"),
    (lambda p: _corrupt_candump(p / "bad.log"), "line 11"),
    (lambda p: (p / "x.bin").write_bytes(b"\x00\x01") and p / "x.bin", "unknown log format"),
])
def test_bad_input_is_one_line_naming_the_file_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], make: Any, expected: str) -> None:
    path: Path = make(tmp_path)
    assert main(["replay", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err
    assert expected in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_a_blf_file_with_a_text_suffix_is_a_clear_error(tmp_path: Path) -> None:
    blf = write_log(tmp_path / "drive.blf", scenario_frames())
    wrong = blf.rename(tmp_path / "drive.asc")
    with pytest.raises(ReplayError, match=str(wrong)):
        list(open_log(wrong))
