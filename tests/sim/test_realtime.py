"""The real-time vehicle process against the gateway service on udp_loopback."""

from __future__ import annotations

import itertools
import os
import random
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from gateway.cli import main
from gateway.config import CanConfig, GatewayConfig, load_config
from gateway.sim.params import default_vehicle_params
from gateway.sim.run.realtime import (
    MIN_FRAME_SPACING_S,
    GatewayNotFoundError,
    PacingStats,
    _Link,
    receive_ids,
    run_realtime,
)
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.transport.bus import open_bus
from gateway.wire.codec import Codec
from gateway.wire.frames import GatewayFaults
from tests.core.rig import NO_REQUEST
from tests.service.harness import STALL_EXPLAINS_S, TIMEOUT_FAULTS

REPO = Path(__file__).resolve().parents[2]


def unique_bus() -> tuple[str, int]:
    """A multicast group and port of this test alone."""
    rng = random.SystemRandom()
    return (f"239.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}",
            rng.randrange(20000, 60000))


def write_config(tmp_path: Path) -> Path:
    group, port = unique_bus()
    path = tmp_path / "gateway.toml"
    path.write_text(f'[can]\ninterface = "udp_loopback"\nchannel = "{group}"\nport = {port}\n'
                    '\n[logging]\nlevel = "warning"\nformat = "json"\n', encoding="utf-8")
    return path


