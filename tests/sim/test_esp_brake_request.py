"""The simulated ESP executing GW_BrakeRequest: fresh and active only, max per wheel."""

from __future__ import annotations

import pytest

from gateway.sim.ecus.esp import EspEcu, EspTuning
from gateway.sim.ecus.esp_brake_request import (
    TIMEOUT_S,
    BrakeGains,
    BrakeRequestExecutor,
)
from gateway.sim.ecus.sensors import EspSensors
from gateway.sim.ecus.wheels import ZERO_QUAD, Quad
from gateway.sim.params import default_vehicle_params
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import BrakeRequest

GAINS = BrakeGains(front_nm_per_bar=24.0, rear_nm_per_bar=12.0, max_pressure_bar=180.0)
REQUEST = BrakeRequest(active=True, fl_nm=480.0, fr_nm=0.0, rl_nm=0.0, rr_nm=240.0)


def test_a_fresh_active_request_becomes_pressures_with_the_axle_gains() -> None:
    ex = BrakeRequestExecutor(GAINS)
    ex.on_request(REQUEST, 1.0)
    assert ex.pressures_bar(1.0 + TIMEOUT_S) == pytest.approx(Quad(20.0, 0.0, 0.0, 20.0))


def test_a_stale_an_inactive_or_no_request_applies_nothing() -> None:
    ex = BrakeRequestExecutor(GAINS)
    assert ex.pressures_bar(0.0) == ZERO_QUAD
    ex.on_request(REQUEST, 1.0)
    assert ex.pressures_bar(1.0 + TIMEOUT_S + 0.001) == ZERO_QUAD  # the gateway went quiet
    ex.on_request(BrakeRequest(active=False, fl_nm=480.0, fr_nm=480.0, rl_nm=480.0,
                               rr_nm=480.0), 2.0)
    assert ex.pressures_bar(2.0) == ZERO_QUAD
    ex.on_request(REQUEST, 3.0)
    ex.reset()
    assert ex.pressures_bar(3.0) == ZERO_QUAD


def test_pressure_is_bounded_by_the_pump() -> None:
    ex = BrakeRequestExecutor(GAINS)
    ex.on_request(BrakeRequest(active=True, fl_nm=4000.0, fr_nm=2400.0, rl_nm=4000.0,
                               rr_nm=0.0), 0.0)
    assert ex.pressures_bar(0.0) == pytest.approx(Quad(4000.0 / 24.0, 100.0, 180.0, 0.0))


def _sensors() -> EspSensors:
    return EspSensors(Quad(80.0, 80.0, 80.0, 80.0), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_the_esp_merges_the_request_and_counts_a_rejected_one() -> None:
    esp = EspEcu(EspTuning.for_vehicle(default_vehicle_params()))
    esp.receive(Decoded("GW_BrakeRequest", 0xAA, REQUEST, 0, 0.5), 0.5)
    out = esp.cycle(0.51, _sensors())
    assert out.brake_pressure_bar.fl == pytest.approx(480.0 / 24.0)
    assert out.brake_pressure_bar.rr == pytest.approx(240.0 / 12.0)
    assert out.status.brake_intervention
    esp.receive(DecodeError("GW_BrakeRequest", 0xAA, DecodeErrorKind.CRC, "bad", 0.52), 0.52)
    assert esp.rx_errors == 1
    assert esp.cycle(0.6, _sensors()).brake_pressure_bar == ZERO_QUAD  # stale by now
