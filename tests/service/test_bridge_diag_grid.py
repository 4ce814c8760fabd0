"""GW_Diagnostics keeps its 100 ms grid when the cyclic task skips cycles."""

from __future__ import annotations

import can
import pytest

from gateway.config import CanConfig, GatewayConfig
from gateway.service.runner import build_bridge
from gateway.wire.codec import Codec
from gateway.wire.frames import GatewayDiagnostics


def _diag_cycles(indices: list[int], monkeypatch: pytest.MonkeyPatch) -> list[int]:
    cfg = GatewayConfig(can=CanConfig(interface="virtual", channel="diag-grid"))
    bridge, _ = build_bridge(cfg, {})
    sent: list[can.Message] = []

    def capture(msg: can.Message) -> bool:
        sent.append(msg)
        return True

    monkeypatch.setattr(bridge.supervisor, "send", capture)
    diag_id = Codec().frame_id(GatewayDiagnostics)
    out = bridge._core.tick(0.0)  # one core output is all the cycles need
    with_diag = []
    for index in indices:
        before = len(sent)
        bridge._send_cycle(out, index)  # the send rule under test
        if any(m.arbitration_id == diag_id for m in sent[before:]):
            with_diag.append(index)
    return with_diag


def test_every_tenth_cycle_without_skips(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _diag_cycles(list(range(35)), monkeypatch) == [0, 10, 20, 30]


def test_a_skipped_diagnostics_cycle_is_sent_in_the_next_cycle_run(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Cycles 19 and 20 skipped by a stall: the frame due at 20 goes out at 21, then 30."""
    indices = [*range(19), 21, 22, 23, 29, 30, 31, 95, 96]
    assert _diag_cycles(indices, monkeypatch) == [0, 10, 21, 30, 95]
