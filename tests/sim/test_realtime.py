"""The real-time vehicle process against the gateway service on udp_loopback."""

from __future__ import annotations

import itertools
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
from gateway.wire.frames import GatewayState
from lab.service_procs import loopback_bus, start_gateway, write_gateway_config
from tests.core.rig import NO_REQUEST


def _config(tmp_path: Path) -> Path:
    return write_gateway_config(tmp_path / "gateway.toml", loopback_bus())


@pytest.fixture
def gateway(tmp_path: Path) -> Iterator[Path]:
    """`asr-gateway run` as a separate process; stopped with SIGTERM afterwards."""
    config = _config(tmp_path)
    service = start_gateway(config)
    try:
        yield config
    finally:
        code = service.stop()
    assert code == 0, service.log_text()


@pytest.mark.slow
@pytest.mark.rt
def test_loop_closes_with_the_service_process_in_real_time(gateway: Path) -> None:
    """Real time on udp_loopback: ESP asks, the service acknowledges and cuts the torque.

    A real-time check (``make test-rt``): on a machine that stalls a process for tens of
    ms the gateway rightly times the vehicle out, and this test fails. The same loop is
    judged functionally offline (tests/sim) and on virtual time (tests/service).
    """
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
    # From the first NORMAL report on, the gateway stays NORMAL without a fault bit.
    state, bits = a["gateway_state"], a["gateway_faults"]
    up = int(np.argmax(state == GatewayState.NORMAL))
    assert state[up] == GatewayState.NORMAL
    assert np.all(state[up:] == GatewayState.NORMAL), np.unique(state[up:])
    assert np.all(bits[up:] == 0), np.unique(bits[up:])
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
    config = _config(tmp_path)
    assert main(["vehicle", "--config", str(config), "--connect-timeout-s", "0.3"]) == 3


def test_vehicle_cli_refuses_a_bad_duration(tmp_path: Path) -> None:
    """A non-positive --duration-s is a usage error (exit 2)."""
    config = _config(tmp_path)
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
