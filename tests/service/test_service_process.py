"""``asr-gateway run`` as a real separate process on the loopback bus (multi-process).

The test process is the peer: it plays the ESP, the VCU and the inverter on the same
udp_loopback group and checks what the service sends. Every row of the core's fault
table is provoked through the running service and must show in its log and on the bus.
"""

from __future__ import annotations

import itertools
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.wire.frames import (
    AsrRequest,
    GatewayDiagnostics,
    InterventionState,
    InverterCommand,
    InverterState,
    TorqueFeedback,
)
from lab.stall_probe import StallProbe
from lab.vehicle_peer import Inject, PeerControls, VehiclePeer
from tests.service.harness import (
    REPO,
    STALL_EXPLAINS_S,
    ServiceProcess,
    assert_faults_only_after_stalls,
    assert_no_unexplained_gaps,
    open_peer_bus,
    unique_udp,
    write_config,
)

pytestmark = pytest.mark.slow

FAULT_TIMEOUT_S = 3.0


@dataclass
class Live:
    service: ServiceProcess
    peer: VehiclePeer

    def reset(self) -> None:
        """Back to healthy traffic and wait until no fault is left in the diagnostics."""
        self.peer.set(**{f: getattr(PeerControls(), f) for f in (
            "asr", "vcu", "inverter_state", "inject", "sna_signal", "dc_voltage_v",
            "actual_offset_nm")})
        t = time.monotonic()
        diag = self.peer.wait_for(lambda d: d.faults == type(d.faults)(), 5.0,
                                  GatewayDiagnostics, t + 0.2)
        # A monitor trip latches until restart, so every later test of this module would
        # fail here too: name it, with the trip's own event, before the whole log.
        trips = self.service.events("monitor.trip")
        assert not trips, f"the monitor tripped (latched): {trips}\n{self.service.log_text()}"
        assert diag is not None, self.service.log_text()


def _start(tmp_path: Path, extra: str = "") -> tuple[ServiceProcess, VehiclePeer]:
    group, port = unique_udp()
    cfg = write_config(tmp_path / "gateway.toml", "udp_loopback", group, port, extra)
    service = ServiceProcess(cfg)
    peer = VehiclePeer(open_peer_bus(group, port)).start()
    service.wait_event("gateway.ready", 15.0)
    return service, peer


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    service, peer = _start(tmp_path_factory.mktemp("svc"))
    yield Live(service, peer)
    peer.stop()
    peer.bus.shutdown()
    assert service.stop() == 0, service.log_text()


def test_cycle_times_and_e2e_through_the_service(live: Live) -> None:
    """Service commands and feedback: E2E valid, 10 ms +- 1 ms, gaps explained by stalls."""
    probe = StallProbe()
    t0 = time.monotonic()
    time.sleep(2.5)
    t1 = time.monotonic()
    stalls = probe.stop() + live.peer.stalls
    fb = [t for t, _ in live.peer.decoded(TorqueFeedback, t0) if t < t1]
    cmd = [t for t, _ in live.peer.decoded(InverterCommand, t0) if t < t1]
    assert live.peer.errors(t0) == []
    assert len(fb) >= 120  # 250 expected; machine stalls are judged by the gap check
    assert abs(statistics.median(b - a for a, b in itertools.pairwise(fb)) - 0.010) <= 0.001
    assert_no_unexplained_gaps(fb, stalls)
    assert_no_unexplained_gaps(cmd, stalls)
    diag = live.peer.decoded(GatewayDiagnostics, t0)
    assert abs(statistics.median(b[0] - a[0] for a, b in itertools.pairwise(diag)) - 0.1) < 0.01
    # From STALL_EXPLAINS_S on: a stall just before t0 is not in the probe's record.
    assert_faults_only_after_stalls(
        [(t, d) for t, d in diag if t0 + STALL_EXPLAINS_S <= t < t1], stalls)


