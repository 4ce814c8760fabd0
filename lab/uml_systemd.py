"""The systemd unit under a real systemd: a User-Mode Linux guest with systemd as PID 1.

:mod:`lab.uml` boots a guest whose init is a shell script; this module boots one whose
init is ``/lib/systemd/systemd``, from the host's root mounted read-only over hostfs, and
checks ``deploy/asr-gateway.service`` there as systemd runs it: ``Type=notify``, the
watchdog, the hardening on SocketCAN, the graceful stop, a broken configuration and the
journal. One boot serves every check.

How the guest is set up (host side, :func:`run_guest_checks`):

* the kernel command line runs a script as a unit (``systemd.run=``, systemd >= 250,
  with ``systemd.run_success_action=poweroff``). systemd takes its options from
  ``/proc/cmdline``, or from PID 1's arguments when it believes it runs in a container
  (the host root holds ``/.dockerenv``): the options go where this guest's systemd reads
  them;
* the services the host's administrator enabled (links in the host's
  ``/etc/systemd/system/*.wants``) are masked: they belong to the host and fail on a
  read-only root. ``systemd-logind`` is masked for the same reason;
* the script mounts a host directory (``mount -t hostfs``) for its results, and runs
  :func:`guest_main` (``python -m lab.uml_systemd guest``) as root.

In the guest (:func:`guest_main`): the CAN modules are loaded, the networkd files of
``deploy/`` go to ``/run/systemd/network`` and bring ``vcan0`` up, the unit goes to
``/run/systemd/system`` unchanged. The program is installed where the unit expects it,
``/opt/asr-gateway/venv`` (a tmpfs over ``/opt``): a venv with what ``pip install .``
would put there (:func:`prepare_install`, bind-mounted under ``/opt/asr-gateway``), on
an interpreter outside ``/root`` and ``/home``, which ``ProtectHome=yes`` hides from the
service. tmpfs on ``/tmp`` and ``/var/tmp`` serve ``PrivateTmp=`` and ``PrivateDevices=``;
without udev, ``/sys`` is remounted read-only so that networkd configures vcan0. A drop-in
changes only the configuration path of ``ExecStart`` (the root is read-only, so
``/etc/asr-gateway`` cannot be written). Where the kernel refuses SCHED_FIFO (status
214/SETSCHEDULER; Debian's UML kernel has ``CONFIG_RT_GROUP_SCHED``), the documented
fallback drop-in (``docs/service.md``) removes the real-time policy and ``Nice=-5``
applies; the results say so.

The results: ``results.json`` (what was seen, step by step), ``candump.log`` (``candump
-L vcan0`` over the whole run), ``journal.json`` and ``journal_cat.txt`` (the unit's
journal), ``console.log`` (the guest's console); ``tests/integration/systemd`` asserts on
them.

CLI: ``python -m lab.uml_systemd [--results DIR] [--timeout-s S]`` boots the guest and
prints a summary; ``python -m lab.uml_systemd guest ...`` is the guest's side.
"""

from __future__ import annotations

import argparse
import compileall
import contextlib
import hashlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import sysconfig
import tempfile
import threading
import time
import tomllib
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any, TextIO

from lab import uml

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
UNIT_NAME = "asr-gateway.service"
UNIT_FILE = DEPLOY / UNIT_NAME
NETWORK_FILES = ("80-vcan0.netdev", "80-vcan0.network")
CHANNEL = "vcan0"
SYSTEMD = Path("/lib/systemd/systemd")
UDEVD = Path("/lib/systemd/systemd-udevd")  # Debian's udev package; often absent in containers
# systemd.run= and its success/failure actions came with systemd 250.
MIN_SYSTEMD_VERSION = 250

# --- where things live in the guest ---------------------------------------------------
GUEST_BASE = Path("/run/asr-gateway-guest")
GUEST_RESULTS = GUEST_BASE / "results"  # the host's results directory, mounted (hostfs)
GUEST_CONFIG = GUEST_BASE / "gateway.toml"
OPT_ROOT = Path("/opt/asr-gateway")  # the unit's ExecStart lives under it
GUEST_VENV = OPT_ROOT / "venv"
GUEST_SRC = OPT_ROOT / "src"  # the package as installed (prepare_install), read-only
INSTALL_DIR = "install"  # prepare_install's directory in the results
GUEST_SITE = OPT_ROOT / "site-packages"  # the runtime dependencies (prepare_install)
DROPIN_DIR = Path("/run/systemd/system") / f"{UNIT_NAME}.d"
PATHS_DROPIN = "10-paths.conf"
NO_REALTIME_DROPIN = "20-no-realtime.conf"
# ProtectHome=yes makes these inaccessible to the service: nothing it runs may live there.
PROTECTED_HOME = (Path("/root"), Path("/home"), Path("/run/user"))

# --- the guest's boot -----------------------------------------------------------------
GUEST_MEM = "1G"
# A loaded 2-core machine took 10-55 s to multi-user.target, the whole run 70-215 s.
DEFAULT_TIMEOUT_S = 420.0
# Units never masked: the checks use networkd and the journal.
KEEP_UNITS = frozenset({"systemd-networkd.service", "systemd-networkd.socket",
                        "systemd-journald.service", "systemd-journald.socket"})
# Host services the checks do not need and that fail in a loop on a read-only root.
ALWAYS_MASKED = ("systemd-logind.service", "systemd-networkd-wait-online.service")
EXIT_SETSCHEDULER = 214  # systemd's EXIT_SETSCHEDULER (systemd.exec(5), "Process exit codes")
EXIT_CONFIG = 2  # the gateway's exit status for a refused configuration (docs/service.md)

