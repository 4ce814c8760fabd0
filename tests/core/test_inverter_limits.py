"""GW_InverterCommand limits never cut the command: a compliant inverter follows every ramp.

The inverter shall not exceed MotoringTorqueLimit / RegenTorqueLimit, so a limit below
the command in the command's direction would turn the core's ramp to zero into a
torque step. Motoring is torque with the rotation, regen against it.
"""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import AdaptationConfig, GatewayConfig
from gateway.core import CoreOutput
from gateway.core.gateway_core import ZERO_TORQUE_NM
from gateway.core.map_arrays import envelope_arrays
from gateway.wire.decode_result import DecodeErrorKind
from gateway.wire.frames import DriveDirection, GatewayState, InverterState
from tests.core.rig import (
    CYCLE_S,
    IDS,
    NO_REQUEST,
    Rig,
    applied_torque_nm,
    asr,
    msr,
    torque_bounds_nm,
)

CFG = GatewayConfig()
FALL_NM = CFG.supervision.vcu_loss_ramp_nm_per_s * CYCLE_S  # 3 Nm per cycle
EPS = 1e-9


def covers(out: CoreOutput, speed_rpm: float, direction: DriveDirection) -> bool:
    """The limit in the command's direction is at least the command's magnitude."""
    cmd = out.inverter_command
    positive, negative = torque_bounds_nm(cmd, speed_rpm, direction)
    torque = cmd.torque_command_nm
    return positive >= max(torque, 0.0) - EPS and negative >= max(-torque, 0.0) - EPS


def started(**kwargs: object) -> Rig:
    """A rig with a compliant inverter in steady driving."""
    rig = Rig(honour_limits=True, **kwargs)  # type: ignore[arg-type]
    out = rig.start()
    assert out.gateway_state is GatewayState.NORMAL
    return rig


def ramp_to_standby(rig: Rig, seconds: float = 1.0) -> list[CoreOutput]:
    """Run until the power stage is off (at most ``seconds``); the tick outputs since then."""
    i = len(rig.ticks)
    for _ in range(round(seconds / CYCLE_S)):
        if not rig.step().inverter_command.enable:
            break
    return rig.ticks[i:]


def assert_follows_the_ramp(rig: Rig, outs: list[CoreOutput], start_nm: float) -> None:
    """Each command is covered by its limits, the inverter applies it, and it ramps."""
    cmds = [start_nm] + [o.inverter_command.torque_command_nm for o in outs]
    assert all(covers(o, rig.reported_speed_rpm, rig.direction) for o in outs)
    assert all(abs(a) - abs(b) <= FALL_NM + EPS for a, b in itertools.pairwise(cmds))
    applied = [applied_torque_nm(o.inverter_command, rig.reported_speed_rpm, rig.direction)
               for o in outs]
    assert applied == [o.inverter_command.torque_command_nm if o.inverter_command.enable
                       else 0.0 for o in outs]
    assert len(outs) > 10  # a real ramp, not a cut
    assert cmds[-1] == 0.0


def test_inverter_loss_ramp_keeps_the_limit_at_the_command() -> None:
    """INV_Status lost: the motoring limit follows the command down, regen limit 0."""
    rig = started()
    rig.send["INV_Status"] = False
    outs = ramp_to_standby(rig)
    ramping = [o for o in outs if o.faults.inverter_lost and o.inverter_command.enable]
    assert ramping
    for out in ramping:
        cmd = out.inverter_command
        assert cmd.motoring_torque_limit_nm == cmd.torque_command_nm
        assert cmd.regen_torque_limit_nm == 0.0
    assert_follows_the_ramp(rig, outs, 150.0)


def test_inverter_fault_ramp_keeps_the_limit_at_the_command() -> None:
    """INV_Status reports FAULT: the ramp to zero is applied as sent, no step at the inverter."""
    rig = started()
    rig.inverter_state = InverterState.FAULT
    rig.fault_code = 3
    outs = ramp_to_standby(rig)
    assert outs[0].faults.inverter_reported
    assert_follows_the_ramp(rig, outs, 150.0)


