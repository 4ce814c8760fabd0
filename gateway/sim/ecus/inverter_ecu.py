"""The simulated inverter ECU: GW_InverterCommand in, INV_Status and INV_Electrical out.

It wraps the physics inverter (:class:`gateway.sim.models.inverter_model.InverterModel`,
current controller and motor (12)-(13), which the vehicle model steps with the torque
request this ECU computes). On the CAN side it behaves like a traction drive:

* it runs in torque mode on the latest valid command, clipped to the command's own
  motoring and regeneration limits; ``InverterEnable = 0`` or mode standby commands
  zero current and reports READY;
* a command older than ``COMMAND_TIMEOUT_S`` (the bus went quiet, or only rejected
  frames arrive) ramps the torque to zero at ``TIMEOUT_RAMP_NM_PER_S``, a step would
  jolt the driveline. It reports fault code ``FAULT_COMMAND_TIMEOUT`` until fresh
  commands come back;
* the reported torque is the drive's own estimate K_t i_q, and the reported current is
  the measured i_q;
* winding and power-stage temperatures follow first-order thermal models of the copper
  and switching losses, and the torque is derated linearly between
  ``DERATE_START_C`` and ``DERATE_END_C`` of the winding.

Pure code: the 1 kHz :meth:`InverterEcu.torque_request` and
:meth:`InverterEcu.after_step` and the 10 ms :meth:`InverterEcu.cycle` get the time and
the motor speed as arguments.
"""

from __future__ import annotations

import math

from gateway.physics.motor_equations import DQ_POWER_FACTOR
from gateway.sim.models.inverter_model import InverterModel
from gateway.sim.params import MotorParams
from gateway.wire.decode_result import Decoded, DecodeResult
from gateway.wire.frames import (
    InverterCommand,
    InverterElectrical,
    InverterMode,
    InverterState,
    InverterStatus,
)

RADPS_TO_RPM = 60.0 / (2.0 * math.pi)
# Five missed 10 ms commands: longer than bus jitter, short enough that a dead gateway
# cannot hold a stale torque.
COMMAND_TIMEOUT_S = 0.05
# Zero torque within about 0.5 s from the peak after a timeout.
TIMEOUT_RAMP_NM_PER_S = 500.0
FAULT_NONE = 0
FAULT_COMMAND_TIMEOUT = 0x10  # InverterFaultCode: no valid command within the timeout
AMBIENT_C = 25.0
# Winding: heat capacity of the copper and iron near the winding, and its resistance
# to the coolant; time constant about 5 minutes.
WINDING_HEAT_CAPACITY_J_PER_K = 6000.0
WINDING_TO_COOLANT_K_PER_W = 0.05
# Power stage: conduction and switching loss of about 2 % of the DC power, small
# heat capacity (time constant about 30 s).
STAGE_LOSS_SHARE = 0.02
STAGE_HEAT_CAPACITY_J_PER_K = 600.0
STAGE_TO_COOLANT_K_PER_W = 0.05
DERATE_START_C = 150.0  # winding temperature where derating starts
DERATE_END_C = 180.0  # winding temperature where no torque is left (insulation class H)
COPPER_LOSS_FACTOR = DQ_POWER_FACTOR  # 3/2 R (i_d^2 + i_q^2) in amplitude-invariant dq

# DBC ranges of the signals the inverter sends (clipped, as its signal conditioning does).
_SPEED_RPM_MAX = 20000.0
_TORQUE_NM_MAX = 500.0
_CURRENT_A_MAX = 1000.0
_DC_VOLTAGE_MAX = 500.0
_DC_CURRENT_MAX = 500.0
_TEMP_MIN_C, _TEMP_MAX_C = -40.0, 200.0


def _clip(value: float, low: float, high: float) -> float:
    return min(max(value, low), high)


# Below this speed the rotor counts as turning forward: the inverter cannot see the
# selected drive direction, and the sim's scenarios only start forwards.
BACKWARD_RPM = 10.0


def limit_to_power_flow(cmd: InverterCommand, motor_speed_radps: float) -> float:
    """Clip the torque command (Nm) to its limits as the gateway core defines them.

    ``MotoringTorqueLimit`` bounds torque *with* the rotation and ``RegenTorqueLimit``
    torque *against* it, so while the rotor turns backwards (rolling back, reversing)
    the two swap sides of zero.
    """
    if motor_speed_radps * RADPS_TO_RPM < -BACKWARD_RPM:
        return _clip(cmd.torque_command_nm, -cmd.motoring_torque_limit_nm,
                     cmd.regen_torque_limit_nm)
    return _clip(cmd.torque_command_nm, -cmd.regen_torque_limit_nm, cmd.motoring_torque_limit_nm)