# --- bounds of the guest's waits (s); a wait that runs out is recorded, not retried ----
MULTI_USER_TIMEOUT_S = 180.0
NETWORKD_UP_TIMEOUT_S = 30.0
# Interpreter start, imports through hostfs (3-4 s), the DBC and the first bus open.
START_TIMEOUT_S = 120.0
NORMAL_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0
JOURNAL_TIMEOUT_S = 20.0
# Each poll of the unit runs systemctl, and a process start costs the guest tens of ms
# of its one CPU: polling faster would take the CPU the service needs to start in time.
POLL_S = 0.25
# Two reads of the last watchdog ping this far apart: more than the ping interval (1 s).
PING_SAMPLE_S = 1.6
# How many RestartSec to watch a failed start for a restart that must not come.
NO_RESTART_PERIODS = 4
# After the stop, candump keeps listening this long: frames after the exit would show.
AFTER_STOP_LISTEN_S = 0.5
CANDUMP_RCVBUF_BYTES = 16 * 1024 * 1024
# The guest has one CPU for the service, its partners and the checks, a 100 Hz tick and
# a loaded host: frames come in bursts. The receive supervision at its widest keeps the
# service in NORMAL (with torque to ramp down at the stop), which is not what is checked.
GUEST_SUPERVISION = ("[supervision]\nesp_timeout_cycles = 50\nvcu_timeout_cycles = 50\n"
                     "inverter_timeout_cycles = 50\nerror_bound = 100\n")
# A configuration the gateway refuses: the bitrate is below the allowed 10 kbit/s.
BAD_CONFIG = ('[can]\ninterface = "socketcan"\nchannel = "vcan0"\nbitrate_bps = 5\n\n'
              '[logging]\nformat = "json"\n')


# ======================================================================================
# host side
# ======================================================================================

def systemd_version(systemctl: str = "systemctl") -> int | None:
    """The major version of ``systemctl --version`` (None when it cannot be run)."""
    try:
        out = subprocess.run([systemctl, "--version"], capture_output=True, text=True,
                             timeout=30, check=False).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    match = re.match(r"systemd (\d+)", out)
    return int(match.group(1)) if match else None


def service_interpreter() -> Path | None:
    """The interpreter the service runs on in the guest, reachable under ``ProtectHome``.

    The venv's base interpreter where it lives outside ``/root``, ``/home`` and
    ``/run/user``; else the system's ``/usr/bin/pythonX.Y`` of the same version (the
    venv's compiled packages are built for that ABI); None when neither exists.
    """
    base = Path(getattr(sys, "_base_executable", sys.executable)).resolve()
    if not any(base.is_relative_to(p) for p in PROTECTED_HOME):
        return base
    system = Path(f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}")
    return system if system.exists() else None


def requirements() -> list[uml.Requirement]:
    """What the systemd guest needs on top of :func:`lab.uml.requirements`."""
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    reqs = list(uml.requirements())
    reqs += [uml.Requirement("systemd (PID 1 of the guest)", str(SYSTEMD), "systemd"),
             uml.Requirement("systemctl", "systemctl", "systemd"),
             uml.Requirement("journalctl", "journalctl", "systemd"),
             uml.Requirement("systemd-networkd", "/lib/systemd/systemd-networkd", "systemd")]
    if service_interpreter() is None:
        reqs.append(uml.Requirement(
            f"Python {version} outside /root and /home (ProtectHome=yes hides the venv's)",
            f"/usr/bin/python{version}", f"python{version}"))
    return reqs


def missing() -> list[uml.Requirement]:
    """The requirements not present here."""
    return [r for r in requirements() if not _present(r.path)]


def _present(path: str) -> bool:
    """An absolute path that exists, or a tool on PATH or in the sbin directories."""
    if path.startswith("/"):
        return Path(path).exists()
    return bool(shutil.which(path) or shutil.which(path, path="/usr/sbin:/sbin"))


def problems() -> list[str]:
    """Why a systemd guest cannot run here, in words (empty: it can)."""
    out: list[str] = []
    lacking = missing()
    if lacking:
        out.append(uml.install_hint(lacking))
    version = systemd_version() if shutil.which("systemctl") else None
    if version is not None and version < MIN_SYSTEMD_VERSION:
        out.append(f"systemd {version} has no systemd.run= (needs {MIN_SYSTEMD_VERSION} or "
                   "later)")
    if os.environ.get("ASR_GATEWAY_UML_GUEST") == "1":
        out.append("this runs inside a User-Mode Linux guest already (lab/uml.py); the "
                   "systemd guest boots from the host")
    return out


def host_masks(etc: Path = Path("/etc/systemd/system")) -> list[str]:
    """Units to mask in the guest: the host's enabled ones and :data:`ALWAYS_MASKED`."""
    enabled = {p.name for p in etc.glob("*.wants/*")} | {p.name for p in etc.glob("*.requires/*")}
    return sorted((enabled | set(ALWAYS_MASKED)) - KEEP_UNITS)


def systemd_reads_init_args(root: Path = Path("/")) -> bool:
    """Tell whether the guest's systemd will take PID 1's arguments as its command line.

    systemd believes it runs in a Docker container when the root holds ``.dockerenv``;
    it then reads ``/proc/1/cmdline`` instead of ``/proc/cmdline``.
    """
    return (root / ".dockerenv").exists()


def kernel_command_line(wrapper: Path, *, mem: str = GUEST_MEM) -> list[str]:
    """``linux.uml``'s arguments: hostfs root read-only, systemd as init, the run unit."""
    kernel = [f"mem={mem}", "root=/dev/root", "rootfstype=hostfs", "rootflags=/", "ro",
              f"init={SYSTEMD}", "con=null", "con0=fd:0,fd:1"]
    systemd = [f"systemd.run={wrapper}", "systemd.run_success_action=poweroff",
               "systemd.run_failure_action=poweroff",
               *(f"systemd.mask={u}" for u in host_masks())]
    # Words after "--" go to init's argv, and with them into /proc/1/cmdline.
    return [*kernel, "--", *systemd] if systemd_reads_init_args() else [*kernel, *systemd]


