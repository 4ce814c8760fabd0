"""The whole bridge in this process on virtual time: schedule, watchdog, timeouts, ramps.

The real bridge (real core, codec and bus supervisor, built by ``build_bridge`` as the
service builds it) runs on a :class:`~tests.service.virtual_time.VirtualTimeLoop` against
descriptor buses. The partners are ``lab.vehicle_peer``'s (the same frames and the same
injections as the real-process peer), sent every 10 ms of virtual time 4 ms after the
gateway's tick, as unsynchronised ECUs do. NOTIFY_SOCKET is a real datagram socket read on
the loop. Nothing sleeps for real, so every time below is exact: a test fails only when
the code does something else.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import io
import itertools
import math
import socket
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest
from structlog.testing import capture_logs

from gateway.config import CanConfig, GatewayConfig
from gateway.core.supervision import ERROR_WINDOW_FRAMES, FRESHNESS_JITTER_CYCLES
from gateway.service import bridge as bridge_mod
from gateway.service import events as ev
from gateway.service.bus_supervisor import BACKOFF_INITIAL_S
from gateway.service.logs import configure_logging, reset_logging
from gateway.service.runner import build_bridge
from gateway.transport.bus import BusOpenError
from gateway.wire.codec import Receiver
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    GatewayDiagnostics,
    GatewayState,
    InterventionState,
    InverterCommand,
    InverterState,
    TorqueFeedback,
    TorqueLimits,
)
from lab.vehicle_peer import Inject, PartnerEncoder, PeerControls, partner_frames
from tests.service.fakes import FdBus
from tests.service.virtual_rig import PERIOD_S, Rig
from tests.service.virtual_time import VirtualClock, run

CFG = GatewayConfig(can=CanConfig(interface="virtual", channel="virtual-bridge"))
# The partners send this long after each tick: frames arrive between ticks, so a command
# sent at a frame's arrival is the event path's, not the next tick's.
PARTNER_PHASE_S = 0.004
WARM_UP_S = 0.5  # the start-up slew (0 -> 100 Nm at 400 Nm/s) is over well before this
POLL_S = 0.001  # Rig.until's step: an observed time is at most this late
EPS_S = 1e-6  # float rounding of virtual times
# Resolution of the command's torque signal: a decoded ramp step may gain one.
TORQUE_LSB_NM = float(load_database().get_message_by_name("GW_InverterCommand")
                      .get_signal_by_name("TorqueCommand").scale)
DEMAND_NM = PeerControls().vcu.driver_torque_demand_nm  # the partners' driver demand
REFERENCE_NM = CFG.adaptation.fixed_reference_torque_nm
RECOVERY_NM_PER_S = CFG.adaptation.recovery_rate_nm_per_s
ZERO_RAMP_NM_PER_S = CFG.supervision.vcu_loss_ramp_nm_per_s
LIVENESS_S = 3.0  # virtual: how long a waited-for state may take before the test fails
STOP_TIMEOUT_S = 5.0  # the unit's TimeoutStopSec: systemd kills a service still running then
CUT_PCT = 25.0  # a fast-path target on the signal's 0.390625 % grid: exactly 65 Nm
CUT_NM = CUT_PCT / 100.0 * REFERENCE_NM


def _asr(fast_pct: float) -> AsrRequest:
    return AsrRequest(asr_request=True, msr_request=False, esp_intervention_active=True,
                      torque_reduction_fast_pct=fast_pct, torque_reduct_slow_pct=100.0,
                      msr_torque_pct=0.0)


class FailableBus(FdBus):
    """A descriptor bus whose sends can be made to fail (transmit buffer full)."""

    def __init__(self, *, fail_sends: bool, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.fail_sends = fail_sends

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_sends:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


@dataclass
class BusFaults:
    """What the next opened bus does: fail to open, or open with failing sends."""

    fail_open: bool = False
    fail_sends: bool = False
    opened_at: list[float] = field(default_factory=list)  # virtual time of every open


@dataclass
class Notifications:
    """The NOTIFY_SOCKET listener: (virtual time, lines) of every datagram, read on the loop."""

    sock: socket.socket
    clock: VirtualClock
    got: list[tuple[float, list[str]]] = field(default_factory=list)

    def read(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while True:
                self.got.append((self.clock.now(), self.sock.recv(4096).decode().split("\n")))

    def times(self, line: str) -> list[float]:
        """When ``line`` was notified."""
        return [t for t, lines in self.got if line in lines]

    def with_prefix(self, prefix: str) -> list[str]:
        """Every notified line starting with ``prefix``, in order."""
        return [ln for _, lines in self.got for ln in lines if ln.startswith(prefix)]


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[str, socket.socket]]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.setblocking(False)  # noqa: FBT003 (socket API)
    yield path, sock
    sock.close()


class Partners:
    """ESP, VCU and inverter (``lab.vehicle_peer``'s frames) on the virtual 10 ms grid."""

    def __init__(self, rig: Rig, first_s: float) -> None:
        self.rig = rig
        self.controls = PeerControls()
        self.next_s = first_s
        self.sent_at: list[float] = []
        self._encoder = PartnerEncoder(rig.codec)
        self._task: asyncio.Task[None] | None = None

    def set(self, **changes: Any) -> None:
        """Change what the partners send from their next cycle on (``PeerControls`` fields)."""
        self.controls = dataclasses.replace(self.controls, **changes)

    def send_cycle(self) -> None:
        """One set of frames, stamped as the kernel stamps them; lost while no bus is open."""
        if not self.rig.bridge.supervisor.up:
            return
        c = self.controls
        msgs = []
        for frame in partner_frames(c, self.rig.last_command()):
            msg = self._encoder.encode(frame, c)
            if msg is not None:
                msg.timestamp = self.rig.clock.wall()
                msgs.append(msg)
        with contextlib.suppress(OSError):  # the bus was torn down a moment ago
            self.rig.inject(msgs)
        self.sent_at.append(self.rig.clock.now())

    async def _run(self) -> None:
        clock = self.rig.clock
        while True:
            await asyncio.sleep(max(0.0, self.next_s - clock.now()))
            self.send_cycle()
            self.next_s += PERIOD_S
            if self.next_s <= clock.now():
                # Late (the loop stalled): one set now, then on the grid ahead, as an ECU's
                # scheduler resumes; a burst of the missed cycles is no partner's behaviour.
                self.next_s += (math.floor((clock.now() - self.next_s) / PERIOD_S) + 1) * PERIOD_S

    def start(self) -> None:
        """Send in the background until :meth:`stop`."""
        self._task = asyncio.create_task(self._run())

    async def stop(self) -> None:
        """Stop sending."""
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None


@contextlib.asynccontextmanager
async def running(clock: VirtualClock, *, env: dict[str, str] | None = None,
                  faults: BusFaults | None = None,
                  notify: socket.socket | None = None
                  ) -> AsyncIterator[tuple[Rig, Partners, Notifications | None]]:
    """The bridge on ``clock`` with the partners sending; NORMAL after the warm-up (if the
    bus opens). Stopped after."""
    faults = faults or BusFaults()
    buses: list[FdBus] = []
    costs = [0.0]

    def factory() -> can.BusABC:
        faults.opened_at.append(clock.now())
        if faults.fail_open:
            raise BusOpenError("socketcan", "vcan7", "No such device")
        buses.append(FailableBus(fail_sends=faults.fail_sends, clock=clock.now,
                                 on_recv=lambda: clock.advance(costs[0])))
        return buses[-1]

    notes = Notifications(notify, clock) if notify is not None else None
    loop = asyncio.get_running_loop()
    if notes is not None:
        loop.add_reader(notes.sock.fileno(), notes.read)
    # Configured first, so that get_logger inside the bridge does not configure logging
    # again over the capture.
    configure_logging("debug", "json", stream=io.StringIO())
    try:
        with capture_logs() as logs:
            bridge, _ = build_bridge(CFG, env or {}, bus_factory=factory, clock=clock.now,
                                     wall_clock=clock.wall)
            rig = Rig(clock, bridge, buses, logs, costs)
            rig.task = asyncio.create_task(bridge.run())
            await rig.until(lambda: bridge.schedule is not None)
            assert bridge.schedule is not None
            partners = Partners(rig, bridge.schedule.current_deadline_s + PARTNER_PHASE_S)
            partners.start()
            try:
                if not faults.fail_open:
                    await rig.until(lambda: bridge.supervisor.healthy)
                    await asyncio.sleep(WARM_UP_S)
                yield rig, partners, notes
            finally:
                bridge.request_stop("test teardown")
                await asyncio.wait_for(asyncio.shield(rig.task), 10.0)
                await partners.stop()
    finally:
        if notes is not None:
            loop.remove_reader(notes.sock.fileno())
        reset_logging()


def _faults_now(rig: Rig) -> Any:
    out = rig.bridge.last_output
    assert out is not None
    return out.faults


def _fault_log(rig: Rig, fault: str, since: int) -> list[str]:
    """The fault's raised/cleared transitions in the log from line ``since`` on, in order."""
    return [str(e["event"]) for e in rig.logs[since:]
            if e.get("event") in (ev.FAULT_RAISED, ev.FAULT_CLEARED) and e.get("fault") == fault]


def _disabled(cmd: InverterCommand | None) -> bool:
    return cmd is not None and cmd.torque_command_nm == 0.0 and not cmd.enable


def _check_e2e(rig: Rig) -> int:
    """Run every frame the gateway sent through a receiver (CRC, counter, DLC, range)."""
    rx = Receiver(rig.codec)
    results = [rx.receive(msg) for bus in rig.buses for _, msg in bus.sent_at]
    bad = [r for r in results if not isinstance(r, Decoded)]
    assert bad == []
    return len(results)


def _slopes(frames: list[tuple[float, InverterCommand]]) -> list[float]:
    """Torque change between consecutive commands over their time apart (Nm/s; both signs)."""
    return [(b.torque_command_nm - a.torque_command_nm) / (tb - ta)
            for (ta, a), (tb, b) in itertools.pairwise(frames) if tb - ta > EPS_S]


# --- the cyclic schedule and the event path ---------------------------------------------

def test_cyclic_frames_every_10_ms_e2e_valid_and_diagnostics_every_100_ms() -> None:
    """Two seconds of partners: 200 of each cyclic frame on the grid, 20 diagnostics, all valid."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = clock.now()
            events_before = rig.bridge.counters.event_sends
            await asyncio.sleep(2.0)
            for frame_type in (InverterCommand, TorqueFeedback, TorqueLimits):
                times = [t for t, _ in rig.sent(frame_type, t0)]
                assert len(times) == 200, frame_type
                assert all(b - a == pytest.approx(PERIOD_S, abs=EPS_S)
                           for a, b in itertools.pairwise(times)), frame_type
            diag = rig.sent(GatewayDiagnostics, t0)
            assert len(diag) == 20
            assert all(b[0] - a[0] == pytest.approx(10 * PERIOD_S, abs=EPS_S)
                       for a, b in itertools.pairwise(diag))
            assert all(d.state is GatewayState.NORMAL and d.faults.as_bits() == 0
                       and d.cycle_overruns == 0 for _, d in diag)
            assert _check_e2e(rig) > 600
            # In steady state nothing changes the command between ticks.
            assert rig.bridge.counters.event_sends == events_before
            assert partners.sent_at  # the partners were sending all along

    run(clock, main())


def test_an_asr_reduction_is_sent_when_the_frame_arrives_not_at_the_next_tick() -> None:
    """TorqueReductionFast 25 %: the 65 Nm command goes out at the ASR frame's arrival."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            cmd = rig.last_command()
            assert cmd is not None
            assert cmd.torque_command_nm == pytest.approx(DEMAND_NM, abs=TORQUE_LSB_NM)
            events_before = rig.bridge.counters.event_sends
            t_req = partners.next_s  # the partners' next cycle carries the request
            partners.set(asr=_asr(CUT_PCT))
            await asyncio.sleep(0.3)
            reduced = [(t, c) for t, c in rig.sent(InverterCommand, t_req)
                       if c.torque_command_nm < DEMAND_NM - 1.0]
            assert reduced, "the ASR reduction never reached the inverter command"
            t_cmd, first = reduced[0]
            assert t_cmd == pytest.approx(t_req, abs=EPS_S)  # at the frame's arrival ...
            assert rig.bridge.schedule is not None
            ticks = [t for t, _ in rig.sent(TorqueFeedback, t_req - PERIOD_S)]
            assert all(abs(t - t_cmd) > PARTNER_PHASE_S / 2 for t in ticks)  # ... no tick's
            # The fast path acts in the same cycle: the whole reduction, not a step of it.
            assert first.torque_command_nm == pytest.approx(CUT_NM,
                                                            abs=TORQUE_LSB_NM)
            assert rig.bridge.counters.event_sends == events_before + 1
            fb = [f for t, f in rig.sent(TorqueFeedback, t_req)]
            assert fb[0].intervention_state is InterventionState.REDUCTION
            assert fb[0].asr_ack

    run(clock, main())


def test_the_command_comes_back_at_the_recovery_rate_after_the_intervention() -> None:
    """ASR released after a 25 % cut: the command ramps back to the demand, never steps."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            partners.set(asr=_asr(CUT_PCT))
            await asyncio.sleep(0.1)
            t_release = partners.next_s
            partners.set(asr=PeerControls().asr)
            await asyncio.sleep(0.5)
            cmds = rig.sent(InverterCommand, t_release - PERIOD_S)  # from the tick before
            torques = [c.torque_command_nm for _, c in cmds]
            assert torques[0] == pytest.approx(CUT_NM, abs=TORQUE_LSB_NM)
            assert torques[-1] == pytest.approx(DEMAND_NM, abs=TORQUE_LSB_NM)
            assert all(b >= a - TORQUE_LSB_NM for a, b in itertools.pairwise(torques))
            steps = [b - a for a, b in itertools.pairwise(torques)]
            assert max(steps) <= RECOVERY_NM_PER_S * PERIOD_S + TORQUE_LSB_NM
            # Back at the recovery rate: (100 - 65) Nm / 400 Nm/s, within a cycle.
            back = next(t for t, c in cmds
                        if c.torque_command_nm >= DEMAND_NM - TORQUE_LSB_NM)
            expected_s = (DEMAND_NM - CUT_NM) / RECOVERY_NM_PER_S
            assert back - t_release == pytest.approx(expected_s, abs=PERIOD_S + EPS_S)
            ends = rig.events(ev.INTERVENTION_END)
            assert ends
            assert ends[-1]["peak_reduction_nm"] == pytest.approx(DEMAND_NM - CUT_NM,
                                                                  abs=1.0)

    run(clock, main())


# --- systemd: READY, STATUS and the watchdog ---------------------------------------------

def test_ready_after_the_bus_is_up_status_names_the_state_and_pings_at_half_watchdogsec(
        notify_socket: tuple[str, socket.socket]) -> None:
    """READY=1 once, after the first frame went out; WATCHDOG=1 every 0.1 s of WatchdogSec 0.2 s."""
    path, sock = notify_socket
    clock = VirtualClock()
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "200000"}

    async def main() -> None:
        async with running(clock, env=env, notify=sock) as (rig, partners, notes):
            assert notes is not None
            t0 = clock.now()
            await asyncio.sleep(1.2)
            ready = notes.times("READY=1")
            assert len(ready) == 1
            first_send = rig.buses[0].sent_at[0][0]
            assert first_send <= ready[0] <= first_send + PERIOD_S
            status = notes.with_prefix("STATUS=")
            assert "bus up" in status[0]
            assert "state NORMAL" in status[-1]
            pings = [t for t in notes.times("WATCHDOG=1") if t >= t0]
            assert len(pings) >= 11
            # Every 0.1 s on the 10 ms grid: at the first cycle at or after the interval.
            assert all(0.1 - EPS_S <= b - a <= 0.1 + PERIOD_S + EPS_S
                       for a, b in itertools.pairwise(pings)), pings
            # A fault shows in STATUS, a change at a time (systemctl status shows the last).
            partners.set(inject={"INV_Status": Inject.DROP})
            await asyncio.sleep(0.2)
            assert "inverter_lost" in notes.with_prefix("STATUS=")[-1]

    run(clock, main())


def test_a_stalled_loop_stops_the_pings_skips_cycles_and_resumes_on_the_grid(
        notify_socket: tuple[str, socket.socket]) -> None:
    """The loop held for 0.6 s (nothing runs meanwhile): one ping at the first cycle after
    it, no burst of the missed ones, skipped cycles counted, the grids kept, the partners
    timed out and back."""
    path, sock = notify_socket
    clock = VirtualClock()
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "100000"}

    async def main() -> None:
        async with running(clock, env=env, notify=sock) as (rig, _, notes):
            assert notes is not None
            assert rig.bridge.schedule is not None
            before = notes.times("WATCHDOG=1")
            assert len(before) >= 9  # every 0.05 s through the warm-up
            t_stall = clock.now()
            skipped_before = rig.bridge.schedule.skipped
            first_due = rig.bridge.schedule.current_deadline_s
            clock.advance(0.6)  # the loop is held: no task, no callback runs
            t_resume = clock.now()
            await asyncio.sleep(0.5)
            pings = notes.times("WATCHDOG=1")
            after = [t for t in pings if t >= t_resume]
            assert after[0] - t_resume <= PERIOD_S + EPS_S  # at the first cycle after it
            assert len([t for t in after if t < after[0] + PERIOD_S / 2]) == 1  # no burst
            assert len(after) >= 9
            skipped = rig.bridge.schedule.skipped
            # The cycle due when the stall began runs late, the last deadline passed runs
            # at once (back on the grid); every one in between is skipped.
            passed = math.floor((t_resume - first_due) / PERIOD_S) + 1
            assert skipped - skipped_before == passed - 2
            assert rig.events(ev.CYCLE_OVERRUN)[-1]["skipped"] == skipped
            # The diagnostics due during the stall go out at the first cycle after it, and
            # the 100 ms grid of cycle indices holds on.
            diag = rig.sent(GatewayDiagnostics, t_stall)
            assert diag[0][0] - t_resume <= PERIOD_S + EPS_S
            assert diag[0][1].cycle_overruns >= skipped
            assert all(b[0] - a[0] <= 10 * PERIOD_S + EPS_S for a, b in itertools.pairwise(diag))
            # Every partner's last frame is 0.6 s old at that first tick: all timed out, then
            # back after the good frames that follow.
            assert diag[0][1].faults.esp_request_lost
            assert diag[0][1].faults.inverter_lost
            assert diag[-1][1].faults.as_bits() == 0

    run(clock, main())


# --- timeouts and the fault table through the bridge -------------------------------------

# (fault-table row, message, injection, signal for SNA, fault bit, timeout cycles)
SUP = CFG.supervision
ROWS = [
    ("esp_request_lost", "ASR", Inject.DROP, None, "esp_request_lost", SUP.esp_timeout_cycles),
    ("esp_request_invalid", "ASR", Inject.SNA, "TorqueReductionFast", "esp_request_invalid",
     None),
    ("vcu_lost", "VCU_Demand", Inject.DROP, None, "vcu_lost", SUP.vcu_timeout_cycles),
    ("vcu_invalid", "VCU_Demand", Inject.SNA, "DriverTorqueDemand", "vcu_invalid", None),
    ("inverter_lost", "INV_Status", Inject.DROP, None, "inverter_lost",
     SUP.inverter_timeout_cycles),
    ("inverter_invalid", "INV_Status", Inject.SNA, "MotorSpeed", "inverter_invalid", None),
    ("inverter_electrical_lost", "INV_Electrical", Inject.DROP, None, "inverter_invalid",
     SUP.inverter_timeout_cycles),
]


@pytest.mark.parametrize(("fault", "message", "inject", "signal_name", "bit", "cycles"), ROWS,
                         ids=[r[0] for r in ROWS])
def test_each_lost_or_invalid_row_is_raised_in_time_reported_and_cleared(
        fault: str, message: str, inject: Inject, signal_name: str | None, bit: str,
        cycles: int | None) -> None:
    """A lost sender times out after its timeout and no later than the next tick; an SNA
    value is rejected at once. Logged, in the diagnostics, cleared after the good frames."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t_last = partners.sent_at[-1]  # the last good frame of the message
            t_inject = partners.next_s
            mark = len(rig.logs)
            partners.set(inject={message: inject},
                         sna_signal={message: signal_name} if signal_name else {})
            await rig.until(lambda: getattr(_faults_now(rig), bit), LIVENESS_S)
            t_bit = clock.now()
            if cycles is not None:
                timeout_s = (cycles + FRESHNESS_JITTER_CYCLES) * PERIOD_S
                assert timeout_s < t_bit - t_last <= timeout_s + PERIOD_S + POLL_S + EPS_S
            else:
                # Judged by the first SNA frame: reported at its arrival or the next tick.
                assert t_bit - t_inject <= PERIOD_S + POLL_S + EPS_S
                rejected = rig.events(ev.RX_REJECTED)
                assert any(e["kind"] == "SNA" and e["frame"] == message for e in rejected)
            assert _fault_log(rig, fault, mark) == [ev.FAULT_RAISED]
            await asyncio.sleep(10 * PERIOD_S)
            diag = rig.sent(GatewayDiagnostics, t_bit)
            assert getattr(diag[0][1].faults, bit)
            if fault == "inverter_lost":
                fb = rig.sent(TorqueFeedback, t_bit)
                assert fb[0][1].intervention_state is InterventionState.FAULT
                assert not fb[0][1].asr_ack
                # The command ramps to 0 Nm and the drive is disabled there.
                await rig.until(lambda: _disabled(rig.last_command()), LIVENESS_S)
                assert min(_slopes(rig.sent(InverterCommand, t_bit))) >= (
                    -ZERO_RAMP_NM_PER_S - TORQUE_LSB_NM / PERIOD_S)
            t_good = partners.next_s
            partners.set(inject={}, sna_signal={})
            await rig.until(lambda: not getattr(_faults_now(rig), bit), LIVENESS_S)
            # A lost sender is back after recovery_good_frames good frames over time; an
            # implausible frame counts until it has left the error window.
            frames = SUP.recovery_good_frames if cycles is not None else ERROR_WINDOW_FRAMES
            assert (frames - 1) * PERIOD_S - EPS_S <= clock.now() - t_good
            assert clock.now() - t_good <= (frames + 1) * PERIOD_S + POLL_S
            assert _fault_log(rig, fault, mark) == [ev.FAULT_RAISED, ev.FAULT_CLEARED]

    run(clock, main())


def test_a_lost_vcu_ramps_the_driver_demand_to_zero() -> None:
    """No VCU_Demand: the command falls to 0 Nm at vcu_loss_ramp_nm_per_s, never in a step."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = clock.now()
            partners.set(inject={"VCU_Demand": Inject.DROP})
            await asyncio.sleep(DEMAND_NM / ZERO_RAMP_NM_PER_S + 0.2)
            cmds = rig.sent(InverterCommand, t0)
            assert cmds[-1][1].torque_command_nm == 0.0
            assert min(_slopes(cmds)) >= -ZERO_RAMP_NM_PER_S - TORQUE_LSB_NM / PERIOD_S
            assert max(_slopes(cmds)) <= TORQUE_LSB_NM / PERIOD_S

    run(clock, main())


# A counter that jumps by 5 lands within the step of the last accepted frame once in ten
# frames (Receiver): that frame is in sequence and taken, so a tenth fewer are errors.
@pytest.mark.parametrize(("inject", "kind", "bad_share"), [(Inject.BAD_CRC, "CRC", 1.0),
                                                           (Inject.BAD_COUNTER, "COUNTER", 0.9),
                                                           (Inject.BAD_DLC, "DLC", 1.0)])
def test_e2e_errors_are_rejected_counted_rate_limited_then_the_sender_is_lost(
        inject: Inject, kind: str, bad_share: float) -> None:
    """CRC, counter and DLC errors on ASR: rx.rejected (once a second, with the count held
    back), counted in GW_Diagnostics, and beyond the error bound the ESP is lost."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = clock.now()
            errors_before = rig.sent(GatewayDiagnostics)[-1][1].rx_error_count
            partners.set(inject={"ASR": inject})
            await rig.until(lambda: _faults_now(rig).esp_request_lost, LIVENESS_S)
            # The bound is a count of bad frames, one per ASR cycle (a CRC or DLC error also
            # breaks no counter: the counters stay in sequence).
            assert clock.now() - t0 <= (SUP.error_bound + 1) * PERIOD_S + POLL_S
            await asyncio.sleep(1.2)  # past the 1 s rate limit: the next report has the count
            rejected = [e for e in rig.events(ev.RX_REJECTED)
                        if e.get("kind") == kind and e.get("frame") == "ASR"]
            assert 2 <= len(rejected) <= 3  # ~120 bad frames, one line per second
            assert rejected[-1]["suppressed"] > 90 * bad_share
            diag = rig.sent(GatewayDiagnostics)[-1][1]
            assert diag.faults.esp_request_lost
            assert diag.rx_error_count >= errors_before + 100 * bad_share

    run(clock, main())


def test_an_inverter_reporting_a_fault_makes_intervention_impossible() -> None:
    """INV_Status state FAULT: inverter_reported raised, FAULT to the ESP, cleared after."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = partners.next_s
            mark = len(rig.logs)
            partners.set(inverter_state=InverterState.FAULT)
            await asyncio.sleep(0.15)
            assert _fault_log(rig, "inverter_reported", mark) == [ev.FAULT_RAISED]
            fb = rig.sent(TorqueFeedback, t0)
            assert fb[0][1].intervention_state is InterventionState.FAULT
            assert rig.sent(GatewayDiagnostics, t0)[0][1].faults.inverter_reported
            partners.set(inverter_state=InverterState.RUNNING)
            await rig.until(lambda: not _faults_now(rig).inverter_reported, LIVENESS_S)
            assert _fault_log(rig, "inverter_reported", mark) == [ev.FAULT_RAISED, ev.FAULT_CLEARED]

    run(clock, main())


def test_a_dc_link_too_low_for_the_current_is_reported_voltage_limited() -> None:
    """50 V DC link at 1,500 rpm cannot drive the q-current: voltage_limited is reported."""
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = partners.next_s
            mark = len(rig.logs)
            partners.set(dc_voltage_v=50.0)
            await asyncio.sleep(0.15)
            assert _fault_log(rig, "voltage_limited", mark) == [ev.FAULT_RAISED]
            assert rig.sent(GatewayDiagnostics, t0)[0][1].faults.voltage_limited

    run(clock, main())


def test_an_inverter_delivering_more_than_commanded_trips_the_monitor_latched() -> None:
    """Actual torque 40 Nm above the command: a trip after the debounce, latched for good."""
    clock = VirtualClock()
    monitor = CFG.monitor

    async def main() -> None:
        async with running(clock) as (rig, partners, _):
            t0 = partners.next_s
            mark = len(rig.logs)
            partners.set(actual_offset_nm=40.0)
            await rig.until(lambda: _faults_now(rig).monitor_trip, LIVENESS_S)
            # Not before the inverter's response window and the debounce have passed.
            assert clock.now() - t0 >= monitor.debounce_s
            assert len(rig.events(ev.MONITOR_TRIP)) == 1
            assert _fault_log(rig, "monitor_trip", mark) == [ev.FAULT_RAISED]
            partners.set(actual_offset_nm=0.0)
            await asyncio.sleep(0.5)
            diag = rig.sent(GatewayDiagnostics)[-1][1]
            assert diag.faults.monitor_trip
            assert diag.state is GatewayState.FAULT
            assert _fault_log(rig, "monitor_trip", mark) == [ev.FAULT_RAISED]

    run(clock, main())


# --- the bus: missing at start, lost while running --------------------------------------

def test_a_missing_interface_at_start_is_retried_with_backoff_and_ready_after_the_grace(
        notify_socket: tuple[str, socket.socket]) -> None:
    """Opening fails: one bus.down, retries at 0.1, 0.2, 0.4 ... s, READY=1 (bus down) after
    the grace so systemd keeps the service; once the interface is there, bus.up and frames."""
    path, sock = notify_socket
    clock = VirtualClock()
    faults = BusFaults(fail_open=True)

    async def main() -> None:
        async with running(clock, env={"NOTIFY_SOCKET": path}, faults=faults,
                           notify=sock) as (rig, _, notes):
            assert notes is not None
            t_start = faults.opened_at[0]
            await asyncio.sleep(bridge_mod.READY_GRACE_S + 0.5)
            downs = rig.events(ev.BUS_DOWN)
            assert [d["kind"] for d in downs] == ["open_failed"]
            assert "vcan7" in downs[0]["detail"]
            delays = [e["retry_in_s"] for e in rig.events(ev.BUS_RETRY)]
            assert delays[:4] == [BACKOFF_INITIAL_S * 2 ** k for k in range(4)]
            assert all(b - a == pytest.approx(d, abs=EPS_S) for (a, b), d in
                       zip(itertools.pairwise(faults.opened_at), delays, strict=False))
            (ready,) = rig.events(ev.GATEWAY_READY)
            assert ready["bus_healthy"] is False
            (t_ready,) = notes.times("READY=1")
            assert t_ready - t_start >= bridge_mod.READY_GRACE_S
            assert t_ready - t_start <= bridge_mod.READY_GRACE_S + PERIOD_S + EPS_S
            assert "bus down" in notes.with_prefix("STATUS=")[0]
            faults.fail_open = False
            await rig.until(lambda: rig.bridge.supervisor.healthy, 10.0)
            await asyncio.sleep(0.1)
            assert rig.events(ev.BUS_UP)[-1]["episode"] == 1
            assert rig.sent(InverterCommand)
            assert len(rig.events(ev.GATEWAY_READY)) == 1
            assert len(notes.times("READY=1")) == 1

    run(clock, main())


def test_failing_sends_are_one_episode_reopened_with_backoff_then_recovered(
        notify_socket: tuple[str, socket.socket]) -> None:
    """Sends failing (buffer full): one bus.down, STATUS says so, re-opened with doubling
    delays; once sends work, bus.up and the first diagnostics on the new bus say bus_error."""
    path, sock = notify_socket
    clock = VirtualClock()
    faults = BusFaults()

    async def main() -> None:
        async with running(clock, env={"NOTIFY_SOCKET": path}, faults=faults,
                           notify=sock) as (rig, _, notes):
            assert notes is not None
            faults.fail_sends = True
            bus = rig.bus
            assert isinstance(bus, FailableBus)
            bus.fail_sends = True
            t_fail = clock.now()
            await asyncio.sleep(0.8)
            downs = rig.events(ev.BUS_DOWN)
            assert [d["kind"] for d in downs] == ["send_failed"]
            assert any("bus down" in s for s in notes.with_prefix("STATUS="))
            # Each re-opened bus fails at its first send (the next tick), then waits for
            # the next, doubled backoff delay.
            opens = [t for t in faults.opened_at if t > t_fail]
            assert len(opens) >= 3
            gaps = [b - a for a, b in itertools.pairwise(opens)]
            for k, gap in enumerate(gaps):
                backoff = BACKOFF_INITIAL_S * 2 ** (k + 1)
                assert backoff - EPS_S <= gap <= backoff + PERIOD_S + EPS_S, gaps
            faults.fail_sends = False
            t_fix = clock.now()
            await rig.until(lambda: rig.bridge.supervisor.healthy, LIVENESS_S)
            await asyncio.sleep(0.3)
            ups = rig.events(ev.BUS_UP)
            assert ups[-1]["episode"] == 1
            assert ups[-1]["attempts"] >= 3
            assert len(rig.events(ev.BUS_DOWN)) == 1
            new_bus = rig.buses[-1]
            assert new_bus.sent
            diag = [d for t, d in rig.sent(GatewayDiagnostics, t_fix)
                    if any(t == t2 for t2, _ in new_bus.sent_at)]
            assert diag[0].faults.bus_error  # the episode, reported once ...
            assert not diag[-1].faults.bus_error  # ... then clear

    run(clock, main())


# --- the graceful stop -------------------------------------------------------------------

def test_the_stop_ramps_the_torque_and_ends_with_safe_frames(
        notify_socket: tuple[str, socket.socket]) -> None:
    """request_stop (SIGTERM): STOPPING=1, the command ramps to 0 Nm at the zero-ramp rate,
    the last frames are 0 Nm disabled and no intervention possible; stopped cleanly."""
    path, sock = notify_socket
    clock = VirtualClock()

    async def main() -> None:
        async with running(clock, env={"NOTIFY_SOCKET": path},
                           notify=sock) as (rig, _, notes):
            assert notes is not None
            assert rig.task is not None
            t_stop = clock.now()
            rig.bridge.request_stop("SIGTERM")
            await asyncio.wait_for(asyncio.shield(rig.task), STOP_TIMEOUT_S)
            (t_stopping,) = notes.times("STOPPING=1")
            assert t_stopping == pytest.approx(t_stop, abs=EPS_S)
            cmds = rig.sent(InverterCommand, t_stop)
            fbs = rig.sent(TorqueFeedback, t_stop)
            last_cmd, last_fb = cmds[-1][1], fbs[-1][1]
            assert last_cmd.torque_command_nm == 0.0
            assert not last_cmd.enable
            assert last_fb.intervention_state is InterventionState.FAULT
            assert not last_fb.asr_ack
            assert min(_slopes(cmds)) >= -ZERO_RAMP_NM_PER_S - TORQUE_LSB_NM / PERIOD_S
            ramp_s = cmds[-1][0] - t_stop
            assert ramp_s == pytest.approx(DEMAND_NM / ZERO_RAMP_NM_PER_S, abs=2 * PERIOD_S)
            assert rig.bridge.stopped_cleanly
            (stopped,) = rig.events(ev.GATEWAY_STOPPED)
            assert stopped["safe"] is True
            assert stopped["reason"] == "SIGTERM"
            assert rig.sent(GatewayDiagnostics, t_stop)[-1][0] == cmds[-1][0]  # final state

    run(clock, main())
