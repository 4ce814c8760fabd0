"""The bridge inside the test process on python-can's virtual bus (in-process variant).

The peer (ESP, VCU, inverter) runs in threads on the same virtual channel. The bridge runs
with the real core, codec and bus supervisor; only the bus factory is swapped where a test
injects bus faults.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import os
import socket
import statistics
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator, MutableMapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest
from structlog.testing import capture_logs

from gateway.config import GatewayConfig, parse_config
from gateway.service.bridge import Bridge
from gateway.service.logs import configure_logging, reset_logging
from gateway.service.runner import build_bridge
from gateway.wire.frames import (
    AsrRequest,
    GatewayDiagnostics,
    InterventionState,
    InverterCommand,
    TorqueFeedback,
)
from lab.stall_probe import StallProbe
from lab.vehicle_peer import VehiclePeer
from tests.service.fakes import FlakyBus
from tests.service.harness import assert_no_unexplained_gaps, unexplained_gaps


def _cfg(channel: str) -> GatewayConfig:
    return parse_config({"can": {"interface": "virtual", "channel": channel}}, Path("test.toml"))


@dataclass
class NotifySocket:
    """A NOTIFY_SOCKET listener recording (time, lines) of every datagram."""

    path: str
    sock: socket.socket
    got: list[tuple[float, list[str]]] = field(default_factory=list)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        self.sock.settimeout(0.05)
        while not self.stop.is_set():
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            self.got.append((time.monotonic(), data.decode().split("\n")))

    def times(self, line: str) -> list[float]:
        return [t for t, lines in self.got if line in lines]

    def with_prefix(self, prefix: str) -> list[str]:
        return [ln for _, lines in self.got for ln in lines if ln.startswith(prefix)]


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[NotifySocket]:
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    ns = NotifySocket(path, sock)
    t = threading.Thread(target=ns.run, daemon=True)
    t.start()
    yield ns
    ns.stop.set()
    t.join()
    sock.close()


@dataclass
class Running:
    bridge: Bridge
    peer: VehiclePeer
    task: asyncio.Task[None]
    logs: list[MutableMapping[str, Any]]

    def events(self, name: str) -> list[MutableMapping[str, Any]]:
        return [e for e in self.logs if e.get("event") == name]


@contextlib.asynccontextmanager
async def _start(channel: str, env: dict[str, str],
                 bus_factory: Callable[[], can.BusABC] | None = None) -> AsyncIterator[Running]:
    peer_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    peer = VehiclePeer(peer_bus).start()
    # Configured first (debug, to a throw-away stream), so that get_logger inside the
    # bridge does not configure logging again over the capture.
    configure_logging("debug", "json", stream=io.StringIO())
    with capture_logs() as logs:
        bridge, _ = build_bridge(_cfg(channel), env, bus_factory=bus_factory)
        task = asyncio.create_task(bridge.run())
        try:
            yield Running(bridge, peer, task, logs)
        finally:
            bridge.request_stop("test teardown")
            await asyncio.wait_for(task, 5.0)
            peer.stop()
            peer_bus.shutdown()
            reset_logging()


async def _until(cond: Callable[[], bool], timeout_s: float) -> None:
    async with asyncio.timeout(timeout_s):
        while not cond():  # noqa: ASYNC110 (waits on state of the code under test)
            await asyncio.sleep(0.01)


async def test_cyclic_frames_valid_and_on_time() -> None:
    """Commands and feedback arrive E2E-valid every 10 ms (median within 1 ms, gaps explained)."""
    async with _start(uuid.uuid4().hex, {}) as r:
        await asyncio.sleep(0.5)
        probe = await asyncio.to_thread(StallProbe)  # not on the loop: it blocks at start
        t0 = time.monotonic()
        await asyncio.sleep(2.0)
        t1 = time.monotonic()
        stalls = await asyncio.to_thread(probe.stop) + r.peer.stalls
        fb = [t for t, _ in r.peer.decoded(TorqueFeedback, t0) if t < t1]
        cmds = r.peer.decoded(InverterCommand, t0)
        assert r.peer.errors(t0) == []
        gaps = [b - a for a, b in itertools.pairwise(fb)]
        assert len(fb) >= 100  # 200 expected; machine stalls are judged by the gap check
        assert abs(statistics.median(gaps) - 0.010) <= 0.001
        assert_no_unexplained_gaps(fb, stalls)
        assert len(cmds) >= len(fb)
        diag = [t for t, _ in r.peer.decoded(GatewayDiagnostics, t0)]
        assert abs(statistics.median(b - a for a, b in itertools.pairwise(diag)) - 0.1) < 0.01
        assert not r.peer.decoded(GatewayDiagnostics, t0)[-1][1].faults.bus_error


async def test_asr_reduction_reaches_the_command_in_the_same_cycle() -> None:
    """A fast-path reduction shows in a command sent within a few ms, before the next tick."""
    async with _start(uuid.uuid4().hex, {}) as r:
        # The start-up slew brings the command up at the recovery rate; on a loaded machine
        # that can take longer than its nominal 0.3 s, so wait for it rather than sleep.
        ref = None
        for _ in range(300):
            ref = next((c for _, c in reversed(r.peer.decoded(InverterCommand))), None)
            if ref is not None and abs(ref.torque_command_nm - 100.0) <= 0.5:
                break
            await asyncio.sleep(0.01)
        assert ref is not None
        assert ref.torque_command_nm == pytest.approx(100.0, abs=0.5)
        probe = await asyncio.to_thread(StallProbe)
        t_req = time.monotonic()
        r.peer.set(asr=AsrRequest(asr_request=True, msr_request=False,
                                  esp_intervention_active=True, torque_reduction_fast_pct=20.0,
                                  torque_reduct_slow_pct=100.0, msr_torque_pct=0.0))
        await asyncio.sleep(0.3)
        machine_stalls = await asyncio.to_thread(probe.stop)
        reduced = [(t, c) for t, c in r.peer.decoded(InverterCommand, t_req)
                   if c.torque_command_nm < 80.0]
        assert reduced, "the ASR reduction never reached the inverter command"
        sent = next(t for t, a in r.peer.asr_sent if t >= t_req
                    and a.torque_reduction_fast_pct == 20.0)
        # The event path answers the ESP frame at once; the next tick could be up to 10 ms
        # away. A stall of the test process or of the machine in between excuses a late
        # answer.
        latency_s = reduced[0][0] - sent
        stalled = any(s <= reduced[0][0] and e >= sent
                      for s, e in [*r.peer.stalls, *machine_stalls])
        assert latency_s < 0.005 or stalled, latency_s
        assert r.bridge.counters.event_sends > 0
        fb = r.peer.wait_for(lambda f: f.intervention_state is InterventionState.REDUCTION,
                             1.0, TorqueFeedback, t_req)
        assert fb is not None
        assert fb.asr_ack


async def test_ready_status_and_watchdog_pings(notify_socket: NotifySocket) -> None:
    """READY=1 comes after the bus is up; STATUS names the state; pings at half WatchdogSec."""
    env = {"NOTIFY_SOCKET": notify_socket.path, "WATCHDOG_USEC": "200000",
           "WATCHDOG_PID": str(os.getpid())}
    probe = await asyncio.to_thread(StallProbe)  # not on the loop: it blocks at start
    async with _start(uuid.uuid4().hex, env) as r:
        await asyncio.sleep(1.2)
        stalls = await asyncio.to_thread(probe.stop)
        ready = notify_socket.times("READY=1")
        assert len(ready) == 1
        assert r.bridge.supervisor.healthy
        status = notify_socket.with_prefix("STATUS=")
        assert "bus up" in status[0]
        pings = notify_socket.times("WATCHDOG=1")
        assert len(pings) >= 8
        # Within WatchdogSec (0.2 s) between pings, but for time the machine was stalled.
        assert unexplained_gaps(pings, stalls, max_gap_s=0.2) == [], (pings, stalls)


async def test_stalled_loop_stops_the_watchdog_pings(notify_socket: NotifySocket) -> None:
    """Blocking the event loop for 0.6 s stops the pings for that long; they resume after."""
    env = {"NOTIFY_SOCKET": notify_socket.path, "WATCHDOG_USEC": "100000",
           "WATCHDOG_PID": str(os.getpid())}
    async with _start(uuid.uuid4().hex, env) as r:
        await asyncio.sleep(0.5)
        before = len(notify_socket.times("WATCHDOG=1"))
        t_stall = time.monotonic()
        time.sleep(0.6)  # the loop is stuck: no task runs  # noqa: ASYNC251
        t_resume = time.monotonic()
        await asyncio.sleep(0.5)
        pings = notify_socket.times("WATCHDOG=1")
        during = [t for t in pings if t_stall + 0.01 < t < t_resume - 0.01]
        after = [t for t in pings if t > t_resume]
        assert before >= 5
        assert during == []
        assert len(after) >= 5
        # The cyclic task noticed it: the stall skipped cycles and counted an overrun.
        assert r.bridge.schedule is not None
        assert r.bridge.schedule.skipped >= 50
        assert r.events("cycle.overrun")


async def test_bus_loss_reopens_and_recovers(notify_socket: NotifySocket) -> None:
    """Sends failing (buffer full) give one bus.down, fault state reported, then bus.up."""
    channel = uuid.uuid4().hex
    buses: list[FlakyBus] = []
    failing = threading.Event()

    def factory() -> can.BusABC:
        buses.append(FlakyBus(channel, fail_sends=failing.is_set()))
        return buses[-1]

    env = {"NOTIFY_SOCKET": notify_socket.path}
    async with _start(channel, env, bus_factory=factory) as r:
        await asyncio.sleep(0.5)
        failing.set()
        buses[-1].fail_sends = True
        await _until(lambda: r.bridge.supervisor.bus_error, 1.0)
        await asyncio.sleep(0.5)
        assert len(r.events("bus.down")) == 1
        assert r.events("bus.down")[0]["kind"] == "send_failed"
        assert any("bus down" in s for s in notify_socket.with_prefix("STATUS="))
        assert len(buses) >= 3  # re-opened with backoff, still failing
        t_fix = time.monotonic()
        failing.clear()
        await _until(lambda: not r.bridge.supervisor.bus_error, 2.0)
        await asyncio.sleep(0.3)
        ups = r.events("bus.up")
        assert ups[-1]["episode"] == 1
        assert ups[-1]["attempts"] >= 2
        assert r.peer.decoded(InverterCommand, t_fix)
        assert len(r.events("bus.down")) == 1


async def test_sigterm_path_ramps_and_sends_safe_final_frames() -> None:
    """request_stop runs the core's ramp; the last frames are torque 0, no intervention."""
    async with _start(uuid.uuid4().hex, {}) as r:
        await asyncio.sleep(0.5)
        t_stop = time.monotonic()
        r.bridge.request_stop("SIGTERM")
        await asyncio.wait_for(asyncio.shield(r.task), 3.0)
        await asyncio.sleep(0.1)
        cmds = r.peer.decoded(InverterCommand, t_stop)
        fbs = r.peer.decoded(TorqueFeedback, t_stop)
        last_cmd, last_fb = cmds[-1][1], fbs[-1][1]
        assert last_cmd.torque_command_nm == 0.0
        assert not last_cmd.enable
        assert last_fb.intervention_state is InterventionState.FAULT
        assert not last_fb.asr_ack
        torques = [c.torque_command_nm for _, c in cmds]
        steps = [a - b for a, b in itertools.pairwise(torques)]
        assert max(steps) < 20.0  # a ramp, not a step to zero
        assert r.bridge.stopped_cleanly
        assert r.events("gateway.stopped")[0]["safe"] is True
