"""The loopback-confined multi-process bus ``udp_loopback``."""

from __future__ import annotations

import json
import os
import select
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from gateway.transport.udp_loopback import (
    LOOPBACK_ADDRESS,
    UdpLoopbackBus,
    parse_group,
)
from lab.service_procs import random_group, random_port
from tests.transport.receive import recv_ids
from tests.transport.udp_pair import A_ID, B_ID
from tests.transport.udp_peer import frame_payload

HELPERS = Path(__file__).parent
SO_BINDTODEVICE_BUF = 16  # IFNAMSIZ
IP_MULTICAST_ALL = 49  # linux/in.h
# The confinement test sends this many frames: far more than the background traffic any
# other interface carries during the same fraction of a second.
CONFINEMENT_FRAMES = 2000


@pytest.fixture
def endpoint() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    return random_group(), random_port()


@pytest.fixture
def pair(endpoint: tuple[str, int]) -> Iterator[tuple[UdpLoopbackBus, UdpLoopbackBus]]:
    """Two buses on the same group and port in this process."""
    group, port = endpoint
    a = UdpLoopbackBus(channel=group, port=port)
    b = UdpLoopbackBus(channel=group, port=port)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _msg(arbitration_id: int, data: bytes, *, fd: bool = False) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, is_fd=fd)




def _tx_packets() -> dict[str, int]:
    return {
        d.name: int((d / "statistics" / "tx_packets").read_text())
        for d in Path("/sys/class/net").iterdir()
        if (d / "statistics" / "tx_packets").exists()
    }


def _igmp_groups_by_device() -> dict[str, set[str]]:
    """Groups per device from /proc/net/igmp (addresses as dotted quads)."""
    groups: dict[str, set[str]] = {}
    device = ""
    for line in Path("/proc/net/igmp").read_text().splitlines()[1:]:
        if not line.startswith("\t\t"):
            device = line.split()[1]
            groups.setdefault(device, set())
        else:
            raw = int(line.split()[0], 16)
            groups[device].add(socket.inet_ntoa(raw.to_bytes(4, "little")))
    return groups


def test_entry_point_opens_the_loopback_bus(endpoint: tuple[str, int]) -> None:
    """can.Bus(interface="udp_loopback") resolves through the plug-in entry point."""
    group, port = endpoint
    with can.Bus(interface="udp_loopback", channel=group, port=port, ignore_config=True) as bus:
        assert isinstance(bus, UdpLoopbackBus)
        assert bus.channel_info == f"udp_loopback {group}:{port} on lo"


def test_socket_options_confine_both_sockets(pair: tuple[UdpLoopbackBus, UdpLoopbackBus],
                                             endpoint: tuple[str, int]) -> None:
    """Both sockets read back IF 127.0.0.1, TTL 0, loop on and bound device lo."""
    bus, _ = pair
    group, port = endpoint
    sockets = (bus._loopback.receive_socket, bus._loopback.send_socket)
    for sock in sockets:
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, 4) == socket.inet_aton(
            LOOPBACK_ADDRESS)
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL) == 0
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP) == 1
        device = sock.getsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, SO_BINDTODEVICE_BUF)
        assert device.rstrip(b"\0") == b"lo"
    recv_sock, send_sock = sockets
    assert recv_sock.getsockname() == (group, port)
    assert recv_sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR) == 1
    assert recv_sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT) == 1
    assert recv_sock.getsockopt(socket.IPPROTO_IP, IP_MULTICAST_ALL) == 0
    assert send_sock.getsockname()[0] == LOOPBACK_ADDRESS
    assert send_sock.getsockname() == bus.own_address


def test_group_is_joined_on_lo_only(pair: tuple[UdpLoopbackBus, UdpLoopbackBus],
                                    endpoint: tuple[str, int]) -> None:
    """The kernel's membership table lists the group under lo and under no other device."""
    group, _ = endpoint
    memberships = _igmp_groups_by_device()
    assert group in memberships["lo"]
    others = {dev for dev, groups in memberships.items() if dev != "lo" and group in groups}
    assert others == set()


