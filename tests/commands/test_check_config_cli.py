"""``asr-gateway check-config`` run as the installed console script."""

from __future__ import annotations

import os
import resource
import shutil
import socket
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from gateway import cli
from gateway.config.reference import field_docs

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "gateway.toml"
ROWS_WITH_NEGATIVE_TORQUE = (
    "[[speed_torque_map.points]]\nspeed_rpm = 0\nmotoring_torque_nm = -1\nregen_torque_nm = 1\n"
    "[[speed_torque_map.points]]\nspeed_rpm = 10\nmotoring_torque_nm = 1\nregen_torque_nm = 1\n"
)


def _script() -> list[str]:
    """The console script next to this interpreter, else on PATH, else the module."""
    beside = Path(sys.executable).with_name("asr-gateway")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("asr-gateway")
    return [found] if found else [sys.executable, "-m", "gateway.cli"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_script(), "check-config", *args], capture_output=True, text=True,
                          timeout=60, check=False)


def test_example_file_is_ok() -> None:
    """The shipped example validates: exit 0, 'OK' and a summary on stdout."""
    done = _run(str(EXAMPLE))
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == f"{EXAMPLE}: OK"
    assert "udp_loopback channel 239.74.163.2 port 43113" in done.stdout
    assert "11 rows, 0..12000 rpm" in done.stdout
    assert "ysc:        esp" in done.stdout


def test_a_generic_mode_file_is_checked_with_its_gain_table(tmp_path: Path) -> None:
    """Generic yaw control: the table is read, its hash checked and summarised."""
    shutil.copy(EXAMPLE.with_name("ysc-gains.json"), tmp_path / "gains.json")
    config = tmp_path / "gateway.toml"
    config.write_text('[ysc]\nmode = "generic"\ngain_table_file = "gains.json"\n',
                      encoding="utf-8")
    done = _run(str(config))
    assert done.returncode == 0, done.stderr
    assert "generic, gain table gains.json (17 rows, 5..45 m/s, hash " in done.stdout
    (tmp_path / "gains.json").unlink()
    missing = _run(str(config))
    assert missing.returncode == 2
    assert "ysc.gain_table_file = 'gains.json': cannot read" in missing.stderr


@pytest.mark.parametrize(("text", "expected"), [
    (ROWS_WITH_NEGATIVE_TORQUE,
     "speed_torque_map.points[0].motoring_torque_nm = -1: Input should be greater than or equal"),
    ('[adaptation]\nmode = "fast"\n',
     "adaptation.mode = 'fast': Input should be 'mimic' or 'direct'"),
    ("[can]\nport = 43113\n[can]\n", "TOML syntax error: Cannot declare ('can',) twice (at line 3"),
    ("[speed_torque_map]\nregen_fade_end_rpm = 900.0\n",
     "speed_torque_map.regen_fade_end_rpm = 900.0: must not exceed regen_fade_start_rpm"),
    ("[motor]\nback_emf_v_s_per_rad = 0.26\n",
     ("motor.back_emf_v_s_per_rad = 0.26: breaks the power balance with "
      "torque_constant_nm_per_a = 0.65")),
    ("[motor]\ndc_voltage_min_v = 250.0\n",
     ("speed_torque_map.points[3].motoring_torque_nm = 260.0: motoring 260 Nm at 3083.8 rpm "
      "(interpolated between rows 3 and 4) is out of the motor's reach")),
], ids=["negative torque", "bad mode", "syntax error", "fade order", "power balance",
        "map out of reach"])
def test_broken_file_exits_2_with_a_one_screen_message(
        tmp_path: Path, text: str, expected: str) -> None:
    """A broken file: exit 2, file and field named on stderr, no traceback, nothing on stdout."""
    path = tmp_path / "broken.toml"
    path.write_text(text, encoding="utf-8")
    done = _run(str(path))
    assert done.returncode == 2
    assert done.stdout == ""
    lines = done.stderr.splitlines()
    assert lines[0] == f"config error in {path}:"
    assert expected in lines[1]
    assert "Traceback" not in done.stderr
    assert len(lines) < 25


