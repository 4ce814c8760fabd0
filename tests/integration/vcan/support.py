"""What the SocketCAN integration tests share: the vcan check, can-utils, the kernel's lists.

The tests run where ``vcan0`` exists: natively on a kernel with the ``vcan`` module, or
inside the User-Mode Linux guest of ``lab/uml.py`` (``make test-vcan``). Elsewhere they
skip and say how to run them; under CI (``CI=true``) a missing vcan is a failure.

Frames the service sent are decoded here with cantools directly, from the DBC, not with
the project's codec, so that a codec defect cannot hide in both ends.
"""

from __future__ import annotations

import functools
import os
import signal
import subprocess
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools
import pytest
from cantools.autosar.end_to_end import check_profile2_crc
from cantools.database.can import Database, Message

from lab import uml
from lab.service_procs import REPO, Bus

CHANNEL = "vcan0"
VCAN0 = Bus("socketcan", CHANNEL)
DBC = REPO / "dbc" / "asr_gateway.dbc"
GATEWAY_NODE = "GW"
PROC_CAN = Path("/proc/net/can")
# python-can sets CAN_EFF_FLAG in the mask of a standard-frame filter (extended=False),
# so that the kernel matches 11-bit frames only: the exact-match mask of open_bus.
SFF_EXACT_MASK = 0x800007FF
# candump has opened its socket once the kernel lists it; this long at most (s).
CANDUMP_START_S = 10.0
CANDUMP_STOP_S = 5.0
# candump's socket buffer (-r; as root beyond net.core.rmem_max): the default holds a
# few hundred frames, fewer than the bus carries while a loaded machine (a UML guest on
# one CPU with the service under SCHED_FIFO) does not run candump for a few 100 ms.
CANDUMP_RCVBUF_BYTES = 16 * 1024 * 1024
POLL_S = 0.02
# device can_id can_mask function userdata matches ident
RCVLIST_COLUMNS = 7


def require_vcan() -> None:
    """Skip (or, under CI, fail) unless vcan0 and can-utils are here."""
    problems: list[str] = []
    if not uml.host_has_vcan():
        problems.append("this kernel has no vcan0 (no CAN support, or `modprobe vcan` and "
                        "the deploy/80-vcan0.* networkd files not applied)")
    lacking = uml.missing(tools_only=True)
    if lacking:
        problems.append(uml.install_hint(lacking))
    if not problems:
        return
    reason = ("; ".join(problems) + ". Run `make test-vcan`: it runs these tests natively "
              "where the kernel has vcan, else in a User-Mode Linux guest")
    if os.environ.get("CI") == "true":
        pytest.fail(f"CI needs the SocketCAN tests to run: {reason}", pytrace=False)
    pytest.skip(reason)


@functools.cache
def database() -> Database:
    """The project's DBC, loaded by cantools."""
    db = cantools.database.load_file(str(DBC))
    assert isinstance(db, Database)
    return db


# The ESP's sensor frames name the gateway among their receivers for its generic yaw
# controller (ysc.mode = "generic") only; the service under test runs the default mode.
GENERIC_YSC_INPUTS = frozenset({"ESP_WheelSpeeds", "ESP_Dynamics", "ESP_Steering"})


def gateway_rx_ids() -> frozenset[int]:
    """Ids the gateway receives in its default mode: its DBC receive set less the YSC inputs."""
    return frozenset(m.frame_id for m in database().messages
                     if GATEWAY_NODE in m.receivers and m.name not in GENERIC_YSC_INPUTS)


def gateway_tx_ids() -> frozenset[int]:
    """Ids of the messages the gateway sends (DBC senders)."""
    return frozenset(m.frame_id for m in database().messages if GATEWAY_NODE in m.senders)


def frame_id(name: str) -> int:
    """The DBC id of message ``name``."""
    return int(database().get_message_by_name(name).frame_id)


def run_tool(*argv: str, timeout_s: float = 30.0) -> str:
    """Run a can-utils or iproute2 command; its stdout. Fails the test on a non-zero exit."""
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s,
                          check=False)
    assert proc.returncode == 0, f"{' '.join(argv)} exited {proc.returncode}: {proc.stderr}"
    return proc.stdout


def cansend(can_id: int, data: bytes, *, extended: bool = False) -> None:
    """``cansend vcan0 ID#DATA`` as a user types it."""
    ident = f"{can_id:08X}" if extended else f"{can_id:03X}"
    run_tool("cansend", CHANNEL, f"{ident}#{data.hex().upper()}")


def set_link(up: bool) -> None:
    """``ip link set vcan0 up`` / ``down``."""
    run_tool("ip", "link", "set", CHANNEL, "up" if up else "down")


