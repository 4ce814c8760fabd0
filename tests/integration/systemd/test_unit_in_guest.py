"""deploy/asr-gateway.service under a real systemd (PID 1 of a User-Mode Linux guest).

One guest boot (``lab.uml_systemd.run_guest_checks``) runs every check in order: start
(``Type=notify``, the hardening, SCHED_FIFO or its documented fallback), the watchdog
(SIGSTOP), ``systemctl stop`` and a broken configuration. The guest writes what it saw;
each test below asserts one point of it. The capture of vcan0 (``candump -L``) is
decoded here with cantools, not with the project's codec.

Without the Debian packages (``user-mode-linux kmod iproute2 can-utils systemd``) the
tests skip and say which are missing; under CI (``CI=true``) that is a failure.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from datetime import datetime
from pathlib import Path
from typing import Any

import can
import pytest

from lab import uml_systemd
from lab.unit_scheduling import unit_scheduling, unit_settings
from tests.integration.vcan.support import decode, e2e_valid, frame_id, gateway_tx_ids

pytestmark = pytest.mark.vcan

# The whole boot; on a loaded 2-core machine it took 3-5 min, on a quiet one about 1.5.
GUEST_TIMEOUT_S = 420.0
# systemd's range for DynamicUser= (systemd.exec(5), "DynamicUser=").
DYNAMIC_UID_RANGE = range(61184, 65520)
# A ramp, not a step: commands strictly between the torque before the stop and zero.
MIN_RAMP_STEPS = 3
# Keys the guest's drop-ins may set: paths, and the documented real-time fallback.
PATH_KEYS = frozenset({"ExecStart"})
FALLBACK_KEYS = frozenset({"CPUSchedulingPolicy"})
# How systemctl status shows the service's STATUS= (gateway/service/bridge.py).
STATUS_LINE = re.compile(r'^\s*Status: "state [A-Z_]+, bus (up|down) .*, faults: [a-z_, ]+"$',
                         re.MULTILINE)
# The service's frames with an E2E profile-2 CRC (the DBC's E2EProfile).
E2E_FRAMES = ("GW_InverterCommand", "GW_TorqueFeedback", "GW_TorqueLimits")
# Sandboxing that must not have been dropped by systemd for want of kernel support.
HARDENING_WORDS = ("seccomp", "SystemCallFilter", "RestrictAddressFamilies", "DynamicUser",
                   "Capabilit", "NoNewPrivileges", "namespace")


@pytest.fixture(scope="module")
def guest(tmp_path_factory: pytest.TempPathFactory) -> uml_systemd.GuestRun:
    """Boot the guest once for the module; skip (fail under CI) where it cannot boot."""
    trouble = uml_systemd.problems()
    if trouble:
        reason = "cannot boot the systemd guest: " + "; ".join(trouble)
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI needs the systemd guest: {reason}", pytrace=False)
        pytest.skip(reason)
    run = uml_systemd.run_guest_checks(tmp_path_factory.mktemp("systemd-guest"),
                                       timeout_s=GUEST_TIMEOUT_S)
    assert not run.timed_out, (f"the guest did not finish within {GUEST_TIMEOUT_S:g} s; "
                               f"console:\n{run.console_tail()}")
    assert run.results, f"the guest wrote no results; console:\n{run.console_tail()}"
    return run


def step(guest: uml_systemd.GuestRun, name: str) -> dict[str, Any]:
    """A step's record; fail naming the step's error when it did not complete."""
    record: dict[str, Any] | None = guest.results.get(name)
    assert record is not None, (f"the guest never reached step {name!r}; errors: "
                                f"{guest.results.get('errors')}\n{guest.console_tail()}")
    assert "error" not in record, (f"step {name!r} failed in the guest: {record['error']}\n"
                                   + "\n".join(guest.results.get("errors", [])))
    return record


def capture(guest: uml_systemd.GuestRun) -> list[can.Message]:
    """The ``candump -L vcan0`` log of the whole run."""
    path = guest.results_dir / "candump.log"
    assert path.exists(), "no candump capture from the guest"
    assert path.stat().st_size > 0, "the guest's candump capture is empty"
    with can.CanutilsLogReader(str(path)) as reader:
        return list(reader)


def say(capsys: pytest.CaptureFixture[str], text: str) -> None:
    """Write ``text`` to the test's output even when output is captured."""
    with capsys.disabled():
        print(f"\n[systemd guest] {text}")


def dropin_keys(text: str) -> set[str]:
    """The ``Key=`` names a drop-in sets."""
    return {line.split("=", 1)[0].strip() for line in text.splitlines()
            if "=" in line and not line.lstrip().startswith(("#", ";"))}


