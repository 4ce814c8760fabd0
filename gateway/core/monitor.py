"""Independent torque monitor (E-Gas "level 2"): a second, simpler path to the same answer.

It shares no functions with the adaptation path (:mod:`gateway.core.adaptation`,
:mod:`gateway.wire.percent`, :mod:`gateway.core.speed_torque_map`): it has its own
interpolation of the motoring curve (for the ``available`` reference), its own
percent conversion and its own ramps, so one mistake cannot be in both. It watches
for unintended *propulsion*, the hazard E-Gas level 2 is about. In oriented Nm
(positive = selected drive direction)::

    permissible = max(0, min(driver demand, ASR ceiling), MSR floor)
    lowest      = min(0, max(driver demand, MSR floor))
    violation   = command > permissible + tolerance
                  or actual > held permissible + tolerance
                  or command < lowest - tolerance
                  or actual < held lowest - tolerance

- ASR limit: in ``direct`` mode min(fast, slow); in ``mimic`` mode the fast target
  only, since the adaptation may lag the slow target (an engine's air path), and the
  monitor does not model that lag. After ASR (request ended or no longer honoured)
  the ceiling rises from the last limit at the recovery rate until it reaches the
  demand: the monitor's own copy of the recovery ramp, so an MSR request or anything
  else that lifted the command in a step would be caught.
- MSR floor: the MSR torque while MSR is honoured (negative: a regeneration limit),
  then falling at the recovery rate (the adaptation lets regen come back at that
  rate) until it is below the demand.
- 0: regen that is less than the driver asked for (low-speed fade, battery limit,
  MSR, ramps toward zero) is not propulsion and must not trip the monitor, and drive
  torque below the demand is no excess regeneration.
- lowest: the most negative torque permitted. The adaptation never regenerates more
  than the driver asks for (or the MSR floor allows), so regeneration beyond it is a
  fault of the main path or the inverter: on a low-µ road it locks the driven wheels.
- Driver demand: the VCU's value while it is valid, else the last one falling
  toward 0 at the VCU-loss rate.
- The actual torque is compared with the largest permissible torque of the last
  response allowance (one INV_Status cycle from the DBC plus the configured
  ``monitor.inverter_response_time_s``): the inverter needs one frame to get a new
  command, its current loop to settle and one frame to report the result. The
  window is counted back from the time the INV_Status frame was *received*, so a
  frame that waited in a queue is judged against the bounds of its own time. After
  the driver changes the drive direction the actual torque is not judged for that
  long either (what the inverter reports until then belongs to the old direction),
  and the ASR ceiling and MSR floor of the old direction are dropped, as the
  adaptation drops them; the command is judged throughout.
  While INV_Status is not valid its last actual torque is not judged at all.

A violation that lasts longer than ``debounce_s`` trips the monitor. For the
actual torque that means violating INV_Status frames whose receive times span more
than ``debounce_s``: a burst of queued frames proves nothing about duration. From then on
the command is clamped to the permissible torque (without the tolerance, which is a
detection allowance only), and the clamp rises at most at the recovery rate. If the
*actual* torque still exceeds the bound for :data:`POWER_STAGE_OFF_AFTER_S` after the
trip, the inverter is not following its command and the power stage is switched off.

The trip is latched until restart: a violation means the main path or the inverter
has failed in a way the design did not expect, and nothing in this drive cycle
proves it is gone. The clamp still leaves the driver the permissible torque, so the
vehicle remains drivable (limp home) until the next start.
"""

from __future__ import annotations

import math
from collections import deque

from gateway.config import GatewayConfig
from gateway.wire.frames import AsrRequest, DriveDirection, VcuDemand