def wrapper_script(results_host_dir: Path, driver_args: Sequence[str]) -> str:
    """The script ``systemd.run=`` starts: mount the results, run the guest's checks."""
    q = shlex.quote
    env = {"PATH": uml.GUEST_PATH, "HOME": "/root", "LANG": "C.UTF-8",
           "PYTHONDONTWRITEBYTECODE": "1", "PYTHONUNBUFFERED": "1"}
    assignments = " ".join(f"{k}={q(v)}" for k, v in sorted(env.items()))
    return f"""#!/bin/sh
# written by lab/uml_systemd.py; systemd runs it (systemd.run=) as root in the guest
R={q(str(GUEST_RESULTS))}
mkdir -p "$R"
if ! mount -t hostfs none "$R" -o {q(str(results_host_dir))}; then
    echo "uml_systemd: cannot mount the results directory" >&2
    echo o > /proc/sysrq-trigger; exit 1
fi
cd {q(str(REPO))} || exit 1
env -i {assignments} {q(sys.executable)} -m lab.uml_systemd guest \\
    {" ".join(q(a) for a in driver_args)} </dev/null
echo $? > "$R/rc"
sync
# The results are on the host; the orderly shutdown (the run unit's SuccessAction)
# would only add seconds.
echo o > /proc/sysrq-trigger
"""


def runtime_distributions() -> list[metadata.Distribution]:
    """The installed distributions ``pip install .`` needs: the dependencies, no extras.

    The roots are ``[project].dependencies`` of ``pyproject.toml``, the rest their
    requirements whose markers hold without an extra.

    :raises RuntimeError: naming a dependency that is not installed in this venv
    """
    from packaging.requirements import Requirement  # noqa: PLC0415 - host side only

    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    todo = [Requirement(r) for r in project["project"]["dependencies"]]
    seen: dict[str, metadata.Distribution] = {}
    while todo:
        req = todo.pop()
        if req.marker is not None and not req.marker.evaluate({"extra": ""}):
            continue
        key = re.sub(r"[-_.]+", "-", req.name).lower()
        if key in seen:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError as exc:
            msg = f"{req.name} (a dependency in pyproject.toml) is not installed: make setup"
            raise RuntimeError(msg) from exc
        seen[key] = dist
        todo += [Requirement(r) for r in dist.requires or []]
    return list(seen.values())


def prepare_install(dest: Path) -> None:
    """What ``pip install .`` puts in the unit's venv: the package and its dependencies.

    ``gateway`` and ``dbc`` are copied and their bytecode compiled, as an install does
    (the repository holds none: nothing writes it there); the runtime dependencies
    (:func:`runtime_distributions`) are copied from this venv, the extras (simulation,
    MDF4 logs, the fleet replay, the tools of development) are not. The guest
    bind-mounts the result under ``/opt/asr-gateway``.
    """
    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    for name in ("gateway", "dbc"):
        shutil.copytree(REPO / name, dest / name,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    if not compileall.compile_dir(str(dest / "gateway"), quiet=1):
        msg = f"cannot compile the gateway package copied to {dest}"
        raise RuntimeError(msg)
    site = dest / "site-packages"
    purelib = Path(sysconfig.get_paths()["purelib"]).resolve()
    for dist in runtime_distributions():
        for file in dist.files or []:
            src = Path(str(dist.locate_file(file))).resolve()
            if not src.is_relative_to(purelib) or not src.is_file():
                continue  # scripts in bin/, the editable install's .pth
            target = site / src.relative_to(purelib)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)
    for path in [dest, *dest.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)


@dataclass(frozen=True)
class GuestRun:
    """What one boot of the systemd guest left behind."""

    exit_code: int | None  # the guest driver's, None when it never wrote one
    timed_out: bool
    wall_s: float  # the host's time from starting linux.uml to its exit (s)
    results_dir: Path
    results: dict[str, Any]  # results.json, {} when it was never written

    def text(self, name: str) -> str:
        """A results file's text ("" when it is missing)."""
        path = self.results_dir / name
        return path.read_text(encoding="utf-8", errors="replace") if path.exists() else ""

    def console_tail(self, lines: int = 60) -> str:
        """The last lines of the guest's console."""
        return "\n".join(self.text("console.log").splitlines()[-lines:])


def run_guest_checks(results_dir: Path, *, timeout_s: float = DEFAULT_TIMEOUT_S,
                     out: TextIO | None = None) -> GuestRun:
    """Boot the systemd guest once, run every check in it, return what it left.

    :param results_dir: an empty host directory; the guest writes into it
    :param timeout_s: for the whole boot (s); after it the guest's processes are killed
    :param out: where the console goes as it comes, besides ``console.log``
    :raises RuntimeError: when something the guest needs is missing (the message names
        the Debian packages)
    """
    trouble = problems()
    if trouble:
        raise RuntimeError("cannot boot the systemd guest:\n" + "\n".join(trouble))
    interpreter = service_interpreter()
    assert interpreter is not None  # problems() names the missing package otherwise
    results_dir.mkdir(parents=True, exist_ok=True)
    prepare_install(results_dir / INSTALL_DIR)
    wrapper = results_dir / "run-checks.sh"
    driver_args = ["--results", str(GUEST_RESULTS), "--interpreter", str(interpreter),
                   *(a for m in uml.module_paths() for a in ("--module", str(m)))]
    wrapper.write_text(wrapper_script(results_dir, driver_args), encoding="utf-8")
    wrapper.chmod(0o755)
    console = results_dir / "console.log"
    start = time.monotonic()
    timed_out = False
    with console.open("w", encoding="utf-8") as log, tempfile.TemporaryDirectory(
            prefix="asr-uml-systemd-") as cwd:
        # UML keeps the guest's memory in a file under TMPDIR; cwd holds nothing else.
        proc = subprocess.Popen([str(uml.kernel_path()), *kernel_command_line(wrapper)],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, errors="replace",
                                start_new_session=True, cwd=cwd)
        assert proc.stdout is not None
        pump = threading.Thread(target=_tee, args=(proc.stdout, log, out), daemon=True)
        pump.start()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            uml._kill_group(proc)  # lab.uml's cleanup of the guest's process group
            pump.join(timeout=uml.KILL_WAIT_S)
            proc.stdout.close()
    wall_s = time.monotonic() - start
    rc_file = results_dir / "rc"
    rc_text = rc_file.read_text(encoding="ascii").strip() if rc_file.exists() else ""
    results_file = results_dir / "results.json"
    results: dict[str, Any] = {}
    if results_file.exists():
        with contextlib.suppress(json.JSONDecodeError):
            results = json.loads(results_file.read_text(encoding="utf-8"))
    return GuestRun(int(rc_text) if rc_text.isdigit() else None, timed_out, wall_s,
                    results_dir, results)


