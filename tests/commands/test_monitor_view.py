"""The monitor's vehicle view with the generic yaw controller's telemetry."""

from __future__ import annotations

import json

from rich.console import Console

from gateway.commands.monitor_cmd import MonitorModel, render_vehicle

PREFIX = "asr-gateway"


def _text(model: MonitorModel) -> str:
    console = Console(record=True, width=160)
    console.print(render_vehicle(model, "car-7", 10.0))
    return console.export_text()


def _state(**fields: object) -> bytes:
    base = {"gateway_state": "NORMAL", "intervention_state": "NONE", "torque_command_nm": 80.0,
            "reference_torque_nm": 260.0, "faults": []}
    return json.dumps({**base, **fields}).encode()


def test_the_yaw_control_line_appears_in_generic_mode_with_its_brake_request() -> None:
    model = MonitorModel(PREFIX)
    model.feed(f"{PREFIX}/car-7/state", _state(
        ysc_active=True, ysc_yaw_moment_nm=-4200.0,
        brake_request_nm=[0.0, 1350.0, 0.0, 0.0]), 9.9)
    model.feed(f"{PREFIX}/car-7/events", json.dumps({
        "event": "intervention.end", "name": "ysc", "time_s": 9.5, "peak_reduction_nm": None,
        "peak_increase_nm": None, "peak_yaw_moment_nm": 5100.0, "duration_s": 0.8}).encode(),
        9.9)
    text = _text(model)
    assert "yaw control ACTIVE" in text
    assert "M -4200.0 Nm" in text
    assert "0.0 / 1350.0 / 0.0 / 0.0 Nm" in text
    assert "5100.0" in text  # the ended intervention's peak yaw moment


def test_no_yaw_control_line_in_the_default_mode() -> None:
    model = MonitorModel(PREFIX)
    model.feed(f"{PREFIX}/car-7/state", _state(ysc_active=None, brake_request_nm=None), 9.9)
    assert "yaw control" not in _text(model)