INF = math.inf
# Before the core passes the DBC's INV_Status cycle time: 10 ms (GenMsgCycleTime).
DEFAULT_STATUS_CYCLE_S: float = 0.01
# An INV_Status frame judged this long after it was received is older than any queue
# the shell lets build up; bounds of older times are forgotten.
MAX_FRAME_AGE_S: float = 0.2
# After a trip, an inverter still above the bound this long ignores its torque command.
POWER_STAGE_OFF_AFTER_S: float = 0.1
_ROUND_TO_HALF_NM: float = 2.0  # the advertised reference torque has 0.5 Nm steps
_REFERENCE_MIN_NM: float = 10.0  # the floor the gateway advertises above top speed
_REFERENCE_MAX_NM: float = 1000.0


def _push(entries: deque[tuple[float, float]], t_s: float, value: float,
          horizon_s: float) -> None:
    """Add ``value`` at ``t_s`` to a sliding-maximum deque, forget entries before ``horizon_s``.

    The deque holds (time, value) with values falling from front to back, so the largest
    value pushed at or after any time within the horizon is the first entry not older
    than it (:func:`_since`). Inline fast path: the same value as the last one (steady
    driving) only moves that entry's time.
    """
    if entries and entries[-1][1] == value:
        entries[-1] = (t_s, value)
    else:
        while entries and entries[-1][1] <= value:
            entries.pop()
        entries.append((t_s, value))
    while entries[0][0] < horizon_s:
        entries.popleft()


def _since(entries: deque[tuple[float, float]], t_s: float) -> float:
    """Largest value pushed at or after ``t_s`` (the newest one if all are older)."""
    first = entries[0]
    if first[0] >= t_s:  # the common case: the whole window is newer
        return first[1]
    for time, value in entries:
        if time >= t_s:
            return value
    return entries[-1][1]


