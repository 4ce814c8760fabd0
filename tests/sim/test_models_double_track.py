"""Double-track vehicle: validation against (1), (21), (10), singular cases, consistency."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from gateway.sim.models import VehicleInputs, VehicleModel, VehicleState
from gateway.sim.models.single_track import (
    SingleTrackState,
    lateral_acceleration_mps2,
    single_track_params,
    single_track_step,
    steady_state_yaw_rate_radps,
)
from gateway.sim.models.steering import road_wheel_angle_rad
from gateway.sim.models.tyre import (
    combined_forces,
    elastic_slip_limit,
    friction_load_factor,
    lateral_stiffness_factor,
    peak_argument,
    slip_ratio_from_kappa,
)
from gateway.sim.models.wheel import (
    KINEMATIC_FLOOR_MPS,
    kinematic_slip,
    low_speed_weight,
    relax_kappa,
    relax_tan_alpha,
    slip_state_bounds,
)
from gateway.sim.params import GRAVITY_MPS2, default_vehicle_params

P = default_vehicle_params()
SP = single_track_params(P)
DT = 0.001
V80 = 80.0 / 3.6
LOW_MU = (0.2, 0.2, 0.2, 0.2)


def friction_factors(fz_n: float) -> tuple[float, float]:
    """PAC2002 friction factors (longitudinal, lateral) of the shipped tyre at ``fz_n``."""
    tyres = P.tyres
    fz0 = tyres.friction_nominal_load_n
    return (friction_load_factor(fz_n, fz0, tyres.longitudinal.friction_pdx1,
                                 tyres.longitudinal.friction_pdx2),
            friction_load_factor(fz_n, fz0, tyres.lateral.friction_pdy1,
                                 tyres.lateral.friction_pdy2))


def lateral_b(model: VehicleModel, wheel: int, fz_n: float) -> float:
    """Lateral B of ``wheel`` at ``fz_n`` from the reference functions."""
    return lateral_stiffness_factor(
        model.lateral_stiffness_factors[wheel], fz_n, model.fz_nominal_n[wheel],
        P.tyres.lateral.load_sensitivity, friction_factor=friction_factors(fz_n)[1],
        friction_factor_axle=friction_factors(model.fz_nominal_n[wheel])[1])
SPLIT_MU = (0.8, 0.2, 0.8, 0.2)


def close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


def finite(state: VehicleState) -> bool:
    values: list[float] = []
    for item in state:
        values.extend(item if isinstance(item, tuple) else (item,))
    return all(math.isfinite(v) for v in values)


def run(model: VehicleModel, inputs: Callable[[float], VehicleInputs], t_s: float,
        dt_s: float = DT) -> list[VehicleState]:
    """Step the model for ``t_s``; snapshot every 10 ms (and assert it is finite)."""
    out = []
    every = round(0.01 / dt_s)
    for i in range(round(t_s / dt_s)):
        model.step(inputs(i * dt_s), dt_s)
        if i % every == every - 1:
            snap = model.snapshot()
            assert finite(snap), snap
            out.append(snap)
    return out


def steady_cornering(steer_wheel_deg: float, speed_mps: float = V80) -> VehicleState:
    """Hold speed with a PI on the drive torque and a fixed steer until steady (8 s)."""
    model = VehicleModel(P, speed_mps)
    integral = 0.0
    for _ in range(8000):
        error = speed_mps - model.vx
        integral += error * DT
        model.step(VehicleInputs(steer_wheel_deg=steer_wheel_deg,
                                 motor_torque_cmd_nm=150.0 * error + 60.0 * integral), DT)
    return model.snapshot()


# (steering wheel deg, tolerance): the published tyre (PAC2002 PCY1 = 1.47, PEY1 = 0.004)
# bends over earlier than the earlier estimate (C = 1.3, E = -1, chosen to stay linear):
# at 32 deg (0.37 g) the double track is 5.9 % below the linear model, was 4.1 %.
@pytest.mark.parametrize(("steer_wheel_deg", "tolerance"),
                         [(5.0, 0.05), (15.0, 0.05), (25.0, 0.05), (32.0, 0.07)])
def test_double_track_agrees_with_single_track_below_0_4g(steer_wheel_deg: float,
                                                          tolerance: float) -> None:
    """Steady state at 80 km/h: yaw rate and a_y within 5 % of the single-track model (1)
    up to 0.3 g, within 7 % at 0.37 g, where the tyres leave their linear range."""
    dt_state = steady_cornering(steer_wheel_deg)
    delta = road_wheel_angle_rad(steer_wheel_deg, P.steering)
    st_state = SingleTrackState(0.0, 0.0)
    for _ in range(8000):
        st_state = single_track_step(SP, st_state, delta, dt_state.vx_mps, DT)
    st_ay = lateral_acceleration_mps2(SP, st_state, delta, dt_state.vx_mps)
    assert st_ay < 0.41 * GRAVITY_MPS2
    assert dt_state.yaw_rate_radps == pytest.approx(st_state.yaw_rate_radps, rel=tolerance)
    assert dt_state.ay_mps2 == pytest.approx(st_ay, rel=tolerance)


@pytest.mark.parametrize("steer_wheel_deg", [-10.0, 5.0, 10.0])
def test_double_track_yaw_rate_matches_21_in_the_linear_range(steer_wheel_deg: float) -> None:
    """Below 0.15 g the steady yaw rate is within 2 % of the nominal yaw rate (21)."""
    state = steady_cornering(steer_wheel_deg)
    r21 = steady_state_yaw_rate_radps(SP, state.vx_mps, state.delta_rad)
    assert abs(state.ay_mps2) < 0.15 * GRAVITY_MPS2
    assert state.yaw_rate_radps == pytest.approx(r21, rel=0.02)


def test_transient_response_follows_single_track() -> None:
    """A 0.7 Hz sine steer (about 0.25 g) at 80 km/h: yaw rates agree within 8 % of the peak."""
    def steer(t: float) -> float:
        return 20.0 * math.sin(2.0 * math.pi * 0.7 * t) if t < 2.0 / 0.7 else 0.0

    model = VehicleModel(P, V80)
    st = SingleTrackState(0.0, 0.0)
    worst = peak = 0.0
    for i in range(4000):
        sw = steer(i * DT)
        model.step(VehicleInputs(steer_wheel_deg=sw, motor_torque_cmd_nm=20.0), DT)
        st = single_track_step(SP, st, road_wheel_angle_rad(sw, P.steering), model.vx, DT)
        worst = max(worst, abs(model.r - st.yaw_rate_radps))
        peak = max(peak, abs(st.yaw_rate_radps))
    assert worst < 0.08 * peak


def test_coast_down_matches_road_load_equation() -> None:
    """Coasting from 100 km/h for 60 s follows (10) integrated independently within 0.5 %.

    (10) is integrated with the mass plus the rotating parts seen at the road
    (4 wheels and the motor rotor through the gear), which the wheel dynamics (11) carry.
    """
    rl, ch, w = P.road_loads, P.chassis, P.wheels
    rotating = (2 * w.inertia_front_kg_m2 + 2 * w.inertia_rear_kg_m2
                + P.motor.rotor_inertia_kg_m2 * P.transmission.reduction_ratio ** 2)
    m_eq = ch.mass_kg + rotating / w.effective_radius_m ** 2
    rolling_n = rl.rolling_resistance_coefficient * ch.mass_kg * GRAVITY_MPS2
    half_rho_cda = 0.5 * rl.air_density_kg_m3 * rl.drag_area_m2

    def decel(v: float) -> float:
        return -(half_rho_cda * v * v + rolling_n) / m_eq

    v_ref = 100.0 / 3.6
    model = VehicleModel(P, v_ref)
    coast = VehicleInputs()
    h = 0.01
    for second in range(1, 61):
        for _ in range(1000):
            model.step(coast, DT)
        for _ in range(100):  # RK4 at 10 ms for the reference
            k1 = decel(v_ref)
            k2 = decel(v_ref + 0.5 * h * k1)
            k3 = decel(v_ref + 0.5 * h * k2)
            k4 = decel(v_ref + h * k3)
            v_ref += h * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        assert model.vx == pytest.approx(v_ref, rel=0.005), f"after {second} s"
    assert model.vx < 0.6 * 100.0 / 3.6  # it really decelerated


def test_standstill_with_zero_inputs_stays_at_rest() -> None:
    """Zero speed and zero inputs: the vehicle stays exactly at rest, every output finite."""
    model = VehicleModel(P)
    states = run(model, lambda _t: VehicleInputs(), 5.0)
    last = states[-1]
    assert (last.x_m, last.y_m, last.vx_mps, last.vy_mps, last.yaw_rate_radps) == (0, 0, 0, 0, 0)
    assert last.wheel_speed_radps == (0.0, 0.0, 0.0, 0.0)
    assert last.wheel_slip == (0.0, 0.0, 0.0, 0.0)
    assert last.t_s == pytest.approx(5.0)


@pytest.mark.parametrize("mu", [LOW_MU, SPLIT_MU], ids=["mu0.2", "split"])
def test_full_pedal_launch_from_rest_is_finite_and_bounded(
        mu: tuple[float, float, float, float]) -> None:
    """Full motor torque from 0 on mu 0.2 and mu-split: finite, bounded, accelerating."""
    model = VehicleModel(P)
    states = run(model, lambda _t: VehicleInputs(motor_torque_cmd_nm=260.0, mu=mu), 5.0)
    max_motor_rpm = P.speed_torque_map.points[-1][0]
    for s in states:
        assert abs(s.motor_speed_rpm) <= 1.05 * max_motor_rpm
        assert max(abs(w) for w in s.wheel_speed_radps) < 400.0
        assert abs(s.yaw_rate_radps) < 0.2
        assert all(-1.0 <= x <= 1.0 for x in s.wheel_slip)
    last = states[-1]
    assert 1.0 < last.vx_mps < 20.0  # friction-limited: well below a dry launch
    assert last.wheel_slip[1] > 0.5  # the low-mu front wheel spins (no ASR here)


def test_full_spin_stays_finite() -> None:
    """100 km/h, large steer on mu 0.3 with locked rear brakes: it spins past 90 degrees, finite."""
    model = VehicleModel(P, 100.0 / 3.6)

    def inputs(t: float) -> VehicleInputs:
        return VehicleInputs(steer_wheel_deg=200.0 * min(1.0, t / 0.3),
                             brake_pressure_bar=(0.0, 0.0, 150.0, 150.0) if t > 0.2 else
                             (0.0, 0.0, 0.0, 0.0), mu=(0.3, 0.3, 0.3, 0.3))

    states = run(model, inputs, 25.0)
    assert max(abs(s.psi_rad) for s in states) > math.pi / 2
    assert max(abs(s.beta_rad) for s in states) > math.pi / 2  # it went backwards
    for s in states:
        assert math.hypot(s.vx_mps, s.vy_mps) <= 100.0 / 3.6 + 0.1  # no energy from nowhere
        assert abs(s.yaw_rate_radps) < 5.0
        assert min(s.fz_n) >= 0.0
    assert math.hypot(states[-1].vx_mps, states[-1].vy_mps) < 0.05  # it came to rest


@pytest.mark.parametrize("cut_s", [0.02, 0.05, 0.1, 0.2])
def test_torque_cut_after_a_low_mu_spin_does_not_turn_the_wheels_back(cut_s: float) -> None:
    """Full pedal on mu 0.2 from rest, then 0 Nm with the wheels spinning near standstill: the
    front wheels stay above -0.3 km/h, and while a wheel does not run ahead of the road its
    stored deflection is within sigma_x / (B C) = 1.0 cm (C_x u <= mu Fz), not metres."""
    lon = P.tyres.longitudinal
    deflection_max_m = lon.relaxation_length_m * elastic_slip_limit(lon.stiffness_factor_b,
                                                                    lon.shape_factor_c)
    assert deflection_max_m == pytest.approx(0.0101, abs=2e-4)
    radius = P.wheels.effective_radius_m
    model = VehicleModel(P)
    spin, cut = VehicleInputs(motor_torque_cmd_nm=260.0, mu=LOW_MU), VehicleInputs(mu=LOW_MU)
    for _ in range(round(cut_s / DT)):
        model.step(spin, DT)
    assert model.vx < 1.0 / 3.6  # near standstill
    assert model.wheel_speed_radps[0] * radius > model.vx + 2.0 / 3.6  # the wheels spin
    slowest_kph, held = math.inf, 0
    for _ in range(1500):
        omega = model.wheel_speed_radps  # the step's slips use the speeds it starts from
        model.step(cut, DT)
        vcx = model.contact_velocities[0]
        kappa = model.relaxation_states[0]
        for w in (0, 1):
            wheel_mps = omega[w] * radius
            slowest_kph = min(slowest_kph, 3.6 * model.wheel_speed_radps[w] * radius)
            if wheel_mps <= vcx[w]:
                held += 1
                assert lon.relaxation_length_m * abs(kappa[w]) <= deflection_max_m * (1 + 1e-12)
    assert held > 100
    assert slowest_kph > -0.3
    # Damped: at the end the wheels roll with the road, nothing left oscillating.
    end = model.snapshot()
    assert finite(end)
    assert abs(end.wheel_speed_radps[0] * radius - model.contact_velocities[0][0]) < 0.01


def test_a_spin_that_ends_at_rest_leaves_no_side_slip_to_unwind() -> None:
    """A spin from 30 km/h on mu 0.5 with locked rear wheels: after the car has come to rest it
    moves less than 1 cm, and every side-slip state is within its elastic limit 1 / (B_y C_y)."""
    lat = P.tyres.lateral
    model = VehicleModel(P, 30.0 / 3.6)

    def inputs(t: float) -> VehicleInputs:
        return VehicleInputs(steer_wheel_deg=200.0 * min(1.0, t / 0.3),
                             brake_pressure_bar=(0.0, 0.0, 150.0, 150.0) if t > 0.2 else
                             (0.0, 0.0, 0.0, 0.0), mu=(0.5, 0.5, 0.5, 0.5))

    # At rest: from the first step after which the speed stays below 2 cm/s (a pass
    # through zero while the tyres spring back at the stop is not rest).
    path: list[tuple[float, float, float]] = []
    for i in range(6000):
        model.step(inputs(i * DT), DT)
        path.append((math.hypot(model.vx, model.vy), model.x, model.y))
    moving = [i for i, (speed, _, _) in enumerate(path) if speed >= 0.02]
    rest = moving[-1] + 1 if moving else 0
    assert abs(model.psi) > math.pi / 2  # it spun
    assert rest * DT < 5.0  # and came to rest a second before the end
    moved = max(math.hypot(x - path[rest][1], y - path[rest][2]) for _, x, y in path[rest:])
    assert moved < 0.01
    end = model.snapshot()
    for w, tan_alpha in enumerate(model.relaxation_states[1]):
        b_y = lateral_b(model, w, end.fz_n[w])
        assert abs(tan_alpha) <= elastic_slip_limit(b_y, lat.shape_factor_c)


def test_braked_on_a_grade_near_the_friction_limit_it_holds_within_millimetres() -> None:
    """Braked at rest on a 25 % grade with mu 0.3 (0.83 of the friction limit): after settling
    it moves under 5 mm in 4 s; beyond their elastic limit the tyres creep under 1 mm/s."""
    model = VehicleModel(P)
    hold = VehicleInputs(brake_pressure_bar=(100.0, 100.0, 100.0, 100.0), grade_pct=25.0,
                         mu=(0.3, 0.3, 0.3, 0.3))
    for _ in range(1000):
        model.step(hold, DT)
    settled = model.x
    for _ in range(4000):
        model.step(hold, DT)
    assert abs(model.x - settled) < 0.005
    assert abs(model.vx) < 0.001


def test_brake_to_stop_and_hold_on_a_grade() -> None:
    """Braking from 50 km/h on a 10 % grade stops in a plausible distance and holds there."""
    model = VehicleModel(P, 50.0 / 3.6)
    states = run(model, lambda _t: VehicleInputs(brake_pressure_bar=(60.0, 60.0, 30.0, 30.0),
                                                 grade_pct=10.0), 6.0)
    stop = next(s for s in states if abs(s.vx_mps) < 0.05)
    assert 8.0 < stop.x_m < 25.0
    assert abs(states[-1].x_m - stop.x_m) < 0.03  # held, only the tyre compliance moves
    assert max(abs(w) for w in states[-1].wheel_speed_radps) < 1e-9


def test_dry_launch_is_plausible() -> None:
    """0-100 km/h on dry asphalt with full torque takes 8-14 s (a 100 kW, 1.8 t van)."""
    model = VehicleModel(P)
    full = VehicleInputs(motor_torque_cmd_nm=260.0)
    steps = 0
    while model.vx < 100.0 / 3.6:
        model.step(full, DT)
        steps += 1
        assert steps < 20_000
    assert 8.0 < steps * DT < 14.0


def test_hill_start_and_reverse_start() -> None:
    """From rest on a 15 % grade full torque climbs; a negative command from rest reverses."""
    climb = run(VehicleModel(P), lambda _t: VehicleInputs(motor_torque_cmd_nm=260.0,
                                                          grade_pct=15.0), 3.0)
    assert climb[-1].vx_mps > 2.0
    back = run(VehicleModel(P), lambda _t: VehicleInputs(motor_torque_cmd_nm=-100.0), 2.0)
    assert back[-1].vx_mps < -1.0
    assert back[-1].motor_torque_nm == pytest.approx(-100.0, rel=1e-3)


def test_regen_charges_the_battery() -> None:
    """Negative torque at speed: the wheels brake and the battery current is negative."""
    model = VehicleModel(P, 60.0 / 3.6)
    states = run(model, lambda _t: VehicleInputs(motor_torque_cmd_nm=-150.0), 1.0)
    assert states[-1].dc_current_a < 0.0
    assert states[-1].drive_torque_nm < 0.0
    assert states[-1].vx_mps < 60.0 / 3.6 - 1.0


def test_left_and_right_steer_mirror() -> None:
    """Steering left and right gives mirrored lateral motion (ISO 8855: left is positive)."""
    left = run(VehicleModel(P, V80), lambda _t: VehicleInputs(steer_wheel_deg=40.0), 3.0)[-1]
    right = run(VehicleModel(P, V80), lambda _t: VehicleInputs(steer_wheel_deg=-40.0), 3.0)[-1]
    assert left.yaw_rate_radps > 0.0
    assert left.y_m > 0.0
    assert left.ay_mps2 > 0.0
    assert right.yaw_rate_radps == pytest.approx(-left.yaw_rate_radps, rel=1e-9)
    assert right.vy_mps == pytest.approx(-left.vy_mps, rel=1e-9)
    assert right.fz_n[0] == pytest.approx(left.fz_n[1], rel=1e-9)


def test_step_size_convergence() -> None:
    """A 90 degree sine steer at 80 km/h: the 1 ms yaw rate is within 1 % of a 0.25 ms run."""
    def inputs(t: float) -> VehicleInputs:
        sw = 90.0 * math.sin(2.0 * math.pi * 0.7 * t) if t < 1.0 / 0.7 else 0.0
        return VehicleInputs(steer_wheel_deg=sw, motor_torque_cmd_nm=30.0)

    coarse = run(VehicleModel(P, V80), inputs, 3.0, DT)
    fine = run(VehicleModel(P, V80), inputs, 3.0, DT / 4)
    peak = max(abs(s.yaw_rate_radps) for s in fine)
    assert peak > 0.3
    worst = max(abs(a.yaw_rate_radps - b.yaw_rate_radps) for a, b in zip(coarse, fine, strict=True))
    assert worst < 0.01 * peak
    assert coarse[-1].y_m == pytest.approx(fine[-1].y_m, abs=0.02)


def test_inlined_copies_equal_the_reference_functions() -> None:
    """Each step of a drive-slip, braking, steering run down to standstill: the step's inlined
    steering, slip states and their bounds, low-speed blend and tyre forces equal the
    reference functions."""
    model = VehicleModel(P, 8.0)
    lon, lat = P.tyres.longitudinal, P.tyres.lateral
    kappa_elastic = elastic_slip_limit(lon.stiffness_factor_b, lon.shape_factor_c)
    upx = peak_argument(lon.shape_factor_c, lon.curvature_factor_e)
    upy = peak_argument(lat.shape_factor_c, lat.curvature_factor_e)
    tyres = P.tyres
    radius = P.wheels.effective_radius_m
    mu = (0.9, 0.5, 0.9, 0.5)
    blended = bounded = 0
    for i in range(6000):
        t = i * DT
        sw = 120.0 * math.sin(2.0 * math.pi * 0.5 * t)
        brake = ((0.0, 0.0, 40.0, 0.0) if 1.0 < t < 2.0 else
                 (60.0, 60.0, 60.0, 60.0) if t > 3.0 else (0.0, 0.0, 0.0, 0.0))
        kappa0, tan0 = model.relaxation_states
        omega0 = model.wheel_speed_radps
        model.step(VehicleInputs(steer_wheel_deg=sw, motor_torque_cmd_nm=200.0 if t < 1 else 0,
                                 brake_pressure_bar=brake, mu=mu), DT)
        snap = model.snapshot()
        assert snap.delta_rad == road_wheel_angle_rad(sw, P.steering)
        lams, alphas = model.tyre_slips
        kappa1, tan1 = model.relaxation_states
        vcx, vcy = model.contact_velocities
        for w in range(4):
            slip_speed = omega0[w] * radius - vcx[w]
            speed = abs(vcx[w])
            b_y = lateral_b(model, w, snap.fz_n[w])
            lo_x, hi_x = slip_state_bounds(kinematic_slip(slip_speed, speed, KINEMATIC_FLOOR_MPS),
                                           kappa_elastic)
            lo_y, hi_y = slip_state_bounds(kinematic_slip(-vcy[w], speed, KINEMATIC_FLOOR_MPS),
                                           elastic_slip_limit(b_y, lat.shape_factor_c))
            kap = relax_kappa(kappa0[w], slip_speed, speed, DT / lon.relaxation_length_m,
                              low=lo_x, high=hi_x)
            tan_a = relax_tan_alpha(tan0[w], vcy[w], speed, DT / lat.relaxation_length_m,
                                    low=lo_y, high=hi_y)
            assert close(kappa1[w], kap)
            assert close(tan1[w], tan_a)
            free = relax_kappa(kappa0[w], slip_speed, speed, DT / lon.relaxation_length_m,
                               low=-math.inf, high=math.inf)
            bounded += free != kap
            blend = low_speed_weight(abs(vcx[w]), tyres.low_speed_limit_mps)
            blended += blend > 0.0
            kap += blend * slip_speed / tyres.low_speed_slip_speed_longitudinal_mps
            tan_a -= blend * vcy[w] / tyres.low_speed_slip_speed_lateral_mps
            assert close(lams[w], slip_ratio_from_kappa(kap))
            assert close(alphas[w], math.atan(tan_a))
            f_x, f_y = friction_factors(snap.fz_n[w])
            assert close(model.friction_factors[0][w], f_x)
            assert close(model.friction_factors[1][w], f_y)
            fx, fy = combined_forces(
                lams[w], alphas[w], mu[w] * snap.fz_n[w] * f_x, b_x=lon.stiffness_factor_b,
                c_x=lon.shape_factor_c, e_x=lon.curvature_factor_e, u_peak_x=upx, b_y=b_y,
                c_y=lat.shape_factor_c, e_y=lat.curvature_factor_e, u_peak_y=upy,
                mu_fz_lateral_n=mu[w] * snap.fz_n[w] * f_y)
            assert close(snap.fx_n[w], fx)
            assert close(snap.fy_n[w], fy)
    assert blended > 1000  # the run reached the low-speed blend (it brakes to a stop)
    assert bounded > 100  # and the slip-state bounds acted (the torque cut ends the spin)
    assert abs(model.vx) < 0.05


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mu": (1.0, 0.0, 1.0, 1.0)}, r"VehicleInputs.mu\[FR\] = 0.0 is outside \(0.0, 2.0\]"),
        ({"mu": (1.0, 1.0, 1.0)}, r"VehicleInputs.mu needs 4 values"),
        ({"brake_pressure_bar": (0.0, 0.0, -1.0, 0.0)},
         r"VehicleInputs.brake_pressure_bar\[RL\] = -1.0"),
        ({"steer_wheel_deg": math.nan}, r"VehicleInputs.steer_wheel_deg = nan is not finite"),
        ({"motor_torque_cmd_nm": math.inf}, r"motor_torque_cmd_nm = inf is not finite"),
        ({"grade_pct": 80.0}, r"VehicleInputs.grade_pct = 80.0 is outside"),
    ],
)
def test_bad_inputs_are_refused_by_name(kwargs: dict[str, object], message: str) -> None:
    """Invalid inputs raise ValueError naming the field and wheel."""
    with pytest.raises(ValueError, match=message):
        VehicleInputs(**kwargs)  # type: ignore[arg-type]


def test_bad_step_and_start_are_refused() -> None:
    """A step outside (0, 2 ms] and a non-finite start speed raise clear errors."""
    model = VehicleModel(P)
    for dt in (0.0, -0.001, 0.01, math.nan):
        with pytest.raises(ValueError, match=r"dt_s = .* must lie in \(0, 0.002\] s"):
            model.step(VehicleInputs(), dt)
    with pytest.raises(ValueError, match="initial_speed_mps = nan"):
        VehicleModel(P, math.nan)


def test_snapshot_fields_are_the_named_quantities() -> None:
    """Each snapshot field holds the quantity its name says (positional construction)."""
    model = VehicleModel(P, 12.0)
    run(model, lambda _t: VehicleInputs(steer_wheel_deg=50.0, motor_torque_cmd_nm=80.0,
                                       brake_pressure_bar=(0.0, 5.0, 10.0, 0.0)), 1.0)
    s = model.snapshot()
    assert (s.t_s, s.x_m, s.y_m, s.psi_rad) == (model.t_s, model.x, model.y, model.psi)
    assert (s.vx_mps, s.vy_mps, s.yaw_rate_radps) == (model.vx, model.vy, model.r)
    assert (s.ax_mps2, s.ay_mps2) == (model.ax, model.ay)
    assert s.beta_rad == math.atan2(model.vy, model.vx)
    assert s.steer_wheel_deg == 50.0
    assert s.delta_rad == road_wheel_angle_rad(50.0, P.steering)
    assert s.wheel_speed_radps == model.wheel_speed_radps
    assert s.brake_pressure_bar == tuple(model.brakes.pressure_bar)
    assert s.brake_torque_nm == model.brakes.torque_capacity_nm()
    inv = model.inverter
    assert (s.motor_torque_cmd_nm, s.motor_torque_nm) == (inv.torque_cmd_limited_nm, inv.torque_nm)
    assert (s.iq_a, s.iq_ref_a, s.vq_v) == (inv.iq_a, inv.iq_ref_a, inv.vq_v)
    assert (s.dc_voltage_v, s.dc_current_a) == (inv.dc_voltage_v, inv.dc_current_a)
    mean_front = 0.5 * (s.wheel_speed_radps[0] + s.wheel_speed_radps[1])
    assert s.motor_speed_rpm == pytest.approx(
        mean_front * P.transmission.reduction_ratio * 60.0 / (2.0 * math.pi))
    assert s.drive_torque_nm == pytest.approx(
        s.motor_torque_nm * P.transmission.reduction_ratio * P.transmission.efficiency)
    # Driven fronts slip positive, the braked RL negative, the free RR about zero.
    assert s.wheel_slip[0] > 0.005
    assert s.wheel_slip[1] > 0.005
    assert s.wheel_slip[2] < -0.005
    assert abs(s.wheel_slip[3]) < 0.002
    # Turning left: the tyres' slip angles are positive (lateral forces to the left).
    assert all(a > 0.0 for a in s.slip_angle_rad)
    assert all(f > 0.0 for f in s.fy_n)
