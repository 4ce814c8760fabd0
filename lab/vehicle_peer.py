"""A peer that plays the ESP, the VCU and the inverter towards the gateway.

It sends ASR, VCU_Demand, INV_Status and INV_Electrical every 10 ms on absolute deadlines
(E2E-valid, through the codec), records every frame the gateway sends (checked with the
codec's Receiver, so E2E validity is part of what is recorded) and can inject each fault
of the core's fault table: lost frames, CRC errors, counter errors, bad DLC, SNA values.
The inverter echoes the commanded torque as its actual torque, as a healthy one would.

The frames of one cycle (:func:`partner_frames`) and their encoding with the injections
(:class:`PartnerEncoder`) are plain functions of the controls, so a test on virtual time
plays the same partners without the threads.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
import select
import threading
import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import can

from gateway.wire import e2e
from gateway.wire.codec import Codec, Receiver
from gateway.wire.dbc import load_database
from gateway.wire.decode_result import Decoded, DecodeError, DecodeResult
from gateway.wire.frames import (
    AsrRequest,
    DriveDirection,
    Frame,
    GatewayDiagnostics,
    InverterCommand,
    InverterElectrical,
    InverterState,
    InverterStatus,
    TorqueFeedback,
    TorqueLimits,
    VcuDemand,
)

PERIOD_S = 0.010  # the DBC cycle time of every frame the peer sends
TORQUE_CONSTANT_NM_PER_A = 0.65  # K_t of the default motor: the reported q-current
INVERTER_FAULT_CODE = 7  # any non-zero code: the gateway only tells fault from no fault
BAD_COUNTER_STEP = 5  # an alive counter that jumps: beyond any tolerated frame loss
# Before a send, the receive thread gets this long to read the gateway frames the kernel
# already holds, so the inverter reports the torque it was last commanded (a peer starved
# of CPU would otherwise report an old command's torque); then the frames go out anyway.
CATCH_UP_MAX_S = 0.050
CATCH_UP_POLL_S = 0.0005


class Inject(Enum):
    """How a sent frame is spoiled."""

    NONE = "none"
    DROP = "drop"  # not sent: the receiver's timeout runs
    BAD_CRC = "bad_crc"  # CRC byte inverted
    BAD_COUNTER = "bad_counter"  # counter jumps by 5 each frame
    BAD_DLC = "bad_dlc"  # one byte short
    SNA = "sna"  # one signal set to its SNA raw value (see PeerControls.sna_signal)


@dataclass
class PeerControls:
    """What the peer sends; change fields while it runs (read once per cycle)."""

    asr: AsrRequest = field(default_factory=lambda: AsrRequest(
        asr_request=False, msr_request=False, esp_intervention_active=False,
        torque_reduction_fast_pct=100.0, torque_reduct_slow_pct=100.0, msr_torque_pct=0.0))
    vcu: VcuDemand = field(default_factory=lambda: VcuDemand(
        drive_direction=DriveDirection.FORWARD, brake_pedal_pressed=False,
        driver_torque_demand_nm=100.0, accelerator_pedal_pct=40.0))
    motor_speed_rpm: float = 1500.0
    inverter_state: InverterState = InverterState.RUNNING
    actual_offset_nm: float = 0.0  # a faulty inverter: actual torque above the command
    dc_voltage_v: float = 380.0
    inject: dict[str, Inject] = field(default_factory=dict)  # message name -> injection
    sna_signal: dict[str, str] = field(default_factory=dict)  # message name -> signal


@dataclass(frozen=True, slots=True)
class Seen:
    """A frame the gateway sent, as the peer received it."""

    t_s: float  # monotonic receive time in the peer
    result: DecodeResult


def partner_frames(c: PeerControls, last_command: InverterCommand | None) -> list[Frame]:
    """One cycle of ASR, VCU_Demand, INV_Status and INV_Electrical as ``c`` says.

    The inverter reports the torque of ``last_command`` (0 Nm when disabled or none yet)
    plus ``c.actual_offset_nm`` as its actual torque.
    """
    actual = (last_command.torque_command_nm
              if last_command is not None and last_command.enable else 0.0)
    actual += c.actual_offset_nm
    return [
        c.asr,
        c.vcu,
        InverterStatus(state=c.inverter_state, motor_speed_rpm=c.motor_speed_rpm,
                       actual_torque_nm=actual, iq_actual_a=actual / TORQUE_CONSTANT_NM_PER_A,
                       fault_code=INVERTER_FAULT_CODE if c.inverter_state is InverterState.FAULT
                       else 0),
        InverterElectrical(dc_voltage_v=c.dc_voltage_v, dc_current_a=20.0,
                           motor_temperature_c=60.0, inverter_temperature_c=50.0,
                           torque_available_pct=100.0),
    ]


class PartnerEncoder:
    """Encodes the partners' frames with their alive counters, spoiled as ``c.inject`` says."""

    def __init__(self, codec: Codec) -> None:
        self.codec = codec
        self._db = load_database()
        self._counters: dict[str, int] = {}

    def encode(self, frame: Frame, c: PeerControls) -> can.Message | None:
        """The message to send for ``frame``, or None when the injection drops it."""
        name = self.codec.message_name(type(frame))
        inject = c.inject.get(name, Inject.NONE)
        if inject is Inject.DROP:
            return None
        counter = self._counters.get(name, 0)
        step = BAD_COUNTER_STEP if inject is Inject.BAD_COUNTER else 1
        self._counters[name] = (counter + step) % e2e.COUNTER_MODULO
        msg = self.codec.encode(frame, counter)
        if inject is Inject.BAD_CRC:
            data = bytearray(msg.data)
            data[e2e.CRC_BYTE] ^= 0xFF
            msg.data = data
        elif inject is Inject.BAD_DLC:
            msg.data = msg.data[:-1]
            msg.dlc = len(msg.data)
        elif inject is Inject.SNA:
            msg.data = bytearray(self._with_sna(name, bytes(msg.data), c.sna_signal[name]))
        return msg

    def _with_sna(self, name: str, payload: bytes, signal: str) -> bytes:
        """Re-encode ``payload`` with ``signal`` at its SNA raw value, CRC recomputed."""
        message = self._db.get_message_by_name(name)
        raw = message.decode(payload, decode_choices=False, scaling=False)
        sig = message.get_signal_by_name(signal)
        raw[signal] = next(v for v, text in sig.choices.items() if str(text) == "SNA")
        data = message.encode(raw, scaling=False, strict=False)
        ids = e2e.parse_data_ids(str(message.dbc.attributes["E2EDataIDs"].value), name)
        return e2e.protect(data, ids)


