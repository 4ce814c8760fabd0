"""The production ESP executing the gateway's ``GW_BrakeRequest`` (generic YSC, section 4.2).

With ``ysc.mode = "generic"`` the gateway computes the corrective brake torques and the
ESP's hydraulic unit applies them, as it applies its own. The ESP trusts the request no
more than any other partner frame: the codec has checked E2E, DLC and range; here a
request counts only while it is fresh (at most :data:`TIMEOUT_CYCLES` ESP cycles plus
half a cycle old) and active. A stale or inactive request applies no pressure at all,
so a gateway that stops or hangs leaves no brake applied. Torques (Nm at the wheel)
become pressures with the axle's brake gain (Nm/bar), bounded by the pump's maximum
pressure.

Pure code: no clock, no I/O; time comes in as ``now_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from gateway.sim.ecus.wheels import ZERO_QUAD, Quad
from gateway.sim.params import VehicleParams
from gateway.wire.frames import BrakeRequest

# Cycles of GW_BrakeRequest (10 ms) the ESP bridges before it drops the request: the
# same 3 cycles the gateway allows the ESP's own frames.
TIMEOUT_CYCLES: Final = 3
BRAKE_REQUEST_CYCLE_S: Final = 0.01  # DBC GenMsgCycleTime of GW_BrakeRequest
TIMEOUT_S: Final = (TIMEOUT_CYCLES + 0.5) * BRAKE_REQUEST_CYCLE_S


@dataclass(frozen=True, slots=True)
class BrakeGains:
    """Brake torque per pressure (Nm/bar) per axle, and the largest pressure (bar)."""

    front_nm_per_bar: float
    rear_nm_per_bar: float
    max_pressure_bar: float

    @classmethod
    def for_vehicle(cls, params: VehicleParams) -> BrakeGains:
        """Return the ESP's coding of the brake system of ``params``."""
        b = params.brakes
        return cls(b.gain_front_nm_per_bar, b.gain_rear_nm_per_bar, b.max_pressure_bar)

    def pressures_bar(self, torques_nm: tuple[float, float, float, float]) -> Quad:
        """Pressure per wheel (bar) for brake torques FL, FR, RL, RR (Nm at the wheel)."""
        fl, fr, rl, rr = torques_nm
        top = self.max_pressure_bar
        return Quad(min(fl / self.front_nm_per_bar, top), min(fr / self.front_nm_per_bar, top),
                    min(rl / self.rear_nm_per_bar, top), min(rr / self.rear_nm_per_bar, top))


class BrakeRequestExecutor:
    """The latest valid ``GW_BrakeRequest`` and the pressures it asks for."""

    def __init__(self, gains: BrakeGains) -> None:
        self._gains = gains
        self._request: BrakeRequest | None = None
        self._received_s = -math.inf
        self.executed_cycles = 0  # ESP cycles in which a request applied pressure

    def on_request(self, frame: BrakeRequest, now_s: float) -> None:
        """Take a request that passed the codec, received at ``now_s`` (s)."""
        self._request = frame
        self._received_s = now_s

    def pressures_bar(self, now_s: float) -> Quad:
        """Pressure per wheel (bar) the fresh, active request asks for at ``now_s`` (s)."""
        req = self._request
        if req is None or not req.active or now_s - self._received_s > TIMEOUT_S:
            return ZERO_QUAD
        self.executed_cycles += 1
        return self._gains.pressures_bar((req.fl_nm, req.fr_nm, req.rl_nm, req.rr_nm))

    def reset(self) -> None:
        """Forget the request (ignition)."""
        self._request = None
        self._received_s = -math.inf
