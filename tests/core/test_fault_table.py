"""Every row of the fault table, driven through GatewayCore: condition, reaction, recovery."""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Callable
from dataclasses import replace

import pytest

from gateway.config import GatewayConfig
from gateway.core import fault_table
from gateway.core.adaptation import AdaptationInputs, AdaptationParams, AdaptationState, adapt
from gateway.core.fault_table import FAULT_TABLE, FaultId, aggregate, render_markdown
from gateway.wire.decode_result import DecodeErrorKind
from gateway.wire.frames import (
    GatewayFaults,
    GatewayState,
    InterventionState,
    InverterMode,
    InverterState,
)
from tests.core.rig import CYCLE_S, NO_REQUEST, Rig, asr, decoded, rejected

CFG = GatewayConfig()
RISE_NM = CFG.adaptation.recovery_rate_nm_per_s * CYCLE_S  # 4 Nm per cycle
FALL_NM = CFG.supervision.vcu_loss_ramp_nm_per_s * CYCLE_S  # 3 Nm per cycle
N_GOOD = CFG.supervision.recovery_good_frames
EPS = 1e-9


def rises_at_most(values: list[float], step_nm: float) -> bool:
    """No value is more than ``step_nm`` above the one before."""
    return all(b - a <= step_nm + EPS for a, b in itertools.pairwise(values))


def falls_at_most(values: list[float], step_nm: float) -> bool:
    """No value is more than ``step_nm`` below the one before."""
    return all(a - b <= step_nm + EPS for a, b in itertools.pairwise(values))


def started(**kwargs: object) -> Rig:
    """A rig in steady driving (150 Nm at 2000 rpm unless told otherwise)."""
    rig = Rig(**kwargs)  # type: ignore[arg-type]
    out = rig.start()
    assert out.gateway_state is GatewayState.NORMAL
    assert rig.commands()[-1] == rig.commands()[-2]  # the start-up ramp has ended
    return rig


def check_esp_request_lost() -> None:
    rig = started(demand_nm=260.0)
    rig.request = asr(20.0, 20.0)
    out = rig.run(0.5)
    assert out.inverter_command.torque_command_nm == pytest.approx(52.0)
    last_frame_t = rig.t
    rig.send["ASR"] = False
    i = len(rig.ticks)
    rig.run(0.03)
    assert not rig.ticks[-1].faults.esp_request_lost  # 3 cycles: not yet stale
    rig.run(0.8)
    lost = [o for o in rig.ticks[i:] if o.faults.esp_request_lost]
    assert lost
    assert all(o.gateway_state is GatewayState.DEGRADED for o in lost)
    cmds = rig.commands(i)
    assert rises_at_most(cmds, RISE_NM)
    assert cmds[-1] == 260.0  # ramped all the way back to the demand
    # The ack says "executed": it holds while the last request is fresh, never after.
    acked = [o.diagnostics.time_s for o in rig.ticks[i:] if o.torque_feedback.asr_ack]
    assert acked
    assert all(not o.torque_feedback.asr_ack for o in lost)
    assert max(acked) - last_frame_t <= (CFG.supervision.esp_timeout_cycles + 0.5) * CYCLE_S
    assert rig.ticks[-1].torque_feedback.intervention_state is InterventionState.NONE
    # Recovery: N good frames in a row.
    rig.send["ASR"] = True
    rig.request = NO_REQUEST
    out = rig.run(CYCLE_S * (N_GOOD - 1))
    assert out.faults.esp_request_lost
    out = rig.run(CYCLE_S)
    assert not out.faults.esp_request_lost
    assert out.gateway_state is GatewayState.NORMAL