class TorqueMonitor:
    """The monitor's state and step (no I/O, time passed in).

    ``status_cycle_s`` is the INV_Status cycle time (s), normally the DBC's.
    """

    def __init__(self, cfg: GatewayConfig, status_cycle_s: float = DEFAULT_STATUS_CYCLE_S,
                 ) -> None:
        table = cfg.speed_torque_map.points
        self._speeds = tuple(p.speed_rpm for p in table)
        self._torques = tuple(p.motoring_torque_nm for p in table)
        self._fixed_ref = (cfg.adaptation.fixed_reference_torque_nm
                           if cfg.adaptation.reference == "fixed" else None)
        self._direct = cfg.adaptation.mode == "direct"
        self._msr_cap = cfg.adaptation.msr_max_positive_torque_nm
        self._rise = cfg.adaptation.recovery_rate_nm_per_s
        self._vcu_fall = cfg.supervision.vcu_loss_ramp_nm_per_s
        self._tol = cfg.monitor.tolerance_nm
        self._debounce = cfg.monitor.debounce_s
        # One command frame out, the current loop, one status frame back.
        self.response_allowance_s = status_cycle_s + cfg.monitor.inverter_response_time_s
        self._ref_speed = math.nan  # speed (rpm) of the last reference computed (NaN: none)
        self._ref_value = _REFERENCE_MIN_NM
        self._demand = 0.0
        self._sign = 1.0  # drive direction of the last valid VCU frame
        self._actual_blind_until = -math.inf  # after a direction change, see step()
        self._asr_ceiling = INF  # ASR limit, then its recovery ramp; inf: none
        self._msr_floor = -INF  # MSR torque, then its ramp down; -inf: none
        self._held_high: deque[tuple[float, float]] = deque()
        self._held_low: deque[tuple[float, float]] = deque()  # of the negated lowest
        self._cmd_since: float | None = None  # first step of a command violation
        self._actual_since: float | None = None  # receive time of the first bad frame
        self._off_since: float | None = None
        self._clamp = 0.0
        self._clamp_low = 0.0
        self.tripped = False  # latched until restart
        self.power_stage_off = False  # latched until restart
        self.reason = ""  # "command" or "actual", "... regen" for the lower bound
        self.permissible_nm = 0.0  # oriented, of the last step
        self.lowest_nm = 0.0  # oriented, of the last step
        self.newly_tripped = False  # the last step tripped it
        self.newly_off = False  # the last step switched the power stage off

    def reference_nm(self, speed_rpm: float) -> float:
        """Compute the reference torque (Nm) the monitor's own way (own map lookup)."""
        if speed_rpm == self._ref_speed:  # the event path asks again for the same INV_Status
            return self._ref_value
        fixed = self._fixed_ref
        ref = fixed if fixed is not None else self._motoring_at(abs(speed_rpm))
        ref = round(ref * _ROUND_TO_HALF_NM) / _ROUND_TO_HALF_NM
        if not ref >= _REFERENCE_MIN_NM:
            ref = _REFERENCE_MIN_NM
        elif ref > _REFERENCE_MAX_NM:
            ref = _REFERENCE_MAX_NM
        self._ref_speed, self._ref_value = speed_rpm, ref
        return ref

    def _motoring_at(self, n: float) -> float:
        speeds, torques = self._speeds, self._torques
        if not n <= speeds[-1]:  # also NaN
            return 0.0
        for i in range(1, len(speeds)):
            if n <= speeds[i]:
                share = (n - speeds[i - 1]) / (speeds[i] - speeds[i - 1])
                return torques[i - 1] + share * (torques[i] - torques[i - 1])
        return torques[-1]

    def step(self, t_s: float, dt_s: float, *, vcu: VcuDemand | None,
             request: AsrRequest | None, speed_rpm: float, actual_nm: float | None,
             command_nm: float, actual_rx_s: float | None = None) -> float:
        """Check one command against the permissible torque; return the command to send.

        ``t_s``: core time (s); ``dt_s``: ramp time step (s); ``vcu``: the VCU frame in
        force (None while VCU_Demand is not valid: then the last valid direction holds
        and the demand allowance falls toward 0); ``request``: the ESP request being
        applied (None: none); ``speed_rpm``: the motor speed (rpm) the ESP's percentages
        refer to (that of the reference last advertised); the inverter's actual torque
        (Nm; None while INV_Status is not valid: a stale value proves nothing) and the
        core time (s) its frame was received (None: ``t_s``); the adaptation's
        ``command_nm``. Torques are physical (Nm). After the call,
        :attr:`permissible_nm`, :attr:`lowest_nm`, :attr:`newly_tripped` and
        :attr:`newly_off` describe it.
        """
        if vcu is not None:
            sign = -1.0 if vcu.drive_direction == DriveDirection.REVERSE else 1.0
            if sign != self._sign:
                # The torque the inverter reports until it has the new command belongs to
                # the old direction: judge the actual torque again after the allowance.
                self._sign = sign
                self._actual_blind_until = t_s + self.response_allowance_s
                # The limits belong to the old direction; the adaptation drops them too
                # and brings any torque in the new direction back as a ramp.
                self._asr_ceiling, self._msr_floor = INF, -INF
        sign = self._sign
        permissible, lowest = self._bounds(dt_s, sign, vcu, request, speed_rpm)
        self.permissible_nm, self.lowest_nm = permissible, lowest
        allowance = self.response_allowance_s
        horizon = t_s - allowance - MAX_FRAME_AGE_S
        high, low = self._held_high, self._held_low
        _push(high, t_s, permissible, horizon)
        _push(low, t_s, -lowest, horizon)
        cmd = sign * command_nm
        tol = self._tol
        cmd_high = cmd > permissible + tol
        cmd_bad = cmd_high or cmd < lowest - tol
        actual_bad = actual_high = False
        rx = t_s if actual_rx_s is None else actual_rx_s
        if actual_nm is not None and rx >= self._actual_blind_until:
            actual = sign * actual_nm
            since = rx - allowance
            actual_high = actual > _since(high, since) + tol
            actual_bad = actual_high or actual < -_since(low, since) - tol
        newly = False
        if cmd_bad or actual_bad or self._cmd_since is not None or (
                self._actual_since is not None):
            newly = self._judge(t_s, rx, cmd_bad=cmd_bad, actual_bad=actual_bad,
                                high=cmd_high if cmd_bad else actual_high)
            if newly:
                self._clamp, self._clamp_low = permissible, lowest
        self.newly_tripped = newly
        self.newly_off = False
        if self.tripped:  # after a trip only: cost does not matter
            self._clamp = min(permissible, self._clamp + self._rise * dt_s)
            self._clamp_low = max(lowest, self._clamp_low - self._rise * dt_s)
            cmd = max(min(cmd, self._clamp), self._clamp_low)
            self.newly_off = self._escalate(rx, actual_bad and not newly)
        if self.power_stage_off:
            return 0.0
        return sign * cmd

    def _bounds(self, dt_s: float, sign: float, vcu: VcuDemand | None,
                request: AsrRequest | None, speed_rpm: float) -> tuple[float, float]:
        """Oriented (permissible, lowest) torque (Nm), both without the tolerance."""
        if vcu is not None:
            self._demand = sign * vcu.driver_torque_demand_nm
        else:
            fall = self._vcu_fall * dt_s
            d = self._demand
            self._demand = d - fall if d > fall else (d + fall if d < -fall else 0.0)
        demand = self._demand
        asr = msr = False
        if request is not None:
            ref = self.reference_nm(speed_rpm)
            # Conditional expressions rather than min()/max(): ten times cheaper.
            if request.asr_request:
                asr = True
                asr_pct = request.torque_reduction_fast_pct
                slow = request.torque_reduct_slow_pct
                if self._direct and slow < asr_pct:
                    asr_pct = slow
                self._asr_ceiling = asr_pct / 100.0 * ref
            if request.msr_request:
                msr = True
                msr_nm = request.msr_torque_pct / 100.0 * ref
                self._msr_floor = msr_nm if msr_nm < self._msr_cap else self._msr_cap
        step = self._rise * dt_s
        if not asr and self._asr_ceiling < INF:  # the recovery ramp after ASR
            rising = self._asr_ceiling + step
            self._asr_ceiling = rising if rising < demand else INF
        if not msr and self._msr_floor > -INF:  # regen comes back at the same rate
            falling = self._msr_floor - step
            self._msr_floor = falling if falling > demand else -INF
        ceiling, floor = self._asr_ceiling, self._msr_floor
        allowed = demand if demand < ceiling else ceiling
        allowed = allowed if allowed > floor else floor
        lowest = demand if demand > floor else floor
        return (allowed if allowed > 0.0 else 0.0), (lowest if lowest < 0.0 else 0.0)

    def _judge(self, t_s: float, rx_s: float, *, cmd_bad: bool, actual_bad: bool,
               high: bool) -> bool:
        """Debounce the violations; True in the step the monitor trips.

        A command violation is timed in core time, an actual-torque one by the receive
        times of the violating INV_Status frames.
        """
        if not cmd_bad:
            self._cmd_since = None
        elif self._cmd_since is None:
            self._cmd_since = t_s
        if not actual_bad:
            self._actual_since = None
        elif self._actual_since is None:
            self._actual_since = rx_s
        if self.tripped:
            return False
        debounce = self._debounce
        cmd_long = self._cmd_since is not None and t_s - self._cmd_since > debounce
        actual_long = self._actual_since is not None and rx_s - self._actual_since > debounce
        if not (cmd_long or actual_long):
            return False
        self.tripped = True
        self.reason = ("command" if cmd_long else "actual") + ("" if high else " regen")
        return True

    def _escalate(self, rx_s: float, actual_bad: bool) -> bool:
        """After a trip: power stage off once the actual torque stays too high; True then."""
        if not actual_bad:
            self._off_since = None
            return False
        if self._off_since is None:
            self._off_since = rx_s
            return False
        if self.power_stage_off or rx_s - self._off_since < POWER_STAGE_OFF_AFTER_S:
            return False
        self.power_stage_off = True
        return True
