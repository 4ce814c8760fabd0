"""Vehicle parameter file: loading, source markings, consistency with the gateway config."""

from __future__ import annotations

import copy
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import pytest

from gateway.config import ConfigError, GatewayConfig
from gateway.physics.motor_equations import DQ_POWER_FACTOR
from gateway.sim.ecus import inverter_ecu
from gateway.sim.models import inverter_model
from gateway.sim.models.tyre import pacejka
from gateway.sim.params import (
    GRAVITY_MPS2,
    VehicleParams,
    default_params_text,
    default_vehicle_params,
    default_vehicle_params_with_sources,
    load_vehicle_params,
    load_vehicle_params_with_sources,
    parse_vehicle_params,
)

SOURCE_PREFIXES = ("published: ", "estimate: ")


def _raw() -> dict[str, Any]:
    return tomllib.loads(default_params_text())


def _leaves(node: dict[str, Any], prefix: str = "") -> list[tuple[str, dict[str, Any]]]:
    out: list[tuple[str, dict[str, Any]]] = []
    for key, child in node.items():
        path = f"{prefix}.{key}" if prefix else key
        assert isinstance(child, dict), f"{path} is a bare value, not a marked parameter"
        if "value" in child or "source" in child:
            out.append((path, child))
        else:
            out.extend(_leaves(child, path))
    return out


def _model_fields(model: type[Any], prefix: str = "") -> set[str]:
    fields: set[str] = set()
    for name, info in model.model_fields.items():
        path = f"{prefix}.{name}" if prefix else name
        sub = info.annotation
        if isinstance(sub, type) and hasattr(sub, "model_fields"):
            fields |= _model_fields(sub, path)
        else:
            fields.add(path)
    return fields


def _problems(data: dict[str, Any]) -> list[str]:
    with pytest.raises(ConfigError) as info:
        parse_vehicle_params(data, "test.toml")
    return info.value.problems


def test_shipped_file_is_package_data() -> None:
    """The parameter file is found through importlib.resources, as from an installed wheel."""
    resource = resources.files("gateway.sim").joinpath("params/doblo_fev.toml")
    assert resource.is_file()
    assert default_vehicle_params() == load_vehicle_params(
        Path(str(resources.files("gateway.sim"))) / "params" / "doblo_fev.toml"
    )


def test_every_parameter_is_marked_published_or_estimate() -> None:
    """Every leaf of the shipped file is {value, source} with a published/estimate marking."""
    leaves = _leaves(_raw())
    assert leaves
    for path, leaf in leaves:
        assert set(leaf) == {"value", "source"}, path
        source = leaf["source"]
        assert isinstance(source, str), path
        assert source.startswith(SOURCE_PREFIXES), f"{path}: {source!r}"
        assert len(source.split(": ", 1)[1].strip()) >= 12, f"{path}: reason too short"


def test_file_covers_every_model_field() -> None:
    """The marked leaves are exactly the fields of VehicleParams: nothing unmarked or extra."""
    leaf_paths = {path for path, _ in _leaves(_raw())}
    assert leaf_paths == _model_fields(VehicleParams)


def test_published_values_are_the_published_data() -> None:
    """The values marked published are the public Doblò-class FEV data the design lists."""
    _, sources = default_vehicle_params_with_sources()
    published = {s.path: s.value for s in sources if s.kind == "published"}
    assert published["motor.peak_power_kw"] == 100.0
    assert published["motor.peak_torque_nm"] == 260.0
    assert published["wheels.tyre_size"] == "205/60 R16"
    assert 1650.0 <= published["chassis.kerb_mass_kg"] <= 1670.0
    assert 2.74 <= published["chassis.wheelbase_m"] <= 2.79
    estimates = {s.path for s in sources if s.kind == "estimate"}
    assert {"chassis.mass_kg", "chassis.cg_to_front_axle_m", "chassis.yaw_inertia_kg_m2",
            "tyres.lateral.cornering_stiffness_front_n_per_rad"} <= estimates


def test_lf_plus_lr_is_the_wheelbase() -> None:
    """lr is derived, so lf + lr equals the wheelbase; the split is the estimated 1.25/1.53."""
    ch = default_vehicle_params().chassis
    assert ch.cg_to_front_axle_m + ch.cg_to_rear_axle_m == pytest.approx(ch.wheelbase_m, abs=1e-12)
    assert ch.cg_to_front_axle_m / ch.wheelbase_m == pytest.approx(1.25 / 2.78, abs=1e-3)


