"""AUTOSAR end-to-end protection, profile 2, as VW uses it on classic CAN.

Layout of every protected frame (``E2EProfile`` = ``P02`` in the DBC): byte 0 is the
CRC8, the low nibble of byte 1 is the alive counter 0..15. The CRC runs over bytes
1..7 followed by one data-ID byte; the data ID is taken from the message's 16-entry
``E2EDataIDs`` list, indexed by the counter of the frame. The CRC arithmetic is
cantools' own (:mod:`cantools.autosar.end_to_end`, CRC8H2F: polynomial 0x2F), not a
hand-written one.

Why profile 2 and not profile 1:

- The frames are 8-byte classic CAN frames. Profile 2's fixed layout (an 8-bit CRC in
  byte 0, the counter in byte 1) suits them. It is the layout VW powertrain frames use
  (CRC plus "BZ" alive counter with a magic byte per counter, as in opendbc's
  Volkswagen safety code). An ESP taken from a VW-group car expects it.
- Profile 1 mixes one fixed data ID into the CRC for each message. Profile 2 mixes a
  different data ID for each counter value. A frame copied onto another CAN id
  (masquerading, mis-routing in a gateway), or a sender stuck on one counter value,
  fails the CRC at many more points of the counter cycle.
- Profile 2 has CRC8H2F, the AUTOSAR 8-bit CRC meant for E2E, where profile 1 has the
  older SAE J1850 CRC8. cantools implements profile 2 directly.

A counter bit is protected twice: flipping it changes the payload *and* selects
another data ID, and for an unlucky pair of IDs the two changes can cancel in the
CRC. The DBC's data-ID tables are chosen so that this never happens (tests flip
every bit of every protected frame at every counter value).

Speed: crccheck, which cantools' helpers call, shifts one bit at a time (about 5 us per
frame, a third of the receive path). :func:`crc8h2f` runs the same CRC one byte at a time
from a 256-entry table. The table, the initial register and the final XOR are not typed
in: they are computed at import from crccheck's own ``Crc8Autosar`` (the class cantools'
profile 2 helpers use), and the import checks the table-driven CRC against cantools'
:func:`~cantools.autosar.end_to_end.compute_profile2_crc` on a test vector. The tests
compare the two on random payloads for every data ID.
"""

from __future__ import annotations

from typing import Final

from cantools.autosar.end_to_end import compute_profile2_crc
from crccheck.crc import Crc8Autosar

COUNTER_MODULO: Final = 16  # the profile 2 alive counter is 4 bits wide: 0..15, then 0
DATA_ID_COUNT: Final = COUNTER_MODULO  # one data ID per counter value
CRC_BYTE: Final = 0  # profile 2 keeps the CRC8 in byte 0
COUNTER_BYTE: Final = 1  # ... and the counter in the low nibble of byte 1
COUNTER_MASK: Final = 0x0F
MIN_PAYLOAD_BYTES: Final = 2  # a CRC byte and a counter byte
BYTE_VALUES: Final = 256


def _crc8h2f_parameters() -> tuple[tuple[int, ...], int, int]:
    """Byte table, initial register and final XOR of CRC8H2F, taken from crccheck.

    crccheck's ``calc(data, initvalue=r)`` starts from register ``r`` and XORs the final
    value. From register 0 the empty input gives the final XOR alone, and one byte ``b``
    gives the register after shifting ``b`` through the polynomial (the table entry),
    XORed with it. The default start (no ``initvalue``) gives the initial register.
    """
    xor_out = int(Crc8Autosar.calc(b"", initvalue=0))
    initial = int(Crc8Autosar.calc(b"")) ^ xor_out
    table = tuple(int(Crc8Autosar.calc(bytes((b,)), initvalue=0)) ^ xor_out
                  for b in range(BYTE_VALUES))
    return table, initial, xor_out


_CRC_TABLE, _CRC_INITIAL, _CRC_XOR_OUT = _crc8h2f_parameters()


