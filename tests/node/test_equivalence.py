"""One timed frame sequence, two shells: the service's bridge and the offline loop agree.

The same script of received frames (the partners' cycles, an ASR intervention, hostile
frames, an inverter outage, then a graceful stop) goes to the real bridge on a virtual
bus with a virtual clock, and to :func:`gateway.sim.run.offline.run_frames`. Both must
send the same frames: ids, bytes, order and send times, exactly.
"""

from __future__ import annotations

import asyncio

import can

from gateway.config import GatewayConfig
from gateway.node import GatewayNode
from gateway.sim.run.offline import run_frames
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
    WheelSpeeds,
)
from tests.service.virtual_rig import running_rig
from tests.service.virtual_time import VirtualClock, run

CODEC = Codec()
PERIOD_S = 0.010
PHASE_S = 0.005  # the partners' frames half a cycle after the gateway's
CYCLES = 300  # 3 s of partner traffic: more than the stop needs
STOP_CYCLE = 80  # the graceful stop begins during this cycle
INTERVENTION = range(10, 30)  # cycles with an ASR request
INVERTER_SILENT = range(45, 55)  # 100 ms without INV_Status: the inverter is lost
HOSTILE_CYCLE = 20
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)
REQUEST = AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                     torque_reduction_fast_pct=40.0, torque_reduct_slow_pct=60.0,
                     msr_torque_pct=0.0)


def _stamped(msg: can.Message, t: float) -> can.Message:
    msg.timestamp = t
    return msg


def script(first_s: float) -> list[tuple[float, can.Message]]:
    """The partners' frames from ``first_s`` on, every 10 ms (receive time s, message).

    The inverter's actual torque follows a fixed profile (not the gateway's output), so
    the sequence is the same whoever receives it.
    """
    tx = Transmitter(CODEC)
    out: list[tuple[float, can.Message]] = []
    last_asr: can.Message | None = None
    for k in range(CYCLES):
        t = first_s + k * PERIOD_S
        actual_nm = min(100.0, 5.0 * k) if k not in INTERVENTION else 60.0
        frames: list[Frame] = [
            REQUEST if k in INTERVENTION else NO_REQUEST,
            VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                      driver_torque_demand_nm=100.0, accelerator_pedal_pct=40.0),
        ]
        if k not in INVERTER_SILENT:
            frames.append(InverterStatus(InverterState.RUNNING, 1500.0 + 10.0 * k, actual_nm,
                                         actual_nm / 0.65, 0))
        frames.append(InverterElectrical(380.0, 20.0, 60.0, 50.0, 100.0))
        for frame in frames:
            msg = _stamped(tx.encode(frame), t)
            if isinstance(frame, AsrRequest):
                last_asr = msg
            out.append((t, msg))
        if k == HOSTILE_CYCLE:
            assert last_asr is not None
            t_bad = t + 0.001
            broken = bytearray(last_asr.data)
            broken[0] ^= 0xFF
            out += [
                (t_bad, can.Message(arbitration_id=last_asr.arbitration_id, data=broken,
                                    is_extended_id=False, timestamp=t_bad)),  # CRC
                (t_bad, can.Message(arbitration_id=last_asr.arbitration_id,
                                    data=bytes(last_asr.data), is_extended_id=False,
                                    timestamp=t_bad)),  # the same counter again
                (t_bad, _stamped(tx.encode(WheelSpeeds(10.0, 10.0, 10.0, 10.0)), t_bad)),
                (t_bad, can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False,
                                    timestamp=t_bad)),  # nobody's id
            ]
    return out


Sent = list[tuple[float, can.Message]]


def _through_the_bridge() -> tuple[float, float, float, Sent, GatewayNode]:
    """Run the script through the service's bridge.

    Returns the bridge's first cycle time, the script's first frame time, the stop time,
    what the bridge sent (send time, frame) and its node.
    """
    clock = VirtualClock()

    async def main() -> tuple[float, float, float, Sent, GatewayNode]:
        async with running_rig(clock, warm_up_s=0.0) as rig:
            sched = rig.bridge.schedule
            assert sched is not None
            assert rig.task is not None
            start_s = sched.start_s
            first_s = sched.deadline(sched.index + 1) + PHASE_S
            stop_s = first_s + STOP_CYCLE * PERIOD_S + 0.0025

            async def stop() -> None:
                await asyncio.sleep(stop_s - clock.now())
                rig.bridge.request_stop("equivalence")

            stopper = asyncio.create_task(stop())
            for t, msg in script(first_s):
                await asyncio.sleep(max(0.0, t - clock.now()))
                if rig.task.done():
                    break  # the graceful stop has ended: the bus is closed
                # A copy, stamped as the kernel stamps a received frame.
                rig.inject([can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                        is_extended_id=msg.is_extended_id,
                                        timestamp=clock.wall())])
            await stopper
            await asyncio.wait_for(asyncio.shield(rig.task), 5.0)
            assert rig.bridge.stopped_cleanly
            return start_s, first_s, stop_s, list(rig.bus.sent_at), rig.bridge.node

    return run(clock, main())


def _decoded(msg: can.Message) -> Frame:
    result = CODEC.decode(msg)
    assert isinstance(result, Decoded), result
    return result.frame


def _rows(sent: Sent) -> list[tuple[float, int, bytes]]:
    return [(t, m.arbitration_id, bytes(m.data)) for t, m in sent]


def test_the_bridge_and_the_offline_loop_send_the_same_frames_at_the_same_times() -> None:
    """Byte-equal output, frame by frame, at the same times, through the graceful stop."""
    start_s, first_s, stop_s, bridge_sent, bridge_node = _through_the_bridge()
    assert bridge_sent[0][0] == start_s  # the bridge's first cycle is the grid's origin
    # The offline loop gets the same script on the same grid, with the same stop.
    node = GatewayNode(GatewayConfig())
    offline_sent = run_frames(node, script(first_s), start_s=start_s,
                              end_s=first_s + CYCLES * PERIOD_S, stop_s=stop_s)
    assert _rows(offline_sent) == _rows(bridge_sent)
    # The script exercised what it is there for.
    assert node.counters.event_sends > 0
    assert node.counters.rx_errors == 2
    assert node.counters.rx_ignored == 2
    diags = [_decoded(m) for _, m in offline_sent
             if m.arbitration_id == CODEC.frame_id(GatewayDiagnostics)]
    assert any(isinstance(d, GatewayDiagnostics) and d.faults.inverter_lost for d in diags)
    cycle_times = {round(start_s + i * PERIOD_S, 9) for i in range(CYCLES + 10)}
    event_times = [t for t, m in offline_sent if round(t, 9) not in cycle_times
                   and m.arbitration_id == CODEC.frame_id(InverterCommand)]
    assert event_times
    assert isinstance(_decoded(offline_sent[-1][1]), GatewayDiagnostics)  # the stop's last
    assert node.last_output is not None
    assert node.last_output.safe_to_stop
    assert bridge_node.counters.event_sends == node.counters.event_sends
