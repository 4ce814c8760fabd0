"""``sim --bus-log``: a recorded closed loop replays to the commands the simulation sent."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.commands.sim_cmd import per_direction
from gateway.config import CanConfig, GatewayConfig
from gateway.core.events import CoreEvent
from gateway.core.gateway_core import CoreOutput
from gateway.node import GatewayNode
from gateway.replay.run import Inputs, open_log, replay
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import DEFAULT_GATEWAY_PHASE_S, RunResult, run_offline
from gateway.sim.run.realtime import receive_ids, run_realtime
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.transport.bus import open_bus
from gateway.transport.logfile import BusLog, LogFileError
from gateway.wire.codec import Codec
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import AsrRequest, InverterCommand, InverterStatus
from lab.service_procs import loopback_bus, start_gateway, write_gateway_config

CODEC = Codec()
COMMAND_ID = CODEC.frame_id(InverterCommand)
# 1.5 s of a low-friction launch: the settle phase, then the ESP's ASR intervention.
DURATION_S = 1.5
# The formats with microsecond (or finer) timestamps; the first frame of ASC and BLF
# reads back at 0 s, so times are compared relative to it.
TIME_RESOLUTION_S = 1e-6


class Sent:
    """A replay sink keeping what the node sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, can.Message]] = []

    def on_cycle(self, now_s: float, index: int, inputs: Inputs, out: CoreOutput) -> None:
        """Take one cycle (not needed here)."""

    def on_event(self, event: CoreEvent) -> None:
        """Take one core event (not needed here)."""

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        """Keep one sent frame."""
        self.sent.append((now_s, msg))


def record(path: Path, *, asr: bool = True) -> RunResult:
    with BusLog(path) as bus_log:
        return run_offline(SCENARIOS["launch-low-mu"], ScenarioOptions(asr=asr),
                           bus_log=bus_log, duration_s=DURATION_S)


def replayed(path: Path) -> tuple[list[can.Message], Sent]:
    messages = list(open_log(path))
    sink = Sent()
    replay(GatewayNode(GatewayConfig(), CODEC), iter(messages), sink)
    return messages, sink


def torque_command_nm(msg: can.Message) -> float:
    decoded = CODEC.decode(msg)
    assert isinstance(decoded, Decoded)
    cmd = decoded.frame
    assert isinstance(cmd, InverterCommand)
    return cmd.torque_command_nm


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".mf4", ".log.gz"])
def test_replay_of_the_bus_log_sends_what_the_simulation_sent(tmp_path: Path,
                                                              suffix: str) -> None:
    if suffix == ".mf4":
        pytest.importorskip("asammdf")
    path = tmp_path / f"launch{suffix}"
    result = record(path)
    messages, sink = replayed(path)
    # Offset of the log's clock from the simulation's: the first frame is the gateway's
    # first cycle, half a cycle after t = 0.
    offset_s = DEFAULT_GATEWAY_PHASE_S - messages[0].timestamp
    recorded_tx = [m for m in messages if not m.is_rx]
    assert recorded_tx, "the gateway's frames are in the log"
    assert all(m.arbitration_id not in GatewayNode(GatewayConfig(), CODEC).accepted_ids
               for m in recorded_tx)
    # Frame for frame, the replayed node sends the bytes the simulated gateway sent, when
    # it sent them.
    assert [(m.arbitration_id, bytes(m.data)) for m in recorded_tx] == \
        [(m.arbitration_id, bytes(m.data)) for _, m in sink.sent]
    for m, (at_s, _) in zip(recorded_tx, sink.sent, strict=True):
        assert m.timestamp == pytest.approx(at_s, abs=TIME_RESOLUTION_S)

    # And the commands are the simulation's own trace: each row holds the command the
    # vehicle last received, sent at or before the row's time.
    commands = [(at_s + offset_s, torque_command_nm(m)) for at_s, m in sink.sent
                if m.arbitration_id == COMMAND_ID]
    settle_s = result.setup.settle_s
    rows = result.trace.arrays()
    i = -1
    for t_s, traced in zip(rows["t_s"], rows["torque_command_nm"], strict=True):
        sim_s = float(t_s) + settle_s
        while i + 1 < len(commands) and commands[i + 1][0] <= sim_s + TIME_RESOLUTION_S:
            i += 1
        assert i >= 0
        assert commands[i][1] == pytest.approx(float(traced), abs=1e-9), sim_s
    assert max(rows["asr_request"]) == 1.0, "the run holds an ASR intervention"


@pytest.mark.parametrize("scenario", ["msr-low-mu", "launch-split-mu", "dlc"])
def test_every_scenarios_bus_log_replays_frame_for_frame(tmp_path: Path, scenario: str) -> None:
    """The simulation's time and the log's rounded stamps differ by float noise (1e-17 s).

    The replay must send the same frames anyway: no event send may hinge on a difference
    below a signal's resolution.
    """
    path = tmp_path / f"{scenario}.log"
    with BusLog(path) as bus_log:
        run_offline(SCENARIOS[scenario], ScenarioOptions(), bus_log=bus_log, duration_s=1.0)
    messages, sink = replayed(path)
    recorded_tx = [(m.arbitration_id, bytes(m.data)) for m in messages if not m.is_rx]
    assert recorded_tx == [(m.arbitration_id, bytes(m.data)) for _, m in sink.sent]


