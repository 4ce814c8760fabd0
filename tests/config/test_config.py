"""Configuration models and the errors of ``load_config`` for wrong files."""

from __future__ import annotations

import errno
import math
import os
import signal
import tomllib
import typing
from pathlib import Path
from typing import Any
from unittest import mock

import annotated_types
import can
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo

from gateway.config import (
    AdaptationConfig,
    CanConfig,
    ConfigError,
    GatewayConfig,
    MapPoint,
    MotorConfig,
    SpeedTorqueMapConfig,
    load_config,
    parse_config,
)
from gateway.config.loading import MAX_CONFIG_FILE_BYTES
from gateway.config.reference import field_docs
from gateway.service import runner
from gateway.wire.codec import Codec
from gateway.wire.frames import DriveDirection
from gateway.wire.percent import (
    REFERENCE_BIT_NM,
    REFERENCE_FLOOR_NM,
    REFERENCE_MAX_NM,
    quantise_reference_nm,
)
from tests.core.rig import NO_REQUEST, Rig, asr, msr

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "gateway.toml"


def _rows(*rows: tuple[str, str, str]) -> str:
    """TOML for map rows given as (speed_rpm, motoring_torque_nm, regen_torque_nm) literals."""
    return "".join(
        f"[[speed_torque_map.points]]\nspeed_rpm = {s}\nmotoring_torque_nm = {m}\n"
        f"regen_torque_nm = {r}\n"
        for s, m, r in rows
    )


def _error(tmp_path: Path, text: str | bytes) -> ConfigError:
    path = tmp_path / "gateway.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    return caught.value


