"""lab.service_procs: the one launcher, config writer and group source of tests and benchmarks."""

from __future__ import annotations

import ipaddress
from pathlib import Path

import pytest

from gateway.config import ConfigError, load_config
from lab.service_procs import (
    BENCH_SETTINGS,
    Bus,
    GatewayProcessError,
    loopback_bus,
    random_group,
    random_port,
    start_gateway,
    write_gateway_config,
)


def test_random_groups_are_administratively_scoped_multicast() -> None:
    groups = {random_group() for _ in range(200)}
    assert len(groups) > 190  # random per run, not a fixed few
    for group in groups:
        address = ipaddress.IPv4Address(group)
        assert address in ipaddress.IPv4Network("239.0.0.0/8")
        assert all(0 < int(octet) < 255 for octet in group.split(".")[1:])
    assert all(20000 <= random_port() < 60000 for _ in range(200))


def test_the_written_config_loads_back_as_the_bus_and_settings(tmp_path: Path) -> None:
    bus = loopback_bus()
    path = write_gateway_config(tmp_path / "gateway.toml", bus, level="debug",
                                extra=BENCH_SETTINGS)
    cfg = load_config(path)
    assert (cfg.can.interface, cfg.can.channel, cfg.can.port) == (bus.interface, bus.channel,
                                                                  bus.port)
    assert cfg.logging.level == "debug"
    assert cfg.logging.format == "json"
    assert cfg.adaptation.reference == "fixed"
    assert cfg.adaptation.fixed_reference_torque_nm == 260.0


def test_a_config_the_schema_refuses_fails_when_written(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="esp_timeout_cycles"):
        write_gateway_config(tmp_path / "gateway.toml", Bus("socketcan", "vcan0"),
                             extra="[supervision]\nesp_timeout_cycles = 0\n")


@pytest.mark.slow
def test_a_gateway_that_exits_at_start_is_reported_with_its_output(tmp_path: Path) -> None:
    """The config is broken after writing: start_gateway raises, naming what the service said."""
    path = write_gateway_config(tmp_path / "gateway.toml", loopback_bus())
    path.write_text(path.read_text(encoding="utf-8") + "[no_such_section]\n", encoding="utf-8")
    with pytest.raises(GatewayProcessError, match="no_such_section"):
        start_gateway(path)
