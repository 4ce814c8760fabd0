"""Access to the one CAN database, ``dbc/asr_gateway.dbc``."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import cantools

DBC_NAME = "asr_gateway.dbc"


def dbc_path() -> Path:
    """Path of the CAN database: the repository's ``dbc/`` or the copy inside the wheel."""
    here = Path(__file__).resolve().parent
    for candidate in (here.parents[1] / "dbc" / DBC_NAME, here / "data" / DBC_NAME):
        if candidate.is_file():
            return candidate
    msg = f"CAN database {DBC_NAME} not found next to the gateway package"
    raise FileNotFoundError(msg)


@functools.cache
def load_database() -> Any:  # cantools.database.can.Database (untyped upstream)
    """Load the CAN database once, in cantools' strict mode (overlapping signals fail)."""
    return cantools.database.load_file(str(dbc_path()), strict=True)
