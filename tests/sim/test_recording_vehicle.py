"""``asr-gateway vehicle --bus-log``: the real-time vehicle's view of the bus, as a log file."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from gateway.cli import main
from gateway.wire.codec import Codec
from lab.service_procs import loopback_bus, start_gateway, write_gateway_config


@pytest.mark.slow
def test_the_vehicle_records_both_directions_to_a_candump_log(tmp_path: Path) -> None:
    """The log holds the partners' frames as Rx and the gateway's as Tx, in time order.

    Functional, not timed: the test asks only that frames of both sides are there and that
    each frame decodes by its DBC message, not how many arrive per second.
    """
    config = write_gateway_config(tmp_path / "gateway.toml", loopback_bus())
    service = start_gateway(config)
    log = tmp_path / "vehicle.log"
    try:
        code = main(["vehicle", "--config", str(config), "--scenario", "launch-low-mu",
                     "--duration-s", "1.0", "--no-plots", "--bus-log", str(log)])
    finally:
        assert service.stop() == 0, service.log_text()
    assert code in (0, 1)  # a 1 s cut of the scenario may miss its criteria; not judged here
    codec = Codec()
    frames = list(can.LogReader(log))
    sent_by = {m.frame_id: m.senders for m in codec.database.messages}
    tx = [f for f in frames if not f.is_rx]
    rx = [f for f in frames if f.is_rx]
    assert tx, "no gateway frames in the log"
    assert rx, "no partner frames in the log"
    assert all("GW" in sent_by[f.arbitration_id] for f in tx)
    assert all("GW" not in sent_by[f.arbitration_id] for f in rx)
    times = [f.timestamp for f in frames]
    assert times == sorted(times)


def test_a_bus_log_with_an_unknown_suffix_is_refused(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    config = write_gateway_config(tmp_path / "gateway.toml", loopback_bus())
    assert main(["vehicle", "--config", str(config), "--bus-log",
                 str(tmp_path / "x.pcap")]) == 2
    err = capsys.readouterr().err
    assert "--bus-log" in err
    assert "x.pcap" in err
