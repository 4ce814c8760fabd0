"""The adaptation step: ESP targets, driver demand and the envelope become one torque command.

All torques are oriented (positive = the selected drive direction), in Nm::

    fast, slow      ASR targets (TorqueReductionFast/TorqueReductSlow x reference)
    slow_lag        mimic:  slow_lag += (slow - slow_lag) * (1 - exp(-dt / tau))
                    direct: slow_lag = slow
    limit           min(fast, slow_lag)                     while ASR is honoured
    ceiling         = limit while ASR is honoured; afterwards it rises from the
                    torque in effect at the recovery rate until it reaches
                    max(demand, floor), not ended at the envelope (no step back
                    up, also not when a derating is lifted)
    floor           MSR torque while MSR is honoured; afterwards it falls from the
                    torque in effect at the recovery rate until it reaches the
                    demand (regen comes back smoothly)
    target          clip(min(max(demand, floor), ceiling), -brake, drive)
                    = max(min(demand, ceiling), min(floor, ceiling)): the MSR floor
                    acts below a recovering ASR ceiling and never lifts it, so the
                    command rises at most at the recovery rate after an ASR cut,
                    whatever MSR asks meanwhile
    command         target, unless a fault ramp or a slew is in force:
      to zero       the command moves toward 0 by at most the zero-ramp rate x dt
                    (a target nearer to 0 is taken at once);
      slew          after a fault ramp, at start and when a source comes back (VCU):
                    command in [min(prev, 0) - r dt, max(prev, 0) + r dt] with r the
                    recovery rate, until the target lies in that band.

Moving toward 0 Nm is never held back (an ASR cut, an MSR release of regen, a
shrinking envelope act in the same cycle); moving away from 0 Nm after anything the
gateway itself withheld comes back as a ramp, never a step, for drive torque and
for regeneration alike.

The slow path starts, when ASR begins, at the torque then in effect (not below 0: an
ASR target is never a braking request), like an engine's air path. When ASR ends the
lag state is kept for one slow-path time constant: an intervention that restarts within
it continues from that state (or from the torque in effect, if lower), so toggling the
request on and off, as a replay of captured frames would, cannot keep the slow path
from settling. The lag uses the
actual ``dt`` of each step, so the filter is exact for any call pattern.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

from gateway.config import GatewayConfig

INF: float = math.inf
NAN: float = math.nan


class AdaptationParams(NamedTuple):
    """Constants of the step, from the configuration."""

    mimic: bool
    slow_tau_s: float
    recovery_rate_nm_per_s: float
    zero_ramp_rate_nm_per_s: float

    @classmethod
    def from_config(cls, cfg: GatewayConfig) -> AdaptationParams:
        """Take mode, slow-path time constant and ramp rates from ``cfg``."""
        a = cfg.adaptation
        return cls(a.mode == "mimic", a.slow_path_time_constant_s, a.recovery_rate_nm_per_s,
                   cfg.supervision.vcu_loss_ramp_nm_per_s)


class AdaptationInputs(NamedTuple):
    """One step's inputs (oriented Nm, s)."""

    asr_active: bool  # the ASR request is honoured this step
    fast_nm: float
    slow_nm: float
    msr_active: bool  # the MSR request is honoured this step
    msr_nm: float  # MSR torque, already capped at msr_max_positive_torque_nm
    demand_nm: float  # driver demand in effect (VCU, or its ramp to 0)
    drive_max_nm: float  # envelope, >= 0
    brake_max_nm: float  # envelope, >= 0
    to_zero: bool  # a fault reaction brings the command to 0
    restart: bool  # a source came back: rise from the previous command, no step
    dt_s: float


class AdaptationState(NamedTuple):
    """What the step remembers and returns (oriented Nm): the command and the limits in force."""

    command_nm: float
    slow_lag_nm: float  # NaN while ASR is not honoured and its hold has run out
    ceiling_nm: float  # +inf when no ASR limit or recovery ramp is in force
    floor_nm: float  # -inf when no MSR floor or its ramp-down is in force
    slewing: bool  # the command may move by at most the recovery rate per step
    # After ASR ends the slow-path state is kept this long (s): an intervention that
    # restarts within it continues the lag instead of starting again from the torque in
    # effect (a request toggled on and off each frame would otherwise never settle).
    lag_hold_s: float = 0.0


# At start the command is 0 and any torque comes as a ramp from there.
INITIAL_STATE = AdaptationState(0.0, NAN, INF, -INF, slewing=True)


AdaptationStep = Callable[[AdaptationParams, AdaptationInputs, AdaptationState],
                          AdaptationState]


