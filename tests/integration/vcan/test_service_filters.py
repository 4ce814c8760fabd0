"""The service on socketcan vcan0: its kernel acceptance filters, seen from the kernel.

The kernel lists every CAN_RAW filter in /proc/net/can/rcvlist_* with the socket it
belongs to and how many frames it matched. The service's socket holds one exact-match
filter per id the DBC routes to the gateway and nothing that receives all frames, so
the frames a user sends on other ids with cansend and cangen pass the kernel (its
receive count rises) and never match: they never reach the service's process. One
frame on an accepted id does, and the service rejects and counts it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from lab.service_procs import ServiceProcess, start_gateway, write_gateway_config
from tests.integration.vcan.support import (
    CHANNEL,
    SFF_EXACT_MASK,
    VCAN0,
    RcvEntry,
    cansend,
    database,
    frame_id,
    gateway_rx_ids,
    kernel_stat,
    rcvlist,
    run_tool,
)

pytestmark = [pytest.mark.vcan, pytest.mark.slow]

FOREIGN_FRAMES = 500  # cangen frames on one id the gateway does not receive
STOP_OK = 0


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[ServiceProcess, set[str]]]:
    """The service on vcan0 and the kernel sockets that were there before it."""
    before = {e.socket for e in rcvlist("fil") + rcvlist("all") + rcvlist("sff")}
    svc = start_gateway(write_gateway_config(tmp_path / "gateway.toml", VCAN0))
    try:
        yield svc, before
    finally:
        code = svc.stop()
        assert code == STOP_OK, svc.log_text()


def _own(entries: list[RcvEntry], before: set[str]) -> list[RcvEntry]:
    return [e for e in entries if e.device == CHANNEL and e.socket not in before]


def test_the_kernel_holds_exact_filters_and_drops_every_other_id(
        service: tuple[ServiceProcess, set[str]]) -> None:
    """Exact-match filters for ASR, VCU_Demand, INV_Status, INV_Electrical; others stop there."""
    svc, before = service
    filters = _own(rcvlist("fil"), before)
    assert {e.can_id for e in filters} == set(gateway_rx_ids())
    assert {e.can_mask for e in filters} == {SFF_EXACT_MASK}
    assert len({e.socket for e in filters}) == 1, filters  # one socket holds them all
    sock = filters[0].socket
    assert not [e for e in rcvlist("all") + rcvlist("sff") if e.socket == sock]
    matched0 = sum(e.matches for e in filters)

    received0 = kernel_stat("RXF")
    foreign = sorted(m.frame_id for m in database().messages
                     if m.frame_id not in gateway_rx_ids())
    for can_id in [*foreign, 0x000, 0x123, 0x7FF]:
        cansend(can_id, bytes(8))
    cansend(frame_id("ASR"), bytes(8), extended=True)  # the ASR id, but as a 29-bit id
    run_tool("cangen", CHANNEL, "-I", "123", "-L", "8", "-D", "r", "-g", "0", "-n",
             str(FOREIGN_FRAMES))
    sent = len(foreign) + 4 + FOREIGN_FRAMES
    assert kernel_stat("RXF") - received0 >= sent  # the kernel saw them ...
    after = {e.can_id: e.matches for e in _own(rcvlist("fil"), before) if e.socket == sock}
    assert sum(after.values()) == matched0  # ... and passed none to the service
    assert not svc.events("rx.rejected")

    # One frame on an accepted id does reach the service: it fails E2E and is counted.
    mark = svc.line_count()
    cansend(frame_id("ASR"), bytes.fromhex("0011223344556677"))
    rejected = svc.wait_event("rx.rejected", 10.0, after=mark, frame_id=frame_id("ASR"))
    assert rejected["kind"] == "CRC"
    counts = {e.can_id: e.matches for e in _own(rcvlist("fil"), before) if e.socket == sock}
    assert counts[frame_id("ASR")] == after[frame_id("ASR")] + 1
