"""Intervention state reported to the ESP: one transition table, with debounce and hysteresis.

The table :data:`TRANSITIONS` is the whole state machine: rows are tried in order,
the first row whose source matches (``None`` = any state) and whose guard holds
gives the next state; no row matching keeps the state. The guards are booleans the
core computes each cycle:

- ``fault``: intervention impossible (inverter lost or faulty, monitor tripped,
  start-up before the inverter and VCU are valid, shutdown);
- ``asr`` / ``msr``: the ASR / MSR request is being honoured (the acknowledge);
- ``miss``: the motor misses the request being honoured: actual torque above the
  ASR limit (or below the MSR floor) by more than :data:`LIMITED_MISS_NM`. The torque
  alone decides: the voltage check (12) predicts a miss but is none itself, it stays
  the ``voltage_limited`` fault bit;
- ``within``: actual torque within :data:`LIMITED_MISS_NM` / 2 of the request
  (hysteresis: between the two neither timer runs).

``miss`` must hold for longer than :data:`LIMITED_ENTER_S` to enter ``LIMITED``
(debounce) and ``within`` for longer than :data:`LIMITED_EXIT_S` to leave it towards
the request in force. ``LIMITED`` means "the motor cannot follow the request", so it is
entered only from ``REDUCTION`` or ``INCREASE`` and left at once when no request is
honoured any more: without a request there is nothing to miss.
:func:`render_markdown` prints the same table for docs/core.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from gateway.wire.frames import InterventionState

# Half the torque monitor's default 10 Nm tolerance: a motor that misses an ASR limit
# by a little for long is reported as LIMITED well before the same miss, grown beyond
# the monitor's tolerance, would become a monitor fault; a few Nm is more than the
# inverter's torque estimate wanders at steady state.
LIMITED_MISS_NM: float = 5.0
# Longer than the inverter's torque response plus one frame each way (about 30 ms),
# so a normal step response to an ASR request does not flag LIMITED.
LIMITED_ENTER_S: float = 0.1
# Twice the entry time: the state does not chatter while the motor sits at its edge.
LIMITED_EXIT_S: float = 0.2

GUARD_NAMES: tuple[str, ...] = ("fault", "asr", "msr", "miss_long", "within_long")


class Guard(NamedTuple):
    """Condition of one row: each field True/False must match, None = don't care."""

    fault: bool | None = None
    asr: bool | None = None
    msr: bool | None = None
    miss_long: bool | None = None
    within_long: bool | None = None


@dataclass(frozen=True, slots=True)
class Transition:
    """One row: from ``source`` (None = any state) when ``guard`` holds, go to ``target``."""

    source: InterventionState | None
    guard: Guard
    target: InterventionState
    why: str


_S = InterventionState

TRANSITIONS: tuple[Transition, ...] = (
    Transition(None, Guard(fault=True), _S.FAULT, "intervention impossible"),
    Transition(_S.FAULT, Guard(fault=False, asr=True), _S.REDUCTION,
               "fault gone, ASR request pending"),
    Transition(_S.FAULT, Guard(fault=False, msr=True), _S.INCREASE,
               "fault gone, MSR request pending"),
    Transition(_S.FAULT, Guard(fault=False), _S.NONE, "fault gone"),
    Transition(_S.NONE, Guard(asr=True), _S.REDUCTION, "ASR request honoured"),
    Transition(_S.NONE, Guard(msr=True), _S.INCREASE, "MSR request honoured"),
    Transition(_S.REDUCTION, Guard(asr=False, msr=True), _S.INCREASE, "ASR ended, MSR begins"),
    Transition(_S.REDUCTION, Guard(asr=False), _S.NONE, "ASR request ended"),
    Transition(_S.REDUCTION, Guard(miss_long=True), _S.LIMITED,
               "motor stays above the ASR limit"),
    Transition(_S.INCREASE, Guard(asr=True), _S.REDUCTION, "MSR ended, ASR begins"),
    Transition(_S.INCREASE, Guard(msr=False), _S.NONE, "MSR request ended"),
    Transition(_S.INCREASE, Guard(miss_long=True), _S.LIMITED,
               "motor stays below the MSR torque"),
    Transition(_S.LIMITED, Guard(asr=True, within_long=True), _S.REDUCTION,
               "motor follows the ASR limit again"),
    Transition(_S.LIMITED, Guard(msr=True, within_long=True), _S.INCREASE,
               "motor follows the MSR torque again"),
    Transition(_S.LIMITED, Guard(asr=False, msr=False), _S.NONE,
               "request ended: nothing left to miss"),
)


