"""GatewayCore facade: event path, determinism, time handling, shutdown, feedback, properties."""

from __future__ import annotations

import dataclasses
import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import AdaptationConfig, GatewayConfig
from gateway.core import CoreOutput, EventKind, GatewayCore, gateway_core
from gateway.core.clock import MAX_CONTROL_STEP_S
from gateway.core.gateway_core import _clip
from gateway.core.map_arrays import envelope_arrays
from gateway.wire.codec import Codec
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded, DecodeErrorKind
from gateway.wire.frames import (
    DriveDirection,
    GatewayState,
    InterventionState,
    InverterElectrical,
    InverterMode,
    TorqueFeedback,
    TorqueLimits,
)
from gateway.wire.percent import PCT_BIT, nm_to_report_pct
from tests.core.rig import CYCLE_S, NO_REQUEST, Rig, asr, decoded, msr, rejected

CFG = GatewayConfig()
RISE_NM = CFG.adaptation.recovery_rate_nm_per_s * CYCLE_S
CODEC = Codec()


def test_starts_in_init_with_the_drive_off() -> None:
    """Before VCU and inverter are valid: INIT, standby, no torque, intervention FAULT."""
    core = GatewayCore(CFG)
    out = core.tick(0.0)
    assert out.gateway_state is GatewayState.INIT
    assert out.inverter_command.mode is InverterMode.STANDBY
    assert not out.inverter_command.enable
    assert out.inverter_command.torque_command_nm == 0.0
    assert out.torque_feedback.intervention_state is InterventionState.FAULT
    assert {e.name for e in out.events} == {"esp_request_lost", "vcu_lost", "inverter_lost",
                                            "inverter_electrical_lost"}


def test_start_up_ramps_to_the_demand() -> None:
    """Once everything is valid the torque rises from 0 at the recovery rate, then NORMAL."""
    rig = Rig()
    out = rig.run(1.0)
    assert out.gateway_state is GatewayState.NORMAL
    assert out.torque_feedback.intervention_state is InterventionState.NONE
    cmds = rig.commands()
    assert all(b - a <= RISE_NM + 1e-9 for a, b in itertools.pairwise(cmds))
    assert cmds[-1] == 150.0


def test_on_frame_returns_output_for_the_event_path_frames_only() -> None:
    """ASR, VCU_Demand and INV_Status frames give an output at once; others and errors None."""
    rig = Rig()
    rig.start()
    frames = rig.frames()
    outs = [rig.core.on_frame(f, rig.t) for f in frames]
    assert [o is not None for o in outs] == [True, True, True, False]
    assert rig.core.on_frame(rejected("ASR", DecodeErrorKind.CRC), rig.t) is None
    steering = Decoded("ESP_Steering", 0xB2, frames[0].frame, 0, 0.0)  # type: ignore[union-attr]
    assert rig.core.on_frame(steering, rig.t) is None


def test_asr_request_acts_on_the_event_path_in_the_same_call() -> None:
    """The output returned for an ASR frame already carries the reduced torque and the ack."""
    rig = Rig()
    rig.start()
    out = rig.core.on_frame(decoded("ASR", asr(20.0, 20.0)), rig.t + 0.003)
    assert out is not None
    assert out.inverter_command.torque_command_nm == pytest.approx(52.0)
    assert out.torque_feedback.asr_ack
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION


def test_q_current_command_is_torque_over_kt() -> None:
    """IqCommand = TorqueCommand / K_t (13)."""
    rig = Rig()
    out = rig.start()
    cmd = out.inverter_command
    assert cmd.iq_command_a == pytest.approx(cmd.torque_command_nm / 0.65)


def test_inverter_limits_are_the_envelope() -> None:
    """The motoring and regen limits sent to the inverter are the envelope at this speed."""
    rig = Rig(speed_rpm=6000.0)
    out = rig.start()
    env = envelope_arrays(CFG.speed_torque_map, [6000.0])
    assert out.inverter_command.motoring_torque_limit_nm == pytest.approx(
        float(env.motoring_nm[0]))
    assert out.inverter_command.regen_torque_limit_nm == pytest.approx(
        -float(env.regen_nm[0]))


