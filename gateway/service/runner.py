"""Wire the bridge from a configuration and run it until SIGTERM/SIGINT."""

from __future__ import annotations

import asyncio
import functools
import gc
import os
import signal
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import can

from gateway import __version__
from gateway.config import GatewayConfig
from gateway.core.ysc.gains import GainTable
from gateway.node import GatewayNode
from gateway.service import events as ev
from gateway.service.bridge import Bridge
from gateway.service.events import EventLog, describe_core_event
from gateway.service.logs import RateLimiter, get_logger
from gateway.service.recording import RecordingOptions, service_recorder, stop_recorder
from gateway.service.sd_notify import SystemdNotifier, watchdog_settings
from gateway.service.telemetry.feed import TelemetryFeed
from gateway.service.telemetry.publisher import ClientFactory, MqttPublisher, aiomqtt_client
from gateway.transport.bus import open_bus
from gateway.wire.codec import Codec

# A repeated event (same name and key) is logged at most once a second; the next one
# that gets through says how many were held back.
RATE_LIMIT_INTERVAL_S = 1.0


def build_bridge(
    cfg: GatewayConfig,
    env: Mapping[str, str],
    *,
    bus_factory: Callable[[], can.BusABC] | None = None,
    clock: Callable[[], float] = time.monotonic,
    wall_clock: Callable[[], float] = time.time,
    mqtt_client_factory: ClientFactory = aiomqtt_client,
    ysc_gains: GainTable | None = None,
) -> tuple[Bridge, EventLog]:
    """Build the bridge for ``cfg``: node, bus factory, notifier and watchdog from ``env``.

    The bus opened by the factory receives only the node's accepted ids (on SocketCAN the
    kernel drops every other frame).

    ``clock`` (monotonic s) and ``wall_clock`` (s, the clock of receive stamps) are the
    system's; tests pass virtual ones. With ``mqtt.enabled`` the bridge gets a telemetry
    publisher whose clients ``mqtt_client_factory`` builds (aiomqtt's; tests pass fakes).
    ``ysc_gains``: the checked gain table of ``ysc.mode = "generic"``.
    """
    node = GatewayNode(cfg, Codec(), ysc_gains=ysc_gains)
    factory = bus_factory or functools.partial(open_bus, cfg.can,
                                               receive_ids=node.accepted_ids)
    log = EventLog(get_logger("gateway.service"), RateLimiter(RATE_LIMIT_INTERVAL_S).allow)
    wd = watchdog_settings(env, os.getpid())
    publisher = (MqttPublisher(cfg.mqtt, TelemetryFeed(cfg.mqtt, node.accepted_ids), log,
                               client_factory=mqtt_client_factory, clock=clock)
                 if cfg.mqtt.enabled else None)
    bridge = Bridge(
        node,
        factory,
        log,
        describe_core_event,
        notifier=SystemdNotifier(env),
        watchdog_interval_s=wd.ping_interval_s if wd is not None else None,
        clock=clock,
        wall_clock=wall_clock,
        publisher=publisher,
    )
    return bridge, log


async def serve(cfg: GatewayConfig, config_path: Path, env: Mapping[str, str],
                recording: RecordingOptions | None = None, *,
                ysc_gains: GainTable | None = None) -> int:
    """Run the gateway until a stop signal has been handled; return the exit code (0).

    ``recording`` (``--record``): the bus traffic also goes to rotating log files.
    ``ysc_gains``: the checked gain table of ``ysc.mode = "generic"``.
    """
    bridge, log = build_bridge(cfg, env, ysc_gains=ysc_gains)
    if recording is not None:
        bridge.recorder = service_recorder(recording, cfg.can, log)
        bridge.recorder.start()
    # Everything allocated so far (modules, the DBC, pydantic models) lives until exit:
    # moving it out of the collector's reach keeps full collections short, so they do not
    # delay a 10 ms cycle.
    gc.collect()
    gc.freeze()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, bridge.request_stop, sig.name)
    wd = watchdog_settings(env, os.getpid())
    log.emit("info", ev.GATEWAY_STARTED, version=__version__, config=str(config_path),
             interface=cfg.can.interface, channel=cfg.can.channel, pid=os.getpid(),
             watchdog_s=wd.timeout_s if wd is not None else None,
             notify=bool(env.get("NOTIFY_SOCKET")))
    try:
        await bridge.run()
    finally:
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
        if bridge.recorder is not None:
            stop_recorder(bridge.recorder, log)
    return 0
