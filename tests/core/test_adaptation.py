"""The adaptation step: limits, slow-path lag, recovery ramps, MSR, fault ramps; properties."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.core.adaptation import (
    INF,
    INITIAL_STATE,
    AdaptationInputs,
    AdaptationParams,
    AdaptationState,
    adapt,
    ramp_toward_zero,
    reorient,
)

TAU_S = 0.3
RATE = 400.0
ZERO_RATE = 300.0
MIMIC = AdaptationParams(mimic=True, slow_tau_s=TAU_S, recovery_rate_nm_per_s=RATE,
                         zero_ramp_rate_nm_per_s=ZERO_RATE)
DIRECT = MIMIC._replace(mimic=False)
DT = 0.01
# Steady driving at 200 Nm, no limit in force.
DRIVING = AdaptationState(200.0, math.nan, INF, -INF, slewing=False)


def inputs(*, asr: bool = False, fast: float = 1e9, slow: float = 1e9, msr: bool = False,
           msr_nm: float = 0.0, demand: float = 200.0, drive: float = 260.0,
           brake: float = 200.0, to_zero: bool = False, restart: bool = False,
           dt: float = DT) -> AdaptationInputs:
    """One step's inputs with defaults for steady driving."""
    return AdaptationInputs(asr, fast, slow, msr, msr_nm, demand, drive, brake, to_zero,
                            restart, dt)


def run(p: AdaptationParams, state: AdaptationState,
        steps: list[AdaptationInputs]) -> AdaptationState:
    """Apply several steps."""
    for x in steps:
        state = adapt(p, x, state)
    return state


def test_direct_mode_applies_both_targets_in_the_same_cycle() -> None:
    """direct: limit = min(fast, slow) at once."""
    s = adapt(DIRECT, inputs(asr=True, fast=120.0, slow=80.0), DRIVING)
    assert s.command_nm == 80.0
    assert s.ceiling_nm == 80.0


def test_mimic_applies_fast_target_in_the_same_cycle() -> None:
    """mimic: a fast target below the torque acts in the first cycle."""
    s = adapt(MIMIC, inputs(asr=True, fast=50.0, slow=200.0), DRIVING)
    assert s.command_nm == 50.0


def test_mimic_slow_target_follows_exact_first_order_lag() -> None:
    """mimic: after one step the slow limit is 200 + (80 - 200)(1 - exp(-dt / tau))."""
    s = adapt(MIMIC, inputs(asr=True, fast=1e9, slow=80.0), DRIVING)
    assert s.command_nm == pytest.approx(200.0 - 120.0 * (1.0 - math.exp(-DT / TAU_S)))


def test_mimic_lag_is_exact_for_any_step_pattern() -> None:
    """The lag uses the actual dt: 30 x 10 ms and 20 ms + 7 x 40 ms give the same value at 0.3 s."""
    even = run(MIMIC, DRIVING, [inputs(asr=True, slow=80.0)] * 30)
    uneven = run(MIMIC, DRIVING, [inputs(asr=True, slow=80.0, dt=0.02)]
                 + [inputs(asr=True, slow=80.0, dt=0.04)] * 7)
    expected = 80.0 + 120.0 * math.exp(-0.3 / TAU_S)
    assert even.command_nm == pytest.approx(expected)
    assert uneven.command_nm == pytest.approx(expected)


def test_slow_path_starts_at_torque_in_effect_not_below_zero() -> None:
    """ASR starting while regenerating starts the air-path lag at 0 Nm, not at the regen torque."""
    regen = AdaptationState(-50.0, math.nan, INF, -INF, slewing=False)
    s = adapt(MIMIC, inputs(asr=True, slow=100.0, demand=200.0), regen)
    assert s.slow_lag_nm == pytest.approx(100.0 * (1.0 - math.exp(-DT / TAU_S)))


