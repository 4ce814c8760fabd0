"""Motor equations of the paper the gateway needs: (12) voltage, (13) torque-current.

(14), the drive torque at the wheels, is not the gateway's business (it commands motor
torque); the vehicle model has it, with the transmission losses on the side the power
flows to (:func:`gateway.sim.models.motor.drive_torque_nm`).

dq convention (the one place it is stated; the config, the simulated inverter and the
DBC follow it): **amplitude-invariant** Park transform. i_d, i_q, v_d and v_q are phase
peak values, so the electrical power is P = 3/2 (v_d i_d + v_q i_q), the copper loss is
3/2 R (i_d^2 + i_q^2), and space-vector modulation gives a voltage vector of at most
V_dc / sqrt(3) (``voltage_utilisation`` 0.577). With p pole pairs and magnet flux psi_m:

- K_b (``back_emf_v_s_per_rad``) is the peak phase back-EMF per mechanical rad/s,
  K_b = p psi_m, so the q-axis back-EMF is K_b w_m;
- the torque is T = 3/2 p (psi_m i_q + (L_d - L_q) i_d i_q). The motor is taken as
  non-salient (surface magnets, L_d = L_q), so (13) T_m = K_t i_q holds with
  K_t = 3/2 p psi_m = 3/2 K_b: mechanical power K_t i_q w_m equals the electrical power
  3/2 K_b w_m i_q the back-EMF takes (the power balance the configuration checks).

Steady state (di/dt = 0) with the electrical speed w_e = p w_m, (12) with its d axis:

    v_d = R i_d - w_e L_q i_q
    v_q = R i_q + w_e L_d i_d + K_b w_m

and the inverter's limits are the voltage ellipse v_d^2 + v_q^2 <= (u V_dc)^2 and the
current circle i_d^2 + i_q^2 <= I_peak^2. Field weakening is a negative i_d: it lowers
v_q. :class:`VoltageEllipse` gives, in closed form, the smallest |i_d| (i_d <= 0) that
meets the ellipse for a q-current, and whether it also lies inside the circle.
"""

from __future__ import annotations

import math
from typing import Protocol

RPM_TO_RAD_PER_S: float = 2.0 * math.pi / 60.0
# 3/2 of the amplitude-invariant dq transform: P = 3/2 (v_d i_d + v_q i_q), T = 3/2 p psi i_q,
# so T = K_t i_q and the back-EMF power 3/2 K_b w i_q balance when K_t = 3/2 K_b.
DQ_TORQUE_PER_BACK_EMF: float = 1.5
DQ_POWER_FACTOR: float = DQ_TORQUE_PER_BACK_EMF


class MotorConstants(Protocol):
    """The motor constants the equations read (the gateway's ``[motor]`` section has them).

    A protocol, so that the configuration can check itself with these equations while the
    equations know nothing of the configuration.
    """

    @property
    def torque_constant_nm_per_a(self) -> float:
        """K_t (Nm/A)."""

    @property
    def back_emf_v_s_per_rad(self) -> float:
        """K_b, peak phase V per mechanical rad/s."""

    @property
    def q_resistance_ohm(self) -> float:
        """Stator resistance per phase (Ohm)."""

    @property
    def d_inductance_h(self) -> float:
        """d-axis inductance L_d (H)."""

    @property
    def q_inductance_h(self) -> float:
        """q-axis inductance L_q (H)."""

    @property
    def pole_pairs(self) -> int:
        """Pole pairs p."""

    @property
    def peak_current_a(self) -> float:
        """Peak phase current (A), the current circle."""

    @property
    def voltage_utilisation(self) -> float:
        """Fraction of V_dc the modulation reaches (0.577 for SVM)."""


_sqrt = math.sqrt


def iq_from_torque_a(torque_nm: float, motor: MotorConstants) -> float:
    """q-axis current (A) for a shaft torque (Nm): T_m = K_t i_q (13)."""
    return torque_nm / motor.torque_constant_nm_per_a


def current_limit_torque_nm(motor: MotorConstants) -> float:
    """Largest torque magnitude (Nm) the peak current allows: K_t * I_peak (13), at i_d = 0."""
    return motor.torque_constant_nm_per_a * motor.peak_current_a


