"""Limit behaviour: the friction's load sensitivity (PAC2002 p_D2) and the roll freedom."""

from __future__ import annotations

import math

import pytest

from gateway.config import ConfigError
from gateway.config.loading import parse_toml
from gateway.sim.models import VehicleInputs, VehicleModel
from gateway.sim.models.load_transfer import LoadTransfer, RollModel, lifted_loads
from gateway.sim.models.tyre import (
    FRICTION_FACTOR_MIN,
    combined_forces,
    friction_load_factor,
    lateral_stiffness_factor,
    pacejka,
    peak_argument,
)
from gateway.sim.params import (
    GRAVITY_MPS2,
    default_params_text,
    default_vehicle_params,
    default_vehicle_params_with_sources,
    parse_vehicle_params,
)

P = default_vehicle_params()
CH = P.chassis
LAT, LON = P.tyres.lateral, P.tyres.longitudinal
FZ0 = P.tyres.friction_nominal_load_n
WEIGHT = CH.mass_kg * GRAVITY_MPS2
DT = 0.001
V80 = 80.0 / 3.6


def test_tyre_values_are_the_cited_pac2002_data_set() -> None:
    """The friction, shape and curvature values are published, with the data set named."""
    _, sources = default_vehicle_params_with_sources()
    by_path = {s.path: s for s in sources}
    expected = {
        "tyres.friction_nominal_load_n": 3800.0,
        "tyres.longitudinal.friction_pdx1": 1.09,
        "tyres.longitudinal.friction_pdx2": -0.079328,
        "tyres.lateral.friction_pdy1": 0.94002,
        "tyres.lateral.friction_pdy2": -0.17669,
        "tyres.lateral.shape_factor_c": 1.4675,
        "tyres.lateral.curvature_factor_e": 0.0040023,
    }
    for path, value in expected.items():
        source = by_path[path]
        assert source.value == value, path
        assert source.kind == "published", path
        assert "mf_185_80R14.tir" in source.reason, path


def test_friction_falls_with_load_as_pac2002() -> None:
    """mu(Fz) / mu_road = (p_D1 + p_D2 dfz) / p_D1: 1 at F_z0, lower above it."""
    pd1, pd2 = LAT.friction_pdy1, LAT.friction_pdy2
    assert friction_load_factor(FZ0, FZ0, pd1, pd2) == 1.0
    assert friction_load_factor(2 * FZ0, FZ0, pd1, pd2) == pytest.approx(1 + pd2 / pd1)
    assert friction_load_factor(0.5 * FZ0, FZ0, pd1, pd2) == pytest.approx(1 - 0.5 * pd2 / pd1)
    assert friction_load_factor(100 * FZ0, FZ0, pd1, pd2) == FRICTION_FACTOR_MIN
    # The peak force still grows with the load, degressively: an axle that shifts load
    # from one wheel to the other loses grip.
    def peak(fz: float) -> float:
        return friction_load_factor(fz, FZ0, pd1, pd2) * fz
    assert peak(1.5 * FZ0) > peak(FZ0)
    assert peak(1.3 * FZ0) + peak(0.7 * FZ0) < 2 * peak(FZ0)


def test_cornering_stiffness_does_not_change_with_the_friction_factor() -> None:
    """B C D at any load is C_0 r (1 - e (r - 1)), whatever mu(Fz) does (B absorbs it)."""
    fz_axle = CH.static_load_front_n
    f_axle = friction_load_factor(fz_axle, FZ0, LAT.friction_pdy1, LAT.friction_pdy2)
    b0 = LAT.cornering_stiffness_front_n_per_rad / (LAT.shape_factor_c * f_axle * fz_axle)
    for r in (0.3, 0.7, 1.0, 1.4, 1.9):
        fz = r * fz_axle
        f = friction_load_factor(fz, FZ0, LAT.friction_pdy1, LAT.friction_pdy2)
        b = lateral_stiffness_factor(b0, fz, fz_axle, LAT.load_sensitivity,
                                     friction_factor=f, friction_factor_axle=f_axle)
        d = f * fz
        slope = (pacejka(1e-6, b, LAT.shape_factor_c, d, LAT.curvature_factor_e)
                 - pacejka(-1e-6, b, LAT.shape_factor_c, d, LAT.curvature_factor_e)) / 2e-6
        expected = LAT.cornering_stiffness_front_n_per_rad * r * (
            1 - LAT.load_sensitivity * (r - 1))
        assert slope == pytest.approx(expected, rel=1e-6)


