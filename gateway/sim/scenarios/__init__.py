"""The scenarios of the closed loop, by name (``asr-gateway sim SCENARIO``)."""

from __future__ import annotations

from gateway.sim.scenarios.base import Scenario
from gateway.sim.scenarios.dlc import DLC
from gateway.sim.scenarios.launch import LAUNCH_LOW_MU, LAUNCH_SPLIT_MU
from gateway.sim.scenarios.msr import MSR_LOW_MU
from gateway.sim.scenarios.sis import SIS
from gateway.sim.scenarios.swd import SWD

SCENARIOS: dict[str, Scenario] = {s.name: s for s in (LAUNCH_LOW_MU, LAUNCH_SPLIT_MU,
                                                       MSR_LOW_MU, SIS, SWD, DLC)}

__all__ = ["SCENARIOS", "Scenario"]