def check_esp_request_lost_clears_ack_while_torque_rises() -> None:
    rig = started()
    rig.request = asr(20.0, 20.0)  # 52 Nm, 98 Nm below the demand
    rig.run(0.3)
    rig.send["ASR"] = False
    i = len(rig.ticks)
    rig.run(0.3)
    # No ack is sent in any cycle in which the command exceeds the last request.
    rising = [o for o in rig.ticks[i:] if o.inverter_command.torque_command_nm > 52.0 + EPS]
    assert rising
    assert not any(o.torque_feedback.asr_ack for o in rising)
    assert all(o.torque_feedback.intervention_state is not InterventionState.REDUCTION
               for o in rising)


def check_esp_request_invalid() -> None:
    rig = started()
    rig.request = asr(20.0, 20.0)
    rig.run(0.2)
    rig.errors["ASR"] = DecodeErrorKind.SNA
    i = len(rig.ticks)
    rig.run(0.02)
    out = rig.ticks[-1]
    assert out.faults.esp_request_invalid
    assert not out.faults.esp_request_lost
    assert out.gateway_state is GatewayState.DEGRADED
    assert out.inverter_command.torque_command_nm == pytest.approx(52.0)  # last request holds
    rig.run(0.05)
    assert rig.ticks[-1].faults.esp_request_lost  # ... only until its freshness runs out
    assert rises_at_most(rig.commands(i), RISE_NM)
    del rig.errors["ASR"]
    rig.run(CYCLE_S * 20)
    assert rig.ticks[-2].faults.esp_request_invalid  # still in the window
    rig.run(CYCLE_S)
    assert not rig.ticks[-1].faults.esp_request_invalid
    assert rig.ticks[-1].gateway_state is GatewayState.NORMAL


def check_esp_request_invalid_both_requests() -> None:
    rig = started()
    rig.request = replace(asr(0.0, 0.0), msr_request=True)
    out = rig.run(0.02)
    assert out.faults.esp_request_invalid
    assert out.inverter_command.torque_command_nm == 150.0  # discarded, not applied


def check_vcu_lost() -> None:
    rig = started()
    rig.send["VCU_Demand"] = False
    i = len(rig.ticks)
    rig.run(0.06)
    out = rig.ticks[-1]
    assert out.faults.vcu_lost
    assert out.gateway_state is GatewayState.DEGRADED
    rig.run(0.6)
    cmds = rig.commands(i)
    assert falls_at_most(cmds, FALL_NM)
    assert cmds[-1] == 0.0
    # ASR is still honoured while the VCU is lost.
    rig.request = asr(50.0, 50.0)
    rig.run(0.05)
    assert rig.ticks[-1].torque_feedback.asr_ack
    rig.request = NO_REQUEST
    # Recovery: N frames, then the command rises at the recovery rate.
    rig.send["VCU_Demand"] = True
    j = len(rig.ticks)
    rig.run(CYCLE_S * N_GOOD)
    assert not rig.ticks[-1].faults.vcu_lost
    rig.run(0.6)
    cmds = rig.commands(j)
    assert rises_at_most(cmds, RISE_NM)
    assert cmds[-1] == 150.0


def check_vcu_invalid() -> None:
    rig = started()
    rig.errors["VCU_Demand"] = DecodeErrorKind.RANGE
    out = rig.run(0.02)
    assert out.faults.vcu_invalid
    assert out.gateway_state is GatewayState.DEGRADED
    assert out.diagnostics.driver_demand_nm == 150.0  # discarded; last value in force
    del rig.errors["VCU_Demand"]
    out = rig.run(CYCLE_S * 21)
    assert not out.faults.vcu_invalid


