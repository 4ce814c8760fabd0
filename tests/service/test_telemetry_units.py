"""The telemetry's pure parts: schema file, payloads, queue, backoff, pacer, feed, credentials."""

from __future__ import annotations

import itertools
import json
import math
import stat
from pathlib import Path

import aiomqtt
import jsonschema
import pytest
from aiomqtt.exceptions import MqttCodeError, MqttConnectError
from pydantic import ValidationError

from gateway.config import GatewayConfig, MqttConfig, YscConfig
from gateway.core.events import CoreEvent, EventKind
from gateway.core.ysc.generic import GenericYsc
from gateway.core.ysc.lqr_design import design_gain_table
from gateway.node import GatewayNode
from gateway.service.telemetry import encode
from gateway.service.telemetry.credentials import (
    CredentialsError,
    permission_problem,
    read_credentials,
)
from gateway.service.telemetry.feed import (
    SAMPLE_QUEUE_MAX,
    HealthCounters,
    RatePacer,
    StateSample,
    TelemetryFeed,
)
from gateway.service.telemetry.payloads import (
    PAYLOADS,
    SCHEMA_PATH_IN_REPO,
    Topic,
    schema_text,
    topic,
)
from gateway.service.telemetry.publisher import describe_failure
from gateway.service.telemetry.queueing import DropOldestQueue, JitteredBackoff
from gateway.wire.frames import AsrRequest

REPO = Path(__file__).resolve().parents[2]
COUNTERS = HealthCounters(cycles=1, cycle_overruns=0, cycles_skipped=0, bus_up=True,
                          bus_episodes=0, bus_error_frames=0, rx_frames=0, rx_errors=0,
                          rx_dropped=0)


def _validator() -> jsonschema.Draft202012Validator:
    schema = json.loads((REPO / SCHEMA_PATH_IN_REPO).read_text(encoding="utf-8"))
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _output() -> object:
    node = GatewayNode(GatewayConfig())
    return node.cycle(1.0, 0).output


# --- schema -------------------------------------------------------------------------


def test_the_committed_schema_matches_the_models() -> None:
    """docs/telemetry.schema.json is what the models generate (regenerate it if not)."""
    committed = (REPO / SCHEMA_PATH_IN_REPO).read_text(encoding="utf-8")
    assert committed == schema_text(), (
        f"{SCHEMA_PATH_IN_REPO} is stale: python -m gateway.service.telemetry.payloads "
        f"> {SCHEMA_PATH_IN_REPO}")


def test_every_payload_kind_validates_against_the_committed_schema() -> None:
    """One encoded payload of each topic fits the schema; a wrong one does not."""
    validator = _validator()
    out = _output()
    assert out is not None
    state = json.loads(encode.state_json("car-7", StateSample(3, 1.0, 1.7e9, out)))  # type: ignore[arg-type]
    validator.validate(state)
    validator.validate(json.loads(encode.status_json("car-7", "online", 50.0)))
    feed = TelemetryFeed(MqttConfig(enabled=True), frozenset({0x0A0}))
    feed.connected = True
    feed.on_event(CoreEvent(EventKind.INTERVENTION_ENDED, 2.0, "asr", peak_nm=22.5,
                            duration_s=0.25), 0, 1.7e9)
    event = json.loads(encode.event_json("car-7", feed.events.pop()))
    validator.validate(event)
    assert event["peak_reduction_nm"] == 22.5
    assert event["peak_yaw_moment_nm"] is None
    feed.on_event(CoreEvent(EventKind.INTERVENTION_ENDED, 3.0, "ysc", peak_nm=4100.0,
                            duration_s=0.4, detail="braked FR"), 0, 1.7e9)
    ysc_event = json.loads(encode.event_json("car-7", feed.events.pop()))
    validator.validate(ysc_event)
    assert ysc_event["peak_yaw_moment_nm"] == 4100.0
    assert ysc_event["peak_reduction_nm"] is None
    assert ysc_event["peak_increase_nm"] is None
    feed.on_cycle(out, 0.0, 0.0, 1.7e9)  # type: ignore[arg-type]
    assert feed.on_cycle(out, 1.0, 1.0, 1.7e9)  # type: ignore[arg-type]
    feed.health(COUNTERS, 1.0, 1.7e9)
    health = next(s for s in (feed.samples.pop() for _ in range(len(feed.samples)))
              if not isinstance(s, StateSample))
    validator.validate(json.loads(encode.health_json("car-7", health, 12.5)))
    state["schema_version"] = 2
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(state)
    del state["schema_version"]
    state["torque_command_nm"] = "100"
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(state)


