"""Structured logging set-up and the rate limiter."""

from __future__ import annotations

import io
import json
import logging
import time
from collections.abc import Callable, Iterator
from datetime import UTC, datetime

import pytest

from gateway.service.logs import RateLimiter, configure_logging, get_logger, reset_logging


class _FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.fixture(autouse=True)
def _restore_logging() -> Iterator[None]:
    yield
    reset_logging()


def _lines(stream: io.StringIO) -> list[str]:
    return [line for line in stream.getvalue().splitlines() if line]


def test_json_lines_when_the_stream_is_not_a_tty() -> None:
    """auto on a non-TTY writes one JSON object per event with timestamp, level and event."""
    out = io.StringIO()
    configure_logging(level="info", fmt="auto", stream=out)
    get_logger("gateway.test").info("frame_lost", frame="ASR", count=3)
    (line,) = _lines(out)
    record = json.loads(line)
    assert record["event"] == "frame_lost"
    assert record["level"] == "info"
    assert (record["frame"], record["count"], record["logger"]) == ("ASR", 3, "gateway.test")
    stamp = datetime.fromisoformat(record["timestamp"])
    assert stamp.utcoffset() is not None
    assert stamp.utcoffset() == UTC.utcoffset(None)
    assert abs((datetime.now(UTC) - stamp).total_seconds()) < 60


def test_console_with_colours_on_a_tty() -> None:
    """auto on a TTY renders readable text with ANSI colours, not JSON."""
    out = _FakeTty()
    configure_logging(level="info", fmt="auto", stream=out)
    get_logger("gateway.test").warning("bus_reopened", attempt=2)
    (line,) = _lines(out)
    assert "\x1b[" in line
    assert "bus_reopened" in line
    assert "attempt" in line
    with pytest.raises(json.JSONDecodeError):
        json.loads(line)


def test_forced_console_on_a_pipe_has_no_colour_codes() -> None:
    """console on a non-TTY is plain text: escape codes would litter a file."""
    out = io.StringIO()
    configure_logging(fmt="console", stream=out)
    get_logger("gateway.test").info("started")
    (line,) = _lines(out)
    assert "started" in line
    assert "\x1b[" not in line


def test_forced_json_on_a_tty() -> None:
    """json on a TTY still writes JSON lines."""
    out = _FakeTty()
    configure_logging(fmt="json", stream=out)
    get_logger("gateway.test").error("fault_latched", code=7)
    assert json.loads(_lines(out)[0])["code"] == 7


def test_calls_below_the_level_write_nothing() -> None:
    """At info, debug writes nothing while info and warning are written."""
    out = io.StringIO()
    configure_logging(level="info", fmt="json", stream=out)
    log = get_logger("gateway.test")
    log.debug("noisy", n=1)
    log.info("kept")
    log.warning("kept_too")
    assert [json.loads(line)["event"] for line in _lines(out)] == ["kept", "kept_too"]


def test_debug_level_writes_debug() -> None:
    """At debug, debug events are written."""
    out = io.StringIO()
    configure_logging(level="DEBUG", fmt="json", stream=out)
    get_logger("gateway.test").debug("detail")
    assert json.loads(_lines(out)[0])["level"] == "debug"


def test_standard_library_records_share_the_format() -> None:
    """A python-can style stdlib warning comes out as a JSON line with its logger name."""
    out = io.StringIO()
    configure_logging(level="info", fmt="json", stream=out)
    logging.getLogger("can.test").warning("socket closed %d times", 2)
    logging.getLogger("can.test").debug("hidden")
    (line,) = _lines(out)
    record = json.loads(line)
    assert (record["event"], record["level"], record["logger"]) == (
        "socket closed 2 times", "warning", "can.test")
    assert "timestamp" in record