class InverterEcu:
    """Traction inverter on the bus; see the module docstring."""

    def __init__(self, model: InverterModel, motor: MotorParams) -> None:
        self.model = model
        self._r_q = motor.q_resistance_ohm
        self._command: InverterCommand | None = None
        self._command_s = -math.inf
        self.torque_request_nm = 0.0  # what the inverter is trying to produce (Nm)
        self.winding_c = AMBIENT_C
        self.stage_c = AMBIENT_C
        self.rx_errors = 0
        self._motor_speed_radps = 0.0

    @property
    def command(self) -> InverterCommand | None:
        """The latest valid command (None before the first)."""
        return self._command

    def receive(self, result: DecodeResult, now_s: float) -> None:
        """Take a decoded (or rejected) frame at ``now_s`` (s)."""
        if not isinstance(result, Decoded):
            if result.message_name == "GW_InverterCommand":
                self.rx_errors += 1
            return
        if isinstance(result.frame, InverterCommand):
            self._command = result.frame
            self._command_s = now_s

    def timed_out(self, now_s: float) -> bool:
        """Tell whether no valid command arrived within :data:`COMMAND_TIMEOUT_S`."""
        return now_s - self._command_s > COMMAND_TIMEOUT_S

    def derate_share(self) -> float:
        """Torque available (0..1) after the winding-temperature derating."""
        return _clip((DERATE_END_C - self.winding_c) / (DERATE_END_C - DERATE_START_C), 0.0, 1.0)

    def _target_nm(self, now_s: float) -> float:
        cmd = self._command
        if cmd is None or self.timed_out(now_s):
            return 0.0
        if not cmd.enable or cmd.mode is not InverterMode.TORQUE:
            return 0.0
        return limit_to_power_flow(cmd, self._motor_speed_radps) * self.derate_share()

    def torque_request(self, now_s: float, dt_s: float) -> float:
        """Torque (Nm) to hand the current controller for the step starting at ``now_s``."""
        target = self._target_nm(now_s)
        if self.timed_out(now_s):
            # Ramp, never step, to zero: the last torque may be far from it.
            limit = TIMEOUT_RAMP_NM_PER_S * dt_s
            target = self.torque_request_nm + _clip(target - self.torque_request_nm,
                                                    -limit, limit)
        self.torque_request_nm = target
        return target

    def after_step(self, dt_s: float, motor_speed_radps: float) -> None:
        """Account the step the model just took (temperatures, speed for the status)."""
        self._motor_speed_radps = motor_speed_radps
        copper_w = COPPER_LOSS_FACTOR * self._r_q * (self.model.iq_a ** 2 + self.model.id_a ** 2)
        stage_w = STAGE_LOSS_SHARE * abs(self.model.dc_voltage_v * self.model.dc_current_a)
        self.winding_c += dt_s * (copper_w - (self.winding_c - AMBIENT_C)
                                  / WINDING_TO_COOLANT_K_PER_W) / WINDING_HEAT_CAPACITY_J_PER_K
        self.stage_c += dt_s * (stage_w - (self.stage_c - AMBIENT_C)
                                / STAGE_TO_COOLANT_K_PER_W) / STAGE_HEAT_CAPACITY_J_PER_K

    def state(self, now_s: float) -> InverterState:
        """Return the reported state: OFF before any command, RUNNING in torque mode, else READY."""
        cmd = self._command
        if cmd is None:
            return InverterState.OFF
        if self.timed_out(now_s) or not cmd.enable or cmd.mode is not InverterMode.TORQUE:
            return InverterState.READY
        return InverterState.RUNNING

    def cycle(self, now_s: float) -> tuple[InverterStatus, InverterElectrical]:
        """Build the two frames of this 10 ms cycle from the state after the last step."""
        m = self.model
        fault = FAULT_COMMAND_TIMEOUT if (self._command is not None
                                          and self.timed_out(now_s)) else FAULT_NONE
        status = InverterStatus(
            state=self.state(now_s),
            motor_speed_rpm=_clip(round(self._motor_speed_radps * RADPS_TO_RPM),
                                  -_SPEED_RPM_MAX, _SPEED_RPM_MAX),
            actual_torque_nm=_clip(m.torque_nm, -_TORQUE_NM_MAX, _TORQUE_NM_MAX),
            iq_actual_a=_clip(m.iq_a, -_CURRENT_A_MAX, _CURRENT_A_MAX),
            fault_code=fault,
        )
        electrical = InverterElectrical(
            dc_voltage_v=_clip(m.dc_voltage_v, 0.0, _DC_VOLTAGE_MAX),
            dc_current_a=_clip(m.dc_current_a, -_DC_CURRENT_MAX, _DC_CURRENT_MAX),
            motor_temperature_c=_clip(round(self.winding_c), _TEMP_MIN_C, _TEMP_MAX_C),
            inverter_temperature_c=_clip(round(self.stage_c), _TEMP_MIN_C, _TEMP_MAX_C),
            torque_available_pct=100.0 * self.derate_share(),
        )
        return status, electrical