class _RecordingSocket(socket.socket):
    """A socket that records the options set on it and when it was bound or used."""

    created: list[_RecordingSocket] = []  # noqa: RUF012 - test-local registry

    def __init__(self, family: int = -1, type: int = -1) -> None:
        super().__init__(family, type)
        self.events: list[tuple[object, ...]] = []
        _RecordingSocket.created.append(self)

    def setsockopt(self, level: int, option: int, value: int | bytes) -> None:  # type: ignore[override]
        self.events.append(("setsockopt", level, option))
        super().setsockopt(level, option, value)

    def bind(self, address: tuple[str, int]) -> None:  # type: ignore[override]
        self.events.append(("bind",))
        super().bind(address)

    def sendto(self, data: bytes, address: tuple[str, int]) -> int:  # type: ignore[override]
        self.events.append(("sendto",))
        return super().sendto(data, address)


def test_no_socket_is_bound_or_used_before_it_is_confined(
        monkeypatch: pytest.MonkeyPatch, endpoint: tuple[str, int]) -> None:
    """Every socket the bus creates gets IF, TTL, loop and lo before bind, join or send."""
    group, port = endpoint
    _RecordingSocket.created = []
    monkeypatch.setattr(socket, "socket", _RecordingSocket)
    bus = UdpLoopbackBus(channel=group, port=port)
    monkeypatch.undo()
    try:
        bus.send(_msg(0x10, b"\x01"))
    finally:
        bus.shutdown()
    confining = {
        ("setsockopt", socket.IPPROTO_IP, socket.IP_MULTICAST_IF),
        ("setsockopt", socket.IPPROTO_IP, socket.IP_MULTICAST_TTL),
        ("setsockopt", socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP),
        ("setsockopt", socket.SOL_SOCKET, socket.SO_BINDTODEVICE),
    }
    exposing = {("bind",), ("sendto",),
                ("setsockopt", socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP)}
    assert len(_RecordingSocket.created) == 2
    for sock in _RecordingSocket.created:
        first_exposure = next(i for i, e in enumerate(sock.events) if e in exposing)
        assert confining <= set(sock.events[:first_exposure]), sock.events
    assert any(("sendto",) in s.events for s in _RecordingSocket.created)


def test_frames_cross_between_buses_and_own_frames_are_dropped(
        pair: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """A frame sent on one bus reaches the other with id, data and dlc; the sender sees nothing."""
    a, b = pair
    a.send(_msg(0x123, b"\x01\x02\x03"))
    got = b.recv(timeout=2.0)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.dlc, got.is_rx) == (
        0x123, b"\x01\x02\x03", 3, True)
    assert a.recv(timeout=0.2) is None


