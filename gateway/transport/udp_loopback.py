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
filters, in order.

Every datagram is checked field by field before it becomes a ``can.Message``
(:func:`decode_datagram`: exactly python-can's fields, booleans for the flags, an integer
identifier within 11 or 29 bits, bytes for the data, a DLC that matches it, FD-only flags
only on FD frames). Anything else is dropped and counted (``malformed_datagrams``, per
reason in ``malformed_reasons``); nothing a peer sends makes ``recv`` raise. Error frames
pass the acceptance filters as on SocketCAN, where python-can subscribes to every error
class: their identifier holds error classes, not a message identifier.
"""

from __future__ import annotations

import errno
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
from can.interfaces.udp_multicast.utils import is_msgpack_installed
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
    if type(stamp) not in (int, float):
        raise MalformedDatagramError("timestamp not a number", type(stamp).__name__)
    channel = obj["channel"]
    if channel is not None and type(channel) not in (str, int):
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
    :param can_filters: see :meth:`can.BusABC.set_filters` (applied in software)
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
        # UdpMulticastBus.__init__ is skipped on purpose: it opens the stock socket, which
        # joins and sends on the default interface. BusABC.__init__ applies the filters.
        can.BusABC.__init__(self, str(group), can_filters=can_filters, **kwargs)

    @property
    def own_address(self) -> tuple[str, int]:
        """Source address (127.0.0.1, port) of the frames this bus sends."""
        return self._loopback.own_address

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
        if not message.is_error_frame and not self._matches_filters(message):
            return None
        return message

    def _count_malformed(self, reason: str, sender: tuple[str, int], detail: str) -> None:
        self.malformed_datagrams += 1
        self.malformed_reasons[reason] = self.malformed_reasons.get(reason, 0) + 1
        level = logging.WARNING if self.malformed_datagrams == 1 else logging.DEBUG
        log.log(level, "dropped malformed datagram #%d from %s: %s",
                self.malformed_datagrams, sender, detail)

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        return [{"interface": "udp_loopback", "channel": DEFAULT_GROUP}]
