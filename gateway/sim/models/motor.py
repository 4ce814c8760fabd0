"""PMSM electrical model (12)-(13) and the transmission (14).

(12)  V_q = R_q i_q + L_q di_q/dt + K_b w_m
(13)  T_m = K_t i_q
(14)  T_d = T_m eta_t k  (motoring; when regenerating the losses sit on the other side,
      T_d = T_m k / eta_t, so the transmission never creates energy)

(12) is linear with constant coefficients over one step, so it is integrated exactly
(zero-order hold on V_q and w_m): i(t + dt) = a i + (1 - a) (V_q - K_b w_m) / R_q with
a = exp(-R_q dt / L_q). The electrical time constant L_q / R_q (11.7 ms here) is longer than
the 1 ms step, but the exact form needs no such assumption.

Field weakening: above the speed where the back-EMF K_b w_m would exceed the voltage the
inverter can apply, the drive injects a negative d-axis current, and the back-EMF term of
(12) becomes K_b w_m + w_e L_d i_d (amplitude-invariant dq, :mod:`gateway.physics.motor_equations`
holds the convention and the closed form the simulated inverter uses). Torque above base
speed is bounded by the speed-torque map, as in the real drive.
"""

from __future__ import annotations

import math


def electrical_step(
    iq_a: float, vq_v: float, back_emf_v: float, resistance_ohm: float, decay: float
) -> float:
    """q-axis current (A) after one step of (12) with V_q and the back-EMF held.

    ``decay`` is exp(-R_q dt / L_q) for the step (see :func:`current_decay`).
    """
    return iq_a * decay + (1.0 - decay) * (vq_v - back_emf_v) / resistance_ohm


def current_decay(resistance_ohm: float, inductance_h: float, dt_s: float) -> float:
    """exp(-R_q dt / L_q): the share of the q-axis current (12) left after ``dt_s`` with V_q = e."""
    return math.exp(-resistance_ohm * dt_s / inductance_h)


def steady_state_voltage_v(
    iq_a: float, speed_radps: float, resistance_ohm: float, back_emf_v_s_per_rad: float
) -> float:
    """V_q (V) that holds i_q constant at motor speed w_m: R_q i_q + K_b w_m, (12) at di/dt = 0."""
    return resistance_ohm * iq_a + back_emf_v_s_per_rad * speed_radps


def drive_torque_nm(
    motor_torque_nm: float, motor_speed_radps: float, reduction: float, efficiency: float
) -> float:
    """Torque at the differential (Nm) from the motor torque, (14) with the loss direction.

    Motoring (torque along the rotation, or any torque at standstill) loses eta on the
    way to the wheels: T_d = T_m eta k; regenerating it loses eta on the way back to the
    motor, so the wheels see T_d = T_m k / eta.
    """
    if motor_torque_nm * motor_speed_radps >= 0.0:
        return motor_torque_nm * efficiency * reduction
    return motor_torque_nm * reduction / efficiency