def check_inverter_lost() -> None:
    rig = started()
    rig.request = asr(80.0, 80.0)
    rig.run(0.1)
    rig.send["INV_Status"] = False
    i = len(rig.ticks)
    rig.run(0.06)
    out = rig.ticks[-1]
    assert out.faults.inverter_lost
    assert out.gateway_state is GatewayState.FAULT
    assert out.torque_feedback.intervention_state is InterventionState.FAULT
    assert not out.torque_feedback.asr_ack
    rig.run(0.6)
    cmds = rig.commands(i)
    assert falls_at_most(cmds, FALL_NM)
    out = rig.ticks[-1]
    assert out.inverter_command.torque_command_nm == 0.0
    assert out.inverter_command.mode is InverterMode.STANDBY
    assert not out.inverter_command.enable
    assert out.torque_limits.max_torque_avail_pct == 0.0
    rig.request = NO_REQUEST
    rig.send["INV_Status"] = True
    j = len(rig.ticks)
    rig.run(CYCLE_S * N_GOOD)
    assert rig.ticks[-1].inverter_command.enable
    rig.run(0.6)
    cmds = rig.commands(j)
    assert rises_at_most(cmds, RISE_NM)
    assert cmds[-1] == 150.0
    assert rig.ticks[-1].gateway_state is GatewayState.NORMAL


def check_inverter_reported() -> None:
    rig = started()
    rig.inverter_state = InverterState.FAULT
    i = len(rig.ticks)
    out = rig.run(CYCLE_S)
    assert out.faults.inverter_reported
    assert out.gateway_state is GatewayState.FAULT
    assert out.torque_feedback.intervention_state is InterventionState.FAULT
    rig.run(0.6)
    assert falls_at_most(rig.commands(i), FALL_NM)
    assert not rig.ticks[-1].inverter_command.enable
    rig.inverter_state = InverterState.READY
    rig.run(CYCLE_S * (N_GOOD - 1))
    assert rig.ticks[-1].faults.inverter_reported
    rig.run(CYCLE_S)
    assert not rig.ticks[-1].faults.inverter_reported


def check_inverter_invalid() -> None:
    rig = started()
    rig.errors["INV_Electrical"] = DecodeErrorKind.SNA
    out = rig.run(0.02)
    assert out.faults.inverter_invalid
    assert out.gateway_state is GatewayState.DEGRADED
    del rig.errors["INV_Electrical"]
    rig.errors["INV_Status"] = DecodeErrorKind.RANGE
    out = rig.run(0.02)
    assert out.faults.inverter_invalid
    del rig.errors["INV_Status"]
    out = rig.run(CYCLE_S * 21)
    assert not out.faults.inverter_invalid


def check_inverter_electrical_lost() -> None:
    rig = started(derate_pct=50.0)
    before = rig.ticks[-1].torque_limits.max_torque_avail_pct
    assert before == pytest.approx(50.0)
    rig.send["INV_Electrical"] = False
    rig.speed_rpm = 2500.0  # any speed change must not lift the held derating
    out = rig.run(0.1)
    assert out.faults.inverter_invalid
    assert out.gateway_state is GatewayState.DEGRADED
    assert out.torque_limits.max_torque_avail_pct == pytest.approx(50.0)
    assert math.isnan(out.diagnostics.voltage_available_v)  # the voltage check is skipped
    rig.send["INV_Electrical"] = True
    out = rig.run(CYCLE_S * N_GOOD)
    assert not out.faults.inverter_invalid


def _ignores_asr(p: AdaptationParams, x: AdaptationInputs, s: AdaptationState) -> AdaptationState:
    """A deliberately broken mapping: it drops the ASR limit."""
    return adapt(p, x._replace(asr_active=False), s)


def check_monitor_trip() -> None:
    rig = started(adaptation_step=_ignores_asr)
    rig.request = asr(20.0, 20.0)
    i = len(rig.ticks)
    rig.run(0.1)
    trips = [k for k, o in enumerate(rig.ticks[i:]) if o.faults.monitor_trip]
    assert trips
    out = rig.ticks[-1]
    assert out.gateway_state is GatewayState.FAULT
    assert out.torque_feedback.intervention_state is InterventionState.FAULT
    assert out.inverter_command.torque_command_nm <= 52.0 + EPS
    # Latched: still tripped after the request ended and everything is normal again.
    rig.request = NO_REQUEST
    out = rig.run(2.0)
    assert out.faults.monitor_trip
    assert out.gateway_state is GatewayState.FAULT
    assert rises_at_most(rig.commands(i + trips[0] + 1), RISE_NM)


