"""udp_loopback's socket filter: the kernel drops only what the acceptance filters drop.

The program (:func:`datagram_filter_program`) runs here in a classic BPF interpreter
(``tests.transport.bpf_vm``) over random filters and random datagrams, and is judged
against python-can's own filter rule and the bus's decoder: a datagram the program drops
is never one the bus would return (the safety rule: when unsure, pass it up), and every
unwanted frame in python-can's own layout is dropped (the point of it). Then the kernel
runs it on real sockets and must agree with the interpreter, datagram by datagram.
"""

from __future__ import annotations

import random
import time
import types
from collections.abc import Iterator
from typing import Any

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message
from can.typechecking import CanFilter
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gateway.config import CanConfig
from gateway.transport.bus import acceptance_filters, open_bus
from gateway.transport.udp_loopback import (
    BPF_MAX_INSNS,
    UDP_HEADER_BYTES,
    MalformedDatagramError,
    UdpLoopbackBus,
    datagram_filter_program,
    decode_datagram,
)
from lab.service_procs import random_group, random_port
from tests.transport import bpf_vm
from tests.transport.test_udp_loopback_fuzz import DATAGRAMS, valid_messages

UDP_HEADER = bytes(UDP_HEADER_BYTES)  # what the filter sees before the datagram
SENTINEL_ID = 0x7E5
RECEIVE_TIMEOUT_S = 5.0


def _gateway_filters() -> list[CanFilter]:
    """The filters of the identifiers the gateway receives, as the service opens its bus."""
    filters = acceptance_filters({0x0A0, 0x0C8, 0x1E0, 0x1E1})
    assert filters is not None
    return filters


GATEWAY_FILTERS = _gateway_filters()


def _python_returns(datagram: bytes, filters: list[CanFilter]) -> bool:
    """Tell whether the bus returns ``datagram`` from a peer: python-can's rule, our checks."""
    try:
        msg = decode_datagram(datagram, timestamp=1.0, is_rx=True)
    except MalformedDatagramError:
        return False
    rule = types.SimpleNamespace(_filters=filters or None)
    return msg.is_error_frame or bool(can.BusABC._matches_filters(rule, msg))  # type: ignore[arg-type]


def _kernel_keeps(program: list[Any], datagram: bytes) -> bool:
    return bpf_vm.run(program, UDP_HEADER + datagram) != 0


IDS = st.one_of(st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF),
                st.sampled_from([0, 0x7F, 0x80, 0xFF, 0x100, 0xFFFF, 0x10000, 0x7FF,
                                 0x1FFFFFFF]),
                st.integers(-(2**40), 2**40))
MASKS = st.one_of(st.sampled_from([0x7FF, 0x1FFFFFFF, 0, 0x700, 0xFFFFFFFF, 2**40 - 1, -1]),
                  st.integers(0, 2**32), st.integers(-(2**40), 2**40))


@st.composite
def can_filters(draw: st.DrawFn) -> list[CanFilter]:
    """python-can filter lists: exact, masked, per width or both, never-matching."""
    out: list[CanFilter] = []
    for _ in range(draw(st.integers(1, 6))):
        entry: dict[str, Any] = {"can_id": draw(IDS), "can_mask": draw(MASKS)}
        if draw(st.booleans()):
            entry["extended"] = draw(st.booleans())
        out.append(entry)  # type: ignore[arg-type]
    return out


@st.composite
def near_layout(draw: st.DrawFn) -> bytes:
    """python-can's own datagrams, then one byte changed, cut short, or with an int stamp."""
    msg = draw(valid_messages())
    msg.timestamp = draw(st.floats(allow_nan=False) | st.integers(0, 2**40).map(float))
    packed = bytearray(pack_message(msg))
    action = draw(st.sampled_from(["flip", "cut", "int stamp", "as is"]))
    if action == "flip":
        at = draw(st.integers(0, min(len(packed), 100) - 1))
        packed[at] = draw(st.integers(0, 255))
    elif action == "cut":
        del packed[draw(st.integers(0, len(packed) - 1)):]
    elif action == "int stamp":
        fields = msgpack.unpackb(bytes(packed), raw=False)
        fields["timestamp"] = draw(st.integers(0, 2**33))
        packed = bytearray(msgpack.packb(fields, use_bin_type=True))
    return bytes(packed)


ANY_DATAGRAM = st.one_of(DATAGRAMS, near_layout())


@settings(max_examples=600, suppress_health_check=[HealthCheck.too_slow])
@given(can_filters(), ANY_DATAGRAM)
@example([{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}],
         pack_message(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"1")))
def test_the_kernel_never_drops_a_frame_the_bus_returns(filters: list[CanFilter],
                                                       datagram: bytes) -> None:
    """Safety: whatever the filters and the datagram, a drop is a drop python-can makes."""
    program = datagram_filter_program(filters)
    if program is None:
        return  # nothing attached: Python does all the filtering
    if not _kernel_keeps(program, datagram):
        assert not _python_returns(datagram, filters)