def test_reconfiguring_replaces_the_stream() -> None:
    """A second configure_logging writes to the new stream only (no duplicate handlers)."""
    first, second = io.StringIO(), io.StringIO()
    configure_logging(fmt="json", stream=first)
    configure_logging(fmt="json", stream=second)
    get_logger("gateway.test").info("once")
    logging.getLogger("can.test").warning("once_stdlib")
    assert _lines(first) == []
    assert [json.loads(line)["event"] for line in _lines(second)] == ["once", "once_stdlib"]


def test_bad_level_and_format_are_refused() -> None:
    """Unknown levels and formats raise ValueError naming the bad value."""
    with pytest.raises(ValueError, match="'loud'"):
        configure_logging(level="loud")
    with pytest.raises(ValueError, match="'xml'"):
        configure_logging(fmt="xml")  # type: ignore[arg-type]


def _best_time_s(call: Callable[[], None], calls: int, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        best = min(best, time.perf_counter() - start)
    return best


def test_filtered_debug_costs_about_a_no_op_call() -> None:
    """A debug call below the level costs under 5x an empty function call with the same args."""
    configure_logging(level="info", fmt="json", stream=io.StringIO())
    log = get_logger("gateway.test")

    def no_op(event: str, **kw: object) -> None:
        return None

    def filtered() -> None:
        log.debug("cycle", torque_nm=12.5, speed_rpm=3000)

    def baseline() -> None:
        no_op("cycle", torque_nm=12.5, speed_rpm=3000)

    calls, repeats = 20_000, 7
    ratio = _best_time_s(filtered, calls, repeats) / _best_time_s(baseline, calls, repeats)
    assert ratio < 5.0, f"filtered debug is {ratio:.1f}x a no-op call"


def test_rate_limiter_suppresses_within_the_interval_and_reports_the_count() -> None:
    """Repeats within the interval are held back and counted; the next allowed one reports them."""
    rl = RateLimiter(interval_s=1.0)
    assert rl.allow("crc", 0.0) == (True, 0)
    assert rl.allow("crc", 0.2) == (False, 1)
    assert rl.allow("crc", 0.9) == (False, 2)
    assert rl.allow("crc", 1.0) == (True, 2)
    assert rl.allow("crc", 1.5) == (False, 1)
    assert rl.allow("crc", 5.0) == (True, 1)
    assert rl.allow("crc", 10.0) == (True, 0)


def test_rate_limiter_keys_are_independent() -> None:
    """Each key has its own interval and count."""
    rl = RateLimiter(interval_s=1.0)
    assert rl.allow("crc", 0.0) == (True, 0)
    assert rl.allow("timeout", 0.1) == (True, 0)
    assert rl.allow("crc", 0.2) == (False, 1)
    assert rl.allow("timeout", 1.1) == (True, 0)


def test_rate_limiter_allows_when_the_clock_goes_back() -> None:
    """A time before the last allowed event (restarted clock) does not suppress forever."""
    rl = RateLimiter(interval_s=10.0)
    assert rl.allow("k", 100.0) == (True, 0)
    assert rl.allow("k", 101.0) == (False, 1)
    assert rl.allow("k", 5.0) == (True, 1)


def test_rate_limiter_forgets_the_oldest_key_beyond_max_keys() -> None:
    """With max_keys=2 a third key evicts the least recently allowed one."""
    rl = RateLimiter(interval_s=10.0, max_keys=2)
    rl.allow("a", 0.0)
    rl.allow("b", 0.0)
    rl.allow("c", 0.0)
    assert rl.allow("b", 1.0) == (False, 1)
    assert rl.allow("a", 1.0) == (True, 0)


@pytest.mark.parametrize(("interval_s", "max_keys"), [(0.0, 1), (float("nan"), 1), (1.0, 0)])
def test_rate_limiter_rejects_bad_parameters(interval_s: float, max_keys: int) -> None:
    """A non-positive or NaN interval and a zero key budget raise ValueError."""
    with pytest.raises(ValueError, match="must"):
        RateLimiter(interval_s=interval_s, max_keys=max_keys)
