"""The docs show the tables the code holds, the README stays short, and every link resolves.

The pages in ``docs/`` hold tables that the code renders (configuration reference, fault
table, intervention table, trace columns) or that mirror data files (the DBC's frames, the
vehicle parameter file, the service's event names). Each test here fails when the page and
the code drift apart. ``mkdocs build --strict`` (``make docs``) checks the pages' links too;
the link test below also covers the README and the changelog, which MkDocs does not build.
"""

from __future__ import annotations

import re
import tomllib
import unicodedata
from pathlib import Path
from typing import Any

import pytest

from gateway.config.reference import reference_markdown
from gateway.core import fault_table, intervention
from gateway.replay.fleet import fleet_reference_markdown
from gateway.replay.outputs import column_reference_markdown as replay_columns
from gateway.service import events
from gateway.sim.trace import column_reference_markdown
from gateway.wire.dbc import load_database

REPO = Path(__file__).resolve().parents[2]
DOCS = REPO / "docs"
README = REPO / "README.md"
CHANGELOG = REPO / "CHANGELOG.md"
PARAMS = REPO / "gateway" / "sim" / "params" / "doblo_fev.toml"
# A newcomer reads the README in five minutes; everything else belongs in docs/.
README_MAX_BYTES = 10 * 1024

_FENCE = re.compile(r"^\s*(```|~~~)")
_LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
_CODE_SPAN = re.compile(r"(`+)(?:(?!\1).)+?\1")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_SCHEME = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*:")


def page(name: str) -> str:
    """Text of one docs page."""
    return (DOCS / name).read_text(encoding="utf-8")


def _assert_block_in(block: str, text: str, where: str) -> None:
    missing = [line for line in block.strip().splitlines() if line.strip() and line not in text]
    assert not missing, f"{where} lacks {len(missing)} rendered line(s), first: {missing[0]!r}"


def test_fault_table_is_rendered_in_the_core_page() -> None:
    """Every line of the core's fault table rendering appears on the core page."""
    _assert_block_in(fault_table.render_markdown(), page("core.md"), "docs/core.md")


def test_intervention_table_is_rendered_in_the_core_page() -> None:
    """Every line of the intervention state machine rendering appears on the core page."""
    _assert_block_in(intervention.render_markdown(), page("core.md"), "docs/core.md")


def test_config_reference_is_rendered_in_the_configuration_page() -> None:
    """The reference generated from the pydantic models is on the configuration page."""
    _assert_block_in(reference_markdown(), page("configuration.md"), "docs/configuration.md")


def test_trace_columns_are_documented_in_the_simulation_page() -> None:
    """The trace.csv column reference generated from the trace writer is on the simulation page."""
    _assert_block_in(column_reference_markdown(), page("simulation.md"), "docs/simulation.md")


def test_replay_columns_are_documented() -> None:
    """The replay.csv column reference generated from the writer is on the replay page."""
    _assert_block_in(replay_columns(), page("replay.md"), "docs/replay.md")


def test_fleet_columns_are_documented() -> None:
    """The fleet.csv column reference generated from the fleet engine is on the replay page."""
    _assert_block_in(fleet_reference_markdown(), page("replay.md"), "docs/replay.md")


def test_every_frame_has_its_dbc_row_in_the_frames_page() -> None:
    """Each DBC message has a row with id, name, sender and receivers, cycle, DLC and E2E."""
    text = page("frames.md")
    rows = [line for line in text.splitlines() if line.startswith("| 0x")]
    db = load_database()
    assert len(rows) == len(db.messages), "the frame table has a row per DBC message, no more"
    for msg in db.messages:
        receivers = ", ".join(sorted({r for sig in msg.signals for r in sig.receivers}))
        attributes = msg.dbc.attributes if msg.dbc is not None else {}
        e2e = attributes["E2EProfile"].value if "E2EProfile" in attributes else "-"
        row = (f"| 0x{msg.frame_id:03X} | `{msg.name}` | {', '.join(msg.senders)} -> "
               f"{receivers} | {msg.cycle_time} ms | {msg.length} | {e2e} |")
        assert any(line.startswith(row) for line in rows), f"no frame-table row {row!r}"


def _parameter_rows(table: dict[str, Any], prefix: str = "") -> dict[str, dict[str, Any]]:
    """Every ``{value, source}`` entry of the parameter file by its dotted path."""
    found: dict[str, dict[str, Any]] = {}
    for key, item in table.items():
        path = f"{prefix}{key}"
        if isinstance(item, dict) and "value" in item and "source" in item:
            found[path] = item
        elif isinstance(item, dict):
            found.update(_parameter_rows(item, f"{path}."))
    return found


