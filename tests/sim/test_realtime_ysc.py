"""The vehicle process's loop with yaw control, on a virtual clock over python-can buses.

The real-time loop of ``asr-gateway vehicle`` (``run_realtime``) and a gateway node talk
over python-can's in-process ``virtual`` interface. The clock is virtual: the loop's
``sleep`` advances it and runs the gateway's cycles that fall due, so the test judges the
function (which frames cross, who brakes), not the machine's timing. Receive times are
the virtual clock's, as a SocketCAN receive stamp would be.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable

import can
import pytest

from gateway.config import CanConfig, GatewayConfig
from gateway.node import GatewayNode
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.realtime import RealtimeResult, receive_ids, run_realtime
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.swd import SWD
from gateway.sim.ysc_setup import controller_setup
from gateway.transport.bus import open_bus
from gateway.wire.codec import Codec
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import BrakeRequest

PARAMS = default_vehicle_params()
A_DEG = 27.2
CYCLE_S = 0.01
GATEWAY_PHASE_S = 0.005  # the gateway's grid half a cycle off the vehicle's
WET_MU = 0.5
_channels = itertools.count()


def _closed_loop(controller: str) -> tuple[RealtimeResult, int]:
    """SWD 6.5 A on a wet road (mu 0.5, where the van spins without yaw control) through the
    vehicle loop; (result, GW_BrakeRequest frames that were active)."""
    channel = f"ysc-virtual-{next(_channels)}"
    codec = Codec()
    setup = controller_setup(controller, PARAMS, GatewayConfig())
    node = GatewayNode(setup.cfg, codec, ysc_gains=setup.ysc_gains)
    vehicle_cfg = GatewayConfig(can=CanConfig(interface="virtual", channel=channel))
    vehicle_bus = open_bus(vehicle_cfg.can, receive_ids=receive_ids(codec))
    gateway_bus = can.Bus(interface="virtual", channel=channel)
    brake_id = codec.frame_id(BrakeRequest)
    state = {"now": 0.0, "next_cycle": GATEWAY_PHASE_S, "index": 0, "active_brakes": 0}

    def send(frames: tuple[can.Message, ...]) -> None:
        for msg in frames:
            if msg.arbitration_id == brake_id:
                decoded = codec.decode(msg)
                assert isinstance(decoded, Decoded)
                assert isinstance(decoded.frame, BrakeRequest)
                state["active_brakes"] += decoded.frame.active
            gateway_bus.send(msg)

    def gateway_until(t_s: float) -> None:
        """The gateway up to ``t_s``: every frame received so far, then each due cycle."""
        while state["next_cycle"] <= t_s:
            while (msg := gateway_bus.recv(timeout=0.0)) is not None:
                msg.timestamp = state["now"]
                send(node.on_message(msg, state["now"]).frames)
            state["now"] = state["next_cycle"]
            send(node.cycle(state["now"], int(state["index"])).frames)
            state["index"] += 1
            state["next_cycle"] += CYCLE_S
        while (msg := gateway_bus.recv(timeout=0.0)) is not None:
            msg.timestamp = t_s
            send(node.on_message(msg, t_s).frames)
        state["now"] = t_s

    clock: Callable[[], float] = lambda: state["now"]  # noqa: E731 - the loop's clock

    def sleep(dt_s: float) -> None:
        gateway_until(state["now"] + dt_s)

    options = dataclasses.replace(ScenarioOptions(), amplitude=6.5, swa_a_deg=A_DEG,
                                  mu=(WET_MU,))
    try:
        result = run_realtime(vehicle_bus, SWD, options, params=PARAMS, cfg=vehicle_cfg,
                              clock=clock, sleep=sleep, connect_timeout_s=1.0,
                              yaw_controller=setup.yaw_controller)
    finally:
        vehicle_bus.shutdown()
        gateway_bus.shutdown()
    return result, int(state["active_brakes"])


def _stable(result: RealtimeResult) -> bool:
    """Both yaw-rate ratio criteria of FMVSS 126 S5.2 passed (the displacement is not
    reachable on mu 0.5)."""
    return all(c.passed for c in result.criteria[:2])


def test_without_yaw_control_the_van_spins_on_the_wet_road() -> None:
    result, active_brake_requests = _closed_loop("none")
    assert not _stable(result)
    assert active_brake_requests == 0


@pytest.mark.parametrize("controller", ["esp", "generic"])
def test_yaw_control_keeps_the_van_stable_through_the_vehicle_process(controller: str) -> None:
    result, active_brake_requests = _closed_loop(controller)
    assert _stable(result), result.criteria
    assert result.stats.rx_errors == 0
    trace = result.trace.arrays()
    executed = result.vehicle.esp.brake_requests.executed_cycles
    if controller == "generic":
        # The gateway's requests crossed the bus and the ESP executed them.
        assert active_brake_requests > 0
        assert executed > 0
    else:
        assert active_brake_requests == 0
        assert executed == 0
        assert trace["ysc_active"].sum() > 0
        assert max(trace["brake_torque_fl_nm"].max(), trace["brake_torque_fr_nm"].max()) > 100.0