def test_missing_file_exits_2(tmp_path: Path) -> None:
    """A file that does not exist: exit 2 and 'file not found', no traceback."""
    done = _run(str(tmp_path / "absent.toml"))
    assert done.returncode == 2
    assert done.stderr.splitlines() == [f"config error in {tmp_path / 'absent.toml'}:",
                                        "  file not found"]


def test_no_file_exits_2() -> None:
    """check-config without a file says what is missing and exits 2."""
    done = _run()
    assert done.returncode == 2
    assert "give a FILE" in done.stderr


def test_reference_lists_every_field() -> None:
    """--reference prints a Markdown table with one row for every configuration field."""
    done = _run("--reference")
    assert done.returncode == 0, done.stderr
    rows = [line for line in done.stdout.splitlines() if line.startswith("| `")]
    assert [row.split("`")[1] for row in rows] == [d.path for d in field_docs()]
    assert "| `can.port` | integer | - | 43113 | >= 1024, <= 65535 |" in done.stdout
    assert "| `speed_torque_map.points[].speed_rpm` | float | rpm | required |" in done.stdout


# --- hostile and malformed files: one clear line and exit 2, from both commands ----------

def _text(content: str | bytes, name: str = "gateway.toml") -> Callable[[Path], Path]:
    def make(tmp_path: Path) -> Path:
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content, encoding="utf-8")
        return path
    return make


def _directory(tmp_path: Path) -> Path:
    return tmp_path


def _symlink_loop(tmp_path: Path) -> Path:
    (tmp_path / "a.toml").symlink_to(tmp_path / "b.toml")
    (tmp_path / "b.toml").symlink_to(tmp_path / "a.toml")
    return tmp_path / "a.toml"


def _dangling_symlink(tmp_path: Path) -> Path:
    (tmp_path / "gateway.toml").symlink_to(tmp_path / "moved-away.toml")
    return tmp_path / "gateway.toml"


def _socket(tmp_path: Path) -> Path:
    path = tmp_path / "gw.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.bind(str(path))  # the socket file stays after close
    return path


def _null_device(_tmp_path: Path) -> Path:
    return Path("/dev/null")


def _file_in_a_file(tmp_path: Path) -> Path:
    (tmp_path / "gateway.toml").write_text("", encoding="utf-8")
    return tmp_path / "gateway.toml" / "gateway.toml"


_ROW = ("[[speed_torque_map.points]]\nspeed_rpm = {}\nmotoring_torque_nm = 100\n"
        "regen_torque_nm = 50\n")
# Arbitrary bytes as a fuzzer or a wrong path would give them (fixed for reproducibility).
_GARBAGE = bytes((i * 97 + 13) % 256 for i in range(512))

