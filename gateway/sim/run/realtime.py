"""The vehicle process in real time on a python-can bus (``asr-gateway vehicle``).

The same :class:`~gateway.sim.ecus.vehicle.SimVehicle` as offline. The gateway is a
separate ``asr-gateway run`` process on the same bus.

Pacing: physics step ``k`` is due at ``t0 + k * 1 ms`` on the monotonic clock. The
deadline comes from ``k``, never from the previous wake-up, so the schedule does not
drift. The loop sleeps until each deadline. A step that starts more than
``MISSED_TOLERANCE_S`` after its deadline counts as a missed deadline. A short delay
is caught up by running the next steps without sleeping. A stall longer than
``STALL_REBASE_S`` (the process got no CPU: on a loaded two-core machine that happens
for 50-150 ms) is not caught up. Running that much physics in a burst against a
gateway command from before the stall would show the controller a vehicle it never
had a chance to control. The grid is moved by the stall instead, the physics waits
with the rest of the machine, and the stall is counted and reported. Every 10th step
(the DBC cycle time of every frame) the ECUs send their frames, but never one message
sooner than :data:`MIN_FRAME_SPACING_S` after its last frame: a catch-up after a short
delay skips the activations it missed, like an ECU's frame task, instead of sending
them back to back (a burst the gateway's arrival-rate supervision takes for a flood).
Received frames are drained without blocking after every step.

Start-up: the gateway must be running. Until the ESP sees the gateway's feedback and
limits fresh (its counterpart is alive), the inverter has a command and
GW_Diagnostics reports NORMAL (DEGRADED with only the ESP request lost under
``--no-asr``), the vehicle sends its frames every 10 ms with the physics held at
t = 0. Then the scenario starts. The wait is bounded by ``connect_timeout_s``.

``--no-asr``: the ESP's ``ASR`` frames are not put on the bus (see
:mod:`gateway.sim.run.offline`).

Recording (``bus_log``): every frame the vehicle sends (``Rx``: the gateway's partners)
and every frame it receives from the gateway (``Tx``), on the vehicle's monotonic clock in
s from the start of the connect phase: the bus's own timing, which is the simulation's
time plus the connect phase and the stalls the grid was moved by. A received frame is
stamped when it is drained (within a physics step of its arrival).
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from gateway.config import GatewayConfig
from gateway.sim.ecus.vehicle import ECU_CYCLE_S, ECU_CYCLE_STEPS, PHYSICS_DT_S, SimVehicle
from gateway.sim.ecus.yaw_hook import YawController
from gateway.sim.params import VehicleParams
from gateway.sim.scenarios.base import Criterion, Scenario, ScenarioOptions, ScenarioSetup
from gateway.sim.trace import TraceRecorder
from gateway.transport.logfile import BusLog
from gateway.wire.codec import Codec, EncodeError, Receiver, Transmitter
from gateway.wire.decode_result import DecodeError
from gateway.wire.frames import (
    AsrRequest,
    BrakeRequest,
    Frame,
    GatewayDiagnostics,
    GatewayState,
    InverterCommand,
    TorqueFeedback,
    TorqueLimits,
)

# A step this late counts as a missed deadline. The OS timer and the GIL give a few
# hundred microseconds of jitter under load; half a step is a real miss.
MISSED_TOLERANCE_S = 0.0005
# Beyond two ECU cycles late the physics is not caught up but moved with the stall.
STALL_REBASE_S = 0.02
# The ECUs' 10 ms frame task does not send a frame again sooner than this after the last
# one: when the physics catches up a short delay, the activations it missed are skipped,
# as an OSEK task's are, instead of going out back to back (which the gateway's arrival
# rate supervision rightly takes for a flood). Half a cycle of jitter allowance.
MIN_FRAME_SPACING_S = 0.5 * ECU_CYCLE_S
DEFAULT_CONNECT_TIMEOUT_S = 10.0
# The frames the vehicle receives: everything the gateway sends (GW_BrakeRequest only in
# the gateway's generic yaw control mode; the ESP executes it).
VEHICLE_RECEIVES = (InverterCommand, TorqueFeedback, TorqueLimits, GatewayDiagnostics,
                    BrakeRequest)


class GatewayNotFoundError(RuntimeError):
    """The gateway did not answer within the connect timeout."""


def receive_ids(codec: Codec) -> list[int]:
    """CAN ids the vehicle process listens to (acceptance filter of its bus)."""
    return [codec.frame_id(t) for t in VEHICLE_RECEIVES]


@dataclass(slots=True)
class PacingStats:
    """What the real-time loop counted."""

    steps: int = 0
    missed_deadlines: int = 0  # steps that started later than deadline + tolerance
    max_lateness_s: float = 0.0
    stalls: int = 0  # delays beyond STALL_REBASE_S: the grid was moved, not caught up
    stall_time_s: float = 0.0  # wall time lost in them
    frames_sent: int = 0
    send_errors: int = 0
    frames_skipped: int = 0  # ECU frames not sent: due again within MIN_FRAME_SPACING_S
    frames_received: int = 0
    rx_errors: int = 0
    rx_error_kinds: dict[str, int] = field(default_factory=dict)  # "frame: kind" -> count
    connect_s: float = 0.0  # wall time until the gateway answered
    lateness_s: list[float] = field(default_factory=list)  # per ECU cycle, for a histogram
    # (scenario time s, lateness s) of each stall: a frame gap the gateway sees as well
    stall_events: list[tuple[float, float]] = field(default_factory=list)

    def to_json(self) -> dict[str, object]:
        """Return the summary.json object of the pacing statistics."""
        late = self.lateness_s
        # Linear interpolation between closest ranks, as lab.stats.percentile and numpy do.
        p99 = (statistics.quantiles(late, n=100, method="inclusive")[98] if len(late) > 1
               else late[0] if late else 0.0)
        return {
            "physics_steps": self.steps,
            "missed_deadlines": self.missed_deadlines,
            "missed_tolerance_ms": MISSED_TOLERANCE_S * 1e3,
            "max_lateness_ms": round(self.max_lateness_s * 1e3, 3),
            "stalls": self.stalls,
            "stall_time_s": round(self.stall_time_s, 3),
            "stall_threshold_ms": STALL_REBASE_S * 1e3,
            "stall_events": [{"t_s": round(t, 3), "lateness_ms": round(late * 1e3, 1)}
                             for t, late in self.stall_events],
            "p99_cycle_lateness_ms": round(p99 * 1e3, 3),
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
            "frames_skipped": self.frames_skipped,
            "frames_received": self.frames_received,
            "rx_errors": self.rx_errors,
            "rx_error_kinds": dict(self.rx_error_kinds),
            "connect_s": round(self.connect_s, 3),
        }


@dataclass(frozen=True, slots=True)
class RealtimeResult:
    """A finished real-time run."""

    scenario: Scenario
    setup: ScenarioSetup
    trace: TraceRecorder
    criteria: list[Criterion]
    sim_time_s: float
    wall_time_s: float
    stats: PacingStats
    vehicle: SimVehicle
    stopped_early: bool  # a stop request or --duration-s ended the run before the scenario


class _Link:
    """The vehicle's side of the bus: encode and send, drain and decode."""

    def __init__(self, bus: can.BusABC, codec: Codec, stats: PacingStats, *,
                 send_asr: bool, clock: Callable[[], float] = time.monotonic,
                 bus_log: BusLog | None = None) -> None:
        self.bus = bus
        self.bus_log = bus_log
        self._log_start_s = clock()
        self._tx = Transmitter(codec)
        self._rx = Receiver(codec)
        self._stats = stats
        self._clock = clock
        self._last_sent_s: dict[type[Frame], float] = {}
        self.sends_asr = send_asr

    def send(self, frames: list[Frame]) -> None:
        now = self._clock()
        last = self._last_sent_s
        for frame in frames:
            if not self.sends_asr and isinstance(frame, AsrRequest):
                continue
            kind = type(frame)
            if now - last.get(kind, -math.inf) < MIN_FRAME_SPACING_S:
                self._stats.frames_skipped += 1
                continue
            last[kind] = now
            try:
                msg = self._tx.encode(frame)
                self.bus.send(msg, timeout=0.0)
                self._stats.frames_sent += 1
            except (can.CanError, EncodeError, OSError):
                self._stats.send_errors += 1
                continue
            if self.bus_log is not None:
                self.bus_log.record(msg, self._clock() - self._log_start_s, is_rx=True)

    def drain(self, vehicle: SimVehicle, now_s: float) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            self._stats.frames_received += 1
            if self.bus_log is not None:
                self.bus_log.record(msg, self._clock() - self._log_start_s, is_rx=False)
            result = self._rx.receive(msg)
            if isinstance(result, DecodeError):
                self._stats.rx_errors += 1
                key = f"{result.message_name}: {result.kind.name}"
                kinds = self._stats.rx_error_kinds
                kinds[key] = kinds.get(key, 0) + 1
            vehicle.receive(result, now_s)


