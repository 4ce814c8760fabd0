"""The traction (ASR) and drag-torque (MSR) slip controllers of the simulated ESP.

Pure code: wheel speeds and torques in, torque targets and brake pressures out; the
ECU (:mod:`gateway.sim.ecus.esp`) turns them into CAN frames and hydraulic requests.

Behaviour, after the paper's section 4.1:

* A drive wheel *spins* when it runs faster than the non-driven wheel on the same side
  by more than ``trigger_kph`` (5-6 km/h).
* Both drive wheels spinning (or their mean, the differential carrier, running more
  than the threshold over the rear): engine (motor) torque intervention. A PI
  controller on the slip of the *slower* drive wheel drives it to the target slip.
  While the brake has not caught a spinning wheel yet, the mean slip of both wheels,
  less ``mean_slip_allowance_kph``, limits the torque too: the hydraulics build
  400 bar/s, and a wheel on ice spins up faster than that. Its output is the torque
  the ESP allows. The integral starts from the estimated road torque: the
  actual motor torque minus what accelerated the driveline,
  ``T_road = T_actual - J_driveline * k * dw/dt`` (at the motor shaft), as a
  production TCS estimates its "mu torque". The fast path is the full PI output and
  reacts in the same cycle. The slow path is the integral part alone: lower while the
  wheel spins, and it comes back later than the fast path when the wheel grips again.
* One wheel spinning, or one far faster than the other: brake that wheel
  (differential-lock function). A PI controller per front wheel brings its slip down
  to the other wheel's slip (never below the target). The open differential then
  passes the braked torque to the wheel with grip. The pressure has a feed-forward of
  the half-shaft torque (the open differential gives each wheel half the motor's
  torque at the wheels), so the brake follows the motor torque at once. The integral
  starts at minus the wheel's estimated road torque, so the first pressure is the one
  that stops the wheel's spin-up: ``p = (T_half - T_road_half) / G + kp e``.
* MSR: a drive wheel running slower than the non-driven wheel by more than
  ``msr_trigger_kph`` (at low speed: ``msr_trigger_slip`` by (9)) while the motor
  regenerates starts the drag-torque controller. Its output is a *floor*, the least
  motor torque allowed, and it may be negative: a partial regeneration limit, not an
  on/off switch. A PI controller on the lock (brake) slip of the more locked drive
  wheel drives it to the target slip, ``s v`` below the rear wheel by (9). The
  integral starts at the estimated road torque (the regeneration the tyres carry
  now), as the ASR integral does. The proportional part only lifts the floor (less
  regeneration at once against a locking wheel), so the floor never drops in a step.
  The floor lies between the driver's demand (never more regeneration than asked for)
  and ``msr_max_nm`` (a small drive torque against drag, never propulsion). While the
  wheel slips less than the target the floor falls towards the driver's demand at up
  to ``msr_recovery_rate_nm_per_s``, but not below the estimated road torque less
  ``msr_road_margin_nm``: regeneration the tyres cannot carry would only lock the
  wheel again. The request ends, without a hold time, once the slip is back below the
  target and the floor has reached the driver's demand (or the driver asks for
  propulsion); the next lock starts it again from the road torque.
* The gateway's answers bound the torque controllers (see :mod:`gateway.sim.ecus.esp`
  for the conventions): no target above the maximum or below the minimum available
  torque, and no integration away from the actual torque while the gateway reports
  that the motor does not follow (``engine_follows`` False: LIMITED, or the request
  not acknowledged yet), so nothing winds up that the motor cannot deliver.
* Engine intervention unavailable (the ESP's degraded state): no torque or MSR
  requests; the brake paths keep working (brake-based traction control). As in a
  production ESP they only balance the drive wheels against each other: braking both
  wheels against a full-torque motor would turn the motor's power into brake heat.
  Symmetric spin (both wheels on low friction) stays uncontrolled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from gateway.sim.ecus.pi import PiController
from gateway.sim.ecus.wheels import KPH_PER_MPS, Quad
from gateway.sim.params import VehicleParams


@dataclass(frozen=True, slots=True)
class TractionTuning:
    """Calibration of the slip controllers. Speeds in km/h, torques in Nm at the motor."""

    # Paper 4.1: ASR acts when a drive wheel runs 5-6 km/h faster than the non-driven
    # wheel on the same side.
    trigger_kph: float = 5.5
    # The shipped tyre's longitudinal force peaks at 11.7 % slip (9); 8 % keeps the
    # wheel on the stable, rising side with about 96 % of the peak force, and leaves
    # room for the overshoot of a loop with 20-30 ms of bus and inverter delay.
    target_slip: float = 0.08
    # Near standstill the target slip speed would go to zero; this floor, one bit of
    # the wheel-speed signal (0.05 km/h), keeps the controller from chasing resolution.
    min_slip_speed_kph: float = 0.05
    mean_slip_allowance_kph: float = 2.0
    torque_kp_nm_per_kph: float = 12.0
    torque_ki_nm_per_kph_s: float = 40.0
    # Driveline seen from the motor shaft for the road-torque estimate: rotor plus both
    # front wheels reflected through the reduction, kg m^2, and the ratio itself. The
    # defaults are those of the shipped vehicle; see for_vehicle().
    driveline_inertia_kg_m2: float = 0.066
    reduction_ratio: float = 9.6
    wheel_radius_m: float = 0.31
    # The wheel-acceleration estimate is smoothed over about two ESP cycles, s.
    road_torque_filter_s: float = 0.02
    # At low speed the target slip is a small slip speed, and so is its error; the
    # torque controller's integral gain rises towards standstill (up to this factor
    # below gain_schedule_kph / factor) so it still finds the friction limit quickly.
    # The proportional part keeps its gain: the wheel's response to torque does not
    # depend on the speed.
    gain_schedule_kph: float = 10.0
    gain_schedule_max: float = 4.0
    # While the grip wheel slips less than the target, the allowed torque rises at
    # least this fast (Nm/s at the motor), as a production TCS ramps the engine torque
    # back: the integral alone creeps when the slip error is a fraction of a km/h.
    # Full rate from recovery_band_kph below the target, proportional inside it. The
    # ramp waits while a braked wheel still slips more than the band above its brake
    # target: more torque would only go into that wheel's brake.
    recovery_rate_nm_per_s: float = 300.0
    recovery_band_kph: float = 0.2
    # An ASR or brake intervention ends only after its controller has not limited for
    # this long (MSR ends without a hold, see the module docstring).
    release_hold_s: float = 0.3
    # One bar slows a braked front wheel by about 15 km/h/s; these gains give a loop
    # time constant near 0.1 s, slower than the hydraulics (15 ms lag, 400 bar/s).
    brake_kp_bar_per_kph: float = 1.2
    brake_ki_bar_per_kph_s: float = 10.0
    # The ESP's hydraulic unit coding: front brake torque per bar (Nm/bar) and the
    # driveline efficiency from motor to wheels (both from the vehicle, for_vehicle()).
    brake_gain_nm_per_bar: float = 24.0
    driveline_efficiency: float = 0.95
    # The integrals see at most this error (km/h): the initial spin-up is many times
    # larger and would wind the pressure (or the torque cut) far past what holds the
    # wheel once it grips.
    integral_error_max_kph: float = 3.0
    # Highest pressure the ESP's pump builds for traction control (the hydraulic unit
    # can do more, traction control needs far less).
    brake_max_bar: float = 100.0
    msr_trigger_kph: float = 4.0
    # ... or, at lower speeds, this lock slip by (9): 4 km/h is 13 % at 30 km/h, past
    # the tyre's peak, while 5 % keeps the wheel on the stable side at every speed.
    msr_trigger_slip: float = 0.05
    # The drive wheel answers a floor change as it answers an ASR torque change (same
    # driveline), so the MSR loop has the torque path's gains.
    msr_kp_nm_per_kph: float = 12.0
    msr_ki_nm_per_kph_s: float = 40.0
    # While the wheel slips less than the target the floor falls towards the driver's
    # regeneration at this rate (Nm/s at the motor), full rate from
    # msr_recovery_band_kph below the target, proportional inside it: regen comes back
    # without re-locking the wheel (the integral alone, 40 Nm/(km/h s) on at most
    # 3 km/h, is slower). The band is wider than the torque path's because
    # a floor that overshoots locks the wheel, where an ASR limit only lets it spin.
    msr_recovery_rate_nm_per_s: float = 150.0
    msr_recovery_band_kph: float = 1.0
    # How far (Nm) the floor may go below the estimated road torque while it descends:
    # a probe for more grip, small against the 30 Nm a µ 0.1 road carries.
    msr_road_margin_nm: float = 5.0
    # MSR asks for drag compensation only, never for propulsion.
    msr_max_nm: float = 30.0

    @classmethod
    def for_vehicle(cls, params: VehicleParams) -> TractionTuning:
        """Tuning with the driveline constants of ``params`` (the ESP's vehicle coding)."""
        k = params.transmission.reduction_ratio
        inertia = params.motor.rotor_inertia_kg_m2 + 2.0 * params.wheels.inertia_front_kg_m2 / k**2
        return cls(driveline_inertia_kg_m2=inertia, reduction_ratio=k,
                   wheel_radius_m=params.wheels.effective_radius_m,
                   brake_gain_nm_per_bar=params.brakes.gain_front_nm_per_bar,
                   driveline_efficiency=params.transmission.efficiency)


@dataclass(frozen=True, slots=True)
class TractionDemand:
    """What the slip controllers want this cycle, with their inputs for the trace."""

    asr_active: bool
    fast_nm: float  # allowed motor torque, fast path (Nm); meaningful while asr_active
    slow_nm: float  # allowed motor torque, slow path (Nm)
    msr_active: bool
    msr_nm: float  # floor of the motor torque while msr_active (Nm; < 0: a regen limit)
    brake_bar: Quad  # ESP brake pressure request per wheel (bar), rear always 0
    slip_speed_kph: tuple[float, float]  # front-left, front-right over the rear wheel
    target_slip_speed_kph: tuple[float, float]
    road_torque_nm: float  # estimated torque the road takes, at the motor shaft


@dataclass(slots=True)
class _Path:
    """One controller with its on/off state and release timer."""

    pi: PiController
    active: bool = False
    quiet_s: float = 0.0  # time the controller has not been limiting

    def start(self, integral: float) -> None:
        self.active = True
        self.quiet_s = 0.0
        self.pi.reset(integral)

    def stop(self) -> None:
        self.active = False
        self.quiet_s = 0.0
        self.pi.reset(0.0)

    def hold_release(self, limiting: bool, dt_s: float, hold_s: float) -> None:
        """Count quiet time; stop after ``hold_s`` without limiting."""
        self.quiet_s = 0.0 if limiting else self.quiet_s + dt_s
        if self.quiet_s >= hold_s:
            self.stop()


@dataclass(slots=True)
class TractionController:
    """ASR torque path, per-wheel brake paths and MSR (see the module docstring)."""

    tuning: TractionTuning = field(default_factory=TractionTuning)
    _torque: _Path = field(init=False)
    _brakes: tuple[_Path, ...] = field(init=False)
    _msr: _Path = field(init=False)
    _front_kph: float | None = field(init=False, default=None)
    _brake_lagging: bool = field(init=False, default=False)
    _road_nm: float = field(init=False, default=0.0)

    def __post_init__(self) -> None:
        t = self.tuning
        # The torque path's proportional part is applied outside the PI (see
        # _torque_step): the controller object integrates the scheduled error only.
        self._torque = _Path(PiController(0.0, t.torque_ki_nm_per_kph_s, 0.0, 0.0,
                                          integral_error_max=t.integral_error_max_kph))
        # The brake integral holds minus the road torque's pressure: it may be negative.
        self._brakes = tuple(
            _Path(PiController(0.0, t.brake_ki_bar_per_kph_s, -t.brake_max_bar,
                               t.brake_max_bar,
                               integral_error_max=t.integral_error_max_kph))
            for _ in range(2))
        # The floor's limits follow the driver's demand every cycle (see _msr_step).
        self._msr = _Path(PiController(t.msr_kp_nm_per_kph, t.msr_ki_nm_per_kph_s, 0.0,
                                       t.msr_max_nm,
                                       integral_error_max=t.integral_error_max_kph))

    def target_slip_speed_kph(self, reference_kph: float) -> float:
        """Slip speed (km/h) at which the wheel has the target slip, at this vehicle speed.

        Slip by (9) while driving is ``dv / (v + dv)``, so ``dv = s / (1 - s) * v``.
        """
        s = self.tuning.target_slip
        return max(self.tuning.min_slip_speed_kph, s / (1.0 - s) * max(reference_kph, 0.0))

    def target_lock_speed_kph(self, reference_kph: float) -> float:
        """Lock speed (km/h) at which a braked wheel has the target slip at this speed.

        Slip by (9) while braking is ``-dv / v``, so ``dv = s * v``.
        """
        s = self.tuning.target_slip
        return max(self.tuning.min_slip_speed_kph, s * max(reference_kph, 0.0))

    def step(self, dt_s: float, wheel_kph: Quad, driver_nm: float, actual_nm: float,
             engine_intervention: bool, *, min_torque_nm: float = -math.inf,
             max_torque_nm: float = math.inf, engine_follows: bool = True) -> TractionDemand:
        """Advance the controllers by ``dt_s`` (s).

        ``wheel_kph``: the four wheel speeds (km/h). ``driver_nm``: the driver's torque
        demand, ``actual_nm``: the motor's actual torque, both at the motor shaft (Nm,
        as reported by the gateway). ``engine_intervention``: False in the ESP's
        degraded state (brakes only). ``min_torque_nm``/``max_torque_nm``: the torque
        range the gateway has available now (Nm at the shaft); no target lies outside
        it. ``engine_follows``: False while the gateway reports that the motor does not
        follow the request (LIMITED, or not acknowledged): the integrals then hold
        instead of winding up.
        """
        t = self.tuning
        slip = (wheel_kph.fl - wheel_kph.rl, wheel_kph.fr - wheel_kph.rr)
        target = (self.target_slip_speed_kph(wheel_kph.rl),
                  self.target_slip_speed_kph(wheel_kph.rr))
        spinning = (slip[0] > t.trigger_kph, slip[1] > t.trigger_kph)
        self._estimate_road_torque(dt_s, 0.5 * (wheel_kph.fl + wheel_kph.fr), actual_nm)
        if engine_intervention:
            fast_nm, slow_nm = self._torque_step(dt_s, slip, target, spinning,
                                                 driver_nm=driver_nm, actual_nm=actual_nm,
                                                 max_torque_nm=max_torque_nm,
                                                 engine_follows=engine_follows)
            msr_nm = self._msr_step(dt_s, wheel_kph, driver_nm, actual_nm,
                                    lowest_nm=min_torque_nm, highest_nm=max_torque_nm,
                                    engine_follows=engine_follows)
        else:
            self._torque.stop()
            self._msr.stop()
            fast_nm = slow_nm = max(driver_nm, 0.0)
            msr_nm = 0.0
        brake = self._brake_step(dt_s, slip, target, spinning, max(actual_nm, 0.0))
        return TractionDemand(
            asr_active=self._torque.active,
            fast_nm=fast_nm,
            slow_nm=slow_nm,
            msr_active=self._msr.active,
            msr_nm=msr_nm,
            brake_bar=Quad(brake[0], brake[1], 0.0, 0.0),
            slip_speed_kph=slip,
            target_slip_speed_kph=target,
            road_torque_nm=self._road_nm,
        )

    def _estimate_road_torque(self, dt_s: float, front_kph: float, actual_nm: float) -> None:
        """Update the filtered road-torque estimate (Nm at the motor shaft)."""
        t = self.tuning
        previous = self._front_kph
        self._front_kph = front_kph
        if previous is None:
            self._road_nm = actual_nm
            return
        carrier_accel = (front_kph - previous) / KPH_PER_MPS / t.wheel_radius_m / dt_s
        raw = actual_nm - t.driveline_inertia_kg_m2 * t.reduction_ratio * carrier_accel
        self._road_nm += (raw - self._road_nm) * min(dt_s / t.road_torque_filter_s, 1.0)

    def _torque_step(self, dt_s: float, slip: tuple[float, float],
                     target: tuple[float, float], spinning: tuple[bool, bool],
                     *, driver_nm: float, actual_nm: float, max_torque_nm: float,
                     engine_follows: bool) -> tuple[float, float]:
        t = self.tuning
        path = self._torque
        demand = max(driver_nm, 0.0)
        # A torque target above what the motor has available is no target at all, and an
        # integral above it would wind up: the gateway's maximum bounds both.
        ceiling = min(demand, max(max_torque_nm, 0.0))
        mean_slip = 0.5 * (slip[0] + slip[1])
        if not path.active:
            both = (spinning[0] and spinning[1]) or mean_slip > t.trigger_kph
            if not (both and demand > 0.0):
                return demand, demand
            path.pi.set_limits(0.0, ceiling)
            path.start(min(max(self._road_nm, 0.0), max(actual_nm, 0.0)))
        if demand <= 0.0:  # the driver lifted off: nothing left to reduce
            path.stop()
            return demand, demand
        path.pi.set_limits(0.0, ceiling)
        # The slower drive wheel is the one with grip; the faster one is the brakes' job.
        # A wheel the ESP is braking says nothing about the torque: its low slip is the
        # brake's doing, and regulating on it would drive the torque up to full demand.
        errs = [slip[i] - target[i] for i in (0, 1) if not self._brakes[i].active]
        if not errs:
            errs = [slip[0] - target[0], slip[1] - target[1]]
        error = max(min(errs),
                    mean_slip - 0.5 * (target[0] + target[1]) - t.mean_slip_allowance_kph)
        gain = self._low_speed_gain(target)
        before = path.pi.integral
        path.pi.step(-error * gain, dt_s)
        if not engine_follows and path.pi.integral < before:
            # The motor stays above the limit: lowering it further only winds up.
            path.pi.reset(before)
        if error < 0.0 and not self._brake_lagging:
            ramp = t.recovery_rate_nm_per_s * dt_s * min(-error / t.recovery_band_kph, 1.0)
            if path.pi.integral < before + ramp:
                path.pi.reset(before + ramp)
        slow = path.pi.integral
        # The fast path only ever cuts below the slow one (VW keeps fast <= slow), also
        # while the torque recovers: there the slow path alone leads the torque back.
        fast = min(max(slow - t.torque_kp_nm_per_kph * max(error, 0.0), 0.0), slow)
        path.hold_release(limiting=fast < demand or error > 0.0, dt_s=dt_s,
                          hold_s=t.release_hold_s)
        if not path.active:
            return demand, demand
        return fast, slow

    def _low_speed_gain(self, target: tuple[float, float]) -> float:
        """Integral gain factor (>= 1) of the low-speed schedule, from the target slip speeds."""
        t = self.tuning
        reference_kph = max(target) * (1.0 - t.target_slip) / t.target_slip
        return min(max(t.gain_schedule_kph / max(reference_kph, 1e-3), 1.0),
                   t.gain_schedule_max)

    def _brake_step(self, dt_s: float, slip: tuple[float, float],
                    target: tuple[float, float], spinning: tuple[bool, bool],
                    actual_nm: float) -> tuple[float, float]:
        t = self.tuning
        out = [0.0, 0.0]
        gain = self._low_speed_gain(target)
        lagging = False
        # Pressure that holds half the motor's torque at the wheels (bar).
        to_wheel = t.reduction_ratio * t.driveline_efficiency / (2.0 * t.brake_gain_nm_per_bar)
        feedforward = actual_nm * to_wheel
        # The road cannot take more than the motor gives for long: a decelerating wheel
        # makes the estimate overshoot for a moment.
        road = min(max(self._road_nm, 0.0), actual_nm) * to_wheel
        for i, path in enumerate(self._brakes):
            j = 1 - i
            # Differential lock: bring this wheel down to the other one's slip.
            error = slip[i] - max(slip[j], target[i])
            start = (spinning[i] and not spinning[j]) or slip[i] - slip[j] > t.trigger_kph
            # Only one wheel of the axle is braked at a time: while the other one is, it
            # is the spinning one, and this one spins only because the differential
            # drives it faster when its partner is held.
            start = start and not self._brakes[j].active
            if not path.active:
                if not start:
                    continue
                path.start(-road)
            path.pi.step(error * gain, dt_s)
            # The schedule scales the integral only (see gain_schedule_kph).
            pressure = min(max(feedforward + path.pi.integral + t.brake_kp_bar_per_kph * error,
                               0.0), t.brake_max_bar)
            path.hold_release(limiting=pressure > 0.0 or error > 0.0, dt_s=dt_s,
                              hold_s=t.release_hold_s)
            out[i] = pressure if path.active else 0.0
            lagging = lagging or (path.active and error > t.recovery_band_kph)
        self._brake_lagging = lagging
        return out[0], out[1]

    def _msr_step(self, dt_s: float, wheel_kph: Quad, driver_nm: float, actual_nm: float,
                  *, lowest_nm: float, highest_nm: float, engine_follows: bool) -> float:
        t = self.tuning
        path = self._msr
        lock = (wheel_kph.rl - wheel_kph.fl, wheel_kph.rr - wheel_kph.fr)
        regenerating = actual_nm < 0.0 or driver_nm < 0.0
        if driver_nm > 0.0:  # the driver asks for propulsion: no drag to compensate
            path.stop()
            return 0.0
        # Never more regeneration than the driver asks for or the motor has, never more
        # drive torque than drag compensation needs or the motor has.
        deepest = max(driver_nm, lowest_nm)
        path.pi.set_limits(min(deepest, t.msr_max_nm),
                           max(min(t.msr_max_nm, highest_nm), deepest))
        if not path.active:
            trigger = [max(t.min_slip_speed_kph,
                           min(t.msr_trigger_kph, t.msr_trigger_slip * max(rear, 0.0)))
                       for rear in (wheel_kph.rl, wheel_kph.rr)]
            if not (regenerating and (lock[0] > trigger[0] or lock[1] > trigger[1])):
                return 0.0
            path.start(self._road_nm)  # the regeneration the tyres carry now
        error = max(lock[0] - self.target_lock_speed_kph(wheel_kph.rl),
                    lock[1] - self.target_lock_speed_kph(wheel_kph.rr))
        before = path.pi.integral
        path.pi.step(error, dt_s)
        if not engine_follows and path.pi.integral > before:
            # The motor regenerates more than the floor allows: raising it only winds up.
            path.pi.reset(before)
        if error < 0.0:
            band = min(-error / t.msr_recovery_band_kph, 1.0)
            ramp = t.msr_recovery_rate_nm_per_s * dt_s * band
            if path.pi.integral > before - ramp:
                path.pi.reset(before - ramp)
            # Regeneration the tyres do not carry only decelerates the wheel into the
            # next lock: the floor descends no further than the road torque estimate
            # allows (while the tyres carry more, the estimate follows the torque down).
            carried = min(before, self._road_nm - t.msr_road_margin_nm)
            if path.pi.integral < carried:
                path.pi.reset(carried)
        pi = path.pi
        # The proportional part only ever lifts the floor (less regeneration, at once,
        # against a locking wheel); regeneration comes back through the integral alone,
        # at the recovery rate, so the floor never drops in a step.
        floor = min(pi.integral + t.msr_kp_nm_per_kph * max(error, 0.0), pi.out_max)
        if error <= 0.0 and floor <= pi.out_min:
            # The slip is back and the floor has reached the driver's regeneration: the
            # limit no longer limits, so the request ends here, without a hold.
            path.stop()
            return 0.0
        return floor
