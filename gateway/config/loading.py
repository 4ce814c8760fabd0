"""Reading TOML files safely, and the gateway configuration from one.

A wrong path (a device, a FIFO, a disk image, a log) is refused before it is read or
after at most :data:`MAX_CONFIG_FILE_BYTES`; text that is not UTF-8, TOML syntax errors
and data nested deeper than any field each get one line that says where.
"""

from __future__ import annotations

import errno
import os
import stat
import sys
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from gateway.config.errors import ConfigError, describe_errors, field_path, shown
from gateway.config.models import GatewayConfig

# Largest configuration file read, bytes: the example with every option is about 8 kB and
# a map of a thousand rows about 100 kB. Reading stops here, so a wrong path (/dev/zero,
# a log, a disk image) cannot fill the memory.
MAX_CONFIG_FILE_BYTES = 1024 * 1024
# Deepest nesting of tables and arrays read, levels: the deepest field
# (speed_torque_map.points[i].speed_rpm) is inside 4. Deeper data is never valid, and the
# bound keeps validation and the error message away from the interpreter's recursion limit.
MAX_NESTING_LEVELS = 8
# TOML integers are 64-bit signed (TOML 1.0); tomllib reads any size, and a number of
# thousands of digits cannot even be printed in the error message.
TOML_INT_MIN = -(2**63)
TOML_INT_MAX = 2**63 - 1


def _structure_problem(data: dict[str, Any]) -> str | None:
    """Find the first value nested too deep, or integer outside TOML's range (a problem line)."""
    # Iterative on purpose: a recursive walk would hit the recursion limit it guards.
    todo: list[tuple[tuple[int | str, ...], object]] = [((), data)]
    while todo:
        loc, value = todo.pop()
        children: list[tuple[int | str, object]]
        if isinstance(value, dict):
            children = list(value.items())
        elif isinstance(value, list):
            children = list(enumerate(value))
        else:
            if (isinstance(value, int) and not isinstance(value, bool)
                    and not TOML_INT_MIN <= value <= TOML_INT_MAX):
                return (f"{field_path(loc)} = (an integer of {value.bit_length()} bits): "
                        "outside the 64-bit range of TOML integers")
            continue
        if len(loc) >= MAX_NESTING_LEVELS:
            return (f"{field_path(loc)} = {shown(value)}: tables and arrays nested more "
                    f"than {MAX_NESTING_LEVELS} levels deep (no field is deeper than 4)")
        todo.extend(((*loc, key), child) for key, child in reversed(children))
    return None


def parse_config(data: dict[str, Any], path: Path) -> GatewayConfig:
    """Validate already-parsed TOML data; raise :class:`ConfigError` naming each bad field."""
    problem = _structure_problem(data)
    if problem is not None:
        raise ConfigError(path, [problem])
    try:
        return GatewayConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(path, describe_errors(exc.errors(), GatewayConfig)) from None


def _os_reason(exc: OSError | ValueError) -> str:
    if isinstance(exc, ValueError):  # os.stat's answer to a NUL in the path
        return "the path contains a NUL character"
    if exc.errno == errno.ELOOP:
        return "too many levels of symbolic links (a symlink loop?)"
    return (exc.strerror or str(exc)).lower()


def _not_regular(mode: int) -> str | None:
    """Say what a non-regular file is, for the message; None for a regular file."""
    if stat.S_ISREG(mode):
        return None
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
             (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
             (stat.S_ISSOCK, "a socket"))
    kind = next((name for test, name in kinds if test(mode)), "a special file")
    return f"not a regular file but {kind}"


def _too_big(size: str) -> str:
    return (f"the file is {size} bytes, above the {MAX_CONFIG_FILE_BYTES} bytes a "
            "configuration file may have (is this the right file?)")


