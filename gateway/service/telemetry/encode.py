"""Samples of the feed to the JSON payloads of :mod:`~gateway.service.telemetry.payloads`.

Runs in the publisher's task, never in the control loop. Values the JSON cannot carry
(an ASR ceiling of +inf meaning "none", NaN while a value is unknown) become ``null``.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

from gateway import __version__
from gateway.core.events import EventKind
from gateway.service.events import describe_core_event
from gateway.service.telemetry.feed import EventSample, HealthSample, StateSample
from gateway.service.telemetry.payloads import (
    EventPayload,
    HealthPayload,
    StatePayload,
    StatusPayload,
)

_PAGE_MIB = os.sysconf("SC_PAGE_SIZE") / (1024.0 * 1024.0)  # statm counts pages


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def status_json(vehicle_id: str, status: str, state_rate_hz: float) -> bytes:
    """Encode the ``status`` payload (``online`` or ``offline``), as JSON bytes."""
    return StatusPayload(vehicle_id=vehicle_id, status=status,  # type: ignore[arg-type]
                         gateway_version=__version__,
                         state_rate_hz=state_rate_hz).model_dump_json().encode()


def state_json(vehicle_id: str, sample: StateSample) -> bytes:
    """Encode the ``state`` payload of one sample, as JSON bytes."""
    out = sample.output
    cmd = out.inverter_command
    fb = out.torque_feedback
    diag = out.diagnostics
    ref = out.torque_limits.reference_torque_nm
    actual = None if fb.actual_torque_pct is None else fb.actual_torque_pct * ref / 100.0
    faults = [f.name for f in dataclasses.fields(out.faults) if getattr(out.faults, f.name)]
    req = sample.request
    ysc = sample.ysc
    return StatePayload(
        vehicle_id=vehicle_id, seq=sample.seq, time_s=sample.time_s,
        wall_time_s=sample.wall_time_s, gateway_state=out.gateway_state.name,  # type: ignore[arg-type]
        intervention_state=fb.intervention_state.name,  # type: ignore[arg-type]
        torque_command_nm=cmd.torque_command_nm, actual_torque_nm=actual,
        driver_demand_nm=diag.driver_demand_nm, asr_ack=fb.asr_ack, msr_ack=fb.msr_ack,
        asr_limit_nm=_finite(diag.asr_limit_nm), msr_floor_nm=_finite(diag.msr_floor_nm),
        inverter_enabled=cmd.enable, iq_command_a=cmd.iq_command_a,
        id_command_a=cmd.id_command_a, reference_torque_nm=diag.reference_torque_nm,
        asr_request=None if req is None else req.asr_request,
        msr_request=None if req is None else req.msr_request,
        torque_reduction_fast_pct=None if req is None else req.torque_reduction_fast_pct,
        torque_reduct_slow_pct=None if req is None else req.torque_reduct_slow_pct,
        msr_torque_pct=None if req is None else req.msr_torque_pct,
        faults=faults, rx_error_count=diag.rx_error_count,
        ysc_active=None if ysc is None else ysc.output is not None and ysc.output.active,
        ysc_yaw_moment_nm=(None if ysc is None or ysc.output is None
                           else round(ysc.output.yaw_moment_nm, 1)),
        brake_request_nm=None if ysc is None else [
            ysc.brake_request.fl_nm, ysc.brake_request.fr_nm, ysc.brake_request.rl_nm,
            ysc.brake_request.rr_nm],
    ).model_dump_json().encode()


def event_json(vehicle_id: str, sample: EventSample) -> bytes:
    """Encode the ``events`` payload of one event, as JSON bytes (names as in the service log)."""
    item = sample.event
    _, name, _ = describe_core_event(item)
    ended = item.kind is EventKind.INTERVENTION_ENDED
    return EventPayload(
        vehicle_id=vehicle_id, seq=sample.seq, time_s=item.time_s,
        wall_time_s=sample.wall_time_s, event=name, name=item.name,
        peak_reduction_nm=round(item.peak_nm, 3) if ended and item.name == "asr" else None,
        peak_increase_nm=round(item.peak_nm, 3) if ended and item.name == "msr" else None,
        peak_yaw_moment_nm=round(item.peak_nm, 3) if ended and item.name == "ysc" else None,
        duration_s=round(item.duration_s, 4) if ended else None, detail=item.detail,
        folded=sample.folded,
    ).model_dump_json().encode()


def health_json(vehicle_id: str, sample: HealthSample, rss_mb: float | None) -> bytes:
    """Encode the ``health`` payload of one sample with the memory read now, as JSON bytes."""
    c = sample.counters
    return HealthPayload(
        vehicle_id=vehicle_id, seq=sample.seq, time_s=sample.time_s,
        wall_time_s=sample.wall_time_s, uptime_s=sample.uptime_s,
        interval_s=sample.interval_s, cycles=c.cycles,
        cycle_period_max_ms=round(sample.cycle_period_max_ms, 3),
        cycle_period_mean_ms=round(sample.cycle_period_mean_ms, 3),
        cycle_overruns=c.cycle_overruns, cycles_skipped=c.cycles_skipped, bus_up=c.bus_up,
        bus_episodes=c.bus_episodes, bus_error_frames=c.bus_error_frames,
        rx_frames=c.rx_frames, rx_errors=c.rx_errors, rx_dropped=c.rx_dropped,
        frames_per_s={f"0x{i:03X}": round(r, 2) for i, r in sample.frames_per_s.items()},
        telemetry_dropped_samples=sample.dropped_samples,
        telemetry_dropped_events=sample.dropped_events, events_queued=sample.events_queued,
        rss_mb=rss_mb,
    ).model_dump_json().encode()


def rss_mb(statm: Path = Path("/proc/self/statm")) -> float | None:
    """Read this process's resident memory (MiB) from ``statm``; None where there is none."""
    try:
        return round(int(statm.read_text(encoding="ascii").split()[1]) * _PAGE_MIB, 2)
    except (OSError, IndexError, ValueError):
        return None
