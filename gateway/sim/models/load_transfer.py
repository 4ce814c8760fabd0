"""Vertical tyre loads: static split, longitudinal load transfer and a roll degree of freedom.

Longitudinal (no pitch degree of freedom): the summed tyre forces in x act at the ground,
h below the CG, so the front axle loses h * sum(F_x) / L (aero drag is taken to act at
CG height). The double-track model feeds it the tyre forces through a first-order lag,
the body's pitch settling.

Lateral, quasi-static (:class:`LoadTransfer`, the steady state of the roll model): h times
sum(F_y) is shared between the axles by the chassis' steady-state front share and moves
load to the outer (right, for F_y > 0) wheels: delta = share * h * sum(F_y) / track.

Lateral, dynamic (:class:`RollModel`): the body (the whole mass; the unsprung masses
are not separated) rolls about the roll axis through the front and rear roll centres,
h' above it at the CG. Roll phi is positive right side down (ISO 8855), as a left turn
rolls it:

    I_roll phi'' = h' sum(F_y) + m g h' phi - (K_f + K_r) phi - (C_f + C_r) phi'

with I_roll = I_xx + m h'^2. Each axle i carries to its wheels the roll moment of its
springs and dampers plus its own lateral force acting at its roll centre:

    dFz_i = (K_i phi + C_i phi' + F_yi h_rci) / t_i

to the right wheel, from the left one. A wheel whose load would fall below zero lifts:
it carries zero, and the other wheel of its axle carries the whole axle load (the
transfer saturates; the roll-over that would follow a lift of both inner wheels is not
modelled). The lift is reported per wheel.
"""

from __future__ import annotations

from gateway.sim.params import GRAVITY_MPS2, ChassisParams

Loads = tuple[float, float, float, float]
Lifts = tuple[bool, bool, bool, bool]


class LoadTransfer:
    """Wheel loads (N) of one vehicle, in the order FL, FR, RL, RR (quasi-static lateral)."""

    __slots__ = ("_front_lat", "_long", "_rear_lat", "_static_front", "_static_rear")

    def __init__(self, chassis: ChassisParams) -> None:
        weight = chassis.mass_kg * GRAVITY_MPS2
        wheelbase = chassis.wheelbase_m
        h = chassis.cg_height_m
        share = chassis.front_roll_stiffness_share
        self._static_front = weight * chassis.cg_to_rear_axle_m / (2.0 * wheelbase)
        self._static_rear = weight * chassis.cg_to_front_axle_m / (2.0 * wheelbase)
        self._long = h / (2.0 * wheelbase)  # per wheel, per N of summed F_x
        self._front_lat = share * h / chassis.track_front_m  # per front wheel, per N of F_y
        self._rear_lat = (1.0 - share) * h / chassis.track_rear_m

    def loads_n(self, fx_sum_n: float, fy_sum_n: float, cos_grade: float) -> Loads:
        """Vertical loads (N) for the summed body-frame tyre forces (N) and cos(grade angle)."""
        front = self._static_front * cos_grade - self._long * fx_sum_n
        rear = self._static_rear * cos_grade + self._long * fx_sum_n
        d_front = self._front_lat * fy_sum_n
        d_rear = self._rear_lat * fy_sum_n
        fl, fr = front - d_front, front + d_front
        rl, rr = rear - d_rear, rear + d_rear
        if fl >= 0.0 and fr >= 0.0 and rl >= 0.0 and rr >= 0.0:
            return fl, fr, rl, rr
        total = 2.0 * (self._static_front + self._static_rear) * cos_grade
        fl, fr, rl, rr = max(fl, 0.0), max(fr, 0.0), max(rl, 0.0), max(rr, 0.0)
        kept = fl + fr + rl + rr
        if kept <= 0.0:  # only in absurd force inputs: fall back to the static split
            return (self._static_front * cos_grade, self._static_front * cos_grade,
                    self._static_rear * cos_grade, self._static_rear * cos_grade)
        scale = total / kept
        return fl * scale, fr * scale, rl * scale, rr * scale