def check_voltage_limited() -> None:
    rig = started()
    # 11,000 rpm on a 150 V link: the back-EMF (499 V) is out of reach of 0.577 * 150 V even
    # with the most field weakening the current circle leaves.
    rig.speed_rpm, rig.dc_voltage_v = 11000.0, 150.0
    out = rig.run(CYCLE_S)
    assert out.faults.voltage_limited
    assert out.gateway_state is GatewayState.NORMAL
    cmd = out.inverter_command
    assert cmd.id_command_a == pytest.approx(
        -math.sqrt(420.0**2 - cmd.iq_command_a**2), abs=1e-6)
    # No request: the diagnostic bit only, the ESP is not told LIMITED.
    out = rig.run(0.3)
    assert out.faults.voltage_limited
    assert out.torque_feedback.intervention_state is InterventionState.NONE
    # A request the motor follows: REDUCTION; the voltage check alone never gives LIMITED.
    rig.request = asr(20.0, 20.0)
    out = rig.run(0.3)
    assert out.faults.voltage_limited
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION
    # The motor's torque misses the 52 Nm limit by 8 Nm: LIMITED after the debounce.
    rig.actual_override_nm = 60.0
    out = rig.run(0.05)
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION
    out = rig.run(0.1)
    assert out.torque_feedback.intervention_state is InterventionState.LIMITED
    rig.actual_override_nm = None
    rig.speed_rpm, rig.dc_voltage_v = 2000.0, 400.0
    out = rig.run(CYCLE_S)
    assert not out.faults.voltage_limited
    out = rig.run(0.3)
    assert out.torque_feedback.intervention_state is InterventionState.REDUCTION
    rig.request = NO_REQUEST
    out = rig.run(CYCLE_S)
    assert out.torque_feedback.intervention_state is InterventionState.NONE


def check_e2e_error() -> None:
    rig = started()
    count = rig.ticks[-1].diagnostics.rx_error_count
    for _ in range(CFG.supervision.error_bound):
        assert rig.inject(rejected("ASR", DecodeErrorKind.CRC, rig.t)) is None
    out = rig.run(CYCLE_S)
    assert not out.faults.esp_request_lost
    assert out.diagnostics.rx_error_count == count + CFG.supervision.error_bound
    for kind in (DecodeErrorKind.COUNTER, DecodeErrorKind.REPEATED, DecodeErrorKind.DLC):
        rig.inject(rejected("ASR", kind, rig.t))
    out = rig.core.tick(rig.t)
    assert out.faults.esp_request_lost


def check_unknown_frame() -> None:
    rig = started()
    count = rig.ticks[-1].diagnostics.rx_error_count
    assert rig.inject(rejected(None, DecodeErrorKind.UNKNOWN_ID, rig.t)) is None
    out = rig.run(CYCLE_S)
    assert out.diagnostics.rx_error_count == count + 1
    assert out.gateway_state is GatewayState.NORMAL


def check_clock_backwards() -> None:
    rig = started()
    rig.request = asr(20.0, 20.0)
    rig.run(0.2)
    rig.request = NO_REQUEST  # ASR ends: the command ramps back up from 52 Nm
    rig.run(0.05)
    before = rig.ticks[-1].inverter_command.torque_command_nm
    assert 52.0 < before < 150.0
    out = rig.core.tick(rig.t - 5.0)
    assert out.inverter_command.torque_command_nm == before  # no time passed: no change
    assert [e.kind.value for e in out.events] == ["clock_backwards"]
    assert not rig.core.tick(rig.t - 5.0).events  # one event per episode
    out = rig.core.tick(math.nan)
    assert [e.kind.value for e in out.events] == ["clock_invalid"]
    # Later calls measure from the new value: the ramp continues without a step.
    rig.t -= 5.0
    i = len(rig.ticks)
    out = rig.run(0.5)
    cmds = rig.commands(i)
    assert rises_at_most([before, *cmds], RISE_NM)
    assert cmds[-1] == 150.0
    assert out.gateway_state is GatewayState.NORMAL