# (case, file text, the text the message must contain: field path with value, reason)
WRONG_FILES: list[tuple[str, str, str, str]] = [
    ("missing map field",
     _rows(("0", "10.0", "5.0")) + "[[speed_torque_map.points]]\nspeed_rpm = 100.0\n"
     "motoring_torque_nm = 10.0\n",
     "speed_torque_map.points[1].regen_torque_nm", "required field is missing"),
    ("unknown top-level field", "cann = 1\n",
     "cann = 1", "unknown field (not part of the configuration); did you mean 'can'?"),
    ("unknown nested field", '[mqtt]\nhots = "broker"\n',
     "mqtt.hots = 'broker'", "unknown field (not part of the configuration); did you mean 'host'?"),
    ("unknown field in a map row", _rows(("0", "10", "5"), ("100", "10", "5")).replace(
        "regen_torque_nm = 5\n", "regen_torque_nm = 5\nregen_torque = 5\n", 1),
     "speed_torque_map.points[0].regen_torque = 5", "unknown field"),
    ("number as a string", '[can]\nport = "43113"\n',
     "can.port = '43113'", "Input should be a valid integer (got a string)"),
    ("integer as a boolean", "[mqtt]\nenabled = 1\n",
     "mqtt.enabled = 1", "Input should be a valid boolean (got an integer)"),
    ("number instead of a table", "motor = 5\n",
     "motor = 5", "should be a table (got an integer)"),
    ("array instead of a number", "[motor]\nreduction_ratio = [9.6]\n",
     "motor.reduction_ratio = [9.6]", "Input should be a valid number (got an array)"),
    ("non-increasing map speeds", _rows(("0", "10", "5"), ("1000", "10", "5"), ("500", "10", "5")),
     "speed_torque_map.points[2].speed_rpm = 500.0",
     "speeds must be strictly increasing, but row 1 has 1000.0"),
    ("repeated map speed", _rows(("0", "10", "5"), ("0", "10", "5")),
     "speed_torque_map.points[1].speed_rpm = 0.0", "strictly increasing"),
    ("negative torque", _rows(("0", "10", "5"), ("100", "10", "-5.0")),
     "speed_torque_map.points[1].regen_torque_nm = -5.0",
     "Input should be greater than or equal to 0"),
    ("NaN torque", _rows(("0", "nan", "5"), ("100", "10", "5")),
     "speed_torque_map.points[0].motoring_torque_nm = nan", "Input should be a finite number"),
    ("infinite torque", _rows(("0", "10", "5"), ("100", "10", "inf")),
     "speed_torque_map.points[1].regen_torque_nm = inf", "Input should be a finite number"),
    ("one map row", _rows(("0", "10", "5")),
     "speed_torque_map.points = [{", "the table needs at least 2 rows, got 1"),
    ("first row not at 0 rpm", _rows(("10", "10", "5"), ("100", "10", "5")),
     "speed_torque_map.points[0].speed_rpm = 10.0", "the first row must be at speed_rpm = 0"),
    ("map above peak power", _rows(("0", "100", "5"), ("10000", "200", "5")),
     "speed_torque_map.points[1].motoring_torque_nm = 200.0",
     "200 Nm at 10000 rpm is 209.4 kW, above motor.peak_power_kw = 100 kW + 5 %"),
    ("map above peak-current torque",
     "[motor]\ntorque_constant_nm_per_a = 0.5\nback_emf_v_s_per_rad = 0.3333\n",
     "speed_torque_map.points[0].motoring_torque_nm = 260.0",
     "above the 210.0 Nm that motor.peak_current_a (420 A) gives"),
    ("motor constants breaking the power balance", "[motor]\nback_emf_v_s_per_rad = 0.26\n",
     "motor.back_emf_v_s_per_rad = 0.26",
     ("breaks the power balance with torque_constant_nm_per_a = 0.65: amplitude-invariant dq "
      "needs K_t = 1.5 K_b (K_b = 0.4333 V·s/rad for this K_t), off by 40.0 %")),
    ("map row out of the voltage's reach",
     "[motor]\ndc_voltage_min_v = 250.0\n" + _rows(("0", "100.0", "100.0"),
                                                  ("9000", "100.0", "100.0")),
     "speed_torque_map.points[1].motoring_torque_nm = 100.0",
     ("motoring 100 Nm at 9000 rpm is out of the motor's reach at motor.dc_voltage_min_v = "
      "250 V: i_q = 154 A with the most field weakening")),
    ("map between rows out of the voltage's reach", "[motor]\ndc_voltage_min_v = 250.0\n",
     "speed_torque_map.points[3].motoring_torque_nm = 260.0",
     ("motoring 260 Nm at 3083.8 rpm (interpolated between rows 3 and 4) is out of the "
      "motor's reach at motor.dc_voltage_min_v = 250 V")),
    ("peak current below rated", "[motor]\npeak_current_a = 100.0\n",
     "motor.peak_current_a = 100.0", "must not be below rated_current_a (220.0)"),
    ("udp_loopback channel not multicast", '[can]\nchannel = "10.0.0.1"\n',
     "can.channel = '10.0.0.1'", "udp_loopback needs an IPv4 multicast group (224.0.0.0/4)"),
    ("udp_loopback channel IPv6", '[can]\nchannel = "ff15::1"\n',
     "can.channel = 'ff15::1'", "IPv4 multicast group"),
    ("socketcan channel not an interface name",
     '[can]\ninterface = "socketcan"\nchannel = "can0; rm"\n',
     "can.channel = 'can0; rm'", "socketcan needs a network interface name"),
    ("interface unknown", '[can]\ninterface = "udp_multicast"\n',
     "can.interface = 'udp_multicast'",
     "Input should be 'udp_loopback', 'virtual' or 'socketcan'"),
    ("fade end above start", "[speed_torque_map]\nregen_fade_end_rpm = 700.0\n",
     "speed_torque_map.regen_fade_end_rpm = 700.0",
     "must not exceed regen_fade_start_rpm (600.0)"),
    ("mode not mimic or direct", '[adaptation]\nmode = "aggressive"\n',
     "adaptation.mode = 'aggressive'", "Input should be 'mimic' or 'direct'"),
    ("out of range", "[supervision]\nesp_timeout_cycles = 0\n",
     "supervision.esp_timeout_cycles = 0", "Input should be greater than or equal to 1"),
    ("MQTT wildcard in the topic prefix", '[mqtt]\ntopic_prefix = "car/#"\n',
     "mqtt.topic_prefix = 'car/#'", "must not contain the MQTT wildcards"),
    ("TOML syntax error", '[can]\nchannel = "239.74.163.2"\nport = \n',
     "TOML syntax error", "(at line 3, column 8)"),
    # What the service refused at start with a traceback: the reference signal's range.
    ("fixed reference above the signal",
     '[adaptation]\nreference = "fixed"\nfixed_reference_torque_nm = 5000\n',
     "adaptation.fixed_reference_torque_nm = 5000",
     "above the 1000 Nm maximum: the ReferenceTorque signal carries 10..1000 Nm in 0.5 Nm steps"),
    ("fixed reference below the advertised floor",
     '[adaptation]\nreference = "fixed"\nfixed_reference_torque_nm = 0.1\n',
     "adaptation.fixed_reference_torque_nm = 0.1",
     "below the 10 Nm floor (the gateway would advertise 10 Nm instead)"),
    ("fixed reference off the signal's grid", "[adaptation]\nfixed_reference_torque_nm = 260.3\n",
     "adaptation.fixed_reference_torque_nm = 260.3",
     "not on the 0.5 Nm grid (the gateway would advertise 260.5 Nm instead)"),
    ("peak-current torque overflows to inf",
     ("[motor]\ntorque_constant_nm_per_a = 1e308\nback_emf_v_s_per_rad = 6.666666666666667e307\n"
      "peak_current_a = 1e308\n"),
     "motor.peak_current_a = 1e+308",
     "with torque_constant_nm_per_a = 1e+308 it gives inf Nm (eq. 13), above the 10000 Nm"),
    ("peak-current torque above any motor",
     ("[motor]\ntorque_constant_nm_per_a = 100.0\nback_emf_v_s_per_rad = 66.66666666666667\n"
      "peak_current_a = 1000.0\n"),
     "motor.peak_current_a = 1000.0", "it gives 100000 Nm (eq. 13), above the 10000 Nm"),
    ("peak power a unit mistake", "[motor]\npeak_power_kw = 1e306\n",
     "motor.peak_power_kw = 1e+306", "Input should be less than or equal to 10000"),
    ("battery power a unit mistake", "[speed_torque_map]\nbattery_charge_power_max_kw = 5e4\n",
     "speed_torque_map.battery_charge_power_max_kw = 50000.0",
     "Input should be less than or equal to 10000"),
    ("map rows not an array", '[speed_torque_map]\npoints = "none"\n',
     "speed_torque_map.points = 'none'", "should be an array of tables (got a string)"),
    ("key with a newline", '"bad\\nkey" = 1\n',
     '"bad\\nkey" = 1', "unknown field (not part of the configuration)"),
    ("key with a terminal escape", '[mqtt]\n"\\u001b[2Jhost" = "x"\n',
     "mqtt.\"\\u001B[2Jhost\" = 'x'", "unknown field"),
    ("value with a line separator", '[can]\nchannel = "239.1.1.1\\u2028x"\n',
     "can.channel = '239.1.1.1\\u2028x'", "IPv4 multicast group"),
    ("integer beyond TOML's 64 bits", "[can]\nport = 18446744073709551616\n",
     "can.port = (an integer of 65 bits)", "outside the 64-bit range of TOML integers"),
    ("integer too long to read", "[can]\nport = " + "9" * 5000 + "\n",
     "cannot read the TOML: a number of more than", "digits (TOML integers are 64-bit)"),
    ("array nested 3,000 deep", "x = " + "[" * 3000 + "]" * 3000 + "\n",
     "cannot read the TOML: arrays or inline tables nested too deep", "more than 8 are refused"),
    ("tables nested 3,000 deep", "[" + ".".join(["a"] * 3000) + "]\n",
     "a.a.a.a.a.a.a.a = {'a': {'a': {'a': {...}}}}",
     "tables and arrays nested more than 8 levels deep"),
    ("byte order mark", "\ufeff[can]\nport = 43113\n",
     "the file starts with a byte order mark (BOM)", "save it as UTF-8 without BOM"),
]


