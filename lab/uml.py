"""Run a command where SocketCAN works: natively on a kernel with vcan, else in a UML guest.

The integration tests on real SocketCAN (``tests/integration/vcan``) need ``vcan0`` and
``vcan1``. A kernel with the ``vcan`` module has them after ``modprobe vcan`` and the
networkd files in ``deploy/``; a kernel without CAN support (``socket.AF_CAN`` fails with
EAFNOSUPPORT) gets them from User-Mode Linux: Debian's ``user-mode-linux`` package ships
a Linux kernel that runs as an ordinary process (``linux.uml``) with the CAN modules.

The guest boots with the host's own file system as its root (``hostfs``), so it runs
the same repository, venv and can-utils with no image to build. Its init (a shell script
this module writes) mounts ``/proc``, ``/sys`` and tmpfs on ``/tmp``, ``/run`` and
``/dev/shm`` (the guest never writes into the host's), loads the CAN modules, creates
``vcan0`` and ``vcan1`` and brings ``lo`` up, runs the command in the repository with a
plain environment, writes its exit code into a host directory mounted into the guest
and powers off. The console is the ``linux.uml`` process's standard output, so the
command's output streams as it comes.

API (for the tests, the benchmarks and other harnesses):

* :func:`host_has_vcan`: this kernel has ``vcan0`` (or can create CAN sockets);
* :func:`missing_packages`: the Debian packages the guest lacks, :func:`install_hint`
  says it in words;
* :func:`uml_available`: a guest can boot here;
* :func:`run_in_guest`: run ``argv`` in a guest, return its exit code;
* :func:`run_with_vcan`: natively when the host has vcan, else :func:`run_in_guest`;
* :func:`kernel_path`, :func:`kernel_version`, :func:`module_dir`, :func:`module_paths`.

CLI: ``python -m lab.uml [--timeout-s S] [--native-fallback] -- CMD ARGS...``; the exit
status is the command's.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

REPO = Path(__file__).resolve().parents[1]
KERNEL = Path("/usr/bin/linux.uml")
MODULE_ROOT = Path("/usr/lib/uml/modules")
# Load order: vcan needs can-dev's symbols, can-raw needs can's.
CAN_MODULES = ("net/can/can.ko", "net/can/can-raw.ko", "drivers/net/can/dev/can-dev.ko",
               "drivers/net/can/vcan.ko")
INTERFACES = ("vcan0", "vcan1")
# The guest's memory: pytest with the simulation and three service processes fit in
# well under this; UML backs it with a sparse host file, so unused memory costs nothing.
GUEST_MEM = "1G"
# Boot and power-off took 2-12 s on a loaded 2-core machine; a command's own timeout
# comes on top of this.
BOOT_ALLOWANCE_S = 60.0
DEFAULT_TIMEOUT_S = 600.0
# What the guest's init returns when the command never wrote an exit code (it was
# killed, the guest panicked): the shell's "command cannot execute".
EXIT_NO_CODE = 126
EXIT_TIMEOUT = 124  # as timeout(1)
EXIT_MISSING = 3  # the CLI: neither vcan here nor what a guest needs
# Where the host's result directory is mounted inside the guest (on its tmpfs /tmp).
GUEST_RESULT_DIR = "/tmp/.uml-result"
# The guest's own variables: anything else from the host would describe the host.
PASSED_ENV = ("CI", "HYPOTHESIS_PROFILE", "FUZZ_EXAMPLES", "TERM", "LANG", "LC_ALL", "TZ",
              "PYTEST_ADDOPTS", "NO_COLOR", "FORCE_COLOR")
GUEST_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"
# After SIGKILL of the process group, UML's helper processes are gone within this (s).
KILL_WAIT_S = 10.0


@dataclass(frozen=True)
class Requirement:
    """One thing the guest needs: what it is, where it is looked for, its Debian package."""

    what: str
    path: str
    package: str


def kernel_path() -> Path:
    """The User-Mode Linux kernel binary (Debian: ``/usr/bin/linux.uml``)."""
    return KERNEL


def kernel_version() -> str | None:
    """The UML kernel's release (``linux.uml --version``), None without the kernel."""
    if not KERNEL.exists():
        return None
    try:
        out = subprocess.run([str(KERNEL), "--version"], capture_output=True, text=True,
                             timeout=30, check=False).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.splitlines()[0].strip() if out else None


