"""The flood barrage's pieces: the period figures, and a flood that sends what it says."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from gateway.transport.udp_loopback import UdpLoopbackBus
from lab.barrage import ALIVE_COUNTER_MODULO, period_figures
from lab.flood_peer import BatchSender, _confined_sender
from lab.service_procs import REPO, random_group, random_port

PERIOD_S = 0.010
RECEIVE_TIMEOUT_S = 5.0


def _commands(n: int, start_s: float = 100.0) -> tuple[list[float], list[int]]:
    """``n`` commands every 10 ms with consecutive alive counters."""
    return ([start_s + i * PERIOD_S for i in range(n)],
            [i % ALIVE_COUNTER_MODULO for i in range(n)])


def test_regular_commands_have_regular_periods_and_no_loss() -> None:
    times, counters = _commands(101)
    fig = period_figures(times, counters, 100.0, 101.0, [])
    assert (fig.commands, fig.periods, fig.periods_left_out, fig.lost_commands) == (
        101, 100, 0, 0)
    assert fig.p99_ms == pytest.approx(10.0)
    assert fig.max_ms == pytest.approx(10.0)
    assert fig.max_all_ms == pytest.approx(10.0)


def test_a_gap_counts_and_a_missing_counter_is_a_lost_command() -> None:
    """A 30 ms gap without counter jump is late; a counter jump is a loss in transit."""
    times, counters = _commands(50)
    del times[20], counters[20]  # lost on the way: its counter is missing
    times[30:] = [t + 0.020 for t in times[30:]]  # the gateway was late by 20 ms once
    fig = period_figures(times, counters, 0.0, 200.0, [])
    assert fig.lost_commands == 1
    assert fig.max_ms == pytest.approx(30.0)
    assert fig.max_all_ms == pytest.approx(30.0)


def test_periods_a_machine_stall_explains_are_left_out() -> None:
    """A 50 ms gap inside a stall of the probe is counted apart, not judged."""
    times, counters = _commands(60)
    times[30:] = [t + 0.040 for t in times[30:]]
    stall = (times[29] + 0.002, times[30] - 0.002)
    fig = period_figures(times, counters, 0.0, 200.0, [stall])
    assert fig.max_all_ms == pytest.approx(50.0)
    assert fig.max_ms == pytest.approx(10.0)
    assert fig.periods_left_out >= 1
    assert fig.periods_left_out < fig.periods


def test_only_the_window_counts_and_every_period_in_a_stall_leaves_no_clean_figure() -> None:
    times, counters = _commands(100)
    fig = period_figures(times, counters, times[10], times[19], [(0.0, 1e9)])
    assert fig.commands == 10
    assert fig.periods_left_out == fig.periods == 9
    assert fig.p99_ms is None
    assert fig.max_ms is None
    with pytest.raises(ValueError, match="no period"):
        period_figures(times, counters, times[10], times[10], [])


def test_the_batch_sender_sends_the_ring_in_order_across_its_end() -> None:
    """sendmmsg batches deliver exactly the datagrams asked for, wrapping around the ring."""
    group, port = random_group(), random_port()
    ring = [bytes([i]) * (i + 1) for i in range(7)]
    with UdpLoopbackBus(channel=group, port=port) as rx:
        sock = _confined_sender()
        try:
            sock.connect((group, port))
            sender = BatchSender(sock, ring, max_batch=3)
            assert sender.send(5) == (5, 0)
            assert sender.send(6) == (6, 0)
        finally:
            sock.close()
        got: list[bytes] = []
        deadline = time.monotonic() + RECEIVE_TIMEOUT_S
        while len(got) < 11 and time.monotonic() < deadline:
            result = rx._loopback.recv(0.1)
            if result is not None:
                got.append(result[0])
    assert got == [ring[i % 7] for i in range(11)]


def test_the_flood_process_reports_what_it_sent() -> None:
    """``lab.flood_peer flood`` for a short time: rate x duration at most, counted."""
    group, port = random_group(), random_port()
    proc = subprocess.run([sys.executable, "-m", "lab.flood_peer", "flood", "--channel", group,
                           "--port", str(port), "--duration-s", "0.3", "--rate-dps", "2000"],
                          cwd=REPO, capture_output=True, text=True, timeout=60, check=True)
    lines = proc.stdout.split()
    assert lines[0] == "ready"
    result = json.loads(proc.stdout.splitlines()[-1])
    assert 0 < result["sent"] <= 2000 * 0.3 + 2
    assert result["send_errors"] == 0
    assert result["forfeited"] >= 0
    assert result["cpu_s"] > 0.0
    assert result["seconds"] >= 0.3