def test_feedback_uses_the_available_reference() -> None:
    """reference = available: ReferenceTorque is the map torque at this speed; max 100 %."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(reference="available")})
    rig = Rig(cfg=cfg, speed_rpm=6000.0)
    out = rig.start()
    assert out.torque_limits.reference_torque_nm == 159.0
    assert out.torque_limits.max_torque_avail_pct == 100.0
    assert out.torque_feedback.actual_torque_pct == pytest.approx(150.0 / 159.0 * 100,
                                                                  abs=PCT_BIT)


def test_feedback_uses_the_fixed_reference() -> None:
    """reference = fixed: 260 Nm advertised; at 6000 rpm only 159/260 = 61 % is available."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(reference="fixed")})
    rig = Rig(cfg=cfg, speed_rpm=6000.0)
    out = rig.start()
    assert out.torque_limits.reference_torque_nm == 260.0
    assert out.torque_limits.max_torque_avail_pct == pytest.approx(159.0 / 260 * 100,
                                                                   abs=PCT_BIT)
    rig.request = asr(50.0, 50.0)
    out = rig.run(0.05)
    assert out.inverter_command.torque_command_nm == pytest.approx(130.0)


def test_min_available_reports_the_regen_envelope() -> None:
    """MinTorqueAvailPct is the (negative) regen envelope in percent of the reference."""
    rig = Rig(speed_rpm=2000.0)
    out = rig.start()
    assert out.torque_limits.min_torque_avail_pct == pytest.approx(-200.0 / 260.0 * 100,
                                                                   abs=PCT_BIT)


def test_derating_is_advertised_and_applied() -> None:
    """A 50 % derating halves the available torque and limits the command."""
    rig = Rig(derate_pct=50.0)
    out = rig.start()
    assert out.torque_limits.max_torque_avail_pct == 50.0
    assert out.inverter_command.torque_command_nm == 130.0


def test_msr_acknowledged_and_raises_regen() -> None:
    """MSR during regen: the command rises to the MSR torque, MSR_Ack set, state INCREASE."""
    rig = Rig(demand_nm=-80.0)
    rig.start()
    rig.request = msr(5.0)  # 13 Nm of 260
    out = rig.run(0.05)
    assert out.inverter_command.torque_command_nm == pytest.approx(13.0)
    assert out.torque_feedback.msr_ack
    assert out.torque_feedback.intervention_state is InterventionState.INCREASE


def test_msr_torque_is_capped() -> None:
    """An MSR request above msr_max_positive_torque_nm gives at most that torque."""
    rig = Rig(demand_nm=-80.0)
    rig.start()
    rig.request = msr(50.0)
    out = rig.run(0.05)
    assert out.inverter_command.torque_command_nm == CFG.adaptation.msr_max_positive_torque_nm


def test_reverse_driving_reports_oriented_values() -> None:
    """In reverse the command is negative, while the ESP sees positive torque like an engine's."""
    rig = Rig(direction=DriveDirection.REVERSE, demand_nm=-100.0, speed_rpm=-1000.0)
    out = rig.start()
    assert out.inverter_command.torque_command_nm == -100.0
    actual_pct = out.torque_feedback.actual_torque_pct
    assert actual_pct is not None
    assert actual_pct > 0.0
    assert out.torque_feedback.driver_demand_pct == pytest.approx(100 / 260 * 100, abs=PCT_BIT)
    rig.request = asr(10.0, 10.0)
    out = rig.run(0.05)
    assert out.inverter_command.torque_command_nm == pytest.approx(-26.0)


def test_intervention_events_carry_peak_reduction_and_duration() -> None:
    """An ASR episode gives started and ended events with its peak reduction and length."""
    rig = Rig()
    rig.start()
    i = len(rig.outputs)
    rig.request = asr(20.0, 20.0)
    rig.run(0.3)
    rig.request = NO_REQUEST
    rig.run(0.1)
    events = [e for o in rig.outputs[i:] for e in o.events
              if e.kind in (EventKind.INTERVENTION_STARTED, EventKind.INTERVENTION_ENDED)]
    assert [(e.kind, e.name) for e in events] == [
        (EventKind.INTERVENTION_STARTED, "asr"), (EventKind.INTERVENTION_ENDED, "asr")]
    assert events[1].peak_nm == pytest.approx(150.0 - 52.0)
    assert events[1].duration_s == pytest.approx(0.3, abs=0.011)


