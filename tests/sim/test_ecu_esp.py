"""The simulated ESP/ASR ECU: trigger, torque and brake requests, MSR, degraded state.

Also the conventions towards the gateway: fast <= slow, requests within the available
torque, FAULT and SNA mean no engine intervention, no wind-up while the motor does not
follow.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import pytest

from gateway.sim.ecus.esp import ESP_CYCLE_S, EspEcu, EspOutput, EspTuning
from gateway.sim.ecus.esp_supervision import DegradedReason
from gateway.sim.ecus.sensors import EspSensors
from gateway.sim.ecus.wheels import Quad
from gateway.sim.ecus.yaw_hook import YawInputs, YawIntervention
from gateway.sim.params import default_vehicle_params
from gateway.wire.codec import Codec, Receiver, Transmitter
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import AsrRequest, InterventionState, TorqueFeedback, TorqueLimits

REF_NM = 260.0


def sensors(fl: float, fr: float, rl: float, rr: float) -> EspSensors:
    return EspSensors(Quad(fl, fr, rl, rr), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def decoded(frame: TorqueFeedback | TorqueLimits) -> Decoded[TorqueFeedback | TorqueLimits]:
    name = "GW_TorqueFeedback" if isinstance(frame, TorqueFeedback) else "GW_TorqueLimits"
    return Decoded(name, 0, frame, 0, 0.0)


def feed(esp: EspEcu, *, ack: bool, driver_pct: float | None = 100.0,
         actual_pct: float | None = 100.0, msr_ack: bool = False,
         state: InterventionState = InterventionState.NONE, max_pct: float = 100.0,
         min_pct: float = -77.0) -> None:
    esp.receive(decoded(TorqueFeedback(ack, msr_ack, state, actual_pct, driver_pct)), 0.0)
    esp.receive(decoded(TorqueLimits(max_pct, min_pct, REF_NM)), 0.0)


def settle(esp: EspEcu, cycles: int = 12, **kw: float | bool) -> None:
    """Give the ESP fresh gateway frames for a while, wheels rolling together."""
    for i in range(cycles):
        feed(esp, ack=bool(kw.get("ack", False)))
        esp.cycle(i * ESP_CYCLE_S, sensors(20.0, 20.0, 20.0, 20.0))


def step(esp: EspEcu, s: EspSensors, *, ack: bool = True,
         **kw: float | bool | InterventionState | None) -> EspOutput:
    feed(esp, ack=ack, **kw)  # type: ignore[arg-type]
    return esp.cycle(0.0, s)


def asr_frame(out: EspOutput) -> AsrRequest:
    frame = out.frames[0]
    assert isinstance(frame, AsrRequest)
    return frame


def new_esp() -> EspEcu:
    esp = EspEcu(EspTuning.for_vehicle(default_vehicle_params()))
    settle(esp)
    return esp


def test_no_request_below_the_trigger_threshold() -> None:
    """Both drive wheels 5 km/h over the rear (below 5.5 km/h): no ASR, no brake."""
    esp = new_esp()
    out = step(esp, sensors(25.0, 25.0, 20.0, 20.0))
    assert not asr_frame(out).asr_request
    assert out.brake_pressure_bar == Quad(0.0, 0.0, 0.0, 0.0)


def test_both_wheels_spinning_request_torque_reduction_on_both_paths() -> None:
    """6 km/h over the rear on both sides: ASR with fast and slow targets below 100 %."""
    esp = new_esp()
    out = step(esp, sensors(26.0, 26.0, 20.0, 20.0))
    frame = asr_frame(out)
    assert frame.asr_request
    assert frame.torque_reduction_fast_pct < 100.0
    assert frame.torque_reduct_slow_pct < 100.0
    # The fast path reacts at once: below the slow path while the wheels spin.
    assert frame.torque_reduction_fast_pct < frame.torque_reduct_slow_pct
    assert out.brake_pressure_bar.fl == out.brake_pressure_bar.fr == 0.0


def test_reduction_deepens_while_the_wheels_keep_spinning() -> None:
    """The slip controller lowers the allowed torque cycle by cycle while slip persists."""
    esp = new_esp()
    for front in (22.0, 24.0, 26.0):  # spin-up: the trigger fires at the last step
        step(esp, sensors(front, front, 20.0, 20.0))
    targets = [asr_frame(step(esp, sensors(26.0, 26.0, 20.0, 20.0)))
               .torque_reduct_slow_pct for _ in range(10)]
    assert 0.0 < targets[-1] < targets[0]
    assert all(b <= a for a, b in itertools.pairwise(targets))


def test_one_wheel_spinning_is_braked_alone() -> None:
    """Only front right spins: brake pressure on FR only, no torque request."""
    esp = new_esp()
    outs = [step(esp, sensors(20.5, 30.0, 20.0, 20.0)) for _ in range(3)]
    out = outs[-1]
    assert outs[0].brake_pressure_bar.fr > 0.0  # the first spinning cycle brakes already
    assert out.brake_pressure_bar.fr > 0.0
    assert out.brake_pressure_bar.fl == 0.0
    assert out.brake_pressure_bar.rl == out.brake_pressure_bar.rr == 0.0
    assert not asr_frame(out).asr_request
    assert asr_frame(out).esp_intervention_active


def test_msr_when_the_drive_wheels_lock_under_regeneration() -> None:
    """Drive wheels 6 km/h slower than the rear while regenerating: MSR, no ASR."""
    esp = new_esp()
    out = step(esp, sensors(34.0, 34.0, 40.0, 40.0), driver_pct=-10.0, actual_pct=-20.0,
               msr_ack=True)
    frame = asr_frame(out)
    assert frame.msr_request
    assert not frame.asr_request
    assert -100.0 <= frame.msr_torque_pct <= 100.0


def test_no_msr_while_motoring() -> None:
    """The same wheel speeds with positive torque are not a lock under regeneration."""
    esp = new_esp()
    out = step(esp, sensors(34.0, 34.0, 40.0, 40.0), driver_pct=20.0, actual_pct=20.0)
    assert not asr_frame(out).msr_request


def test_missing_asr_ack_degrades_and_latches() -> None:
    """ASR requested and never acknowledged: degraded after 10 cycles, latched until reset."""
    esp = new_esp()
    spin = sensors(30.0, 30.0, 20.0, 20.0)
    outs = [step(esp, spin, ack=False) for _ in range(15)]
    assert asr_frame(outs[0]).asr_request
    assert outs[-1].status.degraded_reason is DegradedReason.ASR_ACK_MISSING
    assert not asr_frame(outs[-1]).asr_request
    assert asr_frame(outs[-1]).torque_reduction_fast_pct == 100.0
    assert esp.degraded
    # Acknowledges coming back do not clear it: a production ESP keeps it for the drive.
    later = [step(esp, spin, ack=True) for _ in range(20)]
    assert later[-1].status.degraded_reason is DegradedReason.ASR_ACK_MISSING
    esp.reset()
    settle(esp)
    assert not esp.degraded


def test_degraded_esp_still_balances_the_drive_wheels_with_the_brakes() -> None:
    """Without engine intervention a single spinning wheel is still braked."""
    esp = new_esp()
    for _ in range(15):
        step(esp, sensors(30.0, 30.0, 20.0, 20.0), ack=False)
    outs = [step(esp, sensors(20.5, 32.0, 20.0, 20.0), ack=False) for _ in range(5)]
    out = outs[-1]
    assert out.status.degraded_reason is DegradedReason.ASR_ACK_MISSING
    assert out.brake_pressure_bar.fr > 0.0
    assert out.brake_pressure_bar.fl == 0.0
    assert not asr_frame(out).asr_request


def test_lost_feedback_degrades_and_recovers() -> None:
    """No gateway frames for 6 cycles: feedback lost; ten fresh cycles bring it back."""
    esp = new_esp()
    outs = [esp.cycle(0.0, sensors(20.0, 20.0, 20.0, 20.0)) for _ in range(7)]
    assert outs[-1].status.degraded_reason is DegradedReason.FEEDBACK_LOST
    back = [step(esp, sensors(20.0, 20.0, 20.0, 20.0)) for _ in range(11)]
    assert back[-1].status.engine_intervention
    assert back[-1].status.degraded_reason is DegradedReason.NONE


def test_rejected_frames_do_not_refresh_the_feedback() -> None:
    """CRC-rejected gateway frames are counted and leave the counterpart lost."""
    esp = new_esp()
    bad = DecodeError("GW_TorqueFeedback", 0xA8, DecodeErrorKind.CRC, "CRC mismatch", 0.0)
    for _ in range(8):
        esp.receive(bad, 0.0)
        out = esp.cycle(0.0, sensors(20.0, 20.0, 20.0, 20.0))
    assert esp.rx_errors == 8
    assert out.status.degraded_reason is DegradedReason.FEEDBACK_LOST


def test_frames_encode_even_for_extreme_sensor_values() -> None:
    """Signal conditioning keeps every sent value inside the DBC ranges (the codec accepts)."""
    esp = new_esp()
    s = EspSensors(Quad(500.0, 0.0, 450.0, -3.0), 20.0, 40.0, -40.0, 1500.0, 5000.0, 900.0)
    out = step(esp, s)
    codec = Codec()
    tx, rx = Transmitter(codec), Receiver(codec)
    for frame in out.frames:
        result = rx.receive(tx.encode(frame))
        assert isinstance(result, Decoded), result


@dataclass
class BrakeRightRear:
    """A yaw controller that always brakes the rear right and caps the torque."""

    calls: int = 0

    def step(self, now_s: float, dt_s: float, inputs: YawInputs) -> YawIntervention:
        self.calls += 1
        assert dt_s == ESP_CYCLE_S
        return YawIntervention(Quad(0.0, 0.0, 0.0, 25.0), torque_limit_nm=50.0)


def test_yaw_controller_hook_merges_with_traction_control() -> None:
    """A plugged-in yaw controller's brake pressure and torque limit reach the outputs."""
    yaw = BrakeRightRear()
    esp = EspEcu(EspTuning.for_vehicle(default_vehicle_params()), yaw)
    settle(esp)
    out = step(esp, sensors(20.0, 20.0, 20.0, 20.0))
    assert yaw.calls > 0
    assert out.brake_pressure_bar.rr == 25.0
    frame = asr_frame(out)
    assert frame.asr_request
    assert frame.torque_reduction_fast_pct == pytest.approx(50.0 / REF_NM * 100.0)


