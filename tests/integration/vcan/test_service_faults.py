"""The service on vcan0 against what a user does to a live bus: link loss and a flood.

The test process plays ESP, VCU and inverter (``lab.vehicle_peer``) on its own socket
on vcan0; ``ip`` and ``cangen`` do the damage, ``candump -L`` records what the service
sends, and cantools decodes that record. The waits are liveness bounds for a loaded
machine (or a UML guest on one CPU), not requirements on the service's timing.
"""

from __future__ import annotations

import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gateway.wire.frames import GatewayDiagnostics, GatewayState, InverterCommand
from lab.service_procs import ServiceProcess, start_gateway, write_gateway_config
from lab.vehicle_peer import PeerControls, VehiclePeer
from tests.integration.vcan.support import (
    CHANNEL,
    VCAN0,
    Candump,
    decode,
    e2e_valid,
    frame_id,
    kernel_stat,
    peer_bus,
    set_link,
)

pytestmark = [pytest.mark.vcan, pytest.mark.slow]

# A loaded machine, or a guest on one CPU whose partners time out now and then: the
# service itself needs a few cycles.
LIVENESS_S = 30.0
LINK_DOWN_S = 1.0  # long enough for every receive timeout of the fault table to run
FLOOD_S = 5.0
# The peer's driver demand (lab.vehicle_peer's default) with no ASR request: the most the
# gateway may command, at the DBC's TorqueCommand resolution (0.25 Nm).
DRIVER_DEMAND_NM = PeerControls().vcu.driver_torque_demand_nm
TORQUE_RESOLUTION_NM = 0.25
# cangen -g 0 for 5 s: four times the ASR rate (100 frames/s) at least. A UML guest on
# one loaded CPU manages about 1,000 frames/s, a native kernel far more.
MIN_FLOOD_FRAMES = int(4 * FLOOD_S * 100)


@dataclass
class Live:
    service: ServiceProcess
    peer: VehiclePeer


@pytest.fixture
def live(tmp_path: Path) -> Iterator[Live]:
    """The service on vcan0 with healthy partners, NORMAL and fault-free."""
    svc = start_gateway(write_gateway_config(tmp_path / "gateway.toml", VCAN0))
    bus = peer_bus(VCAN0)
    peer = VehiclePeer(bus).start()
    try:
        assert _healthy(peer, time.monotonic()), svc.log_text()
        yield Live(svc, peer)
    finally:
        peer.stop()
        bus.shutdown()
        code = svc.stop()
        assert code == 0, svc.log_text()


def _healthy(peer: VehiclePeer, since_s: float) -> bool:
    diag = peer.wait_for(lambda d: d.state == GatewayState.NORMAL and d.faults.as_bits() == 0,
                         LIVENESS_S, GatewayDiagnostics, since_s)
    return diag is not None


def test_link_down_and_up_is_one_episode_reported_and_recovered(live: Live) -> None:
    """ip link set vcan0 down/up: bus.down and bus.up, Fault_BusError, then NORMAL again."""
    svc, peer = live.service, live.peer
    mark = svc.line_count()
    set_link(up=False)
    try:
        down = svc.wait_event("bus.down", LIVENESS_S, after=mark)
        time.sleep(LINK_DOWN_S)
    finally:
        set_link(up=True)
    up_at = time.monotonic()
    up = svc.wait_event("bus.up", LIVENESS_S, after=mark, episode=down["episode"])
    assert down["kind"] in ("receive_failed", "send_failed"), down
    assert up["outage_s"] >= LINK_DOWN_S * 0.5, up
    assert svc.proc.poll() is None  # survived
    # The episode is reported in GW_Diagnostics once the bus works again (fault table).
    flagged = peer.wait_for(lambda d: d.faults.bus_error, LIVENESS_S, GatewayDiagnostics,
                            up_at)
    assert flagged is not None, svc.log_text()
    assert _healthy(peer, time.monotonic()), svc.log_text()
    assert len(svc.events("bus.down")) == 1


def test_a_flood_on_the_asr_id_is_counted_and_never_raises_the_torque(
        live: Live, tmp_path: Path) -> None:
    """cangen random payloads on ASR at full rate for 5 s; bounded torque, then recovery."""
    svc, peer = live.service, live.peer
    asr = frame_id("ASR")
    with Candump(tmp_path / "flood.log") as dump:
        received0 = kernel_stat("RXF")
        flood = subprocess.Popen(["cangen", CHANNEL, "-g", "0", "-I", f"{asr:03X}", "-L", "8",
                                  "-D", "r"], stderr=subprocess.PIPE, text=True)
        try:
            time.sleep(FLOOD_S)
            still_flooding = flood.poll() is None
        finally:
            flood.send_signal(signal.SIGINT)
            _, err = flood.communicate(timeout=10)
        flooded = kernel_stat("RXF") - received0
        after_flood = time.monotonic()
        assert still_flooding, f"cangen stopped early: {err}"
        assert svc.proc.poll() is None, svc.log_text()
        assert _healthy(peer, after_flood), svc.log_text()
        back = peer.wait_for(lambda c: abs(c.torque_command_nm - DRIVER_DEMAND_NM)
                             <= TORQUE_RESOLUTION_NM, LIVENESS_S, InverterCommand,
                             after_flood)
        assert back is not None, svc.log_text()
    assert flooded >= MIN_FLOOD_FRAMES
    frames = decode(dump.messages(), {frame_id("GW_InverterCommand"),
                                      frame_id("GW_Diagnostics")})
    commands = [f for f in frames if f.name == "GW_InverterCommand"]
    assert commands
    assert all(e2e_valid(f.name, f.data) for f in commands)
    # Never above what the driver asked for (random frames that pass E2E by chance can
    # only lower the ceiling: an ASR flood holds its most restrictive request).
    worst = max(f.signals["TorqueCommand"] for f in commands)
    assert worst <= DRIVER_DEMAND_NM + TORQUE_RESOLUTION_NM, worst
    # The bad frames are counted (RxErrorCount saturates at its DBC maximum).
    counts = [f.signals["RxErrorCount"] for f in frames if f.name == "GW_Diagnostics"]
    assert max(counts) - counts[0] >= min(1000, flooded // 100), counts
    assert svc.events("rx.rejected")
