"""Launch scenarios offline: ASR holds the slip and the vehicle accelerates; without it not."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from gateway.sim.params import GRAVITY_MPS2, default_vehicle_params
from gateway.sim.run.offline import RunResult, run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioError, ScenarioOptions
from gateway.sim.scenarios.launch import mu_limited_accel_mps2


@functools.cache
def run(name: str, *, asr: bool) -> RunResult:
    return run_offline(SCENARIOS[name], ScenarioOptions(asr=asr))


def criterion(result: RunResult, prefix: str) -> float:
    for c in result.criteria:
        if c.name.startswith(prefix):
            assert c.measured is not None
            return c.measured
    raise AssertionError(prefix)


def slip_after_grace(result: RunResult) -> np.ndarray:
    a = result.trace.arrays()
    after = a["t_s"] >= 0.5
    return np.maximum(a["slip_fl"][after], a["slip_fr"][after])


@pytest.mark.parametrize("name", ["launch-low-mu", "launch-split-mu"])
def test_launch_passes_with_asr(name: str) -> None:
    """With the gateway honouring ASR both launch criteria pass."""
    result = run(name, asr=True)
    assert result.passed, [c for c in result.criteria if c.passed is False]
    assert criterion(result, "peak drive-wheel slip") <= 15.0
    assert result.vehicle.esp_output is not None
    assert result.vehicle.esp_output.status.engine_intervention


@pytest.mark.parametrize("name", ["launch-low-mu", "launch-split-mu"])
def test_launch_without_asr_shows_more_slip_and_fails(name: str) -> None:
    """Without ASR the drive wheels slip far more, and the slip criterion fails."""
    with_asr, without = run(name, asr=True), run(name, asr=False)
    assert float(np.mean(slip_after_grace(without))) > 3 * float(np.mean(
        slip_after_grace(with_asr)))
    assert criterion(without, "peak drive-wheel slip") > 50.0
    assert not without.passed
    # Without ASR on mu 0.2 the van may not reach 30 km/h within the 20 s at all (it
    # reached it at 19.7 s before the tyres' friction fell with load, 29.0 km/h after):
    # no mean acceleration is then the worse result.
    accel = next(c for c in without.criteria if c.name.startswith("mean acceleration"))
    assert accel.passed is False
    if accel.measured is not None:
        assert accel.measured < criterion(with_asr, "mean acceleration")


def test_without_asr_the_esp_degrades_for_the_missing_acknowledge() -> None:
    """The gateway never acknowledges what it never got: the ESP goes degraded."""
    result = run("launch-low-mu", asr=False)
    out = result.vehicle.esp_output
    assert out is not None
    assert out.status.degraded_reason.name == "ASR_ACK_MISSING"
    a = result.trace.arrays()
    assert float(np.max(a["asr_ack"])) == 0.0
    assert float(a["esp_degraded"][-1]) == 1.0


def test_asr_run_shows_the_intervention_chain() -> None:
    """ESP request, gateway acknowledge and a command below the driver demand coincide."""
    a = run("launch-low-mu", asr=True).trace.arrays()
    active = (a["asr_request"] > 0.5) & (a["asr_ack"] > 0.5)
    assert np.count_nonzero(active) > 100
    assert np.all(a["torque_command_nm"][active] <= a["driver_demand_nm"][active] + 0.5)
    assert float(np.min(a["TorqueReductionFast_pct"][active])) < 50.0
    assert np.all(a["intervention_state"][active] != 4)  # never the fault state


def test_mu_limited_maximum_follows_friction_and_load_transfer() -> None:
    """The reference maximum: below mu g lr/L, split between the pure cases, motor-capped."""
    p = default_vehicle_params()
    c = p.chassis
    low = mu_limited_accel_mps2(p, 0.2, 0.2, 30 / 3.6)
    assert 0.8 * 0.2 * GRAVITY_MPS2 * c.cg_to_rear_axle_m / c.wheelbase_m < low
    assert low < 0.2 * GRAVITY_MPS2 * c.cg_to_rear_axle_m / c.wheelbase_m
    split = mu_limited_accel_mps2(p, 0.8, 0.2, 30 / 3.6)
    high = mu_limited_accel_mps2(p, 0.8, 0.8, 30 / 3.6)
    assert low < split < high
    assert split == pytest.approx(0.5 * (low + high), rel=0.1)
    # On a grippy road the motor, not the road, limits: more mu adds nothing.
    assert mu_limited_accel_mps2(p, 1.4, 1.4, 30 / 3.6) == pytest.approx(
        mu_limited_accel_mps2(p, 1.2, 1.2, 30 / 3.6))


def test_bad_launch_options_are_refused_with_the_reason() -> None:
    """Out-of-range friction or end speed, or an SWD option, name what is wrong."""
    p = default_vehicle_params()
    scenario = SCENARIOS["launch-low-mu"]
    with pytest.raises(ScenarioError, match="--mu 3"):
        scenario.setup(ScenarioOptions(mu=(3.0,)), p)
    with pytest.raises(ScenarioError, match="--speed-kph"):
        scenario.setup(ScenarioOptions(speed_kph=500.0), p)
    with pytest.raises(ScenarioError, match="--amplitude"):
        scenario.setup(ScenarioOptions(amplitude=2.0), p)
