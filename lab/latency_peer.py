"""Latency peer: plays ESP, VCU and inverter, and times ASR request -> inverter command.

Runs as its own process (``python -m lab.latency_peer ...``), single-threaded:
``bus.recv`` waits on the socket until the next 10 ms send deadline, and sends stay on
their absolute deadlines.

What is timed is the gateway, not this process:

* Send time: ``time.monotonic()`` right before ``bus.send`` of the encoded ASR frame (the
  encoding is this peer's work, not latency).
* Receive time: the kernel's receive timestamp of the frame (``msg.timestamp``:
  SO_TIMESTAMPNS on the loopback bus, SO_TIMESTAMP on SocketCAN), the moment the frame
  reached this peer's socket. It is wall-clock time, converted to the monotonic clock
  with the offset between the two clocks read at every cycle (so clock slewing cannot
  accumulate). A time taken in Python after ``recv`` would add this process's own
  wake-up and, when it is not scheduled, everything it has not read yet. That delay is
  measured too and reported (``receive_delay_*``), apart from the latency.
* Acceptance filters: the bus passes only the gateway's frames (in the kernel on
  SocketCAN, inside the bus's receive call on the loopback bus), as an ECU's CAN
  controller would, so unrelated frames are not decoded here.
  The background load still reaches the gateway, which has to filter it itself.
* Before each send deadline the frames already queued are read, so a response that
  arrived in time counts even when this process ran late. A deadline missed by more
  than a whole period is skipped (counted in ``peer_skipped_cycles``), never made up
  by a burst of stale frames: a burst would load the gateway beyond the DBC rates.

The fast-path target (TorqueReductionFast) steps down one DBC bit (0.390625 %) per ASR
frame from ``--high-pct`` to ``--low-pct``, then jumps back up; only the down-steps are
timed. A down-step must show in the command at once (the fast path is applied in the
same cycle), so the first GW_InverterCommand whose torque is the new target's is the
response. The jump back up is not timed: the core ramps torque up at the recovery rate,
and the next series starts once the command is back at the high value. A step whose
response has not arrived by the next deadline (at least half a period later; a step sent
late is held with its target repeated) is counted (``unmatched``), not timed: the command
was held up, or it did not follow the ASR target (a fault ramp after lost frames).

Prints one JSON object: latencies (ms), TorqueFeedback gaps, the last diagnostics.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

import can

from gateway.config import CanConfig
from gateway.transport.bus import open_bus
from gateway.wire import e2e
from gateway.wire.codec import Codec, Receiver
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    GatewayDiagnostics,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
)
from lab.cycle_slots import account, max_gap_s
from lab.stats import percentile

PERIOD_S = 0.010  # DBC cycle time of ASR, VCU_Demand and INV_Status
# Before a send deadline, read at most this many queued frames: the gateway sends 3-5
# frames per cycle, so this only bounds the work after a long stall of this process.
MAX_DRAIN_FRAMES = 64
# A step is judged unanswered at the first deadline at least this long after it was sent:
# a whole period when the peer is on time, never less than half of one when it was late.
MIN_RESPONSE_WINDOW_S = PERIOD_S / 2
PCT_PER_BIT = 0.390625  # DBC resolution of TorqueReductionFast
MATCH_TOLERANCE_NM = 0.4  # below the 1.02 Nm between neighbouring targets at 260 Nm
DRIVER_DEMAND_NM = 255.0
MOTOR_SPEED_RPM = 1500.0
SETTLE_TIMEOUT_S = 2.0  # the jump back up must settle within this (ramp at 400 Nm/s)


class Peer:
    """Sender state, receive bookkeeping and the step sequence."""

    def __init__(self, bus: can.BusABC, high_pct: float, low_pct: float) -> None:
        self.bus = bus
        self.codec = Codec()
        self.rx = Receiver(self.codec)
        self.counters: dict[type[Any], int] = {}
        self.high_bits = round(high_pct / PCT_PER_BIT)
        self.low_bits = round(low_pct / PCT_PER_BIT)
        self.bits = self.high_bits
        self.settling = True
        self.settle_start_s = time.monotonic()
        self.pending: tuple[float, float] | None = None  # (send time, expected torque)
        # Wall clock (kernel receive timestamps) -> monotonic, read at every cycle.
        self.wall_to_monotonic_s = time.monotonic() - time.time()
        self.receive_delays_ms: list[float] = []  # recv returned - kernel stamp, responses
        self.reference_nm: float | None = None
        self.last_command: InverterCommand | None = None
        self.latencies_ms: list[float] = []
        self.latency_send_times: list[float] = []  # monotonic send time of each sample
        self.unmatched = 0
        self.unmatched_times: list[float] = []  # send times of the unmatched steps
        self.settle_timeouts = 0
        self.feedback_times: list[float] = []
        self.last_diag: GatewayDiagnostics | None = None
        self.rx_invalid = 0
        self.id_command = self.codec.frame_id(InverterCommand)

    def encode(self, frame: Any) -> can.Message:
        t = type(frame)
        counter = self.counters.get(t, 0)
        self.counters[t] = (counter + 1) % e2e.COUNTER_MODULO
        return self.codec.encode(frame, counter)

    def send(self, frame: Any) -> None:
        self.bus.send(self.encode(frame))

    def arrival_s(self, msg: can.Message, read_s: float) -> float:
        """Monotonic time the frame reached the socket (its kernel timestamp)."""
        if msg.timestamp <= 0.0:  # no kernel timestamp: the time recv returned
            return read_s
        return float(msg.timestamp) + self.wall_to_monotonic_s

    def expected_nm(self, bits: int) -> float | None:
        if self.reference_nm is None:
            return None
        return min(DRIVER_DEMAND_NM, bits * PCT_PER_BIT * self.reference_nm / 100.0)

    def cycle(self, now_s: float) -> None:
        """Send one 10 ms set of frames; advance the step sequence."""
        self.wall_to_monotonic_s = time.monotonic() - time.time()
        cmd = self.last_command
        actual = cmd.torque_command_nm if cmd is not None and cmd.enable else 0.0
        self.send(VcuDemand(drive_direction=DriveDirection.FORWARD, brake_pedal_pressed=False,
                            driver_torque_demand_nm=DRIVER_DEMAND_NM, accelerator_pedal_pct=80.0))
        self.send(InverterStatus(state=InverterState.RUNNING, motor_speed_rpm=MOTOR_SPEED_RPM,
                                 actual_torque_nm=actual, iq_actual_a=actual / 0.65,
                                 fault_code=0))
        self.send(InverterElectrical(dc_voltage_v=380.0, dc_current_a=40.0,
                                     motor_temperature_c=60.0, inverter_temperature_c=50.0,
                                     torque_available_pct=100.0))
        if self.pending is not None and now_s - self.pending[0] < MIN_RESPONSE_WINDOW_S:
            # This peer sent the step late, close to this deadline: the step keeps waiting
            # for its response (the ASR frame repeats the target) instead of being judged
            # after a fraction of a period.
            self._send_asr()
            return
        if self.pending is not None:
            # No response by this deadline: the gateway was held up, or its command is in a
            # transient that does not follow the ASR target (a fault ramp after frames were
            # lost). Counted; the sequence goes on, so the steps after it are timed as usual.
            self.unmatched += 1
            self.unmatched_times.append(self.pending[0])
            self.pending = None
        if self.settling:
            high = self.expected_nm(self.high_bits)
            if high is not None and cmd is not None and abs(
                    cmd.torque_command_nm - high) <= MATCH_TOLERANCE_NM:
                self.settling = False
            elif now_s - self.settle_start_s > SETTLE_TIMEOUT_S:
                self.settle_timeouts += 1
                self.settle_start_s = now_s
        elif self.bits > self.low_bits:
            self.bits -= 1
            expected = self.expected_nm(self.bits)
            if expected is not None:
                self.pending = (-1.0, expected)  # a new step: stamped when it is sent
        else:
            self.bits = self.high_bits
            self.settling = True
            self.settle_start_s = now_s
        self._send_asr()

    def _send_asr(self) -> None:
        """Send the ASR frame for the present target; stamp a new step's send time."""
        asr = self.encode(AsrRequest(
            asr_request=True, msr_request=False, esp_intervention_active=True,
            torque_reduction_fast_pct=self.bits * PCT_PER_BIT, torque_reduct_slow_pct=100.0,
            msr_torque_pct=0.0))
        if self.pending is not None and self.pending[0] < 0.0:
            self.pending = (time.monotonic(), self.pending[1])
        self.bus.send(asr)

    def received(self, msg: can.Message, read_s: float) -> None:
        """Handle one frame; ``read_s`` is when recv returned it (monotonic s)."""
        t_s = self.arrival_s(msg, read_s)
        result = self.rx.receive(msg)
        if not isinstance(result, Decoded):
            if msg.arbitration_id in GATEWAY_IDS:
                self.rx_invalid += 1
            return
        frame = result.frame
        if isinstance(frame, InverterCommand):
            self.last_command = frame
            if self.pending is not None and abs(
                    frame.torque_command_nm - self.pending[1]) <= MATCH_TOLERANCE_NM:
                self.latencies_ms.append((t_s - self.pending[0]) * 1e3)
                self.latency_send_times.append(self.pending[0])
                self.receive_delays_ms.append((read_s - t_s) * 1e3)
                self.pending = None
        elif isinstance(frame, TorqueFeedback):
            self.feedback_times.append(t_s)
        elif isinstance(frame, TorqueLimits):
            self.reference_nm = frame.reference_torque_nm
        elif isinstance(frame, GatewayDiagnostics):
            self.last_diag = frame