SCENARIOS: dict[FaultId, tuple[Callable[[], None], ...]] = {
    FaultId.ESP_REQUEST_LOST: (check_esp_request_lost,
                               check_esp_request_lost_clears_ack_while_torque_rises),
    FaultId.ESP_REQUEST_INVALID: (check_esp_request_invalid,
                                  check_esp_request_invalid_both_requests),
    FaultId.VCU_LOST: (check_vcu_lost,),
    FaultId.VCU_INVALID: (check_vcu_invalid,),
    FaultId.INVERTER_LOST: (check_inverter_lost,),
    FaultId.INVERTER_REPORTED: (check_inverter_reported,),
    FaultId.INVERTER_INVALID: (check_inverter_invalid,),
    FaultId.INVERTER_ELECTRICAL_LOST: (check_inverter_electrical_lost,),
    FaultId.MONITOR_TRIP: (check_monitor_trip,),
    FaultId.VOLTAGE_LIMITED: (check_voltage_limited,),
    FaultId.E2E_ERROR: (check_e2e_error,),
    FaultId.UNKNOWN_FRAME: (check_unknown_frame,),
    FaultId.CLOCK_BACKWARDS: (check_clock_backwards,),
}


@pytest.mark.parametrize("row", FAULT_TABLE, ids=[str(r.fault) for r in FAULT_TABLE])
def test_fault_table_row(row: fault_table.FaultRow) -> None:
    """Each row's condition leads to its reaction and its recovery, through GatewayCore."""
    for scenario in SCENARIOS[row.fault]:
        scenario()


def test_every_row_has_a_scenario() -> None:
    """No row of the table goes untested."""
    assert set(SCENARIOS) == {row.fault for row in FAULT_TABLE}


def test_every_flag_is_a_gateway_faults_field() -> None:
    """Each row's fault bit names a field of GatewayFaults (GW_Diagnostics)."""
    fields = set(GatewayFaults.__dataclass_fields__)
    assert {row.flag for row in FAULT_TABLE if row.flag is not None} <= fields


def test_aggregate_takes_the_most_severe_state_and_every_reaction() -> None:
    """VCU lost + inverter lost: FAULT, demand and drive ramp to zero, intervention impossible."""
    r = aggregate([FaultId.VCU_LOST, FaultId.INVERTER_LOST])
    assert r.gateway_state is GatewayState.FAULT
    assert r.demand_to_zero
    assert r.drive_to_zero
    assert not r.intervention_possible
    assert r.flags == {"vcu_lost", "inverter_lost"}


def test_aggregate_of_nothing_is_normal() -> None:
    """No active fault: NORMAL and every reaction off."""
    r = aggregate([])
    assert r.gateway_state is GatewayState.NORMAL
    assert r.honour_esp
    assert r.intervention_possible
    assert not (r.demand_to_zero)
    assert not (r.drive_to_zero)


def test_markdown_rendering_matches_the_table() -> None:
    """Every rendered row carries its row's id, texts, state and bit, in table order."""
    rows = [line for line in render_markdown().splitlines() if re.match(r"\| `", line)]
    assert len(rows) == len(FAULT_TABLE)
    for line, row in zip(rows, FAULT_TABLE, strict=True):
        cells = [c.strip().replace("\\|", "|")
                 for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])]
        assert cells == [f"`{row.fault}`", row.condition, row.reaction, row.recovery,
                         "-" if row.per_frame else row.gateway_state.name, row.flag or "-"]


def test_decoded_frames_of_other_messages_return_no_output() -> None:
    """INV_Electrical frames are recorded but give no output of their own."""
    rig = started()
    assert rig.inject(decoded("INV_Electrical", rig.frames()[3].frame)) is None  # type: ignore[union-attr]