# ---- conventions towards the gateway ---------------------------------------------------

SPIN = sensors(26.0, 26.0, 20.0, 20.0)  # both drive wheels 6 km/h over the rear: ASR
GRIP = sensors(20.3, 20.3, 20.0, 20.0)  # slip below the 8 % target: the torque recovers
LOCK = sensors(34.0, 34.0, 40.0, 40.0)  # both drive wheels 6 km/h under the rear: MSR
ROLL = sensors(40.0, 40.0, 40.0, 40.0)  # the locked wheels grip again


def test_fast_target_never_exceeds_slow_through_spin_and_recovery() -> None:
    """VW keeps ASR fast <= slow: also while the torque comes back after the spin."""
    esp = new_esp()
    frames = [asr_frame(step(esp, SPIN)) for _ in range(10)]
    frames += [asr_frame(step(esp, GRIP)) for _ in range(30)]
    active = [f for f in frames if f.asr_request]
    assert len(active) > 20  # the recovery is part of it
    slow = [f.torque_reduct_slow_pct for f in active]
    assert slow[-1] > min(slow)  # the torque did recover meanwhile
    for f in active:
        assert f.torque_reduction_fast_pct <= f.torque_reduct_slow_pct


def test_fault_state_means_brake_only_until_it_clears() -> None:
    """InterventionState FAULT: no torque requests, brakes still balance; not latched."""
    esp = new_esp()
    out = step(esp, SPIN, state=InterventionState.FAULT)
    assert not asr_frame(out).asr_request
    assert asr_frame(out).torque_reduction_fast_pct == 100.0
    assert out.status.degraded_reason is DegradedReason.GATEWAY_FAULT
    assert not out.status.engine_intervention
    one_wheel = [step(esp, sensors(20.5, 30.0, 20.0, 20.0), state=InterventionState.FAULT)
                 for _ in range(3)]
    assert one_wheel[-1].brake_pressure_bar.fr > 0.0  # brake-only traction control
    locked = step(esp, LOCK, driver_pct=-10.0, actual_pct=-20.0,
                  state=InterventionState.FAULT)
    assert not asr_frame(locked).msr_request
    back = step(esp, SPIN, state=InterventionState.NONE)
    assert back.status.degraded_reason is DegradedReason.NONE
    assert asr_frame(back).asr_request