def test_guest_boots_systemd_to_multi_user(guest: uml_systemd.GuestRun,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    env = step(guest, "environment")
    version = int(env["systemd_version"].split()[1])
    say(capsys, f"{env['systemd_version']}, kernel {env['kernel']}; multi-user.target "
                f"{env['multi_user_s']:.1f} s after boot; whole run {guest.wall_s:.1f} s")
    assert version >= uml_systemd.MIN_SYSTEMD_VERSION, f"systemd {version} has no systemd.run="
    assert env["multi_user_s"] > 0, "multi-user.target was never reached"
    assert guest.results["done"], "the guest's checks did not run to the end"


def test_networkd_files_bring_vcan0_up(guest: uml_systemd.GuestRun) -> None:
    net = step(guest, "networkd")
    assert net["up_by_networkd"], (
        "systemd-networkd did not bring vcan0 up from deploy/80-vcan0.netdev and "
        f"80-vcan0.network:\n{net['networkctl']}")


def test_unit_is_installed_unchanged_with_path_dropins_only(
        guest: uml_systemd.GuestRun) -> None:
    install = step(guest, "install")
    start = guest.results.get("start", {})
    assert install["unit_sha256"] == install["deploy_sha256"], \
        "the unit in /run/systemd/system differs from deploy/asr-gateway.service"
    allowed = PATH_KEYS | (FALLBACK_KEYS if start.get("fifo_refused") else frozenset())
    for name, text in install["dropins"].items():
        extra = dropin_keys(text) - allowed - {"[Service]"}
        assert not extra, f"drop-in {name} changes more than paths: {sorted(extra)}"


def test_type_notify_active_only_after_ready(guest: uml_systemd.GuestRun) -> None:
    start = step(guest, "start")
    props = start["props"]
    assert props["Type"] == "notify", f"Type={props['Type']}"
    attempt = start.get("fallback_attempt") or start["first_attempt"]
    states = [(s[0], s[1], s[2]) for s in attempt["states"]]
    running_not_ready = [s for s in states if s[0] == "activating" and s[1] == "start" and s[2]]
    assert running_not_ready, (
        f"the unit was never seen activating with its process running: {states}; a "
        "Type=notify unit stays activating until READY=1")
    assert states[-1][:2] == ("active", "running"), f"the start ended in {states[-1]}"
    # READY=1 follows the first frame the service sent: the unit cannot be active before.
    tx = gateway_tx_ids()
    first = next((m.timestamp for m in capture(guest)
                  if m.arbitration_id in tx and m.timestamp >= start["exec_start_s"]), None)
    assert first is not None, "the service sent nothing on vcan0 before it became active"
    assert first <= start["active_enter_s"], (
        f"the unit became active {first - start['active_enter_s']:.3f} s before the "
        "service's first frame: activation did not wait for READY=1")


def test_systemctl_status_shows_status_text(guest: uml_systemd.GuestRun) -> None:
    start = step(guest, "start")
    status = start["status_normal"]
    assert status.startswith("state NORMAL"), f"STATUS= {status!r}"
    assert "bus up" in status, f"STATUS= {status!r} does not report the bus up"
    assert "vcan0" in status, f"STATUS= {status!r} does not name vcan0"
    # The state changes faster than systemctl status runs in the guest (partner frames
    # come in bursts there): what must show is a STATUS= line of the service's form.
    shown = STATUS_LINE.search(start["systemctl_status"])
    assert shown is not None, (
        f"systemctl status shows no STATUS= text of the service:\n{start['systemctl_status']}")


def test_hardening_lets_the_service_use_socketcan(guest: uml_systemd.GuestRun) -> None:
    start = step(guest, "start")
    proc = start["proc_status"]
    uids = {int(v) for v in proc["Uid"].split()}
    assert len(uids) == 1, f"real, effective, saved and fs uid differ: {proc['Uid']}"
    uid = uids.pop()
    assert uid in DYNAMIC_UID_RANGE, f"uid {uid} is not a DynamicUser= uid"
    for cap in ("CapInh", "CapPrm", "CapEff", "CapBnd", "CapAmb"):
        assert int(proc[cap], 16) == 0, f"{cap} = {proc[cap]}: the unit grants no capability"
    assert proc["NoNewPrivs"] == "1", "NoNewPrivileges=yes does not hold"
    assert proc["Seccomp"] == "2", (f"Seccomp = {proc['Seccomp']}: no system call filter "
                                    "(SystemCallFilter=, RestrictAddressFamilies=)")
    dropped = [line for line in start["unit_warnings"]
               if any(w in line for w in HARDENING_WORDS)]
    assert not dropped, f"systemd dropped part of the sandbox: {dropped}"
    # Counted up to NORMAL (the watchdog's restart later starts the alive counters anew).
    # A counter gap is a frame the loaded one-CPU guest lost between the two sockets;
    # every other kind would be a frame the service got wrong.
    peer = start["peer"]
    assert peer["inverter_commands"] > 0, "the partners received no GW_InverterCommand"
    wrong = {k: n for k, n in peer["error_kinds"].items() if k != "COUNTER"}
    assert not wrong, f"frames failing CRC, DLC or range: {wrong}: {peer['errors']}"
    protected = {frame_id(n) for n in E2E_FRAMES}
    sent = [m for m in capture(guest) if m.arbitration_id in protected]
    assert sent, "candump captured none of the service's frames"
    db_name = {frame_id(n): n for n in E2E_FRAMES}
    bad = [m for m in sent if not e2e_valid(db_name[m.arbitration_id], bytes(m.data))]
    assert not bad, f"{len(bad)} of {len(sent)} captured frames fail the E2E CRC: {bad[:3]}"


def test_scheduling_is_fifo_or_the_documented_fallback(
        guest: uml_systemd.GuestRun, capsys: pytest.CaptureFixture[str]) -> None:
    start = step(guest, "start")
    unit = unit_scheduling()
    got = start["scheduling"]
    if start["fifo_refused"]:
        say(capsys, "SCHED_FIFO was not granted in the guest (214/SETSCHEDULER: its kernel "
                    "has CONFIG_RT_GROUP_SCHED); ran with the documented fallback, a drop-in "
                    f"emptying CPUSchedulingPolicy=, so Nice={unit.nice} applies. systemd: "
                    f"{start['reason_lines'][:1]}")
        assert any("SETSCHEDULER" in line for line in start["reason_lines"]), \
            f"the first start failed for another reason: {start['first_attempt']['final']}"
        assert got == {"policy": "SCHED_OTHER", "priority": 0, "nice": unit.nice}, \
            f"fallback scheduling {got}, expected SCHED_OTHER with nice {unit.nice}"
    else:
        say(capsys, f"SCHED_FIFO {got['priority']} granted in the guest")
        assert unit.policy == "fifo"
        assert (got["policy"], got["priority"]) == ("SCHED_FIFO", unit.priority), \
            f"scheduling {got}, expected SCHED_FIFO {unit.priority}"


def test_watchdog_kills_a_stopped_loop_and_restarts(
        guest: uml_systemd.GuestRun, capsys: pytest.CaptureFixture[str]) -> None:
    wd = step(guest, "watchdog")
    limit_us = wd["watchdog_s"] * 1e6
    lines = wd["systemd_lines"]
    timeout = next((t for t, text in lines if "Watchdog timeout" in text), None)
    say(capsys, f"SIGSTOP -> watchdog timeout "
                f"{(timeout - wd['stop_mono_us']) / 1e6 if timeout else float('nan'):.2f} s, "
                f"-> active again {(wd['active_again_mono_us'] - wd['stop_mono_us']) / 1e6:.2f}"
                f" s (WatchdogSec={wd['watchdog_s']:g} s)")
    assert wd["pings_advanced"], "WATCHDOG=1 pings did not reach systemd while it ran"
    assert wd["last_ping_mono_us"] <= wd["stop_mono_us"], \
        "systemd recorded a ping after the service was stopped"
    assert wd["stop_mono_us"] - wd["last_ping_mono_us"] <= limit_us, \
        "the last ping before SIGSTOP was already older than WatchdogSec"
    assert timeout is not None, f"systemd logged no watchdog timeout: {lines}"
    assert timeout >= wd["last_ping_mono_us"] + limit_us, \
        "the service was killed before WatchdogSec had passed since its last ping"
    assert any("Failed with result 'watchdog'" in text for _, text in lines), lines
    assert any("Scheduled restart job" in text for _, text in lines), \
        f"systemd did not restart the unit: {lines}"
    assert wd["pid_after"] != wd["pid_before"], "the same process is still the main one"
    assert wd["restarts_after"] == wd["restarts_before"] + 1, \
        f"NRestarts {wd['restarts_before']} -> {wd['restarts_after']}"
    assert wd["status_normal"].startswith("state NORMAL"), wd["status_normal"]


def test_systemctl_stop_ramps_down_sends_safe_command_exits_0(
        guest: uml_systemd.GuestRun) -> None:
    stop = step(guest, "stop")
    props = stop["props"]
    # Result=success alone would also cover a death by SIGTERM (systemd counts it clean).
    assert stop["exit_lines"], "systemd logged no exit of the main process"
    assert all("code=exited, status=0/SUCCESS" in line for line in stop["exit_lines"]), \
        f"the service did not exit 0: {stop['exit_lines']}"
    assert (props["ActiveState"], props["Result"]) == ("inactive", "success"), props
    events = {e["event"]: e for e in stop["events"]}
    assert events.get("gateway.stopping", {}).get("reason") == "SIGTERM", \
        f"no gateway.stopping for SIGTERM in the journal: {sorted(events)}"
    assert events.get("gateway.stopped", {}).get("safe") is True, \
        f"gateway.stopped: {events.get('gateway.stopped')}"
    # The ramp starts when the service handled SIGTERM (its gateway.stopping line).
    stopping = datetime.fromisoformat(events["gateway.stopping"]["timestamp"]).timestamp()
    command_id = frame_id("GW_InverterCommand")
    commands = decode(capture(guest), [command_id])
    before = [c for c in commands if c.t_s < stopping]
    after = [c for c in commands if c.t_s >= stopping]
    assert before, "no GW_InverterCommand before the stop in the capture"
    assert after, "no GW_InverterCommand after the stop in the capture"
    start_nm = before[-1].signals["TorqueCommand"]
    assert start_nm > 0, f"no torque to ramp down before the stop ({start_nm} Nm)"
    torques = [c.signals["TorqueCommand"] for c in after]
    rises = [(a, b) for a, b in itertools.pairwise(torques) if b > a]
    assert not rises, f"the command rose during the ramp-down: {rises[:5]}"
    steps = {t for t in torques if 0 < t < start_nm}
    assert len(steps) >= MIN_RAMP_STEPS, \
        f"{start_nm} Nm to 0 in {len(steps)} intermediate commands: a step, not a ramp"
    final = commands[-1]
    assert final.signals["TorqueCommand"] == 0, f"final command {final.signals}"
    assert final.signals["InverterEnable"] == 0, \
        f"the final command leaves the power stage enabled: {final.signals}"
    assert e2e_valid("GW_InverterCommand", final.data), "the final command fails E2E"


def test_bad_config_exits_2_without_restart_loop(guest: uml_systemd.GuestRun) -> None:
    bad = step(guest, "bad_config")
    props = bad["props"]
    assert bad["start_rc"] != 0, "systemctl start of a broken configuration succeeded"
    assert props["ExecMainStatus"] == str(uml_systemd.EXIT_CONFIG), \
        f"exit status {props['ExecMainStatus']}, not {uml_systemd.EXIT_CONFIG}"
    assert (props["ActiveState"], props["Result"]) == ("failed", "exit-code"), props
    restarts = [s for s in bad["states"] if "auto-restart" in s]
    assert not restarts, f"systemd scheduled a restart: {bad['states']}"
    scheduled = [t for t in bad["systemd_lines"] if "Scheduled restart job" in t]
    assert not scheduled, f"restarted within {bad['watched_s']:g} s: {scheduled}"
    starts = [t for t in bad["systemd_lines"] if t.startswith("Starting ")]
    assert len(starts) == 1, f"{len(starts)} start attempts: {bad['systemd_lines']}"
    assert any("bitrate_bps" in line for line in bad["service_lines"]), \
        f"the service did not name the bad field: {bad['service_lines']}"


def test_journal_holds_json_log_lines(guest: uml_systemd.GuestRun) -> None:
    step(guest, "journal")
    cat = guest.text("journal_cat.txt").splitlines()
    objects = [json.loads(line) for line in cat if line.startswith("{")]
    assert objects, "journalctl -u asr-gateway -o cat holds no JSON line"
    for obj in objects:
        missing = {"event", "level", "timestamp"} - set(obj)
        assert not missing, f"log line without {sorted(missing)}: {obj}"
    events = {obj["event"] for obj in objects}
    for name in ("gateway.started", "gateway.ready", "gateway.stopping", "gateway.stopped"):
        assert name in events, f"{name} is not in the journal ({sorted(events)})"
    # Everything the service itself wrote is JSON, except the refused configuration's
    # message on stderr (plain text, as `check-config` prints it).
    bad_pid = str(guest.results.get("journal_bad_pid"))
    entries = [json.loads(line) for line in guest.text("journal.json").splitlines() if line]
    own = [uml_systemd.message(e) for e in entries
           if str(e.get("_PID")) not in ("1", bad_pid) and e.get("_TRANSPORT") == "stdout"]
    assert own, "no service output in the journal"
    not_json = [text for text in own if not _is_json_object(text)]
    assert not not_json, f"service output that is not a JSON line: {not_json[:5]}"


def _is_json_object(text: str) -> bool:
    try:
        return isinstance(json.loads(text), dict)
    except json.JSONDecodeError:
        return False


def test_unit_settings_checked_here_are_the_units() -> None:
    """The guest's expectations come from deploy/asr-gateway.service itself."""
    settings = {k: v for s, k, v in unit_settings(uml_systemd.UNIT_FILE) if s == "Service"}
    assert settings["Type"] == "notify"
    assert settings["RestartPreventExitStatus"] == str(uml_systemd.EXIT_CONFIG)
    assert Path(settings["ExecStart"].split()[0]).is_relative_to(uml_systemd.OPT_ROOT)
