"""The gateway process publishing to a real mosquitto, checked by a paho-mqtt subscriber.

Each test starts its own broker (``lab.mosquitto``) on a free loopback port, the gateway
(``asr-gateway run``) and its partners (``lab.vehicle_peer``) on a fresh loopback bus.
The waits are liveness bounds for a loaded machine, never requirements on timing: what
is asserted is what arrives, in which order, and that control goes on.
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import jsonschema
import pytest

from gateway.service.telemetry.payloads import SCHEMA_PATH_IN_REPO
from gateway.wire.frames import AsrRequest, GatewayDiagnostics, GatewayState, InverterCommand
from lab.mosquitto import Broker, Pki, SilentBroker, Subscriber, write_credentials
from lab.service_procs import REPO, rss_mb
from lab.vehicle_peer import PeerControls
from tests.integration.mqtt.conftest import LIVENESS_S, Vehicle, mqtt_section, start_vehicle

pytestmark = [pytest.mark.mqtt, pytest.mark.slow]

TOPICS = ("asr-gateway/#",)
VALIDATOR = jsonschema.Draft202012Validator(
    json.loads((REPO / SCHEMA_PATH_IN_REPO).read_text(encoding="utf-8")))
CUT = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                 torque_reduction_fast_pct=25.0, torque_reduct_slow_pct=100.0,
                 msr_torque_pct=0.0)
# Control goes on: this many new commands must arrive within each check (a handful of
# 10 ms cycles on any machine; the bound is liveness, not timing).
COMMANDS_PER_CHECK = 20
# Faults about the partners' frames (timeouts, floods, bad frames) are judged on the
# kernel's receive stamps: the partners' own timing, which the gateway's loop cannot
# change. The peer runs in this process, and on a loaded machine it raises some with or
# without telemetry; that an outage raises none at all is checked exactly, on virtual
# time, in tests/service/test_telemetry_bridge.py. Here: no fault of the gateway's own.
PARTNER_FAULT_SUFFIXES = ("_lost", "_invalid")
RSS_GROWTH_MAX_MB = 8.0  # far above the noise of a steady Python process, far below a leak


def _commands_keep_coming(vehicle: Vehicle) -> None:
    """New GW_InverterCommands arrive, and the gateway says NORMAL in its diagnostics."""
    t = time.monotonic()
    deadline = t + LIVENESS_S
    while len(vehicle.peer.decoded(InverterCommand, t)) < COMMANDS_PER_CHECK:
        assert time.monotonic() < deadline, vehicle.service.log_text()
        time.sleep(0.05)
    diag = vehicle.peer.wait_for(lambda d: d.state is GatewayState.NORMAL, LIVENESS_S,
                                 GatewayDiagnostics, t)
    assert diag is not None, vehicle.service.log_text()


def _intervene(vehicle: Vehicle, times: int) -> None:
    """``times`` ASR interventions, each held until the gateway logged its start and end."""
    for _ in range(times):
        mark = vehicle.service.line_count()
        vehicle.peer.set(asr=CUT)
        vehicle.service.wait_event("intervention.start", LIVENESS_S, after=mark)
        vehicle.peer.set(asr=PeerControls().asr)
        vehicle.service.wait_event("intervention.end", LIVENESS_S, after=mark)


def _wait_count(sub: Subscriber, kind: str, n: int) -> None:
    """Wait until ``n`` messages on ``kind`` have arrived."""
    deadline = time.monotonic() + LIVENESS_S
    while len(sub.on(kind)) < n:
        assert time.monotonic() < deadline, (kind, len(sub.on(kind)))
        time.sleep(0.05)


def _event_seqs(sub: Subscriber) -> list[int]:
    return [m.json()["seq"] for m in sub.on("events")]


def test_messages_arrive_in_order_and_match_the_schema(tmp_path: Path, broker: Broker) -> None:
    """status online (retained), state in seq order at 50 Hz, events, health; all valid."""
    sub = Subscriber(broker.host, broker.port, TOPICS).start()
    vehicle = start_vehicle(tmp_path, mqtt_section(broker.port))
    try:
        _intervene(vehicle, 1)
        assert sub.wait_for("health", lambda m: True, LIVENESS_S) is not None
        assert sub.wait_for("events", lambda m: m.json()["event"] == "intervention.end",
                            LIVENESS_S) is not None
        _wait_count(sub, "state", 50)
    finally:
        assert vehicle.stop() == 0, vehicle.service.log_text()
    offline = sub.wait_for("status", lambda m: m.json()["status"] == "offline", LIVENESS_S)
    sub.stop()
    assert offline is not None
    for m in sub.messages:
        assert m.topic.startswith("asr-gateway/test-car/"), m.topic
        VALIDATOR.validate(m.json())
    status = sub.on("status")
    assert status[0].json()["status"] == "online"
    assert status[0].qos == 1
    states = [m.json()["seq"] for m in sub.on("state")]
    assert states == sorted(set(states)), "state out of order or repeated"
    assert all(m.qos == 0 for m in sub.on("state"))
    idle = PeerControls().asr  # what the peer sends once the intervention has ended
    last_state = sub.on("state")[-1].json()
    assert last_state["asr_request"] is idle.asr_request
    assert last_state["torque_reduction_fast_pct"] == idle.torque_reduction_fast_pct
    events = _event_seqs(sub)
    assert events == list(range(len(events))), events
    ended = next(m.json() for m in sub.on("events") if m.json()["event"] == "intervention.end")
    assert ended["peak_reduction_nm"] > 0.0
    assert ended["duration_s"] > 0.0
    health = sub.on("health")[-1].json()
    assert health["rss_mb"] > 0.0
    assert health["frames_per_s"]["0x0A0"] > 0.0


def test_a_broker_outage_loses_no_event_and_does_not_touch_control(tmp_path: Path) -> None:
    """Broker SIGKILLed and restarted: commands keep coming, no gateway fault, every event."""
    broker = Broker(tmp_path / "broker", persistent=True).start()
    sub = Subscriber(broker.host, broker.port, TOPICS, durable=True).start()
    vehicle = start_vehicle(tmp_path, mqtt_section(broker.port))
    try:
        vehicle.service.wait_event("mqtt.up", LIVENESS_S)
        _intervene(vehicle, 1)
        assert sub.wait_for("events", lambda m: m.json()["event"] == "intervention.end",
                            LIVENESS_S) is not None
        mark = vehicle.service.line_count()
        broker.kill()
        vehicle.service.wait_event("mqtt.down", LIVENESS_S, after=mark)
        _intervene(vehicle, 3)
        _commands_keep_coming(vehicle)
        raised = [e["fault"] for e in vehicle.service.lines[mark:]
                  if e.get("event") == "fault.raised"]
        assert not [f for f in raised if not f.endswith(PARTNER_FAULT_SUFFIXES)], raised
        broker.start()
        vehicle.service.wait_event("mqtt.up", LIVENESS_S, after=mark)
        _commands_keep_coming(vehicle)
        # Every event the log shows since the start, in order, each once.
        logged = [e for e in vehicle.service.lines if e.get("event") in (
            "intervention.start", "intervention.end")]
        deadline = time.monotonic() + LIVENESS_S
        while len({m.json()["seq"] for m in sub.on("events") if m.json()["event"].startswith(
                "intervention.")}) < len(logged) and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        assert vehicle.stop() == 0, vehicle.service.log_text()
        sub.stop()
        broker.stop()
    seqs = _event_seqs(sub)
    assert sorted(set(seqs)) == list(range(max(seqs) + 1)), seqs  # no gap: none lost
    # QoS 1 is at-least-once: an event whose acknowledgement the outage swallowed comes
    # again, with the same seq (consumers drop repeats by seq).
    by_seq = {m.json()["seq"]: m.json()["event"] for m in sub.on("events")}
    names = list(by_seq.values())
    assert names.count("intervention.start") == 4
    assert names.count("intervention.end") == 4
    assert len(vehicle.service.events("mqtt.down")) == 1


def test_tls_with_a_client_certificate_and_a_password_works(tmp_path: Path, pki: Pki) -> None:
    """TLS checked against the test CA, client certificate, username and password."""
    broker = Broker(tmp_path / "broker", pki=pki, require_client_cert=True,
                    users={"gateway": "s3cret", "watcher": "w4tch"}).start()
    creds = write_credentials(tmp_path / "mqtt-credentials", "gateway", "s3cret")
    sub = Subscriber(broker.host, broker.port, TOPICS, ca_file=pki.ca_cert,
                     cert_file=pki.client_cert, key_file=pki.client_key,
                     username="watcher", password="w4tch").start()
    vehicle = start_vehicle(tmp_path, mqtt_section(
        broker.port, ca_file=pki.ca_cert, client_cert_file=pki.client_cert,
        client_key_file=pki.client_key, credentials_file=creds))
    try:
        up = vehicle.service.wait_event("mqtt.up", LIVENESS_S)
        assert up["tls"] is True
        assert sub.wait_for("state", lambda m: True, LIVENESS_S) is not None
    finally:
        assert vehicle.stop() == 0, vehicle.service.log_text()
        sub.stop()
        broker.stop()
    assert "s3cret" not in vehicle.service.log_text()


def test_a_wrong_password_is_one_clear_error_and_control_goes_on(tmp_path: Path) -> None:
    """Refused credentials: one error naming the file, retries at debug, control normal."""
    broker = Broker(tmp_path / "broker", users={"gateway": "right"}).start()
    creds = write_credentials(tmp_path / "mqtt-credentials", "gateway", "Wr0ng-Passw0rd")
    vehicle = start_vehicle(tmp_path, mqtt_section(broker.port, credentials_file=creds),
                            level="debug")
    try:
        down = vehicle.service.wait_event("mqtt.down", LIVENESS_S)
        deadline = time.monotonic() + LIVENESS_S
        while len(vehicle.service.events("mqtt.retry")) < 3:
            assert time.monotonic() < deadline, vehicle.service.log_text()
            time.sleep(0.05)
        _commands_keep_coming(vehicle)
    finally:
        assert vehicle.stop() == 0, vehicle.service.log_text()
        broker.stop()
    assert down["level"] == "error"
    assert "refused the credentials" in down["detail"]
    assert str(creds) in down["detail"]
    assert len(vehicle.service.events("mqtt.down")) == 1
    assert not vehicle.service.events("mqtt.up")
    assert "Wr0ng-Passw0rd" not in json.dumps(vehicle.service.lines)


def test_the_last_will_says_offline_when_the_service_is_killed(tmp_path: Path,
                                                              broker: Broker) -> None:
    """SIGKILL: no goodbye from the gateway; the broker publishes its Last Will, retained."""
    vehicle = start_vehicle(tmp_path, mqtt_section(broker.port))
    try:
        vehicle.service.wait_event("mqtt.up", LIVENESS_S)
        os.kill(vehicle.service.pid, signal.SIGKILL)
        vehicle.service.wait(LIVENESS_S)
    finally:
        vehicle.stop()
    # A subscriber that comes later sees the retained status: the Will replaced "online".
    sub = Subscriber(broker.host, broker.port, TOPICS).start()
    try:
        last = sub.wait_for("status", lambda m: m.retain, LIVENESS_S)
    finally:
        sub.stop()
    assert last is not None
    assert last.json()["status"] == "offline"
    assert "asr-gateway-test-car" in broker.log_text()


def test_a_broker_that_never_answers_neither_hangs_nor_grows_the_service(
        tmp_path: Path) -> None:
    """TCP accepted, no CONNACK ever: attempts time out, memory stays flat, SIGTERM works."""
    with SilentBroker() as silent:
        vehicle = start_vehicle(tmp_path, mqtt_section(
            silent.port, connect_timeout_s=0.5, reconnect_initial_s=0.1,
            reconnect_max_s=0.2), level="debug")
        try:
            vehicle.service.wait_event("mqtt.down", LIVENESS_S)
            _commands_keep_coming(vehicle)
            start_rss = rss_mb(vehicle.service.pid)
            start_attempts = silent.connections
            deadline = time.monotonic() + 4 * LIVENESS_S
            while silent.connections < start_attempts + 20:
                assert time.monotonic() < deadline, vehicle.service.log_text()
                time.sleep(0.1)
            _commands_keep_coming(vehicle)
            grown = rss_mb(vehicle.service.pid) - start_rss
            fds = len(list(Path(f"/proc/{vehicle.service.pid}/fd").iterdir()))
        finally:
            assert vehicle.stop() == 0, vehicle.service.log_text()
    assert grown < RSS_GROWTH_MAX_MB, grown
    assert fds < 64, fds  # one broker socket at a time, not one per attempt
    assert "accepted no connection within 0.5 s" in vehicle.service.events("mqtt.down")[0][
        "detail"]
    assert not vehicle.service.events("mqtt.up")