_GUARD_BITS = 1 << len(GUARD_NAMES)  # every combination of the guard booleans


def _compile() -> dict[InterventionState, tuple[InterventionState, ...]]:
    """Per source state, the next state for each guard bit pattern (bit i = i-th Guard field).

    Each entry is what trying the rows in table order gives: the first row whose source
    and guard match, else the state itself. Built once, so a step is one lookup.
    """
    compiled: dict[InterventionState, tuple[InterventionState, ...]] = {}
    for state in InterventionState:
        rows = []
        for row in TRANSITIONS:
            if row.source is not None and row.source != state:
                continue
            mask = value = 0
            for i, wanted in enumerate(row.guard):
                if wanted is not None:
                    mask |= 1 << i
                    value |= int(wanted) << i
            rows.append((mask, value, row.target))
        compiled[state] = tuple(
            next((target for mask, value, target in rows if bits & mask == value), state)
            for bits in range(_GUARD_BITS))
    return compiled


_NEXT = _compile()


class MachineState(NamedTuple):
    """Intervention state with its debounce timers (s)."""

    state: InterventionState
    miss_s: float
    within_s: float


INITIAL = MachineState(InterventionState.FAULT, 0.0, 0.0)


def step(prev: MachineState, dt_s: float, *, fault: bool, asr: bool, msr: bool, miss: bool,
         within: bool) -> MachineState:
    """Advance the timers by ``dt_s`` (s) and take the first matching row of the table."""
    return advance(prev, dt_s, fault, asr, msr, miss, within)


def advance(prev: MachineState, dt_s: float, fault: bool, asr: bool,  # noqa: PLR0917
            msr: bool, miss: bool, within: bool) -> MachineState:
    """:func:`step` with positional guards, for the per-cycle path (keywords cost time)."""
    # The timers stop once past their threshold: an unchanged state needs no new tuple.
    miss_s = prev.miss_s
    miss_s = (miss_s + dt_s if miss_s <= LIMITED_ENTER_S else miss_s) if miss else 0.0
    within_s = prev.within_s
    within_s = (within_s + dt_s if within_s <= LIMITED_EXIT_S else within_s) if within else 0.0
    # Bit i is the i-th Guard field, as _compile() lays the patterns out.
    bits = (fault | (asr << 1) | (msr << 2) | ((miss_s > LIMITED_ENTER_S) << 3)
            | ((within_s > LIMITED_EXIT_S) << 4))
    state = _NEXT[prev.state][bits]
    if state is prev.state and miss_s == prev.miss_s and within_s == prev.within_s:
        return prev  # nothing changed: no new tuple
    return MachineState(state, miss_s, within_s)


def _guard_text(guard: Guard) -> str:
    parts = []
    for name, wanted in zip(GUARD_NAMES, guard, strict=True):
        if wanted is not None:
            parts.append(name if wanted else f"not {name}")
    return " and ".join(parts) if parts else "always"


def render_markdown() -> str:
    """Render the transition table as Markdown (what docs/core.md shows)."""
    lines = [
        "| # | From | When | To | Why |",
        "|---|------|------|----|-----|",
    ]
    for i, row in enumerate(TRANSITIONS, start=1):
        source = "any" if row.source is None else row.source.name
        lines.append(f"| {i} | {source} | {_guard_text(row.guard)} | {row.target.name} "
                     f"| {row.why} |")
    lines += [
        "",
        "Rows are tried in order; the first match wins; no match keeps the state.",
        ("`miss_long`: the motor misses the request being honoured (actual torque more "
         f"than {LIMITED_MISS_NM:g} Nm above the ASR limit or below the MSR torque) for "
         f"longer than {LIMITED_ENTER_S * 1e3:g} ms; it never holds without a request. "
         f"`within_long`: within {LIMITED_MISS_NM / 2:g} Nm for longer than "
         f"{LIMITED_EXIT_S * 1e3:g} ms."),
        "",
        ("LIMITED is decided from the torque alone and entered only from REDUCTION or "
         "INCREASE: a failing voltage check (12) sets the `voltage_limited` fault bit only, "
         "with or without a request."),
    ]
    return "\n".join(lines)
