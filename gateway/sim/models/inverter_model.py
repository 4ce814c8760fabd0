"""The simulated inverter: torque command -> dq current control -> motor (12)-(13).

Amplitude-invariant dq, as the gateway (:mod:`gateway.physics.motor_equations`, the same
closed form and the same constants). Per step:
1. the torque command is limited by the speed-torque envelope (the inverter's own map,
   battery charge power, regen fade) and by the peak current, then i_q* = T* / K_t;
2. field weakening: i_d is the smallest |i_d| inside the current circle that meets the
   voltage ellipse for i_q* at ``field_weakening_voltage_fraction`` of the available
   voltage (the rest is the current controller's headroom). Where that share cannot hold
   i_q*, i_d is the most weakening the circle leaves beside i_q* (the controller then uses
   its headroom); where even the whole voltage cannot, beside the largest share of i_q*
   it can, and i_q settles there at the voltage limit. The d-axis loop is taken as settled
   within the step (i_d set directly);
3. a discrete PI on i_q with the q-axis back-EMF K_b w_m + w_e L_d i_d as feed-forward
   computes V_q; V_q is limited to what the voltage vector leaves beside
   V_d = R i_d - w_e L_q i_q (sqrt((u V_dc)^2 - V_d^2)), and the integrator stops while
   the output is limited in the direction the error pushes (anti-windup by conditional
   integration, integrator also clamped to the voltage range);
4. the q-axis current follows (12) exactly over the step, T_m = K_t i_q (13);
5. the DC-link power T_m w_m + 1.5 R (i_d^2 + i_q^2) (mechanical power plus three-phase
   copper loss) sets the battery terminal voltage and current.

PI tuning: with the sampled plant i[k+1] = a i[k] + b u[k] (a = exp(-R dt / L),
b = (1 - a) / R) the PI zero cancels the plant pole (K_i = K_p (1 - a)) and
K_p = (1 - exp(-w_c dt)) / b puts the single closed-loop pole at exp(-w_c dt): a
first-order current response with the bandwidth w_c of the parameters, exact in discrete
time. At 100 Hz and 1 kHz that is 90 % of a step in 4 steps (4 ms).
"""

from __future__ import annotations

import math

from gateway.physics.motor_equations import DQ_POWER_FACTOR, DqMotor
from gateway.sim.models.battery import terminal_voltage_v
from gateway.sim.models.motor import current_decay
from gateway.sim.models.torque_map import SpeedTorqueEnvelope
from gateway.sim.params import (
    BatteryParams,
    InverterParams,
    MotorParams,
    SpeedTorqueMapParams,
)

RADPS_TO_RPM = 60.0 / (2.0 * math.pi)
# Three-phase copper loss in amplitude-invariant dq quantities: P = 3/2 R (i_d^2 + i_q^2).
COPPER_LOSS_FACTOR = DQ_POWER_FACTOR
# Bisection steps for the voltage-limited q-current: 2^-20 of the set-point, far below what
# one 1 ms step of the current loop resolves.
VOLTAGE_LIMIT_BISECTIONS = 20