def test_demand_below_limit_is_followed() -> None:
    """command = min(driver demand, limit): a demand under the limit passes unchanged."""
    s = adapt(DIRECT, inputs(asr=True, fast=150.0, slow=150.0, demand=90.0), DRIVING)
    assert s.command_nm == 90.0


def test_command_is_clipped_to_drive_envelope() -> None:
    """A demand above the motoring envelope is clipped to it."""
    s = adapt(DIRECT, inputs(demand=300.0, drive=159.0), DRIVING)
    assert s.command_nm == 159.0


def test_command_is_clipped_to_brake_envelope() -> None:
    """A regen demand beyond the (faded, battery-limited) regen envelope is clipped to it."""
    s = adapt(DIRECT, inputs(demand=-150.0, brake=40.0), DRIVING)
    assert s.command_nm == -40.0


def test_recovery_ramps_at_the_recovery_rate() -> None:
    """After ASR ends the command rises by rate * dt per cycle, not in one step."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=50.0, slow=50.0)])
    s = adapt(DIRECT, inputs(), s)
    assert s.command_nm == pytest.approx(50.0 + RATE * DT)
    s = adapt(DIRECT, inputs(), s)
    assert s.command_nm == pytest.approx(50.0 + 2 * RATE * DT)


def test_recovery_ends_at_the_demand() -> None:
    """Once the ramp reaches the demand the ceiling is lifted and the demand is followed."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=190.0, slow=190.0)] + [inputs()] * 5)
    assert s.command_nm == 200.0
    assert s.ceiling_nm == INF


def test_recovery_never_steps_up_when_the_driver_pushes() -> None:
    """A demand below the old limit that jumps up during recovery still gets only a ramp."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=100.0, slow=100.0, demand=50.0)])
    s = adapt(DIRECT, inputs(demand=250.0), s)
    assert s.command_nm == pytest.approx(50.0 + RATE * DT)


def test_reduction_acts_immediately_during_recovery() -> None:
    """A new ASR request during the ramp cuts the torque in the same cycle."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=100.0, slow=100.0)] + [inputs()] * 3)
    s = adapt(DIRECT, inputs(asr=True, fast=20.0, slow=20.0), s)
    assert s.command_nm == 20.0


def test_msr_raises_regen_to_the_msr_torque() -> None:
    """MSR with 10 Nm while the driver asks for -80 Nm regen: the command is +10 Nm."""
    s = adapt(DIRECT, inputs(msr=True, msr_nm=10.0, demand=-80.0), DRIVING)
    assert s.command_nm == 10.0


def test_msr_does_not_lower_a_higher_demand() -> None:
    """MSR is a floor: a driver demand above it passes."""
    s = adapt(DIRECT, inputs(msr=True, msr_nm=10.0, demand=120.0), DRIVING)
    assert s.command_nm == 120.0


def test_msr_floor_fades_at_the_recovery_rate() -> None:
    """After MSR ends, regen returns at rate * dt per cycle."""
    s = run(DIRECT, DRIVING, [inputs(msr=True, msr_nm=0.0, demand=-80.0)])
    s = adapt(DIRECT, inputs(demand=-80.0), s)
    assert s.command_nm == pytest.approx(-RATE * DT)