def _gateway_ready(vehicle: SimVehicle, *, asr_sent: bool) -> bool:
    """Tell whether the gateway answers: fresh feedback and commands, settled state.

    With the ESP's requests on the bus the gateway must be NORMAL. Without them
    (``--no-asr``) it is DEGRADED with the lost ESP request as its only fault.
    """
    out = vehicle.esp_output
    diag = vehicle.gateway_diagnostics
    if out is None or not out.status.engine_intervention or vehicle.inverter.command is None:
        return False
    if diag is None:
        return False
    if asr_sent:
        return diag.state is GatewayState.NORMAL
    faults = {f.name for f in dataclasses.fields(diag.faults) if getattr(diag.faults, f.name)}
    return diag.state is GatewayState.DEGRADED and faults == {"esp_request_lost"}


def _connect(link: _Link, vehicle: SimVehicle, timeout_s: float, *,
             stop_requested: Callable[[], bool], clock: Callable[[], float],
             sleep: Callable[[float], None]) -> float:
    """Send ECU frames every 10 ms, physics held at t = 0, until the gateway answers.

    Returns the wall time it took (s); raises :class:`GatewayNotFoundError` on timeout.
    """
    start = clock()
    next_cycle = start
    while not _gateway_ready(vehicle, asr_sent=link.sends_asr) and not stop_requested():
        now = clock()
        if now - start > timeout_s:
            msg = (f"no answer from the gateway within {timeout_s:g} s on "
                   f"{link.bus.channel_info}: is 'asr-gateway run' running on the same bus?")
            raise GatewayNotFoundError(msg)
        if now >= next_cycle:
            link.send(vehicle.ecu_cycle(0.0))
            next_cycle += ECU_CYCLE_S
        link.drain(vehicle, 0.0)
        sleep(max(0.0, min(next_cycle - clock(), 0.002)))
    return clock() - start