@pytest.mark.parametrize(("case", "text", "where", "reason"), WRONG_FILES,
                         ids=[c[0] for c in WRONG_FILES])
def test_wrong_file_names_file_field_value_and_reason(
        tmp_path: Path, case: str, text: str, where: str, reason: str) -> None:
    """Each kind of wrong file gives one problem line with the field, the value and why."""
    err = _error(tmp_path, text)
    assert err.path == tmp_path / "gateway.toml"
    rendered = err.render()
    assert rendered.startswith(f"config error in {tmp_path / 'gateway.toml'}:")
    assert len(err.problems) == 1, err.problems
    assert err.problems[0].startswith(where), err.problems[0]
    assert reason in err.problems[0], err.problems[0]


def test_file_not_found(tmp_path: Path) -> None:
    """A missing file is a ConfigError naming the file."""
    with pytest.raises(ConfigError) as caught:
        load_config(tmp_path / "nope.toml")
    assert caught.value.problems == ["file not found"]
    assert str(tmp_path / "nope.toml") in caught.value.render()


def test_file_that_is_not_utf8(tmp_path: Path) -> None:
    """Bytes that are not UTF-8 are reported with their place, not as a traceback."""
    err = _error(tmp_path, b"[can]\nchannel = \"\xff\xfe\"\n")
    assert err.problems == [
        "not UTF-8 text: byte 0xff at line 2, byte 12 (a TOML file is UTF-8)"]
    err = _error(tmp_path, "[can]\n".encode("utf-16"))
    assert err.problems[0].startswith("not UTF-8 text (UTF-16?): byte 0xff at line 1, byte 1")


