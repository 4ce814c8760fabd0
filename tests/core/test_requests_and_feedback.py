"""Requests in, feedback out, through GatewayCore: MSR after ASR, SNA, the reference in use."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import AdaptationConfig, GatewayConfig, load_config
from gateway.core.adaptation import (
    INF,
    AdaptationInputs,
    AdaptationParams,
    AdaptationState,
    adapt,
)
from gateway.wire.codec import Codec
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import InterventionState, TorqueFeedback
from gateway.wire.percent import PCT_BIT, nm_to_report_pct
from tests.core.rig import CYCLE_S, NO_REQUEST, Rig, asr, msr

DEPLOY = load_config(Path(__file__).parents[2] / "deploy" / "gateway.toml")
AVAILABLE = DEPLOY.model_copy(update={"adaptation": AdaptationConfig(reference="available")})
# direct: the limit in force is exactly the converted request (no slow-path lag in it).
AVAILABLE_DIRECT = DEPLOY.model_copy(update={"adaptation": AdaptationConfig(
    reference="available", mode="direct")})
RISE_NM = DEPLOY.adaptation.recovery_rate_nm_per_s * CYCLE_S
CODEC = Codec()
EPS = 1e-9


def test_msr_in_the_frame_that_ends_asr_keeps_the_recovery_ramp() -> None:
    """2,000 rpm, 200 Nm demand, ASR 30 % (78 Nm), then ASR off and MSR 0 %: 82, 86, ... Nm."""
    rig = Rig(cfg=DEPLOY, speed_rpm=2000.0, demand_nm=200.0)
    rig.start()
    rig.request = asr(30.0, 30.0)
    out = rig.run(1.5)  # the slow path has settled on the target
    assert out.inverter_command.torque_command_nm == pytest.approx(78.0)
    rig.request = msr(0.0)
    i = len(rig.ticks)
    rig.run(0.05)
    cmds = rig.commands(i)
    assert cmds[:3] == pytest.approx([78.0 + RISE_NM, 78.0 + 2 * RISE_NM, 78.0 + 3 * RISE_NM],
                                     abs=0.25)
    assert all(b - a <= RISE_NM + 0.25 for a, b in itertools.pairwise([78.0, *cmds]))
    assert not any(o.faults.monitor_trip for o in rig.ticks)


def test_monitor_catches_an_msr_step_over_a_recovering_ceiling() -> None:
    """The second line: an adaptation that lets MSR lift the ramp trips the monitor."""
    def msr_lifts_ceiling(p: AdaptationParams, x: AdaptationInputs,
                          s: AdaptationState) -> AdaptationState:
        out = adapt(p, x, s)
        if x.msr_active and not x.asr_active:  # the old defect: MSR replaced the ceiling
            target = max(x.demand_nm, x.msr_nm)
            target = min(target, x.drive_max_nm)
            return out._replace(command_nm=target, ceiling_nm=INF)
        return out

    rig = Rig(cfg=DEPLOY, speed_rpm=2000.0, demand_nm=200.0, adaptation_step=msr_lifts_ceiling)
    rig.start()
    rig.request = asr(30.0, 30.0)
    rig.run(1.5)
    rig.request = msr(0.0)
    out = rig.run(0.1)
    assert out.faults.monitor_trip
    assert ("monitor_trip", "command") in rig.events()
    # The clamp holds the command to the monitor's own recovery ramp.
    assert out.inverter_command.torque_command_nm < 200.0


def test_actual_torque_is_sna_once_the_inverter_is_lost() -> None:
    """INV_Status stops at 120 Nm: ActualTorquePct goes SNA, never the last value seen."""
    rig = Rig(cfg=DEPLOY, demand_nm=120.0)
    out = rig.start()
    assert out.torque_feedback.actual_torque_pct == pytest.approx(120.0 / 260.0 * 100,
                                                                  abs=PCT_BIT)
    rig.send["INV_Status"] = False
    i = len(rig.ticks)
    rig.run(0.7)
    lost = [o for o in rig.ticks[i:] if o.faults.inverter_lost]
    assert lost
    assert all(o.torque_feedback.actual_torque_pct is None for o in lost)
    first_lost = rig.ticks.index(lost[0])
    # Before the timeout the last frame is still fresh and reported.
    assert all(o.torque_feedback.actual_torque_pct is not None
               for o in rig.ticks[i:first_lost])
    # On the wire: the signal's SNA raw value, and a receiver decodes it as "not available".
    msg = CODEC.encode(lost[-1].torque_feedback)
    raw = CODEC.database.get_message_by_name("GW_TorqueFeedback").decode(
        msg.data, decode_choices=False, scaling=False)
    assert raw["ActualTorquePct"] == 0x3FF
    back = CODEC.decode(msg)
    assert isinstance(back, Decoded)
    assert isinstance(back.frame, TorqueFeedback)
    assert back.frame.actual_torque_pct is None
    # Back to fresh frames: a value again.
    rig.send["INV_Status"] = True
    out = rig.run(0.2)
    assert out.torque_feedback.actual_torque_pct is not None


def test_driver_demand_is_sna_while_the_vcu_is_lost() -> None:
    """VCU_Demand stops: DriverDemandPct is SNA (the gateway's own ramp is no driver demand)."""
    rig = Rig(cfg=DEPLOY)
    rig.start()
    rig.send["VCU_Demand"] = False
    out = rig.run(0.2)
    assert out.faults.vcu_lost
    assert out.torque_feedback.driver_demand_pct is None
    rig.send["VCU_Demand"] = True
    out = rig.run(0.2)
    assert not out.faults.vcu_lost
    assert out.torque_feedback.driver_demand_pct == pytest.approx(150.0 / 260.0 * 100,
                                                                  abs=PCT_BIT)


def test_every_feedback_signal_that_can_be_unknown_has_an_sna_path() -> None:
    """The audit: every feedback field that may be None maps to a signal with an SNA value."""
    out = Rig(cfg=DEPLOY).step()  # nothing is known in the first cycle
    fb = out.torque_feedback
    assert fb.actual_torque_pct is None
    assert fb.driver_demand_pct is None
    assert fb.intervention_state is InterventionState.FAULT
    for frame in (fb, out.torque_limits, out.inverter_command):
        assert isinstance(CODEC.decode(CODEC.encode(frame)), Decoded)


def test_a_none_in_a_required_field_is_refused_by_the_encoder() -> None:
    """Only fields typed as optional may be None; elsewhere it is a programming error."""
    out = Rig(cfg=DEPLOY).step()
    bad = out.torque_limits.__class__(None, 0.0, 260.0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="MaxTorqueAvailPct"):
        CODEC.encode(bad)


def test_available_reference_request_is_converted_with_the_reference_last_sent() -> None:
    """A spin-up on ice: 5,000 rpm rising 233 rpm per 10 ms, the ESP wants 80 Nm."""
    rig = Rig(cfg=AVAILABLE, speed_rpm=5000.0, demand_nm=150.0)
    rig.start()
    for _ in range(20):
        sent_ref = rig.ticks[-1].torque_limits.reference_torque_nm
        pct = nm_to_report_pct(80.0, sent_ref)  # what the ESP computes from the last frame
        rig.request = asr(pct, pct)
        rig.speed_rpm += 233.0
        out = rig.step()
        assert out.diagnostics.request_reference_nm == sent_ref
        assert out.diagnostics.reference_torque_nm != sent_ref  # a newer one went out
        assert out.diagnostics.asr_limit_nm == pytest.approx(pct / 100 * sent_ref)
    # The fast target is exact: the limit in force is the ESP's torque on the bus grid.
    limit = rig.ticks[-1].diagnostics.asr_limit_nm
    assert limit == pytest.approx(80.0, abs=PCT_BIT / 100 * 260.0)


def test_fixed_reference_is_the_default() -> None:
    """Production ESPs normalise to a constant torque: fixed is the default."""
    assert GatewayConfig().adaptation.reference == "fixed"
    assert DEPLOY.adaptation.reference == "fixed"


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=0.0, max_value=11000.0),
       st.lists(st.floats(min_value=-400.0, max_value=400.0), min_size=3, max_size=25),
       st.floats(min_value=10.0, max_value=260.0))
def test_property_percent_round_trips_with_what_was_on_the_bus(
        start_rpm: float, speed_steps: list[float], wanted_nm: float) -> None:
    """For any speed trajectory: Nm -> % (ESP, last reference received) -> Nm (gateway) -> %.

    The limit the gateway puts in force, expressed again in the reference the ESP used,
    is the ESP's percentage within one bit.
    """
    rig = Rig(cfg=AVAILABLE_DIRECT, speed_rpm=start_rpm, demand_nm=260.0)
    rig.start()
    for step in speed_steps:
        sent_ref = rig.ticks[-1].torque_limits.reference_torque_nm
        pct = nm_to_report_pct(min(wanted_nm, sent_ref), sent_ref)
        rig.request = asr(pct, pct) if pct < 100.0 else NO_REQUEST
        rig.speed_rpm = min(max(rig.speed_rpm + step, 0.0), 11000.0)
        out = rig.step()
        limit = out.diagnostics.asr_limit_nm
        if limit < INF and out.torque_feedback.asr_ack:
            assert abs(nm_to_report_pct(limit, sent_ref) - pct) <= PCT_BIT + EPS