def test_shutdown_ramp_keeps_the_limit_at_the_command() -> None:
    """shutdown(): the motoring limit follows the falling command, the inverter applies it."""
    rig = started()
    rig.shutting_down = True
    outs = ramp_to_standby(rig)
    assert outs[-1].safe_to_stop
    assert_follows_the_ramp(rig, outs, 150.0)


def test_shutdown_during_regeneration_keeps_the_regen_limit_at_the_command() -> None:
    """Regen at -80 Nm when shutdown starts: the regen limit follows the command to zero."""
    rig = started(demand_nm=-80.0)
    assert rig.ticks[-1].inverter_command.torque_command_nm == -80.0
    rig.shutting_down = True
    outs = ramp_to_standby(rig)
    for out in outs[:-1]:
        cmd = out.inverter_command
        assert cmd.regen_torque_limit_nm == -cmd.torque_command_nm
        assert cmd.motoring_torque_limit_nm == 0.0
    assert_follows_the_ramp(rig, outs, -80.0)


def test_vcu_loss_ramp_stays_inside_the_limits() -> None:
    """VCU lost: the demand ramps to 0 and the limits stay at the envelope above it."""
    rig = started()
    rig.send["VCU_Demand"] = False
    i = len(rig.ticks)
    rig.run(1.0)
    outs = rig.ticks[i:]
    assert outs[-1].faults.vcu_lost
    env = envelope_arrays(CFG.speed_torque_map, [rig.speed_rpm])
    for out in outs:
        assert out.inverter_command.motoring_torque_limit_nm == pytest.approx(
            float(env.motoring_nm[0]))
    assert all(o.inverter_command.enable for o in outs)  # the drive stays on at 0 Nm
    assert_follows_the_ramp(rig, outs, 150.0)


def test_reverse_inverter_loss_ramp_keeps_the_motoring_limit() -> None:
    """Reverse at -1000 rpm: the negative command is motoring and its limit follows it down."""
    rig = started(direction=DriveDirection.REVERSE, demand_nm=-100.0, speed_rpm=-1000.0)
    rig.send["INV_Status"] = False
    outs = ramp_to_standby(rig)
    ramping = [o for o in outs if o.faults.inverter_lost and o.inverter_command.enable]
    assert ramping
    for out in ramping:
        cmd = out.inverter_command
        assert cmd.motoring_torque_limit_nm == -cmd.torque_command_nm
        assert cmd.regen_torque_limit_nm == 0.0
    assert_follows_the_ramp(rig, outs, -100.0)


def test_rolling_back_in_forward_the_drive_torque_is_bounded_by_the_regen_limit() -> None:
    """Forward selected, rolling back: positive torque is against the rotation (regen)."""
    rig = started(speed_rpm=-300.0, demand_nm=120.0)
    out = rig.ticks[-1]
    assert out.inverter_command.torque_command_nm == 120.0
    assert out.inverter_command.regen_torque_limit_nm >= 120.0
    rig.shutting_down = True
    outs = ramp_to_standby(rig)
    assert_follows_the_ramp(rig, outs, 120.0)


def test_limits_are_the_envelope_again_after_the_inverter_recovers() -> None:
    """Once INV_Status is back the limits return to the envelope (the command slews up)."""
    rig = started()
    rig.send["INV_Status"] = False
    ramp_to_standby(rig)
    rig.send["INV_Status"] = True
    out = rig.run(1.0)
    env = envelope_arrays(CFG.speed_torque_map, [rig.speed_rpm])
    assert out.inverter_command.motoring_torque_limit_nm == pytest.approx(
        float(env.motoring_nm[0]))
    assert out.inverter_command.torque_command_nm == 150.0


# ---------------------------------------------------------------- properties

