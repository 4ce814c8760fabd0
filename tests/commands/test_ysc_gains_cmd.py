"""``asr-gateway ysc-gains``: designs, prints and writes the gain table the gateway accepts."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.commands.ysc_table import load_ysc_gains
from gateway.config import load_config
from gateway.core.ysc.gains import GainTable, GainTableError, design_hash
from gateway.core.ysc.lqr_design import design_gain_table

REPO = Path(__file__).resolve().parents[2]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
HEAVIER = "[ysc.vehicle]\nmass_kg = 2100.0\nyaw_inertia_kg_m2 = 3600.0\n"
# A fresh interpreter importing the CLI takes about 1 s here; the machine may be 5x slower.
SUBPROCESS_TIMEOUT_S = 60.0

# Runs the CLI with the named packages made unimportable (a None entry in sys.modules is
# what the import system and find_spec treat as absent), prints exit code and output.
_BLOCKED_PROBE = """
import contextlib, io, json, sys
for name in %r:
    sys.modules[name] = None
from gateway.cli import main
from gateway.commands.ysc_table import load_ysc_gains
out, err = io.StringIO(), io.StringIO()
with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
    code = main(json.loads(sys.argv[1]))
print(json.dumps({"code": code, "out": out.getvalue(), "err": err.getvalue()}))
"""


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "gateway.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _row(out: str, speed: str) -> list[str]:
    return next(line.split() for line in out.splitlines() if line.split()[:1] == [speed])


def test_writes_a_table_that_loads_and_matches_its_config(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg_path = _config(tmp_path, HEAVIER)
    out = tmp_path / "gains.json"
    assert main(["ysc-gains", "--config", str(cfg_path), "--out", str(out)]) == 0
    ysc = load_config(cfg_path).ysc
    table = GainTable.from_json(out.read_text(encoding="utf-8"), str(out))
    table.check_matches(ysc, str(out))
    assert table == design_gain_table(ysc)
    printed = capsys.readouterr().out
    assert f"params_hash {design_hash(ysc)}" in printed
    assert f"wrote {out}" in printed
    # The 40 m/s row: speed, km/h, both gains as designed, then the poles.
    k_beta, k_r = table.gains_at(40.0)
    assert _row(printed, "40.0")[:4] == ["40.0", "144", f"{k_beta:.0f}", f"{k_r:.0f}"]


def test_a_table_of_another_vehicle_is_refused(tmp_path: Path) -> None:
    """The file written for the heavier van does not pass for the default configuration."""
    out = tmp_path / "gains.json"
    assert main(["ysc-gains", "--config", str(_config(tmp_path, HEAVIER)),
                 "--out", str(out)]) == 0
    table = GainTable.from_json(out.read_text(encoding="utf-8"), str(out))
    default_cfg = load_config(REPO / "deploy" / "gateway.toml")
    with pytest.raises(GainTableError, match="params_hash"):
        table.check_matches(default_cfg.ysc, str(out))


def test_default_out_is_the_configured_gain_table_file(tmp_path: Path) -> None:
    target = tmp_path / "tables" / "van.json"
    target.parent.mkdir()
    cfg_path = _config(tmp_path, f'[ysc]\nmode = "generic"\ngain_table_file = "{target}"\n')
    assert main(["ysc-gains", "--config", str(cfg_path)]) == 0
    GainTable.from_json(target.read_text(encoding="utf-8"), str(target)).check_matches(
        load_config(cfg_path).ysc, str(target))


def test_a_relative_gain_table_file_lands_where_the_gateway_reads_it(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Next to the configuration file, whatever the working directory; the loader takes it."""
    cfg_dir = tmp_path / "etc"
    cfg_dir.mkdir()
    cfg_path = cfg_dir / "gateway.toml"
    cfg_path.write_text(f'{HEAVIER}[ysc]\nmode = "generic"\ngain_table_file = "van.json"\n',
                        encoding="utf-8")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["ysc-gains", "--config", str(cfg_path)]) == 0
    assert (cfg_dir / "van.json").is_file()
    assert not (elsewhere / "van.json").exists()
    cfg = load_config(cfg_path)
    assert load_ysc_gains(cfg, cfg_path) == design_gain_table(cfg.ysc)


