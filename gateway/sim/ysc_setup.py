"""The three yaw controllers of the FMVSS 126 series, by name, for one closed-loop run.

* ``none``: no yaw control anywhere (the production ESP's yaw function off);
* ``esp``: the simulated production ESP runs the yaw stability controller itself and
  acts through its brakes and its ASR torque requests to the gateway (section 4.1);
* ``generic``: the gateway runs it (``ysc.mode = "generic"``, section 4.2) and sends
  GW_BrakeRequest, which the production ESP's hydraulics execute; the ESP's own yaw
  control is off.

Both use the same controller with the same gain table, designed for the simulated
vehicle's parameters (:func:`ysc_config_for`) with scipy, in memory: a run needs no
gain table file. ``asr-gateway ysc-gains`` writes the same table for the service.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Literal

from gateway.config import GatewayConfig, YscConfig, YscVehicleConfig
from gateway.core.ysc.gains import GainTable
from gateway.sim.ecus.esp_brake_request import BrakeGains
from gateway.sim.ecus.yaw_hook import YawController
from gateway.sim.ecus.ysc_esp import EspYawControl
from gateway.sim.params import VehicleParams
from gateway.sim.scenarios.base import ScenarioError

ControllerName = Literal["none", "esp", "generic"]
CONTROLLERS: tuple[ControllerName, ...] = ("none", "esp", "generic")
# The generic mode's config names a table file; in the simulation the table is handed to
# the node in memory, so this name only labels it in messages.
IN_MEMORY_TABLE = "(designed in memory for the simulated vehicle)"


@dataclass(frozen=True, slots=True)
class YscSetup:
    """What a run needs for one controller.

    The gateway's config, its gain table (generic mode) and the ESP's yaw controller
    (``esp``).
    """

    cfg: GatewayConfig
    yaw_controller: YawController | None
    ysc_gains: GainTable | None = None


def ysc_vehicle_for(params: VehicleParams) -> YscVehicleConfig:
    """Return the ``[ysc.vehicle]`` section that describes the simulated vehicle ``params``."""
    c = params.chassis
    return YscVehicleConfig(
        mass_kg=c.mass_kg,
        yaw_inertia_kg_m2=c.yaw_inertia_kg_m2,
        cg_to_front_axle_m=c.cg_to_front_axle_m,
        # Rounded to a micrometre: the float rest of the subtraction would change the
        # parameter hash of a table designed for the same vehicle.
        cg_to_rear_axle_m=round(c.wheelbase_m - c.cg_to_front_axle_m, 6),
        cornering_stiffness_front_n_per_rad=params.tyres.lateral.cornering_stiffness_front_n_per_rad,
        cornering_stiffness_rear_n_per_rad=params.tyres.lateral.cornering_stiffness_rear_n_per_rad,
        track_front_m=c.track_front_m,
        track_rear_m=c.track_rear_m,
        wheel_radius_m=params.wheels.effective_radius_m,
        cg_height_m=c.cg_height_m,
        steering_ratio=params.steering.ratio,
    )


def ysc_config_for(params: VehicleParams, base: YscConfig | None = None) -> YscConfig:
    """Return ``base`` (default: the defaults) with the vehicle section of ``params``."""
    base = base if base is not None else YscConfig()
    return base.model_copy(update={"vehicle": ysc_vehicle_for(params)})


@functools.lru_cache(maxsize=8)
def _designed(ysc_json: str) -> GainTable:
    from gateway.core.ysc.lqr_design import design_gain_table  # noqa: PLC0415 - scipy, sim only

    return design_gain_table(YscConfig.model_validate_json(ysc_json))


def gain_table_for(ysc: YscConfig) -> GainTable:
    """Return the gain table of ``ysc``, designed once per process (scipy)."""
    return _designed(ysc.model_dump_json())


def controller_setup(name: str, params: VehicleParams, cfg: GatewayConfig) -> YscSetup:
    """Return the gateway config, gain table and ESP yaw controller of ``name``."""
    if name == "none":
        return YscSetup(cfg, None)
    if name == "esp":
        # The production ESP's calibration is its own, not the gateway's [ysc] section.
        ysc = ysc_config_for(params)
        control = EspYawControl(ysc, gain_table_for(ysc), BrakeGains.for_vehicle(params))
        return YscSetup(cfg, control)
    if name == "generic":
        ysc = ysc_config_for(params, cfg.ysc).model_copy(
            update={"mode": "generic", "gain_table_file": IN_MEMORY_TABLE})
        return YscSetup(cfg.model_copy(update={"ysc": ysc}), None, gain_table_for(ysc))
    msg = f"yaw controller {name!r}: one of {', '.join(CONTROLLERS)}"
    raise ScenarioError(msg)
