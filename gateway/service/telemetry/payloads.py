"""The telemetry's topics and JSON payloads: pydantic models with a schema version.

Every message is one JSON object of one of the models below, published under
``<prefix>/<vehicle_id>/<topic>``. ``schema_version`` changes whenever a field changes
meaning or is removed (adding a field does not change it); ``docs/telemetry.schema.json``
is generated from these models (``python -m gateway.service.telemetry.payloads``) and a
test checks that the committed file matches them.

Times: ``time_s`` is the gateway's monotonic time (s, the control loop's clock; only its
differences mean something), ``wall_time_s`` the wall-clock time (Unix s) the sample was
taken at. Torques are at the motor shaft (Nm); ``None`` is a value the gateway does not
know (JSON ``null``).
"""

from __future__ import annotations

import json
import sys
from enum import StrEnum
from typing import Annotated, Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION: Final = 1
# Where the generated JSON Schema lives in the repository (and on the docs site).
SCHEMA_PATH_IN_REPO: Final = "docs/telemetry.schema.json"
SCHEMA_ID: Final = "https://asr-gateway.invalid/telemetry.schema.json"

Seq = Annotated[int, Field(ge=0, description="per-topic sequence number since the "
                                             "service started; consecutive, so a gap is a "
                                             "lost message and a repeat a duplicate")]


class Topic(StrEnum):
    """The last topic level of each message kind."""

    STATUS = "status"
    STATE = "state"
    EVENTS = "events"
    HEALTH = "health"


def topic(prefix: str, vehicle_id: str, kind: Topic) -> str:
    """Return the topic of ``kind`` for one vehicle: ``<prefix>/<vehicle_id>/<kind>``."""
    return f"{prefix}/{vehicle_id}/{kind.value}"


