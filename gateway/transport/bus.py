"""Open the configured CAN bus: one factory for the service, the simulation and the tools.

``socketcan`` gets kernel acceptance filters (the kernel drops every other identifier before
Python sees it); ``udp_loopback`` too, through a socket filter on its datagrams (and in
software for what that filter cannot read); ``virtual`` applies them in software.
"""

from __future__ import annotations

import errno
from collections.abc import Collection

import can
from can.typechecking import CanFilter

from gateway.config import CanConfig
from gateway.transport.udp_loopback import UdpLoopbackBus

__all__ = ["MAX_STANDARD_ID", "BusOpenError", "acceptance_filters", "open_bus"]

# 11-bit identifiers: every frame of dbc/asr_gateway.dbc is a standard frame.
MAX_STANDARD_ID = 0x7FF
# Mask with every identifier bit set: a filter passes exactly one identifier.
EXACT_MATCH_MASK = 0x7FF

_ERRNO_HINTS = {
    errno.EAFNOSUPPORT: "the kernel has no CAN support; load the can and can_raw modules",
    errno.ENODEV: "no such network interface; create it, e.g. ip link add vcan0 type vcan",
    errno.ENETDOWN: "the interface is down; ip link set <name> up",
    errno.EPERM: "permission denied",
    errno.EACCES: "permission denied",
}


class BusOpenError(Exception):
    """The CAN bus could not be opened; the caller may retry later."""

    def __init__(self, interface: str, channel: str, reason: str) -> None:
        self.interface = interface
        self.channel = channel
        self.reason = reason
        super().__init__(f"cannot open CAN bus {interface} channel {channel!r}: {reason}")


def acceptance_filters(receive_ids: Collection[int] | None) -> list[CanFilter] | None:
    """Exact-match filters for standard ``receive_ids``; None (receive all) for None.

    An empty collection yields no filter list either: python-can treats an empty list as
    "receive everything", so a caller that wants nothing must not open a bus.

    :raises ValueError: for an identifier outside 0..0x7FF
    """
    if receive_ids is None:
        return None
    bad = sorted(i for i in receive_ids if not 0 <= i <= MAX_STANDARD_ID)
    if bad:
        msg = f"receive ids must be standard 11-bit identifiers (0..0x7FF), got {bad}"
        raise ValueError(msg)
    if not receive_ids:
        msg = "receive_ids is empty: a bus that accepts no frame is never useful"
        raise ValueError(msg)
    return [{"can_id": i, "can_mask": EXACT_MATCH_MASK, "extended": False}
            for i in sorted(set(receive_ids))]


def _reason(error: BaseException) -> str:
    """Say why opening failed, following the cause chain down to the OS error if any."""
    text = str(error) or type(error).__name__
    cause: BaseException | None = error
    while cause is not None:
        if isinstance(cause, OSError) and cause.errno in _ERRNO_HINTS:
            return f"{text}: {_ERRNO_HINTS[cause.errno]}"
        cause = cause.__cause__
    return text


def open_bus(cfg: CanConfig, *, receive_ids: Collection[int] | None = None) -> can.BusABC:
    """Open the python-can bus described by ``cfg``.

    :param cfg: interface, channel and (for udp_loopback) port
    :param receive_ids: standard identifiers to receive; None receives every frame
    :raises BusOpenError: when the interface is missing or unavailable (naming interface,
        channel and the reason), so the service can retry with backoff
    :raises ValueError: for a receive id that is not a standard identifier
    """
    filters = acceptance_filters(receive_ids)
    try:
        if cfg.interface == "udp_loopback":
            return UdpLoopbackBus(channel=cfg.channel, port=cfg.port, can_filters=filters,
                                  receive_own_messages=False, kernel_filter=True)
        if cfg.interface == "virtual":
            return can.Bus(interface="virtual", channel=cfg.channel, can_filters=filters,
                           receive_own_messages=False, ignore_config=True)
        # socketcan: the bitrate belongs to the link (ip link / systemd-networkd), not to
        # the socket; the filters go to the kernel through CAN_RAW_FILTER.
        return can.Bus(interface="socketcan", channel=cfg.channel, can_filters=filters,
                       ignore_config=True)
    except (OSError, can.CanError, ValueError) as error:
        raise BusOpenError(cfg.interface, cfg.channel, _reason(error)) from error
