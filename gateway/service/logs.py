"""Structured logging: structlog configured once, JSON lines for journald, colours on a TTY.

Call :func:`configure_logging` once at start, then :func:`get_logger` where loggers are
needed (in constructors or run functions, not at import time: the returned logger is bound
to the configuration of the moment, which is what makes a filtered call cost one no-op
method call). Records of the standard library's ``logging`` (python-can, asyncio) are
rendered in the same format on the same stream.
"""

from __future__ import annotations

import logging
import math
import sys
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Literal, TextIO

import structlog
from structlog.typing import FilteringBoundLogger, Processor

__all__ = ["LEVELS", "RateLimiter", "configure_logging", "get_logger", "reset_logging"]

LEVELS: dict[str, int] = {
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
    "critical": logging.CRITICAL,
}

LogFormat = Literal["auto", "json", "console"]

_configured = False
# Marks the root handler we installed, so a second configure_logging replaces it.
_HANDLER_NAME = "gateway.service.logs"


def _is_tty(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def configure_logging(
    level: str = "info", fmt: LogFormat = "auto", stream: TextIO | None = None
) -> None:
    """Configure structlog (and the standard library's root logger) for the whole process.

    :param level: lowest level written: debug, info, warning, error or critical; calls
        below it are no-ops
    :param fmt: ``json`` (one JSON object per line: timestamp ISO 8601 UTC, level, event,
        key/values), ``console`` (aligned text, coloured when the stream is a TTY) or
        ``auto`` (console on a TTY, JSON otherwise, e.g. under systemd/journald)
    :param stream: where to write; standard output when None
    :raises ValueError: for an unknown level or format
    """
    global _configured  # noqa: PLW0603 - logging is process-wide state by nature
    level_no = LEVELS.get(level.lower())
    if level_no is None:
        msg = f"unknown log level {level!r}; use one of {', '.join(LEVELS)}"
        raise ValueError(msg)
    if fmt not in ("auto", "json", "console"):
        msg = f"unknown log format {fmt!r}; use auto, json or console"
        raise ValueError(msg)
    out = stream if stream is not None else sys.stdout
    tty = _is_tty(out)
    console = fmt == "console" or (fmt == "auto" and tty)

    shared: list[Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
        structlog.processors.StackInfoRenderer(),
    ]
    renderer: Processor
    if console:
        renderer = structlog.dev.ConsoleRenderer(colors=tty)
    else:
        shared.append(structlog.processors.format_exc_info)
        renderer = structlog.processors.JSONRenderer()

    structlog.configure(
        processors=[*shared, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(level_no),
        logger_factory=structlog.WriteLoggerFactory(file=out),
        cache_logger_on_first_use=True,
    )
    _route_stdlib_logging(out, level_no, shared, renderer)
    _configured = True


def _route_stdlib_logging(
    out: TextIO, level_no: int, shared: list[Processor], renderer: Processor
) -> None:
    """Render standard-library records (python-can, asyncio) like structlog's own."""
    handler = logging.StreamHandler(out)
    handler.set_name(_HANDLER_NAME)
    handler.setFormatter(structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=[structlog.stdlib.add_logger_name, *shared],
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta, renderer],
    ))
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == _HANDLER_NAME]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level_no)


def reset_logging() -> None:
    """Undo :func:`configure_logging` (structlog defaults, our root handler removed)."""
    global _configured  # noqa: PLW0603 - see configure_logging
    structlog.reset_defaults()
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == _HANDLER_NAME]:
        root.removeHandler(old)
    root.setLevel(logging.WARNING)
    _configured = False


def get_logger(name: str) -> FilteringBoundLogger:
    """Return a logger that adds ``logger=name`` to every event.

    Configures logging with the defaults first if :func:`configure_logging` was not called.
    """
    if not _configured:
        configure_logging()
    logger: FilteringBoundLogger = structlog.get_logger().bind(logger=name)
    return logger


@dataclass(slots=True)
class _Seen:
    last_allowed_s: float
    suppressed: int = 0


class RateLimiter:
    """Decide whether a repeated event is logged now, counting the ones held back (pure).

    The first event of a key is allowed; later ones are suppressed until ``interval_s``
    has passed since the last allowed one, which then reports how many were suppressed.
    At most ``max_keys`` keys are tracked: the least recently allowed is forgotten first,
    so a stream of distinct keys cannot grow memory without bound.
    """

    def __init__(self, interval_s: float, max_keys: int = 1024) -> None:
        if not (math.isfinite(interval_s) and interval_s > 0.0):
            msg = f"interval_s must be a positive number of seconds, got {interval_s!r}"
            raise ValueError(msg)
        if max_keys < 1:
            msg = f"max_keys must be at least 1, got {max_keys!r}"
            raise ValueError(msg)
        self.interval_s = interval_s
        self.max_keys = max_keys
        # Insertion order is the order of the last allowed event, oldest first.
        self._state: dict[Hashable, _Seen] = {}

    def allow(self, key: Hashable, now_s: float) -> tuple[bool, int]:
        """Return (log it now?, events suppressed since the last allowed one).

        For a suppressed event the count includes this one. ``now_s`` is a monotonic
        time in seconds; a time before the last allowed event (a reset clock) allows.
        """
        seen = self._state.get(key)
        if seen is not None:
            if 0.0 <= now_s - seen.last_allowed_s < self.interval_s:
                seen.suppressed += 1
                return False, seen.suppressed
            del self._state[key]
            count = seen.suppressed
        else:
            count = 0
            if len(self._state) >= self.max_keys:
                del self._state[next(iter(self._state))]
        self._state[key] = _Seen(last_allowed_s=now_s)
        return True, count