@settings(max_examples=400)
@given(can_filters(), valid_messages(), st.floats(allow_nan=False, allow_infinity=False))
@example([{"can_id": 2**33 + 0x100, "can_mask": 2**40 - 1}],  # a bit above the identifier
         can.Message(arbitration_id=0x100, is_extended_id=False, data=b""), 0.0)
@example([{"can_id": 0x100, "can_mask": 0x7FF, "extended": True}],
         can.Message(arbitration_id=0x100, is_extended_id=False, data=b""), 0.0)
def test_every_unwanted_frame_in_python_cans_layout_is_dropped(
        filters: list[CanFilter], msg: can.Message, stamp: float) -> None:
    """The point of it: what pack_message writes is kept exactly when the bus wants it."""
    program = datagram_filter_program(filters)
    msg.timestamp = stamp
    datagram = pack_message(msg)
    if program is None:
        # Only filters that pass everything, or cannot be read, need no program.
        assert any(f["can_mask"] & 0xFFFFFFFF == 0 and "extended" not in f
                   and not (f["can_id"] & f["can_mask"]) >> 32 for f in filters)
        return
    assert _kernel_keeps(program, datagram) == _python_returns(datagram, filters)


@settings(max_examples=300)
@given(can_filters(), valid_messages())
@example([{"can_id": 0x900, "can_mask": 0xFFF, "extended": False}],  # 0x100 in 11 bits
         can.Message(arbitration_id=0x100, is_extended_id=False, data=b""))
def test_the_identifier_set_decides_as_python_cans_loop(filters: list[CanFilter],
                                                        msg: can.Message) -> None:
    """The bus's set lookup for whole-identifier filters is python-can's filter rule."""
    group, port = random_group(), random_port()
    with UdpLoopbackBus(channel=group, port=port, can_filters=filters) as bus:
        got = bus._accept(pack_message(msg), ("127.0.0.1", 1), 1.0)
        rule = types.SimpleNamespace(_filters=filters)
        wanted = msg.is_error_frame or can.BusABC._matches_filters(rule, msg)  # type: ignore[arg-type]
        assert (got is not None) == wanted


@pytest.mark.parametrize("flag", ["is_extended_id", "is_remote_frame", "is_error_frame"])
def test_a_flag_that_is_no_boolean_goes_up_to_be_counted(flag: str) -> None:
    """python-can's layout with a flag of another type: kept, so the bus counts it."""
    program = datagram_filter_program(GATEWAY_FILTERS)
    assert program is not None
    unwanted = pack_message(can.Message(arbitration_id=0x123, is_extended_id=False,
                                        data=bytes(8)))
    assert not _kernel_keeps(program, unwanted)
    key = msgpack.packb(flag)
    at = unwanted.index(key) + len(key)
    spoiled = unwanted[:at] + msgpack.packb(1) + unwanted[at + 1:]
    assert _kernel_keeps(program, spoiled)
    with pytest.raises(MalformedDatagramError, match="flag not a boolean"):
        decode_datagram(spoiled, timestamp=1.0, is_rx=True)