def _tee(src: TextIO, log: TextIO, out: TextIO | None) -> None:
    """Copy the console to the log and to ``out`` line by line (CR LF becomes LF)."""
    for raw in src:
        line = raw.replace("\r\n", "\n").replace("\r", "")
        log.write(line)
        log.flush()
        if out is not None:
            out.write(line)
            out.flush()


# ======================================================================================
# guest side
# ======================================================================================

class Recorder:
    """``results.json`` in the results directory, rewritten after every step."""

    def __init__(self, results: Path) -> None:
        self.dir = results
        self.data: dict[str, Any] = {"errors": [], "done": False}
        self._log = (results / "driver.log").open("a", encoding="utf-8")

    def say(self, text: str) -> None:
        """A progress line on the console (the run unit's output) and in driver.log."""
        line = f"uml_systemd[{time.monotonic():9.3f}]: {text}"
        print(line, flush=True)
        self._log.write(line + "\n")
        self._log.flush()

    def put(self, key: str, value: Any) -> None:
        """Record ``value`` under ``key`` and write the file."""
        self.data[key] = value
        self.flush()

    def flush(self) -> None:
        """Write ``results.json`` (through a temporary name: never half a file)."""
        tmp = self.dir / "results.json.tmp"
        tmp.write_text(json.dumps(self.data, indent=1, default=str), encoding="utf-8")
        tmp.replace(self.dir / "results.json")

    @contextlib.contextmanager
    def step(self, name: str) -> Iterator[dict[str, Any]]:
        """A check: its dict is recorded under ``name``; an exception is recorded too."""
        record: dict[str, Any] = {}
        self.data[name] = record
        self.say(f"step {name}")
        try:
            yield record
        except Exception as exc:
            record["error"] = f"{type(exc).__name__}: {exc}"
            self.data["errors"].append(f"{name}: {traceback.format_exc()}")
            self.say(f"step {name} failed: {exc}")
            raise
        finally:
            self.flush()