def test_asr_reduction_is_reflected_in_the_torque_command(live: Live) -> None:
    """TorqueReductionFast 30 % of the 260 Nm reference brings the 100 Nm demand to 78 Nm."""
    live.reset()
    # After a partner loss the command rises back to the demand at the recovery rate; a
    # reduction measured before it is back would include that deficit.
    assert live.peer.wait_for(lambda c: abs(c.torque_command_nm - 100.0) <= 0.5, 3.0,
                              InverterCommand, time.monotonic())
    probe = StallProbe()
    t = time.monotonic()
    live.peer.set(asr=AsrRequest(asr_request=True, msr_request=False,
                                 esp_intervention_active=True, torque_reduction_fast_pct=30.0,
                                 torque_reduct_slow_pct=100.0, msr_torque_pct=0.0))
    cmd = live.peer.wait_for(lambda c: abs(c.torque_command_nm - 78.0) <= 0.5, 1.0,
                             InverterCommand, t)
    assert cmd is not None, live.peer.decoded(InverterCommand, t)[-3:]
    fb = live.peer.wait_for(lambda f: f.intervention_state is InterventionState.REDUCTION
                            and f.asr_ack, 1.0, TorqueFeedback, t)
    assert fb is not None
    t_end = time.monotonic()
    live.reset()
    ended = live.service.wait_event("intervention.end", 3.0, intervention="asr")
    stalls = [(s, e) for s, e in probe.stop() + live.peer.stalls if e >= t]
    # 100 - 78 Nm. A host stall during the intervention makes the gateway time a partner
    # out and ramp the command further down; only then may the peak be larger.
    if ended["peak_reduction_nm"] != pytest.approx(22.0, abs=1.0):
        assert ended["peak_reduction_nm"] > 22.0, ended
        assert stalls, ended
    assert 0.0 < ended["duration_s"] < t_end - t + 1.0
    assert live.service.events("intervention.start")


# (fault-table row, message, injection, signal for SNA)
ROWS = [
    ("esp_request_lost", "ASR", Inject.DROP, None),
    ("esp_request_invalid", "ASR", Inject.SNA, "TorqueReductionFast"),
    ("vcu_lost", "VCU_Demand", Inject.DROP, None),
    ("vcu_invalid", "VCU_Demand", Inject.SNA, "DriverTorqueDemand"),
    ("inverter_lost", "INV_Status", Inject.DROP, None),
    ("inverter_invalid", "INV_Status", Inject.SNA, "MotorSpeed"),
    ("inverter_electrical_lost", "INV_Electrical", Inject.DROP, None),
]


@pytest.mark.parametrize(("fault", "message", "inject", "signal_name"), ROWS,
                         ids=[r[0] for r in ROWS])
def test_fault_row_through_the_service(live: Live, fault: str, message: str, inject: Inject,
                                       signal_name: str | None) -> None:
    """Each lost/invalid row: fault.raised in the log, its bit on the bus, cleared after."""
    live.reset()
    t = time.monotonic()
    live.peer.set(inject={message: inject},
                  sna_signal={message: signal_name} if signal_name else {})
    # Raised in the log, and not cleared since. A host stall right after the reset can
    # raise a timeout fault a moment before the injection; it then stays raised.
    live.service.wait_fault(fault, raised=True, timeout_s=FAULT_TIMEOUT_S)
    bit = {"inverter_electrical_lost": "inverter_invalid"}.get(fault, fault)
    diag = live.peer.wait_for(lambda d: getattr(d.faults, bit), 1.0, GatewayDiagnostics, t)
    assert diag is not None
    if fault.startswith("inverter_lost"):
        fb = live.peer.wait_for(lambda f: f.intervention_state is InterventionState.FAULT,
                                1.0, TorqueFeedback, t)
        assert fb is not None
        cmd = live.peer.wait_for(lambda c: c.torque_command_nm == 0.0 and not c.enable, 2.0,
                                 InverterCommand, t)
        assert cmd is not None
    if fault == "vcu_lost":
        cmd = live.peer.wait_for(lambda c: c.torque_command_nm == 0.0, 2.0, InverterCommand, t)
        assert cmd is not None  # driver demand ramped to zero
    if inject is Inject.SNA:
        assert live.service.wait_event("rx.rejected", 1.0, kind="SNA", frame=message)
    live.reset()
    live.service.wait_fault(fault, raised=False, timeout_s=3.0)


