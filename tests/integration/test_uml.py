"""The User-Mode Linux harness (``lab/uml.py``): its init, its hints, and real guests."""

from __future__ import annotations

import io
import os
import uuid
from pathlib import Path

import pytest

from lab import uml

pytestmark = pytest.mark.slow

# A guest that boots and powers off at once takes 3-12 s on a loaded 2-core machine.
GUEST_TIMEOUT_S = 120.0
SHORT_BOOT_S = 20.0  # the hanging guest's whole allowance: boot and command


def _need_uml() -> None:
    if uml.uml_available():
        return
    reason = "a User-Mode Linux guest cannot boot here:\n" + uml.install_hint()
    if os.environ.get("CI") == "true":
        pytest.fail(reason, pytrace=False)
    pytest.skip(reason)


def _processes_with(marker: str) -> list[int]:
    """Host processes whose command line holds ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if marker.encode() in cmdline:
            found.append(int(entry.name))
    return found


def test_the_init_loads_the_modules_in_order_and_creates_both_interfaces(
        tmp_path: Path) -> None:
    """can, can-raw, can-dev, vcan; vcan0 and vcan1 up; the command in the repo; its code."""
    text = uml.init_script(["pytest", "-m", "vcan"], env={"A": "b c"}, cwd=Path("/repo"),
                           result_host_dir=tmp_path)
    order = [text.index(f"/{m}") for m in uml.CAN_MODULES]
    assert order == sorted(order)
    for name in uml.INTERFACES:
        assert f"ip link add dev {name} type vcan && ip link set up {name}" in text
    assert "cd /repo" in text
    assert "env -i A='b c' pytest -m vcan" in text
    assert "mount -t tmpfs -o mode=1777 tmpfs /tmp" in text
    assert f"-o {tmp_path}" in text
    assert text.index("echo $? >") > text.index("pytest -m vcan")


def test_a_missing_package_is_named_with_its_install_line() -> None:
    """The hint names what is missing, its Debian package and the apt-get line."""
    hint = uml.install_hint([uml.Requirement("the User-Mode Linux kernel",
                                             "/usr/bin/linux.uml", "user-mode-linux"),
                             uml.Requirement("candump", "candump", "can-utils")])
    assert ("missing the User-Mode Linux kernel (/usr/bin/linux.uml): Debian package "
            "user-mode-linux") in hint
    assert hint.splitlines()[-1] == "install with: sudo apt-get install can-utils user-mode-linux"
    assert uml.install_hint([]) == ""


def test_the_guest_environment_is_plain_with_the_venv_first() -> None:
    """PATH starts with the venv; HOME, VIRTUAL_ENV and no bytecode; extra variables win."""
    env = uml.guest_environment({"X": "1"})
    assert env["PATH"].split(":")[0].endswith("/bin")
    assert env["HOME"] == "/root"
    assert env["PYTHONDONTWRITEBYTECODE"] == "1"
    assert env["X"] == "1"
    assert "LD_PRELOAD" not in env


def test_a_guest_has_vcan_streams_its_output_and_returns_the_exit_code() -> None:
    """In the guest: vcan0 and vcan1 up, cwd the repo, /tmp its own; exit 7 comes back."""
    _need_uml()
    out = io.StringIO()
    code = uml.run_in_guest(
        ["sh", "-c", ("cat /sys/class/net/vcan0/operstate /sys/class/net/vcan1/operstate; "
                      "pwd; stat -f -c %T /tmp; echo $HOME; exit 7")],
        GUEST_TIMEOUT_S, out=out)
    lines = out.getvalue().splitlines()
    assert code == 7, out.getvalue()
    tail = lines[lines.index("unknown"):]  # vcan's operstate: it has no carrier to sense
    assert tail[:5] == ["unknown", "unknown", str(uml.REPO), "tmpfs", "/root"], lines


def test_a_hanging_guest_is_killed_with_all_its_processes() -> None:
    """A command that never ends: exit 124 after the allowance, no UML process left."""
    _need_uml()
    marker = f"asr_uml_test={uuid.uuid4().hex}"
    out = io.StringIO()
    code = uml.run_in_guest(["sleep", "600"], 0.0, out=out, extra_kernel_args=[marker],
                            boot_allowance_s=SHORT_BOOT_S)
    assert code == uml.EXIT_TIMEOUT
    assert "killed" in out.getvalue()
    assert _processes_with(marker) == []


def test_paths_a_guest_tmpfs_would_hide_are_mounted_again_from_the_host() -> None:
    """A clone under /tmp (mktemp -d), with its venv: the guest's tmpfs on /tmp must not
    hide it, so the init mounts the clone's top directory from the host at its own path."""
    assert uml.shadowed([Path("/tmp/tmp.abc/repo"), Path("/tmp/tmp.abc/repo/.venv"),
                         Path("/work/x")], "/tmp") == ["/tmp/tmp.abc"]
    assert uml.shadowed([Path("/work/x"), Path("/tmpx/y")], "/tmp") == []
    script = uml.init_script(["true"], env={}, cwd=Path("/tmp/tmp.abc/repo"),
                             result_host_dir=Path("/tmp/r"))
    tmpfs = script.index("mount -t tmpfs -o mode=1777 tmpfs /tmp")
    again = script.index("mount -t hostfs none /tmp/tmp.abc -o /tmp/tmp.abc")
    assert tmpfs < again < script.index("cd /tmp/tmp.abc/repo")


def test_a_tree_under_tmp_runs_in_a_guest() -> None:
    """The guest runs a command whose cwd lies under the host's /tmp (as a CI clone does)."""
    _need_uml()
    work = Path("/tmp") / f"asr-uml-test-{uuid.uuid4().hex[:8]}"
    work.mkdir()
    try:
        (work / "marker").write_text("seen\n", encoding="utf-8")
        out = io.StringIO()
        code = uml.run_in_guest(["sh", "-c", "test \"$(cat marker)\" = seen"], GUEST_TIMEOUT_S,
                                cwd=work, out=out)
        assert code == 0, out.getvalue()
    finally:
        (work / "marker").unlink()
        work.rmdir()
