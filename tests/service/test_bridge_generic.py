"""The service's bridge in generic yaw control mode, on virtual time.

The real bridge (built by ``build_bridge`` as ``asr-gateway run`` builds it, with the gain
table the command loads) against descriptor buses: GW_BrakeRequest is cyclic, the ESP's
sensor frames are among the accepted ids, and a claimed spin is braked.
"""

from __future__ import annotations

import asyncio
import itertools

from gateway.config import CanConfig, GatewayConfig, YscConfig
from gateway.core.ysc.lqr_design import design_gain_table
from gateway.wire.frames import BrakeRequest, EspDynamics, EspSteering, WheelSpeeds
from tests.service.virtual_rig import running_rig
from tests.service.virtual_time import VirtualClock, run

YSC = YscConfig(mode="generic", gain_table_file="ysc-gains.json")
CFG = GatewayConfig(can=CanConfig(interface="virtual", channel="virtual-rig-ysc"), ysc=YSC)
PERIOD_S = 0.01


def test_the_service_brakes_a_claimed_spin_and_sends_brake_requests_every_cycle() -> None:
    clock = VirtualClock()

    async def main() -> None:
        async with running_rig(clock, cfg=CFG, ysc_gains=design_gain_table(YSC)) as rig:
            node = rig.bridge.node
            assert rig.codec.frame_id(EspDynamics) in node.accepted_ids
            t0 = clock.now()

            async def sensors(yaw_rate_dps: float, duration_s: float) -> None:
                """Partner and sensor frames every 10 ms (virtual) for ``duration_s``."""
                for _ in range(round(duration_s / PERIOD_S)):
                    rig.inject([
                        *rig.partner_frames(),
                        rig.encode(WheelSpeeds(80.0, 80.0, 80.0, 80.0)),
                        rig.encode(EspDynamics(brake_active=False, yaw_rate_dps=yaw_rate_dps,
                                               lat_accel_mps2=0.0, long_accel_mps2=0.0,
                                               brake_pressure_bar=0.0)),
                        rig.encode(EspSteering(steering_wheel_angle_deg=0.0,
                                               steering_wheel_speed_dps=0.0)),
                    ])
                    await asyncio.sleep(PERIOD_S)

            await sensors(0.0, 1.0)
            straight = rig.sent(BrakeRequest, since_s=t0 + 0.5)
            gaps = [b - a for (a, _), (b, _) in itertools.pairwise(straight)]
            assert gaps
            assert max(gaps) <= 1.5 * PERIOD_S  # cyclic, on the gateway's grid
            assert not any(f.active for _, f in straight)
            t_spin = clock.now()
            await sensors(25.0, 0.3)  # no steering, 25 deg/s to the left: brake on the right
            braking = [f for _, f in rig.sent(BrakeRequest, since_s=t_spin) if f.active]
            assert braking
            assert all(f.fl_nm == f.rl_nm == 0.0 for f in braking)
            assert any(f.fr_nm > 0.0 or f.rr_nm > 0.0 for f in braking)

    run(clock, main())
