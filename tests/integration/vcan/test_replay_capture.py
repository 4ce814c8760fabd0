"""Replayed input and captured output: canplayer in, candump out, cantools to judge.

A candump ``-L`` log of the ESP's, the VCU's and the inverter's frames, recorded from the
simulation (``sim_log``: an MSR request, an ASR intervention and an inverter that falls
silent), is played onto vcan0 by ``canplayer`` while the service runs there and
``candump -L vcan0`` records the bus. The record is decoded with cantools from the DBC,
not with the project's codec, and checked for:

* E2E: every protected frame's CRC (``cantools.autosar.end_to_end``), and alive counters
  that step by one per frame of each message (nothing lost, nothing repeated);
* cycle times, as functional bounds: the cyclic frames come about every 10 ms and the
  diagnostics about every 100 ms over the whole playback;
* the command sequence: the intervention states, faults and torque commands the service
  sent are those an offline replay (``gateway.replay.run``) of the same input sends,
  each within :data:`LIVE_JITTER_S` of its time.
"""

from __future__ import annotations

import bisect
import itertools
import statistics
from pathlib import Path
from typing import Any

import can
import pytest

from gateway.config import GatewayConfig, load_config
from gateway.node import GatewayNode
from gateway.replay.run import open_log, replay
from lab.service_procs import start_gateway, write_gateway_config
from tests.integration.vcan.sim_log import write_log
from tests.integration.vcan.support import (
    VCAN0,
    Candump,
    Decoded,
    collapse,
    database,
    decode,
    e2e_data_ids,
    e2e_valid,
    frame_id,
    gateway_rx_ids,
    gateway_tx_ids,
    run_tool,
)

pytestmark = [pytest.mark.vcan, pytest.mark.slow]

COUNTER_MODULO = 16
# The live service's 10 ms grid has any phase to the frames (one cycle), it stamps a
# frame when it reads it, not when the kernel got it (its scheduling delay), and the
# cyclic frames sample a change up to a cycle later: ten cycles cover a UML guest on one
# CPU of a loaded machine; a quiet native kernel needs two or three.
LIVE_JITTER_S = 0.100
# The service ran with no partners before the playback (every partner lost) and an
# offline replay starts fresh: the two are compared once the first frames have settled.
SETTLE_S = 0.5
# After a stall the faults it caused take this long to clear (the fault table's
# recovery: a few cycles of valid frames, then the state machine's hold; 0.18 s in the
# offline replay of the log's inverter silence).
RECOVERY_S = 0.3
MIN_JUDGED_SHARE = 0.5  # of the playback, after the stalls are left out
CYCLE_S = 0.010  # GW_TorqueFeedback, GW_TorqueLimits (DBC GenMsgCycleTime)
DIAG_CYCLE_S = 0.100  # GW_Diagnostics
CYCLE_TOLERANCE = 0.1  # of the median period; and of the frame count over the playback
# The share of the playback's cycles that must go out at least: a loaded machine that
# stalls the guest for 100 ms and more skips cycles (counted in CycleOverruns); a stuck
# cyclic task would send none.
MIN_CYCLE_SHARE = 0.5
FAULT_SIGNALS = [s.name for s in database().get_message_by_name("GW_Diagnostics").signals
                 if s.name.startswith("Fault_")]
PLAYER_TIMEOUT_S = 120.0
PLAYBACK_ATTEMPTS = 3
TORQUE_RESOLUTION_NM = 0.25  # GW_InverterCommand.TorqueCommand's DBC scale


class _Sent:
    """Offline replay sink: what the node sent, with its log time."""

    def __init__(self) -> None:
        self.sent: list[can.Message] = []

    def on_cycle(self, *args: object) -> None:
        del args

    def on_event(self, event: object) -> None:
        del event

    def on_sent(self, now_s: float, msg: can.Message) -> None:
        self.sent.append(can.Message(timestamp=now_s, arbitration_id=msg.arbitration_id,
                                     data=msg.data, is_extended_id=False))


def _series(frames: list[Decoded], name: str, key: list[str]) -> list[tuple[float, Any]]:
    """(time s, values of the ``key`` signals) of every frame ``name``, in time order."""
    return sorted((f.t_s, tuple(f.signals[k] for k in key)) for f in frames if f.name == name)


def _near(series: list[tuple[float, Any]], t_s: float, within_s: float) -> list[Any]:
    """The values ``series`` had from ``within_s`` before ``t_s`` to ``within_s`` after."""
    times = [t for t, _ in series]
    lo = max(bisect.bisect_right(times, t_s - within_s) - 1, 0)
    hi = bisect.bisect_right(times, t_s + within_s)
    return [v for _, v in series[lo:hi]]


