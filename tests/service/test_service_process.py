"""``asr-gateway run`` as a real separate process on the loopback bus: smoke tests.

The test process is the peer (``lab.vehicle_peer``): it plays the ESP, the VCU and the
inverter on the same udp_loopback group. These tests judge function only: the service
starts and talks E2E-valid frames, answers an ASR request, reports a fault, survives a
real loss of ``lo`` and stops cleanly on SIGTERM. Their waits are liveness bounds for a
loaded machine, not requirements. The frame rules, the timeouts and every row of the
fault table are tested on virtual time (``test_bridge_inprocess.py``); the cycle's timing
is measured by ``make bench`` and ``make soak``.
"""

from __future__ import annotations

import itertools
import json
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.decode_result import DecodeErrorKind
from gateway.wire.frames import (
    AsrRequest,
    GatewayDiagnostics,
    GatewayState,
    InterventionState,
    InverterCommand,
    TorqueFeedback,
    TorqueLimits,
)
from lab.service_procs import (
    REPO,
    ServiceProcess,
    loopback_bus,
    start_gateway,
    write_gateway_config,
)
from lab.vehicle_peer import Inject, PeerControls, VehiclePeer

pytestmark = pytest.mark.slow

LIVENESS_S = 10.0  # what a loaded 2-core machine may take; the code needs a few cycles
FRAMES = 20  # of each frame the gateway sends, before the first check


@dataclass
class Live:
    service: ServiceProcess
    peer: VehiclePeer

    def reset(self) -> None:
        """Back to healthy traffic; wait until no fault is left in the diagnostics."""
        self.peer.set(**{f: getattr(PeerControls(), f) for f in (
            "asr", "vcu", "inverter_state", "inject", "sna_signal", "dc_voltage_v",
            "actual_offset_nm")})
        diag = self.peer.wait_for(lambda d: d.faults.as_bits() == 0, LIVENESS_S,
                                  GatewayDiagnostics, time.monotonic())
        assert diag is not None, self.service.log_text()


def _start(tmp_path: Path, env: dict[str, str] | None = None) -> tuple[ServiceProcess,
                                                                       VehiclePeer]:
    bus = loopback_bus()
    service = start_gateway(write_gateway_config(tmp_path / "gateway.toml", bus), env=env)
    peer = VehiclePeer(UdpLoopbackBus(channel=bus.channel, port=bus.port)).start()
    return service, peer


def _stop_peer(peer: VehiclePeer) -> None:
    peer.stop()
    peer.bus.shutdown()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    service, peer = _start(tmp_path_factory.mktemp("svc"))
    yield Live(service, peer)
    _stop_peer(peer)
    assert service.stop() == 0, service.log_text()


def test_the_service_starts_and_sends_its_frames_e2e_protected(live: Live) -> None:
    """Ready; commands, feedback, limits and diagnostics arrive; CRC and content valid."""
    t0 = time.monotonic()
    for frame_type in (InverterCommand, TorqueFeedback, TorqueLimits):
        assert live.peer.wait_for(lambda _f: True, LIVENESS_S, frame_type, t0), frame_type
    deadline = time.monotonic() + LIVENESS_S
    while len(live.peer.decoded(TorqueFeedback, t0)) < FRAMES and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(live.peer.decoded(TorqueFeedback, t0)) >= FRAMES
    # A datagram the kernel dropped on a loaded machine shows as a counter step; nothing
    # the gateway sends is ever corrupted or out of range.
    assert all(e.kind is DecodeErrorKind.COUNTER for e in live.peer.errors(t0)), \
        live.peer.errors(t0)
    diag = live.peer.wait_for(lambda d: d.state is GatewayState.NORMAL, LIVENESS_S,
                              GatewayDiagnostics, t0)
    assert diag is not None, live.service.log_text()
    assert live.service.events("gateway.ready")[0]["bus_healthy"] is True


def test_the_service_answers_an_asr_request(live: Live) -> None:
    """TorqueReductionFast 30 % of the 260 Nm reference brings the 100 Nm demand to 78 Nm."""
    live.reset()
    # After a partner loss the command rises back to the demand at the recovery rate; a
    # reduction measured before it is back would include that deficit.
    assert live.peer.wait_for(lambda c: abs(c.torque_command_nm - 100.0) <= 0.5, LIVENESS_S,
                              InverterCommand, time.monotonic())
    t = time.monotonic()
    live.peer.set(asr=AsrRequest(asr_request=True, msr_request=False,
                                 esp_intervention_active=True, torque_reduction_fast_pct=30.0,
                                 torque_reduct_slow_pct=100.0, msr_torque_pct=0.0))
    cmd = live.peer.wait_for(lambda c: abs(c.torque_command_nm - 78.0) <= 0.5, LIVENESS_S,
                             InverterCommand, t)
    assert cmd is not None, live.peer.decoded(InverterCommand, t)[-3:]
    fb = live.peer.wait_for(lambda f: f.intervention_state is InterventionState.REDUCTION
                            and f.asr_ack, LIVENESS_S, TorqueFeedback, t)
    assert fb is not None
    live.reset()
    ended = live.service.wait_event("intervention.end", LIVENESS_S, intervention="asr")
    assert live.service.events("intervention.start")
    # At least the 22 Nm asked for (a partner timed out meanwhile would add its ramp).
    assert ended["peak_reduction_nm"] >= 22.0 - 0.5, ended
    assert ended["duration_s"] > 0.0


