"""The vehicle side of the loop: physics, ESP, VCU, inverter ECU and the driver of a scenario.

The offline runner and the real-time vehicle process both drive this object: call
:meth:`SimVehicle.step` every physics step (1 ms) and :meth:`SimVehicle.ecu_cycle`
every 10 ms. Send the frames :meth:`SimVehicle.ecu_cycle` returns, and hand every
received frame to :meth:`SimVehicle.receive`. Pure code: time comes in as ``now_s``,
the simulation time since the vehicle was built; the scenario's time is that minus
the settle time.
"""

from __future__ import annotations

import math

from gateway.config import SpeedTorqueMapConfig
from gateway.core.ysc.controller import YscOutput
from gateway.core.ysc.reference import nominal_side_slip_rad, nominal_yaw_rate_radps
from gateway.sim.ecus.esp import EspEcu, EspOutput, EspTuning
from gateway.sim.ecus.inverter_ecu import InverterEcu
from gateway.sim.ecus.sensors import EspSensors
from gateway.sim.ecus.vcu import Vcu
from gateway.sim.ecus.wheels import KPH_PER_MPS, ZERO_QUAD, Quad
from gateway.sim.ecus.yaw_hook import YawController
from gateway.sim.ecus.ysc_esp import EspYawControl
from gateway.sim.models.double_track import VehicleInputs, VehicleModel, VehicleState
from gateway.sim.models.single_track import (
    SingleTrackState,
    lateral_acceleration_mps2,
    single_track_params,
    single_track_step,
)
from gateway.sim.params import VehicleParams
from gateway.sim.scenarios.base import DriverCommand, DriverView, ScenarioSetup
from gateway.sim.trace import tyre_columns
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    Frame,
    GatewayDiagnostics,
    GatewayState,
    InterventionState,
    InverterMode,
)

PHYSICS_DT_S = 0.001  # 1 kHz physics
ECU_CYCLE_S = 0.01  # every ECU frame of the DBC has a 10 ms cycle
ECU_CYCLE_STEPS = 10  # physics steps per ECU cycle
# Below this speed the linear single-track model (1) and the nominal values (21), (23)
# are not defined (they divide by V); their trace columns read 0 there.
LINEAR_MODEL_MIN_SPEED_MPS = 2.0
# The single-track reference runs once per ECU cycle in substeps: its fastest mode,
# -2 (C_fo + C_ro) / (m V), is about -15 1/s at 80 km/h and -80 1/s at 2 m/s, so 5 ms
# substeps are accurate above 10 m/s, and 1 ms ones below.
LINEAR_MODEL_FAST_SPEED_MPS = 10.0