def test_topics_follow_prefix_vehicle_kind() -> None:
    """<prefix>/<vehicle_id>/{status,state,events,health}, one model per topic."""
    assert [topic("fleet/a", "car-7", k) for k in Topic] == [
        "fleet/a/car-7/status", "fleet/a/car-7/state", "fleet/a/car-7/events",
        "fleet/a/car-7/health"]
    assert set(PAYLOADS) == set(Topic)


def test_state_payload_maps_unbounded_limits_to_null() -> None:
    """No ASR ceiling (+inf) and no MSR floor (-inf) are null, not invalid JSON."""
    out = _output()
    payload = json.loads(encode.state_json("v", StateSample(0, 1.0, 1.0, out)))  # type: ignore[arg-type]
    assert payload["asr_limit_nm"] is None
    assert payload["msr_floor_nm"] is None
    assert payload["gateway_state"] == "INIT"
    assert payload["faults"]  # nothing received yet: partners lost


def test_state_payload_carries_the_esps_latest_request() -> None:
    """The ESP's request as it sent it, beside the ceiling it set; null before the first."""
    out = _output()
    request = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                         torque_reduction_fast_pct=30.0, torque_reduct_slow_pct=45.0,
                         msr_torque_pct=0.0)
    payload = json.loads(encode.state_json("v", StateSample(0, 1.0, 1.0, out, request)))  # type: ignore[arg-type]
    assert (payload["asr_request"], payload["msr_request"]) == (True, False)
    assert payload["torque_reduction_fast_pct"] == 30.0
    assert payload["torque_reduct_slow_pct"] == 45.0
    assert payload["msr_torque_pct"] == 0.0
    _validator().validate(payload)
    none = json.loads(encode.state_json("v", StateSample(0, 1.0, 1.0, out)))  # type: ignore[arg-type]
    assert none["asr_request"] is None
    assert none["torque_reduct_slow_pct"] is None


# --- queue, backoff, pacer -------------------------------------------------------------


def test_drop_oldest_queue_keeps_the_newest_and_counts_drops() -> None:
    """Five pushes into three places: 2, 3, 4 remain in order, two drops counted."""
    q: DropOldestQueue[int] = DropOldestQueue(3)
    for i in range(5):
        q.push(i)
    assert q.dropped == 2
    assert [q.pop() for _ in range(len(q))] == [2, 3, 4]
    q.push(9)
    assert q.clear() == 1
    assert q.dropped == 2
    with pytest.raises(ValueError, match="at least 1"):
        DropOldestQueue(0)


def test_backoff_doubles_to_the_ceiling_with_jitter_below_it() -> None:
    """Ceilings 0.5, 1, 2, 4, 4; the draw lies in [0.75 b, b]; reset starts over."""
    draws: list[tuple[float, float]] = []

    def top(a: float, b: float) -> float:
        draws.append((a, b))
        return b

    backoff = JitteredBackoff(0.5, 4.0, uniform=top)
    assert [backoff.next_delay_s() for _ in range(5)] == [0.5, 1.0, 2.0, 4.0, 4.0]
    assert all(a == pytest.approx(0.75 * b) for a, b in draws)
    backoff.reset()
    assert backoff.next_delay_s() == 0.5
    low = JitteredBackoff(1.0, 8.0, uniform=lambda a, _b: a)
    assert [low.next_delay_s() for _ in range(3)] == [0.75, 1.5, 3.0]
    with pytest.raises(ValueError, match="initial_s <= max_s"):
        JitteredBackoff(2.0, 1.0)


def test_pacer_at_50_hz_fires_every_second_10_ms_cycle_despite_float_sums() -> None:
    """1000 cycles accumulated as floats: exactly 500 samples, evenly spaced."""
    pacer = RatePacer(1.0 / 50.0)
    t = 0.0
    fired = []
    for i in range(1000):
        if pacer.due(t):
            fired.append(i)
        t += 0.01
    assert len(fired) == 500
    assert {b - a for a, b in itertools.pairwise(fired)} == {2}