def test_the_service_reports_a_lost_inverter(live: Live) -> None:
    """INV_Status stops: fault.raised, its bit, FAULT to the ESP, 0 Nm disabled; then cleared."""
    live.reset()
    t = time.monotonic()
    mark = live.service.line_count()
    live.peer.set(inject={"INV_Status": Inject.DROP})
    live.service.wait_event("fault.raised", LIVENESS_S, after=mark, fault="inverter_lost")
    assert live.peer.wait_for(lambda d: d.faults.inverter_lost, LIVENESS_S,
                              GatewayDiagnostics, t)
    assert live.peer.wait_for(lambda f: f.intervention_state is InterventionState.FAULT,
                              LIVENESS_S, TorqueFeedback, t)
    assert live.peer.wait_for(lambda c: c.torque_command_nm == 0.0 and not c.enable,
                              LIVENESS_S, InverterCommand, t)
    live.reset()
    live.service.wait_fault("inverter_lost", raised=False, timeout_s=LIVENESS_S)


def test_sigterm_stops_cleanly_with_a_safe_final_command(tmp_path: Path) -> None:
    """SIGTERM: READY, watchdog pings, STOPPING=1, a ramp, last command 0 Nm disabled, exit 0."""
    notify_path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(notify_path)
    sock.settimeout(0.05)
    got: list[str] = []
    stop = threading.Event()

    def collect() -> None:
        while not stop.is_set():
            try:
                got.extend(sock.recv(4096).decode().split("\n"))
            except TimeoutError:
                continue

    collector = threading.Thread(target=collect, daemon=True)
    collector.start()
    try:
        service, peer = _start(tmp_path, env={"NOTIFY_SOCKET": notify_path,
                                              "WATCHDOG_USEC": "1000000"})
        try:
            assert peer.wait_for(lambda c: c.torque_command_nm > 90.0, LIVENESS_S,
                                 InverterCommand)
            t = time.monotonic()
            code = service.stop(signal.SIGTERM)
            time.sleep(0.1)  # the last frames on their way to the peer's socket
        finally:
            _stop_peer(peer)
    finally:
        stop.set()
        collector.join()
        sock.close()
    assert code == 0, service.log_text()
    assert {"READY=1", "WATCHDOG=1", "STOPPING=1"} <= set(got)
    cmds = peer.decoded(InverterCommand, t)
    fbs = peer.decoded(TorqueFeedback, t)
    assert cmds[-1][1].torque_command_nm == 0.0
    assert not cmds[-1][1].enable
    assert fbs[-1][1].intervention_state is InterventionState.FAULT
    assert not fbs[-1][1].asr_ack
    torques = [c.torque_command_nm for _, c in cmds]
    # The core caps each step however late a cycle runs: a ramp, never a step to zero.
    assert max(a - b for a, b in itertools.pairwise(torques)) < 20.0
    stopped = service.events("gateway.stopped")
    assert stopped[0]["safe"] is True
    assert stopped[0]["reason"] == "SIGTERM"
    assert "Traceback" not in service.stderr


def _can_unshare_net() -> bool:
    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=10,
                              check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _can_unshare_net(), reason="needs root to create a network namespace")
def test_a_real_loss_of_lo_is_one_bus_fault_and_the_bus_comes_back(tmp_path: Path) -> None:
    """lo taken down under the running service: one bus.down, re-opened with backoff, bus.up."""
    cfg = write_gateway_config(tmp_path / "gateway.toml", loopback_bus(), level="debug")
    proc = subprocess.run(
        ["unshare", "--net", sys.executable, "-m", "lab.netns_bus_loss", "--config",
         str(cfg), "--down-s", "1.0"],
        capture_output=True, text=True, timeout=120, check=False, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    names = [e.get("event") for e in result["events"]]
    assert result["ready"], result["log"]
    assert result["down"], names
    assert result["up"], names
    assert result["code"] == 0, result["log"]
    downs = [e for e in result["events"] if e.get("event") == "bus.down"]
    assert len(downs) == 1
    assert downs[0]["kind"] == "send_failed"
    ups = [e for e in result["events"] if e.get("event") == "bus.up" and e["episode"] == 1]
    assert ups[0]["outage_s"] >= 1.0  # lo was down for a second
    assert ups[0]["attempts"] >= 2  # re-opened at least once while lo was down