@pytest.mark.parametrize(("inject", "kind"), [(Inject.BAD_CRC, "CRC"),
                                              (Inject.BAD_COUNTER, "COUNTER"),
                                              (Inject.BAD_DLC, "DLC")])
def test_e2e_errors_are_counted_then_the_sender_is_lost(live: Live, inject: Inject,
                                                        kind: str) -> None:
    """CRC, counter and DLC errors on ASR: rejected (rate-limited log), counted, then lost."""
    live.reset()
    t = time.monotonic()
    before = live.peer.decoded(GatewayDiagnostics, t - 0.3)[-1][1].rx_error_count
    live.peer.set(inject={"ASR": inject})
    live.service.wait_event("rx.rejected", 2.0, kind=kind, frame="ASR")
    diag = live.peer.wait_for(lambda d: d.faults.esp_request_lost and d.rx_error_count
                              >= before + 5, FAULT_TIMEOUT_S, GatewayDiagnostics, t)
    assert diag is not None, live.service.log_text()
    time.sleep(1.2)  # past the 1 s rate limit: the next report carries the count
    rejected = [e for e in live.service.events("rx.rejected") if e.get("kind") == kind]
    assert any(e.get("suppressed", 0) > 10 for e in rejected)
    live.reset()


def test_inverter_reported_fault(live: Live) -> None:
    """An inverter reporting FAULT: fault inverter_reported, intervention impossible."""
    live.reset()
    t = time.monotonic()
    live.peer.set(inverter_state=InverterState.FAULT)
    live.service.wait_event("fault.raised", FAULT_TIMEOUT_S, fault="inverter_reported")
    fb = live.peer.wait_for(lambda f: f.intervention_state is InterventionState.FAULT, 1.0,
                            TorqueFeedback, t)
    assert fb is not None
    assert live.peer.wait_for(lambda d: d.faults.inverter_reported, 1.0, GatewayDiagnostics, t)
    live.reset()
    live.service.wait_fault("inverter_reported", raised=False, timeout_s=3.0)


def test_voltage_limited(live: Live) -> None:
    """50 V DC link at 1,500 rpm cannot drive the q-current: voltage_limited is reported."""
    live.reset()
    t = time.monotonic()
    live.peer.set(dc_voltage_v=50.0)
    live.service.wait_event("fault.raised", FAULT_TIMEOUT_S, fault="voltage_limited")
    assert live.peer.wait_for(lambda d: d.faults.voltage_limited, 1.0, GatewayDiagnostics, t)
    live.reset()


def test_monitor_trip_latches(tmp_path: Path) -> None:
    """An inverter delivering 40 Nm more than commanded trips the monitor; it stays latched."""
    service, peer = _start(tmp_path)
    try:
        t = time.monotonic()
        peer.set(actual_offset_nm=40.0)
        service.wait_event("monitor.trip", FAULT_TIMEOUT_S)
        service.wait_event("fault.raised", 1.0, fault="monitor_trip")
        assert peer.wait_for(lambda d: d.faults.monitor_trip and d.state.name == "FAULT", 1.0,
                             GatewayDiagnostics, t)
        peer.set(actual_offset_nm=0.0)
        time.sleep(0.5)
        assert peer.decoded(GatewayDiagnostics, time.monotonic() - 0.3)[-1][1].faults.monitor_trip
    finally:
        peer.stop()
        peer.bus.shutdown()
        assert service.stop() == 0