def test_msr_does_not_cancel_the_asr_recovery_ramp() -> None:
    """ASR ends and MSR 0 Nm starts in the same frame: the torque still ramps, no step."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=78.0, slow=78.0)] * 3)
    assert s.command_nm == 78.0
    commands = []
    for _ in range(3):
        s = adapt(DIRECT, inputs(msr=True, msr_nm=0.0), s)
        commands.append(s.command_nm)
    assert commands == pytest.approx([82.0, 86.0, 90.0])
    assert s.ceiling_nm < INF
    assert s.floor_nm == 0.0


def test_msr_floor_below_a_recovering_ceiling_limits_regen() -> None:
    """During the ramp the MSR floor still bounds regeneration from below."""
    s = run(DIRECT, DRIVING, [inputs(asr=True, fast=20.0, slow=20.0)])
    s = adapt(DIRECT, inputs(msr=True, msr_nm=-30.0, demand=-80.0), s)
    assert s.command_nm == -30.0


def test_asr_overrides_a_fading_msr_floor() -> None:
    """A reduction request right after MSR is not held up by the MSR floor.

    The drive torque MSR asked for ends at once; the regeneration MSR held back comes
    back at the recovery rate (a step of drag torque is what MSR was preventing).
    """
    s = run(DIRECT, DRIVING, [inputs(msr=True, msr_nm=30.0, demand=-80.0)])
    s = adapt(DIRECT, inputs(asr=True, fast=0.0, slow=0.0, demand=-80.0), s)
    assert s.command_nm == pytest.approx(-RATE * DT)
    s = run(DIRECT, s, [inputs(asr=True, fast=0.0, slow=0.0, demand=-80.0)] * 30)
    assert s.command_nm == -80.0
    assert s.floor_nm == -INF


def test_msr_floor_fades_past_a_zero_regen_envelope_at_standstill() -> None:
    """MSR ends at standstill, where no regeneration is available; the car then rolls.

    The floor is not ended at the envelope (as the ASR ceiling is not): when the regen
    envelope opens a moment later, the regeneration MSR held back comes as a ramp.
    """
    s = run(DIRECT, DRIVING, [inputs(msr=True, msr_nm=0.0, demand=-23.0, brake=0.0)] * 5)
    s = run(DIRECT, s, [inputs(demand=-23.0, brake=0.0)] * 2)
    assert s.command_nm == 0.0
    assert s.floor_nm > -INF  # still fading
    before = s.command_nm
    s = adapt(DIRECT, inputs(demand=-23.0, brake=22.0), s)
    assert before - s.command_nm <= RATE * DT + 1e-9
    s = run(DIRECT, s, [inputs(demand=-23.0, brake=22.0)] * 10)
    assert s.command_nm == -22.0


def test_to_zero_ramps_the_command_down_at_the_zero_rate() -> None:
    """A fault reaction brings 200 Nm down by 3 Nm per 10 ms and ends at exactly 0."""
    s = adapt(DIRECT, inputs(to_zero=True), DRIVING)
    assert s.command_nm == pytest.approx(200.0 - ZERO_RATE * DT)
    s = run(DIRECT, s, [inputs(to_zero=True)] * 100)
    assert s.command_nm == 0.0


def test_to_zero_also_ramps_regen_to_zero() -> None:
    """The fault ramp brings regen to 0 too, without a step."""
    regen = AdaptationState(-100.0, math.nan, INF, -INF, slewing=False)
    s = adapt(DIRECT, inputs(to_zero=True, demand=-100.0), regen)
    assert s.command_nm == pytest.approx(-100.0 + ZERO_RATE * DT)


def test_torque_comes_back_as_a_ramp_after_to_zero() -> None:
    """When the fault reaction ends, the command rises from 0 at the recovery rate."""
    s = run(DIRECT, DRIVING, [inputs(to_zero=True)] * 80)
    s = adapt(DIRECT, inputs(), s)
    assert s.command_nm == pytest.approx(RATE * DT)


def test_restart_rises_from_the_previous_command() -> None:
    """A source coming back (VCU) makes the command rise from where it was."""
    low = AdaptationState(20.0, math.nan, INF, -INF, slewing=False)
    s = adapt(DIRECT, inputs(restart=True, demand=200.0), low)
    assert s.command_nm == pytest.approx(20.0 + RATE * DT)


def test_initial_state_starts_from_zero() -> None:
    """The first command after start is a ramp from 0, not the driver's demand."""
    s = adapt(DIRECT, inputs(demand=200.0), INITIAL_STATE)
    assert s.command_nm == pytest.approx(RATE * DT)