def crc8h2f(payload: bytes, data_id: int) -> int:
    """Profile 2 CRC8 of ``payload`` for ``data_id``: bytes 1.. then the data-ID byte.

    The same value as cantools' ``compute_profile2_crc(payload, data_id)`` for a payload of
    at least :data:`MIN_PAYLOAD_BYTES`, from a table instead of bit by bit.
    """
    table = _CRC_TABLE
    crc = _CRC_INITIAL
    for byte in payload[1:]:
        crc = table[crc ^ byte]
    return table[crc ^ data_id] ^ _CRC_XOR_OUT


def reference_crc(payload: bytes, data_id: int) -> int:
    """Compute the CRC with cantools' profile 2 helper (slow; the table is held to it)."""
    crc = compute_profile2_crc(payload, data_id)
    if crc is None:  # cantools returns None only for payloads shorter than two bytes
        msg = f"profile 2 needs at least {MIN_PAYLOAD_BYTES} bytes, got {len(payload)}"
        raise ValueError(msg)
    return int(crc)


# The standard CRC-8/AUTOSAR check input, as a payload with a dummy CRC byte in front.
_SELF_TEST_PAYLOAD: Final = b"\x00" + b"123456789"[:-1]
_SELF_TEST_DATA_ID: Final = ord("9")
if crc8h2f(_SELF_TEST_PAYLOAD, _SELF_TEST_DATA_ID) != reference_crc(_SELF_TEST_PAYLOAD,
                                                                    _SELF_TEST_DATA_ID):
    msg = "the table-driven CRC8H2F disagrees with cantools' compute_profile2_crc"
    raise RuntimeError(msg)


class E2EConfigError(ValueError):
    """The DBC's E2E attributes of a message are unusable."""


def parse_data_ids(text: str, message_name: str) -> tuple[int, ...]:
    """Parse the ``E2EDataIDs`` attribute: 16 distinct hex bytes separated by spaces."""
    try:
        ids = tuple(int(token, 16) for token in text.split())
    except ValueError as exc:
        msg = f"{message_name}: E2EDataIDs {text!r} is not a list of hex bytes: {exc}"
        raise E2EConfigError(msg) from None
    if len(ids) != DATA_ID_COUNT:
        msg = f"{message_name}: E2EDataIDs has {len(ids)} entries, profile 2 needs {DATA_ID_COUNT}"
        raise E2EConfigError(msg)
    if any(not 0 <= i <= 0xFF for i in ids):
        msg = f"{message_name}: E2EDataIDs {text!r} has an entry outside 0x00..0xFF"
        raise E2EConfigError(msg)
    if len(set(ids)) != DATA_ID_COUNT:
        msg = f"{message_name}: E2EDataIDs {text!r} repeats an entry; all 16 must differ"
        raise E2EConfigError(msg)
    return ids


def counter_of(payload: bytes) -> int:
    """Alive counter of a profile 2 frame (0..15), read where the profile puts it."""
    return payload[COUNTER_BYTE] & COUNTER_MASK


def _check_length(payload: bytes) -> None:
    if len(payload) < MIN_PAYLOAD_BYTES:
        msg = f"profile 2 needs at least {MIN_PAYLOAD_BYTES} bytes, got {len(payload)}"
        raise ValueError(msg)


def expected_crc(payload: bytes, data_ids: tuple[int, ...]) -> int:
    """CRC8 the frame should carry in byte 0, for the data ID its counter selects."""
    _check_length(payload)
    return crc8h2f(payload, data_ids[payload[COUNTER_BYTE] & COUNTER_MASK])


def protect(payload: bytes, data_ids: tuple[int, ...]) -> bytes:
    """Return the payload with its profile 2 CRC written into byte 0.

    The counter must already be in the payload: it selects the data ID.
    """
    _check_length(payload)
    crc = crc8h2f(payload, data_ids[payload[COUNTER_BYTE] & COUNTER_MASK])
    return bytes((crc,)) + payload[1:]


def counter_delta(received: int, last: int) -> int:
    """Frames the counter advanced by since ``last`` (0..15, modulo the wrap 15 -> 0)."""
    return (received - last) % COUNTER_MODULO