def test_receive_own_messages_returns_them_as_tx(endpoint: tuple[str, int]) -> None:
    """With receive_own_messages=True the sender gets its frame back with is_rx False."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port, receive_own_messages=True) as bus:
        bus.send(_msg(0x55, b"\xaa"))
        got = bus.recv(timeout=2.0)
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_rx) == (0x55, b"\xaa", False)


def test_can_filters_drop_unwanted_ids(endpoint: tuple[str, int]) -> None:
    """A bus with an exact-match filter returns only the matching id."""
    group, port = endpoint
    only_0x100: list[can.typechecking.CanFilter] = [{"can_id": 0x100, "can_mask": 0x7FF}]
    with UdpLoopbackBus(channel=group, port=port) as tx, \
            UdpLoopbackBus(channel=group, port=port, can_filters=only_0x100) as rx:
        for arbitration_id in (0x101, 0x100, 0x200, 0x100):
            tx.send(_msg(arbitration_id, b"\x00"))
        assert recv_ids(rx, 0.5) == [0x100, 0x100]


def test_buses_on_other_groups_or_ports_do_not_hear_each_other(
        endpoint: tuple[str, int]) -> None:
    """Binding to the group keeps a bus deaf to other groups on its port and other ports."""
    group, port = endpoint
    other_group = "239.74.0.1" if group != "239.74.0.1" else "239.74.0.2"
    with UdpLoopbackBus(channel=group, port=port) as rx, \
            UdpLoopbackBus(channel=other_group, port=port) as other_group_tx, \
            UdpLoopbackBus(channel=group, port=port + 1) as other_port_tx, \
            UdpLoopbackBus(channel=group, port=port) as tx:
        other_group_tx.send(_msg(0x1, b""))
        other_port_tx.send(_msg(0x2, b""))
        tx.send(_msg(0x3, b""))
        assert recv_ids(rx, 0.5) == [0x3]


def test_fd_frames(endpoint: tuple[str, int]) -> None:
    """FD frames cross FD buses; a classic bus refuses to send them and drops received ones."""
    group, port = endpoint
    payload = bytes(range(64))
    with UdpLoopbackBus(channel=group, port=port, fd=True) as fd_bus, \
            UdpLoopbackBus(channel=group, port=port, fd=True) as fd_rx, \
            UdpLoopbackBus(channel=group, port=port, fd=False) as classic:
        assert classic.protocol is can.CanProtocol.CAN_20
        with pytest.raises(can.CanOperationError):
            classic.send(_msg(0x7, payload, fd=True))
        fd_bus.send(_msg(0x7, payload, fd=True))
        got = fd_rx.recv(timeout=2.0)
        assert got is not None
        assert got.is_fd
        assert (bytes(got.data), got.dlc) == (payload, 64)
        assert classic.recv(timeout=0.3) is None


def test_malformed_datagram_is_counted_and_the_bus_keeps_receiving(
        pair: tuple[UdpLoopbackBus, UdpLoopbackBus], endpoint: tuple[str, int]) -> None:
    """Garbage on the group is dropped and counted; the next real frame still arrives."""
    a, b = pair
    group, port = endpoint
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        loopback = socket.inet_aton(LOOPBACK_ADDRESS)
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, loopback)
        raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
        raw.sendto(b"\xc1 not msgpack", (group, port))
    finally:
        raw.close()
    a.send(_msg(0x42, b"\x42"))
    got = b.recv(timeout=2.0)
    assert got is not None
    assert got.arbitration_id == 0x42
    assert b.malformed_datagrams == 1


@pytest.mark.parametrize(("channel", "needle"), [
    ("ff15::1", "IPv4 only"),
    ("127.0.0.1", "multicast"),
    ("vcan0", "multicast group"),
    ("", "multicast group"),
])
def test_bad_channels_are_rejected_with_the_reason(channel: str, needle: str) -> None:
    """IPv6 groups, unicast addresses and names are refused before any socket opens."""
    with pytest.raises(ValueError, match=needle):
        UdpLoopbackBus(channel=channel, port=40000)


def test_parse_group_accepts_ipv4_multicast() -> None:
    """parse_group returns the IPv4 address of a valid group and rejects non-strings."""
    assert str(parse_group("239.74.163.2")) == "239.74.163.2"
    with pytest.raises(ValueError, match="string"):
        parse_group(239)


def test_hop_limit_other_than_zero_and_bad_port_are_refused() -> None:
    """A stock udp_multicast hop_limit or an out-of-range port cannot loosen the bus."""
    with pytest.raises(ValueError, match="TTL 0"):
        UdpLoopbackBus(channel="239.74.163.2", port=40000, hop_limit=1)
    with pytest.raises(ValueError, match="port"):
        UdpLoopbackBus(channel="239.74.163.2", port=70000)


@pytest.mark.slow
def test_two_processes_exchange_frames_both_ways(endpoint: tuple[str, int]) -> None:
    """Two separate processes each receive the other's frames with id, data and dlc intact."""
    from tests.transport.udp_pair import exchange  # noqa: PLC0415 - spawns processes

    group, port = endpoint
    count = 20
    result = exchange(group, port, count)
    _assert_exchanged(result, count)