def sh(*argv: str, timeout_s: float = 60.0, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run a command in the guest; with ``check``, a non-zero exit raises with its output."""
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s,
                          check=False)
    if check and proc.returncode != 0:
        msg = f"{' '.join(argv)} exited {proc.returncode}: {proc.stdout}{proc.stderr}"
        raise RuntimeError(msg)
    return proc


def show(*props: str, unit: str = UNIT_NAME) -> dict[str, str]:
    """``systemctl show`` of ``props`` (timestamps as microseconds, UTC)."""
    args = ["systemctl", "show", "--timestamp=us+utc", unit]
    for p in props:
        args += ["-p", p]
    out = sh(*args).stdout
    return dict(line.split("=", 1) for line in out.splitlines() if "=" in line)


def parse_timestamp_us(text: str) -> float | None:
    """A ``--timestamp=us+utc`` value (``Tue 2026-12-22 03:50:09.123456 UTC``) as epoch s."""
    if not text or text == "n/a":
        return None
    parsed = datetime.strptime(text, "%a %Y-%m-%d %H:%M:%S.%f %Z").replace(tzinfo=UTC)
    return parsed.timestamp()


def timespan_s(text: str) -> float:
    """A systemd time span as ``systemctl show`` prints it (``2s``, ``500ms``, ``1min 5s``)."""
    units = {"us": 1e-6, "ms": 1e-3, "s": 1.0, "min": 60.0, "h": 3600.0}
    total = 0.0
    for number, unit in re.findall(r"([\d.]+)\s*(us|ms|min|s|h)", text):
        total += float(number) * units[unit]
    if total == 0.0 and text not in ("0", "0s"):
        msg = f"cannot read the time span {text!r}"
        raise ValueError(msg)
    return total


def journal(since_mono_us: int = 0) -> list[dict[str, Any]]:
    """The unit's journal entries (``journalctl -o json``) from ``since_mono_us`` on."""
    sh("journalctl", "--sync", check=False)
    out = sh("journalctl", "-u", UNIT_NAME, "-o", "json", "--no-pager", "-b").stdout
    entries = []
    for line in out.splitlines():
        with contextlib.suppress(json.JSONDecodeError):
            entry = json.loads(line)
            if int(entry.get("__MONOTONIC_TIMESTAMP", 0)) >= since_mono_us:
                entries.append(entry)
    return entries


def message(entry: dict[str, Any]) -> str:
    """An entry's MESSAGE as text (journald stores non-UTF-8 ones as byte arrays)."""
    value = entry.get("MESSAGE", "")
    if isinstance(value, list):
        return bytes(value).decode("utf-8", errors="replace")
    return str(value)


def service_events(entries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The service's JSON log lines among ``entries`` (with the entry's monotonic stamp)."""
    out = []
    for entry in entries:
        text = message(entry)
        if not text.startswith("{"):
            continue
        with contextlib.suppress(json.JSONDecodeError):
            obj = json.loads(text)
            if isinstance(obj, dict):
                obj["_mono_us"] = int(entry["__MONOTONIC_TIMESTAMP"])
                obj["_pid"] = int(entry.get("_PID", 0))
                out.append(obj)
    return out


def systemd_lines(entries: list[dict[str, Any]]) -> list[tuple[int, str]]:
    """(monotonic us, text) of what PID 1 logged about the unit."""
    return [(int(e["__MONOTONIC_TIMESTAMP"]), message(e)) for e in entries
            if str(e.get("_PID")) == "1"]


def mono_us() -> int:
    """CLOCK_MONOTONIC in microseconds: the clock of journald's and systemd's stamps."""
    return time.monotonic_ns() // 1000


def wait_for(what: str, predicate: Callable[[], Any], timeout_s: float) -> Any:
    """Poll ``predicate`` until it returns something true; raise naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            msg = f"{what}: not within {timeout_s:g} s"
            raise TimeoutError(msg)
        time.sleep(POLL_S)


def proc_status(pid: int) -> dict[str, str]:
    """The identity, capability and sandbox lines of ``/proc/PID/status``."""
    wanted = ("Uid", "Gid", "CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb", "NoNewPrivs",
              "Seccomp", "Seccomp_filters")
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text(encoding="ascii").splitlines():
        key, _, value = line.partition(":")
        if key in wanted:
            out[key] = value.strip()
    return out


def scheduling(pid: int) -> dict[str, Any]:
    """Policy, real-time priority and nice value of ``pid``."""
    names = {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_FIFO: "SCHED_FIFO",
             os.SCHED_RR: "SCHED_RR", os.SCHED_BATCH: "SCHED_BATCH",
             os.SCHED_IDLE: "SCHED_IDLE"}
    policy = os.sched_getscheduler(pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)
    return {"policy": names.get(policy, str(policy)),
            "priority": os.sched_getparam(pid).sched_priority,
            "nice": os.getpriority(os.PRIO_PROCESS, pid)}


class Guest:
    """The checks, in the order one boot runs them."""

    def __init__(self, rec: Recorder, args: argparse.Namespace) -> None:
        self.rec = rec
        self.args = args
        self.peer: Any = None
        self.peer_bus: Any = None
        self.candump: subprocess.Popen[bytes] | None = None

    # --- set-up ----------------------------------------------------------------------

    def environment(self) -> None:
        """systemd's version, the guest's kernel, the time multi-user.target was reached."""
        with self.rec.step("environment") as r:
            r["systemd_version"] = sh("systemctl", "--version").stdout.splitlines()[0]
            r["kernel"] = os.uname().release
            r["virtualization"] = sh("systemd-detect-virt", check=False).stdout.strip()
            # systemd.run= makes the run unit's target the default: start multi-user too.
            sh("systemctl", "start", "multi-user.target", timeout_s=MULTI_USER_TIMEOUT_S)
            props = show("ActiveEnterTimestampMonotonic", unit="multi-user.target")
            r["multi_user_s"] = int(props["ActiveEnterTimestampMonotonic"]) / 1e6
            r["failed_units"] = sh("systemctl", "--failed", "--plain", "--no-legend",
                                   "--no-pager", check=False).stdout.split("\n")
            self.rec.say(f"{r['systemd_version']}; multi-user.target at {r['multi_user_s']} s")

    def can_link(self) -> None:
        """The CAN modules, then vcan0 from the networkd files of deploy/."""
        with self.rec.step("networkd") as r:
            for module in self.args.module:
                sh("insmod", module)
            net = Path("/run/systemd/network")
            net.mkdir(parents=True, exist_ok=True)
            for name in NETWORK_FILES:
                shutil.copyfile(DEPLOY / name, net / name)
            if not UDEVD.exists():
                # Without udev, networkd waits for udev to initialise each link ("pending")
                # unless /sys is read-only, as systemd's container interface has it.
                sh("mount", "-o", "remount,ro", "/sys")
                r["sys_read_only"] = "no systemd-udevd: /sys remounted read-only for networkd"
            sh("systemctl", "restart", "systemd-networkd")
            flags = Path(f"/sys/class/net/{CHANNEL}/flags")
            start = time.monotonic()
            try:
                wait_for(f"{CHANNEL} up by systemd-networkd",
                         lambda: flags.exists() and int(flags.read_text(), 16) & 1,
                         NETWORKD_UP_TIMEOUT_S)
                r["up_by_networkd"] = True
            except TimeoutError:
                # Recorded as a failure of this check; the others still get a bus.
                r["up_by_networkd"] = False
                sh("ip", "link", "set", "up", CHANNEL, check=False)
            r["waited_s"] = round(time.monotonic() - start, 3)
            r["networkctl"] = sh("networkctl", "status", CHANNEL, "--no-pager",
                                 check=False).stdout

    def install(self) -> None:
        """The unit unchanged, the program at the unit's path, a drop-in for the config."""
        with self.rec.step("install") as r:
            interpreter = Path(self.args.interpreter)
            # A read-only root needs a writable /tmp and /var/tmp, as any system with one
            # has: PrivateTmp= and PrivateDevices= create their directories there.
            for tmp in ("/tmp", "/var/tmp"):
                sh("mount", "-t", "tmpfs", "-o", "mode=1777,nosuid,nodev", "tmpfs", tmp)
                # This process runs from the tree and its venv: a clone in /tmp stays seen.
                for kept in uml.shadowed(uml.needed_paths(), tmp):
                    Path(kept).mkdir(parents=True, exist_ok=True)
                    sh("mount", "-t", "hostfs", "none", kept, "-o", kept)
            sh("mount", "-t", "tmpfs", "-o", "mode=755", "tmpfs", "/opt")
            pyver = f"python{sys.version_info.major}.{sys.version_info.minor}"
            site = GUEST_VENV / "lib" / pyver / "site-packages"
            for d in (GUEST_VENV / "bin", site, GUEST_SRC, GUEST_SITE):
                d.mkdir(parents=True, exist_ok=True)
            sh("mount", "--bind", "-o", "ro", str(Path(self.args.results) / INSTALL_DIR),
               str(GUEST_SRC))
            sh("mount", "--bind", "-o", "ro",
               str(Path(self.args.results) / INSTALL_DIR / "site-packages"), str(GUEST_SITE))
            (GUEST_VENV / "bin" / "python").symlink_to(interpreter)
            (GUEST_VENV / "pyvenv.cfg").write_text(
                f"home = {interpreter.parent}\ninclude-system-site-packages = false\n",
                encoding="utf-8")
            # Plain paths: the venv's own .pth files name the repository's host path.
            (site / "asr-gateway-guest.pth").write_text(f"{GUEST_SITE}\n{GUEST_SRC}\n",
                                                        encoding="utf-8")
            script = GUEST_VENV / "bin" / "asr-gateway"
            body = (Path(sys.prefix) / "bin" / "asr-gateway").read_text(encoding="utf-8")
            script.write_text(f"#!{GUEST_VENV / 'bin' / 'python'}\n"
                              + body.split("\n", 1)[1], encoding="utf-8")
            script.chmod(0o755)
            self.write_config(good=True)
            units = Path("/run/systemd/system")
            units.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(UNIT_FILE, units / UNIT_NAME)
            r["unit_sha256"] = hashlib.sha256((units / UNIT_NAME).read_bytes()).hexdigest()
            r["deploy_sha256"] = hashlib.sha256(UNIT_FILE.read_bytes()).hexdigest()
            exec_start = next(v for s, k, v in _unit_settings(UNIT_FILE)
                              if s == "Service" and k == "ExecStart")
            program = exec_start.split()[0]
            r["unit_program"] = program
            DROPIN_DIR.mkdir(parents=True, exist_ok=True)
            paths = ("# Paths only: the root is read-only, so the config is under /run.\n"
                     f"[Service]\nExecStart=\nExecStart={program} run --config {GUEST_CONFIG}\n")
            (DROPIN_DIR / PATHS_DROPIN).write_text(paths, encoding="utf-8")
            r["dropins"] = {PATHS_DROPIN: paths}
            sh("systemctl", "daemon-reload")
            r["interpreter"] = str(interpreter)
            # The first import through hostfs reads every file from the host; the
            # service's start then finds them in the guest's page cache, as a service
            # restarted on a running system does.
            t0 = time.monotonic()
            sh(str(GUEST_VENV / "bin" / "python"), "-c", "import gateway.cli",
               timeout_s=START_TIMEOUT_S)
            r["warm_import_s"] = round(time.monotonic() - t0, 3)
            t0 = time.monotonic()
            sh(str(GUEST_VENV / "bin" / "python"), "-c", "import gateway.cli",
               timeout_s=START_TIMEOUT_S)
            r["import_s"] = round(time.monotonic() - t0, 3)
            self.rec.say(f"import gateway.cli: {r['warm_import_s']} s cold, "
                         f"{r['import_s']} s warm")

    def write_config(self, *, good: bool) -> None:
        """The gateway's config on vcan0 with JSON logs, or one it must refuse."""
        from gateway.config import ConfigError, load_config  # noqa: PLC0415 - guest only
        from lab.service_procs import Bus, write_gateway_config  # noqa: PLC0415

        GUEST_BASE.chmod(0o755)
        if good:
            write_gateway_config(GUEST_CONFIG, Bus("socketcan", CHANNEL),
                                 extra=GUEST_SUPERVISION)
        else:
            GUEST_CONFIG.write_text(BAD_CONFIG, encoding="utf-8")
            try:
                load_config(GUEST_CONFIG)
            except ConfigError:
                pass
            else:
                msg = "the bad configuration was accepted: the check would prove nothing"
                raise AssertionError(msg)
        GUEST_CONFIG.chmod(0o644)

    def partners(self) -> None:
        """ESP, VCU and inverter on vcan0 (lab.vehicle_peer), and candump -L over the run."""
        import can  # noqa: PLC0415 - guest only

        from lab.vehicle_peer import VehiclePeer  # noqa: PLC0415

        with self.rec.step("partners") as r, (self.rec.dir / "candump.log").open("wb") as log:
            self.candump = subprocess.Popen(
                ["candump", "-L", "-r", str(CANDUMP_RCVBUF_BYTES), CHANNEL], stdout=log,
                stderr=subprocess.DEVNULL)
            self.peer_bus = can.Bus(interface="socketcan", channel=CHANNEL)
            self.peer = VehiclePeer(self.peer_bus).start()
            r["started"] = True

    # --- the service -----------------------------------------------------------------

    def start_once(self) -> dict[str, Any]:
        """``systemctl start --no-block``, polling the unit's states until it settles."""
        sh("systemctl", "start", "--no-block", UNIT_NAME)
        states: list[list[Any]] = []
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            p = show("ActiveState", "SubState", "MainPID", "ExecMainStatus", "Result")
            state = [p["ActiveState"], p["SubState"], int(p["MainPID"] or 0)]
            if not states or states[-1][:3] != state:
                states.append([*state, round(time.monotonic(), 3)])
            settled = (p["ActiveState"] in ("active", "failed")
                       or p["SubState"] == "auto-restart")
            if settled or time.monotonic() > deadline:
                return {"states": states, "final": p}
            time.sleep(POLL_S)

    def start(self) -> None:
        """The unit as written; the FIFO fallback where the kernel refuses SCHED_FIFO."""
        with self.rec.step("start") as r:
            attempt = self.start_once()
            r["first_attempt"] = attempt
            final = attempt["final"]
            refused = (final["ActiveState"] != "active"
                       and final["ExecMainStatus"] == str(EXIT_SETSCHEDULER))
            r["fifo_refused"] = refused
            if refused:
                self.rec.say("SCHED_FIFO refused (214/SETSCHEDULER): documented fallback")
                sh("systemctl", "stop", UNIT_NAME)  # cancels the pending auto-restart
                sh("systemctl", "reset-failed", UNIT_NAME, check=False)
                # An empty CPUSchedulingPolicy= resets the policy and its priority (an
                # empty CPUSchedulingPriority= is refused with a warning).
                fallback = ("# docs/service.md: where the kernel refuses the real-time policy,\n"
                            "# remove it; Nice=-5 of the unit applies instead.\n"
                            "[Service]\nCPUSchedulingPolicy=\n")
                (DROPIN_DIR / NO_REALTIME_DROPIN).write_text(fallback, encoding="utf-8")
                self.rec.data["install"]["dropins"][NO_REALTIME_DROPIN] = fallback
                sh("systemctl", "daemon-reload")
                attempt = self.start_once()
                r["fallback_attempt"] = attempt
            r["reason_lines"] = [t for _, t in systemd_lines(journal())
                                 if "SETSCHEDULER" in t or "CPU scheduling" in t]
            final = attempt["final"]
            if final["ActiveState"] != "active":
                msg = f"the unit did not become active: {final}"
                raise RuntimeError(msg)
            props = show("MainPID", "ActiveEnterTimestamp", "ExecMainStartTimestamp",
                         "StatusText", "NRestarts", "WatchdogUSec", "RestartUSec",
                         "NotifyAccess", "Type")
            r["props"] = props
            pid = int(props["MainPID"])
            r["pid"] = pid
            r["active_enter_s"] = parse_timestamp_us(props["ActiveEnterTimestamp"])
            r["exec_start_s"] = parse_timestamp_us(props["ExecMainStartTimestamp"])
            r["proc_status"] = proc_status(pid)
            r["scheduling"] = scheduling(pid)
            r["status_at_active"] = props["StatusText"]
            r["status_normal"] = wait_for("STATUS= with state NORMAL", _normal_status,
                                          NORMAL_TIMEOUT_S)
            r["systemctl_status"] = sh("systemctl", "status", UNIT_NAME, "--no-pager", "-l",
                                       check=False).stdout
            r["peer"] = self.peer_counts()
            r["unit_warnings"] = [t for _, t in systemd_lines(journal())
                                  if re.search(r"not supported|[Ii]gnoring|unavailable", t)]

    def watchdog(self) -> None:
        """SIGSTOP the service: systemd kills it after WatchdogSec and restarts it."""
        with self.rec.step("watchdog") as r:
            props = show("MainPID", "NRestarts", "WatchdogUSec", "WatchdogTimestampMonotonic")
            pid = int(props["MainPID"])
            r["watchdog_s"] = timespan_s(props["WatchdogUSec"])
            r["pid_before"] = pid
            r["restarts_before"] = int(props["NRestarts"])
            first_ping = int(props["WatchdogTimestampMonotonic"])
            time.sleep(PING_SAMPLE_S)
            last_ping = int(show("WatchdogTimestampMonotonic")["WatchdogTimestampMonotonic"])
            r["pings_advanced"] = last_ping > first_ping
            stop_us = mono_us()
            os.kill(pid, signal.SIGSTOP)
            r["stop_mono_us"] = stop_us
            r["last_ping_mono_us"] = int(
                show("WatchdogTimestampMonotonic")["WatchdogTimestampMonotonic"])

            def restarted() -> dict[str, str] | None:
                p = show("MainPID", "ActiveState", "NRestarts")
                return p if p["ActiveState"] == "active" and int(p["MainPID"]) not in (
                    0, pid) else None

            after = wait_for("the service restarted by systemd", restarted,
                             START_TIMEOUT_S)
            r["pid_after"] = int(after["MainPID"])
            r["restarts_after"] = int(after["NRestarts"])
            r["active_again_mono_us"] = mono_us()
            r["systemd_lines"] = [[t, text] for t, text in systemd_lines(journal(stop_us))]
            r["status_normal"] = wait_for("STATUS= with state NORMAL after the restart",
                                          _normal_status, NORMAL_TIMEOUT_S)

    def stop(self) -> None:
        """``systemctl stop``: SIGTERM, the ramp-down, the final safe frames, exit 0."""
        with self.rec.step("stop") as r:
            pid = int(show("MainPID")["MainPID"])
            r["pid"] = pid
            r["status_before"] = show("StatusText")["StatusText"]
            mark = mono_us()
            # systemd logs a main process's successful exit at debug level only.
            sh("systemd-analyze", "log-level", "debug")
            r["stop_wall_s"] = time.time()
            try:
                sh("systemctl", "stop", UNIT_NAME, timeout_s=STOP_TIMEOUT_S)
            finally:
                sh("systemd-analyze", "log-level", "info")
            r["exit_lines"] = [text for _, text in systemd_lines(journal(mark))
                               if "Main process exited" in text]
            r["props"] = show("ActiveState", "Result", "ExecMainCode", "ExecMainStatus",
                              "ExecMainPID", "NRestarts")

            def stopped_logged() -> list[dict[str, Any]]:
                return [e for e in service_events(journal(mark))
                        if e.get("event") == "gateway.stopped"]

            try:
                wait_for("gateway.stopped in the journal", stopped_logged, JOURNAL_TIMEOUT_S)
            except TimeoutError:
                r["journal_wait"] = "gateway.stopped not in the journal"
            r["events"] = [e for e in service_events(journal(mark)) if e.get("_pid") == pid]
            time.sleep(AFTER_STOP_LISTEN_S)

    def bad_config(self) -> None:
        """A refused configuration: exit 2, unit failed, no restart."""
        with self.rec.step("bad_config") as r:
            self.write_config(good=False)
            sh("systemctl", "reset-failed", UNIT_NAME, check=False)
            r["restarts_before"] = int(show("NRestarts")["NRestarts"])
            mark = mono_us()
            r["start_rc"] = sh("systemctl", "start", UNIT_NAME, timeout_s=START_TIMEOUT_S,
                               check=False).returncode
            restart_s = timespan_s(show("RestartUSec")["RestartUSec"])
            states: list[str] = []
            end = time.monotonic() + NO_RESTART_PERIODS * restart_s
            while time.monotonic() < end:
                p = show("ActiveState", "SubState")
                state = f"{p['ActiveState']} ({p['SubState']})"
                if not states or states[-1] != state:
                    states.append(state)
                time.sleep(POLL_S)
            r["watched_s"] = NO_RESTART_PERIODS * restart_s
            r["states"] = states
            r["props"] = show("ActiveState", "Result", "ExecMainCode", "ExecMainStatus",
                              "ExecMainPID", "NRestarts")
            entries = journal(mark)
            r["systemd_lines"] = [text for _, text in systemd_lines(entries)]
            pid = int(r["props"]["ExecMainPID"])
            r["service_lines"] = [message(e) for e in entries if str(e.get("_PID")) == str(pid)]
            self.rec.data["journal_bad_pid"] = pid

    def save_journal(self) -> None:
        """The unit's whole journal, as JSON entries and as ``-o cat`` text."""
        with self.rec.step("journal") as r:
            sh("journalctl", "--sync", check=False)
            cat = sh("journalctl", "-u", UNIT_NAME, "-o", "cat", "--no-pager", "-b").stdout
            (self.rec.dir / "journal_cat.txt").write_text(cat, encoding="utf-8")
            raw = sh("journalctl", "-u", UNIT_NAME, "-o", "json", "--no-pager", "-b").stdout
            (self.rec.dir / "journal.json").write_text(raw, encoding="utf-8")
            r["lines"] = len(cat.splitlines())

    def peer_counts(self) -> dict[str, Any]:
        """What the partners received from the gateway so far, checked by the codec."""
        from gateway.wire.frames import InverterCommand  # noqa: PLC0415 - guest only

        if self.peer is None:
            return {"inverter_commands": 0, "errors": [], "error_count": 0, "sent": 0}
        errors = self.peer.errors()
        kinds: dict[str, int] = {}
        for e in errors:
            kinds[e.kind.name] = kinds.get(e.kind.name, 0) + 1
        return {"inverter_commands": len(self.peer.decoded(InverterCommand)),
                "errors": [str(e) for e in errors][:20], "error_count": len(errors),
                "error_kinds": kinds, "sent": self.peer.sent}

    def peer_summary(self) -> None:
        """The partners' counts over the whole run (a restart breaks the alive counters)."""
        with self.rec.step("peer") as r:
            r.update(self.peer_counts())

    def close(self) -> None:
        """Stop the partners and candump (it flushes its file on SIGINT)."""
        if self.peer is not None:
            self.peer.stop()
        if self.peer_bus is not None:
            self.peer_bus.shutdown()
        if self.candump is not None and self.candump.poll() is None:
            self.candump.send_signal(signal.SIGINT)
            try:
                self.candump.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.candump.kill()
                self.candump.wait()


def _normal_status() -> str | None:
    """The unit's STATUS= text once it says state NORMAL, else None."""
    text = show("StatusText")["StatusText"]
    return text if text.startswith("state NORMAL") else None


def _unit_settings(unit: Path) -> list[tuple[str, str, str]]:
    from lab.unit_scheduling import unit_settings  # noqa: PLC0415 - one parser for units

    return unit_settings(unit)


def guest_main(args: argparse.Namespace) -> int:
    """Run every check in the guest; 0 when each step ran (the test judges the results)."""
    rec = Recorder(Path(args.results))
    guest = Guest(rec, args)
    setup = (guest.environment, guest.can_link, guest.install, guest.partners)
    checks = (guest.start, guest.watchdog, guest.stop, guest.bad_config)
    code = 0
    try:
        for step in setup:
            step()
        for check in checks:
            try:
                check()
            except Exception:  # noqa: BLE001 - recorded; the later checks still run
                code = 1
                # A unit left running or failed would spoil the next check's start.
                sh("systemctl", "stop", UNIT_NAME, check=False)
                sh("systemctl", "reset-failed", UNIT_NAME, check=False)
    except Exception:  # noqa: BLE001 - a set-up step failed: recorded by its step
        code = 1
    finally:
        with contextlib.suppress(Exception):
            guest.peer_summary()
        guest.close()
        with contextlib.suppress(Exception):
            guest.save_journal()
        rec.data["done"] = True
        rec.flush()
    return code


# ======================================================================================
# CLI
# ======================================================================================

def main(argv: Sequence[str] | None = None) -> int:
    """``python -m lab.uml_systemd``: boot the guest (host) or run the checks (``guest``)."""
    parser = argparse.ArgumentParser(prog="python -m lab.uml_systemd", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="side")
    host = sub.add_parser("boot", help="boot the guest and run the checks (the default)")
    host.add_argument("--results", type=Path, default=None,
                      help="results directory (default: a new temporary one, kept)")
    host.add_argument("--timeout-s", type=float, default=DEFAULT_TIMEOUT_S)
    guest = sub.add_parser("guest", help="the guest's side (run by the guest's systemd)")
    guest.add_argument("--results", required=True)
    guest.add_argument("--interpreter", required=True)
    guest.add_argument("--module", action="append", default=[])
    args = parser.parse_args(list(argv) if argv is not None else None)
    if args.side == "guest":
        return guest_main(args)
    if args.side is None:
        args = host.parse_args([])
    trouble = problems()
    if trouble:
        print("\n".join(trouble), file=sys.stderr)
        return uml.EXIT_MISSING
    results = args.results or Path(tempfile.mkdtemp(prefix="asr-uml-systemd-"))
    run = run_guest_checks(results, timeout_s=args.timeout_s, out=sys.stdout)
    print(f"uml_systemd: guest exit {run.exit_code}, {run.wall_s:.1f} s"
          f"{' (timed out)' if run.timed_out else ''}; results in {results}", file=sys.stderr)
    return run.exit_code if run.exit_code is not None else uml.EXIT_NO_CODE


if __name__ == "__main__":
    sys.exit(main())