GATEWAY_IDS = frozenset(Codec().frame_id(t) for t in (InverterCommand, TorqueFeedback,
                                                      TorqueLimits, GatewayDiagnostics))


def next_slot(index: int, elapsed_periods: float) -> tuple[int, int]:
    """Slot to send after slot ``index``, and how many slots are skipped, at this time.

    Deadlines are absolute (slot k is due k periods after the start); ``elapsed_periods``
    is the time now, in periods since the start. The next slot is ``index + 1`` unless its
    deadline has already passed when slot ``index`` is done (this peer ran a period
    late): then the next slot still ahead is sent and the ones passed are skipped. A late
    peer never sends stale cycles back to back, and every ASR step has a whole period
    for its response.
    """
    ahead = math.floor(elapsed_periods) + 1  # the first slot whose deadline is still ahead
    nxt = max(index + 1, ahead)
    return nxt, nxt - (index + 1)


def drain(bus: can.BusABC, peer: Peer) -> None:
    """Handle the frames already queued (at most :data:`MAX_DRAIN_FRAMES`)."""
    for _ in range(MAX_DRAIN_FRAMES):
        msg = bus.recv(timeout=0.0)
        if msg is None:
            return
        peer.received(msg, time.monotonic())


def _percentile_or_none(values: list[float], q: float) -> float | None:
    """:func:`~lab.stats.percentile` of ``values``; None without any (JSON null)."""
    return percentile(values, q) if values else None


