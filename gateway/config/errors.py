"""Errors of the TOML files the gateway reads: one message per file, one line per problem.

Shared by the gateway configuration and the vehicle parameter files: the file, the field
path, the bad value (shortened, printable) and the reason, with spelling suggestions for
unknown fields.
"""

from __future__ import annotations

import difflib
import math
import re
import reprlib
import typing
from pathlib import Path
from typing import Any

from pydantic import BaseModel

# At most this many problems are listed: the message must fit on one screen.
MAX_PROBLEMS_SHOWN = 20
# A bad value is shown up to this many characters (a whole table would fill the screen).
MAX_VALUE_CHARS = 60


class FieldCheckError(ValueError):
    """A cross-field check failed at ``field`` (relative to the model) with ``value``."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")



class ConfigError(Exception):
    """A TOML file that cannot be used; the message is meant for the user.

    ``kind`` names the file's role in the first line ("config error in ...", "vehicle
    parameter error in ..."); ``path`` is the file (or the resource it was read from).
    """

    def __init__(self, path: Path | str, problems: list[str], kind: str = "config") -> None:
        self.path = path
        self.kind = kind
        # A newline or terminal escape from the file (a key, a parser message) would split
        # a problem over lines or rewrite the screen: each problem is one printable line.
        self.problems = [printable(p) for p in problems]
        super().__init__(self.render())

    def render(self) -> str:
        """One screen of text: the file and each problem on its own line."""
        lines = [f"{self.kind} error in {printable(str(self.path))}:"]
        lines.extend(f"  {p}" for p in self.problems[:MAX_PROBLEMS_SHOWN])
        if len(self.problems) > MAX_PROBLEMS_SHOWN:
            lines.append(f"  ... and {len(self.problems) - MAX_PROBLEMS_SHOWN} more")
        return "\n".join(lines)


# TOML's short escapes; every other unprintable character is written as \uXXXX.
_SHORT_ESCAPES = {"\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _escaped(char: str) -> str:
    code = ord(char)
    return _SHORT_ESCAPES.get(char) or (f"\\u{code:04X}" if code <= 0xFFFF
                                        else f"\\U{code:08X}")


def printable(text: str) -> str:
    """``text`` with every unprintable character (controls, line and bidi marks) escaped."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else _escaped(c) for c in text)


def _key(name: str) -> str:
    """Write a key as TOML does: bare when it can be, else quoted with escapes; shortened."""
    short = name if len(name) <= MAX_VALUE_CHARS else name[: MAX_VALUE_CHARS - 3]
    if _BARE_KEY.fullmatch(short):
        text = short
    else:
        text = '"' + "".join(
            "\\" + c if c in '"\\' else c if c.isprintable() else _escaped(c)
            for c in short) + '"'
    return text if short is name else text + "..."


def field_path(loc: tuple[int | str, ...]) -> str:
    """Write a pydantic location as the TOML path a user writes: ``points[2].speed_rpm``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{_key(part)}" if out else _key(part)
    return out


def _join(base: str, rel: str) -> str:
    if not base:
        return rel
    return base + rel if rel.startswith("[") else f"{base}.{rel}"


def _bounded_repr() -> reprlib.Repr:
    # repr() of a whole table would build it all only to cut it; reprlib stops early, and
    # its level bound also holds for data nested too deep to be valid.
    shortened = reprlib.Repr()
    shortened.maxlevel = 3
    shortened.maxdict = shortened.maxlist = shortened.maxtuple = 4
    shortened.maxstring = shortened.maxlong = shortened.maxother = MAX_VALUE_CHARS
    return shortened


_REPR = _bounded_repr()


def shown(value: object) -> str:
    """Show a value as the message does: its repr, cut to MAX_VALUE_CHARS characters."""
    text = _REPR.repr(value)
    return text if len(text) <= MAX_VALUE_CHARS else text[: MAX_VALUE_CHARS - 3] + "..."


def _model_at(root: type[BaseModel], loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    """Find the model class that holds the fields at ``loc`` (for spelling suggestions)."""
    model: type[BaseModel] = root
    for part in loc:
        if isinstance(part, int):
            continue
        field = model.model_fields.get(part)
        if field is None:
            return None
        candidates = [field.annotation, *typing.get_args(field.annotation)]
        nested = [c for c in candidates if isinstance(c, type) and issubclass(c, BaseModel)]
        if not nested:
            return None
        model = nested[0]
    return model


def _unknown_field(root: type[BaseModel], loc: tuple[int | str, ...], value: object) -> str:
    reason = "unknown field (not part of the configuration)"
    model = _model_at(root, loc[:-1])
    name = loc[-1]
    if model is not None and isinstance(name, str):
        close = difflib.get_close_matches(name, list(model.model_fields), n=1)
        if close:
            reason += f"; did you mean {close[0]!r}?"
    return f"{field_path(loc)} = {shown(value)}: {reason}"


_TOML_TYPE_NAMES = {
    str: "a string", bool: "a boolean", int: "an integer", float: "a float",
    dict: "a table", list: "an array",
}


def _toml_type(value: object) -> str:
    return _TOML_TYPE_NAMES.get(type(value), f"a {type(value).__name__}")


def describe_errors(errors: list[Any], root: type[BaseModel]) -> list[str]:
    """One problem line per pydantic error of validating ``root``: field path, value, reason."""
    locs = [tuple(err["loc"]) for err in errors]
    problems = []
    for err, loc in zip(errors, locs, strict=True):
        # A table with a bad row also reports "too short" once that row is dropped; the
        # row's own error is the one that says what is wrong.
        if err["type"] == "too_short" and any(
                len(other) > len(loc) and other[: len(loc)] == loc for other in locs):
            continue
        path = field_path(loc)
        cause = err.get("ctx", {}).get("error")
        if isinstance(cause, FieldCheckError):
            where = _join(path, cause.field)
            problems.append(f"{where} = {shown(cause.value)}: {cause.reason}")
        elif err["type"] == "extra_forbidden":
            problems.append(_unknown_field(root, loc, err.get("input")))
        elif err["type"] == "missing":
            problems.append(f"{path}: required field is missing")
        else:
            reason = str(err["msg"]).removeprefix("Value error, ")
            if err["type"] == "model_type":
                reason = "should be a table"
            elif err["type"] == "tuple_type":  # the map's rows: TOML has no tuples
                reason = "should be an array of tables"
            elif isinstance(err.get("input"), float) and math.isnan(err["input"]):
                # NaN fails every bound; "should be less than 100" would mislead.
                reason = "Input should be a finite number"
            elif err["type"] == "too_short" and isinstance(err.get("input"), list):
                ctx = err.get("ctx", {})
                reason = (f"the table needs at least {ctx.get('min_length')} rows, "
                          f"got {ctx.get('actual_length')}")
            if str(err["type"]).endswith("_type"):
                reason += f" (got {_toml_type(err.get('input'))})"
            problems.append(f"{path or '(top level)'} = {shown(err.get('input'))}: {reason}")
    return problems
