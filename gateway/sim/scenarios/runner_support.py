"""Shared set-up of the ``sim`` and ``vehicle`` commands: parameters, options, SWD's A."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from pathlib import Path

from gateway.config import GatewayConfig
from gateway.sim.params import VehicleParams, default_vehicle_params, load_vehicle_params
from gateway.sim.scenarios.base import ScenarioError, ScenarioOptions


def load_params(path: Path | None) -> VehicleParams:
    """Load the vehicle parameters: the shipped file or ``path`` (ConfigError)."""
    return default_vehicle_params() if path is None else load_vehicle_params(path)


def options_from_args(args: argparse.Namespace) -> ScenarioOptions:
    """Scenario options from the parsed ``--mu/--speed-kph/--amplitude/--a-deg/--no-asr``."""
    return ScenarioOptions(
        mu=args.mu,
        speed_kph=args.speed_kph,
        amplitude=args.amplitude,
        swa_a_deg=args.a_deg,
        asr=not args.no_asr,
    )


def resolve_swd_a(scenario: str, options: ScenarioOptions, params: VehicleParams,
                  cfg: GatewayConfig, report: Callable[[str], object]) -> ScenarioOptions:
    """For ``swd`` without ``--a-deg``: find A with an offline SIS at the same speed and mu.

    Other scenarios get ``options`` back unchanged. Raises :class:`ScenarioError` when
    the SIS finds no A.
    """
    if scenario != "swd" or options.swa_a_deg is not None:
        return options
    from gateway.sim.run.offline import run_offline  # noqa: PLC0415 - avoid an import cycle
    from gateway.sim.scenarios.sis import SIS, a_from_criteria  # noqa: PLC0415

    report("swd: no --a-deg given, finding A with an offline sis first")
    sis_options = dataclasses.replace(options, amplitude=None, swa_a_deg=None)
    result = run_offline(SIS, sis_options, params=params, cfg=cfg)
    a_deg = a_from_criteria(result.criteria)
    if a_deg is None:
        msg = "the sis run found no A (0.375 g not reached); give --a-deg"
        raise ScenarioError(msg)
    report(f"sis: A = {a_deg:.1f} deg")
    return dataclasses.replace(options, swa_a_deg=a_deg)
