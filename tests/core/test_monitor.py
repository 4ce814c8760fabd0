"""Independent torque monitor: permissible torque, debounce, clamp, latch, escalation, mutations."""

from __future__ import annotations

import ast
import inspect

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gateway.config import AdaptationConfig, GatewayConfig
from gateway.core import monitor as monitor_module
from gateway.core.adaptation import AdaptationInputs, AdaptationParams, AdaptationState, adapt
from gateway.core.monitor import POWER_STAGE_OFF_AFTER_S, TorqueMonitor
from gateway.core.speed_torque_map import SpeedTorqueMap
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    GatewayState,
    InterventionState,
    VcuDemand,
)
from gateway.wire.percent import quantise_reference_nm
from tests.core.rig import CYCLE_S, NO_REQUEST, Rig, asr, msr

CFG = GatewayConfig()
AVAILABLE = CFG.model_copy(update={"adaptation": AdaptationConfig(reference="available")})
DIRECT = CFG.model_copy(update={"adaptation": AdaptationConfig(mode="direct")})
TOL = CFG.monitor.tolerance_nm
DEBOUNCE = CFG.monitor.debounce_s
# One INV_Status cycle plus the configured inverter response time.
ALLOWANCE_S = TorqueMonitor(CFG).response_allowance_s


def vcu(demand: float, direction: DriveDirection = DriveDirection.FORWARD) -> VcuDemand:
    """A VCU frame with this demand (Nm)."""
    return VcuDemand(direction, brake_pedal_pressed=False, driver_torque_demand_nm=demand,
                     accelerator_pedal_pct=40.0)


class Driver:
    """Steps one monitor at 10 ms with fixed inputs unless changed."""

    def __init__(self, cfg: GatewayConfig = CFG) -> None:
        self.m = TorqueMonitor(cfg)
        self.t = 0.0
        self.vcu: VcuDemand | None = vcu(150.0)
        self.vcu_valid = True
        self.request: AsrRequest | None = None
        self.speed = 2000.0

    def step(self, command: float, actual: float | None = None) -> float:
        """One 10 ms step with ``command`` (and ``actual``, default = command)."""
        self.t = round(self.t + CYCLE_S, 9)
        return self.m.step(self.t, CYCLE_S, vcu=self.vcu if self.vcu_valid else None,
                           request=self.request, speed_rpm=self.speed,
                           actual_nm=command if actual is None else actual,
                           command_nm=command)


def test_monitor_shares_no_code_with_the_adaptation_path() -> None:
    """The monitor module imports nothing from the adaptation path (nor any core module)."""
    tree = ast.parse(inspect.getsource(monitor_module))
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    imported |= {a.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                 for a in node.names}
    assert not any(name and name.startswith("gateway.core") for name in imported)


@pytest.mark.parametrize("speed", [0.0, 1234.0, 3670.0, 5250.0, 9999.0, 12000.0, 12500.0])
def test_own_reference_agrees_with_the_adaptation_path(speed: float) -> None:
    """The monitor's own map lookup gives the reference the gateway advertises."""
    env = SpeedTorqueMap(CFG.speed_torque_map).envelope(speed, 100.0, 1e9, reverse=False)
    assert TorqueMonitor(AVAILABLE).reference_nm(speed) == quantise_reference_nm(
        env.table_motoring_nm)


