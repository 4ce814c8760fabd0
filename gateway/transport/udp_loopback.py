"""python-can interface ``udp_loopback``: the UDP multicast bus confined to this machine.

python-can's ``udp_multicast`` joins and sends on the machine's default network interface,
so its frames leave the machine. This bus reuses that code (the msgpack wire format, the
receive path with kernel timestamps, the CAN FD handling) and replaces only the sockets.
Every socket it opens is configured, before it is bound or used, with

* ``IP_MULTICAST_IF`` = 127.0.0.1 (multicast leaves through ``lo``),
* ``IP_MULTICAST_TTL`` = 0 (the kernel never transmits the datagram on a link),
* ``IP_MULTICAST_LOOP`` = 1 (local members receive it),
* ``SO_BINDTODEVICE`` = ``lo`` on Linux (no route through another device, and only datagrams
  that arrived on ``lo`` are delivered),

and the receiving socket joins the group on 127.0.0.1 only. Any number of processes on the
same group and port receive each other's frames (``SO_REUSEADDR``/``SO_REUSEPORT``).

A bus sends from its own socket bound to an ephemeral port on 127.0.0.1, so the source
address tells its own frames from the others': with ``receive_own_messages=False`` (the
default) they are dropped, with ``True`` they are returned with ``is_rx=False``.

Receiving is cheap for the datagrams a bus does not want. The acceptance filters
(``can_filters``) are applied here, not in ``BusABC.recv``, so a datagram the filters
drop (or an own frame, a malformed datagram, an FD frame on a classic bus) is skipped
inside one ``recv`` call, and the next one is read at once. Upstream, ``recv(0)`` returns
``None`` after the first unwanted datagram even when a wanted one is queued behind it,
and every datagram costs the caller another wake-up of its event loop. With
``timeout=0`` the socket is read without ``select`` (``MSG_DONTWAIT``), one system call per
datagram instead of two. What a bus returns is the same: the frames that match its
filters, in order. Filters that name whole identifiers (the gateway's) are a set lookup.

With ``kernel_filter=True`` (as the service opens it) the kernel applies the filters too,
with a socket filter (:func:`datagram_filter_program`), and drops an unwanted frame
before it is queued: it wakes nobody and costs no system call. The filter reads
python-can's own layout only and passes up whatever it cannot judge, so the checks
below still see every datagram that might be wanted.

Every datagram is checked field by field before it becomes a ``can.Message``
(:func:`decode_datagram`: exactly python-can's fields, booleans for the flags, an integer
identifier within 11 or 29 bits, bytes for the data, a DLC that matches it, FD-only flags
only on FD frames). Anything else is dropped and counted (``malformed_datagrams``, per
reason in ``malformed_reasons``); nothing a peer sends makes ``recv`` raise. Error frames
pass the acceptance filters as on SocketCAN, where python-can subscribes to every error
class: their identifier holds error classes, not a message identifier.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import ipaddress
import logging
import socket
import struct
import sys
import time

import can
import msgpack
from can.interfaces.udp_multicast.bus import (
    SO_TIMESTAMPNS,
    WSAEINVAL,
    GeneralPurposeUdpMulticastBus,
    UdpMulticastBus,
)
from can.interfaces.udp_multicast.utils import is_msgpack_installed, pack_message
from can.typechecking import AutoDetectedConfig, CanFilters

__all__ = [
    "DEFAULT_GROUP",
    "DEFAULT_PORT",
    "LOOPBACK_ADDRESS",
    "LOOPBACK_DEVICE",
    "MULTICAST_TTL_HOST_ONLY",
    "LoopbackMulticastSocket",
    "MalformedDatagramError",
    "UdpLoopbackBus",
    "datagram_filter_program",
    "decode_datagram",
    "parse_group",
]

log = logging.getLogger(__name__)

LOOPBACK_ADDRESS = "127.0.0.1"
# Linux names the loopback device "lo" in every network namespace.
LOOPBACK_DEVICE = b"lo"
# TTL 0: the kernel hands the datagram to local group members and drops it before any link.
MULTICAST_TTL_HOST_ONLY = 0
# python-can's default IPv4 group (administratively scoped 239/8) and port, so the stock
# tools' habits carry over.
DEFAULT_GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4
DEFAULT_PORT = 43113
# The largest frame (CAN FD, 64 data bytes) packs to under 200 bytes of msgpack.
MAX_DATAGRAM_BYTES = 4096
# linux/in.h IP_MULTICAST_ALL; Python's socket module does not export it. 0 = deliver only
# the groups this socket joined, not every group some socket on the host joined.
_IP_MULTICAST_ALL = 49
_IS_LINUX = sys.platform == "linux"
# One recv call skips at most this many unwanted datagrams before it returns to its caller
# (which then calls again while its timeout lasts): a flood of foreign frames cannot hold
# an event-loop callback for long. 64 datagrams take about 0.5 ms.
MAX_SKIPPED_PER_RECV = 64
NS_PER_S = 1_000_000_000
# Identifier ranges of can.Message: 11-bit standard, 29-bit extended.
MAX_STANDARD_ID = 0x7FF
MAX_EXTENDED_ID = 0x1FFFFFFF
MAX_CLASSIC_DATA_BYTES = 8
# The payload lengths a CAN FD frame can have (ISO 11898-1 DLC 0..15).
FD_DATA_LENGTHS = frozenset({0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64})
# Exactly the keys python-can's pack_message writes; anything else is not one of its frames.
DATAGRAM_FIELDS = frozenset({
    "timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
    "channel", "dlc", "data", "is_fd", "bitrate_switch", "error_state_indicator",
})
# A reason's detail quotes at most this much of what a peer sent (it goes to a debug log).
MAX_DETAIL_CHARS = 80
_NUMBER_TYPES = (int, float)
_CHANNEL_TYPES = (str, int)
_FLAG_FIELDS = ("is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                "bitrate_switch", "error_state_indicator")


class MalformedDatagramError(ValueError):
    """A datagram on the group that is not a well-formed python-can frame; ``reason`` says why.

    The reasons are a small fixed set (they key the bus's per-reason counts).
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def decode_datagram(data: bytes, *, timestamp: float, is_rx: bool) -> can.Message:
    """Turn one datagram into a :class:`can.Message`, checking every field first.

    A well-formed datagram is a msgpack map with exactly python-can's fields: booleans for
    the flags, an integer identifier within 11 or 29 bits, bytes for the data, a DLC equal
    to the data length (classic: at most 8; FD: one of the FD lengths; remote: no data and
    a DLC of at most 8), FD-only flags only on FD frames, and no remote error or remote FD
    frame. The sender's timestamp is replaced by ``timestamp`` (the receive time, s).

    :raises MalformedDatagramError: naming the first field that is wrong
    """
    try:
        obj = msgpack.unpackb(data, raw=False)
    except Exception as exc:  # noqa: BLE001 - msgpack raises many types (format, depth, UTF-8)
        raise MalformedDatagramError("not msgpack", type(exc).__name__) from None
    # Nearly every datagram on the group is a well-formed frame: one pass of all the rules
    # builds it. Only a datagram that breaks one goes through them again one by one below,
    # to name the rule (a flood costs the fast pass, never the slow one, per good frame).
    if type(obj) is dict and obj.keys() == DATAGRAM_FIELDS:
        message = _well_formed_message(obj, timestamp, is_rx)
        if message is not None:
            return message
    if not isinstance(obj, dict):
        raise MalformedDatagramError("not a map", type(obj).__name__)
    keys = set(obj)
    if keys != DATAGRAM_FIELDS:
        missing = DATAGRAM_FIELDS - keys
        if missing:
            raise MalformedDatagramError("missing field", ", ".join(sorted(missing)))
        unknown = sorted(map(repr, keys - DATAGRAM_FIELDS))
        raise MalformedDatagramError("unknown field", ", ".join(unknown)[:MAX_DETAIL_CHARS])
    flags, arbitration_id, dlc, payload, channel = _typed_fields(obj)
    _check_shape(flags, dlc, payload)
    try:
        return can.Message(timestamp=timestamp, arbitration_id=arbitration_id,
                           is_extended_id=flags["is_extended_id"],
                           is_remote_frame=flags["is_remote_frame"],
                           is_error_frame=flags["is_error_frame"], channel=channel, dlc=dlc,
                           data=payload, is_fd=flags["is_fd"], is_rx=is_rx,
                           bitrate_switch=flags["bitrate_switch"],
                           error_state_indicator=flags["error_state_indicator"], check=True)
    except (TypeError, ValueError) as exc:  # python-can's own checks, should ours miss one
        raise MalformedDatagramError("refused by can.Message", str(exc)) from None


def _well_formed_message(obj: dict[str, object], timestamp: float,
                         is_rx: bool) -> can.Message | None:
    """Build the frame of a map with exactly python-can's keys if it keeps every rule.

    The rules are those of :func:`_typed_fields` and :func:`_check_shape` in one pass;
    None (one is broken) sends the caller to them to learn which one.
    """
    ext, remote, error = obj["is_extended_id"], obj["is_remote_frame"], obj["is_error_frame"]
    fd, brs, esi = obj["is_fd"], obj["bitrate_switch"], obj["error_state_indicator"]
    arbitration_id, dlc, payload = obj["arbitration_id"], obj["dlc"], obj["data"]
    channel = obj["channel"]
    if not (type(ext) is bool and type(remote) is bool and type(error) is bool
            and type(fd) is bool and type(brs) is bool and type(esi) is bool
            and type(arbitration_id) is int
            and 0 <= arbitration_id <= (MAX_EXTENDED_ID if ext else MAX_STANDARD_ID)
            and type(dlc) is int and type(payload) is bytes
            and type(obj["timestamp"]) in _NUMBER_TYPES
            and (channel is None or type(channel) in _CHANNEL_TYPES)):
        return None
    assert channel is None or isinstance(channel, str | int)
    if remote:
        shaped = not (error or fd or brs or esi or payload) and 0 <= dlc <= MAX_CLASSIC_DATA_BYTES
    elif fd:
        shaped = dlc == len(payload) and dlc in FD_DATA_LENGTHS
    else:
        shaped = dlc == len(payload) and not (brs or esi) and dlc <= MAX_CLASSIC_DATA_BYTES
    if not shaped:
        return None
    try:
        return can.Message(timestamp=timestamp, arbitration_id=arbitration_id,
                           is_extended_id=ext, is_remote_frame=remote, is_error_frame=error,
                           channel=channel, dlc=dlc, data=payload, is_fd=fd, is_rx=is_rx,
                           bitrate_switch=brs, error_state_indicator=esi, check=True)
    except (TypeError, ValueError):
        return None  # the slow path names python-can's reason


def _typed_fields(obj: dict[str, object]) -> tuple[dict[str, bool], int, int, bytes,
                                                  str | int | None]:
    """Check each field's type and the identifier's range (raises MalformedDatagramError)."""
    flags = {}
    for name in _FLAG_FIELDS:
        value = obj[name]
        if type(value) is not bool:
            raise MalformedDatagramError("flag not a boolean", name)
        flags[name] = value
    arbitration_id, dlc, payload = obj["arbitration_id"], obj["dlc"], obj["data"]
    if type(arbitration_id) is not int:
        raise MalformedDatagramError("identifier not an integer", type(arbitration_id).__name__)
    limit = MAX_EXTENDED_ID if flags["is_extended_id"] else MAX_STANDARD_ID
    if not 0 <= arbitration_id <= limit:
        raise MalformedDatagramError("identifier out of range", hex(arbitration_id))
    if type(dlc) is not int:
        raise MalformedDatagramError("dlc not an integer", type(dlc).__name__)
    if type(payload) is not bytes:
        raise MalformedDatagramError("data not bytes", type(payload).__name__)
    stamp = obj["timestamp"]
    if type(stamp) not in _NUMBER_TYPES:
        raise MalformedDatagramError("timestamp not a number", type(stamp).__name__)
    channel = obj["channel"]
    if channel is not None and type(channel) not in _CHANNEL_TYPES:
        raise MalformedDatagramError("channel not a string or integer", type(channel).__name__)
    assert channel is None or isinstance(channel, str | int)
    return flags, arbitration_id, dlc, payload, channel


def _check_shape(flags: dict[str, bool], dlc: int, payload: bytes) -> None:
    """Check the length and flag rules of a CAN frame (raises MalformedDatagramError)."""
    fd = flags["is_fd"]
    if not fd and (flags["bitrate_switch"] or flags["error_state_indicator"]):
        raise MalformedDatagramError("FD flag on a classic frame")
    if flags["is_remote_frame"]:
        if flags["is_error_frame"] or fd:
            raise MalformedDatagramError("remote frame that is also an error or FD frame")
        if payload or not 0 <= dlc <= MAX_CLASSIC_DATA_BYTES:
            raise MalformedDatagramError("remote frame with data or a DLC above 8")
        return
    if dlc != len(payload):
        raise MalformedDatagramError("dlc differs from the data length",
                                     f"{dlc} != {len(payload)}")
    if fd:
        if len(payload) not in FD_DATA_LENGTHS:
            raise MalformedDatagramError("data length not an FD length", str(len(payload)))
    elif len(payload) > MAX_CLASSIC_DATA_BYTES:
        raise MalformedDatagramError("classic frame longer than 8 bytes", str(len(payload)))


# --- the acceptance filters in the kernel -------------------------------------------------
#
# A classic BPF socket filter (Linux SO_ATTACH_FILTER) lets the kernel drop a datagram the
# acceptance filters would drop before it is queued: it never wakes the reader, never costs
# a system call or an unpack. The program reads the msgpack that python-can's
# ``pack_message`` writes: a map of 11 entries whose first five are ``timestamp`` (a
# float64), ``arbitration_id`` (an unsigned integer), ``is_extended_id``,
# ``is_remote_frame`` and ``is_error_frame`` (booleans). It drops a datagram only when
# that layout is there byte for byte, the frame is not an error frame and no filter
# matches its identifier; anything else (another layout, another encoder, garbage, a
# datagram too short to hold the layout) goes up to the checks in Python. A datagram with
# that layout is either malformed or carries exactly those values (a map with 11 entries
# has no room for a repeated key beside the 11 it needs), so the filter never drops a
# frame the bus would return.

Insn = tuple[int, int, int, int]  # struct sock_filter: code, jump if true, if false, k

# asm-generic/socket.h; Python's socket module does not export them.
SO_ATTACH_FILTER = 26
SO_DETACH_FILTER = 27
# A UDP socket's filter sees the datagram behind the 8-byte UDP header.
UDP_HEADER_BYTES = 8
# linux/filter.h BPF_MAXINSNS; a conditional jump reaches at most 255 instructions ahead.
BPF_MAX_INSNS = 4096
BPF_MAX_JUMP = 255
# The return values: keep that many bytes (all of them), or drop.
BPF_KEEP = 0xFFFFFFFF
BPF_DROP = 0
# linux/bpf_common.h opcodes (class | size | mode, class | op | source).
BPF_LD_W_ABS, BPF_LD_H_ABS, BPF_LD_B_ABS = 0x20, 0x28, 0x30
BPF_LD_W_IND, BPF_LD_H_IND, BPF_LD_B_IND = 0x40, 0x48, 0x50
BPF_LD_W_LEN, BPF_LD_IMM, BPF_LD_MEM = 0x80, 0x00, 0x60
BPF_LDX_IMM, BPF_ST = 0x01, 0x02
BPF_ALU_AND_K = 0x54
BPF_JA, BPF_JEQ_K, BPF_JGE_K = 0x05, 0x15, 0x35
BPF_RET_K = 0x06
_LOAD_ABS = {4: BPF_LD_W_ABS, 2: BPF_LD_H_ABS, 1: BPF_LD_B_ABS}
_LOAD_IND = {4: BPF_LD_W_IND, 2: BPF_LD_H_IND, 1: BPF_LD_B_IND}
# Scratch memory slots of the program: the identifier, and 1 for an extended frame.
_ID_SLOT, _EXT_SLOT = 0, 1
# msgpack markers: a map of 11 entries, uint8/16/32 (positive fixints are below 0x80).
_FIXMAP_11 = 0x8B
_UINT8, _UINT16, _UINT32 = 0xCC, 0xCD, 0xCE
_FIXINT_END = 0x80
_FALSE, _TRUE = 0xC2, 0xC3
_U32 = 0xFFFFFFFF
# python-can's first five entries; the identifier's value is in between.
_HEAD = (bytes([_FIXMAP_11]) + msgpack.packb("timestamp") + b"\xcb")  # float64 marker
_TIMESTAMP_BYTES = 8
_ID_KEY = msgpack.packb("arbitration_id")
_EXT_KEY = msgpack.packb("is_extended_id")
_REMOTE_KEY = msgpack.packb("is_remote_frame")
_ERROR_KEY = msgpack.packb("is_error_frame")
_ID_AT = len(_HEAD) + _TIMESTAMP_BYTES + len(_ID_KEY)  # the identifier's marker byte
_LONGEST_ID = 5  # uint32: marker and 4 bytes
# The last byte the program reads: the is_error_frame value behind the longest identifier.
_LAST_BYTE = (_ID_AT + _LONGEST_ID + len(_EXT_KEY) + 1 + len(_REMOTE_KEY) + 1
              + len(_ERROR_KEY))


@functools.cache
def _python_can_layout() -> bool:
    """Tell whether python-can's ``pack_message`` still writes the layout the program reads."""
    probe = pack_message(can.Message(timestamp=0.5, arbitration_id=0x123,
                                     is_extended_id=False, data=b""))
    false = bytes([_FALSE])
    expected = (_HEAD + struct.pack(">d", 0.5) + _ID_KEY + msgpack.packb(0x123) + _EXT_KEY
                + false + _REMOTE_KEY + false + _ERROR_KEY + false)
    return probe.startswith(expected)


class _Assembler:
    """A classic BPF program under construction; jumps name labels, resolved at the end."""

    def __init__(self) -> None:
        self._code: list[tuple[int, str | None, str | None, int]] = []
        self._labels: dict[str, int] = {}

    def op(self, code: int, k: int = 0, *, jt: str | None = None, jf: str | None = None) -> None:
        """Append an instruction; ``jt``/``jf`` are labels (None: the next instruction)."""
        self._code.append((code, jt, jf, k))

    def jump(self, label: str) -> None:
        """Append an unconditional jump to ``label``."""
        self._code.append((BPF_JA, label, None, 0))

    def label(self, name: str) -> None:
        """Name the position of the next instruction."""
        self._labels[name] = len(self._code)

    def expect(self, offset: int, expected: bytes, *, indirect: bool, otherwise: str) -> None:
        """Compare the packet at ``offset`` (plus X if ``indirect``) with ``expected``."""
        loads = _LOAD_IND if indirect else _LOAD_ABS
        at = 0
        while at < len(expected):
            size = next(n for n in (4, 2, 1) if at + n <= len(expected))
            self.op(loads[size], offset + at)
            self.op(BPF_JEQ_K, int.from_bytes(expected[at:at + size], "big"), jf=otherwise)
            at += size

    def assemble(self) -> list[Insn] | None:
        """Resolve the labels; None if a jump is too long or the program too large."""
        out: list[Insn] = []
        for index, (code, jt, jf, k) in enumerate(self._code):
            offsets = [0 if t is None else self._labels[t] - index - 1 for t in (jt, jf)]
            if code == BPF_JA:
                out.append((code, 0, 0, offsets[0]))
                continue
            if not all(0 <= off <= BPF_MAX_JUMP for off in offsets):
                return None
            out.append((code, offsets[0], offsets[1], k))
        return out if len(out) <= BPF_MAX_INSNS else None


def _filter_tests(filters: CanFilters) -> list[tuple[bool | None, int, int]] | None:
    """Each filter as (extended or None for both, mask, value) on a 32-bit identifier.

    python-can's rule is ``(can_id ^ id) & can_mask == 0`` on unbounded integers; for an
    identifier below 2**32 that is ``id & mask32 == can_id & mask32`` when no bit of
    ``can_id & can_mask`` lies above bit 31, and never otherwise. A filter that never
    matches is left out; None when one matches every frame (nothing to drop) or cannot be
    read (python-can then raises on receive, as it always did).
    """
    tests: list[tuple[bool | None, int, int]] = []
    for entry in filters:
        can_id, mask = entry.get("can_id"), entry.get("can_mask")
        if type(can_id) is not int or type(mask) is not int:
            return None
        if (can_id & mask) >> 32:
            continue
        extended: bool | None = None
        if "extended" in entry:
            # python-can skips the filter when ``entry["extended"] != msg.is_extended_id``.
            sides = [side for side in (False, True) if entry["extended"] == side]
            if not sides:
                continue
            extended = sides[0]
        mask32 = mask & _U32
        if mask32 == 0 and extended is None:
            return None
        tests.append((extended, mask32, can_id & mask32))
    return tests


def datagram_filter_program(filters: CanFilters | None) -> list[Insn] | None:
    """Build the socket filter that drops what ``filters`` drop; None when none is needed.

    None also when the filters cannot be expressed (they pass every frame, a field is not
    an integer, the program would be too long) or when python-can's wire layout is not the
    one the program reads: the filters in Python then do all the work, as before.
    """
    if not filters or not _python_can_layout():
        return None
    tests = _filter_tests(filters)
    if tests is None:
        return None
    asm = _Assembler()
    _read_layout(asm)
    asm.label("pass")
    asm.op(BPF_RET_K, BPF_KEEP)
    asm.label("filters")
    for index, (extended, mask, value) in enumerate(tests):
        skip = f"filter {index + 1}"
        if extended is not None:
            asm.op(BPF_LD_MEM, _EXT_SLOT)
            asm.op(BPF_JEQ_K, int(extended), jf=skip)
        asm.op(BPF_LD_MEM, _ID_SLOT)
        asm.op(BPF_ALU_AND_K, mask)
        asm.op(BPF_JEQ_K, value, jf=skip)
        asm.op(BPF_RET_K, BPF_KEEP)
        asm.label(skip)
    asm.op(BPF_RET_K, BPF_DROP)
    return asm.assemble()


def _read_layout(asm: _Assembler) -> None:
    """Check python-can's layout; the identifier and the extended bit into scratch memory.

    Ends with a jump to ``filters`` for a data frame in that layout; everything else
    jumps to ``pass``, which must follow at once.
    """
    h = UDP_HEADER_BYTES
    # The kernel's checker refuses a load of scratch memory that some path reaches before
    # a store, and it follows paths on past a return: both slots are written first.
    asm.op(BPF_LD_IMM, 0)
    asm.op(BPF_ST, _ID_SLOT)
    asm.op(BPF_ST, _EXT_SLOT)
    asm.op(BPF_LD_W_LEN)
    asm.op(BPF_JGE_K, h + _LAST_BYTE + 1, jf="pass")
    asm.expect(h, _HEAD, indirect=False, otherwise="pass")
    asm.expect(h + len(_HEAD) + _TIMESTAMP_BYTES, _ID_KEY, indirect=False, otherwise="pass")
    _read_identifier(asm)
    at = h + _ID_AT + 1
    asm.expect(at, _EXT_KEY, indirect=True, otherwise="pass")
    at += len(_EXT_KEY)
    asm.op(BPF_LD_B_IND, at)
    asm.op(BPF_JEQ_K, _FALSE, jt="standard")
    asm.op(BPF_JEQ_K, _TRUE, jf="pass")
    asm.op(BPF_LD_IMM, 1)
    asm.jump("extended_known")
    asm.label("standard")
    asm.op(BPF_LD_IMM, 0)
    asm.label("extended_known")
    asm.op(BPF_ST, _EXT_SLOT)
    at += 1
    asm.expect(at, _REMOTE_KEY, indirect=True, otherwise="pass")
    at += len(_REMOTE_KEY)
    asm.op(BPF_LD_B_IND, at)
    asm.op(BPF_JEQ_K, _FALSE, jt="remote_known")
    asm.op(BPF_JEQ_K, _TRUE, jf="pass")
    asm.label("remote_known")
    at += 1
    asm.expect(at, _ERROR_KEY, indirect=True, otherwise="pass")
    at += len(_ERROR_KEY)
    # An error frame passes every identifier filter; a value that is no boolean goes up
    # to be counted as malformed.
    asm.op(BPF_LD_B_IND, at)
    asm.op(BPF_JEQ_K, _FALSE, jt="filters")


def _read_identifier(asm: _Assembler) -> None:
    """Store the identifier (a msgpack unsigned integer) and leave its length in X.

    X is the number of bytes behind the marker: the keys that follow are read X bytes
    further on. Any other marker jumps to ``pass``.
    """
    at = UDP_HEADER_BYTES + _ID_AT
    asm.op(BPF_LD_B_ABS, at)
    asm.op(BPF_JGE_K, _FIXINT_END, jf="fixint")
    asm.op(BPF_JEQ_K, _UINT8, jt="uint8")
    asm.op(BPF_JEQ_K, _UINT16, jt="uint16")
    asm.op(BPF_JEQ_K, _UINT32, jf="pass")
    asm.op(BPF_LD_W_ABS, at + 1)
    asm.op(BPF_LDX_IMM, 4)
    asm.jump("identifier")
    asm.label("uint16")
    asm.op(BPF_LD_H_ABS, at + 1)
    asm.op(BPF_LDX_IMM, 2)
    asm.jump("identifier")
    asm.label("uint8")
    asm.op(BPF_LD_B_ABS, at + 1)
    asm.op(BPF_LDX_IMM, 1)
    asm.jump("identifier")
    asm.label("fixint")  # the marker byte is the value
    asm.op(BPF_LDX_IMM, 0)
    asm.label("identifier")
    asm.op(BPF_ST, _ID_SLOT)


def _set_socket_filter(sock: socket.socket, program: list[Insn] | None) -> bool:
    """Attach ``program`` to ``sock`` (None: detach any); True when one is attached.

    A kernel that refuses the program leaves the filtering to Python (logged once).
    """
    if program is None:
        with contextlib.suppress(OSError):  # ENOENT: none was attached
            sock.setsockopt(socket.SOL_SOCKET, SO_DETACH_FILTER, 0)
        return False
    code = b"".join(struct.pack("HBBI", *insn) for insn in program)
    buffer = ctypes.create_string_buffer(code, len(code))
    # struct sock_fprog: the instruction count and a pointer; the kernel copies the code.
    fprog = struct.pack("HP", len(program), ctypes.addressof(buffer))
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError as error:
        log.warning("kernel socket filter refused (%s); filtering in Python only", error)
        return False
    return True


def _exact_identifiers(filters: CanFilters | None) -> frozenset[tuple[bool, int]] | None:
    """List the (extended, identifier) pairs ``filters`` pass, if each names whole ids.

    Then a set lookup decides what python-can's filter loop would. None when a filter
    masks out identifier bits (it passes a range): the loop decides then.
    """
    if not filters:
        return None
    wanted: set[tuple[bool, int]] = set()
    for entry in filters:
        can_id, mask = entry.get("can_id"), entry.get("can_mask")
        if type(can_id) is not int or type(mask) is not int:
            return None
        for extended in (False, True):
            if "extended" in entry and entry["extended"] != extended:
                continue
            width = MAX_EXTENDED_ID if extended else MAX_STANDARD_ID
            if mask & width != width:
                return None
            if not (can_id & mask) & ~width:  # else no identifier of this width matches
                wanted.add((extended, can_id & width))
    return frozenset(wanted)


def parse_group(channel: object) -> ipaddress.IPv4Address:
    """Return the IPv4 multicast group named by ``channel`` or raise ``ValueError`` saying why."""
    if not isinstance(channel, str):
        msg = f"udp_loopback channel must be an IPv4 multicast group as a string, got {channel!r}"
        raise ValueError(msg)
    try:
        addr = ipaddress.ip_address(channel.strip())
    except ValueError:
        msg = f"udp_loopback channel must be an IPv4 multicast group, got {channel!r}"
        raise ValueError(msg) from None
    if addr.version != 4:
        msg = f"udp_loopback is IPv4 only (loopback multicast on 127.0.0.1), got IPv6 group {addr}"
        raise ValueError(msg)
    if not addr.is_multicast:
        msg = f"udp_loopback channel must be an IPv4 multicast group (224.0.0.0/4), got {addr}"
        raise ValueError(msg)
    assert isinstance(addr, ipaddress.IPv4Address)
    return addr


def _confine_to_loopback(sock: socket.socket) -> None:
    """Set the options that keep every datagram of ``sock`` on ``lo`` (raises ``OSError``)."""
    loopback = socket.inet_aton(LOOPBACK_ADDRESS)
    if _IS_LINUX:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, LOOPBACK_DEVICE)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, loopback)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, MULTICAST_TTL_HOST_ONLY)
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)