def _read_bounded(path: Path) -> bytes:
    """Read the regular file at ``path``: at most MAX_CONFIG_FILE_BYTES bytes."""
    try:
        # Checked before opening: opening some devices acts (a tape rewinds, a watchdog arms).
        kind = _not_regular(path.stat().st_mode)
        if kind is not None:
            raise ConfigError(path, [kind])
        # Non-blocking: if a FIFO took the file's place since the check, open() returns at
        # once instead of waiting for a writer, and fstat() below refuses it.
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY | os.O_CLOEXEC)
    except FileNotFoundError:
        raise ConfigError(path, ["file not found"]) from None
    except (OSError, ValueError) as exc:
        raise ConfigError(path, [f"cannot read file: {_os_reason(exc)}"]) from None
    try:
        st = os.fstat(fd)
        kind = _not_regular(st.st_mode)
        if kind is not None:
            raise ConfigError(path, [kind])
        if st.st_size > MAX_CONFIG_FILE_BYTES:
            raise ConfigError(path, [_too_big(str(st.st_size))])
        chunks: list[bytes] = []
        total = 0
        # The size may be wrong (a file growing, /proc): reading stops one byte past the bound.
        while total <= MAX_CONFIG_FILE_BYTES:
            chunk = os.read(fd, MAX_CONFIG_FILE_BYTES + 1 - total)
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise ConfigError(path, [f"cannot read file: {_os_reason(exc)}"]) from None
    finally:
        os.close(fd)
    if total > MAX_CONFIG_FILE_BYTES:
        raise ConfigError(path, [_too_big(f"more than {MAX_CONFIG_FILE_BYTES}")])
    return b"".join(chunks)


def _decode(raw: bytes, path: Path) -> str:
    """Decode the file as UTF-8; a BOM or bytes that are not UTF-8 are refused with their place."""
    if raw.startswith(b"\xef\xbb\xbf"):
        raise ConfigError(path, [("the file starts with a byte order mark (BOM), which "
                                  "TOML does not allow: save it as UTF-8 without BOM")])
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        column = exc.start - (raw.rfind(b"\n", 0, exc.start) + 1) + 1
        hint = " (UTF-16?)" if raw[:2] in {b"\xff\xfe", b"\xfe\xff"} else ""
        raise ConfigError(path, [(
            f"not UTF-8 text{hint}: byte 0x{raw[exc.start]:02x} at line {line}, byte "
            f"{column} (a TOML file is UTF-8)")]) from None


def read_toml(path: Path, kind: str = "config") -> dict[str, Any]:
    """Read a TOML file into its data, or raise :class:`ConfigError` naming the problem.

    Refused: a missing or unreadable file, anything that is not a regular file, a file
    above MAX_CONFIG_FILE_BYTES, text that is not UTF-8, a TOML syntax error (with its
    line and column) and numbers or nesting no TOML field can have. ``kind`` names the
    file's role in the message.
    """
    try:
        text = _decode(_read_bounded(path), path)
    except ConfigError as exc:
        raise ConfigError(path, exc.problems, kind) from None
    return parse_toml(text, path, kind)


def parse_toml(text: str, origin: Path | str, kind: str = "config") -> dict[str, Any]:
    """Parse TOML text; raise :class:`ConfigError` with one line that says what is wrong."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(origin, [f"TOML syntax error: {exc}"], kind) from None
    except RecursionError:
        # tomllib parses arrays and inline tables recursively.
        raise ConfigError(origin, [(
            "cannot read the TOML: arrays or inline tables nested too deep (no field is "
            f"deeper than 4 levels, more than {MAX_NESTING_LEVELS} are refused)")], kind) from None
    except ValueError:
        # int() refuses more than sys.get_int_max_str_digits() decimal digits.
        raise ConfigError(origin, [(
            f"cannot read the TOML: a number of more than {sys.get_int_max_str_digits()} "
            "digits (TOML integers are 64-bit)")], kind) from None
    return data


def load_config(path: Path) -> GatewayConfig:
    """Load and validate a TOML configuration file.

    Raises :class:`ConfigError` for every problem :func:`read_toml` refuses, data nested
    deeper than any field, and every invalid field.
    """
    return parse_config(read_toml(path), path)