def test_fixed_reference() -> None:
    """With reference = fixed the monitor uses the configured torque."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(
        reference="fixed", fixed_reference_torque_nm=300.0)})
    assert TorqueMonitor(cfg).reference_nm(9000.0) == 300.0


def test_permissible_is_the_driver_demand_without_requests() -> None:
    """No ASR/MSR: the permissible torque is the driver demand."""
    d = Driver()
    d.step(150.0)
    assert d.m.permissible_nm == 150.0


def test_permissible_uses_fast_target_in_mimic_mode() -> None:
    """mimic: min(demand, fast) (the slow target may lag in the adaptation)."""
    d = Driver()
    d.request = asr(40.0, 10.0)
    d.step(100.0)
    assert d.m.permissible_nm == pytest.approx(104.0)


def test_permissible_uses_both_targets_in_direct_mode() -> None:
    """direct: min(demand, fast, slow)."""
    d = Driver(DIRECT)
    d.request = asr(40.0, 10.0)
    d.step(20.0)
    assert d.m.permissible_nm == pytest.approx(26.0)


def test_permissible_is_never_below_zero() -> None:
    """Regenerating less than the driver asks is not propulsion: 0 Nm is always permissible."""
    d = Driver()
    d.vcu = vcu(-80.0)
    d.step(0.0)
    assert d.m.permissible_nm == 0.0


def test_msr_allowance_and_its_fade() -> None:
    """MSR allows its torque, and after MSR the allowance falls at the recovery rate."""
    d = Driver()
    d.vcu = vcu(-80.0)
    d.request = msr(10.0)  # 26 Nm of 260, capped at 30
    d.step(26.0)
    assert d.m.permissible_nm == pytest.approx(26.0)
    d.request = None
    d.step(22.0)
    assert d.m.permissible_nm == pytest.approx(22.0)


def test_vcu_loss_lets_the_allowance_fall_at_the_vcu_rate() -> None:
    """VCU lost: the demand allowance falls toward 0 at vcu_loss_ramp_nm_per_s."""
    d = Driver()
    d.step(150.0)
    d.vcu_valid = False
    d.step(147.0)
    assert d.m.permissible_nm == pytest.approx(147.0)


def test_reverse_orientation() -> None:
    """In reverse the drive torque is negative: -100 Nm is within a -100 Nm demand."""
    d = Driver()
    d.vcu = vcu(-100.0, DriveDirection.REVERSE)
    for _ in range(10):
        assert d.step(-100.0) == -100.0
    assert not d.m.tripped
    for _ in range(10):
        d.step(-150.0)
    assert d.m.tripped


def test_direction_change_gives_the_actual_torque_the_response_allowance() -> None:
    """Regen just before selecting reverse is reverse drive torque, but only for a moment."""
    d = Driver()
    d.vcu = vcu(-20.0)
    d.step(-20.0)
    d.vcu = vcu(0.0, DriveDirection.REVERSE)
    for _ in range(round(ALLOWANCE_S / CYCLE_S)):
        d.step(0.0, actual=-20.0)
    assert not d.m.tripped
    for _ in range(4):
        d.step(0.0, actual=-20.0)  # still pushing backwards: now it counts
    assert d.m.tripped


def test_stale_actual_torque_is_not_judged() -> None:
    """Without a valid INV_Status (actual None) only the command is checked."""
    d = Driver()
    d.vcu = vcu(0.0)
    for _ in range(20):
        d.m.step(d.t, CYCLE_S, vcu=d.vcu, request=None, speed_rpm=0.0, actual_nm=None,
                 command_nm=0.0)
        d.t += CYCLE_S
    assert not d.m.tripped


def test_short_violation_does_not_trip() -> None:
    """A command above permissible + tolerance for no longer than the debounce is tolerated."""
    d = Driver()
    for _ in range(round(DEBOUNCE / CYCLE_S) + 1):
        d.step(150.0 + TOL + 5.0, actual=150.0)
    d.step(150.0)
    assert not d.m.tripped


def test_long_violation_trips_and_clamps() -> None:
    """Longer than the debounce: trip, clamp the command to the permissible (no tolerance)."""
    d = Driver()
    out = [d.step(200.0, actual=150.0) for _ in range(5)]
    assert d.m.tripped
    assert d.m.reason == "command"
    assert out[-1] == 150.0


def test_within_tolerance_never_trips() -> None:
    """A command just inside the tolerance never trips."""
    d = Driver()
    for _ in range(100):
        d.step(150.0 + TOL - 0.01)
    assert not d.m.tripped


def test_trip_is_latched() -> None:
    """After a trip the fault stays, however long everything is fine again."""
    d = Driver()
    for _ in range(5):
        d.step(200.0, actual=150.0)
    for _ in range(500):
        d.step(100.0)
    assert d.m.tripped


def test_clamp_rises_at_most_at_the_recovery_rate() -> None:
    """After a trip the clamp follows a rising permissible torque only as a ramp."""
    d = Driver()
    d.request = asr(20.0, 20.0)
    for _ in range(5):
        d.step(150.0, actual=52.0)
    assert d.m.tripped
    d.request = None
    out = [d.step(150.0, actual=52.0) for _ in range(3)]
    assert out == pytest.approx([56.0, 60.0, 64.0])


def test_actual_torque_gets_the_response_allowance() -> None:
    """An ASR cut that the inverter follows within the response allowance does not trip."""
    d = Driver()
    d.step(150.0)
    d.request = asr(20.0, 20.0)
    lag_steps = round(ALLOWANCE_S / CYCLE_S)
    for _ in range(lag_steps):
        d.step(52.0, actual=150.0)
    for _ in range(20):
        d.step(52.0)
    assert not d.m.tripped


def test_actual_torque_above_bound_trips() -> None:
    """An inverter that keeps producing more than permissible trips the monitor (reason actual)."""
    d = Driver()
    d.request = asr(20.0, 20.0)
    for _ in range(20):
        d.step(52.0, actual=150.0)
    assert d.m.tripped
    assert d.m.reason == "actual"


def test_escalation_switches_the_power_stage_off() -> None:
    """If the actual torque stays too high after the trip, the power stage goes off (latched)."""
    d = Driver()
    d.request = asr(20.0, 20.0)
    for _ in range(10):
        d.step(52.0, actual=150.0)
    powered_at_trip = not d.m.power_stage_off
    steps = round(POWER_STAGE_OFF_AFTER_S / CYCLE_S) + 2
    out = [d.step(52.0, actual=150.0) for _ in range(steps)]
    assert d.m.tripped
    assert powered_at_trip
    assert d.m.power_stage_off
    assert out[-1] == 0.0


def test_no_escalation_when_the_inverter_follows_the_clamp() -> None:
    """An inverter that follows the clamp after a command trip stays powered."""
    d = Driver()
    for _ in range(100):
        d.step(200.0, actual=150.0)
    assert d.m.tripped
    assert not d.m.power_stage_off


# ---------------------------------------------------------------- mutation tests


def _ignores_asr(p: AdaptationParams, x: AdaptationInputs, s: AdaptationState) -> AdaptationState:
    """Broken mapping: drops the ASR limit altogether."""
    return adapt(p, x._replace(asr_active=False), s)


def _doubles_targets(p: AdaptationParams, x: AdaptationInputs,
                     s: AdaptationState) -> AdaptationState:
    """Broken percent conversion: ASR targets twice what the ESP asked for."""
    return adapt(p, x._replace(fast_nm=2 * x.fast_nm, slow_nm=2 * x.slow_nm), s)


@pytest.mark.parametrize("broken", [_ignores_asr, _doubles_targets])
def test_mutation_monitor_trips_and_clamps(broken: object) -> None:
    """A broken mapping that misses the ASR limit is caught: trip, clamp, FAULT, event."""
    rig = Rig(adaptation_step=broken)  # type: ignore[arg-type]
    rig.start()
    rig.request = asr(20.0, 20.0)
    rig.run(0.1)
    out = rig.ticks[-1]
    assert ("monitor_trip", "command") in rig.events()
    assert out.faults.monitor_trip
    assert out.gateway_state is GatewayState.FAULT
    assert out.torque_feedback.intervention_state is InterventionState.FAULT
    assert out.inverter_command.torque_command_nm <= 52.0 + 1e-9
    # The clamp holds for as long as the broken mapping keeps asking for more.
    rig.run(0.5)
    assert max(rig.commands(len(rig.ticks) - 50)) <= 52.0 + 1e-9


def test_the_real_mapping_does_not_trip_in_the_same_scenario() -> None:
    """The same scenario with the real adaptation leaves the monitor quiet."""
    rig = Rig()
    rig.start()
    rig.request = asr(20.0, 20.0)
    out = rig.run(0.6)
    assert not out.faults.monitor_trip
    assert out.inverter_command.torque_command_nm == pytest.approx(52.0)


phases = st.fixed_dictionaries({
    "seconds": st.sampled_from([0.02, 0.05, 0.1, 0.3]),
    "demand": st.floats(min_value=-150.0, max_value=260.0),
    "speed": st.floats(min_value=0.0, max_value=11000.0),
    "derate": st.sampled_from([100.0, 80.0, 30.0]),
    "request": st.sampled_from(["none", "asr", "msr"]),
    "pct": st.floats(min_value=0.0, max_value=100.0),
    "slow_pct": st.floats(min_value=0.0, max_value=100.0),
    "vcu": st.booleans(), "inverter": st.booleans(), "esp": st.booleans(),
    "reverse": st.booleans(),
})


@settings(max_examples=40)
@given(st.sampled_from(["mimic", "direct"]), st.lists(phases, min_size=1, max_size=6))
def test_property_no_false_trip_with_the_real_mapping(mode: str,
                                                      script: list[dict[str, object]]) -> None:
    """Whatever the requests, demands, speeds and dropouts, the real path never trips it."""
    cfg = CFG.model_copy(update={"adaptation": AdaptationConfig(mode=mode)})  # type: ignore[arg-type]
    rig = Rig(cfg=cfg)
    rig.start()
    for phase in script:
        rig.demand_nm = float(phase["demand"])  # type: ignore[arg-type]
        rig.speed_rpm = float(phase["speed"])  # type: ignore[arg-type]
        rig.derate_pct = float(phase["derate"])  # type: ignore[arg-type]
        reverse = bool(phase["reverse"])
        rig.direction = DriveDirection.REVERSE if reverse else DriveDirection.FORWARD
        if reverse:
            rig.demand_nm, rig.speed_rpm = -rig.demand_nm, -rig.speed_rpm
        pct, slow = float(phase["pct"]), float(phase["slow_pct"])  # type: ignore[arg-type]
        rig.request = {"none": NO_REQUEST, "asr": asr(pct, slow),
                       "msr": msr(pct)}[str(phase["request"])]
        rig.send["ASR"] = bool(phase["esp"])
        rig.send["VCU_Demand"] = bool(phase["vcu"])
        rig.send["INV_Status"] = bool(phase["inverter"])
        rig.run(float(phase["seconds"]))  # type: ignore[arg-type]
        assert not rig.ticks[-1].faults.monitor_trip, rig.events()


# ------------------------------------------------------- recovery ceiling, lower bound


def test_permissible_follows_the_recovery_ramp_after_asr() -> None:
    """After ASR the permissible torque rises from the limit at the recovery rate."""
    d = Driver()
    d.vcu = vcu(200.0)
    d.request = asr(30.0, 30.0)  # 78 Nm of 260
    d.step(78.0)
    assert d.m.permissible_nm == pytest.approx(78.0)
    d.request = msr(0.0)  # the ESP ends ASR and asks for MSR 0 % in the same frame
    d.step(82.0)
    assert d.m.permissible_nm == pytest.approx(82.0)
    d.step(86.0)
    assert d.m.permissible_nm == pytest.approx(86.0)
    assert not d.m.tripped


def test_a_step_to_the_demand_after_asr_trips() -> None:
    """A command that jumps back to the demand when ASR ends is caught by the ramp bound."""
    d = Driver()
    d.vcu = vcu(200.0)
    d.request = asr(30.0, 30.0)
    d.step(78.0)
    d.request = msr(0.0)
    for _ in range(4):
        d.step(200.0, actual=78.0)
    assert d.m.tripped
    assert d.m.reason == "command"


def test_lowest_is_the_regen_demand() -> None:
    """No request: the most negative permissible torque is the driver's regen demand."""
    d = Driver()
    d.vcu = vcu(-80.0)
    d.step(-80.0)
    assert d.m.lowest_nm == -80.0
    d.vcu = vcu(50.0)
    d.step(50.0)
    assert d.m.lowest_nm == 0.0