KINDS = (DecodeErrorKind.CRC, DecodeErrorKind.COUNTER, DecodeErrorKind.SNA)
phase_strategy = st.fixed_dictionaries({
    "seconds": st.sampled_from([0.01, 0.02, 0.05, 0.1, 0.3]),
    "send": st.fixed_dictionaries({name: st.booleans() for name in IDS}),
    "errors": st.dictionaries(st.sampled_from(list(IDS)), st.sampled_from(KINDS), max_size=2),
    "inverter_fault": st.booleans(),
    "request": st.sampled_from(["none", "asr", "msr"]),
})
example_strategy = st.fixed_dictionaries({
    "mode": st.sampled_from(["mimic", "direct"]),
    "reverse": st.booleans(),
    "demand": st.floats(min_value=-200.0, max_value=300.0),
    "speed": st.floats(min_value=-4000.0, max_value=12500.0),
    "derate": st.sampled_from([100.0, 60.0, 0.0]),
    "pct": st.floats(min_value=0.0, max_value=100.0),
    "phases": st.lists(phase_strategy, min_size=1, max_size=8),
    "shutdown_at_end": st.booleans(),
})


def _run_example(ex: dict[str, object]) -> Rig:
    """Drive a compliant rig through the example's phases (and a final shutdown)."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(mode=ex["mode"])})  # type: ignore[arg-type]
    sign = -1.0 if ex["reverse"] else 1.0
    rig = Rig(cfg=cfg, honour_limits=True, speed_rpm=float(ex["speed"]),  # type: ignore[arg-type]
              demand_nm=sign * float(ex["demand"]), derate_pct=float(ex["derate"]),  # type: ignore[arg-type]
              direction=DriveDirection.REVERSE if ex["reverse"] else DriveDirection.FORWARD)
    rig.start()
    pct = float(ex["pct"])  # type: ignore[arg-type]
    for phase in ex["phases"]:  # type: ignore[attr-defined]
        rig.send = dict(phase["send"])
        rig.errors = dict(phase["errors"])
        rig.inverter_state = (InverterState.FAULT if phase["inverter_fault"]
                              else InverterState.RUNNING)
        rig.request = {"none": NO_REQUEST, "asr": asr(pct, pct),
                       "msr": msr(pct)}[phase["request"]]
        rig.run(phase["seconds"])
    if ex["shutdown_at_end"]:
        rig.shutting_down = True
        rig.run(1.0)
    return rig


@settings(max_examples=60, deadline=None)
@given(example_strategy)
def test_property_limits_never_below_the_command(ex: dict[str, object]) -> None:
    """Any frames, timeouts, E2E errors, faults and shutdown: every output's limits cover it."""
    rig = _run_example(ex)
    speed = rig.speed_rpm  # fixed per example, so the core's speed is this one
    for out in rig.outputs:
        assert covers(out, speed, rig.direction)


@settings(max_examples=60, deadline=None)
@given(example_strategy)
def test_property_limits_never_drop_faster_than_the_ramps(ex: dict[str, object]) -> None:
    """The limit in the previous command's direction never falls more than rate x dt below it.

    With speed, derating and demand fixed only the core's own ramps move the torque
    toward 0: the zero ramp, and the MSR floor fading at the recovery rate. The power
    stage goes off at most one command bit (ZERO_TORQUE_NM) above zero.
    """
    rig = _run_example(ex)
    rate = max(CFG.supervision.vcu_loss_ramp_nm_per_s, CFG.adaptation.recovery_rate_nm_per_s)
    speed = rig.speed_rpm
    for prev, cur in itertools.pairwise(rig.outputs):
        before = prev.inverter_command.torque_command_nm
        positive, negative = torque_bounds_nm(cur.inverter_command, speed, rig.direction)
        limit = positive if before > 0.0 else negative
        dt = cur.diagnostics.time_s - prev.diagnostics.time_s
        assert limit >= abs(before) - rate * dt - ZERO_TORQUE_NM - EPS