@pytest.mark.parametrize(("actual_pct", "driver_pct"), [(None, 100.0), (100.0, None)])
def test_sna_torque_feedback_means_no_engine_intervention(actual_pct: float | None,
                                                           driver_pct: float | None) -> None:
    """An SNA actual or driver torque (None) leaves the ESP without engine intervention."""
    esp = new_esp()
    out = step(esp, SPIN, actual_pct=actual_pct, driver_pct=driver_pct)
    assert out.status.degraded_reason is DegradedReason.TORQUE_UNKNOWN
    assert not asr_frame(out).asr_request
    back = step(esp, SPIN)
    assert asr_frame(back).asr_request


def test_torque_targets_never_exceed_the_maximum_available() -> None:
    """MaxTorqueAvailPct 30 %: neither ASR target asks for more, from the first cycle on."""
    esp = new_esp()
    frames = [asr_frame(step(esp, SPIN, max_pct=30.0)) for _ in range(10)]
    frames += [asr_frame(step(esp, GRIP, max_pct=30.0)) for _ in range(30)]
    active = [f for f in frames if f.asr_request]
    assert active
    for f in active:
        assert f.torque_reduct_slow_pct <= 30.0
        assert f.torque_reduction_fast_pct <= 30.0


def test_msr_floor_is_a_partial_regen_limit_within_the_available_range() -> None:
    """The MSR floor may be negative, never below MinTorqueAvail or the driver's demand."""
    esp = new_esp()
    floors = []
    for _ in range(5):
        frame = asr_frame(step(esp, LOCK, driver_pct=-60.0, actual_pct=-60.0, msr_ack=True,
                               min_pct=-25.0))
        assert frame.msr_request
        floors.append(frame.msr_torque_pct)
    assert min(floors) < 0.0  # regeneration limited, not switched off
    assert all(f >= -25.0 for f in floors)
    esp = new_esp()
    frame = asr_frame(step(esp, LOCK, driver_pct=-10.0, actual_pct=-60.0, msr_ack=True))
    assert frame.msr_request
    assert frame.msr_torque_pct >= -10.0  # no more regeneration than the driver asks for