# (case, file, text the problem line contains)
HOSTILE: list[tuple[str, Callable[[Path], Path], str]] = [
    ("reference above the signal", _text('[adaptation]\nreference = "fixed"\n'
                                         "fixed_reference_torque_nm = 5000\n"),
     "adaptation.fixed_reference_torque_nm = 5000: above the 1000 Nm maximum"),
    ("reference below the floor", _text('[adaptation]\nreference = "fixed"\n'
                                        "fixed_reference_torque_nm = 0.1\n"),
     "adaptation.fixed_reference_torque_nm = 0.1: below the 10 Nm floor"),
    ("reference off the grid", _text("[adaptation]\nfixed_reference_torque_nm = 100.2\n"),
     "= 100.2: not on the 0.5 Nm grid (the gateway would advertise 100 Nm instead)"),
    ("reference inf", _text("[adaptation]\nfixed_reference_torque_nm = inf\n"),
     "adaptation.fixed_reference_torque_nm = inf: Input should be a finite number"),
    ("array nested 3,000 deep", _text("x = " + "[" * 3000 + "]" * 3000 + "\n"),
     "cannot read the TOML: arrays or inline tables nested too deep"),
    ("inline tables nested 3,000 deep", _text("x = " + "{a = " * 3000 + "1" + "}" * 3000),
     "cannot read the TOML: arrays or inline tables nested too deep"),
    ("array nested 50 deep", _text("x = " + "[" * 50 + "]" * 50 + "\n"),
     "x[0][0][0][0][0][0][0] = [[[[...]]]]: tables and arrays nested more than 8 levels"),
    ("dotted key 3,000 deep", _text(".".join(["k"] * 3000) + " = 1\n"),
     "k.k.k.k.k.k.k.k = {'k': {'k': {'k': {...}}}}: tables and arrays nested more than 8"),
    ("key with a newline", _text('"can\\nport" = 1\n'),
     '"can\\nport" = 1: unknown field (not part of the configuration)'),
    ("key with a terminal escape", _text('"\\u001b]0;owned\\u0007" = 1\n'),
     '"\\u001B]0;owned\\u0007" = 1: unknown field'),
    ("key with a bidi override", _text('[motor]\n"peak\\u202epower" = 1\n'),
     'motor."peak\\u202Epower" = 1: unknown field'),
    ("string value with a newline", _text('[mqtt]\nhost = "a\\nb"\ntopic_prefix = "x\\n#"\n'),
     "mqtt.topic_prefix = 'x\\n#': must not contain the MQTT wildcards"),
    ("K_t times peak current overflows", _text(
        "[motor]\ntorque_constant_nm_per_a = 1e308\nback_emf_v_s_per_rad = 6.666666666666667e307\n"
        "peak_current_a = 1e308\n"),
     "motor.peak_current_a = 1e+308: with torque_constant_nm_per_a = 1e+308 it gives inf Nm"),
    ("binary garbage", _text(_GARBAGE), "not UTF-8 text: byte 0x"),
    ("NUL byte in UTF-8 text", _text(b'[mqtt]\nhost = "a\x00"\n'),
     "TOML syntax error: Illegal character '\\x00' (at line 2, column 10)"),
    ("invalid UTF-8 in a value", _text(b'[can]\nchannel = "\xc3\x28"\n'),
     "not UTF-8 text: byte 0xc3 at line 2, byte 12"),
    ("UTF-8 byte order mark", _text(b"\xef\xbb\xbf[can]\n"),
     "the file starts with a byte order mark (BOM)"),
    ("UTF-16 file", _text("[can]\nport = 43113\n".encode("utf-16")),
     "not UTF-8 text (UTF-16?): byte 0xff at line 1, byte 1"),
    ("integer of 5,000 digits", _text("[can]\nport = " + "7" * 5000 + "\n"),
     "cannot read the TOML: a number of more than 4300 digits"),
    ("binary integer of 20,000 bits", _text("[can]\nport = 0b" + "1" * 20000 + "\n"),
     "can.port = (an integer of 20000 bits): outside the 64-bit range of TOML integers"),
    ("integer above 64 bits", _text("[supervision]\nerror_bound = 9223372036854775808\n"),
     "supervision.error_bound = (an integer of 64 bits): outside the 64-bit range"),
    ("largest 64-bit integer", _text("[supervision]\nerror_bound = 9223372036854775807\n"),
     "supervision.error_bound = 9223372036854775807: Input should be less than or equal to 100"),
    ("float too large for a number", _text("[motor]\npeak_power_kw = 1e999\n"),
     "motor.peak_power_kw = inf: Input should be a finite number"),
    ("NaN literal", _text("[monitor]\ntolerance_nm = nan\n"),
     "monitor.tolerance_nm = nan: Input should be a finite number"),
    ("negative infinity", _text("[speed_torque_map]\nregen_fade_start_rpm = -inf\n"),
     "speed_torque_map.regen_fade_start_rpm = -inf: Input should be a finite number"),
    ("duplicate table", _text("[motor]\npeak_power_kw = 100\n[motor]\nrated_current_a = 1\n"),
     "TOML syntax error: Cannot declare ('motor',) twice (at line 3, column 7)"),
    ("duplicate key", _text("[can]\nport = 43113\nport = 43114\n"),
     "TOML syntax error: Cannot overwrite a value (at line 3, column 13)"),
    ("table given as a string", _text('monitor = "strict"\n'),
     "monitor = 'strict': should be a table (got a string)"),
    ("table given as an array of tables", _text("[[motor]]\npeak_power_kw = 100\n"),
     "motor = [{'peak_power_kw': 100}]: should be a table (got an array)"),
    ("number given as a boolean", _text("[can]\nport = true\n"),
     "can.port = True: Input should be a valid integer (got a boolean)"),
    ("number given as a date", _text("[can]\nport = 1979-05-27\n"),
     "can.port = datetime.date(1979, 5, 27): Input should be a valid integer (got a date)"),
    ("number given as an inline table", _text("[can]\nport = {value = 1}\n"),
     "can.port = {'value': 1}: Input should be a valid integer (got a table)"),
    ("empty map", _text("[speed_torque_map]\npoints = []\n"),
     "speed_torque_map.points = []: the table needs at least 2 rows, got 0"),
    ("map row not a table", _text("[speed_torque_map]\npoints = [[0, 100, 50]]\n"),
     "speed_torque_map.points[0] = [0, 100, 50]: should be a table (got an array)"),
    ("map at an impossible speed", _text(_ROW.format(0) + _ROW.format("1.7e308")),
     "speed_torque_map.points[1].motoring_torque_nm = 100.0: 100 Nm at 1.7e+308 rpm is inf kW"),
    ("key of 100,000 characters", _text("q" * 100_000 + " = 1\n"),
     "q" * 57 + "... = 1: unknown field"),
    ("CR without LF", _text(b"[can]\rport = 43113\r"),
     "TOML syntax error: Expected newline or end of document after a statement"),
    ("file above the size bound", _text(b"#" * (2 * 1024 * 1024) + b"\n"),
     "the file is 2097153 bytes, above the 1048576 bytes a configuration file may have"),
    ("directory", _directory, "not a regular file but a directory"),
    ("character device", _null_device, "not a regular file but a character device"),
    ("socket", _socket, "not a regular file but a socket"),
    ("symlink loop", _symlink_loop,
     "cannot read file: too many levels of symbolic links (a symlink loop?)"),
    ("dangling symlink", _dangling_symlink, "file not found"),
    ("path through a file", _file_in_a_file, "cannot read file: not a directory"),
    ("newline in the file name", _text("cann = 1\n", name="gate\nway.toml"),
     "cann = 1: unknown field (not part of the configuration); did you mean 'can'?"),
]


