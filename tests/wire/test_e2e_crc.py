"""E2E profile 2: the table-driven CRC8H2F against cantools' own profile 2 helpers."""

from __future__ import annotations

from collections.abc import Callable

import pytest
from cantools.autosar.end_to_end import apply_profile2_crc, compute_profile2_crc
from hypothesis import given
from hypothesis import strategies as st

from gateway.wire import e2e

# CRC-8/AUTOSAR in the CRC catalogue: poly 0x2F, init 0xFF, xorout 0xFF, check 0xDF.
CATALOGUE_CHECK_INPUT = b"123456789"
CATALOGUE_CHECK_VALUE = 0xDF
POLY = 0x2F

payloads = st.binary(min_size=e2e.MIN_PAYLOAD_BYTES, max_size=64)
data_ids = st.integers(0, 0xFF)
id_tables = st.lists(data_ids, min_size=16, max_size=16, unique=True).map(tuple)


def _bitwise_crc8h2f(data: bytes) -> int:
    """Textbook MSB-first CRC8 with poly 0x2F, init and xorout 0xFF (independent of both)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@given(payload=payloads, data_id=data_ids)
def test_table_crc_equals_cantools_compute_profile2_crc(payload: bytes, data_id: int) -> None:
    """crc8h2f gives cantools' compute_profile2_crc for any payload and data ID."""
    assert e2e.crc8h2f(payload, data_id) == compute_profile2_crc(payload, data_id)


def test_table_crc_equals_cantools_for_every_data_id_and_byte() -> None:
    """All 256 data IDs, and every value of every payload byte, agree with cantools."""
    for data_id in range(256):
        payload = bytes((0, data_id, 0x5A, 0xA5, 0xFF, 0x00, 0x3C, 0xC3))
        assert e2e.crc8h2f(payload, data_id) == compute_profile2_crc(payload, data_id)
    for position in range(1, 8):
        for value in range(256):
            single = bytearray(8)
            single[position] = value
            assert e2e.crc8h2f(bytes(single), 0x11) == compute_profile2_crc(bytes(single), 0x11)


def test_table_crc_matches_the_catalogue_check_value() -> None:
    """Bytes 1.. plus the data ID run through the catalogue's CRC-8/AUTOSAR: check 0xDF."""
    payload = b"\x00" + CATALOGUE_CHECK_INPUT[:-1]
    assert e2e.crc8h2f(payload, CATALOGUE_CHECK_INPUT[-1]) == CATALOGUE_CHECK_VALUE


@given(payload=payloads, data_id=data_ids)
def test_table_crc_equals_an_independent_bitwise_crc(payload: bytes, data_id: int) -> None:
    """The table was derived from crccheck correctly: a bit-by-bit CRC gives the same."""
    assert e2e.crc8h2f(payload, data_id) == _bitwise_crc8h2f(payload[1:] + bytes((data_id,)))


@given(payload=st.binary(min_size=8, max_size=8), ids=id_tables)
def test_protect_equals_cantools_apply_profile2_crc(payload: bytes, ids: tuple[int, ...]) -> None:
    """protect() writes the byte cantools' apply_profile2_crc writes, for the counter's ID."""
    data_id = ids[payload[e2e.COUNTER_BYTE] & e2e.COUNTER_MASK]
    expected = apply_profile2_crc(payload, data_id)
    assert expected is not None
    assert e2e.protect(payload, ids) == bytes(expected)
    assert e2e.expected_crc(payload, ids) == compute_profile2_crc(payload, data_id)


@given(payload=payloads, data_id=data_ids)
def test_reference_crc_is_cantools(payload: bytes, data_id: int) -> None:
    """reference_crc is cantools' helper as an int."""
    assert e2e.reference_crc(payload, data_id) == compute_profile2_crc(payload, data_id)


@pytest.mark.parametrize("call", [e2e.protect, e2e.expected_crc])
def test_short_payload_is_refused(call: Callable[[bytes, tuple[int, ...]], object]) -> None:
    """A payload without a counter byte is a ValueError, as with cantools' helpers."""
    with pytest.raises(ValueError, match="at least 2 bytes"):
        call(b"\x00", tuple(range(16)))
    with pytest.raises(ValueError, match="at least 2 bytes"):
        e2e.reference_crc(b"\x00", 1)