class InverterModel:
    """Current-controlled PMSM drive with its DC source; state in plain float attributes."""

    __slots__ = (
        "_bandwidth_radps",
        "_decay",
        "_dq_full",
        "_dq_fw",
        "_dt",
        "_envelope",
        "_i_peak",
        "_integrator_v",
        "_k_b",
        "_k_t",
        "_ki",
        "_kp",
        "_l_d",
        "_l_q",
        "_ocv",
        "_pole_pairs",
        "_r_batt",
        "_r_q",
        "_torque_max",
        "_util",
        "dc_current_a",
        "dc_voltage_v",
        "id_a",
        "iq_a",
        "iq_ref_a",
        "torque_cmd_limited_nm",
        "torque_nm",
        "voltage_limited",
        "vq_v",
    )

    def __init__(
        self,
        motor: MotorParams,
        inverter: InverterParams,
        battery: BatteryParams,
        speed_map: SpeedTorqueMapParams,
    ) -> None:
        self._envelope = SpeedTorqueEnvelope(speed_map, battery.charge_power_max_kw)
        self._r_q = motor.q_resistance_ohm
        self._l_q = motor.q_inductance_h
        self._l_d = motor.d_inductance_h
        self._pole_pairs = motor.pole_pairs
        self._k_b = motor.back_emf_v_s_per_rad
        self._k_t = motor.torque_constant_nm_per_a
        self._i_peak = motor.peak_current_a
        self._torque_max = motor.torque_constant_nm_per_a * motor.peak_current_a
        self._util = inverter.voltage_utilisation
        # The field weakening aims at a share of the voltage (the same equations as the
        # gateway's check, with the utilisation reduced by the controller's headroom) and
        # uses the headroom too where that share cannot hold the current.
        def dq_motor(utilisation: float) -> DqMotor:
            return DqMotor(
                resistance_ohm=motor.q_resistance_ohm, d_inductance_h=motor.d_inductance_h,
                q_inductance_h=motor.q_inductance_h, pole_pairs=motor.pole_pairs,
                back_emf_v_s_per_rad=motor.back_emf_v_s_per_rad, utilisation=utilisation,
                peak_current_a=motor.peak_current_a)

        self._dq_fw = dq_motor(inverter.voltage_utilisation
                               * inverter.field_weakening_voltage_fraction)
        self._dq_full = dq_motor(inverter.voltage_utilisation)
        self._bandwidth_radps = 2.0 * math.pi * inverter.current_loop_bandwidth_hz
        self._ocv = battery.open_circuit_voltage_v
        self._r_batt = battery.internal_resistance_ohm
        self._dt = -1.0
        self._decay = self._kp = self._ki = 0.0
        self._integrator_v = 0.0
        self.iq_a = 0.0  # q-axis current (A)
        self.id_a = 0.0  # d-axis current (A, <= 0: field weakening)
        self.iq_ref_a = 0.0  # its set-point i_q* = T* / K_t (A)
        self.vq_v = 0.0  # applied q-axis voltage (V)
        self.torque_cmd_limited_nm = 0.0  # the command after the envelope (Nm)
        self.torque_nm = 0.0  # motor air-gap torque K_t i_q (Nm)
        self.dc_voltage_v = battery.open_circuit_voltage_v  # DC-link voltage (V)
        self.dc_current_a = 0.0  # battery current (A, + discharging)
        self.voltage_limited = False  # V_q was at the voltage limit this step

    @property
    def envelope(self) -> SpeedTorqueEnvelope:
        """The inverter's speed-torque envelope."""
        return self._envelope

    def _tune(self, dt_s: float) -> None:
        decay = current_decay(self._r_q, self._l_q, dt_s)
        b = (1.0 - decay) / self._r_q
        self._kp = (1.0 - math.exp(-self._bandwidth_radps * dt_s)) / b
        self._ki = self._kp * (1.0 - decay)
        self._decay = decay
        self._dt = dt_s

    def _voltage_limited_iq_a(self, iq_ref_a: float, speed_radps: float, v_dc: float) -> float:
        """Find the largest share of i_q* (A) the whole voltage reaches with field weakening.

        Bisection on the voltage-limited corner of circle and ellipse; the q-current then
        settles there: the controller saturates instead of the back-EMF driving the
        current the wrong way.
        """
        ellipse = self._dq_full.at_radps(speed_radps, v_dc)
        if ellipse.solve(iq_ref_a)[2]:
            return iq_ref_a
        low, high = 0.0, 1.0
        for _ in range(VOLTAGE_LIMIT_BISECTIONS):
            mid = 0.5 * (low + high)
            if ellipse.solve(mid * iq_ref_a)[2]:
                low = mid
            else:
                high = mid
        return low * iq_ref_a

    def _d_axis(self, iq_ref_a: float, iq_a: float,
                speed_radps: float) -> tuple[float, float, float]:
        """(i_d A, q-axis back-EMF V, largest |V_q| V) for this step, (12) with its d axis."""
        v_dc = self.dc_voltage_v
        # Field weakening for the set-point, inside the current circle by construction. Out
        # of reach of the aimed voltage it is the most weakening the circle allows, which
        # is continuous across that boundary (no chatter as the DC voltage moves).
        fw = self._dq_fw.at_radps(speed_radps, v_dc)
        id_a, _, aimed = fw.solve(iq_ref_a)
        if not aimed:
            reachable = self._voltage_limited_iq_a(iq_ref_a, speed_radps, v_dc)
            if reachable != iq_ref_a:
                id_a = fw.solve(reachable)[0]
        w_e = self._pole_pairs * speed_radps
        # The magnet's back-EMF less what the (weakening) d-axis flux takes off it.
        emf = self._k_b * speed_radps + w_e * self._l_d * id_a
        v_d = self._r_q * id_a - w_e * self._l_q * iq_a
        # V_q gets what the voltage vector leaves beside V_d.
        v_max = self._util * v_dc
        vq_max = math.sqrt(v_max * v_max - v_d * v_d) if v_d * v_d < v_max * v_max else 0.0
        return id_a, emf, vq_max

    def step(self, torque_cmd_nm: float, motor_speed_radps: float, dt_s: float) -> float:
        """Advance by ``dt_s`` (s) at motor speed ``motor_speed_radps``; return T_m (Nm).

        ``torque_cmd_nm`` is the requested motor torque (Nm, + forward), e.g. from the
        gateway's inverter command.
        """
        if dt_s != self._dt:
            self._tune(dt_s)
        speed_rpm = motor_speed_radps * RADPS_TO_RPM
        torque = self._envelope.clamp_nm(torque_cmd_nm, speed_rpm)
        torque_max = self._torque_max
        if torque > torque_max:
            torque = torque_max
        elif torque < -torque_max:
            torque = -torque_max
        self.torque_cmd_limited_nm = torque
        iq_ref = torque / self._k_t
        self.iq_ref_a = iq_ref

        iq = self.iq_a
        id_a, emf, vq_max = self._d_axis(iq_ref, iq, motor_speed_radps)
        self.id_a = id_a
        error = iq_ref - iq
        integrator = self._integrator_v
        unlimited = self._kp * error + integrator + emf
        if unlimited > vq_max:
            vq, limited = vq_max, True
            integrate = error < 0.0
        elif unlimited < -vq_max:
            vq, limited = -vq_max, True
            integrate = error > 0.0
        else:
            vq, limited, integrate = unlimited, False, True
        if integrate:
            integrator += self._ki * error
            if integrator > vq_max:
                integrator = vq_max
            elif integrator < -vq_max:
                integrator = -vq_max
            self._integrator_v = integrator
        self.vq_v = vq
        self.voltage_limited = limited

        # (12) over the step (as motor.electrical_step), then (13).
        decay = self._decay
        iq = iq * decay + (1.0 - decay) * (vq - emf) / self._r_q
        self.iq_a = iq
        motor_torque = self._k_t * iq
        self.torque_nm = motor_torque
        power_w = motor_torque * motor_speed_radps + COPPER_LOSS_FACTOR * self._r_q * (
            iq * iq + id_a * id_a)
        v_dc = terminal_voltage_v(power_w, self._ocv, self._r_batt)
        self.dc_voltage_v = v_dc
        self.dc_current_a = power_w / v_dc
        return motor_torque
