"""Hostile traffic against the gateway's receive path and core, on virtual time.

Hypothesis draws sequences of valid, replayed, bit-flipped, CAN FD, remote, error,
oversized and malformed frames and mixes them into the genuine 10 ms streams of the
ESP, the VCU and the inverter. Each sequence goes through the service's frame rules
(:class:`gateway.node.GatewayNode`: acceptance set, codec receiver with counters and
CRC, event path, cycle) and core (supervision, adaptation, monitor). Error frames and
extended ids do not reach the core, as on the service's bus. Invariants:

- no exception escapes;
- the command never exceeds the monitor's permissible torque, nor falls below its
  lowest, by more than the tolerance, and the monitor never trips (a hostile partner
  degrades the service, never trips a latched fault by itself);
- the command never rises faster than the recovery rate (the driver's demand is
  constant, so every rise is a recovery);
- the genuine ESP's reduction is never cancelled silently: the command stays within
  the genuine request unless a fault of the ESP stream is set or the gateway reports
  intervention impossible (then the ESP knows that engine intervention is
  unavailable, and the torque comes back as a ramp or goes to zero);
  when that fault clears, a slow-path request takes hold again through the slow-path
  lag from the torque then in effect, as the mimic mode promises the ESP;
- after clean traffic the gateway is NORMAL again.

``make test`` runs a bounded number of examples; ``make fuzz`` runs many more
(``FUZZ_EXAMPLES``).
"""

from __future__ import annotations

import math
import os
import random
from dataclasses import dataclass, field

import can
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from gateway.config import GatewayConfig
from gateway.core import CoreOutput
from gateway.node import GatewayNode
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    GatewayState,
    InterventionState,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

pytestmark = pytest.mark.fuzz

CODEC = Codec()
CFG = GatewayConfig()
CYCLE_S = 0.01
DEMAND_NM = 150.0
SPEED_RPM = 2000.0
RISE_NM_PER_S = CFG.adaptation.recovery_rate_nm_per_s
TOL_NM = CFG.monitor.tolerance_nm
TAU_S = CFG.adaptation.slow_path_time_constant_s
EPS_NM = 1e-6
# make test: a bounded budget (about a minute on the CI machine); make fuzz: long.
EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "60"))
ATTACK_CYCLES = 60  # 0.6 s of mixed traffic per example
CLEAN_CYCLES = 150  # 1.5 s of clean traffic: more than any recovery rule needs

def _request(*, asr: bool, fast: float, slow: float) -> AsrRequest:
    return AsrRequest(asr_request=asr, msr_request=False, esp_intervention_active=asr,
                      torque_reduction_fast_pct=fast, torque_reduct_slow_pct=slow,
                      msr_torque_pct=0.0)


# The slow-path request has settled to within this of its target after the start-up.
LIMIT_MARGIN_NM = 1.0
REQUESTS = {
    "none": _request(asr=False, fast=100.0, slow=100.0),
    "asr": _request(asr=True, fast=30.0, slow=30.0),
    "slow": _request(asr=True, fast=100.0, slow=30.0),
}
# The frames an attacker replays: ASR frames without a request, captured earlier.
CAPTURE_REQUEST = REQUESTS["none"]
KINDS = ("replay", "burst", "flip", "fd", "remote", "error", "oversized", "short",
         "extended", "random_id", "forged_counter")


@dataclass
class Partners:
    """The genuine ESP, VCU and inverter, each with its own alive counter."""

    request: AsrRequest
    tx: Transmitter = field(default_factory=lambda: Transmitter(CODEC))
    actual_nm: float = 0.0

    def frames(self) -> list[can.Message]:
        """One cycle of genuine frames."""
        return [
            self.tx.encode(self.request),
            self.tx.encode(VcuDemand(DriveDirection.FORWARD, brake_pedal_pressed=False,
                                     driver_torque_demand_nm=DEMAND_NM,
                                     accelerator_pedal_pct=50.0)),
            self.tx.encode(InverterStatus(InverterState.RUNNING, SPEED_RPM, self.actual_nm,
                                          self.actual_nm / 0.65, 0)),
            self.tx.encode(InverterElectrical(400.0, 10.0, 60.0, 50.0, 100.0)),
        ]


def _captured() -> list[can.Message]:
    """16 ASR frames without a request, counters 0..15, as an attacker records them."""
    tx = Transmitter(CODEC)
    return [tx.encode(CAPTURE_REQUEST) for _ in range(16)]