def test_the_bus_log_holds_every_frame_of_the_loop(tmp_path: Path) -> None:
    path = tmp_path / "launch.log"
    record(path)
    messages = list(open_log(path))
    names = {CODEC.database.get_message_by_frame_id(m.arbitration_id).name
             for m in messages}
    # Partner frames, the vehicle's own frames and the gateway's, all on can0.
    assert {"ASR", "VCU_Demand", "INV_Status", "ESP_WheelSpeeds", "GW_InverterCommand",
            "GW_Diagnostics"} <= names
    assert {m.channel for m in messages} == {"can0"}
    times = [m.timestamp for m in messages]
    assert times == sorted(times)
    assert times[0] == DEFAULT_GATEWAY_PHASE_S
    setup = SCENARIOS["launch-low-mu"].setup(ScenarioOptions(), default_vehicle_params())
    assert times[-1] == pytest.approx(setup.settle_s + DURATION_S, abs=0.011)


def test_no_asr_leaves_the_requests_off_the_log(tmp_path: Path) -> None:
    path = tmp_path / "no_asr.blf"
    record(path, asr=False)
    asr_id = CODEC.frame_id(AsrRequest)
    assert all(m.arbitration_id != asr_id for m in open_log(path))


def test_sim_cli_writes_the_bus_log(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "logs" / "launch.blf"
    code = main(["sim", "msr-low-mu", "--out", str(tmp_path / "out"), "--no-plots",
                 "--bus-log", str(path)])
    assert code == 0
    assert str(path) in capsys.readouterr().out
    messages, sink = replayed(path)
    assert sink.sent
    assert len(messages) > 5000


def test_sim_cli_refuses_a_suffix_it_cannot_write(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sim", "msr-low-mu", "--out", str(tmp_path), "--no-plots",
                 "--bus-log", str(tmp_path / "x.pcap")])
    assert code == 2
    err = capsys.readouterr().err
    assert "x.pcap" in err
    assert ".blf" in err
    with pytest.raises(LogFileError, match=r"gzip-compressed \.blf"):
        BusLog(tmp_path / "x.blf.gz")


@pytest.mark.slow
def test_the_real_time_loop_records_its_bus(tmp_path: Path) -> None:
    """The vehicle process against the service: both directions in the log, replayable."""
    bus_cfg = loopback_bus()
    service = start_gateway(write_gateway_config(tmp_path / "gateway.toml", bus_cfg))
    path = tmp_path / "rt.blf"
    try:
        cfg = GatewayConfig()
        bus = open_bus(CanConfig(interface="udp_loopback", channel=bus_cfg.channel,
                                 port=bus_cfg.port), receive_ids=receive_ids(CODEC))
        try:
            with BusLog(path) as bus_log:
                run_realtime(bus, SCENARIOS["launch-low-mu"], ScenarioOptions(),
                             params=default_vehicle_params(), cfg=cfg, duration_s=0.5,
                             bus_log=bus_log)
        finally:
            bus.shutdown()
    finally:
        assert service.stop() == 0, service.log_text()
    messages, sink = replayed(path)
    rx = {m.arbitration_id for m in messages if m.is_rx}
    tx = {m.arbitration_id for m in messages if not m.is_rx}
    assert {CODEC.frame_id(AsrRequest), CODEC.frame_id(InverterStatus)} <= rx
    assert COMMAND_ID in tx
    times = [m.timestamp for m in messages]
    assert times == sorted(times)
    assert any(m.arbitration_id == COMMAND_ID for _, m in sink.sent)


def test_a_second_recording_replaces_the_first(tmp_path: Path) -> None:
    path = tmp_path / "run.db"  # python-can's SQLite writer alone would append
    for _ in range(2):
        with BusLog(path) as bus_log:
            bus_log.record(can.Message(arbitration_id=COMMAND_ID, is_extended_id=False,
                                       data=bytes(8)), 0.5, is_rx=False)
    assert len(list(open_log(path))) == 1


def test_the_two_directions_of_swd_get_a_log_each() -> None:
    assert per_direction(Path("logs/swd.log.gz"), "left") == Path("logs/swd-left.log.gz")
    assert per_direction(Path("swd.blf"), "right") == Path("swd-right.blf")
    assert per_direction(None, "left") is None


def test_trc_names_no_directory_and_mf4_starts_at_the_log(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    msg = can.Message(arbitration_id=COMMAND_ID, is_extended_id=False, data=bytes(8))
    for name in ("x.trc", "x.mf4"):
        with BusLog(tmp_path / name) as bus_log:
            for t_s in (0.005, 0.015):
                bus_log.record(msg, t_s, is_rx=False)
        assert [m.timestamp for m in open_log(tmp_path / name)] == pytest.approx(
            [0.005, 0.015], abs=1e-9)
    assert str(tmp_path) not in (tmp_path / "x.trc").read_text(encoding="ascii")