def test_every_problem_is_listed_and_the_list_fits_one_screen(tmp_path: Path) -> None:
    """Several bad fields are all reported; beyond 20 the rest are counted, not printed."""
    err = _error(tmp_path, '[adaptation]\nmode = "x"\nreference = "y"\n[mqtt]\nport = 0\n')
    assert [p.split(" = ")[0] for p in err.problems] == [
        "adaptation.reference", "adaptation.mode", "mqtt.port"]
    many = "".join(f"unknown_{i} = {i}\n" for i in range(25))
    rendered = _error(tmp_path, many).render().splitlines()
    assert len(rendered) == 1 + 20 + 1
    assert rendered[-1] == "  ... and 5 more"


def test_empty_file_is_all_defaults(tmp_path: Path) -> None:
    """An empty file is valid and equals the model's defaults."""
    path = tmp_path / "empty.toml"
    path.write_text("", encoding="utf-8")
    cfg = load_config(path)
    assert cfg == GatewayConfig()
    assert cfg.can == CanConfig(interface="udp_loopback", channel="239.74.163.2", port=43113)


def test_example_file_sets_every_option_to_its_default() -> None:
    """deploy/gateway.toml loads, equals the defaults, and spells out every field."""
    assert load_config(EXAMPLE) == GatewayConfig()
    data = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))

    def paths(table: dict[str, Any], prefix: str = "") -> set[str]:
        out: set[str] = set()
        for key, value in table.items():
            if isinstance(value, dict):
                out |= paths(value, f"{prefix}{key}.")
            elif isinstance(value, list) and value and isinstance(value[0], dict):
                out.add(f"{prefix}{key}")
                for row in value:
                    out |= paths(row, f"{prefix}{key}[].")
            else:
                out.add(f"{prefix}{key}")
        return out

    assert paths(data) == {d.path for d in field_docs()}
    assert len(data["speed_torque_map"]["points"]) == len(GatewayConfig().speed_torque_map.points)


def test_example_comments_name_every_default() -> None:
    """Each option in the example is preceded by a comment stating its default."""
    lines = EXAMPLE.read_text(encoding="utf-8").splitlines()
    in_points = False
    for i, line in enumerate(lines):
        if line.startswith("[[speed_torque_map.points]]"):
            in_points = True
        elif line.startswith("["):
            in_points = False
        if "=" in line and not line.startswith("#") and not in_points:
            assert lines[i - 1].startswith("# "), line
            assert "Default:" in lines[i - 1], line


def test_models_are_frozen() -> None:
    """Assigning to a loaded configuration raises instead of changing it."""
    cfg = GatewayConfig()
    with pytest.raises(ValidationError, match="frozen"):
        cfg.motor.peak_power_kw = 1.0  # type: ignore[misc]
    with pytest.raises(ValidationError, match="frozen"):
        cfg.can = CanConfig()  # type: ignore[misc]