def main() -> int:
    """Run until ``--samples`` latencies or ``--duration-s``; print the JSON result."""
    parser = argparse.ArgumentParser()
    parser.add_argument("--interface", default="udp_loopback")
    parser.add_argument("--channel", required=True)
    parser.add_argument("--port", type=int, default=43113)
    parser.add_argument("--samples", type=int, default=0, help="stop after this many")
    parser.add_argument("--duration-s", type=float, default=0.0, help="or after this long")
    parser.add_argument("--timeout-s", type=float, default=600.0)
    parser.add_argument("--high-pct", type=float, default=90.0)
    parser.add_argument("--low-pct", type=float, default=20.0)
    args = parser.parse_args()
    if args.samples <= 0 and args.duration_s <= 0:
        parser.error("give --samples or --duration-s")

    bus = open_bus(CanConfig(interface=args.interface, channel=args.channel, port=args.port),
                   receive_ids=GATEWAY_IDS)
    peer = Peer(bus, args.high_pct, args.low_pct)
    print(json.dumps({"ready": True}), flush=True)
    start = time.monotonic()
    k = 0
    next_send = start
    skipped = 0
    while True:
        now = time.monotonic()
        elapsed = now - start
        if args.samples and len(peer.latencies_ms) >= args.samples:
            break
        if args.duration_s and elapsed >= args.duration_s:
            break
        if elapsed >= args.timeout_s:
            break
        if now >= next_send:
            drain(bus, peer)
            peer.cycle(now)
            k, late = next_slot(k, (time.monotonic() - start) / PERIOD_S)
            skipped += late
            next_send = start + k * PERIOD_S
            continue
        msg = bus.recv(timeout=next_send - now)
        if msg is not None:
            peer.received(msg, time.monotonic())
    bus.shutdown()
    settled = [t for t in peer.feedback_times if t - start >= 1.0]  # after start-up
    cycles = account(settled, PERIOD_S)
    diag = peer.last_diag
    print(json.dumps({
        "latencies_ms": peer.latencies_ms,
        "latency_send_times": peer.latency_send_times,
        "unmatched": peer.unmatched,
        "unmatched_times": peer.unmatched_times,
        "settle_timeouts": peer.settle_timeouts,
        "feedback_frames": len(peer.feedback_times),
        "feedback_cycles": cycles.cycles,
        "missed_cycles": len(cycles.missing_times),
        "missed_slot_times": cycles.missing_times,
        "late_feedback_frames": cycles.late_frames,
        "max_feedback_gap_ms": max_gap_s(settled) * 1e3,
        "rx_invalid": peer.rx_invalid,
        "receive_delay_p50_ms": _percentile_or_none(peer.receive_delays_ms, 0.50),
        "receive_delay_p99_ms": _percentile_or_none(peer.receive_delays_ms, 0.99),
        "peer_skipped_cycles": skipped,
        "reference_nm": peer.reference_nm,
        "service_overruns": diag.cycle_overruns if diag is not None else None,
        "service_rx_errors": diag.rx_error_count if diag is not None else None,
        "service_state": diag.state.name if diag is not None else None,
        "elapsed_s": time.monotonic() - start,
    }), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
