"""udp_loopback receive path: unwanted datagrams skipped in one call, reads without select."""

from __future__ import annotations

import select
import time
from collections.abc import Iterator

import can
import pytest

from gateway.transport import udp_loopback
from gateway.transport.udp_loopback import UdpLoopbackBus
from lab.service_procs import random_group, random_port

ONLY_0x100: list[can.typechecking.CanFilter] = [{"can_id": 0x100, "can_mask": 0x7FF}]
# Loopback datagrams are in the receiver's socket well before this (they are delivered
# inside the sender's sendto); the margin covers a loaded machine.
SETTLE_S = 0.2


@pytest.fixture
def endpoint() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    return random_group(), random_port()


@pytest.fixture
def tx_rx(endpoint: tuple[str, int]) -> Iterator[tuple[UdpLoopbackBus, UdpLoopbackBus]]:
    """A sender and a receiver that accepts only 0x100."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port) as tx, \
            UdpLoopbackBus(channel=group, port=port, can_filters=ONLY_0x100) as rx:
        yield tx, rx


def _msg(arbitration_id: int, data: bytes = b"\x00") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def test_recv_zero_returns_a_wanted_frame_queued_behind_unwanted_ones(
        tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """Filtered-out datagrams do not hide the wanted frame behind them from recv(0)."""
    tx, rx = tx_rx
    for arbitration_id in (0x101, 0x102, 0x103, 0x100, 0x104):
        tx.send(_msg(arbitration_id))
    time.sleep(SETTLE_S)
    got = rx.recv(timeout=0)
    assert got is not None
    assert got.arbitration_id == 0x100
    assert rx.recv(timeout=0) is None  # 0x104 is skipped too, and then the socket is empty


def test_own_frames_are_skipped_within_the_same_call(endpoint: tuple[str, int]) -> None:
    """The bus's own frames ahead of a peer's frame cost no extra recv call."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port) as bus, \
            UdpLoopbackBus(channel=group, port=port) as peer:
        for _ in range(3):
            bus.send(_msg(0x200))
        peer.send(_msg(0x201))
        time.sleep(SETTLE_S)
        got = bus.recv(timeout=0)
    assert got is not None
    assert got.arbitration_id == 0x201


def test_skipping_is_bounded_per_call(tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus],
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """One call skips at most MAX_SKIPPED_PER_RECV datagrams; the next call goes on."""
    monkeypatch.setattr(udp_loopback, "MAX_SKIPPED_PER_RECV", 3)
    tx, rx = tx_rx
    for arbitration_id in (0x101, 0x102, 0x103, 0x100):
        tx.send(_msg(arbitration_id))
    time.sleep(SETTLE_S)
    assert rx.recv(timeout=0) is None
    got = rx.recv(timeout=0)
    assert got is not None
    assert got.arbitration_id == 0x100


def test_recv_zero_reads_without_select(tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """recv(0) is one non-blocking read: upstream's select is not called."""
    tx, rx = tx_rx

    def no_select(*args: object) -> object:
        raise AssertionError("select called for recv(0)")

    tx.send(_msg(0x100, b"\x07"))
    time.sleep(SETTLE_S)
    monkeypatch.setattr(select, "select", no_select)  # upstream waits with select.select
    got = rx.recv(timeout=0)
    assert got is not None
    assert bytes(got.data) == b"\x07"
    assert rx.recv(timeout=0) is None


def test_recv_zero_carries_the_kernel_receive_timestamp(
        tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """The non-blocking read returns the SO_TIMESTAMPNS arrival time (wall clock, s)."""
    tx, rx = tx_rx
    before = time.time()
    tx.send(_msg(0x100))
    time.sleep(SETTLE_S)
    got = rx.recv(timeout=0)
    assert got is not None
    assert before - 0.001 <= got.timestamp <= before + SETTLE_S
    assert got.timestamp < time.time() - SETTLE_S / 2  # stamped on arrival, not when read


def test_recv_with_timeout_still_waits_and_filters(
        tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """A waiting recv skips unwanted frames and returns None once its timeout is over."""
    tx, rx = tx_rx
    tx.send(_msg(0x105))
    start = time.monotonic()
    assert rx.recv(timeout=0.3) is None
    assert time.monotonic() - start >= 0.3 - 0.01
    tx.send(_msg(0x100))
    got = rx.recv(timeout=2.0)
    assert got is not None
    assert got.arbitration_id == 0x100


def test_error_frames_pass_the_identifier_filters(
        tx_rx: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """As on SocketCAN: an error frame's identifier holds classes, the id filters skip it."""
    tx, rx = tx_rx
    tx.send(can.Message(arbitration_id=0x088, is_extended_id=False, is_error_frame=True,
                        data=bytes(8)))
    tx.send(_msg(0x101))  # a data frame the filter drops
    got = rx.recv(timeout=2.0)
    assert got is not None
    assert got.is_error_frame
    assert got.arbitration_id == 0x088
    time.sleep(SETTLE_S)
    assert rx.recv(timeout=0) is None
