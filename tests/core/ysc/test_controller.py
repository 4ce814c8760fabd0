"""The generic YSC: activation hysteresis on a virtual clock, torque ceiling, braking, reset."""

from __future__ import annotations

import math
import random

import pytest
from pydantic import ValidationError

from gateway.config.ysc_models import YscActivationConfig, YscConfig, YscEstimatorConfig
from gateway.core.ysc.controller import YawStabilityController, YscMeasurements, YscOutput
from gateway.core.ysc.gains import GainTable, design_hash
from gateway.core.ysc.lower import NO_BRAKING, Wheel, wheel_loads_n, yaw_moment_sign
from gateway.core.ysc.reference import side_slip_limit_rad

CFG = YscConfig()
ACT = CFG.activation
DT = 0.01  # s: the gateway's cycle
# Plausible stabilising gains (Nm/rad, Nm s/rad): k_r > 0 on r_nom - r pushes r toward r_nom.
GAINS = GainTable("0" * 64, (5.0, 45.0), (-1.0e4, -1.5e4), (2.0e4, 3.0e4))
BETA_LIMIT = side_slip_limit_rad(CFG.road_friction)
# Yaw-rate errors (rad/s) relative to the configured thresholds: above on, between off
# and on, below off.
ABOVE_ON = 1.5 * ACT.yaw_rate_error_on_radps
BETWEEN = 0.5 * (ACT.yaw_rate_error_on_radps + ACT.yaw_rate_error_off_radps)
BELOW_OFF = 0.5 * ACT.yaw_rate_error_off_radps


def meas(r: float = 0.0, *, v: float = 20.0, swa_deg: float = 0.0, ay: float | None = None,
         ax: float = 0.0) -> YscMeasurements:
    """A sample; a_y defaults to V r, the steady value of a car that does not slide."""
    return YscMeasurements(speed_mps=v, yaw_rate_radps=r,
                           lat_accel_mps2=v * r if ay is None else ay, long_accel_mps2=ax,
                           steering_wheel_angle_deg=swa_deg)


def run(ctl: YawStabilityController, m: YscMeasurements, steps: int,
        driver: float | None = 100.0) -> list[YscOutput]:
    return [ctl.step(DT, m, driver) for _ in range(steps)]


def test_activation_hysteresis_on_a_virtual_clock() -> None:
    """Straight ahead (r_nom = 0) at 20 m/s, the yaw rate error stepped through the thresholds."""
    ctl = YawStabilityController(CFG, GAINS)
    assert not any(o.active for o in run(ctl, meas(0.0), 20))
    # below the on threshold: nothing starts
    assert not any(o.active for o in run(ctl, meas(BETWEEN), 100))
    # above it: on at once
    assert ctl.step(DT, meas(ABOVE_ON), 100.0).active
    # between off and on: stays on, however long
    between = run(ctl, meas(BETWEEN), 200)
    assert all(o.active for o in between)
    assert all(abs(o.beta_est_rad) < ACT.side_slip_off_fraction_of_limit * BETA_LIMIT
               for o in between)  # the yaw rate alone decides here
    # below off: on for the hold time (0.3 s), then off
    quiet = run(ctl, meas(BELOW_OFF), 40)
    assert all(o.active for o in quiet[:28])  # 0.28 s
    assert not any(o.active for o in quiet[32:])  # from 0.33 s
    # back between the thresholds: stays off
    assert not any(o.active for o in run(ctl, meas(BETWEEN), 100))


def test_an_error_back_above_off_restarts_the_hold_time() -> None:
    ctl = YawStabilityController(CFG, GAINS)
    ctl.step(DT, meas(ABOVE_ON), 100.0)
    run(ctl, meas(BELOW_OFF), 20)  # 0.2 s quiet
    run(ctl, meas(BETWEEN), 1)  # not quiet: the hold starts again
    quiet = run(ctl, meas(BELOW_OFF), 45)
    assert all(o.active for o in quiet[:28])
    assert not quiet[-1].active


def test_side_slip_alone_activates() -> None:
    """A slide the yaw rate does not show: a_y far below what the steering and r imply."""
    ctl = YawStabilityController(CFG, GAINS)
    # r matches r_nom of 2 deg road-wheel angle; a_y says the tyres are 18 m/s^2 short
    delta = math.radians(2.0)
    probe = ctl.step(DT, meas(0.0, swa_deg=math.degrees(delta) * 16.0), 100.0)
    r = probe.r_nom_radps
    ctl.reset()
    outs = run(ctl, meas(r, swa_deg=math.degrees(delta) * 16.0, ay=20.0 * r - 18.0), 30)
    assert abs(outs[-1].r_nom_radps - r) < ACT.yaw_rate_error_off_radps
    assert abs(outs[-1].beta_est_rad) > ACT.side_slip_on_fraction_of_limit * BETA_LIMIT
    assert outs[-1].active