def test_default_out_without_a_configured_file(tmp_path: Path,
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    cfg_path = _config(tmp_path, "")
    monkeypatch.chdir(tmp_path)
    assert main(["ysc-gains", "--config", str(cfg_path)]) == 0
    data = json.loads((tmp_path / "ysc-gains.json").read_text(encoding="utf-8"))
    assert data["params_hash"] == design_hash(load_config(cfg_path).ysc)


def test_writes_the_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    png = tmp_path / "gains.png"
    assert main(["ysc-gains", "--config", str(_config(tmp_path, "")), "--out",
                 str(tmp_path / "g.json"), "--plot", str(png)]) == 0
    data = png.read_bytes()
    assert data.startswith(PNG_SIGNATURE)
    assert len(data) > 20_000
    assert f"wrote {png}" in capsys.readouterr().out


@pytest.mark.parametrize(("text", "field"), [
    ("[ysc.design]\nyaw_moment_max_nm = -1.0\n", "ysc.design.yaw_moment_max_nm"),
    ("[ysc.design]\nspeed_min_mps = 15.0\nspeed_max_mps = 10.0\n", "speed_max_mps"),
    ("[ysc.vehicle]\nmass_kg = 1800.0\nwheelbase_m = 2.7\n", "ysc.vehicle.wheelbase_m"),
], ids=["negative-weight", "speeds-reversed", "unknown-field"])
def test_config_error_exits_2_naming_the_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, field: str) -> None:
    out = tmp_path / "gains.json"
    assert main(["ysc-gains", "--config", str(_config(tmp_path, text)),
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert field in err
    assert str(tmp_path / "gateway.toml") in err
    assert not out.exists()


def test_unwritable_out_exits_1_naming_the_file(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "missing-dir" / "gains.json"
    assert main(["ysc-gains", "--config", str(_config(tmp_path, "")), "--out", str(out)]) == 1
    assert f"cannot write {out}" in capsys.readouterr().err


def test_help_says_what_the_table_is_and_that_a_wrong_hash_is_refused(
        capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["ysc-gains", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "M = k_beta (beta_nom - beta) + k_r (r_nom - r)" in text
    assert "refuses a table whose hash does not match" in text
    assert "pip install 'asr-gateway[sim]'" in text


@pytest.mark.parametrize(("extra_args", "blocked", "expected"), [
    ((), ("numpy", "scipy", "matplotlib"),
     ("asr-gateway ysc-gains: needs scipy: pip install 'asr-gateway[sim]' "
      "(missing: numpy, scipy)\n")),
    (("--plot", "gains.png"), ("matplotlib",),
     ("asr-gateway ysc-gains --plot: needs scipy and matplotlib: pip install "
      "'asr-gateway[sim]' (missing: matplotlib)\n")),
], ids=["no-scipy", "no-matplotlib"])
def test_without_the_extra_it_says_so_and_writes_nothing(
        tmp_path: Path, extra_args: tuple[str, ...], blocked: tuple[str, ...],
        expected: str) -> None:
    out = tmp_path / "gains.json"
    argv = ["ysc-gains", "--config", str(_config(tmp_path, "")), "--out", str(out),
            *extra_args]
    proc = subprocess.run([sys.executable, "-c", _BLOCKED_PROBE % (blocked,), json.dumps(argv)],
                          capture_output=True, text=True, check=False, cwd=tmp_path,
                          timeout=SUBPROCESS_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result == {"code": 2, "out": "", "err": expected}
    assert not out.exists()
    assert not (tmp_path / "gains.png").exists()
