"""``asr-gateway map``: prints the envelope table and draws a PNG."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.cli import main
from gateway.commands.map_cmd import battery_knee_rpm, table_speeds
from gateway.config import SpeedTorqueMapConfig

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def config_file(tmp_path: Path) -> Path:
    """A configuration file with every default (the 100 kW / 260 Nm map)."""
    path = tmp_path / "gateway.toml"
    path.write_text("[speed_torque_map]\nbattery_charge_power_max_kw = 50.0\n",
                    encoding="utf-8")
    return path


def test_prints_the_envelope_table(config_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The table has its header and the 6000 rpm row: 159 Nm motoring, 79.6 Nm regen (battery)."""
    assert main(["map", "--config", str(config_file)]) == 0
    out = capsys.readouterr().out
    assert "speed rpm" in out
    assert "regen limited by" in out
    row = next(line for line in out.splitlines() if line.strip().startswith("6000 "))
    assert row.split()[:6] == ["6000", "159.0", "79.6", "99.9", "50.0", "constant-power"]
    assert row.split()[6] == "battery"
    assert "constant-torque" in out
    assert "fade" in out


def test_writes_a_png(config_file: Path, tmp_path: Path,
                      capsys: pytest.CaptureFixture[str]) -> None:
    """With --out the plot is written: a real PNG of non-trivial size."""
    png = tmp_path / "map.png"
    assert main(["map", "--config", str(config_file), "--out", str(png)]) == 0
    data = png.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 20_000
    assert f"wrote {png}" in capsys.readouterr().out


def test_bad_config_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """An invalid configuration is reported with its field and exit code 2."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[speed_torque_map]\nbattery_charge_power_max_kw = -1\n", encoding="utf-8")
    assert main(["map", "--config", str(bad)]) == 2
    assert "battery_charge_power_max_kw" in capsys.readouterr().err


def test_unwritable_output_exits_1(config_file: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    """A PNG path that cannot be written is an error naming the file, exit code 1."""
    target = tmp_path / "missing-dir" / "map.png"
    assert main(["map", "--config", str(config_file), "--out", str(target)]) == 1
    assert str(target) in capsys.readouterr().err


def test_table_includes_fade_corners_and_battery_knee() -> None:
    """Besides the table rows, the fade corners and the battery knee are listed."""
    cfg = SpeedTorqueMapConfig()
    speeds = table_speeds(cfg)
    assert {150.0, 600.0} <= set(speeds)
    knee = battery_knee_rpm(cfg)
    assert knee is not None
    assert 2380.0 < knee < 2400.0  # 50 kW / 200 Nm = 250 rad/s = 2387 rpm
    assert round(knee, -1) in speeds


def test_no_battery_knee_with_a_large_battery() -> None:
    """A battery that accepts every regen power never limits the envelope."""
    assert battery_knee_rpm(SpeedTorqueMapConfig(battery_charge_power_max_kw=500.0)) is None
