"""msr-low-mu: lift-off with full regeneration on µ 0.1, MSR as a continuous regen limit.

Before the MSR floor could be negative, the ESP could only switch regeneration off:
over 5 s regen toggled between 0 and about -54 Nm 23 times (5 MSR transitions in one
second), the front slip dipped to -9.5 % at every re-lock (-10.9 % at lift-off), and
the motor regenerated 19.0 kJ, 29 % of the µ-limited bound. The synthetic trace below
reproduces that pattern and must fail the criteria.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.sim.params import GRAVITY_MPS2, RPM_TO_RADPS, default_vehicle_params
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioError, ScenarioOptions
from gateway.sim.scenarios.msr import (
    SLIP_LIMIT,
    most_transitions_in_window,
    mu_limited_front_force_n,
    regen_bound_j,
    regenerated_j,
)
from gateway.sim.trace import FloatArray, read_csv

SCENARIO = SCENARIOS["msr-low-mu"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One run of ``asr-gateway sim msr-low-mu`` with plots, shared by the tests below."""
    out = tmp_path_factory.mktemp("msr")
    assert main(["sim", "msr-low-mu", "--out", str(out)]) == 0  # exit 0: every criterion
    return out


def measured(summary: dict[str, object], prefix: str) -> float:
    criteria = summary["criteria"]
    assert isinstance(criteria, list)
    for c in criteria:
        if c["name"].startswith(prefix):
            assert c["passed"] is not False, c
            return float(c["measured"])
    raise AssertionError(prefix)


@pytest.mark.slow  # a 6.5 s closed-loop run with plots: 4-10 s of wall time
def test_msr_low_mu_passes_with_a_continuous_regen_limit(run_dir: Path) -> None:
    """Slip within -12 %, one MSR transition, at least 60 % of the µ-limited energy."""
    summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
    assert summary["passed"] is True
    assert measured(summary, "deepest front wheel slip") >= SLIP_LIMIT * 100.0
    assert measured(summary, "MSR on/off transitions") <= 1
    assert (run_dir / "msr.png").stat().st_size > 0
    trace = read_csv(run_dir / "trace.csv")
    coast = trace["t_s"] >= 0.5  # after the first lock has been caught
    floor = trace["msr_torque_pct"][coast]
    torque = trace["motor_torque_nm"][coast]
    assert np.all(trace["msr_request"][coast] == 1.0)
    assert float(np.median(floor)) < 0.0  # a partial regeneration limit, not 0 Nm
    assert float(np.max(torque)) < -10.0  # regeneration never switched off
    assert float(np.min(torque)) > float(np.max(trace["driver_demand_nm"][coast]))


def old_on_off_trace() -> dict[str, FloatArray]:
    """The earlier closed loop: regen off while MSR holds, then back to -54 Nm, at 2.3 Hz."""
    p = default_vehicle_params()
    t = np.arange(0.0, 5.0 + 1e-9, 0.01)
    vx = 13.9 - 0.25 * t
    phase = np.mod(t, 0.43)
    msr = (phase < 0.3).astype(float)  # MSR held for 0.3 s ...
    torque = np.where(msr > 0.5, 0.0, -54.0 * (phase - 0.3) / 0.13)  # ... then regen ramps
    slip = np.where(msr > 0.5, -0.005, -0.095 * (phase - 0.3) / 0.13)
    ratio = p.transmission.reduction_ratio / p.wheels.effective_radius_m
    return {"t_s": t, "vx_mps": vx, "msr_request": msr, "motor_torque_nm": torque,
            "motor_speed_rpm": vx * ratio / RPM_TO_RADPS, "slip_fl": slip, "slip_fr": slip,
            "driver_demand_nm": np.full_like(t, -120.0)}


def test_the_old_on_off_msr_fails_the_criteria() -> None:
    """Regen toggling 0 / -54 Nm: too many MSR transitions and too little energy."""
    p = default_vehicle_params()
    setup = SCENARIO.setup(ScenarioOptions(), p)
    verdict = {c.name: c for c in SCENARIO.evaluate(old_on_off_trace(), setup, p)}
    transitions = verdict["MSR on/off transitions in any 1 s"]
    assert transitions.passed is False
    assert transitions.measured is not None
    assert transitions.measured >= 4
    energy = verdict["regenerated energy (motor shaft)"]
    assert energy.passed is False
    assert verdict["deepest front wheel slip"].passed is True  # slip alone hides it


def test_mu_limited_force_includes_the_load_transfer_it_causes() -> None:
    """F = µ Fz_front(F): the static front load plus h F / L, solved for F."""
    p = default_vehicle_params()
    c = p.chassis
    mu = 0.1
    static = c.mass_kg * GRAVITY_MPS2 * c.cg_to_rear_axle_m / c.wheelbase_m
    expected = mu * static / (1.0 - mu * c.cg_height_m / c.wheelbase_m)
    assert mu_limited_front_force_n(p, mu) == pytest.approx(expected, rel=1e-9)
    assert mu * static < expected < 1.03 * mu * static


def test_regen_bound_is_force_times_distance_capped_by_the_driver() -> None:
    """Constant speed: bound = F v T; a small driver demand caps it at the demand's force."""
    p = default_vehicle_params()
    t = np.linspace(0.0, 2.0, 201)
    trace = {"t_s": t, "vx_mps": np.full_like(t, 10.0),
             "driver_demand_nm": np.full_like(t, -500.0)}
    force = mu_limited_front_force_n(p, 0.1)
    assert regen_bound_j(trace, p, 0.1) == pytest.approx(force * 10.0 * 2.0)
    trace["driver_demand_nm"] = np.full_like(t, -10.0)
    tr = p.transmission
    driver_n = 10.0 * tr.reduction_ratio / (tr.efficiency * p.wheels.effective_radius_m)
    assert driver_n < force
    assert regen_bound_j(trace, p, 0.1) == pytest.approx(driver_n * 20.0)


def test_regenerated_energy_counts_regeneration_only() -> None:
    """-T w integrated; motoring intervals add nothing."""
    t = np.linspace(0.0, 1.0, 101)
    rpm = np.full_like(t, 3000.0)
    torque = np.where(t < 0.5, -20.0, 20.0)
    got = regenerated_j({"t_s": t, "motor_torque_nm": torque, "motor_speed_rpm": rpm})
    assert got == pytest.approx(20.0 * 3000.0 * RPM_TO_RADPS * 0.5, rel=0.02)


def test_transitions_are_counted_in_the_busiest_window() -> None:
    """Edges either way count; the largest number within any 1 s window is reported."""
    n = np.arange(300)
    t = n * 0.01
    assert most_transitions_in_window(t, np.ones_like(t), 1.0) == 0
    on_once = (n >= 5).astype(float)
    assert most_transitions_in_window(t, on_once, 1.0) == 1
    toggling = ((n // 20) % 2 == 0).astype(float)  # an edge every 0.2 s
    assert most_transitions_in_window(t, toggling, 1.0) == 5
    assert most_transitions_in_window(t, toggling, 0.5) == 3


def test_bad_options_are_refused_with_the_reason() -> None:
    """Friction, speed and SWD-only options outside the scenario are named."""
    p = default_vehicle_params()
    with pytest.raises(ScenarioError, match="--mu 2"):
        SCENARIO.setup(ScenarioOptions(mu=(2.0,)), p)
    with pytest.raises(ScenarioError, match="--speed-kph"):
        SCENARIO.setup(ScenarioOptions(speed_kph=150.0), p)
    with pytest.raises(ScenarioError, match="--amplitude"):
        SCENARIO.setup(ScenarioOptions(amplitude=2.0), p)

