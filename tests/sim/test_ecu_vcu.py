"""The simulated VCU: pedal map, coast and brake regeneration, driveability filter."""

from __future__ import annotations

import itertools

import pytest

from gateway.config import GatewayConfig
from gateway.sim.ecus.vcu import VCU_CYCLE_S, Vcu, VcuTuning
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import DriveDirection


def vcu() -> Vcu:
    return Vcu(GatewayConfig().speed_torque_map)


def settled(v: Vcu, pedal: float, brake: float, rpm: float) -> float:
    """Demand after enough cycles for the rate limit to reach the target."""
    frame = None
    for i in range(100):
        frame = v.cycle(i * VCU_CYCLE_S, pedal, brake, rpm)
    assert frame is not None
    return frame.driver_torque_demand_nm


def test_full_pedal_asks_for_the_map_torque_at_every_speed() -> None:
    """100 % pedal: 260 Nm in the constant-torque range, 159 Nm at 6,000 rpm."""
    assert settled(vcu(), 100.0, 0.0, 1000.0) == pytest.approx(260.0)
    assert settled(vcu(), 100.0, 0.0, 6000.0) == pytest.approx(159.0)


def test_pedal_map_is_monotonic_and_progressive() -> None:
    """More pedal never gives less torque, and half pedal gives less than half torque."""
    v = vcu()
    torques = [v.target_demand_nm(p, 0.0, 2000.0) for p in range(0, 101, 5)]
    assert all(b >= a for a, b in itertools.pairwise(torques))
    assert 0.0 < v.target_demand_nm(50.0, 0.0, 2000.0) < 0.5 * 260.0


def test_released_pedal_coasts_with_light_regeneration_faded_at_standstill() -> None:
    """Pedal released: -20 Nm at speed, none near standstill (regen fade)."""
    v = vcu()
    assert v.target_demand_nm(0.0, 0.0, 3000.0) == pytest.approx(-VcuTuning().coast_regen_nm)
    assert v.target_demand_nm(0.0, 0.0, 100.0) == 0.0


def test_brake_pedal_blends_regeneration_with_the_pressure() -> None:
    """Braking at 20 bar asks for 40 Nm of regeneration, capped by the map's regen limit."""
    v = vcu()
    assert v.target_demand_nm(30.0, 20.0, 1500.0) == pytest.approx(-40.0)
    assert v.target_demand_nm(0.0, 500.0, 1500.0) == pytest.approx(-200.0)
    # At 3,000 rpm the 50 kW battery charge limit is the tighter one: 159 Nm.
    assert v.target_demand_nm(0.0, 500.0, 3000.0) == pytest.approx(-159.15, abs=0.01)


def test_demand_changes_no_faster_than_the_driveability_filter() -> None:
    """A full-pedal step rises by at most 2,000 Nm/s (20 Nm per 10 ms cycle)."""
    v = vcu()
    first = v.cycle(0.0, 100.0, 0.0, 1000.0)
    second = v.cycle(VCU_CYCLE_S, 100.0, 0.0, 1000.0)
    step = VcuTuning().demand_rate_nm_per_s * VCU_CYCLE_S
    assert first.driver_torque_demand_nm == pytest.approx(step)
    assert second.driver_torque_demand_nm == pytest.approx(2 * step)


def test_vcu_frame_passes_the_codec_with_e2e() -> None:
    """VCU_Demand encodes with counter and CRC and decodes to the same values."""
    v = vcu()
    frame = v.cycle(0.0, 150.0, 0.0, 1000.0)  # out-of-range pedal is clipped
    assert frame.accelerator_pedal_pct == 100.0
    assert frame.drive_direction is DriveDirection.FORWARD
    codec = Codec()
    result = Receiver(codec).receive(Transmitter(codec).encode(frame))
    assert isinstance(result, Decoded)
    assert result.frame == frame