def test_filters_that_pass_everything_or_cannot_be_read_need_no_program() -> None:
    """No filters, a mask of 0, a field that is no integer, too many filters: no program."""
    assert datagram_filter_program(None) is None
    assert datagram_filter_program([]) is None
    assert datagram_filter_program([{"can_id": 0x100, "can_mask": 0x7FF},
                                    {"can_id": 0, "can_mask": 0}]) is None
    assert datagram_filter_program([{"can_id": 0x100, "can_mask": 0x7FF}]) is not None
    bad: Any = [{"can_id": "0x100", "can_mask": 0x7FF}]
    assert datagram_filter_program(bad) is None
    many: list[CanFilter] = [{"can_id": i, "can_mask": 0x7FF, "extended": True}
                             for i in range(BPF_MAX_INSNS // 4)]
    assert datagram_filter_program(many) is None


# --- the kernel runs the program ----------------------------------------------------------


@pytest.fixture
def endpoint() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    return random_group(), random_port()


@pytest.fixture
def raw_sender(endpoint: tuple[str, int]) -> Iterator[Any]:
    """A function that sends one datagram to the group from a plain confined socket."""
    group, port = endpoint
    tx = UdpLoopbackBus(channel=group, port=port)
    sock = tx._loopback.send_socket
    try:
        yield lambda datagram: sock.sendto(datagram, (group, port))
    finally:
        tx.shutdown()


def _queued(bus: UdpLoopbackBus, sentinel: bytes) -> list[bytes]:
    """The datagrams the kernel queued on ``bus``'s socket, up to the sentinel."""
    got: list[bytes] = []
    deadline = time.monotonic() + RECEIVE_TIMEOUT_S
    while time.monotonic() < deadline:
        result = bus._loopback.recv(0.1)
        if result is None:
            continue
        if result[0] == sentinel:
            return got
        got.append(result[0])
    pytest.fail("the sentinel datagram never arrived")


def _diverse_datagrams(seed: int, n: int) -> list[bytes]:
    """python-can frames of every id width and kind, near misses of the layout, garbage."""
    rng = random.Random(seed)
    out = []
    for i in range(n):
        kind = i % 6
        extended = kind in (1, 4)
        arbitration_id = rng.choice([0x0A0, 0x0C8, 0x1E0, 0x1E1, 0x7F, 0x80, 0xFF, 0x100,
                                     rng.randrange(0x800)])
        if extended:
            arbitration_id = rng.choice([arbitration_id, 0xFFFF, 0x10000,
                                         rng.randrange(0x20000000)])
        msg = can.Message(timestamp=rng.random() * 1e9, arbitration_id=arbitration_id,
                          is_extended_id=extended, is_error_frame=kind == 2,
                          is_remote_frame=kind == 3, dlc=8 if kind == 3 else None,
                          data=None if kind == 3 else rng.randbytes(8))
        packed = bytearray(pack_message(msg))
        if kind == 5:
            packed[rng.randrange(min(len(packed), 100))] = rng.randrange(256)
        out.append(bytes(packed))
    out += [b"", b"\x8b", rng.randbytes(30), rng.randbytes(200)]
    return out


def test_the_kernel_runs_the_program_as_the_interpreter_does(
        endpoint: tuple[str, int], raw_sender: Any) -> None:
    """Datagram by datagram, the kernel keeps exactly what the interpreter keeps."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port, can_filters=GATEWAY_FILTERS,
                        kernel_filter=True) as bus:
        assert bus.kernel_filtered
        program = datagram_filter_program(GATEWAY_FILTERS)
        assert program is not None
        datagrams = _diverse_datagrams(seed=6, n=300)
        sentinel = pack_message(can.Message(arbitration_id=0x0A0, is_extended_id=False,
                                            data=b"sentinel"))
        for datagram in datagrams:
            raw_sender(datagram)
        raw_sender(sentinel)
        queued = _queued(bus, sentinel)
    expected = [d for d in datagrams if _kernel_keeps(program, d)]
    assert queued == expected
    assert len(expected) < len(datagrams)  # the kernel did drop something
    # ... and every frame the bus returns without the kernel's help is still among them.
    assert {d for d in datagrams if _python_returns(d, GATEWAY_FILTERS)} <= set(queued)


def test_the_service_bus_filters_in_the_kernel_and_returns_what_it_did(
        endpoint: tuple[str, int]) -> None:
    """open_bus on udp_loopback attaches the program; wanted frames still arrive in order."""
    group, port = endpoint
    cfg = CanConfig(interface="udp_loopback", channel=group, port=port)
    bus = open_bus(cfg, receive_ids={0x0A0, 0x1E0})
    assert isinstance(bus, UdpLoopbackBus)
    try:
        assert bus.kernel_filtered
        with UdpLoopbackBus(channel=group, port=port) as tx:
            for arbitration_id in (0x123, 0x0A0, 0x7FF, 0x1E0, 0x0A1, 0x0A0):
                tx.send(can.Message(arbitration_id=arbitration_id, is_extended_id=False,
                                    data=bytes([arbitration_id & 0xFF])))
            tx.send(can.Message(arbitration_id=0x088, is_extended_id=False,
                                is_error_frame=True, data=bytes(8)))
            got: list[tuple[int, bool]] = []
            deadline = time.monotonic() + RECEIVE_TIMEOUT_S
            while len(got) < 4 and time.monotonic() < deadline:
                msg = bus.recv(0.1)
                if msg is not None:
                    got.append((msg.arbitration_id, msg.is_error_frame))
            assert got == [(0x0A0, False), (0x1E0, False), (0x0A0, False), (0x088, True)]
            # Nothing else was queued: the kernel dropped the other identifiers.
            assert bus._loopback.recv(0.2) is None
    finally:
        bus.shutdown()


def test_clearing_the_filters_detaches_the_program(endpoint: tuple[str, int]) -> None:
    """set_filters(None) takes the program off: every identifier reaches the bus again."""
    group, port = endpoint
    only: list[CanFilter] = [{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}]
    with UdpLoopbackBus(channel=group, port=port, can_filters=only, kernel_filter=True) as rx, \
            UdpLoopbackBus(channel=group, port=port) as tx:
        attached = [rx.kernel_filtered]
        rx.set_filters(None)
        attached.append(rx.kernel_filtered)
        assert attached == [True, False]
        tx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        got = rx.recv(RECEIVE_TIMEOUT_S)
        assert got is not None
        assert got.arbitration_id == 0x101
        rx.set_filters(only)
        assert rx.kernel_filtered


def test_without_the_option_the_bus_filters_in_python_only(endpoint: tuple[str, int]) -> None:
    """The default keeps python-can's behaviour: unwanted datagrams reach the socket."""
    group, port = endpoint
    only: list[CanFilter] = [{"can_id": 0x100, "can_mask": 0x7FF}]
    with UdpLoopbackBus(channel=group, port=port, can_filters=only) as rx, \
            UdpLoopbackBus(channel=group, port=port) as tx:
        assert not rx.kernel_filtered
        tx.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        assert rx._loopback.recv(RECEIVE_TIMEOUT_S) is not None
