"""MQTT telemetry: the state rate a subscriber receives, and what it costs the service in CPU.

The gateway (``asr-gateway run`` under its unit's scheduling) with its partners
(``lab.vehicle_peer``) on a udp_loopback group of its own, alternately without telemetry
and publishing to a mosquitto on loopback (``lab.mosquitto``) at 50 Hz, the rate the
issue sets as the maximum. Each run measures the service's CPU (utime + stime over the
window) and, with telemetry, the ``state`` messages a paho-mqtt subscriber received per
second. The runs alternate (off, on, off, on, ...) so that a change of the machine's load
during the benchmark falls on both; the figures are the medians.

Target: telemetry adds at most 5 percentage points of one core.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from benchmarks.result import BenchResult
from gateway.transport.udp_loopback import UdpLoopbackBus
from lab.mosquitto import Broker, Subscriber
from lab.service_procs import (
    BENCH_SETTINGS,
    cpu_seconds,
    loopback_bus,
    start_gateway,
    write_gateway_config,
)
from lab.vehicle_peer import VehiclePeer

STATE_RATE_HZ = 50.0  # the highest rate mqtt.state_rate_hz allows
CPU_ADDED_TARGET_PP = 5.0  # percentage points of one core, from the issue
WINDOW_S = 10.0
QUICK_WINDOW_S = 3.0
PAIRS = 3  # off/on pairs
QUICK_PAIRS = 1
# After the start: the first bus open, the partners found, the broker connected.
SETTLE_S = 2.0
RATE_TARGET_SHARE = 0.95  # of the configured rate, as a subscriber on loopback receives it


def _one_run(tmp: Path, broker: Broker | None, window_s: float) -> tuple[float, float | None]:
    """One gateway run; return (service CPU % of one core, state messages/s or None)."""
    bus = loopback_bus()
    extra = BENCH_SETTINGS
    if broker is not None:
        extra += (f"\n[mqtt]\nenabled = true\nport = {broker.port}\n"
                  f"state_rate_hz = {STATE_RATE_HZ}\nvehicle_id = \"bench\"\n")
    config = write_gateway_config(tmp / "gateway.toml", bus, extra=extra)
    sub = (Subscriber(broker.host, broker.port, ("asr-gateway/bench/state",)).start()
           if broker is not None else None)
    service = start_gateway(config)
    peer = VehiclePeer(UdpLoopbackBus(channel=bus.channel, port=bus.port)).start()
    try:
        time.sleep(SETTLE_S)
        n0 = sub.count() if sub is not None else 0
        cpu0, t0 = cpu_seconds(service.pid), time.monotonic()
        time.sleep(window_s)
        cpu1, t1 = cpu_seconds(service.pid), time.monotonic()
        n1 = sub.count() if sub is not None else 0
    finally:
        peer.stop()
        peer.bus.shutdown()
        service.stop()
        if sub is not None:
            sub.stop()
    elapsed = t1 - t0
    rate = (n1 - n0) / elapsed if sub is not None else None
    return 100.0 * (cpu1 - cpu0) / elapsed, rate


def run(quick: bool) -> list[BenchResult]:
    """``mqtt_state_rate_hz``, ``service_cpu_pct_mqtt`` and the same run's baseline."""
    window = QUICK_WINDOW_S if quick else WINDOW_S
    off: list[float] = []
    on: list[float] = []
    rates: list[float] = []
    with tempfile.TemporaryDirectory(prefix="bench-mqtt-") as tmp_name:
        tmp = Path(tmp_name)
        with Broker(tmp / "broker") as broker:
            for _ in range(QUICK_PAIRS if quick else PAIRS):
                off.append(_one_run(tmp, None, window)[0])
                cpu, rate = _one_run(tmp, broker, window)
                on.append(cpu)
                assert rate is not None
                rates.append(rate)
    cpu_off = statistics.median(off)
    cpu_on = statistics.median(on)
    return [
        BenchResult("mqtt_state_rate_hz", statistics.median(rates), "messages/s",
                    RATE_TARGET_SHARE * STATE_RATE_HZ, "higher"),
        BenchResult("service_cpu_pct_no_mqtt", cpu_off, "% of one core", None, "lower"),
        BenchResult("service_cpu_pct_mqtt", cpu_on, "% of one core",
                    cpu_off + CPU_ADDED_TARGET_PP, "lower", baseline=cpu_off,
                    baseline_name="service_cpu_pct without telemetry, same run"),
        BenchResult("service_cpu_pct_mqtt_added_pp", cpu_on - cpu_off, "percentage points",
                    CPU_ADDED_TARGET_PP, "lower"),
    ]