def test_speed_gates_the_activation() -> None:
    """Nothing starts below 5 m/s; an intervention in progress continues to 3 m/s."""
    ctl = YawStabilityController(CFG, GAINS)
    assert not any(o.active for o in run(ctl, meas(0.3, v=4.5), 50))
    assert ctl.step(DT, meas(0.3, v=6.0), 100.0).active
    assert all(o.active for o in run(ctl, meas(0.3, v=3.5), 50))
    assert not ctl.step(DT, meas(0.3, v=2.9), 100.0).active
    assert not any(o.active for o in run(ctl, meas(0.3, v=4.5), 50))


def test_no_braking_and_no_ceiling_while_inactive() -> None:
    ctl = YawStabilityController(CFG, GAINS)
    rng = random.Random(3)
    seen_inactive = 0
    for _ in range(3000):
        m = meas(rng.uniform(-0.3, 0.3), v=rng.uniform(0.0, 40.0),
                 swa_deg=rng.uniform(-90.0, 90.0), ay=rng.uniform(-9.0, 9.0))
        out = ctl.step(DT, m, rng.uniform(-100.0, 300.0))
        if not out.active:
            seen_inactive += 1
            assert out.brake_torque_nm == NO_BRAKING
            assert out.torque_limit_nm is None
            assert out.case is None
            assert out.wheel is None
    assert seen_inactive > 100


def test_torque_ceiling_never_above_the_driver_torque() -> None:
    ctl = YawStabilityController(CFG, GAINS)
    rng = random.Random(4)
    seen_reduced = 0
    for _ in range(5000):
        m = meas(rng.uniform(-0.5, 0.5), v=rng.uniform(5.0, 40.0),
                 swa_deg=rng.uniform(-90.0, 90.0), ay=rng.uniform(-9.0, 9.0))
        driver = rng.choice([None, rng.uniform(-150.0, 300.0)])
        out = ctl.step(DT, m, driver)
        if out.torque_limit_nm is None:
            continue
        assert out.active
        if driver is None:
            assert out.torque_limit_nm == 0.0
            continue
        assert out.torque_limit_nm <= driver
        if driver >= 0.0:
            assert out.torque_limit_nm >= 0.0
            seen_reduced += out.torque_limit_nm < driver
    assert seen_reduced > 100


_ON, _CUT = ACT.yaw_rate_error_on_radps, ACT.yaw_rate_error_full_cut_radps


@pytest.mark.parametrize(("error", "factor"), [
    (_ON, 1.0), (0.5 * (_ON + _CUT), 0.5), (_CUT, 0.0), (2.0 * _CUT, 0.0)])
def test_torque_ceiling_falls_linearly_with_the_yaw_rate_error(error: float,
                                                               factor: float) -> None:
    """1 at the on threshold, 0 at the full cut: half way between halves the torque."""
    ctl = YawStabilityController(CFG, GAINS)
    ctl.step(DT, meas(ABOVE_ON), 200.0)  # on
    out = ctl.step(DT, meas(error), 200.0)
    assert out.active
    assert out.torque_limit_nm == pytest.approx(200.0 * factor)


def test_torque_ceiling_without_or_with_a_negative_driver_torque() -> None:
    """Unknown driver torque: 0 at a full cut, else no reduction; regen is left alone."""
    ctl = YawStabilityController(CFG, GAINS)
    ctl.step(DT, meas(0.1), 200.0)
    assert ctl.step(DT, meas(0.135), None).torque_limit_nm is None
    assert ctl.step(DT, meas(0.3), None).torque_limit_nm == 0.0
    assert ctl.step(DT, meas(0.3), -40.0).torque_limit_nm == -40.0
    assert ctl.step(DT, meas(0.135), -40.0).torque_limit_nm == -40.0