@pytest.fixture
def gateway(tmp_path: Path) -> Iterator[Path]:
    """`asr-gateway run` as a separate process; stopped with SIGTERM afterwards."""
    config = write_config(tmp_path)
    env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC")}
    proc = subprocess.Popen([sys.executable, "-m", "gateway.cli", "run", "--config",
                             str(config)], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        yield config
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            _, err = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            raise
    assert proc.returncode == 0, err


# The timeout faults a stall explains (tests/service/harness.py), and one more: the
# simulated inverter reports its own command timeout (a fault code) when the gateway's
# commands stop for 50 ms: inverter_reported.
TIMEOUT_FAULT_BITS = TIMEOUT_FAULTS.as_bits() | GatewayFaults(inverter_reported=True).as_bits()


def assert_gateway_normal_but_for_stalls(a: dict[str, np.ndarray],
                                         stalls: list[tuple[float, float]]) -> None:
    """The gateway reports NORMAL, except shortly after a stall of either process.

    The host stalls a process now and then for tens of ms. When the vehicle process
    stalls, its frames stop and the gateway rightly times them out; when the gateway
    stalls, its own overrun counter rises. Either explains a timeout fault; nothing
    explains another fault or a non-NORMAL state without a stall.
    """
    t, state, bits = a["t_s"], a["gateway_state"], a["gateway_faults"].astype(np.int64)
    overruns = a["gateway_cycle_overruns"]
    assert state[-1] in (1.0, 2.0, 3.0)  # the gateway came up
    for j in np.flatnonzero(state != 1.0):
        assert bits[j] & ~TIMEOUT_FAULT_BITS == 0, f"fault bits {bits[j]:#x} at t = {t[j]:.2f} s"
        window = (t >= t[j] - STALL_EXPLAINS_S) & (t <= t[j])
        vehicle_stalled = any(t[j] - STALL_EXPLAINS_S <= ts <= t[j] for ts, _ in stalls)
        gateway_stalled = bool(np.ptp(overruns[window]) > 0) if np.any(window) else False
        assert vehicle_stalled or gateway_stalled, (
            f"gateway state {state[j]:g} at t = {t[j]:.2f} s with no stall before it; "
            f"stalls: {stalls}")


@pytest.mark.slow
def test_loop_closes_with_the_service_process(gateway: Path) -> None:
    """Real time on udp_loopback: ESP asks, the service acknowledges and cuts the torque."""
    cfg = load_config(gateway)
    bus = open_bus(cfg.can, receive_ids=receive_ids(Codec()))
    try:
        result = run_realtime(bus, SCENARIOS["launch-low-mu"], ScenarioOptions(),
                              params=default_vehicle_params(), cfg=cfg, duration_s=2.0,
                              connect_timeout_s=20.0)
    finally:
        bus.shutdown()
    a = result.trace.arrays()
    st = result.stats
    assert result.stopped_early  # --duration-s ended it
    assert a["t_s"][-1] == pytest.approx(2.0, abs=0.011)
    # Integrity holds always. On a loaded machine the kernel drops a datagram now and
    # then (a full socket receive buffer while a process waits for the CPU), and the
    # next frame shows a counter jump: frames lost, never corrupted, and rarely.
    assert all(k.endswith("COUNTER") for k in st.rx_error_kinds), st.rx_error_kinds
    assert st.rx_errors <= 0.02 * st.frames_received, st.rx_error_kinds
    assert st.frames_received > 300  # three gateway frames per 10 ms, and more
    assert st.frames_sent + st.frames_skipped >= 7 * 200
    assert st.frames_skipped <= 0.05 * st.frames_sent  # only activations a delay cost
    active = (a["asr_request"] > 0.5) & (a["asr_ack"] > 0.5)
    assert np.count_nonzero(active) > 20
    assert np.any(a["intervention_state"][active] == 1)  # REDUCTION
    reduced = active & (a["driver_demand_nm"] > 100.0)
    assert np.any(a["torque_command_nm"][reduced] < 0.5 * a["driver_demand_nm"][reduced])
    assert_gateway_normal_but_for_stalls(a, st.stall_events)
    diag = result.vehicle.gateway_diagnostics
    assert diag is not None
    assert diag.rx_error_count <= 0.02 * st.frames_sent  # frames the gateway rejected
    assert st.steps == round(result.sim_time_s / 0.001)


def test_no_gateway_is_reported_after_the_connect_timeout() -> None:
    """Nobody answers on the bus: GatewayNotFoundError, and the CLI exits 3."""
    cfg = GatewayConfig(can=CanConfig(interface="virtual", channel="rt-no-gateway"))
    bus = open_bus(cfg.can, receive_ids=receive_ids(Codec()))
    try:
        with pytest.raises(GatewayNotFoundError, match="no answer from the gateway"):
            run_realtime(bus, SCENARIOS["launch-low-mu"], ScenarioOptions(),
                         params=default_vehicle_params(), cfg=cfg, connect_timeout_s=0.3)
    finally:
        bus.shutdown()


def test_vehicle_cli_exits_3_without_a_gateway(tmp_path: Path) -> None:
    """`asr-gateway vehicle` with no gateway on its bus gives up with exit status 3."""
    config = write_config(tmp_path)
    assert main(["vehicle", "--config", str(config), "--connect-timeout-s", "0.3"]) == 3


def test_vehicle_cli_refuses_a_bad_duration(tmp_path: Path) -> None:
    """A non-positive --duration-s is a usage error (exit 2)."""
    config = write_config(tmp_path)
    assert main(["vehicle", "--config", str(config), "--duration-s", "0"]) == 2


def test_a_catch_up_after_a_short_delay_sends_no_burst() -> None:
    """Frames due during a catch-up are skipped, not sent back to back (no false flood)."""
    sent: list[float] = []
    now = [0.0]

    class Recorder:
        channel_info = "recorder"

        def send(self, msg: object, timeout: float | None = None) -> None:
            sent.append(now[0])

    stats = PacingStats()
    link = _Link(Recorder(), Codec(), stats, send_asr=True,  # type: ignore[arg-type]
                 clock=lambda: now[0])
    for t in (0.0, 0.010, 0.0305, 0.0306, 0.0307, 0.040):  # 20 ms late, then caught up
        now[0] = t
        link.send([NO_REQUEST])
    assert sent == [0.0, 0.010, 0.0305, 0.040]
    assert stats.frames_skipped == 2
    assert all(b - a >= MIN_FRAME_SPACING_S for a, b in itertools.pairwise(sent))