def test_state_change_events() -> None:
    """Each intervention state change is an event naming the new state."""
    rig = Rig()
    rig.start()
    i = len(rig.outputs)
    rig.request = asr(20.0, 20.0)
    rig.run(0.05)
    names = [e.name for o in rig.outputs[i:] for e in o.events
             if e.kind is EventKind.INTERVENTION_STATE_CHANGED]
    assert names == ["REDUCTION"]


def test_asr_limited_when_the_motor_does_not_follow() -> None:
    """Actual torque 8 Nm above the ASR limit for 150 ms: LIMITED, then back to REDUCTION."""
    rig = Rig()
    rig.start()
    rig.request = asr(20.0, 20.0)
    rig.actual_override_nm = 52.0 + 4.0  # within LIMITED's miss threshold
    out = rig.run(0.3)
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION
    rig.actual_override_nm = 52.0 + 8.0  # beyond it, yet within the monitor's tolerance
    out = rig.run(0.15)
    assert out.torque_feedback.intervention_state is InterventionState.LIMITED
    assert not out.faults.monitor_trip
    rig.actual_override_nm = None
    out = rig.run(0.3)
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION


def test_msr_limited_when_the_envelope_cannot_give_the_msr_torque() -> None:
    """At 0 % torque availability MSR cannot be followed: LIMITED."""
    rig = Rig(demand_nm=-50.0)
    rig.start()
    rig.derate_pct = 0.0
    rig.request = msr(10.0)
    out = rig.run(0.2)
    assert out.torque_feedback.intervention_state is InterventionState.LIMITED


def test_cruising_above_the_voltage_limit_without_a_request_is_not_limited() -> None:
    """9000 rpm on a 150 V link, no ASR/MSR: voltage_limited is a diagnostic, the ESP sees NONE."""
    # Back-EMF 408 V: out of reach of 0.577 * 150 V within the 420 A circle.
    rig = Rig(speed_rpm=9000.0, demand_nm=60.0, dc_voltage_v=150.0)
    rig.start()
    i = len(rig.ticks)
    rig.run(1.0)
    assert all(o.faults.voltage_limited for o in rig.ticks[i:])
    assert {o.torque_feedback.intervention_state for o in rig.ticks[i:]} == {
        InterventionState.NONE}


def test_asr_at_high_speed_followed_by_the_motor_is_reduction_not_limited() -> None:
    """9,000 rpm, 400 V, ASR 50 % of the available 106 Nm: command and actual torque are both
    about 53 Nm. Field weakening reaches that torque, and the motor follows: REDUCTION."""
    cfg = GatewayConfig(adaptation=AdaptationConfig(reference="available"))
    rig = Rig(cfg=cfg, speed_rpm=9000.0, dc_voltage_v=400.0, demand_nm=150.0)
    rig.start()
    rig.request = asr(50.0, 50.0)
    rig.run(1.0)
    out = rig.ticks[-1]
    assert out.inverter_command.torque_command_nm == pytest.approx(53.0, abs=0.5)
    assert rig.actual_nm == pytest.approx(53.0, abs=0.5)
    assert out.inverter_command.id_command_a < 0.0  # field weakening
    assert not out.faults.voltage_limited
    assert {o.torque_feedback.intervention_state for o in rig.ticks[-50:]} == {
        InterventionState.REDUCTION}


def test_a_failing_voltage_check_alone_never_gives_limited() -> None:
    """MSR at 11000 rpm on a 150 V link: the voltage bit is set, but the motor follows the
    MSR torque, so the state stays INCREASE; a torque miss still gives LIMITED."""
    rig = Rig(speed_rpm=11000.0, demand_nm=-30.0, dc_voltage_v=150.0)
    rig.start()
    rig.request = msr(10.0)
    out = rig.run(0.5)
    assert out.faults.voltage_limited
    assert out.torque_feedback.intervention_state is InterventionState.INCREASE
    rig.actual_override_nm = 18.0  # 8 Nm below the 26 Nm MSR torque, inside the monitor
    out = rig.run(0.05)
    assert out.torque_feedback.intervention_state is InterventionState.INCREASE
    out = rig.run(0.1)
    assert out.torque_feedback.intervention_state is InterventionState.LIMITED
    rig.request = NO_REQUEST
    out = rig.run(CYCLE_S)
    assert out.torque_feedback.intervention_state is InterventionState.NONE