def test_pacer_after_a_stall_fires_once_and_restarts_its_grid() -> None:
    """A 1 s stall gives one sample, not a burst of the 50 missed ones."""
    pacer = RatePacer(0.02)
    assert pacer.due(0.0)
    assert not pacer.due(0.01)
    assert pacer.due(1.0)
    assert not pacer.due(1.01)
    assert pacer.due(1.02)


# --- feed -------------------------------------------------------------------------------


def test_feed_counts_samples_taken_while_disconnected_as_dropped() -> None:
    """No broker: nothing is queued, every due sample is counted; events still wait."""
    feed = TelemetryFeed(MqttConfig(enabled=True, state_rate_hz=50.0))
    out = _output()
    for i in range(100):
        feed.on_cycle(out, i * 0.01, i * 0.01, 0.0)  # type: ignore[arg-type]
    assert len(feed.samples) == 0
    assert feed.dropped_samples == 50
    feed.on_event(CoreEvent(EventKind.FAULT_RAISED, 0.5, "vcu_lost"), 0, 0.0)
    assert len(feed.events) == 1


def test_feed_bounds_samples_and_events_and_wakes_the_publisher() -> None:
    """A publisher that does not take: 16 samples kept, the rest dropped; events bounded."""
    feed = TelemetryFeed(MqttConfig(enabled=True, state_rate_hz=50.0, event_queue_max=5))
    wakes = []
    feed.wake = lambda: wakes.append(1)
    feed.connected = True
    out = _output()
    for i in range(100):
        feed.on_cycle(out, i * 0.01, i * 0.01, 0.0)  # type: ignore[arg-type]
    assert len(feed.samples) == SAMPLE_QUEUE_MAX
    assert feed.dropped_samples == 50 - SAMPLE_QUEUE_MAX
    for i in range(8):
        feed.on_event(CoreEvent(EventKind.FAULT_RAISED, float(i), f"f{i}"), 0, 0.0)
    assert [feed.events.pop().event.name for _ in range(5)] == ["f3", "f4", "f5", "f6", "f7"]
    assert feed.dropped_events == 3
    assert len(wakes) == 50 + 8


def test_feed_health_reports_rates_and_cycle_periods_of_its_interval() -> None:
    """Frames per id per second over the interval; max and mean wake-up period in ms."""
    feed = TelemetryFeed(MqttConfig(enabled=True), frozenset({0x0A0, 0x110}))
    feed.connected = True
    out = _output()
    due = []
    wake = 0.0
    for i in range(101):
        wake = i * 0.01 + (0.004 if i == 50 else 0.0)  # one late wake-up
        for _ in range(2):
            feed.on_frame(0x0A0)
        feed.on_frame(0x7FF)  # not an accepted id: not counted
        due.append(feed.on_cycle(out, i * 0.01, wake, 0.0))  # type: ignore[arg-type]
    assert due.count(True) == 1
    feed.health(COUNTERS, 1.0, 0.0)
    health = feed.samples._items[-1]
    assert not isinstance(health, StateSample)
    assert health.frames_per_s == {0x0A0: pytest.approx(202.0), 0x110: 0.0}
    assert health.cycle_period_max_ms == pytest.approx(14.0)
    assert health.cycle_period_mean_ms == pytest.approx(10.0)
    assert health.interval_s == pytest.approx(1.0)


# --- credentials and failures --------------------------------------------------------------


def test_credentials_are_read_from_two_lines_and_kept_out_of_repr(tmp_path: Path) -> None:
    """Username on line 1, password on line 2; repr hides the password."""
    path = tmp_path / "creds"
    path.write_text("gateway\ns3cret pass\n", encoding="utf-8")
    path.chmod(0o600)
    creds = read_credentials(path)
    assert (creds.username, creds.password) == ("gateway", "s3cret pass")
    assert "s3cret" not in repr(creds)


@pytest.mark.parametrize(("content", "mode", "message"), [
    ("u\np\n", 0o644, "mode 0644 lets every user read"),
    ("u\np\n", 0o602, "mode 0602"),
    ("u\n", 0o600, "line 2: the password is missing"),
    ("\np\n", 0o600, "line 1: the username is missing"),
    ("u\np\nmore\n", 0o600, "line 3: unexpected content"),
])
def test_bad_credentials_files_are_refused_naming_file_and_line(
        tmp_path: Path, content: str, mode: int, message: str) -> None:
    """World-readable or -writable, a missing line, extra content: a clear error."""
    path = tmp_path / "creds"
    path.write_text(content, encoding="utf-8")
    path.chmod(mode)
    with pytest.raises(CredentialsError, match=message) as info:
        read_credentials(path)
    assert str(path) in str(info.value)
    assert "mqtt.credentials_file" in str(info.value)


