"""Codec fast path: the same bytes and raw values as cantools' own encode and decode calls."""

from __future__ import annotations

import dataclasses
import random
from typing import Any

import can
import cantools
import pytest
from cantools.autosar.end_to_end import apply_profile2_crc
from hypothesis import given
from hypothesis import strategies as st

from gateway.wire.codec import FRAME_TABLE, Codec, CodecTableError, _unpack_raw
from gateway.wire.dbc import dbc_path, load_database
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import Frame
from tests.wire.test_codec import FRAME_TYPES, frames_of

CODEC = Codec()
DB = load_database()
MESSAGES = [DB.get_message_by_name(FRAME_TABLE[t][0]) for t in FRAME_TYPES]
# Random payloads per message for the decode comparisons: enough to reach every decode
# outcome (frame, SNA, range) on every message, cheap enough for a unit test.
RANDOM_PAYLOADS = 400


def _cantools_signals(frame: Frame, counter: int) -> dict[str, float]:
    """The signal dictionary the codec used to hand to ``Message.encode(strict=True)``."""
    name, mapping = FRAME_TABLE[type(frame)]
    values = dataclasses.asdict(frame)
    data: dict[str, float] = {}
    for path, signal in mapping:
        group, _, field = path.rpartition(".")
        value = values[group][field] if group else values[field]
        data[signal] = float(value) if isinstance(value, float) else int(value)
    names = {s.name for s in DB.get_message_by_name(name).signals}
    if f"{name}_Counter" in names:
        data[f"{name}_Counter"] = counter
    if f"{name}_CRC" in names:
        data[f"{name}_CRC"] = 0
    return data


def _data_ids(message: Any) -> tuple[int, ...] | None:
    attribute = message.dbc.attributes.get("E2EDataIDs")
    return None if attribute is None else tuple(int(t, 16) for t in attribute.value.split())


def _protected(message: Any, payload: bytes) -> bytes:
    """``payload`` with the CRC cantools' apply_profile2_crc computes (if protected)."""
    ids = _data_ids(message)
    if ids is None:
        return payload
    out = apply_profile2_crc(payload, ids[payload[1] & 0x0F])
    assert out is not None
    return bytes(out)


@pytest.mark.parametrize("frame_type", FRAME_TYPES, ids=lambda t: t.__name__)
@given(data=st.data(), counter=st.integers(0, 15))
def test_encode_bytes_equal_cantools_strict_encode(frame_type: type[Frame], data: st.DataObject,
                                                   counter: int) -> None:
    """Codec.encode gives cantools' Message.encode(strict=True) bytes plus its profile 2 CRC."""
    frame = data.draw(frames_of(frame_type))
    message = DB.get_message_by_name(FRAME_TABLE[frame_type][0])
    expected = _protected(message, message.encode(_cantools_signals(frame, counter), strict=True))
    assert bytes(CODEC.encode(frame, counter).data) == expected


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_raw_unpack_equals_cantools_decode(message: Any) -> None:
    """The compiled-format unpack gives Message.decode(scaling=False) for random payloads."""
    spec = CODEC._by_id[message.frame_id]
    rng = random.Random(message.frame_id)
    for _ in range(RANDOM_PAYLOADS):
        payload = rng.randbytes(message.length)
        assert _unpack_raw(spec, payload) == message.decode(
            payload, decode_choices=False, scaling=False)


def _choice_raw(signal: Any, name: str) -> int | None:
    return next((int(r) for r, n in (signal.choices or {}).items() if str(n) == name), None)


def _check_against_cantools(message: Any, payload: bytes, result: object) -> str:
    """Compare one decode result with cantools' scaled and raw decode; return the outcome."""
    mapping = next(m for name, m in FRAME_TABLE.values() if name == message.name)
    raw = message.decode(payload, decode_choices=False, scaling=False)
    scaled = message.decode(payload, decode_choices=False)
    if isinstance(result, DecodeError):
        assert result.signal is not None
        signal = message.get_signal_by_name(result.signal)
        if result.kind is DecodeErrorKind.SNA:
            assert raw[result.signal] == _choice_raw(signal, "SNA")
        else:
            assert result.kind is DecodeErrorKind.RANGE
            assert not signal.minimum - 1e-9 <= scaled[result.signal] <= signal.maximum + 1e-9
        return result.kind.name
    assert isinstance(result, Decoded)
    values = dataclasses.asdict(result.frame)
    for path, name in mapping:
        group, _, field = path.rpartition(".")
        got = values[group][field] if group else values[field]
        signal = message.get_signal_by_name(name)
        if got is None:  # an optional field: "not available" is the SNA raw value
            assert raw[name] == _choice_raw(signal, "SNA")
        elif isinstance(got, float):
            assert got == pytest.approx(scaled[name], abs=1e-9)
            assert signal.minimum <= got <= signal.maximum
        else:
            assert int(got) == raw[name]
    return "FRAME"


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_decode_agrees_with_cantools_on_random_payloads(message: Any) -> None:
    """Random payloads (with a valid CRC) decode to cantools' values, or to an SNA/range error."""
    rng = random.Random(~message.frame_id)
    outcomes = set()
    for _ in range(RANDOM_PAYLOADS):
        payload = _protected(message, rng.randbytes(message.length))
        msg = can.Message(arbitration_id=message.frame_id, is_extended_id=False, data=payload)
        outcomes.add(_check_against_cantools(message, payload, CODEC.decode(msg)))
    assert "FRAME" in outcomes  # values were compared, not only rejections
    assert outcomes <= {"FRAME", "SNA", "RANGE"}


def _codec_of(old: str, new: str) -> Codec:
    text = dbc_path().read_text()
    assert old in text
    return Codec(cantools.database.load_string(text.replace(old, new), database_format="dbc",
                                               strict=True))


def test_codec_rejects_a_range_that_does_not_fit_the_signal() -> None:
    """A DBC [min|max] wider than the signal's bits fails at construction, naming the signal."""
    with pytest.raises(CodecTableError, match=r"TorqueReductSlow: raw range \[0, 256\].*8 bits"):
        _codec_of("TorqueReductSlow : 25|9@1+ (0.390625,0) [0|100]",
                  "TorqueReductSlow : 25|8@1+ (0.390625,0) [0|100]")


def test_codec_rejects_what_cantools_strict_encode_would_reject() -> None:
    """A counter range that cannot hold 15 fails at construction, with cantools' reason."""
    with pytest.raises(CodecTableError, match=r"ASR: cantools' strict encode rejects.*ASR_Counter"):
        _codec_of("ASR_Counter : 8|4@1+ (1,0) [0|15]", "ASR_Counter : 8|4@1+ (1,0) [0|14]")