@pytest.mark.parametrize(("r_over_nom", "wheel"), [(1.6, Wheel.FR), (0.4, Wheel.RL)])
def test_braked_wheel_pushes_the_yaw_rate_toward_nominal(r_over_nom: float,
                                                         wheel: Wheel) -> None:
    """A left turn: over-rotating brakes the outer front (FR), under-rotating the inner rear."""
    ctl = YawStabilityController(CFG, GAINS)
    swa = 40.0  # 2.5 deg at the road wheels
    r_nom = ctl.step(DT, meas(0.0, swa_deg=swa), 100.0).r_nom_radps
    assert r_nom > 0.1
    ctl.reset()
    out = run(ctl, meas(r_over_nom * r_nom, swa_deg=swa), 5)[-1]
    assert out.active
    assert out.wheel is wheel
    error = out.r_nom_radps - r_over_nom * r_nom
    assert math.copysign(1.0, out.yaw_moment_nm) == math.copysign(1.0, error)
    assert yaw_moment_sign(wheel) == math.copysign(1.0, error)
    assert out.brake_torque_nm[wheel] > 0.0


def test_braking_always_opposes_the_error_on_random_samples() -> None:
    """Whenever a wheel is braked: its moment, M and r_nom - r have one sign; one wheel, bounded."""
    ctl = YawStabilityController(CFG, GAINS)
    rng = random.Random(9)
    braked = 0
    for _ in range(4000):
        m = meas(rng.uniform(-0.6, 0.6), v=rng.uniform(5.0, 40.0),
                 swa_deg=rng.uniform(-120.0, 120.0), ay=rng.uniform(-9.0, 9.0),
                 ax=rng.uniform(-8.0, 3.0))
        out = ctl.step(DT, m, 100.0)
        torques = out.brake_torque_nm
        assert min(torques) >= 0.0
        assert sum(t > 0.0 for t in torques) <= 1
        if out.wheel is None:
            assert torques == NO_BRAKING
            continue
        braked += 1
        error = out.r_nom_radps - m.yaw_rate_radps
        assert yaw_moment_sign(out.wheel) * error > 0.0
        assert yaw_moment_sign(out.wheel) * out.yaw_moment_nm > 0.0
        loads = wheel_loads_n(CFG.vehicle, m.long_accel_mps2, m.lat_accel_mps2)
        bound = CFG.road_friction * loads[out.wheel] * CFG.vehicle.wheel_radius_m
        assert torques[out.wheel] <= bound * (1 + 1e-12)
    assert braked > 100


def test_reset_starts_over() -> None:
    ctl = YawStabilityController(CFG, GAINS)
    run(ctl, meas(0.3, swa_deg=20.0), 50)
    before = ctl.active
    ctl.reset()
    assert (before, ctl.active) == (True, False)
    fresh = YawStabilityController(CFG, GAINS)
    for r in (0.0, 0.02, 0.1, 0.05, 0.02):
        assert ctl.step(DT, meas(r, swa_deg=5.0), 80.0) == fresh.step(DT, meas(r, swa_deg=5.0),
                                                                        80.0)


def test_a_zero_time_step_does_not_advance_the_hold() -> None:
    """Two samples at one time stamp: the hold time counts time, not steps."""
    ctl = YawStabilityController(CFG, GAINS)
    ctl.step(DT, meas(0.1), 100.0)
    assert all(ctl.step(0.0, meas(0.02), 100.0).active for _ in range(100))


def test_measurements_must_be_finite() -> None:
    with pytest.raises(ValueError, match=r"YscMeasurements.lat_accel_mps2 = nan"):
        YscMeasurements(speed_mps=20.0, yaw_rate_radps=0.0, lat_accel_mps2=math.nan,
                        long_accel_mps2=0.0, steering_wheel_angle_deg=0.0)


@pytest.mark.parametrize(("fields", "named"), [
    ({"yaw_rate_error_off_radps": 0.08}, "yaw_rate_error_off_radps"),
    ({"yaw_rate_error_full_cut_radps": 0.03}, "yaw_rate_error_full_cut_radps"),
    ({"side_slip_off_fraction_of_limit": 0.6}, "side_slip_off_fraction_of_limit"),
    ({"side_slip_full_cut_fraction_of_limit": 0.4}, "side_slip_full_cut_fraction_of_limit"),
    ({"exit_speed_mps": 6.0}, "exit_speed_mps"),
])
def test_activation_thresholds_must_be_ordered(fields: dict[str, float], named: str) -> None:
    with pytest.raises(ValidationError, match=named):
        YscActivationConfig(**fields)


def test_activation_and_estimator_do_not_change_the_gain_hash() -> None:
    """The gain table depends on [ysc.vehicle] and [ysc.design] only."""
    other = YscConfig(activation=YscActivationConfig(yaw_rate_error_on_radps=0.1))
    assert design_hash(other) == design_hash(CFG)


def test_the_filter_must_run_where_the_controller_acts() -> None:
    with pytest.raises(ValidationError, match=r"estimator\.min_speed_mps"):
        YscConfig(estimator=YscEstimatorConfig(min_speed_mps=6.0))
