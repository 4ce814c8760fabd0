"""Run the gateway under the scheduling of its systemd unit, as systemd would.

The benchmarks measure the service as it is deployed: ``deploy/asr-gateway.service``
gives it a real-time policy (``CPUSchedulingPolicy``/``CPUSchedulingPriority``) and a
nice value. systemd sets them before the service starts; here they are applied to every
thread of the started process. Without the privilege (not root, no CAP_SYS_NICE) the
gateway runs with the default policy, and the benchmark says so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

UNIT = Path(__file__).resolve().parents[1] / "deploy" / "asr-gateway.service"
_POLICIES = {"fifo": os.SCHED_FIFO, "rr": os.SCHED_RR}


@dataclass(frozen=True, slots=True)
class Scheduling:
    """The scheduling settings of a unit's [Service] section."""

    policy: str | None  # "fifo", "rr", or None for the default (other)
    priority: int  # real-time priority, 1..99 (0 without a real-time policy)
    nice: int


def unit_settings(unit: Path = UNIT) -> list[tuple[str, str, str]]:
    """Every ``Key=Value`` line of ``unit`` as (section, key, value), in file order."""
    section = ""
    out = []
    for raw in unit.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.append((section, key.strip(), value.strip()))
    return out


def unit_scheduling(unit: Path = UNIT) -> Scheduling:
    """Read ``CPUSchedulingPolicy``, ``CPUSchedulingPriority`` and ``Nice`` of ``unit``."""
    values = {key: value for section, key, value in unit_settings(unit) if section == "Service"}
    policy = values.get("CPUSchedulingPolicy")
    if policy not in (None, *_POLICIES):
        msg = f"{unit}: CPUSchedulingPolicy={policy} is not fifo or rr"
        raise ValueError(msg)
    priority = int(values.get("CPUSchedulingPriority", "1" if policy else "0"))
    return Scheduling(policy, priority, int(values.get("Nice", "0")))


def apply(pid: int, sched: Scheduling) -> str:
    """Give every thread of ``pid`` the scheduling ``sched``; describe what it got."""
    tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    got: list[str] = []
    try:
        for tid in tids:
            os.setpriority(os.PRIO_PROCESS, tid, sched.nice)
        got.append(f"nice {sched.nice}")
    except PermissionError:
        got.append("default nice (not permitted)")
    if sched.policy is not None:
        try:
            for tid in tids:
                os.sched_setscheduler(tid, _POLICIES[sched.policy],
                                      os.sched_param(sched.priority))
            got.insert(0, f"SCHED_{sched.policy.upper()} {sched.priority}")
        except PermissionError:
            got.insert(0, "default policy (real-time not permitted)")
    return ", ".join(got)


def realtime_priority(pid: int) -> int:
    """The real-time priority ``pid`` runs at now (0: not real-time)."""
    if os.sched_getscheduler(pid) in _POLICIES.values():
        return os.sched_getparam(pid).sched_priority
    return 0
