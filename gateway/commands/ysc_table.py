"""Loading the generic yaw controller's gain table named by ``ysc.gain_table_file``.

A relative file name is taken relative to the configuration file's folder, so a
configuration and its table can move together. The table must have been designed for
the configuration's ``[ysc.vehicle]`` and ``[ysc.design]`` (its hash says so); any
problem is a configuration error that names the field and the file.
"""

from __future__ import annotations

from pathlib import Path

from gateway.config import ConfigError, GatewayConfig
from gateway.core.ysc.gains import GainTable, GainTableError


def gain_table_path(cfg: GatewayConfig, config_path: Path | None) -> Path:
    """Where ``ysc.gain_table_file`` points, relative names against the config's folder."""
    path = Path(cfg.ysc.gain_table_file)
    if not path.is_absolute() and config_path is not None:
        path = config_path.parent / path
    return path


def load_ysc_gains(cfg: GatewayConfig, config_path: Path | None) -> GainTable | None:
    """Return the checked gain table for ``ysc.mode = "generic"``; None in the other mode.

    :raises ConfigError: the file cannot be read, is not a gain table, or was designed
        for other parameters (the error names ``ysc.gain_table_file`` and the file)
    """
    if cfg.ysc.mode != "generic":
        return None
    where = config_path if config_path is not None else Path("(built-in defaults)")
    path = gain_table_path(cfg, config_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        problem = (f"ysc.gain_table_file = {cfg.ysc.gain_table_file!r}: "
                   f"cannot read {path}: {exc.strerror or exc}")
        raise ConfigError(where, [problem]) from None
    try:
        table = GainTable.from_json(text, str(path))
        table.check_matches(cfg.ysc, str(path))
    except GainTableError as exc:
        raise ConfigError(where, [f"ysc.gain_table_file = {cfg.ysc.gain_table_file!r}: {exc}"]
                          ) from None
    return table