class RollModel:
    """The body's roll degree of freedom and the wheel loads it gives (FL, FR, RL, RR).

    Per step: :meth:`loads_n` from the present roll state and the axle forces of the
    previous step, then :meth:`advance` with the new lateral tyre forces. ``roll_rad``
    and ``roll_rate_radps`` are the state (positive right side down); ``lift`` tells
    which wheels carried zero load in the last :meth:`loads_n`.
    """

    __slots__ = (
        "_c_front",
        "_c_rear",
        "_c_total",
        "_hrc_front",
        "_hrc_rear",
        "_inv_inertia",
        "_inv_track_front",
        "_inv_track_rear",
        "_k_front",
        "_k_rear",
        "_k_total",
        "_long",
        "_roll_arm",
        "_static_front",
        "_static_rear",
        "lift",
        "roll_rad",
        "roll_rate_radps",
    )

    def __init__(self, chassis: ChassisParams) -> None:
        weight = chassis.mass_kg * GRAVITY_MPS2
        wheelbase = chassis.wheelbase_m
        self._static_front = weight * chassis.cg_to_rear_axle_m / (2.0 * wheelbase)
        self._static_rear = weight * chassis.cg_to_front_axle_m / (2.0 * wheelbase)
        self._long = chassis.cg_height_m / (2.0 * wheelbase)
        arm = chassis.roll_arm_m
        self._roll_arm = arm
        self._k_front = chassis.roll_stiffness_front_nm_per_rad
        self._k_rear = chassis.roll_stiffness_rear_nm_per_rad
        # The CG's sideways shift as the body rolls acts as a negative stiffness.
        self._k_total = chassis.roll_stiffness_nm_per_rad - weight * arm
        self._c_front = chassis.roll_damping_front_nms_per_rad
        self._c_rear = chassis.roll_damping_rear_nms_per_rad
        self._c_total = self._c_front + self._c_rear
        self._hrc_front = chassis.roll_centre_height_front_m
        self._hrc_rear = chassis.roll_centre_height_rear_m
        self._inv_track_front = 1.0 / chassis.track_front_m
        self._inv_track_rear = 1.0 / chassis.track_rear_m
        self._inv_inertia = 1.0 / (chassis.roll_inertia_kg_m2 + chassis.mass_kg * arm * arm)
        self.roll_rad = 0.0
        self.roll_rate_radps = 0.0
        self.lift: Lifts = (False, False, False, False)

    @property
    def load_constants(self) -> tuple[float, ...]:
        """What :meth:`loads_n` reads, for an inlined copy (a test checks the two agree).

        Static front and rear wheel load (N), longitudinal transfer per wheel per N of
        F_x, then for the front and the rear axle: roll stiffness (N m/rad), roll damping
        (N m s/rad), roll centre height (m), 1 / track (1/m).
        """
        return (self._static_front, self._static_rear, self._long,
                self._k_front, self._c_front, self._hrc_front, self._inv_track_front,
                self._k_rear, self._c_rear, self._hrc_rear, self._inv_track_rear)

    @property
    def dynamics_constants(self) -> tuple[float, float, float, float]:
        """What :meth:`advance` reads: h' (m), K - m g h' (N m/rad), C (N m s/rad), 1/I_roll."""
        return self._roll_arm, self._k_total, self._c_total, self._inv_inertia

    def loads_n(self, fx_sum_n: float, fy_front_n: float, fy_rear_n: float,
                cos_grade: float) -> Loads:
        """Vertical loads (N) from the roll state, the (lagged) summed F_x and the axle F_y (N).

        ``fy_front_n`` and ``fy_rear_n`` are each axle's body-frame lateral tyre force.
        """
        phi, rate = self.roll_rad, self.roll_rate_radps
        front = self._static_front * cos_grade - self._long * fx_sum_n
        rear = self._static_rear * cos_grade + self._long * fx_sum_n
        d_front = (self._k_front * phi + self._c_front * rate
                   + fy_front_n * self._hrc_front) * self._inv_track_front
        d_rear = (self._k_rear * phi + self._c_rear * rate
                  + fy_rear_n * self._hrc_rear) * self._inv_track_rear
        fl, fr = front - d_front, front + d_front
        rl, rr = rear - d_rear, rear + d_rear
        if fl > 0.0 and fr > 0.0 and rl > 0.0 and rr > 0.0:
            if self.lift[0] or self.lift[1] or self.lift[2] or self.lift[3]:
                self.lift = (False, False, False, False)
            return fl, fr, rl, rr
        loads, self.lift = lifted_loads((fl, fr, rl, rr), front, rear)
        return loads

    def advance(self, fy_sum_n: float, dt_s: float) -> None:
        """Advance the roll by ``dt_s`` (s) under the summed body-frame lateral tyre force (N).

        Semi-implicit Euler: the roll mode (about 1.3 Hz) is slow against a 1 ms step.
        """
        accel = (self._roll_arm * fy_sum_n - self._k_total * self.roll_rad
                 - self._c_total * self.roll_rate_radps) * self._inv_inertia
        self.roll_rate_radps += dt_s * accel
        self.roll_rad += dt_s * self.roll_rate_radps

    def steady_roll_rad(self, fy_sum_n: float) -> float:
        """Roll angle (rad) of a steady turn with the summed lateral tyre force ``fy_sum_n`` (N)."""
        return self._roll_arm * fy_sum_n / self._k_total


def lifted_loads(raw: Loads, front_n: float, rear_n: float) -> tuple[Loads, Lifts]:
    """Return the loads (N) and lift flags when a raw load is <= 0.

    A lifted wheel carries zero and the other wheel of its axle the axle's whole load
    (2 * ``front_n`` or 2 * ``rear_n``, the per-wheel axle loads before the lateral
    transfer); an axle off the ground altogether carries zero.
    """
    fl, fr, rl, rr = raw
    lift = (fl <= 0.0, fr <= 0.0, rl <= 0.0, rr <= 0.0)
    axle_front = max(2.0 * front_n, 0.0)
    axle_rear = max(2.0 * rear_n, 0.0)
    if lift[0] or lift[1]:
        fl, fr = (0.0, axle_front) if lift[0] else (axle_front, 0.0)
    if lift[2] or lift[3]:
        rl, rr = (0.0, axle_rear) if lift[2] else (axle_rear, 0.0)
    return (fl, fr, rl, rr), lift