def test_shutdown_ramps_to_zero_then_stops() -> None:
    """shutdown(): FAULT to the ESP, torque ramps down at the VCU-loss rate, then safe_to_stop."""
    rig = Rig()
    rig.start()
    outs: list[CoreOutput] = []
    t = rig.t
    while True:
        t += CYCLE_S
        out = rig.core.shutdown(t)
        outs.append(out)
        if out.safe_to_stop:
            break
        assert len(outs) < 200
    fall = CFG.supervision.vcu_loss_ramp_nm_per_s * CYCLE_S
    cmds = [o.inverter_command.torque_command_nm for o in outs]
    assert all(a - b <= fall + 1e-9 for a, b in zip([150.0, *cmds], cmds, strict=False))
    assert outs[0].torque_feedback.intervention_state is InterventionState.FAULT
    assert not outs[0].torque_feedback.asr_ack
    assert outs[-1].inverter_command.torque_command_nm == 0.0
    assert not outs[-1].inverter_command.enable
    kinds = [e.kind for o in outs for e in o.events]
    assert kinds[0] is EventKind.SHUTDOWN_STARTED
    assert EventKind.SHUTDOWN_COMPLETE in kinds
    # Ticks after the shutdown keep the drive off.
    assert rig.core.tick(t + CYCLE_S).safe_to_stop


def test_forward_clock_jump_makes_senders_stale_but_no_step() -> None:
    """A 2 s stall: every sender is stale at once, yet the command moves one capped step only."""
    rig = Rig()
    rig.start()
    rig.request = asr(20.0, 20.0)
    rig.run(0.1)
    rig.request = NO_REQUEST
    before = rig.run(0.02).inverter_command.torque_command_nm
    out = rig.core.tick(rig.t + 2.0)
    assert out.faults.esp_request_lost
    assert out.faults.vcu_lost
    assert out.faults.inverter_lost
    step = out.inverter_command.torque_command_nm - before
    assert step <= CFG.adaptation.recovery_rate_nm_per_s * MAX_CONTROL_STEP_S + 1e-9


def test_replay_is_bit_for_bit_deterministic() -> None:
    """Feeding the recorded (result, now_s) calls to a fresh core reproduces every output."""
    rig = Rig()
    rig.start()
    rig.request = asr(30.0, 10.0)
    rig.run(0.4)
    rig.send["VCU_Demand"] = False
    rig.inject(rejected("ASR", DecodeErrorKind.CRC, rig.t))
    rig.run(0.2)
    rig.send["VCU_Demand"] = True
    rig.request = msr(3.0)
    rig.demand_nm = -60.0
    rig.run(0.3)
    replay = GatewayCore(CFG)
    outputs = []
    for result, now_s in rig.calls:
        out = replay.tick(now_s) if result is None else replay.on_frame(result, now_s)
        if out is not None:
            outputs.append(out)
    assert len(outputs) == len(rig.outputs)
    assert [repr(o) for o in outputs] == [repr(o) for o in rig.outputs]  # NaN-safe equality


def test_outputs_always_encode() -> None:
    """Every output frame fits its DBC signal ranges (the codec refuses anything else)."""
    rig = Rig(speed_rpm=11500.0, demand_nm=400.0)
    rig.start()
    rig.request = asr(0.0, 0.0)
    rig.run(0.1)
    for out in rig.ticks:
        for frame in (out.inverter_command, out.torque_feedback, out.torque_limits):
            assert isinstance(CODEC.decode(CODEC.encode(frame)), Decoded)


def test_bad_cycle_times_are_refused() -> None:
    """A non-positive cycle time is a clear error naming the message."""
    with pytest.raises(ValueError, match="cycle time of ASR"):
        GatewayCore(CFG, {"ASR": 0.0})


def test_fixed_reference_above_the_signal_range_is_refused() -> None:
    """A fixed reference the ReferenceTorque signal cannot carry is refused by the config."""
    with pytest.raises(ValueError, match="fixed_reference_torque_nm"):
        AdaptationConfig(reference="fixed", fixed_reference_torque_nm=1500.0)


