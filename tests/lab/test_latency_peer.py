"""Latency peer: absolute deadlines without bursts, kernel arrival times, acceptance filters."""

from __future__ import annotations

import time

import can
import pytest

from gateway.config import CanConfig
from gateway.transport.bus import open_bus
from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.frames import (
    AsrRequest,
    InterventionState,
    InverterCommand,
    InverterMode,
    TorqueFeedback,
)
from lab.latency_peer import GATEWAY_IDS, Peer, drain, next_slot
from lab.service_procs import random_group, random_port

SETTLE_S = 0.2  # loopback datagrams are queued long before this


@pytest.mark.parametrize(("index", "elapsed", "expected"), [
    (0, 0.01, (1, 0)),  # on time: the next slot, due in a period
    (4, 4.6, (5, 0)),  # slot 4 ran late but slot 5 is still ahead: no skip
    (4, 5.3, (6, 1)),  # slot 5's deadline passed while slot 4 ran: wait for slot 6
    (4, 9.7, (10, 5)),  # a long stall: one set of frames at slot 10, not six at once
])
def test_next_slot_resumes_at_the_next_deadline_ahead(index: int, elapsed: float,
                                                      expected: tuple[int, int]) -> None:
    """A late peer resumes on the grid and never sends stale cycles back to back."""
    assert next_slot(index, elapsed) == expected


@pytest.fixture
def endpoint() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    return random_group(), random_port()


def _peer_bus(group: str, port: int) -> can.BusABC:
    """The bus as the peer opens it: the gateway's own factory, the gateway's ids only."""
    cfg = CanConfig(interface="udp_loopback", channel=group, port=port)
    return open_bus(cfg, receive_ids=GATEWAY_IDS)


def _command(torque_nm: float) -> InverterCommand:
    return InverterCommand(mode=InverterMode.TORQUE, enable=True, torque_command_nm=torque_nm,
                           iq_command_a=0.0, id_command_a=0.0, motoring_torque_limit_nm=260.0,
                           regen_torque_limit_nm=100.0)


def test_arrival_is_the_kernel_timestamp_not_the_read_time(endpoint: tuple[str, int]) -> None:
    """A response read late is timed at its arrival; the read delay is kept apart."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port) as gateway, \
            _peer_bus(group, port) as bus:
        peer = Peer(bus, 90.0, 20.0)
        peer.pending = (time.monotonic(), 100.0)
        gateway.send(peer.codec.encode(_command(100.0), 0))
        sent_s = time.monotonic()
        time.sleep(SETTLE_S)  # the peer is "not scheduled" while the response waits
        drain(bus, peer)
    (latency_ms,) = peer.latencies_ms
    assert latency_ms < (time.monotonic() - sent_s) * 1e3 - SETTLE_S * 1e3 / 2
    (delay_ms,) = peer.receive_delays_ms
    assert delay_ms >= SETTLE_S * 1e3 * 0.9


def test_peer_bus_passes_only_the_gateway_frames(endpoint: tuple[str, int]) -> None:
    """Unrelated ids (the background load) and ESP frames are filtered; commands pass."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port) as other, \
            _peer_bus(group, port) as bus:
        peer = Peer(bus, 90.0, 20.0)
        other.send(can.Message(arbitration_id=0x400, is_extended_id=False, data=bytes(8)))
        other.send(peer.codec.encode(AsrRequest(
            asr_request=False, msr_request=False, esp_intervention_active=False,
            torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
            msr_torque_pct=0.0), 0))
        other.send(peer.codec.encode(_command(50.0), 0))
        time.sleep(SETTLE_S)
        ids = []
        while (msg := bus.recv(timeout=0)) is not None:
            ids.append(msg.arbitration_id)
    assert ids == [peer.id_command]


def test_feedback_times_are_arrival_times(endpoint: tuple[str, int]) -> None:
    """Missed cycles are judged on when feedback reached the socket, not when it was read."""
    group, port = endpoint
    with UdpLoopbackBus(channel=group, port=port) as gateway, \
            _peer_bus(group, port) as bus:
        peer = Peer(bus, 90.0, 20.0)
        before = time.monotonic()
        gateway.send(peer.codec.encode(TorqueFeedback(
            asr_ack=False, msr_ack=False, intervention_state=InterventionState.NONE,
            actual_torque_pct=0.0, driver_demand_pct=0.0), 0))
        time.sleep(SETTLE_S)
        drain(bus, peer)
    (arrival,) = peer.feedback_times
    assert before - 0.001 <= arrival <= before + SETTLE_S / 2


class _SendLog:
    """Stands in for the bus where only sends matter."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def send(self, msg: can.Message) -> None:
        self.sent.append(msg)


def _peer_at_the_high_target() -> tuple[_SendLog, Peer]:
    """A peer whose last command already carries the torque of its high target."""
    log = _SendLog()
    peer = Peer(log, 90.0, 20.0)  # type: ignore[arg-type]
    peer.reference_nm = 260.0
    high_nm = peer.expected_nm(peer.high_bits)
    assert high_nm is not None
    peer.last_command = _command(high_nm)
    return log, peer


def test_a_step_without_response_is_counted_and_the_sequence_goes_on() -> None:
    """An unanswered step is counted at the next deadline; the next step is timed anew."""
    log, peer = _peer_at_the_high_target()
    start = time.monotonic()
    peer.cycle(start)  # settled at the high target
    assert not peer.settling
    peer.cycle(start)  # first step down, timed
    first = peer.pending
    assert first is not None
    peer.cycle(time.monotonic() + 0.01)  # no response within a period: unmatched
    assert (peer.unmatched, peer.bits) == (1, peer.high_bits - 2)
    assert peer.unmatched_times == [first[0]]
    assert peer.pending is not None
    assert peer.pending[0] > first[0]  # the new step has its own send time
    assert len(log.sent) == 3 * 4  # VCU, INV_Status, INV_Electrical, ASR per cycle


def test_a_step_sent_late_keeps_waiting_at_an_early_deadline() -> None:
    """A step sent just before the next deadline is not judged there; it is held."""
    log, peer = _peer_at_the_high_target()
    peer.cycle(time.monotonic())
    peer.cycle(time.monotonic())  # the step, sent now
    step_bits = peer.bits
    peer.cycle(time.monotonic() + 0.001)  # a deadline 1 ms later: held, not unmatched
    assert (peer.unmatched, peer.bits, peer.pending is not None) == (0, step_bits, True)
    asr_frames = [m for m in log.sent if m.arbitration_id == peer.codec.frame_id(AsrRequest)]
    assert asr_frames[-1].data[2:] == asr_frames[-2].data[2:]  # the same target again
