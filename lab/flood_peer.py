"""The two sides of the flood benchmark, each in its own process, on the loopback bus only.

``python -m lab.flood_peer partner --channel G --port P --duration-s 12`` plays the
ESP, the VCU and the inverter (every frame each 10 ms on absolute deadlines, the inverter
echoing the commanded torque) and records the kernel receive time of every
GW_InverterCommand. On SIGTERM or after the duration it prints one JSON object: the
command times (monotonic s) and alive counters, the datagrams its socket dropped (with
the kernel filter these include the flood it filtered out), the frames it sent.

``python -m lab.flood_peer flood --channel G --port P --rate-dps 50000
--duration-s 8`` sends hostile datagrams at the given rate, in bursts every millisecond
(one ``sendmmsg`` call each, see :class:`BatchSender`), for the given time (so at most
rate x duration datagrams), and prints how many it sent, how many it could not send in
time, and its CPU time. Both sockets are confined to ``lo`` exactly as the udp_loopback
bus confines its own.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import json
import math
import os
import random
import resource
import signal
import socket
import struct
import sys
import threading
import time
from typing import Any

import can
import msgpack
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS
from can.interfaces.udp_multicast.utils import pack_message

from gateway.transport.udp_loopback import LOOPBACK_ADDRESS, MAX_DATAGRAM_BYTES
from gateway.wire.codec import Codec, Transmitter
from gateway.wire.decode_result import Decoded
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    VcuDemand,
)

PERIOD_S = 0.010  # the DBC cycle time of every frame the partners send
TICK_S = 0.001  # the flood's burst interval
# After a delay the flood sends at most this many ticks' worth at once (then drops the rest).
CATCH_UP_TICKS = 2
# Linux: SO_RXQ_OVFL (asm-generic/socket.h) reports the datagrams the socket dropped,
# SO_RCVBUFFORCE lets root go beyond rmem_max. The recorder must not lose commands to its
# own full buffer while the flood passes through it too.
SO_RXQ_OVFL = 40
SO_RCVBUFFORCE = 33
RECORDER_BUFFER_BYTES = 16 << 20
# Distinct hostile datagrams built once and sent in turn.
HOSTILE_VARIANTS = 2048
STOP_JOIN_TIMEOUT_S = 2.0
FLOOD_NICE = -10


def _confined_sender() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, b"lo")
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(LOOPBACK_ADDRESS))
    sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    sock.bind((LOOPBACK_ADDRESS, 0))
    return sock


def hostile_datagrams(n: int, seed: int = 9) -> list[bytes]:
    """What an attacker puts on the group: garbage, malformed frames, and frames the
    gateway receives that are wrong (broken CRC, FD, remote, wrong DLC, error frames that
    no controller made), plus replays of valid ASR frames. Never a controller-shaped
    bus-off, which re-opens the bus by design."""
    rng = random.Random(seed)
    codec = Codec()
    tx = Transmitter(codec)
    asr = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                     torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                     msr_torque_pct=0.0)
    replays = [tx.encode(asr) for _ in range(16)]  # a captured counter cycle
    ids = [codec.frame_id(t) for t in (AsrRequest, VcuDemand, InverterStatus)]
    out: list[bytes] = []
    for i in range(n):
        kind = i % 10
        frame_id = ids[i % len(ids)]
        if kind == 0:
            out.append(rng.randbytes(rng.randrange(1, 120)))
        elif kind == 1:
            out.append(msgpack.packb([rng.random(), "x" * rng.randrange(20)]))
        elif kind == 2:  # the datagram: a float identifier
            fields = msgpack.unpackb(pack_message(can.Message(
                arbitration_id=frame_id, is_extended_id=False, data=bytes(8))), raw=False)
            fields["arbitration_id"] = float(frame_id)
            out.append(msgpack.packb(fields, use_bin_type=True))
        elif kind == 3:  # broken CRC
            msg = tx.encode(asr)
            data = bytearray(msg.data)
            data[0] ^= 0xFF
            out.append(pack_message(can.Message(arbitration_id=msg.arbitration_id,
                                                is_extended_id=False, data=data)))
        elif kind == 4:
            out.append(pack_message(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                                is_fd=True, data=rng.randbytes(12))))
        elif kind == 5:
            out.append(pack_message(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                                is_remote_frame=True, dlc=8)))
        elif kind == 6:
            out.append(pack_message(can.Message(arbitration_id=frame_id, is_extended_id=False,
                                                data=rng.randbytes(rng.randrange(8)))))
        elif kind == 7:  # the error frame (29-bit) and a bus error report
            classes, extended = ((0x0C0, True) if i % 20 < 10 else (0x088, False))
            out.append(pack_message(can.Message(arbitration_id=classes, is_extended_id=extended,
                                                is_error_frame=True, data=bytes(8))))
        elif kind == 8:
            out.append(pack_message(can.Message(arbitration_id=rng.randrange(0x400, 0x7FF),
                                                is_extended_id=False, data=bytes(8))))
        else:
            out.append(pack_message(replays[i % len(replays)]))
    return [d for d in out if len(d) <= MAX_DATAGRAM_BYTES]


class BatchSender:
    """Sends datagrams from a fixed ring in batches, one ``sendmmsg`` call per batch.

    ``sendto`` costs one system call per datagram, and on a 2-core machine that shares a
    core with the gateway the flood then falls short of its rate (about 40k of 50k
    datagrams/s); one call per millisecond's batch about halves the sender's cost per
    datagram. The socket is connected to the group, so no message carries an address.
    """

    def __init__(self, sock: socket.socket, datagrams: list[bytes], max_batch: int) -> None:
        self._libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        self._libc.sendmmsg.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint,
                                        ctypes.c_int]
        self._sock = sock
        self._count = len(datagrams)
        # The ring plus its first max_batch entries again: a batch never wraps around.
        ring = datagrams + datagrams[:max_batch]
        self._buffers = [ctypes.create_string_buffer(d, len(d)) for d in datagrams]
        self._iovs = (_IoVec * len(datagrams))(*[
            _IoVec(ctypes.addressof(b), len(d)) for b, d in zip(self._buffers, datagrams,
                                                                 strict=True)])
        self._headers = (_MMsgHdr * len(ring))()
        for i in range(len(ring)):
            self._headers[i].hdr.iov = ctypes.addressof(self._iovs[i % self._count])
            self._headers[i].hdr.iovlen = 1
        self._max_batch = max_batch
        self.next = 0  # the ring index of the next datagram

    def send(self, n: int) -> tuple[int, int]:
        """Send the next ``n`` datagrams of the ring; (sent, refused by the kernel)."""
        sent = refused = 0
        while n > 0:
            batch = min(n, self._max_batch)
            at = ctypes.addressof(self._headers) + self.next * ctypes.sizeof(_MMsgHdr)
            done = self._libc.sendmmsg(self._sock.fileno(), at, batch, 0)
            if done <= 0:
                done = batch  # a full buffer: these are lost, as on a bus
                refused += batch
            else:
                sent += done
            self.next = (self.next + done) % self._count
            n -= done
        return sent, refused


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [("name", ctypes.c_void_p), ("namelen", ctypes.c_uint32),
                ("iov", ctypes.c_void_p), ("iovlen", ctypes.c_size_t),
                ("control", ctypes.c_void_p), ("controllen", ctypes.c_size_t),
                ("flags", ctypes.c_int)]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("hdr", _MsgHdr), ("len", ctypes.c_uint)]


def flood(group: str, port: int, rate_dps: float, duration_s: float) -> dict[str, Any]:
    """Send hostile datagrams at ``rate_dps`` for ``duration_s``; what was sent.

    ``sent`` counts the datagrams the kernel took, ``send_errors`` those it refused,
    ``forfeited`` those it did not send because it was not run in time (beyond the
    catch-up), ``cpu_s`` the process's CPU time (s).
    """
    datagrams = hostile_datagrams(HOSTILE_VARIANTS)
    sock = _confined_sender()
    sock.connect((group, port))
    # A larger share of the CPU than the machine's other work (the rate is the point), but
    # no real-time policy: it must not starve anything while it cannot keep up.
    with contextlib.suppress(PermissionError):
        os.setpriority(os.PRIO_PROCESS, 0, FLOOD_NICE)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    per_tick = rate_dps * TICK_S
    sender = BatchSender(sock, datagrams, max(1, math.ceil(CATCH_UP_TICKS * per_tick)))
    sent = errors = 0
    owed = forfeited = 0.0
    start = time.monotonic()
    k = 0
    print("ready", flush=True)
    while not stop.is_set():
        now = time.monotonic()
        if now - start >= duration_s:
            break
        due = start + k * TICK_S
        if now < due:
            time.sleep(due - now)
        k += 1
        # Catch up after a delay, but by a few ticks' worth at most: the rate is a rate.
        owed += per_tick
        cap = CATCH_UP_TICKS * per_tick
        if owed > cap:
            forfeited += owed - cap
            owed = cap
        whole = int(owed)
        owed -= whole
        done, refused = sender.send(whole)
        sent += done
        errors += refused
    elapsed = time.monotonic() - start
    sock.close()
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {"sent": sent, "send_errors": errors, "seconds": elapsed,
            "forfeited": round(forfeited), "cpu_s": usage.ru_utime + usage.ru_stime}


# python-can's pack_message writes a map whose first key is "timestamp" (a float64) and
# whose second is "arbitration_id": the identifier's msgpack bytes start at this offset
# of the datagram (1 map byte, 10 key bytes, 9 value bytes, 15 key bytes).
ID_OFFSET = 35
UDP_HEADER_BYTES = 8  # a UDP socket's filter sees the datagram behind its UDP header
SO_ATTACH_FILTER = 26
_BPF_LD_H_ABS, _BPF_LD_B_ABS, _BPF_JEQ_K, _BPF_RET_K = 0x28, 0x30, 0x15, 0x06


def _attach_command_filter(sock: socket.socket, frame_id: int) -> bool:
    """Let the kernel drop every datagram but those of ``frame_id`` (a uint16 in msgpack).

    The flood then costs the recorder nothing in Python; False where the kernel refuses
    (the recorder filters in Python then).
    """
    at = UDP_HEADER_BYTES + ID_OFFSET
    program = [  # (code, jump if true, jump if false, k)
        (_BPF_LD_H_ABS, 0, 0, at),  # msgpack uint16 marker and high byte
        (_BPF_JEQ_K, 0, 3, 0xCD00 | (frame_id >> 8)),
        (_BPF_LD_B_ABS, 0, 0, at + 2),  # low byte
        (_BPF_JEQ_K, 0, 1, frame_id & 0xFF),
        (_BPF_RET_K, 0, 0, 0xFFFF),  # keep
        (_BPF_RET_K, 0, 0, 0),  # drop
    ]
    code = b"".join(struct.pack("HBBI", *insn) for insn in program)
    buffer = ctypes.create_string_buffer(code)
    prog = struct.pack("HL", len(program), ctypes.addressof(buffer))
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, prog)
    except OSError:
        return False
    return True


class Recorder(threading.Thread):
    """Kernel receive times of every GW_InverterCommand, from a raw confined socket."""

    def __init__(self, group: str, port: int, codec: Codec) -> None:
        super().__init__(name="recorder", daemon=True)
        self.codec = codec
        self._prefix = msgpack.packb("arbitration_id") + msgpack.packb(
            codec.frame_id(InverterCommand))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_BINDTODEVICE, b"lo")
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RECORDER_BUFFER_BYTES)
        except PermissionError:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECORDER_BUFFER_BYTES)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
        self.kernel_filtered = _attach_command_filter(self.sock, codec.frame_id(InverterCommand))
        self.sock.bind((group, port))
        self.sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                             socket.inet_aton(group) + socket.inet_aton(LOOPBACK_ADDRESS))
        self.sock.settimeout(0.05)
        self.times: list[float] = []
        self.counters: list[int] = []  # the alive counter of each: a jump is a lost command
        self.last_torque_nm = 0.0
        self.dropped = 0
        self.stop_flag = threading.Event()

    def run(self) -> None:
        ancillary = socket.CMSG_SPACE(16) + socket.CMSG_SPACE(4)
        while not self.stop_flag.is_set():
            try:
                data, anc, _flags, _addr = self.sock.recvmsg(MAX_DATAGRAM_BYTES, ancillary)
            except TimeoutError:
                continue
            stamp = None
            for level, kind, payload in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("@qq", payload[:16])
                    stamp = sec + nsec * 1e-9
                elif level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL:
                    self.dropped = struct.unpack("@I", payload[:4])[0]
            if self._prefix not in data or stamp is None:
                continue  # not a command: most of what passes here is the flood
            try:
                msg = can.Message(**{**msgpack.unpackb(data, raw=False), "check": True})
            except Exception:  # noqa: BLE001 - a hostile copy of the id: skip it
                continue
            result = self.codec.decode(msg)
            if not (isinstance(result, Decoded) and isinstance(result.frame, InverterCommand)):
                continue
            # Wall stamp to monotonic: the offset read now (the stamp is microseconds old).
            self.times.append(stamp - (time.time() - time.monotonic()))
            self.counters.append(-1 if result.counter is None else result.counter)
            self.last_torque_nm = (result.frame.torque_command_nm if result.frame.enable
                                   else 0.0)


def partner(group: str, port: int, duration_s: float) -> dict[str, Any]:
    """ESP, VCU and inverter every 10 ms for ``duration_s``; the command times seen."""
    codec = Codec()
    tx = Transmitter(codec)
    recorder = Recorder(group, port, codec)
    recorder.start()
    # Send-only, as the flood: a receiving socket here would be one more copy of the flood.
    sock = _confined_sender()
    dest = (group, port)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    asr = AsrRequest(asr_request=False, msr_request=False, esp_intervention_active=False,
                     torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0,
                     msr_torque_pct=0.0)
    vcu = VcuDemand(drive_direction=DriveDirection.FORWARD, brake_pedal_pressed=False,
                    driver_torque_demand_nm=100.0, accelerator_pedal_pct=40.0)
    sent = 0
    start = time.monotonic()
    print("ready", flush=True)
    k = 0
    while not stop.is_set() and time.monotonic() - start < duration_s:
        due = start + k * PERIOD_S
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        # After a stall, resume on the grid with one send, as an ECU's scheduler does.
        k = max(k + 1, math.floor((time.monotonic() - start) / PERIOD_S) + 1)
        actual = recorder.last_torque_nm
        frames: list[Frame] = [
            asr, vcu,
            InverterStatus(state=InverterState.RUNNING, motor_speed_rpm=1500.0,
                           actual_torque_nm=actual, iq_actual_a=actual / 0.65, fault_code=0),
            InverterElectrical(dc_voltage_v=380.0, dc_current_a=20.0, motor_temperature_c=60.0,
                               inverter_temperature_c=50.0, torque_available_pct=100.0),
        ]
        for frame in frames:
            try:
                sock.sendto(pack_message(tx.encode(frame)), dest)
                sent += 1
            except OSError:
                pass
    recorder.stop_flag.set()
    recorder.join(timeout=STOP_JOIN_TIMEOUT_S)
    sock.close()
    recorder.sock.close()
    return {"command_times": recorder.times, "command_counters": recorder.counters,
            "dropped": recorder.dropped, "sent": sent,
            "kernel_filtered": recorder.kernel_filtered}


def main(argv: list[str] | None = None) -> int:
    """Run one side until its duration has passed (or SIGTERM); print its JSON result."""
    parser = argparse.ArgumentParser(prog="python -m lab.flood_peer")
    parser.add_argument("role", choices=["partner", "flood"])
    parser.add_argument("--channel", required=True)
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--duration-s", type=float, required=True)
    parser.add_argument("--rate-dps", type=float, default=50_000.0)
    args = parser.parse_args(argv)
    if args.role == "flood":
        result = flood(args.channel, args.port, args.rate_dps, args.duration_s)
    else:
        result = partner(args.channel, args.port, args.duration_s)
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