def test_a_nan_command_never_reaches_the_inverter_as_a_bound() -> None:
    """A defect that produced NaN is sent as 0 Nm, not as -500 Nm of regeneration."""
    assert _clip(math.nan, 500.0) == 0.0
    assert _clip(-math.inf, 500.0) == -500.0
    assert _clip(math.inf, 500.0) == 500.0
    assert _clip(-12.5, 500.0) == -12.5


def test_dbc_cycle_times_are_accepted() -> None:
    """The DBC's cycle times (ms -> s) configure the freshness checks."""
    db = load_database()
    times = {m.name: m.cycle_time / 1000.0 for m in db.messages if m.cycle_time}
    rig_core = GatewayCore(CFG, times)
    assert isinstance(rig_core.tick(0.0), CoreOutput)


# ---------------------------------------------------------------- properties

phases = st.fixed_dictionaries({
    "seconds": st.sampled_from([0.01, 0.03, 0.1, 0.25]),
    "demand": st.floats(min_value=-200.0, max_value=300.0),
    "speed": st.floats(min_value=0.0, max_value=12500.0),  # forward: the map's + quadrants
    "derate": st.sampled_from([100.0, 70.0, 20.0, 0.0]),
    "fast": st.floats(min_value=0.0, max_value=100.0),
    "slow": st.floats(min_value=0.0, max_value=100.0),
    "request": st.sampled_from(["none", "asr", "msr"]),
    "esp": st.booleans(),
})


def _apply(rig: Rig, phase: dict[str, object]) -> None:
    rig.demand_nm = float(phase["demand"])  # type: ignore[arg-type]
    rig.speed_rpm = float(phase["speed"])  # type: ignore[arg-type]
    rig.derate_pct = float(phase["derate"])  # type: ignore[arg-type]
    fast, slow = float(phase["fast"]), float(phase["slow"])  # type: ignore[arg-type]
    rig.request = {"none": NO_REQUEST, "asr": asr(fast, slow),
                   "msr": msr(fast)}[str(phase["request"])]
    rig.send["ASR"] = bool(phase["esp"])


@settings(max_examples=40)
@given(st.sampled_from(["mimic", "direct"]), st.lists(phases, min_size=1, max_size=6))
def test_property_command_within_envelope_at_present_speed(
        mode: str, script: list[dict[str, object]]) -> None:
    """The command is always inside the map's envelopes at the speed the inverter reports."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(mode=mode)})  # type: ignore[arg-type]
    rig = Rig(cfg=cfg)
    rig.start()
    for phase in script:
        _apply(rig, phase)
        n = len(rig.ticks)
        rig.run(float(phase["seconds"]))  # type: ignore[arg-type]
        env = envelope_arrays(cfg.speed_torque_map, [rig.speed_rpm])
        scale = rig.derate_pct / 100.0
        top = max(float(env.motoring_nm[0]), 0.0) * scale
        bottom = float(env.regen_nm[0]) * scale
        for out in rig.ticks[n:]:
            cmd = out.inverter_command.torque_command_nm
            assert bottom - 1e-9 <= cmd <= top + 1e-9


@settings(max_examples=40)
@given(st.lists(phases, min_size=1, max_size=6))
def test_property_reported_percentages_round_trip(script: list[dict[str, object]]) -> None:
    """Reported % x reference / 100 gives back the torques within one bit, via the CAN frames."""
    rig = Rig()
    rig.start()
    for phase in script:
        _apply(rig, phase)
        out = rig.run(float(phase["seconds"]))  # type: ignore[arg-type]
        fb = CODEC.decode(CODEC.encode(out.torque_feedback))
        lim = CODEC.decode(CODEC.encode(out.torque_limits))
        assert isinstance(fb, Decoded)
        assert isinstance(fb.frame, TorqueFeedback)
        assert isinstance(lim, Decoded)
        assert isinstance(lim.frame, TorqueLimits)
        ref = lim.frame.reference_torque_nm
        bit_nm = PCT_BIT / 100.0 * ref
        actual = rig.reported_actual_nm  # forward: oriented = physical
        demand = out.diagnostics.driver_demand_nm
        actual_pct, demand_pct = fb.frame.actual_torque_pct, fb.frame.driver_demand_pct
        assert actual_pct is not None  # both senders are fresh in this scenario
        assert demand_pct is not None
        if abs(actual) <= ref:
            assert actual_pct * ref / 100 == pytest.approx(actual, abs=bit_nm)
        if abs(demand) <= ref:
            assert demand_pct * ref / 100 == pytest.approx(demand, abs=bit_nm)


@settings(max_examples=40)
@given(st.lists(phases, min_size=1, max_size=6))
def test_property_never_above_demand_while_reduction_acknowledged(
        script: list[dict[str, object]]) -> None:
    """While ASR_Ack is set the command never exceeds the driver demand (when driving)."""
    rig = Rig()
    rig.start()
    for phase in script:
        _apply(rig, phase)
        n = len(rig.ticks)
        rig.run(float(phase["seconds"]))  # type: ignore[arg-type]
        for out in rig.ticks[n:]:
            if out.torque_feedback.asr_ack:
                demand = out.diagnostics.driver_demand_nm
                assert out.inverter_command.torque_command_nm <= max(demand, 0.0) + 1e-9


@settings(max_examples=40)
@given(st.lists(phases, min_size=1, max_size=6))
def test_property_reused_frames_match_their_inputs(script: list[dict[str, object]]) -> None:
    """Frames the core reuses while their inputs hold still match this output's values."""
    rig = Rig()
    rig.start()
    for phase in script:
        _apply(rig, phase)
        rig.run(float(phase["seconds"]))  # type: ignore[arg-type]
    for out in rig.outputs:
        ref = out.diagnostics.reference_torque_nm
        assert out.torque_limits.reference_torque_nm == ref
        demand_pct = out.torque_feedback.driver_demand_pct
        assert demand_pct is None or demand_pct == nm_to_report_pct(
            out.diagnostics.driver_demand_nm, ref)  # forward: oriented = physical
        cmd = out.inverter_command
        assert cmd.iq_command_a == pytest.approx(cmd.torque_command_nm / 0.65)
        assert cmd.mode is (InverterMode.TORQUE if cmd.enable else InverterMode.STANDBY)