def _assert_exchanged(result: dict[str, object], count: int) -> None:
    for name, expect_id in (("a", B_ID), ("b", A_ID)):
        peer = result[name]
        assert isinstance(peer, dict)
        assert peer["returncode"] == 0, peer["stderr"]
        expected = [{"id": expect_id, "dlc": len(frame_payload(i)),
                     "data": frame_payload(i).hex(), "is_rx": True} for i in range(count)]
        assert peer["received"] == expected


def _unshare_available() -> str | None:
    """None when ``unshare --net`` works here, else the reason it does not."""
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare or ip (iproute2) is not installed"
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, text=True,
                           timeout=10, check=False)
    if probe.returncode != 0:
        return f"unshare --net is not permitted here: {probe.stderr.strip()}"
    return None


@pytest.mark.slow
def test_frames_flow_in_a_namespace_that_has_only_lo(endpoint: tuple[str, int]) -> None:
    """In a fresh network namespace with only lo, two processes still exchange every frame."""
    reason = _unshare_available()
    if reason is not None:
        pytest.skip(reason)
    group, port = endpoint
    count = 10
    script = (f"ip link set lo up && exec {sys.executable} {HELPERS / 'udp_pair.py'} "
              f"--group {group} --port {port} --count {count}")
    done = subprocess.run(["unshare", "--net", "sh", "-c", script], capture_output=True,
                          text=True, timeout=60, check=False)
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["interfaces"] == ["lo"]
    _assert_exchanged(result, count)


@pytest.mark.slow
def test_frames_leave_through_lo_and_no_other_interface(
        pair: tuple[UdpLoopbackBus, UdpLoopbackBus]) -> None:
    """Sending 2000 frames grows lo's tx counter by 2000 and no other interface's by as much."""
    a, b = pair
    before = _tx_packets()
    received = 0
    deadline = time.monotonic() + 30.0
    for i in range(CONFINEMENT_FRAMES):
        a.send(_msg(0x300 + i % 16, i.to_bytes(2, "big")))
        # Receive as we go: 2000 queued datagrams would overflow the socket buffer.
        if b.recv(timeout=1.0) is not None:
            received += 1
        if time.monotonic() > deadline:
            break
    after = _tx_packets()
    grown = {name: after[name] - before[name] for name in before if name in after}
    assert received == CONFINEMENT_FRAMES
    assert grown["lo"] >= CONFINEMENT_FRAMES
    leaked = {name: n for name, n in grown.items() if name != "lo" and n >= CONFINEMENT_FRAMES}
    assert leaked == {}, grown


def _read_until(proc: subprocess.Popen[bytes], needle: str, timeout_s: float) -> list[str]:
    """Lines of ``proc``'s stdout up to the first that contains ``needle`` (bounded in time)."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    text = ""
    deadline = time.monotonic() + timeout_s
    while needle not in text and (left := deadline - time.monotonic()) > 0:
        # os.read, not readline: a buffered reader would hide pending lines from select.
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            break
        chunk = os.read(fd, 4096)
        if not chunk:
            break
        text += chunk.decode()
    if needle not in text:
        msg = f"{needle!r} not seen within {timeout_s} s; got {text!r}"
        raise AssertionError(msg)
    return text.splitlines()


@pytest.mark.slow
def test_python_can_logger_reads_the_bus(endpoint: tuple[str, int]) -> None:
    """python -m can.logger -i udp_loopback -c GROUP --bus-kwargs port=PORT logs our frame."""
    group, port = endpoint
    cmd = [sys.executable, "-u", "-m", "can.logger", "-i", "udp_loopback", "-c", group,
           "--bus-kwargs", f"port={port}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        header = _read_until(proc, "Can Logger (Started", 20.0)
        assert f"udp_loopback {group}:{port} on lo" in header[0]
        with UdpLoopbackBus(channel=group, port=port) as bus:
            bus.send(_msg(0x1A5, b"\x11\x22"))
        frame = next(line for line in _read_until(proc, "11 22", 5.0) if "1a5" in line)
        assert "DL:  2" in frame
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
