"""udp_loopback under hostile datagrams: every field is checked before it becomes a frame.

Random msgpack structures, python-can frames with one field spoiled, and random bytes go
to the decoder and, through a real socket, to the bus. Nothing raises; every datagram is
either returned as a well-formed frame or counted as malformed.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from typing import Any

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message
from can.typechecking import CanFilter
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gateway.transport.udp_loopback import (
    DATAGRAM_FIELDS,
    FD_DATA_LENGTHS,
    LOOPBACK_ADDRESS,
    MAX_DATAGRAM_BYTES,
    MalformedDatagramError,
    UdpLoopbackBus,
    decode_datagram,
)
from lab.service_procs import random_group, random_port

# Every filter field is computed on (mask 0 passes all): a wrongly typed identifier that
# reached the filter would raise there, as it did before the fields were checked.
PASS_ALL: list[CanFilter] = [{"can_id": 0, "can_mask": 0}]
SENTINEL_ID = 0x7E5
# Loopback datagrams are queued in the receiver's socket within the sender's sendto; the
# bound only matters on a badly loaded machine.
RECEIVE_TIMEOUT_S = 5.0

_SCALARS = (st.none() | st.booleans() | st.integers(min_value=-(2**63), max_value=2**64 - 1)
            | st.floats() | st.text(max_size=12) | st.binary(max_size=72))
MSGPACK_VALUES = st.recursive(
    _SCALARS,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=12,
)


@st.composite
def valid_messages(draw: st.DrawFn) -> can.Message:
    """Well-formed frames of every kind: classic, FD, remote, error, 11 and 29 bit."""
    extended = draw(st.booleans())
    arbitration_id = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    kind = draw(st.sampled_from(["classic", "fd", "remote", "error"]))
    if kind == "remote":
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                           is_remote_frame=True, dlc=draw(st.integers(0, 8)), check=True)
    fd = kind == "fd"
    length = draw(st.sampled_from(sorted(FD_DATA_LENGTHS))) if fd else draw(st.integers(0, 8))
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                       is_error_frame=kind == "error", is_fd=fd,
                       bitrate_switch=fd and draw(st.booleans()),
                       error_state_indicator=fd and draw(st.booleans()),
                       data=draw(st.binary(min_size=length, max_size=length)), check=True)


@st.composite
def spoiled_frames(draw: st.DrawFn) -> bytes:
    """A python-can frame's map with one field replaced, removed, or one key added."""
    fields: dict[Any, Any] = msgpack.unpackb(pack_message(draw(valid_messages())), raw=False)
    action = draw(st.sampled_from(["replace", "remove", "add"]))
    name = draw(st.sampled_from(sorted(DATAGRAM_FIELDS)))
    if action == "replace":
        fields[name] = draw(MSGPACK_VALUES)
    elif action == "remove":
        del fields[name]
    else:
        fields[draw(st.text(max_size=8) | st.binary(max_size=4))] = draw(MSGPACK_VALUES)
    packed: bytes = msgpack.packb(fields, use_bin_type=True)
    return packed


def _packed(value: Any) -> bytes:
    packed: bytes = msgpack.packb(value, use_bin_type=True)
    return packed


DATAGRAMS = st.one_of(
    MSGPACK_VALUES.map(_packed),
    spoiled_frames(),
    valid_messages().map(pack_message),
    st.binary(max_size=300),
).filter(lambda d: len(d) <= MAX_DATAGRAM_BYTES)


def _assert_well_formed(msg: can.Message) -> None:
    """What the gateway relies on in every frame the bus returns."""
    assert type(msg.arbitration_id) is int
    for flag in ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                 "bitrate_switch", "error_state_indicator"):
        assert type(getattr(msg, flag)) is bool, flag
    assert type(msg.dlc) is int
    assert isinstance(msg.data, bytearray)
    assert math.isfinite(msg.timestamp)
    msg._check()  # python-can's own rules: ranges, DLC, flag combinations


@given(DATAGRAMS)
def test_decoder_returns_a_well_formed_frame_or_says_why(datagram: bytes) -> None:
    """Any datagram decodes to a checked frame or raises MalformedDatagramError, nothing else."""
    try:
        msg = decode_datagram(datagram, timestamp=12.5, is_rx=True)
    except MalformedDatagramError as error:
        reason = error.reason
    else:
        _assert_well_formed(msg)
        assert msg.timestamp == 12.5  # the receive time, never the sender's claim
        return
    assert reason  # refused, and said why


@given(valid_messages())
def test_every_well_formed_frame_survives_the_checks(msg: can.Message) -> None:
    """What python-can's own udp_multicast sends is accepted unchanged."""
    got = decode_datagram(pack_message(msg), timestamp=1.0, is_rx=True)
    assert got.equals(msg, timestamp_delta=None, check_channel=True)