def test_regen_builds_up_at_the_recovery_rate_after_a_fault_ramp() -> None:
    """After a ramp to zero, a regen demand comes back as a ramp, not a step."""
    s = run(DIRECT, DRIVING, [inputs(to_zero=True)] * 80)
    s = adapt(DIRECT, inputs(demand=-100.0), s)
    assert s.command_nm == pytest.approx(-RATE * DT)


def test_reduction_acts_immediately_during_a_slew() -> None:
    """While the torque ramps back after a fault, an ASR cut still acts in the same cycle."""
    s = run(DIRECT, DRIVING, [inputs(to_zero=True)] * 80 + [inputs()] * 10)
    assert s.slewing
    s = adapt(DIRECT, inputs(asr=True, fast=5.0, slow=5.0), s)
    assert s.command_nm == 5.0


def test_zero_dt_changes_nothing() -> None:
    """A step with dt = 0 (two calls at the same time) does not move ramps or the lag."""
    s = run(MIMIC, DRIVING, [inputs(asr=True, fast=1e9, slow=80.0)] * 3)
    again = adapt(MIMIC, inputs(asr=True, fast=1e9, slow=80.0, dt=0.0), s)
    assert again.command_nm == s.command_nm


def test_reorient_keeps_the_physical_torque() -> None:
    """Changing the drive direction flips the oriented sign and ramps from there."""
    s = reorient(AdaptationState(30.0, 5.0, 40.0, -INF, slewing=False))
    assert s.command_nm == -30.0
    assert s.slewing
    assert s.ceiling_nm == INF


def test_ramp_toward_zero() -> None:
    """The demand ramp moves toward 0 by rate * dt and never past it."""
    assert ramp_toward_zero(10.0, 300.0, 0.01) == pytest.approx(7.0)
    assert ramp_toward_zero(-10.0, 300.0, 0.01) == pytest.approx(-7.0)
    assert ramp_toward_zero(2.0, 300.0, 0.01) == 0.0


# ---------------------------------------------------------------- properties

torques = st.floats(min_value=-400.0, max_value=400.0)
targets = st.floats(min_value=0.0, max_value=300.0)  # ASR percentages are >= 0
step_inputs = st.builds(
    AdaptationInputs,
    asr_active=st.booleans(), fast_nm=targets, slow_nm=targets, msr_active=st.booleans(),
    msr_nm=st.floats(min_value=-200.0, max_value=30.0), demand_nm=torques,
    drive_max_nm=st.floats(min_value=0.0, max_value=273.0),
    brake_max_nm=st.floats(min_value=0.0, max_value=273.0), to_zero=st.booleans(),
    restart=st.booleans(), dt_s=st.floats(min_value=0.0, max_value=0.02))
params = st.sampled_from([MIMIC, DIRECT])


@given(params, st.lists(step_inputs, min_size=1, max_size=40))
def test_property_command_within_envelope(p: AdaptationParams,
                                          steps: list[AdaptationInputs]) -> None:
    """The command always lies within the envelope given for that step."""
    s = INITIAL_STATE
    for x in steps:
        s = adapt(p, x, s)
        assert -x.brake_max_nm <= s.command_nm <= x.drive_max_nm


@given(params, st.lists(step_inputs, min_size=1, max_size=40))
def test_property_never_above_demand_while_reduction_active(
        p: AdaptationParams, steps: list[AdaptationInputs]) -> None:
    """While ASR is honoured the command is at most the driver demand (or 0 when regenerating)."""
    s = INITIAL_STATE
    for x in steps:
        s = adapt(p, x, s)
        if x.asr_active:
            assert s.command_nm <= max(x.demand_nm, 0.0)
            assert s.command_nm <= max(s.ceiling_nm, 0.0)


@given(params, st.lists(step_inputs, min_size=2, max_size=40))
def test_property_recovery_step_bounded_by_rate(p: AdaptationParams,
                                                steps: list[AdaptationInputs]) -> None:
    """While a recovery ramp is in force, torque rises at most rate * dt per step above 0."""
    s = INITIAL_STATE
    for x in steps:
        before = s
        s = adapt(p, x, s)
        recovering = before.ceiling_nm < INF or before.slewing
        if recovering and not (x.asr_active or x.msr_active or x.to_zero):
            # Moving toward 0 Nm (less regeneration) is a reduction and never held back.
            assert s.command_nm - max(before.command_nm, 0.0) <= RATE * x.dt_s + 1e-9