def test_a_missing_credentials_file_says_so(tmp_path: Path) -> None:
    """A path that does not exist: cannot read, with the reason."""
    with pytest.raises(CredentialsError, match=r"cannot read .*No such file"):
        read_credentials(tmp_path / "nope")
    assert permission_problem(tmp_path) == f"{tmp_path}: not a regular file"
    assert stat.S_ISDIR(tmp_path.stat().st_mode)


def test_failures_are_described_with_the_setting_to_check() -> None:
    """Refused credentials and TLS are errors naming the setting; unreachable a warning."""
    cfg = MqttConfig(enabled=True, credentials_file="/etc/c")
    level, text = describe_failure(MqttConnectError(5), cfg)
    assert level == "error"
    assert "refused the credentials" in text
    assert "/etc/c" in text
    level, text = describe_failure(MqttCodeError(7, "Unexpected disconnection"), cfg)
    assert level == "warning"
    assert "127.0.0.1:1883" in text
    level, text = describe_failure(
        aiomqtt.MqttError("[SSL: CERTIFICATE_VERIFY_FAILED] failed"), cfg)
    assert level == "error"
    assert "mqtt.ca_file" in text


# --- configuration -----------------------------------------------------------------------


@pytest.mark.parametrize(("fields", "message"), [
    ({"vehicle_id": "car/7"}, "one topic level"),
    ({"vehicle_id": "car+"}, "one topic level"),
    ({"vehicle_id": " "}, "one topic level"),
    ({"state_rate_hz": 51.0}, "less than or equal to 50"),
    ({"state_rate_hz": 0.5}, "greater than or equal to 1"),
    ({"client_cert_file": "c.pem", "ca_file": "ca.pem"}, "client_key_file"),
    ({"client_cert_file": "c.pem", "client_key_file": "k.pem"}, "a client certificate needs"),
    ({"reconnect_initial_s": 5.0, "reconnect_max_s": 1.0}, "must not be below"),
    ({"event_queue_max": 0}, "greater than or equal to 1"),
])
def test_mqtt_config_refuses_inconsistent_settings(fields: dict[str, object],
                                                   message: str) -> None:
    """Topic levels, the 1-50 Hz rate, TLS file pairs and the backoff order are checked."""
    with pytest.raises(ValidationError, match=message):
        MqttConfig(**fields)  # type: ignore[arg-type]


def test_mqtt_defaults_are_a_safe_lab_setup() -> None:
    """Disabled, plain TCP to loopback, 10 Hz state, bounded queue and backoff."""
    q = MqttConfig()
    assert not q.enabled
    assert (q.host, q.port, q.ca_file, q.credentials_file) == ("127.0.0.1", 1883, "", "")
    assert 1.0 <= q.state_rate_hz <= 50.0
    assert q.reconnect_initial_s <= q.reconnect_max_s
    assert math.isfinite(q.connect_timeout_s)


def test_state_carries_the_generic_yaw_controller_in_that_mode_only() -> None:
    """ysc_active, the yaw moment and the brake request torques; null in the default mode."""
    validator = _validator()
    out = _output()
    plain = json.loads(encode.state_json("car-7", StateSample(1, 1.0, 1.7e9, out)))  # type: ignore[arg-type]
    validator.validate(plain)
    assert plain["ysc_active"] is None
    assert plain["brake_request_nm"] is None
    ysc_cfg = YscConfig(mode="generic", gain_table_file="gains.json")
    ysc = GenericYsc(GatewayConfig(ysc=ysc_cfg), design_gain_table(ysc_cfg), {
        "ESP_WheelSpeeds": 0.01, "ESP_Dynamics": 0.01, "ESP_Steering": 0.01})
    lost = ysc.step(1.0, 100.0)  # nothing received: the service is withdrawn
    sample = StateSample(2, 1.0, 1.7e9, out, ysc=lost)  # type: ignore[arg-type]
    state = json.loads(encode.state_json("car-7", sample))
    validator.validate(state)
    assert state["ysc_active"] is False
    assert state["ysc_yaw_moment_nm"] is None
    assert state["brake_request_nm"] == [0.0, 0.0, 0.0, 0.0]
