"""The test partner ``lab.vehicle_peer``: an inverter that reports what it was commanded.

A peer whose receive thread is starved of CPU (a one-CPU guest under a cangen flood)
must not report an old command's torque once the new command is in its socket: the
gateway's torque monitor would rightly take that for an inverter that does not follow,
and latch a trip the real inverter would never cause.
"""

from __future__ import annotations

import time
from typing import Any

import can

from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import InverterCommand, InverterMode, InverterStatus
from lab.service_procs import random_group, random_port
from lab.vehicle_peer import PERIOD_S, VehiclePeer

CODEC = Codec()
STATUS_ID = CODEC.frame_id(InverterStatus)
# The starved receive thread reads its socket this often, longer than the send period:
# without the catch-up, a send tick falls between a command's arrival and its reading.
STARVED_POLL_S = 0.015
DELIVERED_S = 0.001  # a loopback datagram is in the peer's socket when sendto returns
TORQUES_NM = (40.0, 55.0, 70.0, 85.0, 100.0)
STATUS_FRAMES_EACH = 3
WAIT_S = 2.0  # liveness bound for the peer's next frames on a loaded machine


class StarvedReceive:
    """A bus whose ``recv`` reads the socket only every ``STARVED_POLL_S``, once switched on."""

    def __init__(self, bus: can.BusABC) -> None:
        self._bus = bus
        self.starved = False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if not self.starved:
            return self._bus.recv(timeout)
        time.sleep(STARVED_POLL_S)  # the frames wait in the socket meanwhile
        return self._bus.recv(0.0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


def _command(torque_nm: float) -> InverterCommand:
    return InverterCommand(mode=InverterMode.TORQUE, enable=True, torque_command_nm=torque_nm,
                           iq_command_a=torque_nm / 0.65, id_command_a=0.0,
                           motoring_torque_limit_nm=200.0, regen_torque_limit_nm=100.0)


def _next_statuses(gateway: can.BusABC, count: int) -> list[float]:
    found: list[float] = []
    deadline = time.monotonic() + WAIT_S
    while len(found) < count and time.monotonic() < deadline:
        msg = gateway.recv(0.05)
        if msg is None or msg.arbitration_id != STATUS_ID:
            continue
        decoded = CODEC.decode(msg)
        assert isinstance(decoded, Decoded)
        assert isinstance(decoded.frame, InverterStatus)
        found.append(decoded.frame.actual_torque_nm)
    return found


def _drain(gateway: can.BusABC) -> None:
    while gateway.recv(0.0) is not None:
        pass


def test_a_starved_peer_reports_the_command_already_in_its_socket() -> None:
    group, port = random_group(), random_port()
    gateway = UdpLoopbackBus(channel=group, port=port)
    peer_bus = StarvedReceive(UdpLoopbackBus(channel=group, port=port))
    peer = VehiclePeer(peer_bus).start()  # type: ignore[arg-type]
    tx = Transmitter(CODEC)
    try:
        gateway.send(tx.encode(_command(10.0)))
        assert 10.0 in _next_statuses(gateway, 5)
        peer_bus.starved = True
        for torque_nm in TORQUES_NM:
            gateway.send(tx.encode(_command(torque_nm)))
            time.sleep(DELIVERED_S)
            _drain(gateway)  # what the peer sent before the command was in its socket
            reported = _next_statuses(gateway, STATUS_FRAMES_EACH)
            assert reported == [torque_nm] * STATUS_FRAMES_EACH, (torque_nm, reported)
            time.sleep(PERIOD_S)
    finally:
        peer.stop()
        peer_bus.shutdown()
        gateway.shutdown()
