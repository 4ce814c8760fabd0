"""The core's per-cycle fast paths equal the plain code they stand in for.

``GatewayCore`` runs the freshness check of its four receive channels inline
(:meth:`Supervision.check_fresh` without its loop and a call per fresh channel), converts
an ESP request to Nm once per frame and reference, builds ``CoreDiagnostics`` and
``AdaptationInputs`` with ``tuple.__new__`` and ``InverterCommand`` through its slots.
Each is held equal to the plain form here, on random inputs.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from gateway.config import AdaptationConfig, GatewayConfig
from gateway.core import GatewayCore, gateway_core
from gateway.core.adaptation import (
    AdaptationInputs,
    AdaptationParams,
    AdaptationState,
    adapt,
)
from gateway.core.gateway_core import CoreDiagnostics
from gateway.core.supervision import LossReason
from gateway.wire.frames import AsrRequest, InverterCommand, InverterMode
from gateway.wire.percent import pct_to_nm
from tests.core.rig import Rig, asr, msr

CFG = GatewayConfig()
# A different cycle time per message, so that each channel has its own timeout.
CYCLE_TIMES_S = {"ASR": 0.02, "VCU_Demand": 0.01, "INV_Status": 0.005, "INV_Electrical": 0.1}
AVAILABLE = CFG.model_copy(update={"adaptation": AdaptationConfig(reference="available")})

# Where a channel's last good frame lies against its timeout at the check: just inside,
# exactly on it, just past it, anywhere (the float, s), or never received.
AGES = ("inside", "on", "past", "any", "never")
channel_state = st.tuples(st.booleans(), st.sampled_from(list(LossReason)),
                          st.sampled_from(AGES), st.floats(0.0, 1.0))


def _set_channels(core: GatewayCore,
                  states: list[tuple[bool, LossReason, str, float]]) -> None:
    """Put the core's four channels into ``states``, relative to core time 0."""
    for channel, (lost, reason, where, any_age_s) in zip(
            core._sup.channels.values(), states, strict=True):
        timeout = channel.timeout_s
        age = {"inside": math.nextafter(timeout, 0.0), "on": timeout,
               "past": math.nextafter(timeout, math.inf), "any": any_age_s,
               "never": math.inf}[where]
        channel.lost = lost
        channel.reason = reason
        channel.last_good_s = -age


@given(st.lists(channel_state, min_size=4, max_size=4))
@example([(False, LossReason.NONE, "past", 0.0), (False, LossReason.NONE, "on", 0.0),
          (False, LossReason.NONE, "inside", 0.0), (False, LossReason.NONE, "never", 0.0)])
@example([(False, LossReason.NONE, "inside", 0.0), (False, LossReason.NONE, "inside", 0.0),
          (False, LossReason.NONE, "inside", 0.0), (False, LossReason.NONE, "past", 0.0)])
def test_inline_freshness_check_equals_supervision_check_fresh(
        states: list[tuple[bool, LossReason, str, float]]) -> None:
    """A cycle leaves every channel lost (and why) exactly as Supervision.check_fresh does."""
    fast, plain = GatewayCore(CFG, CYCLE_TIMES_S), GatewayCore(CFG, CYCLE_TIMES_S)
    assert len({c.timeout_s for c in fast._sup.channels.values()}) == len(CYCLE_TIMES_S)
    _set_channels(fast, states)
    _set_channels(plain, states)
    fast.tick(0.0)  # the first call: core time 0
    plain._sup.check_fresh(0.0)
    assert ([(c.name, c.lost, c.reason) for c in fast._sup.channels.values()]
            == [(c.name, c.lost, c.reason) for c in plain._sup.channels.values()])


REQUESTS = (asr(40.0, 55.0), asr(70.0, 30.0), msr(20.0))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(range(len(REQUESTS))), st.floats(0.0, 6000.0)),
                min_size=1, max_size=10))