def test_extra_fields_are_forbidden_in_code_too() -> None:
    """Constructing a model with an unknown keyword fails (a typo cannot pass silently)."""
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        MotorConfig.model_validate({"peak_power_w": 1.0})
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        MapPoint.model_validate(
            {"speed_rpm": 0.0, "motoring_torque_nm": 1.0, "regen_torque_nm": 1.0, "x": 1})


def test_types_are_strict() -> None:
    """A string is never read as a number, but an integer is accepted where a float is due."""
    with pytest.raises(ValidationError):
        MotorConfig.model_validate({"peak_power_kw": "100"})
    assert MotorConfig.model_validate({"peak_power_kw": 100}).peak_power_kw == 100.0


def test_map_rows_from_code_may_be_a_list() -> None:
    """The map table accepts a list of rows (as TOML gives) and stores a tuple."""
    rows = [MapPoint(speed_rpm=0.0, motoring_torque_nm=10.0, regen_torque_nm=5.0),
            MapPoint(speed_rpm=100.0, motoring_torque_nm=10.0, regen_torque_nm=5.0)]
    stm = SpeedTorqueMapConfig.model_validate({"points": rows})
    assert stm.points == tuple(rows)
    assert stm.max_speed_rpm == 100.0


def test_equal_fade_speeds_are_allowed() -> None:
    """regen_fade_end_rpm equal to the start (a step, or 0/0 for no fade) is valid."""
    stm = SpeedTorqueMapConfig(regen_fade_start_rpm=0.0, regen_fade_end_rpm=0.0)
    assert stm.regen_fade_end_rpm == stm.regen_fade_start_rpm


def test_map_within_tolerance_of_peak_power_is_accepted() -> None:
    """A row 4 % above peak power passes with the default 5 % tolerance, fails with 3 %."""
    # 100 kW at 6000 rpm is 159.15 Nm; 165.5 Nm is 4 % above.
    points = [{"speed_rpm": 0.0, "motoring_torque_nm": 165.5, "regen_torque_nm": 10.0},
              {"speed_rpm": 6000.0, "motoring_torque_nm": 165.5, "regen_torque_nm": 10.0}]
    GatewayConfig.model_validate({"speed_torque_map": {"points": points}})
    with pytest.raises(ValidationError, match=r"above motor\.peak_power_kw"):
        GatewayConfig.model_validate(
            {"speed_torque_map": {"points": points, "power_tolerance_pct": 3.0}})


def test_map_reachable_at_its_rows_but_not_between_them_is_refused() -> None:
    """Rows 260 Nm at 3,670 rpm and 79 Nm at 12,000 rpm are each reachable, but the straight
    line between them (237 Nm at 4,711 rpm, 117 kW) is not: the check looks between rows."""
    points = [{"speed_rpm": 0.0, "motoring_torque_nm": 260.0, "regen_torque_nm": 200.0},
              {"speed_rpm": 3670.0, "motoring_torque_nm": 260.0, "regen_torque_nm": 200.0},
              {"speed_rpm": 12000.0, "motoring_torque_nm": 79.0, "regen_torque_nm": 64.0}]
    with pytest.raises(ValidationError, match=(
            r"motoring 237\.4 Nm at 4711\.2 rpm \(interpolated between rows 1 and 2\) is out "
            r"of the motor's reach at motor\.dc_voltage_min_v = 330 V")):
        GatewayConfig.model_validate({"speed_torque_map": {"points": points}})


def test_default_map_is_reachable_with_field_weakening_only() -> None:
    """The default map holds at 330 V with field weakening, but not without the d axis: at
    3,670 rpm and 260 Nm |v| at i_d = 0 is above 0.577 x 330 V."""
    cfg = GatewayConfig()
    motor = cfg.motor
    w_m = 3670.0 * 2.0 * math.pi / 60.0
    iq = 260.0 / motor.torque_constant_nm_per_a
    w_e = motor.pole_pairs * w_m
    v_no_fw = math.hypot(w_e * motor.q_inductance_h * iq,
                         motor.q_resistance_ohm * iq + motor.back_emf_v_s_per_rad * w_m)
    assert v_no_fw > motor.voltage_utilisation * motor.dc_voltage_min_v


