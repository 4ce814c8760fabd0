"""Stable names of the service's log events, and a rate-limited event log.

The names are an interface: dashboards and journald queries
(``journalctl -u asr-gateway -o json | jq 'select(.event == "bus.down")'``) depend on
them, so they are constants here and listed in docs/service.md; never rename one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from structlog.typing import FilteringBoundLogger

from gateway.core.events import CoreEvent, EventKind

GATEWAY_STARTED: Final = "gateway.started"  # config loaded, tasks starting
GATEWAY_READY: Final = "gateway.ready"  # READY=1 sent (bus up and first cycle sent)
GATEWAY_STOPPING: Final = "gateway.stopping"  # SIGTERM/SIGINT: graceful-stop ramp begins
GATEWAY_STOPPED: Final = "gateway.stopped"  # final safe frames sent, exiting
BUS_UP: Final = "bus.up"  # bus works (first frame sent); ends a fault episode
BUS_DOWN: Final = "bus.down"  # a bus fault episode began (once per episode)
BUS_RETRY: Final = "bus.retry"  # a re-open attempt failed (debug, rate-limited)
INTERVENTION_START: Final = "intervention.start"  # ASR reduction or MSR increase began
INTERVENTION_END: Final = "intervention.end"  # ... ended: peak reduction Nm, duration s
FAULT_RAISED: Final = "fault.raised"  # a fault bit of the core's fault table was set
FAULT_CLEARED: Final = "fault.cleared"  # ... and cleared again
MONITOR_TRIP: Final = "monitor.trip"  # the independent torque monitor clamped and latched
CYCLE_OVERRUN: Final = "cycle.overrun"  # the cyclic task woke late or skipped cycles
RX_REJECTED: Final = "rx.rejected"  # a received frame failed DLC/CRC/counter/SNA/range
NOTIFY_FAILED: Final = "notify.failed"  # the service manager could not be notified
ENCODE_FAILED: Final = "frame.encode_failed"  # a core output outside the DBC range (a bug)
INTERVENTION_STATE: Final = "intervention.state"  # the state reported to the ESP changed
MONITOR_POWER_STAGE_OFF: Final = "monitor.power_stage_off"  # monitor disabled the power stage
CLOCK_FAULT: Final = "clock.fault"  # the core got a time that went backwards or was invalid
SHUTDOWN_STARTED: Final = "shutdown.started"  # the core began its graceful-stop ramp
SHUTDOWN_COMPLETE: Final = "shutdown.complete"  # the core reached the safe state
BUS_ERROR_FRAME: Final = "bus.error_frame"  # the controller reported an error (rate-limited)
RX_OVERFLOW: Final = "rx.overflow"  # the receive queue was full: oldest frames dropped
RECORDING_STARTED: Final = "recording.started"  # run --record: the first file is open
RECORDING_FAILED: Final = "recording.failed"  # a write error ended the recording (once)
RECORDING_STOPPED: Final = "recording.stopped"  # the service stopped: files, frames, drops
MQTT_UP: Final = "mqtt.up"  # connected (after start, or after an outage)
MQTT_DOWN: Final = "mqtt.down"  # an outage began: cannot connect, or the connection broke
MQTT_RETRY: Final = "mqtt.retry"  # another attempt of the same outage failed (debug)
MQTT_CLOSED: Final = "mqtt.closed"  # the service stopped: offline published, disconnected
TELEMETRY_ENCODE_FAILED: Final = "telemetry.encode_failed"  # a payload could not be built
TELEMETRY_FAILED: Final = "telemetry.failed"  # the publisher ended on a defect; control goes on

RECORDING_EVENTS: Final = (RECORDING_STARTED, RECORDING_FAILED, RECORDING_STOPPED)
TELEMETRY_EVENTS: Final = (MQTT_UP, MQTT_DOWN, MQTT_RETRY, MQTT_CLOSED, TELEMETRY_ENCODE_FAILED,
                           TELEMETRY_FAILED)

ALL_EVENTS: Final = (
    GATEWAY_STARTED, GATEWAY_READY, GATEWAY_STOPPING, GATEWAY_STOPPED, BUS_UP, BUS_DOWN,
    BUS_RETRY, INTERVENTION_START, INTERVENTION_END, FAULT_RAISED, FAULT_CLEARED,
    MONITOR_TRIP, CYCLE_OVERRUN, RX_REJECTED, NOTIFY_FAILED, ENCODE_FAILED, INTERVENTION_STATE,
    MONITOR_POWER_STAGE_OFF, CLOCK_FAULT, SHUTDOWN_STARTED, SHUTDOWN_COMPLETE, BUS_ERROR_FRAME,
    RX_OVERFLOW, *RECORDING_EVENTS, *TELEMETRY_EVENTS,
)

# State changes that an attacker (alternating replays) or a marginal signal can make flap:
# they go through a TransitionFolder. One-shot events (monitor trip, shutdown) never do.
FOLDED_KINDS: Final = frozenset({
    EventKind.INTERVENTION_STARTED, EventKind.INTERVENTION_ENDED,
    EventKind.INTERVENTION_STATE_CHANGED, EventKind.FAULT_RAISED, EventKind.FAULT_CLEARED,
})
# Per key and second: the first four transitions are logged one by one (an intervention's
# start and end, twice); beyond that the key is flapping and is folded.
FOLD_INTERVAL_S = 1.0
FOLD_BURST = 4

# What the peak of an ended intervention is, by its name: ASR reduces the torque, MSR
# raises it, the generic yaw controller corrects with a yaw moment (|M|, Nm).
PEAK_FIELDS: Final[dict[str, str]] = {
    "asr": "peak_reduction_nm", "msr": "peak_increase_nm", "ysc": "peak_yaw_moment_nm"}

# Core event kind -> (log level, event name).
_CORE_EVENTS: Final[dict[EventKind, tuple[str, str]]] = {
    EventKind.INTERVENTION_STARTED: ("info", INTERVENTION_START),
    EventKind.INTERVENTION_ENDED: ("info", INTERVENTION_END),
    EventKind.INTERVENTION_STATE_CHANGED: ("info", INTERVENTION_STATE),
    EventKind.FAULT_RAISED: ("warning", FAULT_RAISED),
    EventKind.FAULT_CLEARED: ("info", FAULT_CLEARED),
    EventKind.MONITOR_TRIP: ("error", MONITOR_TRIP),
    EventKind.MONITOR_POWER_STAGE_OFF: ("error", MONITOR_POWER_STAGE_OFF),
    EventKind.CLOCK_BACKWARDS: ("error", CLOCK_FAULT),
    EventKind.CLOCK_INVALID: ("error", CLOCK_FAULT),
    EventKind.SHUTDOWN_STARTED: ("info", SHUTDOWN_STARTED),
    EventKind.SHUTDOWN_COMPLETE: ("info", SHUTDOWN_COMPLETE),
}


def fold_key(item: CoreEvent) -> str:
    """Return the key a state-change event is folded under (start and end share one)."""
    if item.kind in (EventKind.INTERVENTION_STARTED, EventKind.INTERVENTION_ENDED):
        return f"intervention:{item.name}"
    if item.kind in (EventKind.FAULT_RAISED, EventKind.FAULT_CLEARED):
        return f"fault:{item.name}"
    return str(item.kind.value)


def describe_core_event(item: object) -> tuple[str, str, dict[str, object]]:
    """Turn a core event into (level, event name, fields).

    Interventions carry their peak (Nm: the reduction of ASR, the increase of MSR, the
    corrective yaw moment of the generic yaw controller, :data:`PEAK_FIELDS`) and the
    duration (s) when they end; faults carry the fault-table row id.
    """
    if not isinstance(item, CoreEvent):
        return "error", "core.unknown_event", {"item": repr(item)}
    level, name = _CORE_EVENTS.get(item.kind, ("warning", f"core.{item.kind.value}"))
    fields: dict[str, object] = {"core_time_s": item.time_s}
    if item.kind in (EventKind.FAULT_RAISED, EventKind.FAULT_CLEARED):
        fields["fault"] = item.name
    elif item.kind in (EventKind.INTERVENTION_STARTED, EventKind.INTERVENTION_ENDED):
        fields["intervention"] = item.name
    else:
        fields["name"] = item.name
    if item.kind is EventKind.INTERVENTION_ENDED:
        fields[PEAK_FIELDS.get(item.name, "peak_increase_nm")] = round(item.peak_nm, 2)
        fields["duration_s"] = round(item.duration_s, 3)
    if item.kind is EventKind.CLOCK_INVALID or item.kind is EventKind.CLOCK_BACKWARDS:
        fields["clock"] = item.kind.value
    if item.detail:
        fields["detail"] = item.detail
    return level, name, fields


class EventLog:
    """Emits named events; repeated ones go through ``allow`` (a rate limiter).

    ``allow(key, now_s)`` returns (emit?, suppressed since the last emitted one); an
    emitted event carries ``suppressed=N`` when N earlier ones were dropped.
    """

    def __init__(
        self, logger: FilteringBoundLogger, allow: Callable[[str, float], tuple[bool, int]]
    ) -> None:
        self._log = logger
        self._allow = allow

    def emit(self, level: str, event: str, **fields: Any) -> None:
        """Log ``event`` at ``level`` (debug/info/warning/error) every time."""
        getattr(self._log, level)(event, **fields)

    def limited(self, level: str, event: str, key: str, now_s: float, **fields: Any) -> bool:
        """Log ``event`` unless the rate limit for ``event``/``key`` holds it back.

        Returns True if it was emitted. ``now_s`` is monotonic seconds.
        """
        emit, suppressed = self._allow(f"{event}:{key}", now_s)
        if not emit:
            return False
        if suppressed:
            fields["suppressed"] = suppressed
        getattr(self._log, level)(event, **fields)
        return True


@dataclass(slots=True)
class _Window:
    start_s: float
    passed: int = 0
    held: int = 0
    last: object = None
    folding: bool = False  # the previous interval folded: fold from the first event


class TransitionFolder:
    """Passes state-change events; a key that flaps is folded into one event per interval (pure).

    In each ``interval_s`` window of a key the first ``burst`` events pass. Later ones are
    held: only the latest is kept, and when the window ends it is released once with the
    number held (``folded=N``), so the log always ends with the state that holds. A key
    whose window folded folds from the first event of its next window; one quiet window
    forgets it. At most ``max_keys`` keys are tracked (the oldest window goes first).
    """

    def __init__(self, interval_s: float = FOLD_INTERVAL_S, burst: int = FOLD_BURST,
                 max_keys: int = 256) -> None:
        if not interval_s > 0.0 or burst < 0 or max_keys < 1:
            msg = (f"need interval_s > 0, burst >= 0 and max_keys >= 1, got {interval_s}, "
                   f"{burst}, {max_keys}")
            raise ValueError(msg)
        self.interval_s = interval_s
        self.burst = burst
        self.max_keys = max_keys
        self._windows: dict[str, _Window] = {}

    def offer(self, key: str, now_s: float, item: object) -> list[tuple[object, int]]:
        """Return what to log now, in order, for ``item`` of ``key`` at ``now_s`` (s).

        Each entry is (item, folded): folded 0 for an event logged as it came, N for the
        latest of N held events. The list may hold the previous window's release first.
        """
        out: list[tuple[object, int]] = []
        window = self._windows.get(key)
        if window is not None and not 0.0 <= now_s - window.start_s < self.interval_s:
            folded = window.held > 0
            if folded:
                out.append((window.last, window.held))
            del self._windows[key]
            window = _Window(now_s, folding=folded) if folded else None
            if window is not None:
                self._windows[key] = window
        if window is None:
            if len(self._windows) >= self.max_keys:
                oldest = next(iter(self._windows))
                dropped = self._windows.pop(oldest)
                if dropped.held:
                    out.append((dropped.last, dropped.held))
            window = self._windows[key] = _Window(now_s)
        if not window.folding and window.passed < self.burst:
            window.passed += 1
            out.append((item, 0))
        else:
            window.held += 1
            window.last = item
        return out

    def due(self, now_s: float) -> list[tuple[object, int]]:
        """Release the held events of every window that has ended by ``now_s``."""
        out: list[tuple[object, int]] = []
        for key, window in list(self._windows.items()):
            if 0.0 <= now_s - window.start_s < self.interval_s:
                continue
            del self._windows[key]
            if window.held:
                out.append((window.last, window.held))
                # Still flapping, perhaps: the next window starts folded.
                self._windows[key] = _Window(now_s, folding=True)
        return out