@dataclass(frozen=True)
class RcvEntry:
    """One row of /proc/net/can/rcvlist_*: a kernel filter of one socket."""

    device: str
    can_id: int
    can_mask: int
    socket: str  # the kernel's userdata: the socket's address, the same for its filters
    matches: int


def rcvlist(name: str) -> list[RcvEntry]:
    """The rows of /proc/net/can/rcvlist_``name`` (fil, all, sff, err, ...)."""
    out: list[RcvEntry] = []
    for line in (PROC_CAN / f"rcvlist_{name}").read_text(encoding="ascii").splitlines():
        parts = line.split()
        if len(parts) == RCVLIST_COLUMNS and parts[-1] == "raw":
            out.append(RcvEntry(parts[0], int(parts[1], 16), int(parts[2], 16), parts[4],
                                int(parts[5])))
    return out


def kernel_stat(label: str) -> int:
    """A count from /proc/net/can/stats by its short label, e.g. ``RXF`` (received frames)."""
    for line in (PROC_CAN / "stats").read_text(encoding="ascii").splitlines():
        if line.rstrip().endswith(f"({label})"):
            return int(line.split()[0])
    msg = f"no ({label}) line in {PROC_CAN / 'stats'}"
    raise AssertionError(msg)


class Candump:
    """``candump -L vcan0 > FILE`` while the block runs; :meth:`messages` reads it back."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._proc: subprocess.Popen[bytes] | None = None

    def __enter__(self) -> Candump:
        before = {e.socket for e in rcvlist("all")}
        with self.path.open("wb") as out:
            self._proc = subprocess.Popen(
                ["candump", "-L", "-r", str(CANDUMP_RCVBUF_BYTES), CHANNEL], stdout=out,
                stderr=subprocess.PIPE)
        deadline = time.monotonic() + CANDUMP_START_S
        # Its socket receives everything: it shows in rcvlist_all once it is bound.
        while not {e.socket for e in rcvlist("all") if e.device == CHANNEL} - before:
            assert self._proc.poll() is None, self._proc.stderr.read() if self._proc.stderr \
                else "candump exited"
            assert time.monotonic() < deadline, "candump did not open its socket"
            time.sleep(POLL_S)
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        """Stop candump with SIGINT (it flushes and exits)."""
        proc = self._proc
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=CANDUMP_STOP_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()

    def messages(self) -> list[can.Message]:
        """Every frame candump logged, in order (python-can reads candump's -L format)."""
        with can.CanutilsLogReader(str(self.path)) as reader:
            return list(reader)


@dataclass(frozen=True)
class Decoded:
    """A frame of a capture decoded by cantools: time (s), message name, signals."""

    t_s: float
    name: str
    signals: dict[str, Any]
    data: bytes


def decode(messages: Iterable[can.Message], ids: Iterable[int]) -> list[Decoded]:
    """The frames with ``ids`` decoded by cantools (raw numbers, no choice names)."""
    db = database()
    wanted = set(ids)
    out = []
    for msg in messages:
        if msg.is_extended_id or msg.arbitration_id not in wanted:
            continue
        sig = db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)
        assert isinstance(sig, dict)
        out.append(Decoded(float(msg.timestamp),
                           db.get_message_by_frame_id(msg.arbitration_id).name,
                           dict(sig), bytes(msg.data)))
    return out


def e2e_data_ids(message: Message) -> list[int] | None:
    """The message's profile-2 data IDs from the DBC's E2EDataIDs (None: no E2E)."""
    attrs = message.dbc.attributes if message.dbc is not None else {}
    if "E2EProfile" not in attrs or attrs["E2EProfile"].value != "P02":
        return None
    return [int(x, 16) for x in str(attrs["E2EDataIDs"].value).split()]


def e2e_valid(name: str, data: bytes) -> bool:
    """Check one payload of ``name`` with cantools' profile-2 CRC check."""
    ids = e2e_data_ids(database().get_message_by_name(name))
    assert ids is not None, f"{name} has no E2E profile 2 in the DBC"
    return bool(check_profile2_crc(data, ids[data[1] & 0x0F]))


def collapse(values: Sequence[Any]) -> list[Any]:
    """``values`` with runs of equal neighbours folded into one."""
    out: list[Any] = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return out


def peer_bus(bus: Bus) -> can.BusABC:
    """A bus for a partner (``lab.vehicle_peer``) that receives only the gateway's frames."""
    from gateway.config import CanConfig  # noqa: PLC0415 - keeps the module light to import
    from gateway.transport.bus import open_bus  # noqa: PLC0415

    cfg = CanConfig.model_validate({"interface": bus.interface, "channel": bus.channel,
                                    "port": bus.port})
    return open_bus(cfg, receive_ids=gateway_tx_ids())