def test_combined_forces_take_their_own_peak_per_direction() -> None:
    """With D_y below D_x the sliding forces lie on the ellipse of semi-axes D_x, D_y."""
    upx = peak_argument(LON.shape_factor_c, LON.curvature_factor_e)
    upy = peak_argument(LAT.shape_factor_c, LAT.curvature_factor_e)
    kw = {"b_x": LON.stiffness_factor_b, "c_x": LON.shape_factor_c,
          "e_x": LON.curvature_factor_e, "u_peak_x": upx, "b_y": 10.0,
          "c_y": LAT.shape_factor_c, "e_y": LAT.curvature_factor_e, "u_peak_y": upy}
    same = combined_forces(0.05, 0.05, 4000.0, **kw)
    assert combined_forces(0.05, 0.05, 4000.0, mu_fz_lateral_n=4000.0, **kw) == same
    # Both sliding: the resultant lies on the ellipse (F_x / D_x)^2 + (F_y / D_y)^2 <= 1.
    fx, fy = combined_forces(0.3, 0.4, 4000.0, mu_fz_lateral_n=3000.0, **kw)
    assert (fx / 4000.0) ** 2 + (fy / 3000.0) ** 2 <= 1.0 + 1e-12
    assert (fx / 4000.0) ** 2 + (fy / 3000.0) ** 2 > 0.5
    fx_pure, _ = combined_forces(upx / LON.stiffness_factor_b, 0.0, 4000.0,
                                 mu_fz_lateral_n=3000.0, **kw)
    _, fy_pure = combined_forces(0.0, upy / 10.0, 4000.0, mu_fz_lateral_n=3000.0, **kw)
    assert fx_pure == pytest.approx(4000.0)
    assert fy_pure == pytest.approx(3000.0)


def test_rear_and_front_peak_slip_follow_the_published_shape() -> None:
    """Pure-slip peak at the static loads: about 7 deg rear, 12 deg front."""
    for c0, fz, low, high in ((LAT.cornering_stiffness_rear_n_per_rad, CH.static_load_rear_n,
                               6.0, 8.0),
                              (LAT.cornering_stiffness_front_n_per_rad,
                               CH.static_load_front_n, 10.5, 13.0)):
        f = friction_load_factor(fz, FZ0, LAT.friction_pdy1, LAT.friction_pdy2)
        b = c0 / (LAT.shape_factor_c * f * fz)
        peak_deg = math.degrees(peak_argument(LAT.shape_factor_c, LAT.curvature_factor_e) / b)
        assert low < peak_deg < high


def test_steady_roll_and_the_front_share() -> None:
    """A constant lateral force: the roll settles at h' F / (K - m g h'), and the front axle
    carries the chassis' steady-state share of the load transfer."""
    roll = RollModel(CH)
    fy = 0.5 * WEIGHT
    fy_front = fy * CH.cg_to_rear_axle_m / CH.wheelbase_m
    for _ in range(8000):
        loads = roll.loads_n(0.0, fy_front, fy - fy_front, 1.0)
        roll.advance(fy, DT)
    assert roll.roll_rad == pytest.approx(roll.steady_roll_rad(fy), rel=1e-4)
    gradient_deg_per_g = math.degrees(roll.steady_roll_rad(WEIGHT))
    assert 5.0 < gradient_deg_per_g < 7.0
    loads = roll.loads_n(0.0, fy_front, fy - fy_front, 1.0)
    assert sum(loads) == pytest.approx(WEIGHT)
    d_front = (loads[1] - loads[0]) * CH.track_front_m / 2
    d_rear = (loads[3] - loads[2]) * CH.track_rear_m / 2
    assert d_front / (d_front + d_rear) == pytest.approx(CH.front_roll_stiffness_share,
                                                         rel=1e-3)
    assert CH.front_roll_stiffness_share == pytest.approx(0.6, abs=0.01)
    # The quasi-static LoadTransfer is this steady state (per unit of h sum F_y).
    static = LoadTransfer(CH).loads_n(0.0, fy, 1.0)
    assert static[1] - static[0] == pytest.approx(
        CH.front_roll_stiffness_share * CH.cg_height_m * fy / CH.track_front_m * 2)


def test_roll_is_dynamic_it_overshoots_a_step() -> None:
    """A step of lateral force rolls the body past its steady angle (damping 0.4 of critical)
    and back; the load transfer of the springs follows the roll, not the force."""
    roll = RollModel(CH)
    fy = 0.6 * WEIGHT
    peak = 0.0
    for _ in range(3000):
        roll.advance(fy, DT)
        peak = max(peak, roll.roll_rad)
    steady = roll.steady_roll_rad(fy)
    assert 1.1 * steady < peak < 1.4 * steady
    assert roll.roll_rad == pytest.approx(steady, rel=0.02)


def test_wheel_lift_is_flagged_and_the_axle_keeps_its_load() -> None:
    roll = RollModel(CH)
    roll.roll_rad = 0.3  # far beyond any steady roll: the springs lift the inner wheels
    loads = roll.loads_n(0.0, 0.0, 0.0, 1.0)
    assert roll.lift == (True, False, True, False)
    assert loads[0] == loads[2] == 0.0
    assert sum(loads) == pytest.approx(WEIGHT)
    roll.roll_rad = 0.0
    roll.loads_n(0.0, 0.0, 0.0, 1.0)
    assert roll.lift == (False, False, False, False)
    (fl, fr, _, _), lift = lifted_loads((-10.0, 30.0, 5.0, 5.0), 10.0, 5.0)
    assert (fl, fr, lift) == (0.0, 20.0, (True, False, False, False))