def _enable_receive_timestamps(sock: socket.socket) -> bool:
    """Ask for nanosecond receive timestamps; False where the platform lacks them."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError as error:
        if error.errno in (errno.ENOPROTOOPT, errno.EINVAL, WSAEINVAL):
            return False
        raise
    return True


def _open_send_socket() -> socket.socket:
    """Open a confined socket bound to an ephemeral port on 127.0.0.1 (raises ``OSError``)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        _confine_to_loopback(sock)
        sock.bind((LOOPBACK_ADDRESS, 0))
    except OSError:
        sock.close()
        raise
    return sock


class LoopbackMulticastSocket(GeneralPurposeUdpMulticastBus):
    """python-can's multicast send/receive handler with both of its sockets confined to ``lo``.

    The receiving socket is bound to ``(group, port)`` and joined on 127.0.0.1; the sending
    socket is bound to ``127.0.0.1:<ephemeral>``, which is :attr:`own_address`.

    :raises can.CanInitializationError: if a socket cannot be opened or configured; nothing
        stays open in that case.
    """

    def __init__(self, group: str, port: int, max_buffer: int = MAX_DATAGRAM_BYTES) -> None:
        self._group_addr = parse_group(group)
        # The stock constructor resolves the group and calls _create_socket (below) for the
        # receiving socket; an IPv4 literal resolves to exactly one AF_INET candidate.
        super().__init__(str(self._group_addr), port, MULTICAST_TTL_HOST_ONLY, max_buffer)
        try:
            self._send_socket = _open_send_socket()
        except OSError as error:
            self._socket.close()
            msg = f"could not open the loopback send socket for {group}:{port}: {error}"
            raise can.CanInitializationError(msg) from error
        host, own_port = self._send_socket.getsockname()
        self.own_address: tuple[str, int] = (str(host), int(own_port))

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        """Open the receiving socket, confined to ``lo`` before it is bound or joined."""
        if address_family != socket.AF_INET:
            msg = f"udp_loopback is IPv4 only, got address family {address_family!r}"
            raise can.CanInitializationError(msg)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            _confine_to_loopback(sock)
            # Every process on the machine that uses this group and port gets each datagram.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            if _IS_LINUX:
                sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
            self.timestamp_nanosecond = _enable_receive_timestamps(sock)
            # Bound to the group, not to INADDR_ANY: only datagrams sent to this group and
            # port are delivered, never unicast to some address of the host.
            sock.bind((self.group, self.port))
            membership = socket.inet_aton(self.group) + socket.inet_aton(LOOPBACK_ADDRESS)
            sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
        except OSError as error:
            sock.close()
            msg = f"could not open the loopback multicast socket {self.group}:{self.port}: {error}"
            raise can.CanInitializationError(msg) from error
        return sock

    def recv(self, timeout: float | None = None) -> tuple[bytes, tuple[str, int], float] | None:
        """Receive one datagram, its sender and its kernel timestamp (s); None on timeout.

        ``timeout=0`` reads without waiting and without ``select``; otherwise as upstream.

        :raises can.CanOperationError: if the socket fails (e.g. the interface went down)
        """
        if timeout != 0 or not self.timestamp_nanosecond:
            result = super().recv(timeout)
            if result is None:
                return None
            data, sender, stamp = result
            return data, (str(sender[0]), int(sender[1])), stamp
        try:
            data, ancillary, _flags, sender = self._socket.recvmsg(
                self.max_buffer, self.received_ancillary_buffer_size, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as error:
            msg = f"failed to receive from the loopback socket: {error}"
            raise can.CanOperationError(msg) from error
        return data, sender, self._timestamp_s(ancillary)

    def _timestamp_s(self, ancillary: list[tuple[int, int, bytes]]) -> float:
        """Read the SO_TIMESTAMPNS receive time (s) from the ancillary data, as upstream does."""
        if len(ancillary) != 1:
            msg = "Only requested a single extra field but got a different amount"
            raise can.CanOperationError(msg)
        level, kind, payload = ancillary[0]
        if level != socket.SOL_SOCKET or kind != SO_TIMESTAMPNS:
            msg = "received control message type that was not requested"
            raise can.CanOperationError(msg)
        seconds, nanoseconds = struct.unpack(self.received_timestamp_struct, payload)
        if nanoseconds >= NS_PER_S:
            msg = f"Timestamp nanoseconds field was out of range: {nanoseconds} not less than 1e9"
            raise can.CanOperationError(msg)
        return float(seconds + nanoseconds * 1.0e-9)

    @property
    def receive_socket(self) -> socket.socket:
        """The socket bound to the group (for inspection and ``select``)."""
        return self._socket

    @property
    def send_socket(self) -> socket.socket:
        """The socket frames are sent from (for inspection)."""
        return self._send_socket

    def send(self, data: bytes, timeout: float | None = None) -> None:
        """Send ``data`` to every group member on this machine; blocks up to ``timeout`` s.

        :raises can.CanTimeoutError: if the datagram could not be sent within ``timeout``
        :raises can.CanOperationError: on any other socket error
        """
        if timeout != self._last_send_timeout:
            self._last_send_timeout = timeout
            self._send_socket.settimeout(timeout)
        try:
            sent = self._send_socket.sendto(data, self._send_destination)
        except TimeoutError:
            raise can.CanTimeoutError from None
        except OSError as error:
            msg = f"failed to send via the loopback socket: {error}"
            raise can.CanOperationError(msg) from error
        if sent < len(data):
            raise can.CanTimeoutError

    def shutdown(self) -> None:
        """Close both sockets; errors are logged, never raised."""
        super().shutdown()
        try:
            self._send_socket.close()
        except OSError as error:
            log.error("could not close the loopback send socket: %s", error)


class UdpLoopbackBus(UdpMulticastBus):
    """python-can's ``udp_multicast`` bus confined to loopback (interface ``udp_loopback``).

    :param channel: an IPv4 multicast group (224.0.0.0/4), e.g. ``"239.74.163.2"``
    :param port: the UDP port shared by every process on the bus
    :param receive_own_messages: also return frames this bus sent (with ``is_rx=False``)
    :param fd: accept and send CAN FD frames; with ``False`` FD frames are dropped on receive
        and refused on send
    :param can_filters: see :meth:`can.BusABC.set_filters` (applied in software, and with
        ``kernel_filter`` in the kernel as well)
    :param kernel_filter: on Linux, also let the kernel drop what the filters drop, with a
        socket filter (:func:`datagram_filter_program`), before it wakes the reader; the
        kernel then drops an unwanted datagram without counting it as malformed
    :raises ValueError: for a channel that is not an IPv4 multicast group, a bad port, or a
        ``hop_limit`` other than 0
    :raises can.CanInitializationError: if the sockets cannot be opened
    """

    def __init__(
        self,
        channel: str = DEFAULT_GROUP,
        port: int = DEFAULT_PORT,
        receive_own_messages: bool = False,
        fd: bool = True,
        can_filters: CanFilters | None = None,
        *,
        kernel_filter: bool = False,
        **kwargs: object,
    ) -> None:
        is_msgpack_installed()
        group = parse_group(channel)
        if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
            msg = f"udp_loopback port must be an integer in 1..65535, got {port!r}"
            raise ValueError(msg)
        hop_limit = kwargs.pop("hop_limit", MULTICAST_TTL_HOST_ONLY)
        if hop_limit != MULTICAST_TTL_HOST_ONLY:
            msg = f"udp_loopback always uses multicast TTL 0, got hop_limit={hop_limit!r}"
            raise ValueError(msg)
        self._receive_own_messages = bool(receive_own_messages)
        self._loopback = LoopbackMulticastSocket(str(group), port)
        self._multicast = self._loopback
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20
        self.channel_info = f"udp_loopback {group}:{port} on {LOOPBACK_DEVICE.decode()}"
        #: Datagrams on the group that were not python-can frames (dropped, counted).
        self.malformed_datagrams = 0
        #: The same, per reason (a fixed set of :class:`MalformedDatagramError` reasons).
        self.malformed_reasons: dict[str, int] = {}
        self._kernel_filter = bool(kernel_filter) and _IS_LINUX
        #: True while a socket filter does the filters' work in the kernel too.
        self.kernel_filtered = False
        self._wanted_ids: frozenset[tuple[bool, int]] | None = None
        # UdpMulticastBus.__init__ is skipped on purpose: it opens the stock socket, which
        # joins and sends on the default interface. BusABC.__init__ applies the filters.
        can.BusABC.__init__(self, str(group), can_filters=can_filters, **kwargs)

    @property
    def own_address(self) -> tuple[str, int]:
        """Source address (127.0.0.1, port) of the frames this bus sends."""
        return self._loopback.own_address

    def _apply_filters(self, filters: CanFilters | None) -> None:
        """python-can's hook for filters below the bus: the kernel's, and a set lookup.

        The filters in Python stay: the kernel passes up what its program cannot read.
        """
        self._wanted_ids = _exact_identifiers(filters)
        if self._kernel_filter:
            self.kernel_filtered = _set_socket_filter(self._loopback.receive_socket,
                                                      datagram_filter_program(filters))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """Return the next wanted frame (already filtered), skipping unwanted datagrams.

        Waits up to ``timeout`` s in all (``0``: only what is queued now, ``None``: for
        ever) and skips at most :data:`MAX_SKIPPED_PER_RECV` unwanted datagrams; then
        ``(None, False)`` lets ``BusABC.recv`` call again while its timeout lasts.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        wait = timeout
        for _ in range(MAX_SKIPPED_PER_RECV):
            result = self._loopback.recv(wait)
            if result is None:
                return None, False
            message = self._accept(*result)
            if message is not None:
                return message, True
            if deadline is not None:
                wait = max(0.0, deadline - time.monotonic())
        return None, False

    def _accept(self, data: bytes, sender: tuple[str, int], timestamp: float) -> can.Message | None:
        """Unpack ``data`` if this bus wants the frame, else return None; never raises.

        Wanted: not an own frame (unless asked for), well formed (:func:`decode_datagram`),
        FD only on an FD bus, and passing the acceptance filters. Error frames are not
        subject to the identifier filters, as on SocketCAN (python-can subscribes a
        socketcan bus to every error class): their identifier carries error classes, not a
        message identifier.
        """
        own = sender == self.own_address
        if own and not self._receive_own_messages:
            return None
        try:
            message = decode_datagram(data, timestamp=timestamp, is_rx=not own)
        except MalformedDatagramError as error:
            # A foreign datagram on the group must not stop the reader (a Notifier thread
            # ends on the first exception, a loop reader callback would raise into the
            # loop); it is counted and dropped.
            self._count_malformed(error.reason, sender, str(error))
            return None
        if self._can_protocol is not can.CanProtocol.CAN_FD and message.is_fd:
            return None
        if message.is_error_frame or self._filters is None:
            return message
        wanted = self._wanted_ids
        if wanted is not None:
            return message if (message.is_extended_id, message.arbitration_id) in wanted else None
        return message if self._matches_filters(message) else None

    def _count_malformed(self, reason: str, sender: tuple[str, int], detail: str) -> None:
        self.malformed_datagrams += 1
        self.malformed_reasons[reason] = self.malformed_reasons.get(reason, 0) + 1
        level = logging.WARNING if self.malformed_datagrams == 1 else logging.DEBUG
        log.log(level, "dropped malformed datagram #%d from %s: %s",
                self.malformed_datagrams, sender, detail)

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        return [{"interface": "udp_loopback", "channel": DEFAULT_GROUP}]
