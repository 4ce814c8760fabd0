"""The MQTT publisher: its own task, reconnecting with jittered backoff, never raising.

:class:`MqttPublisher` takes what the :class:`~gateway.service.telemetry.feed.TelemetryFeed`
queued and publishes it with aiomqtt. The control loop never waits for it: the feed's
queues are bounded and drop the oldest entry, and this task is the only one that awaits
the broker. Its :meth:`MqttPublisher.run` catches every failure (the broker, TLS, the
credentials file, a bug in an encoder), logs it once per outage and tries again after a
jittered exponential backoff, so the publisher cannot end the service's other tasks.

Per connection: the Last Will (``status`` = offline, retained, QoS 1) is registered in
CONNECT; ``status`` = online (retained, QoS 1) follows, then the events that waited
(QoS 1, oldest first; an event leaves the queue only once the broker acknowledged it),
then the samples (state and health, QoS 0). The gateway subscribes to nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
import ssl
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import aiomqtt

from gateway.config import MqttConfig
from gateway.service.events import (
    MQTT_CLOSED,
    MQTT_DOWN,
    MQTT_RETRY,
    MQTT_UP,
    TELEMETRY_ENCODE_FAILED,
    TELEMETRY_FAILED,
    EventLog,
)
from gateway.service.telemetry import encode
from gateway.service.telemetry.credentials import CredentialsError, read_credentials
from gateway.service.telemetry.feed import (
    EventSample,
    HealthSample,
    StateSample,
    TelemetryFeed,
)
from gateway.service.telemetry.payloads import Topic, topic
from gateway.service.telemetry.queueing import JitteredBackoff

# QoS 0 messages paho may hold unsent for a slow broker; beyond it a publish fails and the
# connection is renewed. 64 are 1.3 s of state at 50 Hz.
MAX_QUEUED_OUTGOING = 64
# QoS 1 messages in flight (sent, not yet acknowledged): events are rare, and a small
# window keeps their order across a reconnect.
MAX_INFLIGHT = 16
MAX_BLOCKING_CONNECT_S = 1.5  # see aiomqtt_client


class Publishing(Protocol):
    """What the publisher needs of a connected client (aiomqtt.Client has it)."""

    async def publish(self, topic: str, payload: bytes, qos: int, retain: bool,
                      *, timeout: float) -> None:  # noqa: ASYNC109 - aiomqtt's signature
        """Publish one message; raise aiomqtt.MqttError when it cannot."""


class ClientSession(Protocol):
    """An (async) context manager that connects, gives a client, and disconnects."""

    async def __aenter__(self) -> Publishing: ...

    async def __aexit__(self, *exc: object) -> None: ...


ClientFactory = Callable[[MqttConfig, bytes], ClientSession]


def tls_context(cfg: MqttConfig) -> ssl.SSLContext | None:
    """Build the TLS context of ``cfg`` (the broker checked against ``ca_file``), None without TLS.

    :raises OSError: when a file cannot be read; ssl.SSLError when one is no PEM
    """
    if not cfg.ca_file:
        return None
    ctx = ssl.create_default_context(ssl.Purpose.SERVER_AUTH, cafile=cfg.ca_file)
    ctx.minimum_version = ssl.TLSVersion.TLSv1_2
    if cfg.client_cert_file:
        ctx.load_cert_chain(cfg.client_cert_file, cfg.client_key_file)
    return ctx


def aiomqtt_client(cfg: MqttConfig, will_payload: bytes) -> ClientSession:
    """Build an aiomqtt client for ``cfg`` with the Last Will, TLS and credentials it names.

    :raises CredentialsError: when the credentials file cannot be used
    :raises OSError, ssl.SSLError: when a TLS file cannot be used
    """
    creds = read_credentials(Path(cfg.credentials_file)) if cfg.credentials_file else None
    client = aiomqtt.Client(
        cfg.host, cfg.port,
        username=creds.username if creds else None,
        password=creds.password if creds else None,
        identifier=f"asr-gateway-{cfg.vehicle_id}",
        will=aiomqtt.Will(topic(cfg.topic_prefix, cfg.vehicle_id, Topic.STATUS),
                          will_payload, qos=1, retain=True),
        timeout=cfg.connect_timeout_s,
        keepalive=cfg.keepalive_s,
        tls_context=tls_context(cfg),
        max_queued_outgoing_messages=MAX_QUEUED_OUTGOING,
        max_inflight_messages=MAX_INFLIGHT,
        clean_session=True,
    )
    # paho's TCP connect and TLS handshake block a thread of the default executor, and
    # the process's exit waits for that thread: bounded, a black-holed broker cannot hold
    # the stop beyond the unit's TimeoutStopSec (5 s = ramp 2 s + close 1 s + this).
    client._client.connect_timeout = min(cfg.connect_timeout_s, MAX_BLOCKING_CONNECT_S)
    return client  # type: ignore[return-value]


def describe_failure(exc: BaseException, cfg: MqttConfig) -> tuple[str, str]:  # noqa: PLR0911
    """Return (level, what went wrong) for a failed attempt, naming the setting to look at."""
    where = f"broker {cfg.host}:{cfg.port}"
    if isinstance(exc, CredentialsError):
        return "error", str(exc)
    if isinstance(exc, aiomqtt.MqttCodeError) and getattr(exc.rc, "value", exc.rc) in (4, 5, 134,
                                                                                     135):
        return "error", (f"{where} refused the credentials ({exc}); check the username and "
                         f"password in mqtt.credentials_file = {cfg.credentials_file!r}")
    if isinstance(exc, ssl.SSLError) or "SSL" in str(exc):
        return "error", (f"TLS with {where} failed ({exc}); check mqtt.ca_file, "
                         "mqtt.client_cert_file and the broker's certificate name")
    if isinstance(exc, OSError) and exc.filename:
        return "error", f"cannot use {exc.filename} for TLS with {where}: {exc.strerror}"
    if isinstance(exc, aiomqtt.MqttError) and "timed out" in str(exc):
        return "warning", f"{where} accepted no connection within {cfg.connect_timeout_s:g} s"
    if isinstance(exc, aiomqtt.MqttError | OSError):
        return "warning", f"{where} unreachable or lost: {exc}"
    return "error", f"telemetry publisher failed ({type(exc).__name__}: {exc}); retrying"


class MqttPublisher:
    """Publishes ``feed`` to the broker of ``cfg`` until :meth:`request_close`.

    ``client_factory`` builds a client session (aiomqtt's by default; tests pass fakes).
    ``uniform`` is the backoff's random source; ``clock`` (monotonic s) stamps the log.
    """

    def __init__(self, cfg: MqttConfig, feed: TelemetryFeed, log: EventLog, *,
                 client_factory: ClientFactory = aiomqtt_client,
                 uniform: Callable[[float, float], float] = random.uniform,
                 clock: Callable[[], float] = time.monotonic,
                 rss: Callable[[], float | None] = encode.rss_mb) -> None:
        self.cfg = cfg
        self.feed = feed
        self._log = log
        self._factory = client_factory
        self._clock = clock
        self._rss = rss
        self.backoff = JitteredBackoff(cfg.reconnect_initial_s, cfg.reconnect_max_s,
                                       uniform=uniform)
        self._topics = {k: topic(cfg.topic_prefix, cfg.vehicle_id, k) for k in Topic}
        self._client: ClientSession | None = None
        self._wake = asyncio.Event()
        self._closing = False
        self.connects = 0  # successful connections since start
        self.attempts_failed = 0
        self._outage_started_s: float | None = None  # the outage being reported, if any
        self.closed_cleanly = False
        self.encode_failures = 0  # samples or events no payload could be built for

    @property
    def closing(self) -> bool:
        """A close has been requested."""
        return self._closing

    def request_close(self) -> None:
        """End :meth:`run`: publish ``status`` offline if connected, then disconnect."""
        self._closing = True
        self._wake.set()

    async def run(self) -> None:
        """Connect, publish, reconnect; return only after :meth:`request_close`.

        Never raises (but for cancellation): whatever escapes the reconnect loop is
        logged and ends the telemetry alone, never the service's other tasks.
        """
        try:
            await self._run()
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # noqa: BLE001 - the publisher must never end the service
            self.feed.connected = False
            self._log.emit("error", TELEMETRY_FAILED, error=type(exc).__name__,
                           detail=str(exc)[:500])

    async def _run(self) -> None:
        self.feed.wake = self._wake.set
        while not self._closing:
            try:
                await self._session()
            except asyncio.CancelledError:
                raise
            except Exception as exc:  # noqa: BLE001 - the publisher must never end the service
                self._failed(exc)
            finally:
                self.feed.connected = False
            if self.closing:
                break
            await self._sleep(self.backoff.next_delay_s())
        self._log.emit("info", MQTT_CLOSED, clean=self.closed_cleanly,
                       events_left=len(self.feed.events))

    async def _sleep(self, delay_s: float) -> None:
        """Wait ``delay_s`` (s), or less when a close is requested."""
        self._wake.clear()
        if self._closing:
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._wake_for_close(), delay_s)

    async def _wake_for_close(self) -> None:
        while not self._closing:
            self._wake.clear()
            await self._wake.wait()

    async def _session(self) -> None:
        if self._client is None:
            offline = encode.status_json(self.cfg.vehicle_id, "offline", self.cfg.state_rate_hz)
            self._client = self._factory(self.cfg, offline)
        timeout_s = self.cfg.connect_timeout_s
        async with self._client as client:
            await client.publish(self._topics[Topic.STATUS], encode.status_json(
                self.cfg.vehicle_id, "online", self.cfg.state_rate_hz), 1, True,  # noqa: FBT003
                timeout=timeout_s)
            self._connected()
            await self._pump(client)
            # Closing: the retained status says so before the clean disconnect (which
            # does not fire the Last Will).
            await client.publish(self._topics[Topic.STATUS], encode.status_json(
                self.cfg.vehicle_id, "offline", self.cfg.state_rate_hz), 1, True,  # noqa: FBT003
                timeout=timeout_s)
            self.closed_cleanly = True

    def _connected(self) -> None:
        self.connects += 1
        self.backoff.reset()
        self.feed.connected = True
        self._log.emit("info", MQTT_UP, broker=f"{self.cfg.host}:{self.cfg.port}",
                       tls=bool(self.cfg.ca_file), connects=self.connects,
                       failed_attempts=self.attempts_failed,
                       events_queued=len(self.feed.events),
                       outage_s=(round(self._clock() - self._outage_started_s, 3)
                                 if self._outage_started_s is not None else None))
        self._outage_started_s = None

    async def _pump(self, client: Publishing) -> None:
        """Publish until a close is requested; raises when the connection fails."""
        events = self.feed.events
        samples = self.feed.samples
        timeout_s = self.cfg.connect_timeout_s
        while True:
            while events:
                item = events.peek()
                payload = self._encoded(item)
                if payload is not None:
                    await client.publish(self._topics[Topic.EVENTS], payload, 1, False,  # noqa: FBT003
                                         timeout=timeout_s)
                # The queue may have pushed it out meanwhile (full): then it is gone already.
                if events and events.peek() is item:
                    events.pop()
            if samples:
                sample = samples.pop()
                payload = self._encoded(sample)
                if payload is not None:
                    kind = Topic.STATE if isinstance(sample, StateSample) else Topic.HEALTH
                    await client.publish(self._topics[kind], payload, 0, False,  # noqa: FBT003
                                         timeout=timeout_s)
                continue
            if self._closing:
                return
            self._wake.clear()
            await self._wake.wait()

    def _encoded(self, item: EventSample | StateSample | HealthSample) -> bytes | None:
        """Return the payload of ``item``, or None (logged, counted) when it has none.

        A value no payload can carry is a bug; one bad sample must not block the rest.
        """
        vid = self.cfg.vehicle_id
        try:
            if isinstance(item, EventSample):
                return encode.event_json(vid, item)
            if isinstance(item, StateSample):
                return encode.state_json(vid, item)
            return encode.health_json(vid, item, self._rss())
        except ValueError as exc:
            self.encode_failures += 1
            self._log.limited("error", TELEMETRY_ENCODE_FAILED, "encode", self._clock(),
                              detail=str(exc)[:500], failures=self.encode_failures)
            return None

    def _failed(self, exc: Exception) -> None:
        self.attempts_failed += 1
        level, detail = describe_failure(exc, self.cfg)
        if self._outage_started_s is None:
            self._outage_started_s = self._clock()
            self._log.emit(level, MQTT_DOWN, detail=detail, error=type(exc).__name__,
                           broker=f"{self.cfg.host}:{self.cfg.port}")
        else:
            self._log.emit("debug", MQTT_RETRY, detail=detail, attempt=self.attempts_failed,
                           outage_s=round(self._clock() - self._outage_started_s, 3))
