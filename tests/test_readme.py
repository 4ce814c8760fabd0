"""The README shows the tables the code holds, so the two cannot drift apart."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.config.reference import reference_markdown
from gateway.core import fault_table, intervention
from gateway.sim.trace import column_reference_markdown
from gateway.wire.dbc import load_database

README = Path(__file__).resolve().parents[1] / "README.md"


@pytest.fixture(scope="module")
def readme() -> str:
    return README.read_text(encoding="utf-8")


def _assert_block_in(block: str, readme: str) -> None:
    missing = [line for line in block.strip().splitlines() if line.strip() and line not in readme]
    assert not missing, f"README lacks {len(missing)} rendered line(s), first: {missing[0]!r}"


def test_fault_table_is_rendered_in_readme(readme: str) -> None:
    """Every line of the core's fault table rendering appears in the README."""
    _assert_block_in(fault_table.render_markdown(), readme)


def test_intervention_table_is_rendered_in_readme(readme: str) -> None:
    """Every line of the intervention state machine rendering appears in the README."""
    _assert_block_in(intervention.render_markdown(), readme)


def test_config_reference_is_rendered_in_readme(readme: str) -> None:
    """The configuration reference generated from the pydantic models is in the README."""
    _assert_block_in(reference_markdown(), readme)


def test_trace_columns_are_documented_in_readme(readme: str) -> None:
    """The trace.csv column reference generated from the trace writer is in the README."""
    _assert_block_in(column_reference_markdown(), readme)


def test_every_frame_is_in_the_readme_frame_table(readme: str) -> None:
    """Each DBC message has a row with its id, name and cycle time in the README frame table."""
    for msg in load_database().messages:
        row = f"| 0x{msg.frame_id:03X} | `{msg.name}` |"
        assert row in readme, f"no frame-table row for {msg.name}"
        line = next(x for x in readme.splitlines() if x.startswith(row))
        assert f"{msg.cycle_time} ms" in line, f"{msg.name}: cycle time missing in {line!r}"
