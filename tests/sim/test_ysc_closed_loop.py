"""Yaw stability control closed loop: both implementations in the SWD and the lane change.

Results, not timing: the FMVSS 126 criteria at 6.5 A in both directions, the yaw-rate
tracking of the ISO 3888-1 lane change, and which path acted (the ESP's own brakes or
the gateway's GW_BrakeRequest).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from gateway.config import GatewayConfig, YscVehicleConfig
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.offline import RunResult, run_offline
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.scenarios.dlc import DlcScenario, dlc_metrics
from gateway.sim.scenarios.swd import SWD, for_direction
from gateway.sim.ysc_setup import controller_setup, ysc_vehicle_for

PARAMS = default_vehicle_params()
A_DEG = 27.2  # what sis finds for the shipped van (docs/measurements.md)


@functools.cache
def run(scenario_name: str, controller: str, direction: str = "left") -> RunResult:
    """One closed-loop run, shared by the tests that judge it."""
    setup = controller_setup(controller, PARAMS, GatewayConfig())
    if scenario_name == "swd":
        scenario = for_direction(SWD, direction)
        options = dataclasses.replace(ScenarioOptions(), amplitude=6.5, swa_a_deg=A_DEG)
    else:
        scenario, options = DlcScenario(), ScenarioOptions()
    return run_offline(scenario, options, params=PARAMS, cfg=setup.cfg,
                       yaw_controller=setup.yaw_controller, ysc_gains=setup.ysc_gains)


def _ratios(result: RunResult) -> tuple[float | None, ...]:
    """Both yaw-rate ratios (%) and the displacement (m) of an SWD run."""
    return tuple(c.measured for c in result.criteria[:3])


@pytest.mark.parametrize("controller", ["esp", "generic"])
@pytest.mark.parametrize("direction", ["left", "right"])
def test_swd_at_6_5_a_passes_with_yaw_control(controller: str, direction: str) -> None:
    result = run("swd", controller, direction)
    assert result.passed, [(c.name, c.measured, c.passed) for c in result.criteria]
    trace = result.trace.arrays()
    assert trace["ysc_active"].sum() > 0, "the yaw controller never intervened"
    brakes = np.array([trace[f"brake_torque_{w}_nm"] for w in ("fl", "fr", "rl", "rr")])
    assert brakes.max() > 100.0, "the intervention braked no wheel"


@pytest.mark.parametrize("controller", ["esp", "generic"])
def test_the_mirrored_swd_gives_the_same_result(controller: str) -> None:
    """Table 2 and (26) picked mirrored wheels: the right-first run mirrors the left-first."""
    left, right = _ratios(run("swd", controller, "left")), _ratios(run("swd", controller, "right"))
    assert right == pytest.approx(left, abs=1e-6)


def test_each_implementation_acts_through_its_own_path() -> None:
    """ESP mode: the ESP brakes itself; generic mode: the ESP executes GW_BrakeRequest."""
    esp, generic = run("swd", "esp"), run("swd", "generic")
    assert esp.vehicle.esp.brake_requests.executed_cycles == 0
    assert generic.vehicle.esp.brake_requests.executed_cycles > 0
    assert generic.gateway.ysc is not None
    assert esp.gateway.ysc is None


@pytest.mark.parametrize("controller", ["esp", "generic"])
def test_yaw_control_at_least_halves_the_lane_change_tracking_error(controller: str) -> None:
    without = dlc_metrics(run("dlc", "none").trace.arrays(), PARAMS)
    result = run("dlc", controller)
    with_ysc = dlc_metrics(result.trace.arrays(), PARAMS)
    assert result.passed
    assert with_ysc.cones_hit == 0
    assert with_ysc.yaw_rate_rms_error_radps <= 0.5 * without.yaw_rate_rms_error_radps


def test_the_yaw_controllers_vehicle_is_the_simulated_one() -> None:
    """The gateway's [ysc.vehicle] defaults describe the van the simulation models."""
    assert ysc_vehicle_for(PARAMS) == YscVehicleConfig()
