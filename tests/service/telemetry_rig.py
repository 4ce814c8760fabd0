"""The bridge with MQTT telemetry on virtual time, against an in-process fake broker.

:class:`FakeBroker` stands in for aiomqtt's client: connecting fails while it is down,
a publish on a connection the broker has lost raises as aiomqtt does, and every
accepted message is recorded with its virtual time. The real bridge, feed and publisher
run on a :class:`~tests.service.virtual_time.VirtualTimeLoop`, so backoff delays and
rates are exact.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Any

import aiomqtt

from gateway.config import CanConfig, GatewayConfig, MqttConfig
from gateway.service.telemetry.publisher import ClientSession
from tests.service.virtual_rig import Rig, running_rig
from tests.service.virtual_time import VirtualClock


@dataclass(frozen=True)
class Published:
    """One message the fake broker accepted."""

    t_s: float
    topic: str
    payload: dict[str, Any]
    qos: int
    retain: bool


@dataclass
class FakeBroker:
    """What the publisher's client sessions talk to (see the module notes)."""

    clock: VirtualClock
    up: bool = True
    refuse: BaseException | None = None  # raised by every connect while set
    attempts: list[float] = field(default_factory=list)
    messages: list[Published] = field(default_factory=list)
    wills: list[bytes] = field(default_factory=list)
    generation: int = 0

    def kill(self) -> None:
        """The broker goes away: connections break, connects fail."""
        self.up = False
        self.generation += 1

    def restart(self) -> None:
        """The broker is back."""
        self.up = True

    def on(self, kind: str) -> list[Published]:
        """Messages on the topic ending in ``/kind``."""
        return [m for m in self.messages if m.topic.endswith(f"/{kind}")]

    def factory(self, cfg: MqttConfig, will: bytes) -> ClientSession:
        """A client factory for :func:`build_bridge`."""
        self.wills.append(will)
        return _FakeSession(self)


class _FakeSession:
    def __init__(self, broker: FakeBroker) -> None:
        self.broker = broker
        self.generation = -1

    async def __aenter__(self) -> _FakeSession:
        b = self.broker
        b.attempts.append(b.clock.now())
        await asyncio.sleep(0)
        if b.refuse is not None:
            raise b.refuse
        if not b.up:
            msg = "[Errno 111] Connection refused"
            raise aiomqtt.MqttError(msg)
        self.generation = b.generation
        return self

    async def __aexit__(self, *exc: object) -> None:
        await asyncio.sleep(0)

    async def publish(self, topic: str, payload: bytes, qos: int, retain: bool,
                      *, timeout: float) -> None:  # noqa: ASYNC109
        b = self.broker
        await asyncio.sleep(0)
        if not b.up or self.generation != b.generation:
            raise aiomqtt.MqttCodeError(4, "Could not publish message")
        b.messages.append(Published(b.clock.now(), topic, json.loads(payload), qos, retain))


def telemetry_config(**mqtt: Any) -> GatewayConfig:
    """The rig's configuration with telemetry enabled (``mqtt`` overrides fields)."""
    fields: dict[str, Any] = {"enabled": True, "state_rate_hz": 50.0,
                              "reconnect_initial_s": 0.5, "reconnect_max_s": 4.0}
    fields.update(mqtt)
    return GatewayConfig(can=CanConfig(interface="virtual", channel="virtual-telemetry"),
                         mqtt=MqttConfig(**fields))


@contextlib.asynccontextmanager
async def telemetry_rig(clock: VirtualClock, broker: FakeBroker, cfg: GatewayConfig,
                        *, warm_up_s: float = 0.5) -> AsyncIterator[Rig]:
    """The bridge of ``cfg`` publishing to ``broker``, partners sent until NORMAL."""
    async with running_rig(clock, warm_up_s=warm_up_s, cfg=cfg,
                           mqtt_client_factory=broker.factory) as rig:
        yield rig