def test_power_balance_within_its_tolerance_is_accepted() -> None:
    """K_t 2 % above 1.5 K_b (measured constants differ a little) passes; 4 % does not."""
    MotorConfig(torque_constant_nm_per_a=0.65, back_emf_v_s_per_rad=0.65 / 1.5 / 1.02)
    with pytest.raises(ValidationError, match="breaks the power balance"):
        MotorConfig(torque_constant_nm_per_a=0.65, back_emf_v_s_per_rad=0.65 / 1.5 / 1.04)


@pytest.mark.parametrize("torque_nm", [REFERENCE_FLOOR_NM, 260.5, REFERENCE_MAX_NM])
def test_fixed_reference_on_the_signal_is_accepted(torque_nm: float) -> None:
    """The floor, the maximum and any 0.5 Nm step between them are valid references."""
    cfg = GatewayConfig.model_validate(
        {"adaptation": {"reference": "fixed", "fixed_reference_torque_nm": torque_nm}})
    assert cfg.adaptation.fixed_reference_torque_nm == torque_nm
    assert quantise_reference_nm(torque_nm) == torque_nm  # what is advertised, unchanged


def test_fixed_reference_rule_is_documented_from_the_signal() -> None:
    """The field's description states the range and grid the conversions use."""
    doc = AdaptationConfig.model_fields["fixed_reference_torque_nm"].description or ""
    assert (f"{REFERENCE_FLOOR_NM:g}..{REFERENCE_MAX_NM:g} Nm on the {REFERENCE_BIT_NM:g} Nm "
            "grid") in doc


def test_every_rendered_line_is_printable(tmp_path: Path) -> None:
    """Control, line-separator and bidi characters in the path or a key are escaped."""
    path = tmp_path / "odd\nname\u202e.toml"
    path.write_text('"a\\r\\nb" = 1\n"\\u2028" = 2\n', encoding="utf-8")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    lines = caught.value.render().splitlines()
    assert lines == [f"config error in {tmp_path}/odd\\nname\\u202E.toml:",
                     '  "a\\r\\nb" = 1: unknown field (not part of the configuration)',
                     '  "\\u2028" = 2: unknown field (not part of the configuration)']
    assert all(line.isprintable() for line in lines)


def test_long_key_is_shortened(tmp_path: Path) -> None:
    """A 100,000-character key is shown shortened: the problem stays one readable line."""
    err = _error(tmp_path, "k" * 100_000 + " = 1\n")
    assert err.problems == ["k" * 57 + "... = 1: unknown field (not part of the configuration)"]


def test_data_from_code_is_checked_for_depth_and_integer_range() -> None:
    """parse_config refuses nesting and integers no TOML file may hold, whoever parsed them."""
    deep: list[object] = []
    for _ in range(5000):
        deep = [deep]
    with pytest.raises(ConfigError) as caught:
        parse_config({"x": deep}, Path("x.toml"))
    assert caught.value.problems == [
        ("x[0][0][0][0][0][0][0] = [[[[...]]]]: tables and arrays nested more than 8 levels "
         "deep (no field is deeper than 4)")]
    with pytest.raises(ConfigError) as caught:
        parse_config({"supervision": {"error_bound": -(2**80)}}, Path("x.toml"))
    assert caught.value.problems == [("supervision.error_bound = (an integer of 81 bits): "
                                      "outside the 64-bit range of TOML integers")]


def test_file_at_the_size_bound_is_read_and_one_byte_more_is_refused(tmp_path: Path) -> None:
    """A file of exactly MAX_CONFIG_FILE_BYTES loads; one byte more is refused unread."""
    path = tmp_path / "padded.toml"
    path.write_bytes(b"#" * (MAX_CONFIG_FILE_BYTES - 1) + b"\n")
    assert load_config(path) == GatewayConfig()
    path.write_bytes(b"#" * MAX_CONFIG_FILE_BYTES + b"\n")
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert caught.value.problems == [
        (f"the file is {MAX_CONFIG_FILE_BYTES + 1} bytes, above the {MAX_CONFIG_FILE_BYTES} "
         "bytes a configuration file may have (is this the right file?)")]


