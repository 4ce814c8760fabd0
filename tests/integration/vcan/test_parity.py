"""Parity: one functional scenario on udp_loopback and on socketcan vcan0, the same commands.

The same service (``asr-gateway run``) and the same scripted partners
(``lab.vehicle_peer``) run once on each bus: healthy traffic, an ASR reduction, its
release, an inverter that falls silent, and its return. At the end of each phase the
gateway's settled answer (intervention state, acknowledge, torque command, inverter
enable, gateway state, fault bits) must be the same on both buses. Only the bus
differs: the kernel's filters and SocketCAN's sockets against the loopback datagrams.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gateway.wire.frames import (
    GatewayDiagnostics,
    InverterCommand,
    TorqueFeedback,
)
from lab.service_procs import (
    BENCH_SETTINGS,
    Bus,
    loopback_bus,
    start_gateway,
    write_gateway_config,
)
from lab.vehicle_peer import Inject, PeerControls, VehiclePeer
from tests.integration.vcan.support import VCAN0, peer_bus

# The partners run on a 10 ms grid, and in a UML guest (one CPU for the service, the
# partners and the guest kernel) they miss it now and then: the gateway rightly reports
# them lost or invalid for a moment. That is the gateway's judgement at each frame's
# arrival, not this test's subject, so a phase counts as settled when its answer holds
# (see _settle), within a liveness bound.
pytestmark = [pytest.mark.vcan, pytest.mark.slow]

LIVENESS_S = 15.0  # a loaded machine or a UML guest; the service needs a few cycles
HOLD_S = 1.0  # each phase runs this long past the first sign of its answer
REFERENCE_NM = 260.0  # BENCH_SETTINGS: the fixed reference torque
# Of the reference (92 DBC steps of 0.390625 %): 93.4 Nm, below the driver's 100 Nm by
# less than the torque monitor's 10 Nm tolerance. The peer's inverter echoes the last
# command it read; when a loaded machine stalls it past the monitor's response window,
# a deeper step would leave its actual torque above the permissible one and latch a
# monitor trip (a right reaction to such an inverter, but not this test's subject).
ASR_TARGET_PCT = 92 * 0.390625
TORQUE_RESOLUTION_NM = 0.25

NO_REQUEST = PeerControls().asr
ASR_REDUCTION = dataclasses.replace(NO_REQUEST, asr_request=True, esp_intervention_active=True,
                                    torque_reduction_fast_pct=ASR_TARGET_PCT,
                                    torque_reduct_slow_pct=ASR_TARGET_PCT)
DEMAND_NM = PeerControls().vcu.driver_torque_demand_nm


INVERTER_LOST_BIT = 1 << 4  # Fault_InverterLost in GatewayFaults.as_bits()
NONE, REDUCTION = 0, 1  # InterventionState
NORMAL = 1  # GatewayState


@dataclasses.dataclass(frozen=True)
class Phase:
    """Controls to set, and what shows that the gateway's answer to them has settled."""

    name: str
    changes: dict[str, Any]
    settled: Callable[[Answer], bool]


@dataclasses.dataclass(frozen=True)
class Answer:
    """The gateway's latest frames: feedback, command and diagnostics."""

    intervention_state: int
    asr_ack: bool
    torque_command_nm: float
    enable: bool
    gateway_state: int
    faults: int


def _normal(torque_nm: float, state: int = NONE) -> Callable[[Answer], bool]:
    return lambda a: (a.gateway_state == NORMAL and a.faults == 0
                      and a.intervention_state == state
                      and abs(a.torque_command_nm - torque_nm) <= TORQUE_RESOLUTION_NM)


ASR_TORQUE_NM = REFERENCE_NM * ASR_TARGET_PCT / 100
PHASES = (
    Phase("healthy", {}, _normal(DEMAND_NM)),
    Phase("asr", {"asr": ASR_REDUCTION}, _normal(ASR_TORQUE_NM, REDUCTION)),
    Phase("released", {"asr": NO_REQUEST}, _normal(DEMAND_NM)),
    Phase("inverter_silent", {"inject": {"INV_Status": Inject.DROP,
                                         "INV_Electrical": Inject.DROP}},
          lambda a: bool(a.faults & INVERTER_LOST_BIT)),
    Phase("inverter_back", {"inject": {}}, _normal(DEMAND_NM)),
)
# The frames an answer is read from: the latest ones, a few cycles back at most.
RECENT_S = 0.2
POLL_S = 0.05


def _answer(peer: VehiclePeer, since_s: float) -> Answer | None:
    """The gateway's latest answer from the frames since ``since_s`` (None: not all seen)."""
    fb = peer.decoded(TorqueFeedback, since_s)
    cmd = peer.decoded(InverterCommand, since_s)
    diag = peer.decoded(GatewayDiagnostics, since_s)
    if not (fb and cmd and diag):
        return None
    f: TorqueFeedback = fb[-1][1]
    c: InverterCommand = cmd[-1][1]
    d: GatewayDiagnostics = diag[-1][1]
    return Answer(int(f.intervention_state), f.asr_ack, round(c.torque_command_nm, 2),
                  c.enable, int(d.state), d.faults.as_bits())


def _settle(peer: VehiclePeer, phase: Phase) -> Answer | None:
    """Wait (liveness bound) until the answer has settled as the phase expects; return it.

    Settled means: the phase's answer is there, and is there again ``HOLD_S`` later, when
    the rest of the answer has caught up. A partner that the machine stalled in between
    is rightly reported lost or invalid for a moment (the gateway judges every frame at
    its arrival); the wait then goes on, as an engineer at the bench would wait for the
    state to settle again. Only a phase that never settles within the bound fails.
    """
    deadline = time.monotonic() + LIVENESS_S
    while time.monotonic() < deadline:
        time.sleep(POLL_S)
        got = _answer(peer, time.monotonic() - RECENT_S)
        if got is not None and phase.settled(got):
            time.sleep(HOLD_S)
            held = _answer(peer, time.monotonic() - RECENT_S)
            if held is not None and phase.settled(held):
                return held
    return None


def _run(bus: Bus, tmp_path: Path) -> list[tuple[str, Answer | None]]:
    """The scenario on ``bus``: each phase's settled answer."""
    config = write_gateway_config(tmp_path / f"{bus.label}.toml", bus, extra=BENCH_SETTINGS)
    service = start_gateway(config)
    peer_side = peer_bus(bus)
    peer = VehiclePeer(peer_side).start()
    answers: list[tuple[str, Answer | None]] = []
    try:
        for phase in PHASES:
            peer.set(**phase.changes)
            got = _settle(peer, phase)
            assert got is not None, f"{bus.label} {phase.name}: not settled\n{service.log_text()}"
            answers.append((phase.name, got))
    finally:
        peer.stop()
        peer_side.shutdown()
        code = service.stop()
    assert code == 0, service.log_text()
    return answers


def test_udp_loopback_and_socketcan_give_the_same_command_sequence(tmp_path: Path) -> None:
    """Phase by phase the same settled answer on both buses."""
    loop_answers = _run(loopback_bus(), tmp_path)
    vcan_answers = _run(VCAN0, tmp_path)
    assert vcan_answers == loop_answers
    asr = dict(vcan_answers)["asr"]
    assert asr is not None
    assert asr.asr_ack