def test_static_loads_sum_to_weight() -> None:
    """Two front and two rear static tyre loads carry m g."""
    ch = default_vehicle_params().chassis
    total = 2.0 * (ch.static_load_front_n + ch.static_load_rear_n)
    assert total == pytest.approx(ch.mass_kg * GRAVITY_MPS2)


def test_motor_constants_match_gateway_config() -> None:
    """K_t, R, L_q, L_d, p, K_b, k, eta, peak current and peak power equal the gateway's."""
    p = default_vehicle_params()
    cfg = GatewayConfig().motor
    assert p.motor.torque_constant_nm_per_a == cfg.torque_constant_nm_per_a
    assert p.motor.q_resistance_ohm == cfg.q_resistance_ohm
    assert p.motor.q_inductance_h == cfg.q_inductance_h
    assert p.motor.d_inductance_h == cfg.d_inductance_h
    assert p.motor.pole_pairs == cfg.pole_pairs
    assert p.motor.back_emf_v_s_per_rad == cfg.back_emf_v_s_per_rad
    assert p.motor.peak_current_a == cfg.peak_current_a
    assert p.motor.peak_power_kw == cfg.peak_power_kw
    assert p.transmission.reduction_ratio == cfg.reduction_ratio
    assert p.transmission.efficiency == cfg.transmission_efficiency
    assert p.inverter.voltage_utilisation == cfg.voltage_utilisation


def test_vehicle_and_gateway_use_the_same_dq_convention() -> None:
    """Both keep the amplitude-invariant power balance K_t = 1.5 K_b, and the simulated
    inverter counts the copper loss with the same 3/2 (its DC power is the gateway's P)."""
    p = default_vehicle_params().motor
    cfg = GatewayConfig().motor
    for kt, kb in ((p.torque_constant_nm_per_a, p.back_emf_v_s_per_rad),
                   (cfg.torque_constant_nm_per_a, cfg.back_emf_v_s_per_rad)):
        assert kt == pytest.approx(DQ_POWER_FACTOR * kb, rel=1e-3)
    assert inverter_model.COPPER_LOSS_FACTOR == DQ_POWER_FACTOR
    assert inverter_ecu.COPPER_LOSS_FACTOR == DQ_POWER_FACTOR


def test_a_back_emf_constant_breaking_the_power_balance_is_refused() -> None:
    """The vehicle file is held to the same power balance as the gateway configuration."""
    data = _raw()
    data["motor"]["back_emf_v_s_per_rad"]["value"] = 0.26  # K_t / 2.5
    assert any("breaks the power balance" in problem for problem in _problems(data))


def test_speed_torque_map_matches_gateway_config() -> None:
    """The vehicle's map rows, battery charge power and regen fade equal the gateway's."""
    p = default_vehicle_params()
    cfg = GatewayConfig().speed_torque_map
    rows = tuple((pt.speed_rpm, pt.motoring_torque_nm, pt.regen_torque_nm) for pt in cfg.points)
    assert p.speed_torque_map.points == rows
    assert p.battery.charge_power_max_kw == cfg.battery_charge_power_max_kw
    assert p.speed_torque_map.regen_fade_start_rpm == cfg.regen_fade_start_rpm
    assert p.speed_torque_map.regen_fade_end_rpm == cfg.regen_fade_end_rpm


def test_map_is_a_100kw_260nm_pmsm() -> None:
    """Constant 260 Nm up to about 3,670 rpm, then about 100 kW, never above either."""
    p = default_vehicle_params()
    for speed, motoring, _ in p.speed_torque_map.points:
        power_kw = speed * 2.0 * math.pi / 60.0 * motoring / 1e3
        assert motoring <= 260.0
        assert power_kw <= 100.0 * 1.05
        if speed <= 3670.0:
            assert motoring == 260.0
        else:
            assert power_kw == pytest.approx(100.0, rel=0.05)


def test_top_speed_fits_the_map() -> None:
    """The published 130 km/h top speed needs a motor speed inside the map (gear estimate)."""
    p = default_vehicle_params()
    wheel_radps = 130.0 / 3.6 / p.wheels.effective_radius_m
    motor_rpm = wheel_radps * p.transmission.reduction_ratio * 60.0 / (2.0 * math.pi)
    assert motor_rpm < p.speed_torque_map.points[-1][0]