@pytest.mark.parametrize(("fields", "reason"), [
    ({"arbitration_id": 160.0}, "identifier not an integer"),  # the issue's datagram
    ({"arbitration_id": True}, "identifier not an integer"),
    ({"arbitration_id": 0x800}, "identifier out of range"),
    ({"arbitration_id": -1}, "identifier out of range"),
    ({"is_extended_id": True, "arbitration_id": 0x20000000}, "identifier out of range"),
    ({"dlc": 9, "data": bytes(9)}, "classic frame longer than 8 bytes"),
    ({"dlc": 7}, "dlc differs from the data length"),
    ({"data": [0] * 8}, "data not bytes"),
    ({"is_fd": 1}, "flag not a boolean"),
    ({"is_fd": True, "dlc": 9, "data": bytes(9)}, "data length not an FD length"),
    ({"bitrate_switch": True}, "FD flag on a classic frame"),
    ({"is_remote_frame": True, "is_error_frame": True, "dlc": 0, "data": b""},
     "remote frame that is also an error or FD frame"),
    ({"is_remote_frame": True}, "remote frame with data or a DLC above 8"),
    ({"timestamp": "now"}, "timestamp not a number"),
    ({"channel": [1]}, "channel not a string or integer"),
    ({"extra": 1}, "unknown field"),
])
def test_each_field_rule_names_its_reason(fields: dict[str, Any], reason: str) -> None:
    """A frame with one bad field is refused with that field's reason."""
    base: dict[str, Any] = msgpack.unpackb(pack_message(can.Message(
        arbitration_id=0x0A0, is_extended_id=False, data=bytes(8))), raw=False)
    base.update(fields)
    with pytest.raises(MalformedDatagramError) as info:
        decode_datagram(_packed(base), timestamp=1.0, is_rx=True)
    assert info.value.reason == reason


def test_a_missing_field_and_non_maps_are_refused() -> None:
    """A map without the identifier, a list and a deep nest are malformed, not crashes."""
    base: dict[str, Any] = msgpack.unpackb(pack_message(can.Message(data=b"")), raw=False)
    del base["arbitration_id"]
    for datagram, reason in ((_packed(base), "missing field"), (_packed([1, 2]), "not a map"),
                             (b"\x91" * 3000, "not msgpack"), (b"\xc1", "not msgpack")):
        with pytest.raises(MalformedDatagramError) as info:
            decode_datagram(datagram, timestamp=1.0, is_rx=True)
        assert info.value.reason == reason


def _is_sentinel(datagram: bytes) -> bool:
    try:
        msg = decode_datagram(datagram, timestamp=1.0, is_rx=True)
    except MalformedDatagramError:
        return False
    return msg.arbitration_id == SENTINEL_ID and not msg.is_extended_id


@pytest.fixture
def endpoint() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    return random_group(), random_port()


@pytest.fixture
def rig(endpoint: tuple[str, int]) -> Iterator[tuple[UdpLoopbackBus, UdpLoopbackBus, Any]]:
    """The bus under test (filters on, FD on), a well-behaved peer, and a raw sender."""
    group, port = endpoint
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK_ADDRESS))
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)

    def send_raw(datagram: bytes) -> None:
        raw.sendto(datagram, (group, port))

    with UdpLoopbackBus(channel=group, port=port, can_filters=PASS_ALL) as bus, \
            UdpLoopbackBus(channel=group, port=port) as peer:
        try:
            yield bus, peer, send_raw
        finally:
            raw.close()


@settings(max_examples=60, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                  HealthCheck.too_slow])
@given(st.lists(DATAGRAMS.filter(lambda d: not _is_sentinel(d)), min_size=1, max_size=12))
def test_hostile_datagrams_on_the_socket_never_raise_and_are_counted(
        rig: tuple[UdpLoopbackBus, UdpLoopbackBus, Any], batch: list[bytes]) -> None:
    """Each datagram sent to the bus comes back as a well-formed frame or is counted."""
    bus, peer, send_raw = rig
    malformed_before = bus.malformed_datagrams
    for datagram in batch:
        send_raw(datagram)
    peer.send(can.Message(arbitration_id=SENTINEL_ID, is_extended_id=False, data=b"\x5a"))
    got: list[can.Message] = []
    deadline = time.monotonic() + RECEIVE_TIMEOUT_S
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=0.1)  # raising here fails the test
        if msg is None:
            continue
        if msg.arbitration_id == SENTINEL_ID and not msg.is_extended_id and msg.data == b"\x5a":
            break
        got.append(msg)
    else:
        pytest.fail("the sentinel frame never arrived")
    for msg in got:
        _assert_well_formed(msg)
    assert len(got) + bus.malformed_datagrams - malformed_before == len(batch)


def test_the_issues_datagram_is_counted_with_its_reason(
        rig: tuple[UdpLoopbackBus, UdpLoopbackBus, Any]) -> None:
    """``arbitration_id: 160.0`` is dropped and counted; the next frame still arrives."""
    bus, peer, send_raw = rig
    fields: dict[str, Any] = msgpack.unpackb(pack_message(can.Message(
        arbitration_id=0x0A0, is_extended_id=False, data=bytes(8))), raw=False)
    fields["arbitration_id"] = 160.0
    send_raw(_packed(fields))
    peer.send(can.Message(arbitration_id=0x0A0, is_extended_id=False, data=bytes(8)))
    got = bus.recv(timeout=RECEIVE_TIMEOUT_S)
    assert got is not None
    assert type(got.arbitration_id) is int
    assert bus.malformed_datagrams == 1
    assert bus.malformed_reasons == {"identifier not an integer": 1}