def _merged(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Overlapping (start, end) spans, in time order, joined into one each."""
    out: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _stalls(messages: list[can.Message], cfg: GatewayConfig) -> tuple[
        float, float, list[tuple[float, float]], float]:
    """The judged stretch (t0, t1), the machine's stalls in it and their length (s).

    The recorded log has an ASR frame every 10 ms (canplayer sends every stream in log
    order, so a stall of canplayer shows in each). Where the bus carried none for as
    long as the shortest receive timeout, the machine stalled canplayer, and the
    service with it: the offline replay's cycles run through the gap and time the
    partner out; the service's cycles were skipped while it stalled, and the frames are
    there when it runs again. Those stretches, and the recovery after them, are not
    judged: they test the machine, not the service.
    """
    inputs = [float(m.timestamp) for m in messages if m.arbitration_id in gateway_rx_ids()]
    t0, t1 = inputs[0] + SETTLE_S, inputs[-1]
    sup = cfg.supervision
    # A partner is lost after its timeout cycles plus half a cycle without a frame.
    gap_s = CYCLE_S * (min(sup.esp_timeout_cycles, sup.vcu_timeout_cycles,
                           sup.inverter_timeout_cycles) + 0.5)
    asr = [float(m.timestamp) for m in messages if m.arbitration_id == frame_id("ASR")]
    stalls = _merged([(a, b + RECOVERY_S) for a, b in itertools.pairwise(asr)
                      if b - a >= gap_s])
    stalled_s = sum(min(b, t1) - max(a, t0) for a, b in stalls if b > t0 and a < t1)
    return t0, t1, stalls, stalled_s


@pytest.fixture(scope="module")
def played(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[can.Message], Path, Path]:
    """Play the simulated log onto vcan0 with the service running; the candump record."""
    tmp = tmp_path_factory.mktemp("replay")
    config = write_gateway_config(tmp / "gateway.toml", VCAN0)
    cfg = load_config(config)
    log = write_log(tmp / "input.log", cfg)
    # A playback the machine stalled for most of its length judges nothing: it is played
    # again, a few times at most (the test of the comparison then fails and says so).
    for attempt in range(PLAYBACK_ATTEMPTS):
        service = start_gateway(config)
        try:
            with Candump(tmp / f"capture-{attempt}.log") as dump:
                run_tool("canplayer", "-I", str(log), timeout_s=PLAYER_TIMEOUT_S)
                # The frames the last input caused are out within a cycle or two.
                service.wait_event("gateway.ready", 1.0)
            messages = dump.messages()
        finally:
            code = service.stop()
        assert code == 0, service.log_text()
        t0, t1, _, stalled_s = _stalls(messages, cfg)
        if stalled_s <= (1 - MIN_JUDGED_SHARE) * (t1 - t0):
            break
    return messages, log, config


def test_the_capture_is_e2e_protected_and_counters_step_by_one(
        played: tuple[list[can.Message], Path, Path]) -> None:
    """Every protected frame passes cantools' profile-2 check; its counter steps by 1."""
    messages, _, _ = played
    frames = decode(messages, gateway_tx_ids())
    assert {f.name for f in frames} >= {"GW_InverterCommand", "GW_TorqueFeedback",
                                        "GW_TorqueLimits", "GW_Diagnostics"}
    db = database()
    checked = 0
    for name in sorted({f.name for f in frames}):
        mine = [f for f in frames if f.name == name]
        if e2e_data_ids(db.get_message_by_name(name)) is None:
            continue  # GW_Diagnostics: a rolling counter without E2E, gaps allowed
        checked += 1
        bad = [f.data.hex() for f in mine if not e2e_valid(name, f.data)]
        assert not bad, f"{name}: {len(bad)} of {len(mine)} fail E2E: {bad[:3]}"
        counter = f"{name}_Counter"
        steps = {(b.signals[counter] - a.signals[counter]) % COUNTER_MODULO
                 for a, b in itertools.pairwise(mine)}
        assert steps == {1}, (name, steps)
    assert checked >= 3  # command, feedback and limits at least


def test_cycle_times_hold_over_the_playback(
        played: tuple[list[can.Message], Path, Path]) -> None:
    """The cyclic frames every 10 ms and the diagnostics every 100 ms, as functional bounds.

    The median period is the DBC's cycle time; the count over the playback is at most one
    per cycle and at least :data:`MIN_CYCLE_SHARE` of them.
    """
    messages, _, _ = played
    inputs = [m for m in messages if m.arbitration_id == frame_id("ASR")]
    t0, t1 = float(inputs[0].timestamp), float(inputs[-1].timestamp)
    frames = [f for f in decode(messages, gateway_tx_ids()) if t0 <= f.t_s <= t1]
    for name, period in (("GW_TorqueFeedback", CYCLE_S), ("GW_TorqueLimits", CYCLE_S),
                         ("GW_Diagnostics", DIAG_CYCLE_S)):
        times = [f.t_s for f in frames if f.name == name]
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert abs(statistics.median(gaps) - period) <= CYCLE_TOLERANCE * period, name
        # Absolute deadlines: a late cycle never makes up the ones a stall swallowed, so
        # there is never more than one frame per period; a stalled machine gets fewer.
        expected = (t1 - t0) / period
        assert len(times) <= (1 + CYCLE_TOLERANCE) * expected + 1, (name, len(times))
        assert len(times) >= MIN_CYCLE_SHARE * expected, (name, len(times), expected)
    commands = [f for f in frames if f.name == "GW_InverterCommand"]
    feedback = [f for f in frames if f.name == "GW_TorqueFeedback"]
    assert len(commands) >= len(feedback)  # every cycle, and on the event path besides


# The offline replay's input is the bus as candump recorded it, so a late canplayer is in
# both. What the machine's stalls still make differ (a partner timed out offline while the
# stalled service skipped those cycles) is left out and bounded (see the docstring).
def test_the_command_sequence_matches_an_offline_replay(
        played: tuple[list[can.Message], Path, Path]) -> None:
    """What the service sent live is what an offline replay of the same input sends.

    The input is the one on the bus: the frames canplayer put on vcan0 as candump
    recorded them, with their bus times, so that a late canplayer (a burst after a stall
    of the machine) is in both. Each live intervention state, fault set and torque
    command must be one the offline replay had within :data:`LIVE_JITTER_S` of that
    time (the diagnostics: plus their own 100 ms period). Stretches where the bus shows
    that the machine stalled the playback for a receive timeout or longer are left out
    (at most half of the playback may be).
    """
    messages, log, config = played
    cfg = load_config(config)
    sink = _Sent()
    replay(GatewayNode(cfg), iter(messages), sink)
    offline = decode(sink.sent, gateway_tx_ids())
    live = decode(messages, gateway_tx_ids())
    t0, t1, stalls, stalled_s = _stalls(messages, cfg)
    assert stalled_s <= (1 - MIN_JUDGED_SHARE) * (t1 - t0), (
        f"the machine stalled the playback for {stalled_s:.2f} s of {t1 - t0:.2f} s: "
        f"{[(round(a - t0, 3), round(b - a, 3)) for a, b in stalls]}")
    # Each fault bit on its own: two faults raised or cleared by the same stall may be
    # sampled by a diagnostics frame one before the other.
    checks = [("GW_TorqueFeedback", ["InterventionState", "ASR_Ack", "MSR_Ack"], 0.0),
              ("GW_InverterCommand", ["InverterMode", "InverterEnable"], 0.0)]
    checks += [("GW_Diagnostics", [fault], DIAG_CYCLE_S) for fault in FAULT_SIGNALS]
    for name, key, extra_s in checks:
        want = _series(offline, name, key)
        judged = [(t, v) for t, v in _series(live, name, key) if t0 <= t <= t1
                  and not any(a <= t <= b for a, b in stalls)]
        assert judged, name
        off = [(round(t - t0, 3), v, sorted(set(_near(want, t, LIVE_JITTER_S + extra_s))))
               for t, v in judged if v not in _near(want, t, LIVE_JITTER_S + extra_s)]
        assert not off, f"{name} {key}: {len(off)} of {len(judged)} unlike offline: {off[:5]}"
    # The torque command is a number that moves on ramps whose steps follow the cycle
    # times: live, it lies within what the offline replay commanded over the jitter
    # window around the same time, give or take the largest step the offline command
    # took in that window (one cycle of its ramp) and the DBC resolution.
    want = _series(offline, "GW_InverterCommand", ["TorqueCommand"])
    judged = [(t, v[0]) for t, v in _series(live, "GW_InverterCommand", ["TorqueCommand"])
              if t0 <= t <= t1 and not any(a <= t <= b for a, b in stalls)]
    off_torque = []
    for t, torque in judged:
        near = [v[0] for v in _near(want, t, LIVE_JITTER_S)]
        step = max((abs(b - a) for a, b in itertools.pairwise(near)), default=0.0)
        slack = step + TORQUE_RESOLUTION_NM
        if not min(near) - slack <= torque <= max(near) + slack:
            off_torque.append((round(t - t0, 3), torque, min(near), max(near)))
    assert not off_torque, f"{len(off_torque)} of {len(judged)} commands: {off_torque[:5]}"

    # The recorded log itself holds what the test is about, replayed offline.
    sink = _Sent()
    replay(GatewayNode(cfg), open_log(log), sink)
    recorded = decode(sink.sent, gateway_tx_ids())
    states = collapse([int(f.signals["InterventionState"]) for f in recorded
                       if f.name == "GW_TorqueFeedback"])
    assert {1, 2} <= set(states)  # a reduction (ASR) and an increase (MSR)
    log_t0 = min(f.t_s for f in recorded)  # the node's first send: its first cycle
    faults = {k for f in recorded if f.name == "GW_Diagnostics" and f.t_s > log_t0 + SETTLE_S
              for k in FAULT_SIGNALS if f.signals[k]}
    assert "Fault_InverterLost" in faults  # the partner timeout