def test_request_torques_are_converted_with_the_reference_of_each_cycle(
        script: list[tuple[int, float]]) -> None:
    """The request's Nm always equal its percentages of the reference the cycle reports.

    The same request frame (the same object) stays in force while the speed, and with
    the available reference the reference sent, moves under it: a conversion kept from
    an earlier cycle must not outlive its reference.
    """
    seen: list[AdaptationInputs] = []

    def spy(params: AdaptationParams, inputs: AdaptationInputs,
            state: AdaptationState) -> AdaptationState:
        seen.append(inputs)
        return adapt(params, inputs, state)

    rig = Rig(cfg=AVAILABLE, adaptation_step=spy)
    rig.start()
    cap = AVAILABLE.adaptation.msr_max_positive_torque_nm
    applied = 0
    for which, speed in script:
        request: AsrRequest = REQUESTS[which]
        rig.request, rig.speed_rpm = request, speed
        first = len(rig.outputs)
        seen.clear()
        rig.step()
        outputs = rig.outputs[first:]
        assert len(seen) == len(outputs)  # one adaptation step per output
        for inputs, out in zip(seen, outputs, strict=True):
            if not (inputs.asr_active or inputs.msr_active):
                continue  # not applied this cycle: nothing converted
            applied += 1
            ref = out.diagnostics.request_reference_nm
            assert (inputs.asr_active, inputs.msr_active) == (request.asr_request,
                                                              request.msr_request)
            assert inputs.fast_nm == pct_to_nm(request.torque_reduction_fast_pct, ref)
            assert inputs.slow_nm == pct_to_nm(request.torque_reduct_slow_pct, ref)
            assert inputs.msr_nm == min(pct_to_nm(request.msr_torque_pct, ref), cap)
    assert applied > 0


def test_tuple_new_builds_the_same_named_tuples() -> None:
    """CoreDiagnostics and AdaptationInputs from tuple.__new__ equal their constructors."""
    diagnostics = Rig().start().diagnostics
    built = gateway_core._tuple_new(CoreDiagnostics, tuple(diagnostics))
    assert type(built) is CoreDiagnostics
    assert built == CoreDiagnostics(**diagnostics._asdict())
    assert repr(built) == repr(diagnostics)
    inputs = (True, 1.0, 2.0, False, 3.0, 4.0, 5.0, 6.0, False, True, 0.01)
    fast = gateway_core._tuple_new(AdaptationInputs, inputs)
    assert type(fast) is AdaptationInputs
    assert fast == AdaptationInputs(*inputs)
    assert fast.dt_s == 0.01


@given(st.sampled_from(list(InverterMode)), st.booleans(), st.floats(), st.floats(),
       st.floats(), st.floats(), st.floats())
def test_slot_built_inverter_command_equals_its_constructor(
        mode: InverterMode, enable: bool, torque: float, iq: float, id_a: float,
        motoring: float, regen: float) -> None:
    """The slot-setting InverterCommand constructor gives the same, still frozen frame."""
    fast = gateway_core._new_inverter_command(mode, enable, torque, iq, id_a, motoring, regen)
    plain = InverterCommand(mode, enable, torque, iq, id_a, motoring, regen)
    assert type(fast) is InverterCommand
    assert repr(fast) == repr(plain)  # every field, NaN included (NaN != NaN for ==)
    if not any(math.isnan(v) for v in (torque, iq, id_a, motoring, regen)):
        assert fast == plain
    with pytest.raises(dataclasses.FrozenInstanceError):
        fast.enable = not enable  # type: ignore[misc]


def test_slot_setters_refuse_other_fields_and_a_post_init() -> None:
    """A class whose fields moved, or that validates in __post_init__, gets no fast path."""

    @dataclasses.dataclass(frozen=True, slots=True)
    class Checked:
        a: float
        b: float

        def __post_init__(self) -> None:
            pass

    @dataclasses.dataclass(frozen=True, slots=True)
    class Plain:
        a: float
        b: float

    with pytest.raises(TypeError):
        gateway_core._slot_setters(Checked, ("a", "b"))
    with pytest.raises(TypeError):
        gateway_core._slot_setters(Plain, ("b", "a"))
    set_a, set_b = gateway_core._slot_setters(Plain, ("a", "b"))
    built = object.__new__(Plain)
    set_a(built, 1.0)
    set_b(built, 2.0)
    assert built == Plain(1.0, 2.0)
