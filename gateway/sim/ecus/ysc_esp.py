"""Yaw stability control inside the simulated production ESP (paper section 4.1).

The production ESP of the predecessor has its own yaw control; the simulation gives it
the generic controller of section 4.2 (:mod:`gateway.core.ysc`), on the ESP's own
sensors. It acts as a production ESP does: it brakes wheels through its hydraulic unit
and asks for an engine (here: motor) torque reduction through its ASR request to the
gateway, which the gateway adapts as it adapts any ASR request. Brake torques (Nm at
the wheel) become pressures with the axle's brake gain.
"""

from __future__ import annotations

from gateway.config import YscConfig
from gateway.core.ysc.controller import YawStabilityController, YscMeasurements, YscOutput
from gateway.core.ysc.gains import GainTable
from gateway.core.ysc.generic import reference_speed_mps
from gateway.sim.ecus.esp_brake_request import BrakeGains
from gateway.sim.ecus.yaw_hook import YawInputs, YawIntervention


class EspYawControl:
    """The ESP's yaw controller (a :class:`~gateway.sim.ecus.yaw_hook.YawController`)."""

    def __init__(self, ysc: YscConfig, gains: GainTable, brakes: BrakeGains) -> None:
        self.controller = YawStabilityController(ysc, gains)
        self._brakes = brakes
        self._track_rear_m = ysc.vehicle.track_rear_m
        self.last: YscOutput | None = None

    def step(self, now_s: float, dt_s: float, inputs: YawInputs) -> YawIntervention:
        """One ESP cycle: brake pressures per wheel and a motor torque limit, or none."""
        del now_s
        s = inputs.sensors
        wheels = s.wheel_speed_kph
        out = self.controller.step(dt_s, YscMeasurements(
            speed_mps=reference_speed_mps(wheels.rl, wheels.rr, s.yaw_rate_radps,
                                          self._track_rear_m),
            yaw_rate_radps=s.yaw_rate_radps,
            lat_accel_mps2=s.lat_accel_mps2,
            long_accel_mps2=s.long_accel_mps2,
            steering_wheel_angle_deg=s.steering_wheel_angle_deg,
        ), inputs.driver_torque_nm)
        self.last = out
        if not out.active:
            return YawIntervention()
        limit = out.torque_limit_nm
        driver = inputs.driver_torque_nm
        if limit is not None and driver is not None and limit >= driver:
            limit = None  # no reduction: no ASR request (its bit would claim one)
        return YawIntervention(
            brake_bar=self._brakes.pressures_bar(out.brake_torque_nm),
            torque_limit_nm=limit,
        )