class _Payload(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    schema_version: Literal[1] = Field(
        SCHEMA_VERSION, description="version of this schema; changes when a field changes "
        "meaning or is removed")
    vehicle_id: str = Field(description="the vehicle (mqtt.vehicle_id), also in the topic")


class StatusPayload(_Payload):
    """``status`` (retained, QoS 1): online while connected; the Last Will says offline."""

    status: Literal["online", "offline"] = Field(
        description="online: the service is connected; offline: it stopped, or the broker "
        "lost it (the Last Will, after 1.5 keep-alive periods)")
    gateway_version: str = Field(description="the asr-gateway version")
    state_rate_hz: float = Field(description="configured rate of the state messages (Hz)")


class StatePayload(_Payload):
    """``state`` (QoS 0, at mqtt.state_rate_hz): the control loop's latest output."""

    seq: Seq
    time_s: float = Field(description="monotonic time of the sampled cycle (s)")
    wall_time_s: float = Field(description="wall-clock time of the sample (Unix s)")
    gateway_state: Literal["INIT", "NORMAL", "DEGRADED", "FAULT"] = Field(
        description="the state reported in GW_Diagnostics")
    intervention_state: Literal["NONE", "REDUCTION", "INCREASE", "LIMITED", "FAULT"] = Field(
        description="what GW_TorqueFeedback tells the ESP")
    torque_command_nm: float = Field(description="torque commanded to the inverter (Nm)")
    actual_torque_nm: float | None = Field(
        description="torque the inverter reports (Nm); null while INV_Status is not valid")
    driver_demand_nm: float = Field(
        description="driver demand in effect (Nm, after a VCU-loss ramp)")
    asr_ack: bool = Field(description="ASR request acknowledged to the ESP")
    msr_ack: bool = Field(description="MSR request acknowledged to the ESP")
    asr_limit_nm: float | None = Field(
        description="ceiling the ESP's ASR request sets (Nm, oriented); null: none")
    msr_floor_nm: float | None = Field(
        description="floor the ESP's MSR request sets (Nm, oriented); null: none")
    inverter_enabled: bool = Field(description="the command enables the power stage")
    iq_command_a: float = Field(description="q-axis current command (A)")
    id_command_a: float = Field(description="d-axis (field-weakening) current command (A)")
    reference_torque_nm: float = Field(description="reference torque advertised to the ESP")
    asr_request: bool | None = Field(
        description="ASR_Request of the ESP's latest valid ASR frame; null before the first")
    msr_request: bool | None = Field(description="MSR_Request of that frame; null before it")
    torque_reduction_fast_pct: float | None = Field(
        description="its TorqueReductionFast (% of the reference torque); null before it")
    torque_reduct_slow_pct: float | None = Field(
        description="its TorqueReductSlow (% of the reference torque); null before it")
    msr_torque_pct: float | None = Field(
        description="its MSR_Torque (% of the reference torque); null before it")
    faults: list[str] = Field(description="fault bits of GW_Diagnostics that are set")
    rx_error_count: int = Field(description="received frames rejected since start "
                                            "(codec and plausibility)")
    ysc_active: bool | None = Field(
        description="ysc.mode = generic: the yaw controller intervenes; null in the "
        "default mode")
    ysc_yaw_moment_nm: float | None = Field(
        description="generic mode: corrective yaw moment M of (25) (Nm, counter-clockwise "
        "positive); null in the default mode or while a sensor stream is lost")
    brake_request_nm: list[float] | None = Field(
        description="generic mode: the torques of the last GW_BrakeRequest, FL, FR, RL, RR "
        "(Nm, 0 while inactive); null in the default mode")


class EventPayload(_Payload):
    """``events`` (QoS 1): one per intervention start/end, fault change, monitor trip."""

    seq: Seq
    time_s: float = Field(description="monotonic time the core reported the event at (s)")
    wall_time_s: float = Field(description="wall-clock time it was queued (Unix s)")
    event: str = Field(description="the event's stable name, as in the service log "
                                   "(intervention.start, fault.raised, monitor.trip, ...)")
    name: str = Field(description="which one: asr/msr/ysc (the generic yaw controller), the "
                                  "fault's row id, the new state, the trip reason")
    peak_reduction_nm: float | None = Field(
        description="intervention.end of ASR: largest torque reduction (Nm); else null")
    peak_increase_nm: float | None = Field(
        description="intervention.end of MSR: largest torque increase (Nm); else null")
    peak_yaw_moment_nm: float | None = Field(
        description="intervention.end of the generic yaw controller (ysc): largest "
        "corrective yaw moment |M| (Nm); else null")
    duration_s: float | None = Field(
        description="intervention.end: how long it lasted (s); else null")
    detail: str = Field(description="free text the core added (may be empty)")
    folded: int = Field(ge=0, description="earlier events of the same key the log folded "
                                          "into this one (a flapping signal); 0 normally")


class HealthPayload(_Payload):
    """``health`` (QoS 0, 1 Hz): cycle timing, bus and queue counters, memory."""

    seq: Seq
    time_s: float = Field(description="monotonic time of the sample (s)")
    wall_time_s: float = Field(description="wall-clock time of the sample (Unix s)")
    uptime_s: float = Field(description="time since the control loop started (s)")
    interval_s: float = Field(description="length of the interval the rates and the "
                                          "cycle statistics below cover (s)")
    cycles: int = Field(description="control cycles run since start")
    cycle_period_max_ms: float = Field(
        description="longest period between two cycle wake-ups in the interval (ms)")
    cycle_period_mean_ms: float = Field(
        description="mean period between cycle wake-ups in the interval (ms)")
    cycle_overruns: int = Field(description="late wake-ups since start")
    cycles_skipped: int = Field(description="cycles skipped since start")
    bus_up: bool = Field(description="the CAN bus is open and working")
    bus_episodes: int = Field(description="bus fault episodes since start")
    bus_error_frames: int = Field(description="error frames the controller reported")
    rx_frames: int = Field(description="accepted frames received since start")
    rx_errors: int = Field(description="received frames the codec rejected since start")
    rx_dropped: int = Field(description="received frames the full queue dropped")
    frames_per_s: dict[str, float] = Field(
        description="received frames per second in the interval, per CAN id (hex)")
    telemetry_dropped_samples: int = Field(
        description="state and health samples dropped since start (queue full, broker "
                    "unreachable)")
    telemetry_dropped_events: int = Field(
        description="events dropped since start (more than mqtt.event_queue_max waiting)")
    events_queued: int = Field(description="events waiting to be published")
    rss_mb: float | None = Field(description="resident memory of the service (MiB)")


PAYLOADS: Final[dict[Topic, type[_Payload]]] = {
    Topic.STATUS: StatusPayload,
    Topic.STATE: StatePayload,
    Topic.EVENTS: EventPayload,
    Topic.HEALTH: HealthPayload,
}


def json_schema() -> dict[str, Any]:
    """Build the JSON Schema of every payload: one definition per topic, ``oneOf`` at the top."""
    defs: dict[str, Any] = {}
    for kind, model in PAYLOADS.items():
        schema = model.model_json_schema(mode="serialization")
        defs.update(schema.pop("$defs", {}))
        schema["description"] = f"topic <prefix>/<vehicle_id>/{kind.value}: " + str(
            schema.get("description", ""))
        defs[model.__name__] = schema
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": SCHEMA_ID,
        "title": "asr-gateway MQTT telemetry",
        "description": f"schema_version {SCHEMA_VERSION}; generated from "
                       "gateway/service/telemetry/payloads.py, do not edit",
        "oneOf": [{"$ref": f"#/$defs/{model.__name__}"} for model in PAYLOADS.values()],
        "$defs": defs,
    }


def schema_text() -> str:
    """Render the schema as the committed file holds it (sorted keys, two-space indent)."""
    return json.dumps(json_schema(), indent=2, sort_keys=True, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    sys.stdout.write(schema_text())
