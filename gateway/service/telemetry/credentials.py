"""The broker credentials file: the username on line 1, the password on line 2.

The configuration only points to the file (``mqtt.credentials_file``); the password is
never in the configuration, in the log or in an error message. A file that others may
read is refused: by ``check-config`` before deployment, and by the service at connect.
"""

from __future__ import annotations

import stat
from dataclasses import dataclass
from pathlib import Path

# Permission bits for "others": readable or writable by every user on the machine.
_OTHERS_RW = stat.S_IROTH | stat.S_IWOTH


class CredentialsError(ValueError):
    """The credentials file cannot be used; the message names the file and the line."""


@dataclass(frozen=True, slots=True)
class Credentials:
    """Username and password for the broker (the password is kept out of ``repr``)."""

    username: str
    password: str

    def __repr__(self) -> str:
        return f"Credentials(username={self.username!r}, password=<hidden>)"


def permission_problem(path: Path) -> str | None:
    """Say why ``path`` is too open for a password file; None when others cannot use it."""
    mode = path.stat().st_mode
    if not stat.S_ISREG(mode):
        return f"{path}: not a regular file"
    if mode & _OTHERS_RW:
        return (f"{path}: mode {stat.S_IMODE(mode):04o} lets every user read or write the "
                f"MQTT password; run: chmod o-rw {path}")
    return None


def read_credentials(path: Path) -> Credentials:
    """Read and check ``path``.

    :raises CredentialsError: when it is missing, too open, not UTF-8 or not two lines
    """
    try:
        problem = permission_problem(path)
        raw = path.read_bytes()
    except OSError as exc:
        msg = f"mqtt.credentials_file: cannot read {path}: {exc.strerror or exc}"
        raise CredentialsError(msg) from None
    if problem is not None:
        msg = f"mqtt.credentials_file: {problem}"
        raise CredentialsError(msg)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        msg = f"mqtt.credentials_file: {path}: not UTF-8 text (byte {exc.start})"
        raise CredentialsError(msg) from None
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        msg = f"mqtt.credentials_file: {path}, line 1: the username is missing"
        raise CredentialsError(msg)
    if len(lines) < 2 or not lines[1]:
        msg = f"mqtt.credentials_file: {path}, line 2: the password is missing"
        raise CredentialsError(msg)
    if any(line.strip() for line in lines[2:]):
        msg = (f"mqtt.credentials_file: {path}, line 3: unexpected content; the file holds "
               "the username on line 1 and the password on line 2, nothing else")
        raise CredentialsError(msg)
    return Credentials(lines[0].strip(), lines[1])
