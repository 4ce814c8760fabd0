"""Test rig for the core: builds decoded frames and runs cycles against a simple inverter.

The inverter model reports, as its actual torque, the command of the previous cycle
(one frame of transport delay), unless a test overrides the actual torque. With
``honour_limits`` it is a compliant inverter: it applies the command clipped to the
command's own motoring and regen limits (:func:`applied_torque_nm`), and nothing while
disabled or in standby.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from gateway.config import GatewayConfig
from gateway.core import CoreOutput, GatewayCore
from gateway.core.adaptation import AdaptationStep, adapt
from gateway.wire.decode_result import Decoded, DecodeError, DecodeErrorKind
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterMode,
    InverterState,
    InverterStatus,
    VcuDemand,
)

CYCLE_S = 0.01
IDS = {"ASR": 0xA0, "VCU_Demand": 0xC0, "INV_Status": 0x110, "INV_Electrical": 0x111}
NO_REQUEST = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                        msr_torque_pct=0.0)


def decoded(name: str, frame: Frame, t_s: float = 0.0) -> Decoded[Frame]:
    """A frame as the codec's receiver returns it after all checks passed."""
    return Decoded(name, IDS[name], frame, 0, t_s)


def rejected(name: str | None, kind: DecodeErrorKind, t_s: float = 0.0) -> DecodeError:
    """A frame as the codec rejects it."""
    return DecodeError(name, IDS.get(name or "", 0x7FF), kind, "test", t_s)


def asr(fast: float = 100.0, slow: float = 100.0, *, on: bool = True) -> AsrRequest:
    """An ASR reduction request (percent of the reference torque)."""
    return replace(NO_REQUEST, asr_request=on, torque_reduction_fast_pct=fast,
                   torque_reduct_slow_pct=slow)


def msr(pct: float) -> AsrRequest:
    """An MSR torque increase request (percent of the reference torque)."""
    return replace(NO_REQUEST, msr_request=True, msr_torque_pct=pct)


def torque_bounds_nm(cmd: InverterCommand, speed_rpm: float,
                     direction: DriveDirection) -> tuple[float, float]:
    """(largest positive, largest negative magnitude) physical torque the limits allow, Nm.

    Motoring is torque with the rotation, regen torque against it; at standstill the
    selected drive direction counts as the rotation.
    """
    rotation = speed_rpm if speed_rpm != 0.0 else (
        -1.0 if direction == DriveDirection.REVERSE else 1.0)
    if rotation > 0.0:
        return cmd.motoring_torque_limit_nm, cmd.regen_torque_limit_nm
    return cmd.regen_torque_limit_nm, cmd.motoring_torque_limit_nm


def applied_torque_nm(cmd: InverterCommand, speed_rpm: float,
                      direction: DriveDirection) -> float:
    """Torque (Nm) a compliant inverter applies: the command within its limits, 0 when off."""
    if not cmd.enable or cmd.mode is not InverterMode.TORQUE:
        return 0.0
    positive, negative = torque_bounds_nm(cmd, speed_rpm, direction)
    return min(max(cmd.torque_command_nm, -negative), positive)