class VehiclePeer:
    """ESP + VCU + inverter on ``bus``; ``start()`` runs a sender and a receiver thread."""

    def __init__(self, bus: can.BusABC, controls: PeerControls | None = None) -> None:
        self.bus = bus
        self.controls = controls or PeerControls()
        self.codec = Codec()
        self._rx = Receiver(self.codec)
        self._encoder = PartnerEncoder(self.codec)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._seen: list[Seen] = []
        self._seen_t: list[float] = []  # receive times of _seen, for bisection
        self._last_command: InverterCommand | None = None
        self._fileno = _fileno(bus)
        self._processing = False  # the receive thread holds a frame it has not yet applied
        self._threads = [
            threading.Thread(target=self._send_loop, name="peer-send", daemon=True),
            threading.Thread(target=self._recv_loop, name="peer-recv", daemon=True),
        ]
        self.sent = 0

    def start(self) -> VehiclePeer:
        """Start sending and receiving."""
        for t in self._threads:
            t.start()
        return self

    def stop(self) -> None:
        """Stop both threads (the bus stays open; the caller shuts it down)."""
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)

    def set(self, **changes: Any) -> None:
        """Replace control fields atomically (e.g. ``asr=...``, ``inject={...}``)."""
        with self._lock:
            self.controls = dataclasses.replace(self.controls, **changes)

    # --- what the gateway sent ------------------------------------------------------

    def seen(self, since_s: float = 0.0) -> list[Seen]:
        """Every gateway frame received at or after ``since_s`` (monotonic)."""
        with self._lock:
            return self._seen[bisect.bisect_left(self._seen_t, since_s):]

    def decoded(self, frame_type: type[Frame], since_s: float = 0.0) -> list[tuple[float, Any]]:
        """(time, frame) of each valid frame of ``frame_type`` since ``since_s``."""
        return [(s.t_s, s.result.frame) for s in self.seen(since_s)
                if isinstance(s.result, Decoded) and isinstance(s.result.frame, frame_type)]

    def errors(self, since_s: float = 0.0) -> list[DecodeError]:
        """Gateway frames that failed the peer's checks (E2E, DLC, range) since ``since_s``."""
        return [s.result for s in self.seen(since_s) if isinstance(s.result, DecodeError)]

    def wait_for(self, predicate: Any, timeout_s: float, frame_type: type[Frame],
                 since_s: float = 0.0) -> Any:
        """Wait until a frame of ``frame_type`` satisfies ``predicate``; return it or None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for _, frame in reversed(self.decoded(frame_type, since_s)):
                if predicate(frame):
                    return frame
            time.sleep(0.01)
        return None

    # --- threads --------------------------------------------------------------------

    def _recv_loop(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                continue
            if msg is None:
                continue
            self._processing = True
            try:
                self._apply(msg)
            finally:
                self._processing = False

    def _apply(self, msg: can.Message) -> None:
        t_s = time.monotonic()
        if msg.arbitration_id not in _GATEWAY_IDS:
            return
        result = self._rx.receive(msg)
        with self._lock:
            self._seen.append(Seen(t_s, result))
            self._seen_t.append(t_s)
            if isinstance(result, Decoded) and isinstance(result.frame, InverterCommand):
                self._last_command = result.frame

    def _send_loop(self) -> None:
        start = time.monotonic()
        k = 0
        while not self._stop.is_set():
            k += 1
            due = start + k * PERIOD_S
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            woke = time.monotonic()
            # After a stall, send once and resume on the grid, as an ECU's task scheduler
            # does: a burst of the cycles it slept through would carry a stale actual
            # torque (the receive thread has not yet read the newer commands) and load the
            # gateway beyond the DBC rates.
            k = max(k, math.floor((woke - start) / PERIOD_S))
            self._catch_up()
            with self._lock:
                c = self.controls
                cmd = self._last_command
            for frame in partner_frames(c, cmd):
                self._send_one(frame, c)

    def _catch_up(self) -> None:
        """Wait (at most CATCH_UP_MAX_S) until the receive thread has applied what is queued."""
        if self._fileno is None:
            return
        deadline = time.monotonic() + CATCH_UP_MAX_S
        while ((self._processing or select.select([self._fileno], [], [], 0)[0])
               and time.monotonic() < deadline):
            time.sleep(CATCH_UP_POLL_S)

    def _send_one(self, frame: Frame, c: PeerControls) -> None:
        msg = self._encoder.encode(frame, c)
        if msg is None:
            return
        try:
            self.bus.send(msg)
            self.sent += 1
        except can.CanError:
            pass


def _fileno(bus: can.BusABC) -> int | None:
    """The bus's receiving descriptor, None for a bus without one (python-can's virtual)."""
    try:
        fd = bus.fileno()
    except NotImplementedError:
        return None
    return fd if isinstance(fd, int) and fd >= 0 else None


_GATEWAY_IDS = frozenset(
    Codec().frame_id(t) for t in (InverterCommand, TorqueFeedback, TorqueLimits,
                                  GatewayDiagnostics)
)