def test_sigterm_clean_stop_with_safe_final_command(tmp_path: Path) -> None:
    """SIGTERM: STOPPING=1, ramp, last command 0 Nm disabled, ESP told no intervention, exit 0."""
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
    group, port = unique_udp()
    cfg = write_config(tmp_path / "gateway.toml", "udp_loopback", group, port)
    service = ServiceProcess(cfg, env={"NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "1000000"})
    peer = VehiclePeer(open_peer_bus(group, port)).start()
    try:
        service.wait_event("gateway.ready", 15.0)
        assert peer.wait_for(lambda c: c.torque_command_nm > 90.0, 2.0, InverterCommand)
        t = time.monotonic()
        code = service.stop(signal.SIGTERM)
        time.sleep(0.1)
    finally:
        peer.stop()
        peer.bus.shutdown()
        stop.set()
        collector.join()
        sock.close()
    assert code == 0, service.log_text()
    assert "READY=1" in got
    assert "STOPPING=1" in got
    assert "WATCHDOG=1" in got
    cmds = peer.decoded(InverterCommand, t)
    fbs = peer.decoded(TorqueFeedback, t)
    assert cmds[-1][1].torque_command_nm == 0.0
    assert not cmds[-1][1].enable
    assert fbs[-1][1].intervention_state is InterventionState.FAULT
    assert not fbs[-1][1].asr_ack
    torques = [c.torque_command_nm for _, c in cmds]
    assert max(a - b for a, b in itertools.pairwise(torques)) < 20.0  # ramped, not stepped
    stopped = service.events("gateway.stopped")
    assert stopped[0]["safe"] is True
    assert stopped[0]["reason"] == "SIGTERM"
    assert "Traceback" not in service.stderr


def test_broken_config_exits_2_with_the_error(tmp_path: Path) -> None:
    """A bad field: exit 2, the config error on stderr naming file and field, no traceback."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[can]\ninterface = "socketcan"\nchannel = "can0"\n\n'
                   '[supervision]\nesp_timeout_cycles = 0\n', encoding="utf-8")
    service = ServiceProcess(cfg)
    code = service.wait(timeout_s=20.0)
    assert code == 2
    assert f"config error in {cfg}" in service.stderr
    assert "supervision.esp_timeout_cycles" in service.stderr
    assert "Traceback" not in service.stderr
    assert service.lines == []


def test_missing_interface_at_start_keeps_running_and_retries(tmp_path: Path) -> None:
    """SocketCAN on a missing interface: one bus.down, retries with backoff, READY, exit 0."""
    cfg = write_config(tmp_path / "gateway.toml", "socketcan", "vcan7", level="debug")
    service = ServiceProcess(cfg)
    try:
        down = service.wait_event("bus.down", 10.0)
        assert down["kind"] == "open_failed"
        assert "vcan7" in down["detail"]
        service.wait_event("gateway.ready", 10.0, bus_healthy=False)
        retries = service.events("bus.retry")
        delays = [e["retry_in_s"] for e in retries]
        assert delays[:4] == [0.1, 0.2, 0.4, 0.8]
        assert len(service.events("bus.down")) == 1
    finally:
        code = service.stop()
    assert code == 0, service.log_text()


def _can_unshare_net() -> bool:
    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=10,
                              check=False).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.skipif(not _can_unshare_net(), reason="needs root to create a network namespace")
def test_bus_loss_in_a_running_service_reopens(tmp_path: Path) -> None:
    """lo taken down under the running service: one bus.down, re-open with backoff, bus.up."""
    group, port = unique_udp()
    cfg = write_config(tmp_path / "gateway.toml", "udp_loopback", group, port, level="debug")
    proc = subprocess.run(
        ["unshare", "--net", sys.executable, "-m", "lab.netns_bus_loss", "--config",
         str(cfg), "--down-s", "1.0"],
        capture_output=True, text=True, timeout=60, check=False, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    names = [e.get("event") for e in result["events"]]
    assert result["ready"], names
    assert result["down"], names
    assert result["up"], names
    assert result["code"] == 0
    downs = [e for e in result["events"] if e.get("event") == "bus.down"]
    assert len(downs) == 1
    assert downs[0]["kind"] == "send_failed"
    ups = [e for e in result["events"] if e.get("event") == "bus.up" and e["episode"] == 1]
    assert ups[0]["outage_s"] >= 1.0
    assert ups[0]["attempts"] >= 2  # re-opened at least once while lo was down
