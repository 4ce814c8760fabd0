"""Telemetry in the bridge on virtual time: rates, outages, backoff, and control unaffected.

The real bridge, feed and publisher against :class:`~tests.service.telemetry_rig.FakeBroker`
(see there). Every time is virtual, so rates and backoff delays are checked exactly; the
real broker is in ``tests/integration/mqtt``.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import jsonschema
import pytest
from aiomqtt.exceptions import MqttConnectError

from gateway.service import events as ev
from gateway.service.telemetry import publisher as pub
from gateway.service.telemetry.payloads import SCHEMA_PATH_IN_REPO
from gateway.wire.frames import AsrRequest, InverterCommand
from tests.service.telemetry_rig import FakeBroker, telemetry_config, telemetry_rig
from tests.service.virtual_rig import NO_REQUEST, PERIOD_S, Rig
from tests.service.virtual_time import VirtualClock, run

REPO = Path(__file__).resolve().parents[2]
SCHEMA = jsonschema.Draft202012Validator(
    json.loads((REPO / SCHEMA_PATH_IN_REPO).read_text(encoding="utf-8")))
CUT = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                 torque_reduction_fast_pct=25.0, torque_reduct_slow_pct=100.0,
                 msr_torque_pct=0.0)


def _commands_every_cycle(rig: Rig, since_s: float, until_s: float) -> None:
    """The gateway sent a command in every 10 ms cycle of [since_s, until_s)."""
    times = [t for t, _ in rig.sent(InverterCommand, since_s) if t < until_s]
    cycles = round((until_s - since_s) / PERIOD_S)
    assert len(times) >= cycles - 1, (len(times), cycles)
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert max(gaps) <= PERIOD_S + 1e-6, max(gaps)


async def _interventions(rig: Rig, n: int) -> None:
    """``n`` ASR interventions of 0.3 s with 0.5 s between them (two events each)."""
    for _ in range(n):
        rig.asr = CUT
        await rig.run_partners(0.3)
        rig.asr = NO_REQUEST
        await rig.run_partners(0.5)


def test_state_health_and_status_flow_at_their_rates() -> None:
    """50 Hz state, 1 Hz health, status online retained QoS 1; every payload fits the schema."""
    clock = VirtualClock()
    broker = FakeBroker(clock)

    async def main() -> None:
        async with telemetry_rig(clock, broker, telemetry_config()) as rig:
            t0 = clock.now()
            await rig.run_partners(2.0)
            states = [m for m in broker.on("state") if m.t_s >= t0]
            # 2 s at 50 Hz: 100 samples, one either side by where the window cuts the grid.
            assert 99 <= len(states) <= 101, len(states)
            seqs = [m.payload["seq"] for m in broker.on("state")]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
            assert all(m.qos == 0 and not m.retain for m in states)
            health = [m for m in broker.on("health") if m.t_s >= t0]
            assert len(health) in {2, 3}
            assert all(h.payload["frames_per_s"]["0x0A0"] == pytest.approx(100.0, rel=0.05)
                       for h in health[1:])
            status = broker.on("status")
            assert status[0].payload["status"] == "online"
            assert status[0].qos == 1
            assert status[0].retain
            for m in broker.messages:
                SCHEMA.validate(m.payload)
        assert broker.on("status")[-1].payload["status"] == "offline"
        assert broker.on("status")[-1].retain
        assert broker.wills[0]
        assert b'"offline"' in broker.wills[0]

    run(clock, main())


def test_a_broker_outage_loses_no_event_and_does_not_touch_control() -> None:
    """Broker killed for 6 s: commands every cycle, no fault raised, then every event in order."""
    clock = VirtualClock()
    broker = FakeBroker(clock)

    async def main() -> None:
        async with telemetry_rig(clock, broker, telemetry_config()) as rig:
            await rig.run_partners(1.0)
            before = len(broker.on("events"))
            faults_before = len(rig.events("fault.raised"))
            broker.kill()
            down_s = clock.now()
            await _interventions(rig, 3)
            await rig.run_partners(6.0 - (clock.now() - down_s))
            up_s = clock.now()
            _commands_every_cycle(rig, down_s, up_s)
            assert len(rig.events("fault.raised")) == faults_before
            assert len(rig.events("intervention.start")) >= 3
            assert len(broker.on("events")) == before  # nothing got through meanwhile
            broker.restart()
            await rig.run_partners(5.0)  # beyond the 4 s backoff ceiling
            events = broker.on("events")
            seqs = [m.payload["seq"] for m in events]
            assert seqs == list(range(len(seqs))), seqs
            during = events[before:]
            assert [m.payload["event"] for m in during].count("intervention.start") == 3
            assert [m.payload["event"] for m in during].count("intervention.end") == 3
            ended = [m.payload for m in during if m.payload["event"] == "intervention.end"]
            assert all(e["peak_reduction_nm"] > 0.0 and e["duration_s"] > 0.0 for e in ended)
            assert all(m.t_s >= up_s for m in during)
            assert len(rig.events(ev.MQTT_DOWN)) == 1
            assert len(rig.events(ev.MQTT_UP)) == 2
            assert rig.events(ev.MQTT_UP)[-1]["outage_s"] > 0.0
            statuses = [m.payload["status"] for m in broker.on("status")]
            assert statuses == ["online", "online"]

    run(clock, main())


def test_reconnects_back_off_exponentially_with_jitter() -> None:
    """Broker down from the start: attempts spaced [0.75 b, b], b = 0.5, 1, 2, 4, 4 ... s."""
    clock = VirtualClock()
    broker = FakeBroker(clock, up=False)

    async def main() -> None:
        async with telemetry_rig(clock, broker, telemetry_config()) as rig:
            t0 = clock.now()
            await rig.run_partners(20.0)
            _commands_every_cycle(rig, t0, clock.now())
            gaps = [b - a for a, b in zip(broker.attempts, broker.attempts[1:], strict=False)]
            assert len(gaps) >= 5
            for i, gap in enumerate(gaps):
                ceiling = min(4.0, 0.5 * 2.0 ** i)
                assert 0.75 * ceiling - 1e-6 <= gap <= ceiling + 2 * PERIOD_S, (i, gaps)
            # One warning for the outage; the attempts after it are debug lines.
            assert len(rig.events(ev.MQTT_DOWN)) == 1
            assert len(rig.events(ev.MQTT_RETRY)) == len(broker.attempts) - 1
            assert rig.events(ev.MQTT_DOWN)[0]["log_level"] == "warning"

    run(clock, main())


def test_events_beyond_the_bound_drop_the_oldest_and_are_counted() -> None:
    """event_queue_max = 4 and 12 events in an outage: the 4 newest are published, 8 counted."""
    clock = VirtualClock()
    broker = FakeBroker(clock)
    cfg = telemetry_config(event_queue_max=4, reconnect_max_s=1.0)

    async def main() -> None:
        async with telemetry_rig(clock, broker, cfg) as rig:
            await rig.run_partners(1.0)
            before = len(broker.on("events"))
            broker.kill()
            mark = len(rig.logs)
            await _interventions(rig, 3)
            emitted = [e for e in rig.logs[mark:] if e.get("event") in (
                "intervention.start", "intervention.end", "intervention.state")]
            assert len(emitted) > 4
            broker.restart()
            await rig.run_partners(3.0)
            during = broker.on("events")[before:]
            assert len(during) == 4
            seqs = [m.payload["seq"] for m in during]
            assert seqs == sorted(seqs)
            assert seqs[-1] - seqs[0] == 3
            health = broker.on("health")[-1].payload
            assert health["telemetry_dropped_events"] == len(emitted) - 4

    run(clock, main())


def test_a_publisher_defect_never_ends_the_other_tasks() -> None:
    """A client factory that raises a bug, then a publisher whose loop itself fails."""
    clock = VirtualClock()
    broker = FakeBroker(clock, refuse=RuntimeError("a bug in the client"))

    async def main() -> None:
        async with telemetry_rig(clock, broker, telemetry_config()) as rig:
            t0 = clock.now()
            await rig.run_partners(3.0)
            _commands_every_cycle(rig, t0, clock.now())
            down = rig.events(ev.MQTT_DOWN)
            assert len(down) == 1
            assert down[0]["log_level"] == "error"
            assert "RuntimeError" in down[0]["detail"]
            assert rig.task is not None
            assert not rig.task.done()

    run(clock, main())

    clock = VirtualClock()
    broker = FakeBroker(clock)

    async def failing_loop(self: pub.MqttPublisher) -> None:
        await self._sleep(0.2)
        msg = "a defect outside the reconnect loop"
        raise RuntimeError(msg)

    async def main2() -> None:
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(pub.MqttPublisher, "_run", failing_loop)
            async with telemetry_rig(clock, broker, telemetry_config()) as rig:
                t0 = clock.now()
                await rig.run_partners(2.0)
                _commands_every_cycle(rig, t0, clock.now())
                assert len(rig.events(ev.TELEMETRY_FAILED)) == 1
        assert rig.bridge.stopped_cleanly

    run(clock, main2())


def test_a_wrong_password_is_one_clear_error_per_outage() -> None:
    """CONNACK 'bad username or password': one error naming the credentials file."""
    clock = VirtualClock()
    refused = MqttConnectError(4)
    broker = FakeBroker(clock, refuse=refused)
    cfg = telemetry_config(credentials_file="/etc/asr-gateway/mqtt-credentials")

    async def main() -> None:
        async with telemetry_rig(clock, broker, cfg) as rig:
            t0 = clock.now()
            await rig.run_partners(10.0)
            _commands_every_cycle(rig, t0, clock.now())
            down = rig.events(ev.MQTT_DOWN)
            assert len(down) == 1
            assert down[0]["log_level"] == "error"
            assert "refused the credentials" in down[0]["detail"]
            assert "/etc/asr-gateway/mqtt-credentials" in down[0]["detail"]
            assert len(broker.attempts) >= 4
            # The password is fixed: up; then wrong again: a new outage, a new error.
            broker.refuse = None
            await rig.run_partners(5.0)
            assert len(rig.events(ev.MQTT_UP)) == 1
            broker.kill()
            broker.refuse = refused
            broker.restart()
            await rig.run_partners(5.0)
            assert len(rig.events(ev.MQTT_DOWN)) == 2

    run(clock, main())


def test_core_events_reach_the_events_topic_with_their_fields() -> None:
    """An ASR intervention's start and end; the end has its peak reduction and duration."""
    clock = VirtualClock()
    broker = FakeBroker(clock)

    async def main() -> None:
        async with telemetry_rig(clock, broker, telemetry_config()) as rig:
            before = len(broker.on("events"))
            await _interventions(rig, 1)
            await rig.run_partners(0.2)
            names = [m.payload["event"] for m in broker.on("events")[before:]]
            assert names.count("intervention.start") == 1
            end = next(m.payload for m in broker.on("events")[before:]
                       if m.payload["event"] == "intervention.end")
            logged = rig.events("intervention.end")[-1]
            assert end["peak_reduction_nm"] == pytest.approx(logged["peak_reduction_nm"], abs=0.01)
            assert end["duration_s"] == pytest.approx(logged["duration_s"], abs=0.001)
            assert end["name"] == "asr"
            assert end["peak_increase_nm"] is None
            assert all(m.qos == 1 for m in broker.on("events"))

    run(clock, main())
