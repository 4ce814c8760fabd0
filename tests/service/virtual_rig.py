"""The bridge with the real core and codec on a descriptor bus, all on virtual time.

A :class:`Rig` runs ``Bridge.run()`` on a :class:`~tests.service.virtual_time.VirtualTimeLoop`
against :class:`~tests.service.fakes.FdBus` buses, and plays the ESP, the VCU and the
inverter itself: it stamps each frame it injects with the virtual wall clock, as the
kernel stamps a received frame. Nothing sleeps for real; a test says what costs time.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import math
from collections.abc import AsyncIterator, Callable, MutableMapping
from dataclasses import dataclass, field
from typing import Any

import can
from structlog.testing import capture_logs

from gateway.config import CanConfig, GatewayConfig
from gateway.service.bridge import Bridge
from gateway.service.logs import configure_logging, reset_logging
from gateway.service.runner import build_bridge
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)
from tests.service.fakes import FdBus
from tests.service.virtual_time import VirtualClock

PERIOD_S = 0.010  # every frame the partners send has this DBC cycle time
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)
DEMAND = VcuDemand(drive_direction=DriveDirection.FORWARD, brake_pedal_pressed=False,
                   driver_torque_demand_nm=100.0, accelerator_pedal_pct=40.0)


@dataclass
class Rig:
    """One bridge on virtual time; its buses, its log and the partners' transmitter."""

    clock: VirtualClock
    bridge: Bridge
    buses: list[FdBus]
    logs: list[MutableMapping[str, Any]]
    recv_cost: list[float]
    task: asyncio.Task[None] | None = None
    codec: Codec = field(default_factory=Codec)
    asr: AsrRequest = NO_REQUEST
    _tx: Transmitter = field(init=False)

    def __post_init__(self) -> None:
        self._tx = Transmitter(self.codec)

    @property
    def bus(self) -> FdBus:
        """The bus open now."""
        return self.buses[-1]

    def events(self, name: str) -> list[MutableMapping[str, Any]]:
        """Logged events named ``name``."""
        return [e for e in self.logs if e.get("event") == name]

    def encode(self, frame: Frame, *, stamp_s: float | None = None) -> can.Message:
        """``frame`` as the partner sends it (next counter), stamped as received at ``stamp_s``."""
        msg = self._tx.encode(frame)
        msg.timestamp = self.clock.wall() if stamp_s is None else stamp_s
        return msg

    def partner_frames(self, *, stamp_s: float | None = None) -> list[can.Message]:
        """One cycle of ASR, VCU_Demand, INV_Status and INV_Electrical (actual = command)."""
        cmd = self.last_command()
        actual = cmd.torque_command_nm if cmd is not None and cmd.enable else 0.0
        frames: list[Frame] = [
            self.asr,
            DEMAND,
            InverterStatus(state=InverterState.RUNNING, motor_speed_rpm=1500.0,
                           actual_torque_nm=actual, iq_actual_a=actual / 0.65, fault_code=0),
            InverterElectrical(dc_voltage_v=380.0, dc_current_a=20.0, motor_temperature_c=60.0,
                               inverter_temperature_c=50.0, torque_available_pct=100.0),
        ]
        return [self.encode(f, stamp_s=stamp_s) for f in frames]

    def inject(self, msgs: list[can.Message]) -> None:
        """Make ``msgs`` readable on the open bus, in order."""
        for msg in msgs:
            self.bus.inject(msg)

    async def run_partners(self, duration_s: float) -> None:
        """Send every partner frame each 10 ms (virtual) for ``duration_s``."""
        start = self.clock.now()
        k = 0
        while (due := start + k * PERIOD_S) < start + duration_s:
            await asyncio.sleep(max(0.0, due - self.clock.now()))
            self.inject(self.partner_frames())
            k += 1

    def sent(self, frame_type: type[Frame], since_s: float = -math.inf) -> list[tuple[float, Any]]:
        """(virtual send time, frame) of each ``frame_type`` the gateway sent, on every bus."""
        frame_id = self.codec.frame_id(frame_type)
        out = []
        for bus in self.buses:
            for t, msg in bus.sent_at:
                if t >= since_s and msg.arbitration_id == frame_id:
                    result = self.codec.decode(msg)
                    assert isinstance(result, Decoded), result
                    out.append((t, result.frame))
        out.sort(key=lambda item: item[0])
        return out

    def last_command(self) -> InverterCommand | None:
        """The last GW_InverterCommand the gateway sent."""
        for bus in reversed(self.buses):
            for _, msg in reversed(bus.sent_at):
                if msg.arbitration_id == self.codec.frame_id(InverterCommand):
                    result = self.codec.decode(msg)
                    if isinstance(result, Decoded) and isinstance(result.frame,
                                                                  InverterCommand):
                        return result.frame
        return None

    async def until(self, cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
        """Wait (virtual time) until ``cond()``."""
        async with asyncio.timeout(timeout_s):
            while not cond():  # noqa: ASYNC110 (waits on state of the code under test)
                await asyncio.sleep(0.001)

@contextlib.asynccontextmanager
async def running_rig(clock: VirtualClock, *, warm_up_s: float = 0.5,
                      cfg: GatewayConfig | None = None,
                      **build: Any) -> AsyncIterator[Rig]:
    """The bridge on ``clock``, partners sent until the drive is NORMAL; stopped after.

    ``cfg`` defaults to the virtual bus with every other setting at its default; ``build``
    goes on to :func:`build_bridge` (``mqtt_client_factory``).
    """
    buses: list[FdBus] = []
    costs = [0.0]

    def factory() -> can.BusABC:
        buses.append(FdBus(clock=clock.now, on_recv=lambda: clock.advance(costs[0])))
        return buses[-1]

    # Configured first, so that get_logger inside the bridge does not configure logging
    # again over the capture.
    configure_logging("debug", "json", stream=io.StringIO())
    if cfg is None:
        cfg = GatewayConfig(can=CanConfig(interface="virtual", channel="virtual-rig"))
    try:
        with capture_logs() as logs:
            bridge, _ = build_bridge(cfg, {}, bus_factory=factory, clock=clock.now,
                                     wall_clock=clock.wall, **build)
            rig = Rig(clock, bridge, buses, logs, costs)
            rig.task = asyncio.create_task(bridge.run())
            try:
                await rig.until(lambda: bool(buses) and bridge.supervisor.up)
                await rig.run_partners(warm_up_s)
                yield rig
            finally:
                costs[0] = 0.0
                bridge.request_stop("test teardown")
                await asyncio.wait_for(rig.task, 10.0)
    finally:
        reset_logging()
