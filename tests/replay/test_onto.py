"""``--onto``: a log played onto a udp_loopback bus, and into the running service."""

from __future__ import annotations

import bisect
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.replay.compare import gateway_frame_ids
from gateway.replay.onto import sender_ids
from gateway.replay.run import open_log, replay
from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import InverterCommand
from lab.service_procs import REPO, Bus, loopback_bus, start_gateway, write_gateway_config
from tests.replay.test_replay import CODEC, PERIOD_S, SentFrames, scenario_frames, write_log

FAST = 4.0  # playback speed of the tests that check what arrives, not the live timing
# MessageSync never sends a frame before its time; a receive stamp may read up to this
# much early against the first one's (the two stamps are taken by different clocks' calls).
CLOCK_SLACK_S = 0.001
# Bounded waits of the listener and the subprocess: long on a loaded machine, never hit
# when things work.
JOIN_TIMEOUT_S = 10.0
START_WAIT_S = 30.0
# The equivalence bound: the live command at any time lies within the range the offline
# replay (of the frames as they reached the bus) commanded within this many cycles of
# that time, and the other way round. One cycle is the live grid's arbitrary phase
# against the offline one; the rest is the service's scheduling on a loaded machine (a
# cycle that runs a few ms late).
EQUIVALENCE_CYCLES = 5
# ... widened by one cycle of the torque ramp and one LSB: where a ramp is cut (the ASR
# request arrives) depends on where the grid points fall, so its last value differs by
# up to one cycle's step (the default recovery rate, 400 Nm/s, times 10 ms).
RAMP_STEP_NM = GatewayConfig().adaptation.recovery_rate_nm_per_s * PERIOD_S
COMMAND_LSB_NM = 0.25  # TorqueCommand's DBC scale
VALUE_SLACK_NM = RAMP_STEP_NM + COMMAND_LSB_NM


class Listener:
    """Every frame on a udp_loopback group:port, collected in a thread until stopped."""

    def __init__(self, bus: Bus) -> None:
        self._bus = UdpLoopbackBus(channel=bus.channel, port=bus.port)
        self.frames: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(0.05)
            if msg is not None:
                self.frames.append(msg)

    def wait_for(self, count: int, timeout_s: float) -> None:
        """Wait until ``count`` frames are in (bounded: ``timeout_s``)."""
        deadline = time.monotonic() + timeout_s
        while len(self.frames) < count and time.monotonic() < deadline:
            time.sleep(0.01)

    def stop(self) -> list[can.Message]:
        """Stop, shut the bus down, return the frames."""
        self._stop.set()
        self._thread.join(JOIN_TIMEOUT_S)
        self._bus.shutdown()
        return self.frames


@contextmanager
def listening(bus: Bus) -> Iterator[Listener]:
    listener = Listener(bus)
    try:
        yield listener
    finally:
        listener.stop()


def onto_args(log: Path, bus: Bus, *extra: str) -> list[str]:
    return ["replay", str(log), "--onto", bus.channel, "--port", str(bus.port), *extra]


def test_every_frame_arrives_in_order_and_never_early(tmp_path: Path) -> None:
    frames = scenario_frames()
    log = write_log(tmp_path / "drive.log", frames)
    bus = loopback_bus()
    with listening(bus) as listener:
        assert main(onto_args(log, bus, "--speed", str(FAST), "--quiet")) == 0
        listener.wait_for(len(frames), JOIN_TIMEOUT_S)
    got = listener.frames
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [
        (m.arbitration_id, bytes(m.data)) for m in frames]
    for sent, received in zip(frames, got, strict=True):
        due_s = (sent.timestamp - frames[0].timestamp) / FAST
        assert received.timestamp - got[0].timestamp >= due_s - CLOCK_SLACK_S