class VoltageEllipse:
    """The steady-state voltage limit of (12) at one speed and DC voltage, in i_d.

    v_d^2 + v_q^2 - V^2 is a quadratic A i_d^2 + 2 B i_d + C in i_d, with B and C
    depending on i_q: A = R^2 + (w_e L_d)^2, B = w_e L_d (R i_q + K_b w_m) - R w_e L_q i_q,
    C = (w_e L_q i_q)^2 + (R i_q + K_b w_m)^2 - V^2. Its coefficients for the present speed
    and voltage are computed once here, so a cycle costs a few multiplications and one
    square root. Build it with :meth:`DqMotor.at`.
    """

    __slots__ = ("_a", "_b0", "_b1", "_c0", "_c1", "_c2", "_emf", "_i_peak_sq", "_r", "_wld",
                 "_wlq", "available_v")

    def __init__(self, *, r_ohm: float, w_ld_ohm: float, w_lq_ohm: float, emf_v: float,
                 available_v: float, peak_current_a: float) -> None:
        self._r = r_ohm
        self._wld = w_ld_ohm  # w_e L_d (Ohm)
        self._wlq = w_lq_ohm  # w_e L_q (Ohm)
        self._emf = emf_v  # K_b w_m (V)
        self.available_v = available_v  # u V_dc (V)
        self._i_peak_sq = peak_current_a * peak_current_a
        self._a = r_ohm * r_ohm + w_ld_ohm * w_ld_ohm
        self._b0 = w_ld_ohm * emf_v
        self._b1 = r_ohm * (w_ld_ohm - w_lq_ohm)
        self._c0 = emf_v * emf_v - available_v * available_v
        self._c1 = 2.0 * r_ohm * emf_v
        self._c2 = w_lq_ohm * w_lq_ohm + r_ohm * r_ohm

    def min_id_a(self, iq_a: float) -> float:
        """Smallest |i_d| (A, i_d <= 0) meeting the ellipse for ``iq_a`` (A); NaN if none does.

        0 when the voltage suffices without field weakening. Otherwise the root of the
        quadratic nearest zero, written as -C / (B + sqrt(B^2 - A C)) so that it keeps its
        precision when the field weakening needed is small. The current circle is not
        applied here (:meth:`solve` does).
        """
        c = self._c0 + iq_a * (self._c1 + self._c2 * iq_a)
        if c <= 0.0:
            return 0.0
        b = self._b0 + self._b1 * iq_a
        disc = b * b - self._a * c
        if b <= 0.0 or not disc >= 0.0:
            return math.nan  # both roots positive or none: no i_d <= 0 meets the ellipse
        return -c / (b + _sqrt(disc))

    def solve(self, iq_a: float) -> tuple[float, float, bool]:
        """(i_d A, required voltage V, feasible) for the q-current ``iq_a`` (A, signed).

        i_d is the field-weakening current to command: the smallest |i_d| that meets the
        ellipse when that lies inside the current circle; otherwise the i_d that brings
        the voltage closest to the limit within the circle (the ellipse's centre, clipped
        to the circle), and ``feasible`` is False. The required voltage is the amplitude
        sqrt(v_d^2 + v_q^2) at that (i_d, i_q), to compare with :attr:`available_v`.
        """
        c = self._c0 + iq_a * (self._c1 + self._c2 * iq_a)
        i_peak_sq = self._i_peak_sq
        if c <= 0.0:
            id_a = 0.0
            if iq_a * iq_a <= i_peak_sq:  # no field weakening needed
                v_d = self._wlq * iq_a
                v_q = self._r * iq_a + self._emf
                return 0.0, _sqrt(v_d * v_d + v_q * v_q), True
        else:
            b = self._b0 + self._b1 * iq_a
            disc = b * b - self._a * c
            if b > 0.0 and disc >= 0.0:
                id_a = -c / (b + _sqrt(disc))
                if id_a * id_a + iq_a * iq_a <= i_peak_sq:  # on the ellipse, in the circle
                    return id_a, self.available_v, True
            # Out of reach: the quadratic's vertex -B/A is the i_d with the least voltage.
            room_sq = i_peak_sq - iq_a * iq_a  # i_d^2 the current circle leaves
            best = -b / self._a if b > 0.0 else 0.0
            floor = -_sqrt(room_sq) if room_sq > 0.0 else 0.0
            id_a = best if best > floor else floor
        v_d = self._r * id_a - self._wlq * iq_a
        v_q = self._r * iq_a + self._wld * id_a + self._emf
        return id_a, _sqrt(v_d * v_d + v_q * v_q), False