def module_dir() -> Path | None:
    """The UML kernel's module tree (``/usr/lib/uml/modules/<release>/kernel``)."""
    version = kernel_version()
    return None if version is None else MODULE_ROOT / version / "kernel"


def module_paths() -> list[Path]:
    """The CAN modules in load order (they may be missing: see :func:`missing_packages`)."""
    root = module_dir() or MODULE_ROOT / "UNKNOWN" / "kernel"
    return [root / m for m in CAN_MODULES]


def requirements() -> list[Requirement]:
    """Everything the guest needs from the host, with its Debian package."""
    reqs = [Requirement("the User-Mode Linux kernel", str(KERNEL), "user-mode-linux")]
    reqs += [Requirement(f"the UML kernel module {p.name}", str(p), "user-mode-linux")
             for p in module_paths()]
    reqs += [Requirement(tool, tool, pkg) for tool, pkg in (
        ("insmod", "kmod"), ("ip", "iproute2"), ("candump", "can-utils"),
        ("cansend", "can-utils"), ("canplayer", "can-utils"), ("cangen", "can-utils"))]
    return reqs


def _present(req: Requirement) -> bool:
    if req.path.startswith("/"):
        return Path(req.path).exists()
    return _which(req.path) is not None


def _which(tool: str) -> str | None:
    """``tool`` on PATH or in the sbin directories (not on a plain user's PATH)."""
    return shutil.which(tool) or shutil.which(tool, path="/usr/sbin:/sbin")


def missing(*, tools_only: bool = False) -> list[Requirement]:
    """The requirements not found here; ``tools_only``: only the can-utils and iproute2."""
    reqs = requirements()
    if tools_only:
        reqs = [r for r in reqs if r.package in ("can-utils", "iproute2")]
    return [r for r in reqs if not _present(r)]


def missing_packages(*, tools_only: bool = False) -> list[str]:
    """The Debian packages to install (sorted, each once); empty when nothing is missing."""
    return sorted({r.package for r in missing(tools_only=tools_only)})


def install_hint(reqs: Sequence[Requirement] | None = None) -> str:
    """Say in words what is missing and the ``apt-get install`` line; "" if nothing."""
    reqs = missing() if reqs is None else list(reqs)
    if not reqs:
        return ""
    lines = [f"missing {r.what} ({r.path}): Debian package {r.package}" for r in reqs]
    packages = " ".join(sorted({r.package for r in reqs}))
    lines.append(f"install with: sudo apt-get install {packages}")
    return "\n".join(lines)


def host_has_vcan() -> bool:
    """This kernel has ``vcan0`` up to use (checked now, not at import)."""
    return Path("/sys/class/net/vcan0").exists() and can_sockets_work()