def test_cornering_stiffness_is_the_pacejka_slope() -> None:
    """B*C*D at the nominal load is C_fo / C_ro (per tyre): numeric slope of (20) at 0."""
    p = default_vehicle_params()
    lat = p.tyres.lateral
    for c0, fz in ((lat.cornering_stiffness_front_n_per_rad, p.chassis.static_load_front_n),
                   (lat.cornering_stiffness_rear_n_per_rad, p.chassis.static_load_rear_n)):
        b = c0 / (lat.shape_factor_c * fz)
        h = 1e-6
        slope = (pacejka(h, b, lat.shape_factor_c, fz, lat.curvature_factor_e)
                 - pacejka(-h, b, lat.shape_factor_c, fz, lat.curvature_factor_e)) / (2 * h)
        assert slope == pytest.approx(c0, rel=1e-6)


def test_unmarked_value_is_refused() -> None:
    """A bare value (no source) is refused with its dotted path."""
    data = _raw()
    data["chassis"]["mass_kg"] = 1800.0
    problems = _problems(data)
    assert any(p.startswith("chassis.mass_kg = 1800.0: every parameter must be a table")
               for p in problems)


@pytest.mark.parametrize(
    ("source", "expect"),
    [
        ("guess: from a brochure", "source must be a string starting with"),
        ("published:", "source must be a string starting with"),
        ("estimate:", "source must be a string starting with"),
        ("published: yes", "a published value must say where it is published"),
        (42, "source must be a string starting with"),
    ],
)
def test_bad_marking_is_refused(source: object, expect: str) -> None:
    """A source without a valid published/estimate marking names the parameter."""
    data = _raw()
    data["tyres"]["lateral"]["load_sensitivity"]["source"] = source
    problems = _problems(data)
    assert any(p.startswith("tyres.lateral.load_sensitivity: ") and expect in p for p in problems)


def test_missing_source_and_value_are_refused() -> None:
    """A leaf with only a value, or only a source, is refused."""
    data = _raw()
    del data["brakes"]["gain_front_nm_per_bar"]["source"]
    del data["brakes"]["gain_rear_nm_per_bar"]["value"]
    problems = _problems(data)
    assert any(p.startswith("brakes.gain_front_nm_per_bar: source must be") for p in problems)
    assert "brakes.gain_rear_nm_per_bar: has a source but no value" in problems


def test_unknown_and_missing_parameters_are_named() -> None:
    """An extra key and a missing key are both reported by path."""
    data = _raw()
    data["chassis"]["roof_rack_kg"] = {"value": 5.0, "source": "estimate: a roof rack"}
    del data["steering"]["ratio"]
    problems = _problems(data)
    assert "chassis.roof_rack_kg: unknown parameter" in problems
    assert "steering.ratio: required parameter is missing" in problems


def test_invalid_values_are_named() -> None:
    """A negative mass and an lf beyond the wheelbase are refused with the reason."""
    data = _raw()
    bad_mass = copy.deepcopy(data)
    bad_mass["chassis"]["mass_kg"]["value"] = -5.0
    assert any(p.startswith("chassis.mass_kg = -5.0") for p in _problems(bad_mass))
    bad_lf = copy.deepcopy(data)
    bad_lf["chassis"]["cg_to_front_axle_m"]["value"] = 3.0
    assert any("cg_to_front_axle_m (3.0) must lie strictly inside the wheelbase" in p
               for p in _problems(bad_lf))
    bad_map = copy.deepcopy(data)
    bad_map["speed_torque_map"]["points"]["value"][6] = [6000.0, 250.0, 127.0]
    assert any("above motor.peak_power_kw" in p for p in _problems(bad_map))


def test_file_errors_are_reported(tmp_path: Path) -> None:
    """A missing file and a TOML syntax error raise ConfigError naming the file."""
    with pytest.raises(ConfigError, match="file not found"):
        load_vehicle_params(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[chassis\nmass_kg = 1", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"bad\.toml:\n  TOML syntax error"):
        load_vehicle_params(bad)


def test_edited_copy_loads_with_its_sources(tmp_path: Path) -> None:
    """A copy of the file with one value changed loads, and reports that value and source."""
    text = default_params_text().replace(
        'ratio = { value = 16.0, source = "estimate: overall steering ratio of a compact van, '
        'about 16" }',
        'ratio = { value = 15.0, source = "estimate: a quicker rack for this test" }',
    )
    path = tmp_path / "van.toml"
    path.write_text(text, encoding="utf-8")
    params, sources = load_vehicle_params_with_sources(path)
    assert params.steering.ratio == 15.0
    (entry,) = [s for s in sources if s.path == "steering.ratio"]
    assert (entry.kind, entry.reason) == ("estimate", "a quicker rack for this test")
