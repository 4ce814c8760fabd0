"""Fixtures of the telemetry tests: a real mosquitto, a test CA, the gateway and its partners.

A missing mosquitto skips these tests on a developer's machine and fails them under CI
(``CI`` set), where ``.ci/run`` installs it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.transport.udp_loopback import UdpLoopbackBus
from lab.mosquitto import Broker, Pki, make_pki, mosquitto_path
from lab.service_procs import (
    Bus,
    ServiceProcess,
    loopback_bus,
    start_gateway,
    write_gateway_config,
)
from lab.vehicle_peer import VehiclePeer

LIVENESS_S = 15.0  # what a loaded 2-core machine may take; the code needs far less
# The partners' timeouts at their maximum (50 cycles, 0.5 s): the partners run in the test
# process, and on a loaded machine it may miss 30 ms now and then. What these tests show
# is that the telemetry does not disturb control; a fault then means the gateway itself
# went without frames (or without running) for half a second.
TOLERANT_SUPERVISION = ("[supervision]\nesp_timeout_cycles = 50\nvcu_timeout_cycles = 50\n"
                        "inverter_timeout_cycles = 50\n\n")


@pytest.fixture(autouse=True)
def _mosquitto_installed() -> None:
    if mosquitto_path() is None or not Path("/usr/bin/mosquitto_passwd").exists():
        if os.environ.get("CI"):
            pytest.fail("mosquitto is missing under CI: .ci/run must install mosquitto and "
                        "mosquitto-clients")
        pytest.skip("mosquitto is not installed (apt-get install mosquitto mosquitto-clients)")


@pytest.fixture
def broker(tmp_path: Path) -> Iterator[Broker]:
    """A plain mosquitto on a free loopback port, anonymous access."""
    b = Broker(tmp_path / "broker").start()
    yield b
    b.stop()


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """A test CA with server (127.0.0.1) and client certificates."""
    return make_pki(tmp_path_factory.mktemp("pki"))


@dataclass
class Vehicle:
    """The gateway process and its partners on one loopback bus."""

    service: ServiceProcess
    peer: VehiclePeer
    bus: Bus
    config: Path

    def stop(self) -> int:
        """Stop the peer and the service (SIGTERM); return the service's exit code."""
        self.peer.stop()
        self.peer.bus.shutdown()
        return self.service.stop()


def mqtt_section(port: int, **fields: object) -> str:
    """An [mqtt] TOML section for a broker on 127.0.0.1:``port`` with ``fields``."""
    values: dict[str, object] = {"enabled": True, "port": port, "state_rate_hz": 50.0,
                                 "vehicle_id": "test-car", "reconnect_initial_s": 0.2,
                                 "reconnect_max_s": 1.0}
    values.update(fields)

    def toml(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str | Path):
            return f'"{v}"'
        return str(v)

    return "[mqtt]\n" + "".join(f"{k} = {toml(v)}\n" for k, v in values.items())


def start_vehicle(tmp_path: Path, mqtt: str, *, level: str = "info",
                  ready: bool = True) -> Vehicle:
    """The gateway with ``mqtt`` (a TOML section) and a partner peer on a fresh bus."""
    bus = loopback_bus()
    config = write_gateway_config(tmp_path / "gateway.toml", bus, level=level,
                                  extra=TOLERANT_SUPERVISION + mqtt)
    service = start_gateway(config, ready_timeout_s=LIVENESS_S if ready else None)
    peer = VehiclePeer(UdpLoopbackBus(channel=bus.channel, port=bus.port)).start()
    return Vehicle(service, peer, bus, config)