def run_realtime(
    bus: can.BusABC,
    scenario: Scenario,
    options: ScenarioOptions,
    *,
    params: VehicleParams,
    cfg: GatewayConfig,
    duration_s: float | None = None,
    connect_timeout_s: float = DEFAULT_CONNECT_TIMEOUT_S,
    stop_requested: Callable[[], bool] = lambda: False,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    bus_log: BusLog | None = None,
    yaw_controller: YawController | None = None,
) -> RealtimeResult:
    """Run ``scenario`` against the gateway on ``bus`` in real time.

    ``duration_s`` caps the scenario time. ``bus_log`` records the bus (module notes);
    the caller closes it. ``yaw_controller``: the ESP's own yaw control (None: none).
    Raises :class:`GatewayNotFoundError` when the gateway does not answer within
    ``connect_timeout_s``.
    """
    setup = scenario.setup(options, params)
    codec = Codec()
    vehicle = SimVehicle(params, cfg.speed_torque_map, setup, yaw_controller=yaw_controller)
    stats = PacingStats()
    link = _Link(bus, codec, stats, send_asr=options.asr, clock=clock, bus_log=bus_log)
    trace = TraceRecorder()

    stats.connect_s = _connect(link, vehicle, connect_timeout_s,
                               stop_requested=stop_requested, clock=clock, sleep=sleep)
    t0 = clock()
    k = 0
    stopped_early = False
    while True:
        deadline = t0 + k * PHYSICS_DT_S
        delay = deadline - clock()
        if delay > 0.0:
            sleep(delay)
        lateness = clock() - deadline
        if lateness > MISSED_TOLERANCE_S:
            stats.missed_deadlines += 1
        stats.max_lateness_s = max(stats.max_lateness_s, lateness)
        if lateness > STALL_REBASE_S:
            stats.stalls += 1
            stats.stall_time_s += lateness
            stats.stall_events.append((vehicle.scenario_time(k * PHYSICS_DT_S), lateness))
            t0 += lateness
        vehicle.step(k * PHYSICS_DT_S)
        k += 1
        now_s = k * PHYSICS_DT_S
        if k % ECU_CYCLE_STEPS == 0:
            stats.lateness_s.append(max(lateness, 0.0))
            link.send(vehicle.ecu_cycle(now_s))
            if vehicle.scenario_time(now_s) >= 0.0:
                trace.append(vehicle.trace_row(now_s))
                if vehicle.finished(now_s):
                    break
                if duration_s is not None and vehicle.scenario_time(now_s) >= duration_s:
                    stopped_early = True
                    break
            if stop_requested():
                stopped_early = True
                break
        link.drain(vehicle, now_s)
    stats.steps = k
    wall = clock() - t0 + stats.stall_time_s
    criteria = scenario.evaluate(trace.arrays(), setup, params)
    return RealtimeResult(scenario, setup, trace, criteria, k * PHYSICS_DT_S, wall, stats,
                          vehicle, stopped_early)