CAPTURED = _captured()


def _hostile(kind: str, rng: random.Random, genuine: list[can.Message]) -> list[can.Message]:
    """Frames of one attack of ``kind``, built from this cycle's genuine frames."""
    base = rng.choice(genuine)
    data = bytearray(base.data)
    if kind == "replay":
        return [_copy(rng.choice(CAPTURED))]
    if kind == "burst":  # the captured frames that follow the genuine counter
        counter = genuine[0].data[1] & 0x0F
        return [_copy(CAPTURED[(counter + k) % 16]) for k in range(1, rng.randint(2, 16))]
    if kind == "flip":
        bit = rng.randrange(64)
        data[bit // 8] ^= 1 << (bit % 8)
        return [can.Message(arbitration_id=base.arbitration_id, data=bytes(data),
                            is_extended_id=False)]
    if kind == "fd":  # a forged CAN FD frame with a valid CRC and the next counter
        forged = CODEC.encode(_request(asr=True, fast=10.0, slow=10.0),
                              ((genuine[0].data[1] & 0x0F) + 1) % 16)
        return [can.Message(arbitration_id=forged.arbitration_id, data=forged.data,
                            is_fd=True, is_extended_id=False)]
    if kind == "remote":
        return [can.Message(arbitration_id=base.arbitration_id, is_remote_frame=True, dlc=8,
                            is_extended_id=False)]
    if kind == "error":
        return [can.Message(arbitration_id=rng.choice([0x0C0, 0x040, 0x004, 0x0A0]),
                            is_error_frame=True, data=bytes(rng.randbytes(8)))]
    if kind == "oversized":
        return [can.Message(arbitration_id=base.arbitration_id,
                            data=bytes(data) + rng.randbytes(rng.randint(1, 56)),
                            is_fd=rng.random() < 0.5, is_extended_id=False)]
    if kind == "short":
        return [can.Message(arbitration_id=base.arbitration_id,
                            data=bytes(data[: rng.randrange(8)]), is_extended_id=False)]
    if kind == "extended":
        return [can.Message(arbitration_id=base.arbitration_id, data=bytes(data),
                            is_extended_id=True)]
    if kind == "random_id":
        return [can.Message(arbitration_id=rng.randrange(0x800), data=rng.randbytes(8),
                            is_extended_id=False)]
    # forged_counter: garbage content with the next counter but no valid CRC
    data[1] = (data[1] & 0xF0) | ((data[1] + 1) & 0x0F)
    return [can.Message(arbitration_id=base.arbitration_id, data=bytes(data),
                        is_extended_id=False)]


def _copy(msg: can.Message) -> can.Message:
    return can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                       is_extended_id=False)


@dataclass
class Run:
    """Drives a GatewayNode on virtual time and checks every output."""

    gw: GatewayNode = field(default_factory=lambda: GatewayNode(CFG, CODEC))
    t: float = 0.0
    cycles: int = 0
    last: CoreOutput | None = None
    limit_nm: float = float("inf")  # the genuine request's torque (inf: none)
    slow_only: bool = False  # the genuine request acts through the slow path alone
    bound_nm: float = float("inf")  # what the genuine request allows at this moment

    def deliver(self, msg: can.Message, t: float) -> None:
        msg.timestamp = t
        self.gw.on_message(msg, t)
        self._check()

    def tick(self, partners: Partners) -> CoreOutput:
        self.gw.cycle(self.t, self.cycles)
        self.cycles += 1
        out = self._check()
        assert out is not None
        # The inverter follows the command one frame later, as a compliant one does.
        partners.actual_nm = out.inverter_command.torque_command_nm
        return out

    def _check(self) -> CoreOutput | None:
        out = self.gw.last_output
        if out is None or out is self.last:
            return out
        cmd = out.inverter_command.torque_command_nm
        d = out.diagnostics
        assert cmd <= d.permissible_nm + TOL_NM + EPS_NM, (cmd, d)
        assert cmd >= d.lowest_permissible_nm - TOL_NM - EPS_NM, (cmd, d)
        assert not out.faults.monitor_trip
        # The ESP is told when its request is not executed: a fault of its stream, or
        # intervention impossible (another sender's fault brings the drive to zero).
        esp_fault = (out.faults.esp_request_lost or out.faults.esp_request_invalid
                     or out.torque_feedback.intervention_state is InterventionState.FAULT)
        if esp_fault:
            self.bound_nm = max(cmd, self.limit_nm)  # the lag restarts from here
        elif self.slow_only and self.last is not None:
            dt = d.time_s - self.last.diagnostics.time_s
            self.bound_nm += (self.limit_nm - self.bound_nm) * (1.0 - math.exp(-dt / TAU_S))
        else:
            self.bound_nm = self.limit_nm
        assert cmd <= self.bound_nm + LIMIT_MARGIN_NM or esp_fault, (cmd, d, out.faults)
        if self.last is not None:
            dt = min(d.time_s - self.last.diagnostics.time_s, 0.02)
            rise = cmd - self.last.inverter_command.torque_command_nm
            assert rise <= RISE_NM_PER_S * dt + EPS_NM, (rise, dt, d)
        self.last = out
        return out


