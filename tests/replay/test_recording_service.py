"""``asr-gateway run --record``: rotating recordings that never hold up or stop the control.

In-process tests of :class:`~gateway.service.recording.Recorder` (rotation, the bound on
the files kept, a full disk, a queue the writer cannot keep up with), then the service as
a real process on the loopback bus with the vehicle peer feeding it. Waits are liveness
bounds for a loaded machine, never requirements.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.commands import run_cmd
from gateway.config import CanConfig
from gateway.service import events as ev
from gateway.service import recording as rec
from gateway.service.recording import Recorder, RecordingError, RecordingOptions
from gateway.transport.udp_loopback import UdpLoopbackBus
from gateway.wire.codec import Codec
from gateway.wire.frames import AsrRequest, InverterCommand, InverterStatus, VcuDemand
from lab.service_procs import ServiceProcess, loopback_bus, start_gateway, write_gateway_config
from lab.vehicle_peer import VehiclePeer

CODEC = Codec()
LIVENESS_S = 10.0
FULL_DEVICE = Path("/dev/full")  # every write fails with ENOSPC: a full disk, for real
SMALL_FILE_BYTES = 4096


def frames(n: int, *, start_s: float = 1.7e9) -> Iterator[can.Message]:
    """``n`` partner frames 1 ms apart, stamped on the wall clock."""
    tx_ids = [CODEC.frame_id(t) for t in (AsrRequest, VcuDemand, InverterStatus)]
    for i in range(n):
        yield can.Message(timestamp=start_s + i * 1e-3, arbitration_id=tx_ids[i % 3],
                          is_extended_id=False, data=bytes([i % 256] * 8))


def wait_until(predicate: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + LIVENESS_S
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"not within {LIVENESS_S} s: {what}")
        time.sleep(0.01)


def read_all(paths: list[Path]) -> list[can.Message]:
    out: list[can.Message] = []
    for p in paths:
        with can.LogReader(p) as reader:
            out.extend(reader)
    return out


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv"])
def test_the_recorder_rotates_and_keeps_only_the_newest_files(tmp_path: Path,
                                                              suffix: str) -> None:
    base = tmp_path / f"car{suffix}"
    old = tmp_path / f"car_2000-01-01T000000_#000{suffix}"  # from an earlier run
    old.write_text("")
    other = tmp_path / f"truck_2000-01-01T000000_#000{suffix}"  # another recording's
    other.write_text("")
    errors: list[str] = []
    recorder = Recorder(RecordingOptions(base, max_bytes=SMALL_FILE_BYTES, keep=2),
                        channel="can0", on_error=errors.append, wall_clock=lambda: 1.8e9)
    recorder.start()
    for i, msg in enumerate(frames(3000)):
        if i % 2:
            recorder.received(msg)
        else:
            recorder.sent(msg)
    stats = recorder.close(LIVENESS_S)
    assert stats.finished
    assert errors == []
    assert stats.error is None
    assert stats.frames_written == 3000
    assert stats.frames_dropped == 0
    assert stats.rotations >= 3
    rotated = [p for p in tmp_path.iterdir() if rec.rotated_pattern(base).fullmatch(p.name)]
    assert len(rotated) == 2, sorted(tmp_path.iterdir())
    assert not old.exists(), "the earlier run's files count against the bound"
    assert other.exists(), "another recording's files are not touched"
    assert stats.files_deleted == stats.rotations + 1 - 2
    assert base.stat().st_size < 2 * SMALL_FILE_BYTES
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("car")]
    messages = read_all(kept)
    assert messages
    if suffix != ".csv":  # CSV records no direction
        assert {m.is_rx for m in messages} == {True, False}
    if suffix == ".log":  # ASC and BLF read back relative to the file's start
        assert {round(m.timestamp, 3) for m in messages if not m.is_rx} == {1.8e9}


def test_received_frames_keep_their_stamp_and_sent_ones_get_the_wall_clock(
        tmp_path: Path) -> None:
    base = tmp_path / "car.log"
    recorder = Recorder(RecordingOptions(base), channel="vcan0", on_error=pytest.fail,
                        wall_clock=lambda: 1.8e9)
    recorder.start()
    rx = next(frames(1, start_s=1.75e9))
    recorder.received(rx)
    recorder.sent(can.Message(arbitration_id=CODEC.frame_id(InverterCommand),
                              is_extended_id=False, data=bytes(8), timestamp=0.0))
    recorder.close(LIVENESS_S)
    got = read_all([base])
    assert [(m.is_rx, m.channel) for m in got] == [(True, "vcan0"), (False, "vcan0")]
    assert [m.timestamp for m in got] == pytest.approx([1.75e9, 1.8e9])
    assert rx.channel is None, "the recorder copies, never changes, the bus's message"


def test_a_full_disk_is_reported_once_and_ends_only_the_recording(tmp_path: Path) -> None:
    if not FULL_DEVICE.exists():
        pytest.skip("no /dev/full")
    base = tmp_path / "full.log"
    base.symlink_to(FULL_DEVICE)
    errors: list[str] = []
    recorder = Recorder(RecordingOptions(base), channel="can0", on_error=errors.append)
    recorder.start()
    batch = list(frames(1000))
    deadline = time.monotonic() + LIVENESS_S
    while not recorder.failed:  # a buffer's worth of frames reaches the device
        assert time.monotonic() < deadline, "the write error did not end the recording"
        for msg in batch:
            recorder.received(msg)
        time.sleep(0.01)
    for msg in batch:  # after the failure: returns at once, never raises
        recorder.received(msg)
        recorder.sent(msg)
    stats = recorder.close(LIVENESS_S)
    assert len(errors) == 1, errors
    assert "No space left" in errors[0]
    assert stats.error == errors[0]
    assert stats.frames_dropped >= 2 * len(batch)
    assert stats.frames_written < stats.frames_dropped


def test_a_file_that_cannot_be_created_is_reported_once(tmp_path: Path) -> None:
    errors: list[str] = []
    recorder = Recorder(RecordingOptions(tmp_path / "missing" / "car.log"), channel="can0",
                        on_error=errors.append)
    recorder.start()
    wait_until(lambda: recorder.failed, "the recorder gave up")
    recorder.received(next(frames(1)))
    assert recorder.close().error == errors[0]
    assert len(errors) == 1
    assert "cannot create" in errors[0]


def test_a_writer_that_falls_behind_drops_frames_and_never_blocks(tmp_path: Path) -> None:
    gate = threading.Event()

    def stalled(_path: Path) -> None:
        gate.wait(LIVENESS_S)

    recorder = Recorder(RecordingOptions(tmp_path / "car.log"), channel="can0",
                        on_error=pytest.fail, on_start=stalled,
                        queue_max_frames=16)
    recorder.start()  # its writer is held in on_start: a stalled disk
    for msg in frames(100):
        recorder.received(msg)
    gate.set()
    stats = recorder.close(LIVENESS_S)
    assert stats.finished
    assert stats.frames_written + stats.frames_dropped == 100
    assert stats.frames_dropped >= 100 - 16 - 1


@pytest.mark.parametrize(("name", "max_bytes", "keep", "match"), [
    ("car.mf4", rec.DEFAULT_MAX_BYTES, 1, "writes .log, .asc, .blf, .csv only"),
    ("car.log.gz", rec.DEFAULT_MAX_BYTES, 1, "writes .log, .asc, .blf, .csv only"),
    ("car.pcap", rec.DEFAULT_MAX_BYTES, 1, "cannot write a CAN log"),
    ("car.log", 100, 1, "--record-max-bytes: 100 is below"),
    ("car.log", rec.DEFAULT_MAX_BYTES, -1, "--record-keep"),
])
def test_bad_recording_options_are_named(name: str, max_bytes: int, keep: int,
                                         match: str) -> None:
    with pytest.raises(RecordingError, match=match):
        RecordingOptions(Path(name), max_bytes=max_bytes, keep=keep)


def test_run_refuses_a_recording_it_cannot_rotate(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    config = write_gateway_config(tmp_path / "gateway.toml", loopback_bus())
    assert main(["run", "--config", str(config), "--record", str(tmp_path / "x.mf4")]) == 2
    assert "x.mf4" in capsys.readouterr().err


def test_run_help_defaults_are_the_recorders() -> None:
    assert run_cmd.DEFAULT_RECORD_MAX_BYTES == rec.DEFAULT_MAX_BYTES
    assert run_cmd.DEFAULT_RECORD_KEEP == rec.DEFAULT_KEEP
    assert [run_cmd.size_arg(t) for t in ("4096", "512k", "16M", "1G", "2MiB")] == [
        4096, 512 * 1024, 16 * 1024**2, 1024**3, 2 * 1024**2]


def test_the_recording_channel_is_the_interface_or_can0() -> None:
    assert rec.recording_channel(CanConfig(interface="socketcan", channel="can1")) == "can1"
    assert rec.recording_channel(CanConfig()) == "can0"


# --- the service as a process -----------------------------------------------------------


def start_recording_gateway(tmp_path: Path, *args: str) -> tuple[ServiceProcess,
                                                                 VehiclePeer]:
    """The service on a fresh loopback bus with ``args`` after ``run --config FILE``."""
    bus = loopback_bus()
    config = write_gateway_config(tmp_path / "gateway.toml", bus)
    service = start_gateway(config, args=args)
    peer = VehiclePeer(UdpLoopbackBus(channel=bus.channel, port=bus.port)).start()
    return service, peer


def stop(service: ServiceProcess, peer: VehiclePeer) -> None:
    peer.stop()
    peer.bus.shutdown()
    assert service.stop(signal.SIGTERM) == 0, service.log_text()


@pytest.mark.slow
def test_the_service_records_both_directions_in_rotating_files(tmp_path: Path) -> None:
    out = tmp_path / "rec"
    out.mkdir()
    base = out / "drive.log"
    service, peer = start_recording_gateway(tmp_path, "--record", str(base),
                                            "--record-max-bytes", "8k", "--record-keep", "3")
    try:
        started = service.wait_event(ev.RECORDING_STARTED, LIVENESS_S)
        assert started["file"] == str(base)
        # Enough traffic for a few rotations: about 28 kB/s of candump.
        wait_until(lambda: len([p for p in out.iterdir()
                                if rec.rotated_pattern(base).fullmatch(p.name)]) >= 3,
                   "three rotated files")
    finally:
        stop(service, peer)
    stopped = service.events(ev.RECORDING_STOPPED)
    assert len(stopped) == 1, service.log_text()
    assert stopped[0]["rotations"] >= 3
    assert stopped[0]["failed"] is False
    files = sorted(out.iterdir())
    assert len(files) == 4, files  # the open one and the three newest closed ones
    messages = read_all(files)
    received = {m.arbitration_id for m in messages if m.is_rx}
    sent = {m.arbitration_id for m in messages if not m.is_rx}
    assert {CODEC.frame_id(t) for t in (AsrRequest, VcuDemand, InverterStatus)} <= received
    assert CODEC.frame_id(InverterCommand) in sent
    assert all(m.channel == "can0" for m in messages)


@pytest.mark.slow
def test_a_full_disk_leaves_the_service_in_control(tmp_path: Path) -> None:
    if not FULL_DEVICE.exists():
        pytest.skip("no /dev/full")
    base = tmp_path / "full.log"
    base.symlink_to(FULL_DEVICE)
    service, peer = start_recording_gateway(tmp_path, "--record", str(base))
    try:
        failed = service.wait_event(ev.RECORDING_FAILED, LIVENESS_S)
        assert "No space left" in failed["detail"]
        after = time.monotonic()
        # Control goes on: commands keep coming after the recording ended.
        wait_until(lambda: len(peer.decoded(InverterCommand, after)) >= 50,
                   "50 commands after the failure")
    finally:
        stop(service, peer)
    assert len(service.events(ev.RECORDING_FAILED)) == 1
    assert service.events(ev.RECORDING_STOPPED)[0]["failed"] is True
