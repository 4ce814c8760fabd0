"""Intervention state machine: the table drives it, debounce and hysteresis, rendering."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gateway.core import intervention
from gateway.core.intervention import (
    GUARD_NAMES,
    INITIAL,
    LIMITED_ENTER_S,
    LIMITED_EXIT_S,
    TRANSITIONS,
    Guard,
    MachineState,
    render_markdown,
    step,
)
from gateway.wire.frames import InterventionState as S

DT = 0.01
QUIET = {"fault": False, "asr": False, "msr": False, "miss": False, "within": True}


def settle(state: S, **inputs: bool) -> MachineState:
    """Step once from ``state`` with long-held timers (so *_long guards can hold)."""
    prev = MachineState(state, 1.0, 1.0)
    return step(prev, DT, **{**QUIET, **inputs})


def test_starts_in_fault() -> None:
    """Before anything is valid the ESP is told that intervention is impossible."""
    assert INITIAL.state is S.FAULT


@pytest.mark.parametrize(("source", "inputs", "target"), [
    (S.NONE, {"fault": True}, S.FAULT),
    (S.REDUCTION, {"fault": True, "asr": True}, S.FAULT),
    (S.LIMITED, {"fault": True}, S.FAULT),
    (S.FAULT, {"asr": True}, S.REDUCTION),
    (S.FAULT, {"msr": True}, S.INCREASE),
    (S.FAULT, {}, S.NONE),
    (S.NONE, {"asr": True}, S.REDUCTION),
    (S.NONE, {"msr": True}, S.INCREASE),
    (S.NONE, {"miss": True, "within": False}, S.NONE),
    (S.REDUCTION, {"msr": True}, S.INCREASE),
    (S.REDUCTION, {}, S.NONE),
    (S.REDUCTION, {"asr": True, "miss": True, "within": False}, S.LIMITED),
    (S.INCREASE, {"asr": True}, S.REDUCTION),
    (S.INCREASE, {}, S.NONE),
    (S.INCREASE, {"msr": True, "miss": True, "within": False}, S.LIMITED),
    (S.LIMITED, {"asr": True}, S.REDUCTION),
    (S.LIMITED, {"msr": True}, S.INCREASE),
    (S.LIMITED, {}, S.NONE),
    (S.LIMITED, {"within": False}, S.NONE),
    (S.LIMITED, {"miss": True, "within": False}, S.NONE),
    (S.REDUCTION, {"asr": True}, S.REDUCTION),
    (S.LIMITED, {"asr": True, "within": False}, S.LIMITED),
])
def test_every_transition(source: S, inputs: dict[str, bool], target: S) -> None:
    """Each row of the table (and staying put when no row matches) does what it says."""
    assert settle(source, **inputs).state is target


def test_every_row_is_reachable_by_the_parametrised_cases() -> None:
    """The cases above exercise every (source, target) pair the table contains."""
    pairs = {(r.source, r.target) for r in TRANSITIONS}
    covered = {(None, S.FAULT)} | {
        (S.FAULT, S.REDUCTION), (S.FAULT, S.INCREASE), (S.FAULT, S.NONE),
        (S.NONE, S.REDUCTION), (S.NONE, S.INCREASE),
        (S.REDUCTION, S.INCREASE), (S.REDUCTION, S.NONE), (S.REDUCTION, S.LIMITED),
        (S.INCREASE, S.REDUCTION), (S.INCREASE, S.NONE), (S.INCREASE, S.LIMITED),
        (S.LIMITED, S.REDUCTION), (S.LIMITED, S.INCREASE), (S.LIMITED, S.NONE)}
    assert pairs == covered


def test_limited_needs_the_miss_to_last_longer_than_the_debounce() -> None:
    """A miss shorter than LIMITED_ENTER_S does not flag LIMITED; a longer one does."""
    m = MachineState(S.REDUCTION, 0.0, 0.0)
    for _ in range(round(LIMITED_ENTER_S / DT) - 1):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=True, within=False)
        assert m.state is S.REDUCTION
    for _ in range(2):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=True, within=False)
    assert m.state is S.LIMITED


def test_a_broken_miss_restarts_the_debounce() -> None:
    """One cycle without a miss resets the timer: chatter never reaches LIMITED."""
    m = MachineState(S.REDUCTION, 0.0, 0.0)
    for i in range(50):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=i % 5 != 0, within=False)
    assert m.state is S.REDUCTION


def test_leaving_limited_needs_within_for_the_exit_time() -> None:
    """LIMITED is left only after LIMITED_EXIT_S within the tighter band (hysteresis)."""
    m = MachineState(S.LIMITED, 0.0, 0.0)
    for _ in range(round(LIMITED_EXIT_S / DT) - 1):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=False, within=True)
        assert m.state is S.LIMITED
    for _ in range(2):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=False, within=True)
    assert m.state is S.REDUCTION


def test_between_the_bands_limited_is_kept() -> None:
    """Neither missing nor within the tight band: LIMITED stays (hysteresis band)."""
    m = MachineState(S.LIMITED, 0.0, 0.0)
    for _ in range(100):
        m = step(m, DT, fault=False, asr=True, msr=False, miss=False, within=False)
    assert m.state is S.LIMITED


def test_limited_is_left_at_once_when_the_request_ends() -> None:
    """No request honoured any more: LIMITED goes to NONE in the same step, timers or not."""
    m = MachineState(S.LIMITED, 0.0, 0.0)
    m = step(m, DT, fault=False, asr=False, msr=False, miss=False, within=False)
    assert m.state is S.NONE


def test_only_intervening_states_lead_to_limited() -> None:
    """Every row into LIMITED starts from REDUCTION or INCREASE: LIMITED needs a request."""
    sources = {row.source for row in TRANSITIONS if row.target is S.LIMITED}
    assert sources == {S.REDUCTION, S.INCREASE}


inputs_strategy = st.fixed_dictionaries({
    "fault": st.booleans(), "asr": st.booleans(), "msr": st.booleans(),
    "miss": st.booleans(), "within": st.booleans(),
    "dt_s": st.sampled_from([0.0, 0.005, 0.01, 0.02, 0.15, 0.25]),
})


@given(st.sampled_from(list(S)), st.lists(inputs_strategy, max_size=60))
def test_property_limited_only_while_a_request_is_honoured(
        start: S, script: list[dict[str, object]]) -> None:
    """Whatever the miss and within inputs, a step without ASR or MSR never ends in LIMITED."""
    m = MachineState(start, 0.0, 0.0)
    for inputs in script:
        flags = {k: bool(v) for k, v in inputs.items() if k != "dt_s"}
        m = step(m, float(inputs["dt_s"]), **flags)  # type: ignore[arg-type]
        if m.state is S.LIMITED:
            assert flags["asr"] or flags["msr"]


@given(st.lists(st.tuples(st.booleans(), st.booleans()), max_size=60))
def test_property_no_request_never_limited(script: list[tuple[bool, bool]]) -> None:
    """With no request ever, a miss (such as a failing voltage check) never gives LIMITED."""
    m = INITIAL
    for fault, miss in script:
        m = step(m, DT, fault=fault, asr=False, msr=False, miss=miss, within=not miss)
        assert m.state in (S.NONE, S.FAULT)


def test_unchanged_step_returns_the_same_object() -> None:
    """A step that changes nothing allocates nothing."""
    m = MachineState(S.NONE, 0.0, 0.0)
    assert step(m, DT, fault=False, asr=False, msr=False, miss=False, within=False) is m


def test_markdown_rendering_matches_the_table() -> None:
    """Parsing the rendered Markdown gives back exactly the rows of TRANSITIONS."""
    rows = [line for line in render_markdown().splitlines() if re.match(r"\| \d+ \|", line)]
    assert len(rows) == len(TRANSITIONS)
    for line, row in zip(rows, TRANSITIONS, strict=True):
        cells = [c.strip() for c in line.strip("|").split("|")]
        _, source, when, target, why = cells
        assert source == ("any" if row.source is None else row.source.name)
        assert target == row.target.name
        assert why == row.why
        parsed: dict[str, bool] = {}
        for part in when.split(" and "):
            name = part.removeprefix("not ")
            assert name in GUARD_NAMES
            parsed[name] = not part.startswith("not ")
        assert Guard(**parsed) == row.guard


def test_rendering_names_the_thresholds() -> None:
    """The rendered table states the miss threshold and both debounce times."""
    text = render_markdown()
    assert f"{intervention.LIMITED_MISS_NM:g} Nm" in text
    assert f"{LIMITED_ENTER_S * 1e3:g} ms" in text
    assert f"{LIMITED_EXIT_S * 1e3:g} ms" in text
