"""A vehicle's install: the package without extras, in a fresh venv, runs the service.

The venv is built from a copy of the build inputs with pip from the package registry
(pip's download cache makes a rerun fast), without system site packages: only what the
base install pulls in is there. The service then runs from that venv on the loopback bus.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from gateway.config import load_config
from gateway.transport.bus import open_bus
from gateway.wire.dbc import load_database
from lab.service_procs import loopback_bus, write_gateway_config

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "deploy" / "gateway.toml"
# What the wheel is built from (pyproject.toml's [tool.hatch.build] and its readme).
BUILD_INPUTS = ("pyproject.toml", "README.md", "gateway", "dbc")
SIM_EXTRA = ("numpy", "scipy", "matplotlib")
SUBCOMMANDS = ("check-config", "demo", "map", "monitor", "replay", "run", "sim", "validate",
               "vehicle", "ysc-gains")
# A warm pip cache installs in about 35 s on this 2-core machine, a cold one needs the
# downloads (about 15 MB) on top.
PIP_TIMEOUT_S = 300.0
COMMAND_TIMEOUT_S = 30.0
# The first cycle goes out 10 ms after the bus opens; the start takes about 1 s.
FIRST_FRAME_TIMEOUT_S = 15.0
# The graceful stop ramps the torque down in at most 2 s (the unit allows 5 s).
STOP_TIMEOUT_S = 10.0


def _env() -> dict[str, str]:
    env = dict(os.environ)
    # Nothing may point the venv's interpreter back at the repository or a service manager.
    for name in ("PYTHONPATH", "PYTHONHOME", "NOTIFY_SOCKET", "WATCHDOG_USEC"):
        env.pop(name, None)
    return env


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A venv holding ``pip install <repo>`` (no extras) and nothing else."""
    root = tmp_path_factory.mktemp("base-install")
    src = root / "src"
    src.mkdir()
    for name in BUILD_INPUTS:
        path = REPO / name
        if path.is_dir():
            shutil.copytree(path, src / name,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(path, src / name)
    env = root / "venv"
    # Without pip of its own: this test's pip installs into it (--python), which saves
    # the ~20 s of ensurepip and leaves only the package and its dependencies inside.
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True,
                   timeout=COMMAND_TIMEOUT_S)
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(env / "bin" / "python"), "install",
         "--disable-pip-version-check", "--quiet", "-c", str(REPO / "constraints.txt"),
         str(src)],
        capture_output=True, text=True, check=False, timeout=PIP_TIMEOUT_S, cwd=root,
        env=_env())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return env


def _cli(venv: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(venv / "bin" / "asr-gateway"), *args], capture_output=True,
                          text=True, check=False, timeout=COMMAND_TIMEOUT_S, cwd=venv,
                          env=_env())


def test_base_install_has_the_package_and_no_sim_extra(venv: Path) -> None:
    """The venv's gateway is the installed one, and numpy/scipy/matplotlib are absent."""
    probe = ("import gateway, importlib.util, json; print(json.dumps({'file': gateway.__file__, "
             f"'present': [m for m in {SIM_EXTRA!r} if importlib.util.find_spec(m)]}}))")
    proc = subprocess.run([str(venv / "bin" / "python"), "-c", probe], capture_output=True,
                          text=True, check=False, timeout=COMMAND_TIMEOUT_S, cwd=venv,
                          env=_env())
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    assert Path(report["file"]).is_relative_to(venv)
    assert report["present"] == []


def test_help_lists_every_command(venv: Path) -> None:
    """``asr-gateway --help`` works and names every subcommand."""
    proc = _cli(venv, "--help")
    assert proc.returncode == 0, proc.stderr
    for command in SUBCOMMANDS:
        assert command in proc.stdout


def test_check_config_of_the_example(venv: Path) -> None:
    """``asr-gateway check-config deploy/gateway.toml`` exits 0."""
    proc = _cli(venv, "check-config", str(EXAMPLE))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout.startswith(f"{EXAMPLE}: OK")


def test_map_table_without_the_extra(venv: Path) -> None:
    """``map`` without ``--out`` prints the envelope table on the base install."""
    proc = _cli(venv, "map", "--config", str(EXAMPLE))
    assert proc.returncode == 0, proc.stderr
    assert "regen limited by" in proc.stdout
    assert "base speed 3670 rpm" in proc.stdout


@pytest.mark.parametrize(("args", "command"), [
    (("sim", "sis"), "sim"),
    (("vehicle", "--config", str(EXAMPLE)), "vehicle"),
    (("demo",), "demo"),
    (("map", "--config", str(EXAMPLE), "--out", "map.png"), "map --out"),
])
def test_commands_of_the_extra_say_so(venv: Path, args: tuple[str, ...], command: str) -> None:
    """Each command that needs the ``sim`` extra prints one line naming it and exits 2."""
    proc = _cli(venv, *args)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert proc.stderr == (f"asr-gateway {command}: needs the simulation extra: "
                           "pip install 'asr-gateway[sim]' (missing: numpy, matplotlib)\n")


def test_service_runs_and_stops_on_sigterm(venv: Path, tmp_path: Path) -> None:
    """``asr-gateway run`` from the venv sends its cycle on the bus and exits 0 on SIGTERM."""
    config = write_gateway_config(tmp_path / "gateway.toml", loopback_bus())
    db = load_database()
    sent_by_gateway = {m.frame_id for m in db.messages if m.senders == ["GW"]}
    # The peer's side of the same loopback bus, opened as the service opens its own.
    peer = open_bus(load_config(config).can)
    log_path = tmp_path / "service.log"
    try:
        with log_path.open("w", encoding="utf-8") as log:
            service = subprocess.Popen(
                [str(venv / "bin" / "asr-gateway"), "run", "--config", str(config)],
                stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path, env=_env())
            try:
                first = None
                deadline = time.monotonic() + FIRST_FRAME_TIMEOUT_S
                while first is None and time.monotonic() < deadline:
                    msg = peer.recv(timeout=0.5)
                    if msg is not None and msg.arbitration_id in sent_by_gateway:
                        first = msg
                    assert service.poll() is None, log_path.read_text(encoding="utf-8")
                assert first is not None, log_path.read_text(encoding="utf-8")
                # A real frame of the database, not just any datagram on the group.
                db.decode_message(first.arbitration_id, first.data)
                service.send_signal(signal.SIGTERM)
                rc = service.wait(timeout=STOP_TIMEOUT_S)
            finally:
                if service.poll() is None:
                    service.kill()
                    service.wait()
    finally:
        peer.shutdown()
    text = log_path.read_text(encoding="utf-8")
    assert rc == 0, text
    events = [json.loads(line).get("event") for line in text.splitlines()
              if line.startswith("{")]
    assert "gateway.started" in events, text
    assert events[-1] == "gateway.stopped", text