def can_sockets_work() -> bool:
    """A raw CAN socket can be created (the kernel has CAN and CAN_RAW)."""
    family = getattr(socket, "AF_CAN", None)
    if family is None:
        return False
    try:
        sock = socket.socket(family, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    sock.close()
    return True


def uml_available() -> bool:
    """A UML guest with vcan can boot here (kernel, modules and tools present)."""
    return not missing()


def shadowed(paths: Iterable[Path], mount_point: str) -> list[str]:
    """The host directories right under ``mount_point`` that hold one of ``paths``.

    A tmpfs the guest mounts there would hide them (a clone in ``/tmp``, as ``mktemp -d``
    makes it, with its venv): the guest mounts each again from the host (hostfs), at the
    same path, so that paths, shebangs and imports stay what they are on the host.
    """
    top = Path(mount_point)
    found = set()
    for path in paths:
        try:
            rel = Path(path).resolve().relative_to(top)
        except ValueError:
            continue
        if rel.parts:
            found.add(str(top / rel.parts[0]))
    return sorted(found)


def needed_paths(cwd: Path = REPO) -> list[Path]:
    """What a command in the guest needs from the host: the tree, the venv, the cwd."""
    return [REPO, Path(sys.prefix), cwd]


def guest_environment(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """The guest command's environment: a plain PATH with the venv first, HOME, the repo.

    Bytecode is not written: the guest's writes go through hostfs to the host's tree,
    where a host process may import the same modules at the same time.
    """
    venv = Path(sys.prefix)
    out = {k: os.environ[k] for k in PASSED_ENV if k in os.environ}
    out.update({
        "PATH": f"{venv / 'bin'}:{GUEST_PATH}",
        "HOME": "/root",
        "VIRTUAL_ENV": str(venv),
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
        "TMPDIR": "/tmp",
        "ASR_GATEWAY_UML_GUEST": "1",
        # The console is a tty in the guest; colour only when this side's output is one.
        "PY_COLORS": os.environ.get("PY_COLORS", "1" if sys.stdout.isatty() else "0"),
    })
    out.update(env or {})
    return out


def init_script(argv: Sequence[str], *, env: Mapping[str, str], cwd: Path,
                result_host_dir: Path) -> str:
    """The guest's init: mounts, CAN modules, vcan0/vcan1, the command, its exit code."""
    q = shlex.quote
    modules = "\n".join(f"insmod {q(str(p))} || fail 'insmod {p.name}'" for p in module_paths())
    links = "\n".join(f"ip link add dev {n} type vcan && ip link set up {n} || fail {n}"
                      for n in INTERFACES)
    remounts = "\n".join(f"mkdir -p {q(d)} && mount -t hostfs none {q(d)} -o {q(d)} "
                         f"|| fail 'mount {d}'" for d in shadowed(needed_paths(cwd), "/tmp"))
    assignments = " ".join(f"{k}={q(v)}" for k, v in sorted(env.items()))
    return f"""#!/bin/sh
# init of a User-Mode Linux guest written by lab/uml.py; PID 1, output on the console
PATH={q(GUEST_PATH)}
export PATH
RESULT={q(GUEST_RESULT_DIR)}
fail() {{
    echo "uml guest: $1 failed" >&2
    echo {EXIT_NO_CODE} > "$RESULT/rc"; sync; echo o > /proc/sysrq-trigger; sleep 60
}}
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t tmpfs -o mode=1777 tmpfs /tmp
{remounts}
mount -t tmpfs -o mode=755 tmpfs /run
mkdir -p /dev/shm && mount -t tmpfs -o mode=1777 tmpfs /dev/shm
mkdir -p "$RESULT"
mount -t hostfs none "$RESULT" -o {q(str(result_host_dir))} || {{
    echo "uml guest: cannot mount the result directory" >&2; echo o > /proc/sysrq-trigger; }}
{modules}
{links}
ip link set up lo || fail "ip link set up lo"
mkdir -p /root
cd {q(str(cwd))} || fail "cd {cwd}"
env -i {assignments} {" ".join(q(a) for a in argv)} </dev/null
echo $? > "$RESULT/rc"
sync
echo o > /proc/sysrq-trigger
sleep 60
"""


def _pump(src: TextIO, dst: TextIO) -> None:
    """Copy the console to ``dst`` line by line (the tty's CR LF becomes LF)."""
    for line in src:
        dst.write(line.replace("\r\n", "\n").replace("\r", ""))
        dst.flush()


def _kill_group(proc: subprocess.Popen[Any]) -> None:
    """SIGKILL the guest's whole process group (UML forks a host process per guest task)."""
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=KILL_WAIT_S)


def run_in_guest(argv: Sequence[str], timeout_s: float = DEFAULT_TIMEOUT_S, *,
                 env: Mapping[str, str] | None = None, cwd: Path = REPO,
                 extra_kernel_args: Sequence[str] = (), mem: str = GUEST_MEM,
                 out: TextIO | None = None,
                 boot_allowance_s: float = BOOT_ALLOWANCE_S) -> int:
    """Run ``argv`` in a UML guest with vcan0 and vcan1 up; return its exit code.

    :param timeout_s: for the command; ``boot_allowance_s`` comes on top (s). On timeout
        the whole guest is killed and the result is 124 (as ``timeout(1)``)
    :param env: more variables over :func:`guest_environment`
    :param cwd: the command's working directory (the host's path, the same in the guest)
    :param extra_kernel_args: more kernel command-line words (``init=`` is this module's)
    :param out: where the guest's console goes (default: this process's stdout)
    :raises RuntimeError: when something the guest needs is missing (the message names
        the Debian packages)
    """
    lacking = missing()
    if lacking:
        raise RuntimeError("cannot boot a User-Mode Linux guest:\n" + install_hint(lacking))
    sink = out if out is not None else sys.stdout
    with tempfile.TemporaryDirectory(prefix="asr-uml-") as tmp:
        host_dir = Path(tmp)
        result_dir = host_dir / "result"
        result_dir.mkdir()
        init = host_dir / "init.sh"
        init.write_text(init_script(argv, env=guest_environment(env), cwd=cwd,
                                    result_host_dir=result_dir), encoding="utf-8")
        init.chmod(0o755)
        cmd = [str(KERNEL), f"mem={mem}", "root=/dev/root", "rootfstype=hostfs",
               "rootflags=/", "rw", "quiet", f"init={init}", "con=null",
               "con0=fd:0,fd:1", *extra_kernel_args]
        # UML keeps its memory in a file under TMPDIR; the host's /tmp is fine for that.
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True, errors="replace",
                                start_new_session=True, cwd=host_dir)
        assert proc.stdout is not None
        pump = threading.Thread(target=_pump, args=(proc.stdout, sink), daemon=True)
        pump.start()
        timed_out = False
        try:
            proc.wait(timeout=timeout_s + boot_allowance_s)
        except subprocess.TimeoutExpired:
            timed_out = True
        finally:
            # Power-off ends the kernel process; its helpers may linger a moment.
            _kill_group(proc)
            pump.join(timeout=KILL_WAIT_S)
            proc.stdout.close()
        if timed_out:
            sink.write(f"uml: the guest did not finish within {timeout_s:g} s "
                       f"(+{boot_allowance_s:g} s boot); killed\n")
            return EXIT_TIMEOUT
        rc_file = result_dir / "rc"
        if not rc_file.exists():
            sink.write(f"uml: the guest ended (linux.uml exit {proc.returncode}) without "
                       "the command's exit code\n")
            return EXIT_NO_CODE
        return int(rc_file.read_text(encoding="ascii").strip() or EXIT_NO_CODE)