def test_the_model_inlines_the_roll_model() -> None:
    """Every step of a slalom: the model's loads and roll equal RollModel's from the same state."""
    model = VehicleModel(P, V80)
    reference = RollModel(CH)
    prev = model.snapshot()
    front_share_seen = False
    for i in range(4000):
        t = i * DT
        model.step(VehicleInputs(steer_wheel_deg=90.0 * math.sin(2 * math.pi * 0.5 * t)), DT)
        snap = model.snapshot()
        # The lateral transfer of this step from the state and the axle forces before it.
        reference.roll_rad, reference.roll_rate_radps = prev.roll_rad, prev.roll_rate_radps
        c, s = math.cos(prev.delta_rad), math.sin(prev.delta_rad)
        fy_front = sum(prev.fx_n[w] * s + prev.fy_n[w] * c for w in (0, 1))
        fy_rear = prev.fy_n[2] + prev.fy_n[3]
        ref = reference.loads_n(0.0, fy_front, fy_rear, 1.0)
        assert snap.fz_n[1] - snap.fz_n[0] == pytest.approx(ref[1] - ref[0], abs=1e-6)
        assert snap.fz_n[3] - snap.fz_n[2] == pytest.approx(ref[3] - ref[2], abs=1e-6)
        assert sum(snap.fz_n) == pytest.approx(WEIGHT, rel=1e-9)
        c, s = math.cos(snap.delta_rad), math.sin(snap.delta_rad)
        fy_sum = sum(snap.fx_n[w] * s + snap.fy_n[w] * c for w in (0, 1)) + snap.fy_n[2] + \
            snap.fy_n[3]
        reference.advance(fy_sum, DT)
        assert snap.roll_rad == pytest.approx(reference.roll_rad, abs=1e-12)
        assert snap.roll_rate_radps == pytest.approx(reference.roll_rate_radps, abs=1e-12)
        front_share_seen |= abs(snap.roll_rad) > math.radians(2.0)
        prev = snap
    assert front_share_seen
    assert model.roll_rad == snap.roll_rad
    assert model.wheel_lift == snap.wheel_lift


def test_friction_factors_of_the_model_follow_the_loads() -> None:
    model = VehicleModel(P, V80)
    for _ in range(500):
        model.step(VehicleInputs(steer_wheel_deg=60.0), DT)
    snap = model.snapshot()
    fx_f, fy_f = model.friction_factors
    for w in range(4):
        assert fy_f[w] == pytest.approx(friction_load_factor(
            snap.fz_n[w], FZ0, LAT.friction_pdy1, LAT.friction_pdy2))
        assert fx_f[w] == pytest.approx(friction_load_factor(
            snap.fz_n[w], FZ0, LON.friction_pdx1, LON.friction_pdx2))
    assert fy_f[1] < fy_f[0]  # a left turn loads the right wheels: less friction there


def _edited(*edits: tuple[str, str]) -> list[str]:
    text = default_params_text()
    for old, new in edits:
        assert text.count(old) == 1
        text = text.replace(old, new)
    data = parse_toml(text, "<edited>", "vehicle parameter")
    with pytest.raises(ConfigError) as exc:
        parse_vehicle_params(data, "<edited>")
    return exc.value.problems


def test_roll_parameters_are_checked() -> None:
    problems = _edited(("roll_centre_height_rear_m = { value = 0.30",
                        "roll_centre_height_rear_m = { value = 0.70"))
    assert any("roll_centre_height_rear_m (0.7) must lie below cg_height_m" in p
               for p in problems)
    problems = _edited(("roll_stiffness_front_nm_per_rad = { value = 58000.0",
                        "roll_stiffness_front_nm_per_rad = { value = 4000.0"),
                       ("roll_stiffness_rear_nm_per_rad = { value = 22000.0",
                        "roll_stiffness_rear_nm_per_rad = { value = 3000.0"))
    assert any("or the body falls over" in p for p in problems)
    problems = _edited(("friction_pdy2 = { value = -0.17669",
                        "friction_pdy2 = { value = -1.5"))
    assert any(p.startswith("tyres.lateral.friction_pdy2 = -1.5") for p in problems)


def test_a_hard_turn_on_a_grippy_road_lifts_the_inner_front_wheel() -> None:
    """mu 1.8, a fast 150 deg steer at 80 km/h: the inner (left) front wheel lifts; the
    snapshot says so, and the axle's load stays on its outer wheel."""
    model = VehicleModel(P, V80)
    lifted_steps = 0
    for i in range(3000):
        model.step(VehicleInputs(steer_wheel_deg=150.0 * min(1.0, i / 150), mu=(1.8,) * 4), DT)
        snap = model.snapshot()
        if snap.wheel_lift[0]:
            lifted_steps += 1
            assert snap.fz_n[0] == 0.0
            assert not snap.wheel_lift[1]
            assert snap.fz_n[1] > 2 * CH.static_load_front_n * 0.8
    assert lifted_steps > 100
    assert model.wheel_lift == snap.wheel_lift
