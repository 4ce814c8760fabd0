"""The stall-aware checks of tests/service/harness.py fail where they should."""

from __future__ import annotations

import pytest

from gateway.wire.frames import GatewayDiagnostics, GatewayFaults, GatewayState
from tests.service.harness import (
    assert_faults_only_after_stalls,
    assert_no_unexplained_gaps,
    unexplained_gaps,
)


def _diag(**faults: bool) -> GatewayDiagnostics:
    state = GatewayState.NORMAL if not faults else GatewayState.FAULT
    return GatewayDiagnostics(state=state, faults=GatewayFaults(**faults),
                              cycle_time_max_ms=10.0, cycle_overruns=0, rx_error_count=0)


def test_a_timeout_fault_right_after_a_stall_passes() -> None:
    assert_faults_only_after_stalls(
        [(10.0, _diag()), (10.2, _diag(inverter_lost=True, inverter_invalid=True)),
         (10.3, _diag(vcu_lost=True, esp_request_lost=True))], [(10.05, 10.15)])


def test_a_timeout_fault_without_a_stall_fails() -> None:
    with pytest.raises(AssertionError, match="no stall before them"):
        assert_faults_only_after_stalls([(10.2, _diag(inverter_lost=True))], [])
    with pytest.raises(AssertionError, match="no stall before them"):  # too long after
        assert_faults_only_after_stalls([(11.0, _diag(inverter_lost=True))], [(10.0, 10.1)])


@pytest.mark.parametrize("fault", ["monitor_trip", "bus_error", "esp_request_invalid",
                                   "inverter_reported", "vcu_invalid"])
def test_a_fault_other_than_a_timeout_fails_even_after_a_stall(fault: str) -> None:
    with pytest.raises(AssertionError, match="fault bits"):
        assert_faults_only_after_stalls([(10.2, _diag(**{fault: True}))], [(10.0, 10.1)])


def test_gaps_are_excused_only_by_an_overlapping_stall() -> None:
    times = [0.00, 0.01, 0.02, 0.12, 0.13]  # a 100 ms gap
    assert unexplained_gaps(times, []) == [(0.02, 0.12)]
    assert unexplained_gaps(times, [(0.03, 0.11)]) == []
    assert unexplained_gaps(times, [(0.5, 0.6)]) == [(0.02, 0.12)]
    with pytest.raises(AssertionError):
        assert_no_unexplained_gaps(times, [])  # one gap, but longer than 50 ms
    assert_no_unexplained_gaps([0.0, 0.01, 0.05, 0.06], [])  # one short unseen gap
