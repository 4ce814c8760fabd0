"""The generic yaw controller's torque ceiling in the core (GatewayCore.set_yaw_ceiling)."""

from __future__ import annotations

import pytest

from gateway.config import GatewayConfig
from gateway.wire.frames import DriveDirection
from tests.core.rig import Rig, asr

DEFAULT = GatewayConfig()
RECOVERY_NM_PER_S = DEFAULT.adaptation.recovery_rate_nm_per_s
CYCLE_S = 0.01


def test_ceiling_cuts_the_command_in_the_next_cycle_and_it_recovers_as_a_ramp() -> None:
    rig = Rig(demand_nm=150.0)
    rig.start()
    assert rig.step().inverter_command.torque_command_nm == pytest.approx(150.0)
    rig.core.set_yaw_ceiling(40.0)
    out = rig.step()
    assert out.inverter_command.torque_command_nm == pytest.approx(40.0)
    # The ESP's acknowledge is about the ESP's request only: it asked for nothing.
    assert not out.torque_feedback.asr_ack
    rig.run(0.2)
    assert rig.commands()[-1] == pytest.approx(40.0)
    rig.core.set_yaw_ceiling(None)
    i = len(rig.ticks)
    rig.run(0.5)
    rising = rig.commands(i)
    steps = [b - a for a, b in zip([40.0, *rising], rising, strict=False)]
    assert max(steps) <= RECOVERY_NM_PER_S * CYCLE_S + 1e-6  # no step back to full torque
    assert rising[-1] == pytest.approx(150.0)
    assert not any(o.faults.monitor_trip for o in rig.ticks)


def test_ceiling_above_the_demand_changes_nothing() -> None:
    rig = Rig(demand_nm=80.0)
    rig.start()
    rig.core.set_yaw_ceiling(120.0)
    assert rig.run(0.1).inverter_command.torque_command_nm == pytest.approx(80.0)


def test_a_lower_esp_target_still_wins_and_a_negative_ceiling_is_no_braking() -> None:
    rig = Rig(demand_nm=150.0)
    rig.start()
    rig.request = asr(10.0, 10.0)  # 10 % of the 260 Nm reference: 26 Nm
    rig.core.set_yaw_ceiling(60.0)
    assert rig.run(0.05).inverter_command.torque_command_nm == pytest.approx(26.0)
    rig.request = asr(100.0, 100.0, on=False)
    rig.core.set_yaw_ceiling(-50.0)  # read as 0 Nm: a reduction, never regeneration
    assert rig.run(0.05).inverter_command.torque_command_nm == pytest.approx(0.0, abs=0.3)


def test_ceiling_is_ignored_in_reverse() -> None:
    rig = Rig(demand_nm=-60.0, direction=DriveDirection.REVERSE, speed_rpm=-500.0)
    rig.start()
    rig.core.set_yaw_ceiling(0.0)
    assert rig.run(0.1).inverter_command.torque_command_nm == pytest.approx(-60.0)
