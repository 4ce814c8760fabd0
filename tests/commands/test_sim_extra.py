"""The service path needs no ``sim`` extra; the commands that do say so in one line.

Each check runs in a fresh interpreter: this test process has long imported numpy
through other tests, so its own ``sys.modules`` proves nothing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from gateway.commands.sim_cmd import SCENARIO_NAMES
from gateway.sim.scenarios import SCENARIOS

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "deploy" / "gateway.toml"
SIM_EXTRA = ("numpy", "scipy", "matplotlib")
SUBCOMMANDS = ("check-config", "demo", "map", "monitor", "replay", "run", "sim", "validate",
               "vehicle", "ysc-gains")
# A fresh interpreter importing the CLI and the service takes about 1 s on this machine.
SUBPROCESS_TIMEOUT_S = 60.0

# Imports the service's modules, builds every parser and renders every help text (what
# `asr-gateway [COMMAND] --help` does), then names the modules of the extra it loaded.
# asammdf (the `logs` extra) is blocked first: python-can imports its MF4 backend, and with
# it numpy, at `import can` whenever asammdf is installed, as it is in the dev venv; the
# base install that the service runs on has no asammdf (tests/commands/test_base_install.py).
_IMPORT_PROBE = """
import argparse, importlib, importlib.util, json, sys
sys.modules["asammdf"] = None
for name in ("gateway.cli", "gateway.commands.run_cmd", "gateway.service.runner",
             "gateway.node"):
    if name != "gateway.node" or importlib.util.find_spec(name) is not None:
        importlib.import_module(name)
from gateway.cli import build_parser
parser = build_parser()
parser.format_help()
sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
for p in sub.choices.values():
    p.format_help()
print(json.dumps({
    "extra": sorted(m for m in sys.modules if m.split(".")[0] in %r),
    "commands": sorted(sub.choices),
}))
"""

# Runs CLI commands with the extra's packages made unimportable (a None entry in
# sys.modules is what the import system and find_spec treat as absent), and reports
# each command's exit code and output.
_BLOCKED_PROBE = """
import contextlib, io, json, sys
for name in %r:
    sys.modules[name] = None
from gateway.cli import main
results = []
for argv in json.loads(sys.argv[1]):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    results.append({"code": code, "out": out.getvalue(), "err": err.getvalue()})
print(json.dumps(results))
"""


def _python(code: str, *args: str) -> str:
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          check=False, cwd=REPO, timeout=SUBPROCESS_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_service_path_and_help_load_no_sim_extra() -> None:
    """The CLI, run_cmd, the service runner (and the node) and every help load no numpy."""
    report = json.loads(_python(_IMPORT_PROBE % (SIM_EXTRA,)))
    assert report["extra"] == []
    assert report["commands"] == sorted(SUBCOMMANDS)


def test_without_the_extra_each_command_that_needs_it_says_so(tmp_path: Path) -> None:
    """sim, vehicle, demo and map --out: one line naming the extra, exit 2, nothing run."""
    png = tmp_path / "map.png"
    demo_out = tmp_path / "demo"
    argvs = [
        ["sim", "sis", "--out", str(tmp_path / "sim")],
        ["vehicle", "--config", str(EXAMPLE)],
        ["demo", "--out", str(demo_out)],
        ["map", "--config", str(EXAMPLE), "--out", str(png)],
    ]
    results = json.loads(_python(_BLOCKED_PROBE % (SIM_EXTRA,), json.dumps(argvs)))
    for argv, result in zip(argvs, results, strict=True):
        command = "map --out" if argv[0] == "map" else argv[0]
        assert result["code"] == 2, (argv, result)
        assert result["out"] == ""
        assert result["err"] == (
            f"asr-gateway {command}: needs the simulation extra: "
            "pip install 'asr-gateway[sim]' (missing: numpy, matplotlib)\n")
    assert not png.exists()
    assert not demo_out.exists()
    assert not (tmp_path / "sim").exists()


def test_without_the_extra_the_service_commands_work() -> None:
    """check-config, the map table, and every --help run without numpy and matplotlib."""
    argvs = [["check-config", str(EXAMPLE)], ["map", "--config", str(EXAMPLE)],
             ["--help"], *([c, "--help"] for c in SUBCOMMANDS)]
    results = json.loads(_python(_BLOCKED_PROBE % (SIM_EXTRA,), json.dumps(argvs)))
    for argv, result in zip(argvs, results, strict=True):
        assert result["code"] == 0, (argv, result)
    check, table, top_help, *_ = results
    assert check["out"].startswith(f"{EXAMPLE}: OK"), check
    assert "regen limited by" in table["out"]
    assert "battery" in table["out"]
    for command in SUBCOMMANDS:
        assert command in top_help["out"]


def test_scenario_names_of_the_parsers_are_the_scenarios() -> None:
    """The names ``sim`` and ``vehicle`` offer without importing the simulation are its own."""
    assert sorted(SCENARIO_NAMES) == sorted(SCENARIOS)
    assert len(set(SCENARIO_NAMES)) == len(SCENARIO_NAMES)