class DqMotor:
    """The motor constants (12)-(13) in the amplitude-invariant dq frame, looked up once.

    Plain floats so the simulated inverter, the configuration check and the per-cycle path
    share one implementation; :meth:`from_config` takes any :class:`MotorConstants`, such as
    the gateway's ``MotorConfig``.
    """

    __slots__ = ("back_emf_v_s_per_rad", "d_inductance_h", "peak_current_a", "pole_pairs",
                 "q_inductance_h", "resistance_ohm", "utilisation")

    def __init__(self, *, resistance_ohm: float, d_inductance_h: float, q_inductance_h: float,
                 pole_pairs: int, back_emf_v_s_per_rad: float, utilisation: float,
                 peak_current_a: float) -> None:
        self.resistance_ohm = resistance_ohm
        self.d_inductance_h = d_inductance_h
        self.q_inductance_h = q_inductance_h
        self.pole_pairs = pole_pairs
        self.back_emf_v_s_per_rad = back_emf_v_s_per_rad
        self.utilisation = utilisation
        self.peak_current_a = peak_current_a

    @classmethod
    def from_config(cls, motor: MotorConstants) -> DqMotor:
        """Take the constants of the gateway's motor configuration."""
        return cls(resistance_ohm=motor.q_resistance_ohm, d_inductance_h=motor.d_inductance_h,
                   q_inductance_h=motor.q_inductance_h, pole_pairs=motor.pole_pairs,
                   back_emf_v_s_per_rad=motor.back_emf_v_s_per_rad,
                   utilisation=motor.voltage_utilisation, peak_current_a=motor.peak_current_a)

    def at_radps(self, speed_radps: float, dc_voltage_v: float) -> VoltageEllipse:
        """Build the voltage ellipse at ``speed_radps`` (mechanical rad/s) and ``dc_voltage_v``."""
        w_e = self.pole_pairs * speed_radps
        return VoltageEllipse(r_ohm=self.resistance_ohm, w_ld_ohm=w_e * self.d_inductance_h,
                              w_lq_ohm=w_e * self.q_inductance_h,
                              emf_v=self.back_emf_v_s_per_rad * speed_radps,
                              available_v=self.utilisation * dc_voltage_v,
                              peak_current_a=self.peak_current_a)

    def at(self, speed_rpm: float, dc_voltage_v: float) -> VoltageEllipse:
        """Build the voltage ellipse at ``speed_rpm`` (rpm, signed) and ``dc_voltage_v`` (V)."""
        return self.at_radps(speed_rpm * RPM_TO_RAD_PER_S, dc_voltage_v)


class FieldWeakening:
    """:meth:`VoltageEllipse.solve` for the per-cycle path, with its answers kept.

    The ellipse is rebuilt only when the speed or the DC voltage changes and solved again
    only when the q-current does: the event path runs several times per INV_Status with
    the same speed, and often with the same command. ``fallback_dc_voltage_v`` (V) stands
    in while the DC voltage is unknown.
    """

    __slots__ = ("_dc_v", "_dq", "_fallback_v", "_iq", "_result", "_speed", "ellipse")

    def __init__(self, dq: DqMotor, fallback_dc_voltage_v: float) -> None:
        self._dq = dq
        self._fallback_v = fallback_dc_voltage_v
        self._speed = 0.0
        self._dc_v = fallback_dc_voltage_v
        self.ellipse = dq.at(0.0, fallback_dc_voltage_v)  # the ellipse of the last call
        self._iq = 0.0
        self._result = self.ellipse.solve(0.0)

    def solve(self, iq_a: float, speed_rpm: float,
              dc_voltage_v: float | None) -> tuple[float, float, bool]:
        """Solve for ``iq_a`` (A) at ``speed_rpm`` and ``dc_voltage_v`` (V, None: unknown)."""
        if dc_voltage_v is None:
            dc_voltage_v = self._fallback_v
        if speed_rpm != self._speed or dc_voltage_v != self._dc_v:
            self._speed, self._dc_v = speed_rpm, dc_voltage_v
            self.ellipse = self._dq.at(speed_rpm, dc_voltage_v)
        elif iq_a == self._iq:
            return self._result
        self._iq = iq_a
        self._result = result = self.ellipse.solve(iq_a)
        return result


def field_weakening(iq_a: float, speed_rpm: float, dc_voltage_v: float,
                    motor: MotorConstants) -> tuple[float, float, bool]:
    """(i_d A, required voltage V, feasible) for ``iq_a`` (A) at ``speed_rpm`` and ``dc_voltage_v``.

    The one-off form of :meth:`VoltageEllipse.solve`: builds the ellipse for the call.
    """
    return DqMotor.from_config(motor).at(speed_rpm, dc_voltage_v).solve(iq_a)