def test_unreadable_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A file without read permission: one line saying so (root reads anything, so as
    root the refusal of open() is simulated)."""
    path = tmp_path / "secret.toml"
    path.write_text("", encoding="utf-8")
    path.chmod(0)
    if os.geteuid() == 0:
        real_open = os.open

        def refuse(file: Any, flags: int, *args: Any, **kwargs: Any) -> int:
            if Path(file) == path:
                raise PermissionError(errno.EACCES, "Permission denied")
            return real_open(file, flags, *args, **kwargs)

        monkeypatch.setattr(os, "open", refuse)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    assert caught.value.problems == ["cannot read file: permission denied"]


# --- check-config accepts only what the service can start with -------------------------

_CODEC = Codec()
_EXTREME_FLOATS = (0.0, -0.0, -1.0, 5e-324, 1e-300, 0.1, 1e6, 1e154, 1e308,
                   1.7976931348623157e308, math.inf, -math.inf, math.nan)
_EXTREME_INTS = (0, -1, 1, 2**31, 2**63 - 1, -(2**63))


def _bounds(info: FieldInfo) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for meta in info.metadata:
        if isinstance(meta, annotated_types.Gt):
            out.update(min_value=meta.gt, exclude_min=True)
        elif isinstance(meta, annotated_types.Ge):
            out.update(min_value=meta.ge)
        elif isinstance(meta, annotated_types.Lt):
            out.update(max_value=meta.lt, exclude_max=True)
        elif isinstance(meta, annotated_types.Le):
            out.update(max_value=meta.le)
    return out


def _values(info: FieldInfo) -> st.SearchStrategy[object] | None:
    """Values for one scalar field: near its default, inside its bounds, anything, extremes."""
    annotation = info.annotation
    default = info.get_default(call_default_factory=True)
    if typing.get_origin(annotation) is typing.Literal:
        return st.sampled_from(typing.get_args(annotation))
    if annotation is float:
        return st.one_of(st.floats(0.5, 2.0).map(lambda f: default * f),
                         st.floats(allow_nan=False, **_bounds(info)), st.floats(),
                         st.sampled_from(_EXTREME_FLOATS))
    if annotation is int:
        inside = {k: v for k, v in _bounds(info).items() if not k.startswith("exclude")}
        return st.one_of(st.integers(**inside), st.sampled_from(_EXTREME_INTS))
    return None  # strings and booleans: the bus and telemetry, not the core


# Every scalar field the core may read, as (table, field, values).
_SCALARS = [
    (table, name, values)
    for table, section in GatewayConfig.model_fields.items()
    if table not in {"can", "mqtt", "logging"}
    for name, info in typing.cast("type[BaseModel]", section.annotation).model_fields.items()
    if (values := _values(info)) is not None
]
# Mostly on the signal's grid (and so often valid), else anything near or far from it.
_ON_GRID = st.integers(20, 2000).map(lambda steps: steps * 0.5)
_REFERENCES = st.one_of(_ON_GRID, _ON_GRID, _ON_GRID, _ON_GRID,
                        st.integers(0, 2400).map(lambda steps: steps * 0.5),
                        st.floats(0.0, 2000.0), st.sampled_from(_EXTREME_FLOATS))
_DEFAULT_ROWS = GatewayConfig().speed_torque_map.points
# The default map scaled in speed and torque (mostly valid), or rows of anything.
_SCALED_ROWS = st.tuples(st.floats(0.01, 1.5), st.floats(0.01, 1.0)).map(
    lambda scale: [(p.speed_rpm * scale[0], p.motoring_torque_nm * scale[1],
                    p.regen_torque_nm * scale[1]) for p in _DEFAULT_ROWS])
_WILD_ROWS = st.lists(
    st.tuples(st.floats(1e-3, 2e4) | st.sampled_from(_EXTREME_FLOATS),
              st.floats(0.0, 600.0) | st.sampled_from(_EXTREME_FLOATS),
              st.floats(0.0, 600.0) | st.sampled_from(_EXTREME_FLOATS)),
    min_size=1, max_size=6).map(
        lambda rows: [(sum(r[0] for r in rows[:i]), m, g) for i, (_, m, g) in enumerate(rows)])


@st.composite
def _config_data(draw: st.DrawFn) -> dict[str, Any]:
    """A configuration that differs from the defaults in a few fields, often wildly."""
    data: dict[str, Any] = {"adaptation": {
        "reference": draw(st.sampled_from(["fixed", "available"])),
        "fixed_reference_torque_nm": draw(_REFERENCES)}}
    for i in draw(st.lists(st.integers(0, len(_SCALARS) - 1), max_size=3, unique=True)):
        table, name, values = _SCALARS[i]
        data.setdefault(table, {})[name] = draw(values)
    rows = draw(st.one_of(st.none(), st.none(), _SCALED_ROWS, _WILD_ROWS))
    if rows is not None:
        data.setdefault("speed_torque_map", {})["points"] = [
            {"speed_rpm": s, "motoring_torque_nm": m, "regen_torque_nm": g} for s, m, g in rows]
    return data


@given(_config_data())
def test_what_check_config_accepts_the_service_starts_with(data: dict[str, Any]) -> None:
    """Parity of check-config and run: a configuration the validation accepts builds the
    service (core, codec, bridge) and every frame the core produces at start encodes.

    Refused configurations only have to be refused with printable problem lines.
    """
    try:
        cfg = parse_config(data, Path("gateway.toml"))
    except ConfigError as exc:
        refusal = exc.render().splitlines()
    else:
        refusal = []
    if refusal:
        assert len(refusal) >= 2
        assert all(line.isprintable() for line in refusal)
        return

    def no_bus() -> can.BusABC:
        raise AssertionError("the bus is not opened here")

    with mock.patch.object(runner, "Codec", return_value=_CODEC):
        bridge, _ = runner.build_bridge(cfg, {}, bus_factory=no_bus)
    rig = Rig(cfg)
    rig.core = bridge.node.core  # the service's own core, built from the same configuration
    max_rpm = cfg.speed_torque_map.max_speed_rpm
    # Standstill, inside, at and above the map, then reversing; no request, ASR, MSR.
    for speed_rpm, request in [(0.0, NO_REQUEST), (max_rpm / 2, asr(40.0, 60.0)),
                               (max_rpm, msr(20.0)), (max_rpm * 1.5, asr(0.0, 0.0)),
                               (-max_rpm / 2, NO_REQUEST)]:
        rig.speed_rpm, rig.request = speed_rpm, request
        rig.direction = DriveDirection.REVERSE if speed_rpm < 0 else DriveDirection.FORWARD
        rig.run(0.05)
    for index, out in enumerate(rig.outputs):
        bridge.node._cycle_frames(out, index, diag=True)
    assert bridge.counters.encode_errors == 0


def test_crlf_line_ends_are_read_like_lf(tmp_path: Path) -> None:
    """A file saved with CRLF line ends (TOML allows them) gives the same configuration."""
    path = tmp_path / "crlf.toml"
    path.write_bytes(EXAMPLE.read_bytes().replace(b"\n", b"\r\n"))
    assert load_config(path) == load_config(EXAMPLE)


def test_fifo_swapped_in_after_the_check_does_not_block(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A FIFO that replaces the file between the type check and open(): opened without
    waiting for a writer, and refused by the check on the open file."""
    regular = tmp_path / "regular.toml"
    regular.write_text("", encoding="utf-8")
    fifo = tmp_path / "gateway.toml"
    os.mkfifo(fifo)
    real_stat = Path.stat

    def stat_before_the_swap(self: Path, **kwargs: Any) -> os.stat_result:
        return real_stat(regular if self == fifo else self, **kwargs)

    def blocked(_signum: int, _frame: object) -> None:
        raise TimeoutError("open() waited for a writer")

    monkeypatch.setattr(Path, "stat", stat_before_the_swap)
    previous = signal.signal(signal.SIGALRM, blocked)
    signal.setitimer(signal.ITIMER_REAL, 5.0)  # a blocking open fails the test, not hangs it
    try:
        with pytest.raises(ConfigError) as caught:
            load_config(fifo)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    assert caught.value.problems == ["not a regular file but a FIFO (named pipe)"]