def test_lowest_follows_a_negative_msr_floor_and_its_ramp() -> None:
    """MSR -20 Nm while the driver asks -80 Nm: regen beyond -20 Nm is excess, then it fades."""
    d = Driver()
    d.vcu = vcu(-80.0)
    d.request = msr(-20.0 / 260.0 * 100.0)
    d.step(-20.0)
    assert d.m.lowest_nm == pytest.approx(-20.0)
    d.request = None
    d.step(-24.0)
    assert d.m.lowest_nm == pytest.approx(-24.0)


def test_excess_regeneration_trips() -> None:
    """A command regenerating more than the driver asks for trips the monitor (regen)."""
    d = Driver()
    d.vcu = vcu(-30.0)
    for _ in range(5):
        d.step(-120.0, actual=-30.0)
    assert d.m.tripped
    assert d.m.reason == "command regen"
    # The clamp holds the command at the lowest permissible torque.
    assert d.step(-120.0, actual=-30.0) == pytest.approx(-30.0)


def test_inverter_regenerating_beyond_the_bound_trips_and_is_switched_off() -> None:
    """The actual torque stays far below the lowest bound: trip, then power stage off."""
    d = Driver()
    d.vcu = vcu(-30.0)
    steps = round((DEBOUNCE + POWER_STAGE_OFF_AFTER_S + ALLOWANCE_S) / CYCLE_S) + 4
    for _ in range(steps):
        d.step(-30.0, actual=-150.0)
    assert d.m.tripped
    assert d.m.reason == "actual regen"
    assert d.m.power_stage_off