def _must_not_serve(*_args: object) -> int:
    raise AssertionError("run accepted the configuration and went on to serve")


@pytest.mark.parametrize("command", ["check-config", "run"])
@pytest.mark.parametrize(("make", "expected"), [c[1:] for c in HOSTILE],
                         ids=[c[0] for c in HOSTILE])
def test_hostile_file_gives_one_line_and_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch,
        command: str, make: Callable[[Path], Path], expected: str) -> None:
    """check-config FILE and run --config FILE refuse it alike: exit 2, nothing on stdout,
    the file on the first line and the field, value and reason on the second, every line
    printable, no traceback."""
    monkeypatch.setattr("gateway.service.runner.serve", _must_not_serve)
    path = make(tmp_path)
    argv = ["check-config", str(path)] if command == "check-config" else [
        "run", "--config", str(path)]
    assert cli.main(argv) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert lines[0] == "config error in " + str(path).replace("\n", "\\n") + ":"
    assert len(lines) == 2, lines
    assert expected in lines[1]
    assert all(line.isprintable() for line in lines)


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _limit_memory() -> None:
    # Code that reads /dev/zero to the end dies of MemoryError instead of filling the host.
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))


@pytest.mark.parametrize(("argv", "make"), [
    (["check-config"], lambda tmp: _fifo(tmp / "fifo.toml")),
    (["run", "--config"], lambda _tmp: Path("/dev/zero")),
], ids=["check-config FIFO", "run /dev/zero"])
def test_special_files_are_refused_by_the_installed_command(
        tmp_path: Path, argv: list[str], make: Callable[[Path], Path]) -> None:
    """As a process: a FIFO does not hang, /dev/zero does not fill the memory; exit 2."""
    path = make(tmp_path)
    done = subprocess.run([*_script(), *argv, str(path)], capture_output=True, text=True,
                          timeout=60, check=False, preexec_fn=_limit_memory)
    assert done.returncode == 2, done.stderr
    assert done.stdout == ""
    assert done.stderr.splitlines() == [f"config error in {path}:", "  not a regular file but "
                                        + ("a FIFO (named pipe)" if "fifo" in path.name
                                           else "a character device")]