def test_vehicle_parameter_table_matches_the_parameter_file() -> None:
    """Each parameter of the shipped file has its row: value, marking and source."""
    text = page("vehicle-models.md")
    params = _parameter_rows(tomllib.loads(PARAMS.read_text(encoding="utf-8")))
    assert params, "the parameter file holds no marked parameters"
    for path, item in params.items():
        value = item["value"]
        shown = f"{len(value)} rows (see file)" if isinstance(value, list) else str(value)
        marking, _, source = str(item["source"]).partition(": ")
        row = f"| `{path}` | {shown} | {marking} | {source} |"
        assert row in text.splitlines(), f"docs/vehicle-models.md: no row {row!r}"


def test_every_log_event_name_is_in_the_service_page() -> None:
    """The event names are an interface: each constant has its row in the log-event table."""
    names = [v for k, v in vars(events).items()
             if k.isupper() and isinstance(v, str) and re.fullmatch(r"[a-z_]+\.[a-z_]+", v)]
    assert names, "gateway.service.events defines no event names"
    table = [line for line in page("service.md").splitlines() if line.startswith("| `")]
    for name in names:
        assert any(f"`{name}`" in line for line in table), f"no log-event row for {name}"


def test_readme_is_short() -> None:
    """The README stays an introduction: at most 10 KiB, the rest lives in docs/."""
    size = len(README.read_bytes())
    assert size <= README_MAX_BYTES, f"README.md is {size} bytes, more than {README_MAX_BYTES}"


def _prose_lines(text: str) -> list[str]:
    """The lines outside fenced code blocks."""
    lines, fenced = [], False
    for line in text.splitlines():
        if _FENCE.match(line):
            fenced = not fenced
        elif not fenced:
            lines.append(line)
    return lines


def slugify(heading: str) -> str:
    """The id Python-Markdown's toc extension (MkDocs' default) gives a heading."""
    text = _LINK.sub(lambda m: m.group(0)[1:m.group(0).index("](")], heading)
    text = text.replace("`", "").replace("\\", "")
    text = unicodedata.normalize("NFKD", text).encode("ascii", "ignore").decode("ascii")
    text = re.sub(r"[^\w\s-]", "", text).strip().lower()
    return re.sub(r"[-\s]+", "-", text)


def anchors(path: Path) -> set[str]:
    """Heading ids of a Markdown file, duplicates numbered as the toc extension does."""
    seen: set[str] = set()
    for line in _prose_lines(path.read_text(encoding="utf-8")):
        match = _HEADING.match(line)
        if match is None:
            continue
        base = slug = slugify(match.group(2))
        n = 0
        while slug in seen:
            n += 1
            slug = f"{base}_{n}"
        seen.add(slug)
    return seen


def relative_links(path: Path) -> list[str]:
    """Every link target of a Markdown file without a URL scheme, outside code."""
    targets = []
    for line in _prose_lines(path.read_text(encoding="utf-8")):
        for match in _LINK.finditer(_CODE_SPAN.sub("", line)):
            target = match.group(1)
            if not _SCHEME.match(target):
                targets.append(target)
    return targets


LINKED_FILES = [README, CHANGELOG, *sorted(DOCS.glob("*.md"))]


@pytest.mark.parametrize("source", LINKED_FILES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_resolve(source: Path) -> None:
    """Every relative link points at an existing file, and a heading anchor at a heading."""
    broken = []
    for target in relative_links(source):
        file_part, _, anchor = target.partition("#")
        if file_part.startswith("/"):
            broken.append(f"{target}: absolute path (links stay inside the repository)")
            continue
        dest = (source.parent / file_part).resolve() if file_part else source
        if not dest.exists():
            broken.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading #{anchor} in {dest.relative_to(REPO)}")
    assert not broken, f"{source.relative_to(REPO)}: broken links: {broken}"


def test_link_check_sees_links_and_anchors() -> None:
    """The link extraction and the slugs behave as the pages rely on (a broken check passes all)."""
    assert slugify("`asr-gateway map --config FILE [--out map.png]`") == (
        "asr-gateway-map-config-file-out-mappng")
    assert slugify("sd_notify without a library") == "sd_notify-without-a-library"
    assert "the-gateway-node" in anchors(DOCS / "architecture.md")
    assert "docs/architecture.md" in relative_links(README)