def test_msr_ends_without_a_hold_once_the_floor_reaches_the_driver_demand() -> None:
    """The wheels grip again: the floor falls steadily to the demand, then MSR ends."""
    esp = new_esp()
    driver_pct = -40.0
    for _ in range(3):
        assert asr_frame(step(esp, LOCK, driver_pct=driver_pct, actual_pct=driver_pct,
                              msr_ack=True)).msr_request
    floors = []
    for _ in range(200):
        frame = asr_frame(step(esp, ROLL, driver_pct=driver_pct, actual_pct=driver_pct,
                               msr_ack=True))
        if not frame.msr_request:
            break
        floors.append(frame.msr_torque_pct)
    else:
        pytest.fail("MSR never ended")
    assert all(b <= a for a, b in itertools.pairwise(floors))  # no restart at 0 Nm
    assert floors[-1] == pytest.approx(driver_pct, abs=0.5)  # it ended at the demand
    rate_pct = esp.tuning.traction.msr_recovery_rate_nm_per_s * ESP_CYCLE_S / REF_NM * 100
    # It went down at the recovery rate, no faster, and ended in the cycle it arrived.
    assert all(a - b <= rate_pct + 1e-6 for a, b in itertools.pairwise(floors))
    later = [asr_frame(step(esp, ROLL, driver_pct=driver_pct, actual_pct=driver_pct,
                            msr_ack=True)) for _ in range(5)]
    assert not any(f.msr_request for f in later)


@pytest.mark.parametrize(("state", "ack"), [(InterventionState.LIMITED, True),
                                            (InterventionState.REDUCTION, False)])
def test_torque_integral_holds_while_the_motor_does_not_follow(
        state: InterventionState, ack: bool) -> None:
    """LIMITED, or ASR not acknowledged: the slow target does not wind down any further."""
    esp = new_esp()
    first = asr_frame(step(esp, SPIN))
    assert first.asr_request
    held = [asr_frame(step(esp, SPIN, state=state, ack=ack)).torque_reduct_slow_pct
            for _ in range(8)]
    assert held == [held[0]] * len(held)
    following = [asr_frame(step(esp, SPIN, state=InterventionState.REDUCTION))
                 .torque_reduct_slow_pct for _ in range(8)]
    assert following[-1] < following[0]  # the same slip winds it down while it follows
