"""The bus factory ``open_bus``."""

from __future__ import annotations

import uuid
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from gateway.config import CanConfig
from gateway.transport.bus import BusOpenError, acceptance_filters, open_bus
from gateway.transport.udp_loopback import UdpLoopbackBus
from lab.service_procs import random_group, random_port
from tests.integration.vcan.support import require_vcan
from tests.transport.receive import recv_ids


def _msg(arbitration_id: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=b"\x01\x02", is_extended_id=False)


def _virtual() -> CanConfig:
    return CanConfig(interface="virtual", channel=f"test-{uuid.uuid4().hex}")


def _loopback() -> CanConfig:
    return CanConfig(interface="udp_loopback", channel=random_group(), port=random_port())


def test_virtual_bus_opened_twice_exchanges_frames_both_ways() -> None:
    """Two virtual buses on one channel see each other's frames and not their own."""
    cfg = _virtual()
    with open_bus(cfg) as a, open_bus(cfg) as b:
        a.send(_msg(0x100))
        b.send(_msg(0x200))
        assert recv_ids(b, 0.2) == [0x100]
        assert recv_ids(a, 0.2) == [0x200]


@pytest.mark.parametrize("make_cfg", [_virtual, _loopback], ids=["virtual", "udp_loopback"])
def test_receive_ids_drop_every_other_identifier(make_cfg: Callable[[], CanConfig]) -> None:
    """A bus opened with receive_ids returns only those identifiers, in order."""
    cfg = make_cfg()
    with open_bus(cfg) as tx, open_bus(cfg, receive_ids={0x100, 0x321}) as rx:
        for arbitration_id in (0x0FF, 0x100, 0x101, 0x321, 0x7FF, 0x100):
            tx.send(_msg(arbitration_id))
        assert recv_ids(rx, 0.5) == [0x100, 0x321, 0x100]


def test_udp_loopback_is_built_from_the_config() -> None:
    """The configured group and port reach the loopback bus."""
    cfg = _loopback()
    with open_bus(cfg) as bus:
        assert isinstance(bus, UdpLoopbackBus)
        assert bus.channel_info == f"udp_loopback {cfg.channel}:{cfg.port} on lo"


def test_acceptance_filters_are_exact_standard_id_matches() -> None:
    """Each id becomes one exact-match, standard-frame filter; None means receive all."""
    assert acceptance_filters(None) is None
    assert acceptance_filters([0x321, 0x100, 0x321]) == [
        {"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x321, "can_mask": 0x7FF, "extended": False},
    ]


@pytest.mark.parametrize("ids", [[0x800], [-1], []])
def test_bad_receive_ids_are_refused(ids: list[int]) -> None:
    """Extended or negative ids, and an empty set (python-can: receive all), raise ValueError."""
    with pytest.raises(ValueError, match="receive"):
        acceptance_filters(ids)


@pytest.mark.skipif(Path("/sys/class/net/vcan0").exists(), reason="vcan0 exists here")
def test_socketcan_without_kernel_support_raises_bus_open_error() -> None:
    """Without AF_CAN (or without the interface) opening socketcan names interface and channel."""
    with pytest.raises(BusOpenError) as caught:
        open_bus(CanConfig(interface="socketcan", channel="vcan0"), receive_ids={0x100})
    err = caught.value
    assert (err.interface, err.channel) == ("socketcan", "vcan0")
    assert "socketcan" in str(err)
    assert "'vcan0'" in str(err)
    assert ("no CAN support" in err.reason) or ("no such network interface" in err.reason)


@pytest.mark.vcan
def test_socketcan_on_vcan_filters_in_the_kernel() -> None:
    """On a kernel with vcan0 the same code opens it and the kernel filter drops other ids.

    Runs where vcan0 exists (``make test-vcan`` boots a UML guest where the kernel has no
    CAN); skipped elsewhere, a failure under CI.
    """
    require_vcan()
    cfg = CanConfig(interface="socketcan", channel="vcan0")
    with open_bus(cfg) as tx, open_bus(cfg, receive_ids={0x123}) as rx:
        assert rx.filters == acceptance_filters({0x123})
        for arbitration_id in (0x122, 0x123, 0x124):
            tx.send(_msg(arbitration_id))
        assert recv_ids(rx, 0.5) == [0x123]