@given(params, st.lists(step_inputs, min_size=2, max_size=60))
def test_property_recovering_ceiling_bounds_the_rise_whatever_msr_does(
        p: AdaptationParams, steps: list[AdaptationInputs]) -> None:
    """While an ASR ceiling recovers, the command rises at most rate * dt, MSR or not."""
    s = INITIAL_STATE
    for x in steps:
        before = s
        s = adapt(p, x, s)
        if before.ceiling_nm < INF and not x.asr_active:
            assert s.command_nm - max(before.command_nm, 0.0) <= RATE * x.dt_s + 1e-9


@given(params, step_inputs, step_inputs, targets, targets, targets, targets)
def test_property_monotonic_in_targets(p: AdaptationParams, history: AdaptationInputs,
                                       x: AdaptationInputs, fast_a: float, fast_b: float,
                                       slow_a: float, slow_b: float) -> None:
    """With the same history, higher fast and slow targets never give a lower command."""
    s = adapt(p, history, INITIAL_STATE)
    lo_fast, hi_fast = sorted((fast_a, fast_b))
    lo_slow, hi_slow = sorted((slow_a, slow_b))
    lo = adapt(p, x._replace(asr_active=True, fast_nm=lo_fast, slow_nm=lo_slow), s)
    hi = adapt(p, x._replace(asr_active=True, fast_nm=hi_fast, slow_nm=hi_slow), s)
    mid = adapt(p, x._replace(asr_active=True, fast_nm=hi_fast, slow_nm=lo_slow), s)
    assert lo.command_nm <= mid.command_nm <= hi.command_nm


def test_asr_toggled_every_frame_still_settles_on_the_slow_target() -> None:
    """A replay that alternates ASR on/off each frame cannot keep the slow path open.

    Slow-path only request (fast 100 %): the torque reaches the slow target as the lag
    dictates, instead of restarting from the recovered torque at every new episode.
    """
    s = DRIVING._replace(command_nm=150.0)
    on = inputs(asr=True, fast=1e9, slow=78.0, demand=150.0)
    off = inputs(demand=150.0)
    for _ in range(150):  # 3 s
        s = adapt(MIMIC, on, s)
        s = adapt(MIMIC, off, s)
    s = adapt(MIMIC, on, s)
    assert s.command_nm < 80.0


def test_lag_state_is_kept_for_one_time_constant_after_asr() -> None:
    """Within tau after ASR ends the lag is kept; after it the next ASR starts afresh."""
    s = run(MIMIC, DRIVING, [inputs(asr=True, fast=1e9, slow=50.0)] * 30)
    kept = s.slow_lag_nm
    s = run(MIMIC, s, [inputs()] * 5)
    assert s.slow_lag_nm == kept
    s = run(MIMIC, s, [inputs()] * round(TAU_S / DT))
    assert math.isnan(s.slow_lag_nm)


def test_restart_within_the_hold_never_starts_above_the_torque_in_effect() -> None:
    """The driver lifted meanwhile: the kept lag is cut down to the torque in effect."""
    s = run(MIMIC, DRIVING, [inputs(asr=True, fast=1e9, slow=150.0)] * 3)
    s = run(MIMIC, s, [inputs(demand=40.0)] * 3)
    assert s.command_nm == 40.0
    s = adapt(MIMIC, inputs(asr=True, fast=1e9, slow=150.0, demand=200.0), s)
    # From 40 Nm (not from the kept ~150 Nm) one lag step toward the 150 Nm target.
    assert s.command_nm == pytest.approx(40.0 + 110.0 * (1.0 - math.exp(-DT / TAU_S)))