def test_derating_at_an_unchanged_speed_updates_the_envelope() -> None:
    """The envelope is recomputed when only the derating changes (same speed, same direction)."""
    rig = Rig()
    out = rig.start()
    assert out.inverter_command.motoring_torque_limit_nm == 260.0
    rig.derate_pct = 50.0
    out = rig.run(0.05)
    assert out.inverter_command.motoring_torque_limit_nm == 130.0
    assert out.torque_limits.max_torque_avail_pct == 50.0
    assert out.inverter_command.torque_command_nm == 130.0


def test_direction_change_at_an_unchanged_speed_updates_the_envelope() -> None:
    """At -3000 rpm the battery caps forward drive (it generates), not reverse drive."""
    rig = Rig(speed_rpm=-3000.0, demand_nm=200.0)
    out = rig.start()
    battery_nm = CFG.speed_torque_map.battery_charge_power_max_kw * 1e3 / (3000 * math.pi / 30)
    assert out.inverter_command.torque_command_nm == pytest.approx(battery_nm)
    rig.direction = DriveDirection.REVERSE
    rig.demand_nm = -200.0
    out = rig.run(1.5)
    assert out.inverter_command.torque_command_nm == -200.0


def test_fast_output_constructor_builds_a_normal_frozen_output() -> None:
    """The slot-setting CoreOutput constructor gives an equal, still frozen CoreOutput."""
    out = Rig().start()
    fields = [getattr(out, f.name) for f in dataclasses.fields(CoreOutput)]
    rebuilt = gateway_core._new_core_output(*fields)
    assert rebuilt == CoreOutput(*fields)
    assert repr(rebuilt) == repr(out)
    with pytest.raises(dataclasses.FrozenInstanceError):
        rebuilt.safe_to_stop = True  # type: ignore[misc]


def test_electrical_frame_updates_dc_voltage_for_the_check() -> None:
    """The voltage check uses the latest INV_Electrical DC voltage."""
    rig = Rig()
    rig.start()
    rig.inject(decoded("INV_Electrical", InverterElectrical(
        dc_voltage_v=300.0, dc_current_a=0.0, motor_temperature_c=40.0,
        inverter_temperature_c=40.0, torque_available_pct=100.0)))
    out = rig.core.tick(rig.t)
    assert out.diagnostics.voltage_available_v == pytest.approx(0.577 * 300.0)
    assert math.isfinite(out.diagnostics.voltage_required_v)