# ------------------------------------------- the actual torque judged at its receive time


def _late(d: Driver, command: float, actual: float, rx: float) -> float:
    """One step whose INV_Status frame (with ``actual``) was received at ``rx``."""
    d.t = round(d.t + CYCLE_S, 9)
    return d.m.step(d.t, CYCLE_S, vcu=d.vcu, request=d.request, speed_rpm=d.speed,
                    actual_nm=actual, command_nm=command, actual_rx_s=rx)


def test_response_allowance_comes_from_the_status_cycle_and_the_config() -> None:
    """Allowance = INV_Status cycle time + monitor.inverter_response_time_s."""
    assert TorqueMonitor(CFG, 0.02).response_allowance_s == pytest.approx(
        0.02 + CFG.monitor.inverter_response_time_s)


def test_an_inverter_reporting_two_cycles_late_never_trips() -> None:
    """ASR cuts 150 -> 52 Nm; the inverter's torque follows two frames late."""
    d = Driver()
    d.step(150.0)
    d.request = asr(20.0, 20.0)
    history = [150.0, 150.0]
    for _ in range(50):
        history.append(52.0)
        d.step(52.0, actual=history[-3])
    assert not d.m.tripped


def test_status_frames_queued_70_ms_do_not_trip() -> None:
    """Frames that waited 70 ms before they were read are judged at their receive times."""
    d = Driver()
    d.step(150.0)
    d.request = asr(20.0, 20.0)
    cut_t = d.t + CYCLE_S
    # The inverter followed the cut one frame later, but its frames sat 70 ms in a queue:
    # at each step the core sees the frame received 70 ms ago.
    for _ in range(30):
        rx = round(d.t + CYCLE_S - 0.07, 9)
        actual = 150.0 if rx <= cut_t else 52.0
        _late(d, 52.0, actual, rx)
    assert not d.m.tripped


def test_a_burst_of_queued_bad_frames_is_not_a_lasting_violation() -> None:
    """Four violating frames received within 1.5 ms, read one per cycle: no trip.

    They span 30 ms of reading time but only 1.5 ms of the inverter's time: the debounce
    counts the time the violation was seen on the bus.
    """
    d = Driver()
    d.step(150.0)
    rx0 = d.t
    for k in range(4):
        _late(d, 150.0, 200.0, round(rx0 + 0.0005 * k, 9))
    for _ in range(5):
        d.step(150.0)
    assert not d.m.tripped


def test_an_inverter_staying_high_100_ms_trips_and_latches() -> None:
    """A real fault: the actual torque stays 100 Nm above the bound for 100 ms."""
    d = Driver()
    d.request = asr(20.0, 20.0)
    for _ in range(10):
        d.step(52.0, actual=150.0)
    assert d.m.tripped
    assert d.m.reason == "actual"
    d.request = None
    for _ in range(300):
        d.step(150.0)
    assert d.m.tripped  # latched until restart