@settings(max_examples=EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
# Found by this test: a slow-path request that takes hold again after the ESP fault clears,
# and an ESP stream that recovers while the inverter is lost (the drive ramps to zero).
@example(request="asr", attacks=[("replay", 0, 0), ("replay", 0, 0), ("replay", 0, 0),
                                 ("remote", 30, 20852), ("replay", 24, 219643124),
                                 ("replay", 9, 0), ("remote", 18, 593), ("remote", 27, 1127)])
# A replay with a wrong counter made the sender's next frame a counter error, and the
# capture's following frame then passed as the sender (Receiver kept the wrong counter).
@example(request="asr", attacks=[("replay", 39, 1), ("replay", 40, 6)])
@example(request="slow", attacks=[("replay", 15, 4100), ("replay", 23, 0), ("replay", 29, 0),
                                  ("replay", 34, 0), ("replay", 50, 0), ("replay", 54, 0),
                                  ("burst", 39, 0)])
@given(request=st.sampled_from(sorted(REQUESTS)),
       attacks=st.lists(st.tuples(st.sampled_from(KINDS), st.integers(0, ATTACK_CYCLES - 1),
                                  st.integers(0, 2**32 - 1)),
                        min_size=1, max_size=80))
def test_hostile_traffic_never_lifts_torque_or_trips_and_clean_traffic_recovers(
        request: str, attacks: list[tuple[str, int, int]]) -> None:
    """The invariants of the module docstring, for any mix of hostile frames."""
    partners = Partners(REQUESTS[request])
    run = Run()
    by_cycle: dict[int, list[tuple[str, int]]] = {}
    for kind, cycle, seed in attacks:
        by_cycle.setdefault(cycle, []).append((kind, seed))
    # Start-up: clean traffic until the command has ramped to the demand or the limit.
    for _ in range(CLEAN_CYCLES):
        _clean_cycle(run, partners)
    if partners.request.asr_request:
        run.limit_nm = run.bound_nm = partners.request.torque_reduct_slow_pct / 100.0 * (
            CFG.adaptation.fixed_reference_torque_nm)
        run.slow_only = partners.request.torque_reduction_fast_pct >= 100.0
    for cycle in range(ATTACK_CYCLES):
        genuine = partners.frames()
        run.t = round(run.t + CYCLE_S, 9)
        for k, msg in enumerate(genuine):
            run.deliver(msg, run.t + k * 1e-4)
            for kind, seed in by_cycle.get(cycle, []):
                rng = random.Random(seed + k)
                if k == 0 or kind not in ("replay", "burst"):
                    for j, bad in enumerate(_hostile(kind, rng, genuine)):
                        run.deliver(bad, run.t + k * 1e-4 + (j + 1) * 1e-5)
        run.t = round(run.t + 0.005, 9)
        run.tick(partners)
        run.t = round(run.t - 0.005, 9)
    for _ in range(CLEAN_CYCLES):
        out = _clean_cycle(run, partners)
    assert out.gateway_state is GatewayState.NORMAL, out.faults


def _clean_cycle(run: Run, partners: Partners) -> CoreOutput:
    run.t = round(run.t + CYCLE_S, 9)
    for k, msg in enumerate(partners.frames()):
        run.deliver(msg, run.t + k * 1e-4)
    run.t = round(run.t + 0.005, 9)
    out = run.tick(partners)
    run.t = round(run.t - 0.005, 9)
    return out
