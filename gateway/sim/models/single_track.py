"""The linear single-track model (1) of :mod:`gateway.core.ysc.single_track`, for the simulation.

The model itself is pure core code (the yaw stability controller designs on it); this
module gives the simulation its view of the double-track vehicle's parameters.
"""

from __future__ import annotations

from gateway.core.ysc.single_track import (
    Matrix2,
    SingleTrackParams,
    SingleTrackState,
    derivatives,
    lateral_acceleration_mps2,
    single_track_step,
    state_matrices,
    steady_state_side_slip_rad,
    steady_state_yaw_rate_radps,
)
from gateway.sim.params import VehicleParams

__all__ = [
    "Matrix2",
    "SingleTrackParams",
    "SingleTrackState",
    "derivatives",
    "lateral_acceleration_mps2",
    "single_track_params",
    "single_track_step",
    "state_matrices",
    "steady_state_side_slip_rad",
    "steady_state_yaw_rate_radps",
]


def single_track_params(params: VehicleParams) -> SingleTrackParams:
    """Take the single-track view of the double-track vehicle's parameters."""
    chassis, lateral = params.chassis, params.tyres.lateral
    return SingleTrackParams(
        mass_kg=chassis.mass_kg,
        yaw_inertia_kg_m2=chassis.yaw_inertia_kg_m2,
        lf_m=chassis.cg_to_front_axle_m,
        lr_m=chassis.cg_to_rear_axle_m,
        c_front_per_tyre_n_per_rad=lateral.cornering_stiffness_front_n_per_rad,
        c_rear_per_tyre_n_per_rad=lateral.cornering_stiffness_rear_n_per_rad,
    )