def run_native(argv: Sequence[str], timeout_s: float = DEFAULT_TIMEOUT_S, *,
               env: Mapping[str, str] | None = None, cwd: Path = REPO) -> int:
    """Run ``argv`` here in its own process group; kill the group on timeout (s)."""
    full = dict(os.environ)
    full.update(env or {})
    proc = subprocess.Popen(list(argv), cwd=cwd, env=full, start_new_session=True)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        print(f"uml: {argv[0]} did not finish within {timeout_s:g} s; killed", flush=True)
        return EXIT_TIMEOUT
    finally:
        if proc.poll() is None:
            _kill_group(proc)


def run_with_vcan(argv: Sequence[str], timeout_s: float = DEFAULT_TIMEOUT_S, *,
                  env: Mapping[str, str] | None = None, cwd: Path = REPO) -> tuple[int, str]:
    """Run ``argv`` where vcan0 works: here if the kernel has it, else in a UML guest.

    Returns (exit code, ``"native"`` or ``"uml"``).
    """
    if host_has_vcan():
        return run_native(argv, timeout_s, env=env, cwd=cwd), "native"
    return run_in_guest(argv, timeout_s, env=env, cwd=cwd), "uml"


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI: run the command after ``--`` with vcan0 and vcan1; exit with its status."""
    parser = argparse.ArgumentParser(
        prog="python -m lab.uml",
        description="Run a command with vcan0/vcan1: natively on a kernel with vcan, "
                    "else in a User-Mode Linux guest.")
    parser.add_argument("--timeout-s", type=float, default=DEFAULT_TIMEOUT_S,
                        help="the command's time limit, s (the guest's boot comes on top)")
    parser.add_argument("--native-fallback", action="store_true",
                        help="when neither vcan nor UML is here, run the command natively "
                             "anyway (the vcan tests then skip and say why; under CI=true "
                             "they fail)")
    parser.add_argument("--uml", action="store_true",
                        help="use a guest even when this kernel has vcan")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="-- CMD ARGS...")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("no command given (python -m lab.uml -- CMD ARGS...)")
    if host_has_vcan() and not args.uml:
        print("uml: this kernel has vcan0; running natively", file=sys.stderr, flush=True)
        return run_native(command, args.timeout_s)
    lacking = missing()
    if lacking:
        print("uml: this kernel has no vcan0 and a User-Mode Linux guest cannot boot:\n"
              + install_hint(lacking), file=sys.stderr, flush=True)
        if args.native_fallback:
            return run_native(command, args.timeout_s)
        return EXIT_MISSING
    start = time.monotonic()
    print(f"uml: booting a User-Mode Linux guest ({kernel_version()}) with "
          f"{', '.join(INTERFACES)}", file=sys.stderr, flush=True)
    code = run_in_guest(command, args.timeout_s)
    print(f"uml: guest finished in {time.monotonic() - start:.1f} s, exit {code}",
          file=sys.stderr, flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
