"""Log event names, the mapping of core events, and the rate-limited event log."""

from __future__ import annotations

from typing import Any

import pytest

from gateway.core.events import CoreEvent, EventKind
from gateway.service import events as ev
from gateway.service.events import EventLog, TransitionFolder, describe_core_event
from gateway.service.logs import RateLimiter


class _Recorder:
    """Stands in for a structlog logger: records (level, event, fields)."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, str, dict[str, Any]]] = []

    def __getattr__(self, level: str) -> Any:
        def log(event: str, **kw: Any) -> None:
            self.calls.append((level, event, kw))
        return log


def test_event_names_are_unique_and_dotted() -> None:
    """Every stable event name is distinct and of the form area.what."""
    assert len(set(ev.ALL_EVENTS)) == len(ev.ALL_EVENTS)
    assert all(name.count(".") == 1 for name in ev.ALL_EVENTS)


def test_every_core_event_kind_has_a_stable_name() -> None:
    """No core event kind falls through to the generic core.* name."""
    for kind in EventKind:
        _, name, _ = describe_core_event(CoreEvent(kind, 1.0, "x"))
        assert name in ev.ALL_EVENTS, kind


def test_intervention_end_carries_peak_and_duration() -> None:
    """An ended ASR intervention is logged with its peak reduction (Nm) and duration (s)."""
    level, name, fields = describe_core_event(
        CoreEvent(EventKind.INTERVENTION_ENDED, 5.0, "asr", peak_nm=41.234, duration_s=0.8123))
    assert (level, name) == ("info", "intervention.end")
    assert fields["peak_reduction_nm"] == 41.23
    assert fields["duration_s"] == 0.812
    assert fields["intervention"] == "asr"


@pytest.mark.parametrize(("name", "field"), [
    ("asr", "peak_reduction_nm"), ("msr", "peak_increase_nm"), ("ysc", "peak_yaw_moment_nm")])
def test_each_kind_of_intervention_names_its_peak(name: str, field: str) -> None:
    """ASR's peak is a reduction, MSR's an increase, the yaw controller's a yaw moment."""
    _, _, fields = describe_core_event(
        CoreEvent(EventKind.INTERVENTION_ENDED, 5.0, name, peak_nm=4321.04, duration_s=0.5,
                  detail="braked FR"))
    peaks = {k for k in fields if k.startswith("peak_")}
    assert peaks == {field}
    assert fields[field] == 4321.04
    assert fields["detail"] == "braked FR"


def test_fault_events_name_the_fault_row() -> None:
    """fault.raised carries the fault-table row id and the detail."""
    level, name, fields = describe_core_event(
        CoreEvent(EventKind.FAULT_RAISED, 5.0, "vcu_lost", detail="VCU_Demand: timeout"))
    assert (level, name) == ("warning", "fault.raised")
    assert fields["fault"] == "vcu_lost"
    assert fields["detail"] == "VCU_Demand: timeout"


def test_repeated_event_is_limited_and_reports_the_count() -> None:
    """Within 1 s only the first is logged; the next one after it says how many were held."""
    rec = _Recorder()
    log = EventLog(rec, RateLimiter(1.0).allow)
    assert log.limited("warning", ev.RX_REJECTED, "160:CRC", 10.0, frame="ASR")
    for i in range(5):
        assert not log.limited("warning", ev.RX_REJECTED, "160:CRC", 10.1 + i * 0.1)
    assert log.limited("warning", ev.RX_REJECTED, "160:DLC", 10.6)  # another key
    assert log.limited("warning", ev.RX_REJECTED, "160:CRC", 11.05, frame="ASR")
    crc = [kw for _, name, kw in rec.calls if name == ev.RX_REJECTED and kw.get("frame")]
    assert crc == [{"frame": "ASR"}, {"frame": "ASR", "suppressed": 5}]


def test_folder_passes_a_burst_then_folds_into_one_event_per_interval() -> None:
    """3,000 transitions a second: four pass, then the latest comes out once a second."""
    folder = TransitionFolder(interval_s=1.0, burst=4)
    logged: list[tuple[object, int]] = []
    for i in range(6000):  # 2 s at 3 kHz
        logged += folder.offer("intervention.state", 10.0 + i / 3000, f"s{i}")
    logged += folder.due(12.5)
    assert logged[:4] == [("s0", 0), ("s1", 0), ("s2", 0), ("s3", 0)]
    assert len(logged) == 6  # the burst, then one folded event per second
    assert logged[-1] == ("s5999", logged[-1][1])  # the state that holds is the last word
    assert sum(n or 1 for _, n in logged) == 6000
    assert folder.due(20.0) == []  # nothing held any more


def test_folder_lets_occasional_changes_through_and_keys_apart() -> None:
    """Changes a second apart are never held; one flapping key does not hold another."""
    folder = TransitionFolder(interval_s=1.0, burst=4)
    for k in range(5):
        assert folder.offer("fault:vcu_lost", 100.0 + 1.5 * k, k) == [(k, 0)]
    for i in range(10):
        folder.offer("intervention:asr", 200.0 + i * 0.01, i)
    assert folder.offer("fault:esp_request_lost", 200.05, "x") == [("x", 0)]


def test_repeated_transitions_reach_the_log_folded() -> None:
    """EventLog plus folder: a folded event carries folded=N and its own fields."""
    rec = _Recorder()
    log = EventLog(rec, RateLimiter(1.0).allow)
    folder = TransitionFolder(interval_s=1.0, burst=1)
    for i in range(3):
        item = CoreEvent(EventKind.INTERVENTION_STATE_CHANGED, 5.0 + i * 0.1,
                         "REDUCTION" if i % 2 == 0 else "NONE")
        for passed, n in folder.offer(ev.fold_key(item), item.time_s, item):
            level, name, fields = describe_core_event(passed)
            log.emit(level, name, **fields, **({"folded": n} if n else {}))
    for passed, n in folder.due(6.5):
        level, name, fields = describe_core_event(passed)
        log.emit(level, name, folded=n, **fields)
    assert [(kw["name"], kw.get("folded")) for _, _, kw in rec.calls] == [
        ("REDUCTION", None), ("REDUCTION", 2)]


def test_start_and_end_of_an_intervention_fold_under_one_key() -> None:
    """intervention.start and .end of one kind share a key; faults key by their row."""
    start = CoreEvent(EventKind.INTERVENTION_STARTED, 1.0, "asr")
    end = CoreEvent(EventKind.INTERVENTION_ENDED, 1.1, "asr")
    assert ev.fold_key(start) == ev.fold_key(end) == "intervention:asr"
    raised = CoreEvent(EventKind.FAULT_RAISED, 1.0, "vcu_lost")
    assert ev.fold_key(raised) == "fault:vcu_lost"
    assert EventKind.MONITOR_TRIP not in ev.FOLDED_KINDS