def test_only_sends_the_partners_frames(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    frames = scenario_frames(with_gateway=True)
    log = write_log(tmp_path / "drive.log", frames)
    partners = sender_ids(["esp", "vcu", "inv"], CODEC)
    expected = [m for m in frames if m.arbitration_id in partners]
    bus = loopback_bus()
    with listening(bus) as listener:
        assert main(onto_args(log, bus, "--only", "esp,vcu,inv", "--speed", str(FAST))) == 0
        listener.wait_for(len(expected), JOIN_TIMEOUT_S)
    got = listener.frames
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in expected]
    assert not gateway_frame_ids(CODEC).intersection(m.arbitration_id for m in got)
    printed = capsys.readouterr().out
    assert f"played {len(expected)} frames" in printed
    assert f"({len(frames) - len(expected)} frames not selected)" in printed


def test_sender_ids_map_partners_to_dbc_nodes() -> None:
    db = CODEC.database
    esp = {db.get_message_by_frame_id(i).name for i in sender_ids(["esp"], CODEC)}
    assert esp == {"ASR", "ESP_WheelSpeeds", "ESP_Dynamics", "ESP_Steering"}
    inv = {db.get_message_by_frame_id(i).name for i in sender_ids(["INV"], CODEC)}
    assert inv == {"INV_Status", "INV_Electrical"}
    with pytest.raises(ValueError, match="'abs': not a partner"):
        sender_ids(["abs"], CODEC)


@pytest.mark.parametrize(("extra", "expected"), [
    (["--only", "esp,abs"], "'abs': not a partner"),
    (["--speed", "0"], "--speed must be a positive number"),
    (["--compare"], "--compare does not go with --onto"),
    (["--out", "x"], "--out does not go with --onto"),
])
def test_bad_onto_options_are_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     extra: list[str], expected: str) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    assert main(onto_args(log, loopback_bus(), *extra)) == 2
    assert expected in capsys.readouterr().err


def test_onto_options_without_onto_and_a_bad_group_are_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    assert main(["replay", str(log), "--only", "esp"]) == 2
    assert "--only needs --onto" in capsys.readouterr().err
    assert main(["replay", str(log), "--onto", "vcan0"]) == 2  # udp_loopback wants a group
    err = capsys.readouterr().err
    assert "--onto: bus" in err
    assert "'vcan0'" in err
    assert "multicast group" in err


