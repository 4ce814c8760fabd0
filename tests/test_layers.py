"""The layers of the tree: every import points down, and nothing imports ``tests``.

Each folder is one layer. A module may import its own layer and the layers below it,
never one beside it or above it. Every import counts, also those inside functions
(the lazy ones that keep start-up fast): a layer rule that holds only at module level
is not a rule.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Layer of each top-level package or gateway sub-package, low to high. Two layers with the
# same rank sit side by side and may not import each other (service and sim are two
# shells around the same node; transport is not the node's business).
LAYERS: dict[str, int] = {
    "gateway.physics": 0,
    "gateway.wire": 0,
    "gateway.config": 1,
    "gateway.core": 2,
    "gateway.node": 3,
    "gateway.transport": 3,
    "gateway.service": 4,
    "gateway.sim": 4,
    "gateway.replay": 4,
    "gateway.commands": 5,
    "gateway.cli": 6,
    "lab": 7,
    "benchmarks": 8,
    "tests": 9,
}
# ``gateway`` itself holds only the version, which every layer may read.
ROOT_PACKAGE = "gateway"
SCANNED = ("gateway", "lab", "benchmarks", "tests")


def layer_of(module: str) -> str | None:
    """The layer (a key of LAYERS) that ``module`` belongs to; None for other packages."""
    parts = module.split(".")
    for n in (2, 1):
        name = ".".join(parts[:n])
        if name in LAYERS:
            return name
    return None


def module_name(path: Path, root: Path) -> str:
    """Dotted module name of a file under ``root``."""
    rel = path.relative_to(root).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, module) for every import in the file, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    me = module_name(path, root)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            if base == ROOT_PACKAGE:  # ``from gateway import wire``: the sub-package
                found.extend((node.lineno, f"{base}.{a.name}") for a in node.names)
            else:
                found.append((node.lineno, base))
    return found


def violations(root: Path = REPO) -> list[str]:
    """Every import in the scanned packages that breaks the layer rule, as a readable line."""
    problems: list[str] = []
    for top in SCANNED:
        for path in sorted((root / top).rglob("*.py")):
            me = module_name(path, root)
            mine = layer_of(me)
            if mine is None:
                continue
            for line, target in imported_modules(path, root):
                theirs = layer_of(target)
                if target == ROOT_PACKAGE or theirs is None or theirs == mine:
                    continue
                where = f"{path.relative_to(root)}:{line}"
                if theirs == "tests":
                    problems.append(f"{where}: {me} imports {target} (nothing imports tests)")
                elif LAYERS[theirs] >= LAYERS[mine]:
                    side = "beside" if LAYERS[theirs] == LAYERS[mine] else "above"
                    problems.append(f"{where}: {me} ({mine}) imports {target}, a layer {side} it")
    return problems


def test_every_import_points_down() -> None:
    assert violations() == []


def test_every_package_has_a_layer() -> None:
    """A new folder under gateway/ gets a place in LAYERS before it gets code."""
    packages = {f"gateway.{p.name}" for p in (REPO / "gateway").iterdir()
                if p.is_dir() and (p / "__init__.py").is_file()}
    modules = {f"gateway.{p.stem}" for p in (REPO / "gateway").glob("*.py")
               if p.name != "__init__.py"}
    assert packages | modules <= set(LAYERS)


@pytest.mark.parametrize(("source", "expected"), [
    ("from gateway.sim.run.offline import run_offline\n", "gateway.sim"),
    ("def f():\n    from gateway.service import bridge\n", "gateway.service"),
    ("import tests.core.rig\n", "tests"),
])
def test_the_checker_sees_imports_at_every_depth(tmp_path: Path, source: str,
                                                 expected: str) -> None:
    """An upward import inside a function is found as one at module level is."""
    (tmp_path / "gateway" / "core").mkdir(parents=True)
    (tmp_path / "gateway" / "core" / "probe.py").write_text(source, encoding="utf-8")
    (tmp_path / "gateway" / "core" / "fine.py").write_text(
        "from gateway.config import GatewayConfig\nfrom gateway.core import monitor\n"
        "from gateway import __version__\nimport math\n", encoding="utf-8")
    found = violations(tmp_path)
    assert len(found) == 1, found
    assert found[0].startswith("gateway/core/probe.py:")
    assert expected in found[0]
