"""The CAN database: loads with cantools and canmatrix and follows the project's rules."""

from __future__ import annotations

import re
import subprocess
import sys
from typing import Any

import canmatrix.formats
import cantools
import pytest

from gateway.wire.dbc import dbc_path, load_database

NODES = {"ESP", "VCU", "GW", "INV"}
PERCENT_SCALE = 0.390625  # 100 % / 256: the production layout's percent resolution
DB = load_database()
MESSAGES = list(DB.messages)
SIGNALS = [(m, s) for m in MESSAGES for s in m.signals]
PROTECTED = [m for m in MESSAGES if m.dbc.attributes.get("E2EProfile") is not None
             and m.dbc.attributes["E2EProfile"].value == "P02"]


def _sna_raw(signal: Any) -> int | None:
    for raw, name in (signal.choices or {}).items():
        if str(name) == "SNA":
            return int(raw)
    return None


def test_loads_with_cantools_strict_mode() -> None:
    """cantools in strict mode (overlaps and overflows are errors) accepts the DBC."""
    db = cantools.database.load_file(str(dbc_path()), strict=True)
    assert isinstance(db, cantools.database.can.Database)
    assert len(db.messages) == 12


def test_cantools_strict_mode_would_catch_an_overlap() -> None:
    """The strict load is a real check: an overlapping signal in a copy is rejected."""
    text = dbc_path().read_text().replace(" SG_ TorqueReductSlow : 25|9@1+",
                                          " SG_ TorqueReductSlow : 24|9@1+")
    with pytest.raises(cantools.database.errors.Error, match="overlap"):
        cantools.database.load_string(text, database_format="dbc", strict=True)


def test_canmatrix_loads_and_agrees_with_cantools() -> None:
    """canmatrix reads the same frame ids, names, DLCs, senders and signal counts."""
    matrix = canmatrix.formats.loadp_flat(str(dbc_path()))
    assert matrix is not None
    theirs = {(f.arbitration_id.id, f.name, f.size, len(f.signals), tuple(f.transmitters),
               f.arbitration_id.extended) for f in matrix.frames}
    ours = {(m.frame_id, m.name, m.length, len(m.signals), tuple(m.senders), False)
            for m in MESSAGES}
    assert theirs == ours


def test_cantools_dump_lists_every_frame() -> None:
    """The real ``cantools dump`` command prints every message with its id."""
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "dump", str(dbc_path())],
        capture_output=True, text=True, check=True, timeout=60,
    ).stdout
    for message in MESSAGES:
        assert re.search(rf"Name:\s+{message.name}\n\s+Id:\s+0x{message.frame_id:x}\n", out), (
            message.name)


def test_nodes_are_the_four_ecus() -> None:
    """The bus has exactly the nodes ESP, VCU, GW and INV."""
    assert {node.name for node in DB.nodes} == NODES


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: m.name)
def test_message_has_comment_cycle_time_and_known_nodes(message: Any) -> None:
    """Every message is commented, cyclic, and sent and received only by known nodes."""
    assert message.comment
    assert message.cycle_time is not None
    assert message.cycle_time > 0
    assert message.senders
    assert set(message.senders) <= NODES
    assert message.receivers
    assert message.receivers <= NODES
    assert not set(message.senders) & message.receivers
    assert not message.is_extended_frame
    assert message.length == 8


@pytest.mark.parametrize(("message", "signal"), SIGNALS,
                         ids=[f"{m.name}.{s.name}" for m, s in SIGNALS])
def test_signal_comment_names_its_sna(message: Any, signal: Any) -> None:
    """Every signal is commented and its comment states the SNA raw value the VAL_ table has."""
    comment = signal.comment
    assert comment, f"{message.name}.{signal.name} has no comment"
    sna = _sna_raw(signal)
    if "No SNA" in comment:
        assert sna is None
        return
    match = re.search(r"SNA (0x[0-9A-Fa-f]+|\d+)", comment)
    assert match, f"comment of {signal.name} names neither the SNA value nor 'No SNA'"
    assert int(match.group(1), 0) == sna


@pytest.mark.parametrize(("message", "signal"),
                         [(m, s) for m, s in SIGNALS if _sna_raw(s) is not None],
                         ids=lambda x: getattr(x, "name", ""))
def test_sna_is_all_ones_and_outside_the_valid_range(message: Any, signal: Any) -> None:
    """SNA is the all-ones raw value and no valid physical value maps onto it."""
    sna = _sna_raw(signal)
    assert sna == (1 << signal.length) - 1
    assert not signal.minimum <= sna * signal.scale + signal.offset <= signal.maximum


@pytest.mark.parametrize(("message", "signal"),
                         [(m, s) for m, s in SIGNALS if s.unit == "%"],
                         ids=lambda x: getattr(x, "name", ""))
def test_percent_signals_use_production_resolution(message: Any, signal: Any) -> None:
    """Percent signals have 0.390625 %/bit."""
    assert signal.scale == PERCENT_SCALE


@pytest.mark.parametrize("message", PROTECTED, ids=lambda m: m.name)
def test_protected_message_has_16_distinct_data_ids(message: Any) -> None:
    """Every profile 2 message lists 16 distinct one-byte data IDs and a CRC and counter."""
    ids = [int(token, 16) for token in message.dbc.attributes["E2EDataIDs"].value.split()]
    assert len(ids) == 16
    assert len(set(ids)) == 16
    assert all(0 <= i <= 0xFF for i in ids)
    crc = message.get_signal_by_name(f"{message.name}_CRC")
    counter = message.get_signal_by_name(f"{message.name}_Counter")
    assert (crc.start, crc.length, counter.start, counter.length) == (0, 8, 8, 4)


def test_data_ids_differ_between_messages_at_each_counter() -> None:
    """No two messages share a data ID at the same counter, so a mis-routed frame fails its CRC."""
    tables = [[int(t, 16) for t in m.dbc.attributes["E2EDataIDs"].value.split()]
              for m in PROTECTED]
    for counter in range(16):
        at_counter = [table[counter] for table in tables]
        assert len(set(at_counter)) == len(at_counter), counter


def test_every_frame_of_the_issue_is_present() -> None:
    """The frames the gateway needs exist with their senders and cycle times."""
    expected = {
        "ASR": ("ESP", 10), "ESP_WheelSpeeds": ("ESP", 10), "ESP_Dynamics": ("ESP", 10),
        "ESP_Steering": ("ESP", 10), "VCU_Demand": ("VCU", 10),
        "GW_InverterCommand": ("GW", 10), "INV_Status": ("INV", 10),
        "INV_Electrical": ("INV", 10), "GW_TorqueFeedback": ("GW", 10),
        "GW_TorqueLimits": ("GW", 10), "GW_BrakeRequest": ("GW", 10),
        "GW_Diagnostics": ("GW", 100),
    }
    assert {m.name: (m.senders[0], m.cycle_time) for m in MESSAGES} == expected
    asr = DB.get_message_by_name("ASR")
    assert {"TorqueReductionFast", "TorqueReductSlow"} <= {s.name for s in asr.signals}
    assert asr.receivers == {"GW"}