def adapt(p: AdaptationParams, x: AdaptationInputs, s: AdaptationState) -> AdaptationState:
    """One adaptation step (pure): the next state, whose ``command_nm`` is the command.

    The state also carries the ASR ceiling and the MSR floor in force; see the module
    docstring for the equations.
    """
    rise = p.recovery_rate_nm_per_s * x.dt_s
    demand = x.demand_nm
    if x.asr_active:
        lag, ceiling = _asr_limit(p, x, s)
        # An MSR floor that an ASR request replaces: its drive part ends at once (a
        # reduction request never gets more than the demand), but the regeneration MSR
        # held back fades in as a ramp, not as a step of drag torque on the wheels MSR
        # was keeping from locking.
        floor = _fading_floor(s.floor_nm if s.floor_nm < 0.0 else 0.0, s.command_nm, rise,
                              demand)
        hold = p.slow_tau_s
    else:
        hold = s.lag_hold_s - x.dt_s
        lag = s.slow_lag_nm if hold > 0.0 else NAN
        # A fading floor is not ended at the envelope, as the ceiling is not: at standstill
        # the regen envelope is 0, and the regeneration a moment later would be a step.
        floor = (x.msr_nm if x.msr_active
                 else _fading_floor(s.floor_nm, s.command_nm, rise, demand))
        # The ceiling keeps recovering whatever MSR asks, until it reaches what the driver
        # and MSR ask for: an MSR floor that replaced it (or one above the demand it
        # reached) would step the torque up in one cycle, and the wheel spins again. Not
        # ended at the envelope either: a derating lifted a moment later would be a step.
        ceiling = _recovering_ceiling(s.ceiling_nm, s.command_nm, rise,
                                      demand if demand > floor else floor)
    # Conditional expressions instead of min()/max(): this runs every cycle and the
    # builtins cost ten times as much.
    target = x.demand_nm if x.demand_nm > floor else floor
    target = target if target < ceiling else ceiling
    target = target if target < x.drive_max_nm else x.drive_max_nm
    target = target if target > -x.brake_max_nm else -x.brake_max_nm
    command, slewing = _fault_ramp(p, x, s, rise, target)
    return AdaptationState(command, lag, ceiling, floor, slewing,
                           hold if hold > 0.0 else 0.0)


def _asr_limit(p: AdaptationParams, x: AdaptationInputs,
               s: AdaptationState) -> tuple[float, float]:
    """(slow-path lag state, ASR limit) while ASR is honoured."""
    if not p.mimic:
        return NAN, (x.fast_nm if x.fast_nm < x.slow_nm else x.slow_nm)
    lag = s.slow_lag_nm
    # ASR starts now: the air path starts at the torque in effect. A restart within the
    # hold (the last step was not ASR: its hold has begun to run down) continues from
    # the kept state, but never above the torque in effect.
    if math.isnan(lag) or (s.lag_hold_s < p.slow_tau_s and lag > s.command_nm):
        lag = s.command_nm if s.command_nm > 0.0 else 0.0
    lag += (x.slow_nm - lag) * (1.0 - math.exp(-x.dt_s / p.slow_tau_s))
    return lag, (x.fast_nm if x.fast_nm < lag else lag)


def _recovering_ceiling(ceiling: float, previous: float, rise: float,
                        reachable: float) -> float:
    """After ASR: rise by ``rise`` from the torque in effect until the driver's demand is met.

    Starting from the lower of the held limit and the previous command means the command
    itself never rises faster than the recovery rate, whatever the driver does meanwhile.
    """
    if ceiling < INF:
        start = previous if previous > 0.0 else 0.0
        ceiling = (ceiling if ceiling < start else start) + rise
        if ceiling >= reachable:
            return INF
    return ceiling


def _fading_floor(floor: float, previous: float, fall: float, reachable: float) -> float:
    """After MSR: fall by ``fall`` from the torque in effect until the demand is met."""
    if floor > -INF:
        start = previous if previous < 0.0 else 0.0
        floor = (floor if floor > start else start) - fall
        if floor <= reachable:
            return -INF
    return floor


def _fault_ramp(p: AdaptationParams, x: AdaptationInputs, s: AdaptationState, rise: float,
                target: float) -> tuple[float, bool]:
    """(command, slewing): the ramp to zero of a fault reaction and the slew after it."""
    prev = s.command_nm
    if x.to_zero:
        fall = p.zero_ramp_rate_nm_per_s * x.dt_s
        hi = prev - fall if prev > fall else 0.0
        lo = prev + fall if prev < -fall else 0.0
    elif s.slewing or x.restart:  # toward 0 at once, away from 0 at the recovery rate
        hi = (prev if prev > 0.0 else 0.0) + rise
        lo = (prev if prev < 0.0 else 0.0) - rise
        if lo <= target <= hi:
            return target, False  # caught up: the slew ends
    else:
        return target, False
    if target > hi:
        return hi, True
    return (target if target > lo else lo), True


def reorient(s: AdaptationState) -> AdaptationState:
    """State after the driver changed the drive direction: same physical torque, no limits.

    The command keeps its physical sign (its oriented sign flips) and any torque after
    the change comes back as a ramp from it.
    """
    return AdaptationState(-s.command_nm, NAN, INF, -INF, slewing=True)


def ramp_toward_zero(value_nm: float, rate_nm_per_s: float, dt_s: float) -> float:
    """Move ``value_nm`` toward 0 by at most ``rate * dt`` (Nm), never past it."""
    step = rate_nm_per_s * dt_s
    if value_nm > step:
        return value_nm - step
    if value_nm < -step:
        return value_nm + step
    return 0.0