def test_ctrl_c_stops_cleanly_saying_how_far_it_got(tmp_path: Path) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    bus = loopback_bus()
    with listening(bus) as listener:
        # A tenth of the speed: 12 s of playback, stopped after its first frames.
        proc = subprocess.Popen(
            [sys.executable, "-m", "gateway.cli", *onto_args(log, bus, "--speed", "0.1")],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            listener.wait_for(3, START_WAIT_S)
            assert len(listener.frames) >= 3, "the playback did not start"
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=JOIN_TIMEOUT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode == 130, err
    assert "stopped by Ctrl-C after" in err
    assert "Traceback" not in err
    sent = int(err.split("stopped by Ctrl-C after ")[1].split(" frames")[0])
    assert 3 <= sent < len(scenario_frames())


# --- replay-service equivalence ---------------------------------------------------------


def _commands(frames: list[tuple[float, can.Message]]) -> list[tuple[float, float]]:
    command_id = CODEC.frame_id(InverterCommand)
    out = []
    for at_s, msg in frames:
        if msg.arbitration_id != command_id:
            continue
        decoded = CODEC.decode(msg)
        assert isinstance(decoded, Decoded)
        assert isinstance(decoded.frame, InverterCommand)
        out.append((at_s, decoded.frame.torque_command_nm))
    return out


def _hold(series: list[tuple[float, float]], lo_s: float, hi_s: float) -> tuple[float, float]:
    """Range of a zero-order-held series over [lo_s, hi_s] (its value at lo_s included)."""
    times = [t for t, _ in series]
    i = max(0, bisect.bisect_right(times, lo_s) - 1)
    j = bisect.bisect_right(times, hi_s)
    values = [v for _, v in series[i:max(j, i + 1)]]
    return min(values), max(values)


def _outside(a: list[tuple[float, float]], b: list[tuple[float, float]],
             span: tuple[float, float], cycles: int) -> list[tuple[float, float]]:
    """Samples of ``a`` in ``span`` outside ``b``'s range over +-``cycles`` around them."""
    window = cycles * PERIOD_S + 1e-9
    return [(t, v) for t, v in a if span[0] <= t <= span[1]
            for lo, hi in [_hold(b, t - window, t + window)]
            if not lo - VALUE_SLACK_NM <= v <= hi + VALUE_SLACK_NM]


def _shift_needed(a: list[tuple[float, float]], b: list[tuple[float, float]],
                  span: tuple[float, float]) -> int:
    """Fewest cycles k for which no sample of ``a`` is outside ``b`` (99: none up to 99)."""
    return next((k for k in range(100) if not _outside(a, b, span, k)), 99)


@pytest.mark.slow
def test_the_service_commands_what_the_offline_replay_commands(tmp_path: Path) -> None:
    log = write_log(tmp_path / "drive.log", scenario_frames())
    partners = sender_ids(["esp", "vcu", "inv"], CODEC)
    played = [m for m in open_log(log) if m.arbitration_id in partners]
    bus = loopback_bus()
    # The defaults of the offline replay, on this run's bus.
    config = write_gateway_config(tmp_path / "gateway.toml", bus)
    service = start_gateway(config)
    try:
        with listening(bus) as listener:
            assert main(onto_args(log, bus, "--only", "esp,vcu,inv", "--quiet")) == 0
            # The service's commands for the last frames are on their way.
            time.sleep(5 * PERIOD_S)
    finally:
        assert service.stop() == 0, service.log_text()
    heard = listener.frames
    inputs = [m for m in heard if m.arbitration_id in partners]
    # The service got the log: every partner frame, in order.
    assert [(m.arbitration_id, bytes(m.data)) for m in inputs] == [
        (m.arbitration_id, bytes(m.data)) for m in played]
    # The offline replay gets the same frames at the times they reached the bus, so a
    # player that ran late on a loaded machine delays both alike.
    offline = SentFrames()
    replay(GatewayNode(GatewayConfig(), CODEC), inputs, offline)
    expected = _commands(offline.sent)
    live = _commands([(m.timestamp, m) for m in heard])
    span = (inputs[0].timestamp, inputs[-1].timestamp)
    in_span = [p for p in live if span[0] <= p[0] <= span[1]]
    assert len(in_span) >= 0.8 * (span[1] - span[0]) / PERIOD_S, "too few live commands"
    # A comparison worth making: the commands ramp up and follow the ASR request down to
    # 30 % of the 260 Nm reference (a late frame may hold the ramp below the demand).
    values = [v for _, v in expected]
    assert max(values) >= 120.0
    assert min(v for t, v in expected if t > span[0] + 0.2) <= 79.0
    # The offline replay ends with the last frame; the live one's last cycles may be due.
    offline_span = (span[0], span[1] - EQUIVALENCE_CYCLES * PERIOD_S)
    live_vs_offline = _shift_needed(live, expected, span)
    offline_vs_live = _shift_needed(expected, live, offline_span)
    print(f"equivalence: live within {live_vs_offline} cycles of the offline commands, "
          f"offline within {offline_vs_live} cycles of the live ones")
    assert live_vs_offline <= EQUIVALENCE_CYCLES, _outside(live, expected, span,
                                                           EQUIVALENCE_CYCLES)[:5]
    assert offline_vs_live <= EQUIVALENCE_CYCLES, _outside(expected, live, offline_span,
                                                           EQUIVALENCE_CYCLES)[:5]
    # The bound tells calibrations apart: torque coming back 4x slower is far outside it.
    slow = GatewayConfig.model_validate({"adaptation": {"recovery_rate_nm_per_s": 100.0}})
    other = SentFrames()
    replay(GatewayNode(slow, CODEC), inputs, other)
    assert _shift_needed(live, _commands(other.sent), span) > EQUIVALENCE_CYCLES