class SimVehicle:
    """Everything on the vehicle side of the gateway, for one scenario run."""

    def __init__(self, params: VehicleParams, map_cfg: SpeedTorqueMapConfig,
                 setup: ScenarioSetup, *, esp_tuning: EspTuning | None = None,
                 yaw_controller: YawController | None = None) -> None:
        self.params = params
        self.setup = setup
        self.model = VehicleModel(params, setup.initial_speed_mps, x_m=setup.start_x_m)
        self.esp = EspEcu(esp_tuning or EspTuning.for_vehicle(params), yaw_controller)
        self.vcu = Vcu(map_cfg, setup.vcu_tuning)
        self.inverter = InverterEcu(self.model.inverter, params.motor)
        self.driver = setup.driver
        self.command = DriverCommand(0.0, 0.0, 0.0)
        self.gateway_state: GatewayState | None = None  # from GW_Diagnostics (100 ms)
        self.gateway_diagnostics: GatewayDiagnostics | None = None
        self.esp_output: EspOutput | None = None
        self.snapshot: VehicleState = self.model.snapshot()
        self._esp_brake: Quad = ZERO_QUAD
        self._last_swa_deg = 0.0
        self._radius = params.wheels.effective_radius_m
        self._ratio = params.transmission.reduction_ratio
        self._single_track = single_track_params(params)
        self._st_state = SingleTrackState(0.0, 0.0)
        self._st_ay = 0.0

    def scenario_time(self, now_s: float) -> float:
        """Scenario time (s) of simulation time ``now_s``: 0 when the manoeuvre starts."""
        return now_s - self.setup.settle_s

    def view(self, now_s: float) -> DriverView:
        """Return what the driver sees now."""
        m = self.model
        return DriverView(self.scenario_time(now_s), m.x, m.y, m.psi, m.vx, m.ay)

    def step(self, now_s: float) -> None:
        """One physics step from ``now_s`` to ``now_s + PHYSICS_DT_S``."""
        cmd = self.driver.step(PHYSICS_DT_S, self.view(now_s))
        self.command = cmd
        torque = self.inverter.torque_request(now_s, PHYSICS_DT_S)
        master = max(cmd.brake_bar, 0.0)
        esp = self._esp_brake
        # The ESP's pump builds pressure on top of the master cylinder's.
        brake = (master + esp[0], master + esp[1], master + esp[2], master + esp[3])
        self.model.step(VehicleInputs(cmd.steer_wheel_deg, torque, brake, self.setup.mu),
                        PHYSICS_DT_S)
        w = self.model.wheel_speed_radps
        self.inverter.after_step(PHYSICS_DT_S, self._ratio * 0.5 * (w[0] + w[1]))

    def finished(self, now_s: float) -> bool:
        """Tell whether the scenario's driver is done or its time is up."""
        view = self.view(now_s)
        return view.t_s >= self.setup.max_duration_s or self.driver.finished(view)

    def ecu_cycle(self, now_s: float) -> list[Frame]:
        """Run the ESP, VCU and inverter 10 ms cycles; return the frames to send."""
        snap = self.model.snapshot()
        self.snapshot = snap
        cmd = self.command
        r = self._radius
        w = snap.wheel_speed_radps
        swa = snap.steer_wheel_deg
        sensors = EspSensors(
            wheel_speed_kph=Quad(*(abs(wi) * r * KPH_PER_MPS for wi in w)),
            yaw_rate_radps=snap.yaw_rate_radps,
            lat_accel_mps2=snap.ay_mps2,
            long_accel_mps2=snap.ax_mps2,
            steering_wheel_angle_deg=swa,
            steering_wheel_speed_dps=(swa - self._last_swa_deg) / ECU_CYCLE_S,
            master_cylinder_bar=max(cmd.brake_bar, 0.0),
        )
        self._last_swa_deg = swa
        esp_out = self.esp.cycle(now_s, sensors)
        self.esp_output = esp_out
        self._esp_brake = esp_out.brake_pressure_bar
        demand = self.vcu.cycle(now_s, cmd.pedal_pct, cmd.brake_bar, snap.motor_speed_rpm)
        status, electrical = self.inverter.cycle(now_s)
        self._advance_single_track(snap)
        return [*esp_out.frames, demand, status, electrical]

    def receive(self, result: DecodeResult, now_s: float) -> None:
        """Route one received frame to the ECUs that listen to it."""
        if isinstance(result, Decoded) and isinstance(result.frame, GatewayDiagnostics):
            self.gateway_state = result.frame.state
            self.gateway_diagnostics = result.frame
        self.esp.receive(result, now_s)
        self.inverter.receive(result, now_s)

    def _advance_single_track(self, snap: VehicleState) -> None:
        v = snap.vx_mps
        if v < LINEAR_MODEL_MIN_SPEED_MPS:
            self._st_state = SingleTrackState(0.0, 0.0)
            self._st_ay = 0.0
            return
        p = self._single_track
        mu = self.setup.mu.fl
        state = self._st_state
        substeps = 2 if v > LINEAR_MODEL_FAST_SPEED_MPS else ECU_CYCLE_STEPS
        dt = ECU_CYCLE_S / substeps
        for _ in range(substeps):
            state = single_track_step(p, state, snap.delta_rad, v, dt, mu=mu)
        self._st_state = state
        self._st_ay = lateral_acceleration_mps2(p, state, snap.delta_rad, v, mu=mu)

    def trace_row(self, now_s: float, ysc: YscOutput | None = None) -> dict[str, float]:
        """One row of ``trace.csv`` for the state of the last :meth:`ecu_cycle`.

        ``ysc``: the gateway's yaw controller step (generic mode); without it the ESP's
        own yaw controller's, if it has one.
        """
        snap = self.snapshot
        esp = self.esp_output
        r = self._radius
        cmd = self.command
        inv_cmd = self.inverter.command
        feedback = self.esp.last_feedback
        diag = self.gateway_diagnostics
        v = snap.vx_mps
        linear = v >= LINEAR_MODEL_MIN_SPEED_MPS
        mu = self.setup.mu.fl
        st = self._single_track
        row: dict[str, float] = {
            "t_s": self.scenario_time(now_s),
            "x_m": snap.x_m,
            "y_m": snap.y_m,
            "psi_rad": snap.psi_rad,
            "vx_mps": v,
            "vy_mps": snap.vy_mps,
            "yaw_rate_radps": snap.yaw_rate_radps,
            "ax_mps2": snap.ax_mps2,
            "ay_mps2": snap.ay_mps2,
            "beta_rad": snap.beta_rad,
            "steer_wheel_deg": snap.steer_wheel_deg,
            "delta_rad": snap.delta_rad,
            "pedal_pct": cmd.pedal_pct,
            "brake_pedal_bar": cmd.brake_bar,
            "driver_demand_nm": self.vcu.demand_nm,
            "torque_command_nm": inv_cmd.torque_command_nm if inv_cmd is not None else 0.0,
            "inverter_request_nm": self.inverter.torque_request_nm,
            "inverter_enabled": float(inv_cmd is not None and inv_cmd.enable
                                      and inv_cmd.mode is InverterMode.TORQUE),
            "motor_torque_nm": snap.motor_torque_nm,
            "motor_speed_rpm": snap.motor_speed_rpm,
            "iq_command_a": inv_cmd.iq_command_a if inv_cmd is not None else 0.0,
            "iq_actual_a": snap.iq_a,
            "TorqueReductionFast_pct": esp.status.torque_reduction_fast_pct if esp else 100.0,
            "TorqueReductSlow_pct": esp.status.torque_reduct_slow_pct if esp else 100.0,
            "asr_request": float(esp.status.asr_request) if esp else 0.0,
            "msr_request": float(esp.status.msr_request) if esp else 0.0,
            "msr_torque_pct": esp.status.msr_torque_pct if esp else 0.0,
            "asr_ack": float(feedback.asr_ack) if feedback else 0.0,
            "reference_torque_nm": (esp.status.reference_torque_nm or 0.0) if esp else 0.0,
            "intervention_state": float(feedback.intervention_state if feedback
                                        else InterventionState.NONE),
            "gateway_state": float(self.gateway_state if self.gateway_state is not None
                                   else GatewayState.INIT),
            "gateway_faults": float(diag.faults.as_bits() if diag is not None else 0),
            "gateway_cycle_overruns": float(diag.cycle_overruns if diag is not None else 0),
            "esp_brake_intervention": float(esp.status.brake_intervention) if esp else 0.0,
            "esp_degraded": float(not esp.status.engine_intervention) if esp else 1.0,
            "r_nom_radps": (nominal_yaw_rate_radps(st, v, snap.delta_rad, mu)
                            if linear else 0.0),
            "beta_nom_rad": (nominal_side_slip_rad(st, v, snap.delta_rad, mu)
                             if linear else 0.0),
            "yaw_rate_single_track_radps": self._st_state.yaw_rate_radps,
            "ay_single_track_mps2": self._st_ay,
        }
        brake_req = esp.brake_pressure_bar if esp else ZERO_QUAD
        for i, wheel in enumerate(("fl", "fr", "rl", "rr")):
            row[f"wheel_speed_{wheel}_kph"] = snap.wheel_speed_radps[i] * r * KPH_PER_MPS
            row[f"slip_{wheel}"] = snap.wheel_slip[i]
            row[f"brake_torque_{wheel}_nm"] = snap.brake_torque_nm[i]
            row[f"esp_brake_request_{wheel}_bar"] = brake_req[i]
        row.update(tyre_columns(snap, self.model.tyre_slips))
        if ysc is None and isinstance(self.esp.yaw_controller, EspYawControl):
            ysc = self.esp.yaw_controller.last
        row["ysc_active"] = float(ysc is not None and ysc.active)
        row["ysc_yaw_moment_nm"] = ysc.yaw_moment_nm if ysc is not None else 0.0
        row["ysc_side_slip_estimate_rad"] = ysc.beta_est_rad if ysc is not None else 0.0
        row["ysc_case"] = float(ysc.case or 0) if ysc is not None else 0.0
        if not all(math.isfinite(value) for value in row.values()):
            bad = sorted(k for k, value in row.items() if not math.isfinite(value))
            msg = f"non-finite trace values at t = {row['t_s']:.3f} s: {bad}"
            raise FloatingPointError(msg)
        return row