@dataclass
class Rig:
    """Drives a :class:`GatewayCore` in 10 ms cycles with all four inputs."""

    cfg: GatewayConfig = field(default_factory=GatewayConfig)
    adaptation_step: AdaptationStep = adapt
    t: float = 0.0
    speed_rpm: float = 2000.0
    demand_nm: float = 150.0
    direction: DriveDirection = DriveDirection.FORWARD
    request: AsrRequest = NO_REQUEST
    derate_pct: float = 100.0
    dc_voltage_v: float = 400.0
    inverter_state: InverterState = InverterState.RUNNING
    fault_code: int = 0
    actual_override_nm: float | None = None
    honour_limits: bool = False  # the inverter clips the command to the limits it is sent
    shutting_down: bool = False  # step() calls shutdown() instead of tick()
    send: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(IDS, True))
    # Messages sent as codec rejections of this kind instead of their frame.
    errors: dict[str, DecodeErrorKind] = field(default_factory=dict)
    actual_nm: float = 0.0  # what the next INV_Status reports
    reported_actual_nm: float = 0.0  # what the last INV_Status reported
    reported_speed_rpm: float = 0.0  # the speed in the last INV_Status the core accepted
    outputs: list[CoreOutput] = field(default_factory=list)  # every output, events included
    ticks: list[CoreOutput] = field(default_factory=list)  # the tick outputs, one per cycle
    # Every call made to the core, in order: (result or None for a tick, now_s); a replay
    # of a run with ``shutting_down`` must call shutdown() where this says tick.
    calls: list[tuple[Decoded[Frame] | DecodeError | None, float]] = field(default_factory=list)
    core: GatewayCore = field(init=False)

    def __post_init__(self) -> None:
        self.core = GatewayCore(self.cfg, adaptation_step=self.adaptation_step)

    def frames(self) -> list[Decoded[Frame] | DecodeError]:
        """The receive results of one cycle: frames switched on, rejections where asked."""
        if self.send["INV_Status"] and "INV_Status" not in self.errors:
            self.reported_actual_nm = self.actual_nm
            self.reported_speed_rpm = self.speed_rpm
        all_frames: list[tuple[str, Frame]] = [
            ("ASR", self.request),
            ("VCU_Demand", VcuDemand(self.direction, brake_pedal_pressed=False,
                                           driver_torque_demand_nm=self.demand_nm,
                                           accelerator_pedal_pct=50.0)),
            ("INV_Status", InverterStatus(self.inverter_state, self.speed_rpm, self.actual_nm,
                                          self.actual_nm / 0.65, self.fault_code)),
            ("INV_Electrical", InverterElectrical(self.dc_voltage_v, 0.0, 60.0, 50.0,
                                                  self.derate_pct)),
        ]
        return [rejected(n, self.errors[n], self.t) if n in self.errors else decoded(n, f, self.t)
                for n, f in all_frames if self.send[n]]

    def step(self) -> CoreOutput:
        """One cycle: deliver the frames, tick; the inverter then follows the command."""
        self.t = round(self.t + CYCLE_S, 9)
        for frame in self.frames():
            self.calls.append((frame, self.t))
            out = self.core.on_frame(frame, self.t)
            if out is not None:
                self.outputs.append(out)
        self.calls.append((None, self.t))
        out = self.core.shutdown(self.t) if self.shutting_down else self.core.tick(self.t)
        self.outputs.append(out)
        self.ticks.append(out)
        if self.actual_override_nm is not None:
            self.actual_nm = self.actual_override_nm
        elif self.honour_limits:
            self.actual_nm = applied_torque_nm(out.inverter_command, self.reported_speed_rpm,
                                               self.direction)
        else:
            self.actual_nm = out.inverter_command.torque_command_nm
        return out

    def inject(self, result: Decoded[Frame] | DecodeError) -> CoreOutput | None:
        """Deliver one extra receive result at the present time."""
        self.calls.append((result, self.t))
        out = self.core.on_frame(result, self.t)
        if out is not None:
            self.outputs.append(out)
        return out

    def commands(self, since: int = 0) -> list[float]:
        """Torque commands (Nm) of the ticks from cycle index ``since`` on."""
        return [o.inverter_command.torque_command_nm for o in self.ticks[since:]]

    def run(self, seconds: float) -> CoreOutput:
        """Run whole cycles for ``seconds``; the last tick's output."""
        out = self.step()
        for _ in range(round(seconds / CYCLE_S) - 1):
            out = self.step()
        return out

    def start(self) -> CoreOutput:
        """Run until the start-up ramp has brought the command to the demand (1 s)."""
        return self.run(1.0)

    def events(self, since: int = 0) -> list[tuple[str, str]]:
        """(kind, name) of every event in the outputs from index ``since`` on."""
        return [(e.kind.value, e.name) for o in self.outputs[since:] for e in o.events]
