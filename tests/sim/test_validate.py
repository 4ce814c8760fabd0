"""``asr-gateway validate``: the model against a drive recorded from the model itself.

The log comes from the offline closed loop (``run_offline`` with a bus log, what
``asr-gateway sim swd --bus-log`` writes): a sine with dwell at 80 km/h, 60 deg
(A = 20 deg, 3 A), peaking at about 0.6 g, past the linear range. Validated with the
parameters it was recorded with, the model must reproduce it to within what the log
loses; with the cornering stiffness 20 % low it must clearly not, and the verdict fails.

Why the matched error is not zero, and the bounds:

* the DBC quantises what the ESP sends: yaw rate in 0.01 deg/s steps, lateral
  acceleration in 0.05 m/s^2 steps (uniform rounding error: RMS step/sqrt(12), 0.0029
  deg/s and 0.014 m/s^2; at most half a step, 0.025 m/s^2), the steering-wheel angle in
  0.1 deg, the motor torque in 0.25 Nm and the wheel speeds in 0.05 km/h;
* the frames come every 10 ms: the model gets the steering angle and the motor torque
  interpolated between them, where the recording's model had them every 1 ms;
* the initial speed is the rear wheels' speed at the first frame, 0.1 km/h below the
  run's 80 km/h (the wheels settle their rolling slip in the first step).

Measured (the loop is deterministic, so every run gives the same figures): yaw rate RMS
0.004 deg/s (0.05 % of its RMS), peak 0.016 deg/s; lateral acceleration RMS 0.009 m/s^2
(0.35 %), peak 0.030 m/s^2; lags under 0.1 ms; speed 0.14 km/h. The bounds below are
about four times those, so a model change that keeps the recording and the validation
consistent passes, and one that breaks the chain (an input a frame late gives 12 ms of
lag and 4 % RMS) does not. With the stiffness at 80 %: yaw RMS 6.4 %, lateral 11.6 %,
lateral lag +25 ms.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest

from gateway.cli import main
from gateway.commands import validate_cmd
from gateway.sim.params import VehicleParams, default_params_text, default_vehicle_params
from gateway.sim.run.offline import run_offline
from gateway.sim.scenarios import SCENARIOS
from gateway.sim.scenarios.base import ScenarioOptions
from gateway.sim.validation import Thresholds, ValidationError, read_drive, validate
from gateway.sim.validation.compare import phase_lag_ms
from gateway.sim.validation.outputs import column_reference_markdown
from gateway.transport.logfile import BusLog
from gateway.wire.codec import Codec
from gateway.wire.frames import EspDynamics, EspSteering, InverterStatus

SWD_A_DEG = 20.0
SWD_AMPLITUDE = 3.0  # x A: 60 deg at the steering wheel
STIFFNESS_SCALE = 0.8  # the perturbed case: cornering stiffness -20 %

# Matched case (see the module notes for why these and not zero).
YAW_RMS_MAX_DPS = 0.02
YAW_PEAK_MAX_DPS = 0.06
LAT_RMS_MAX_MPS2 = 0.03  # twice the quantisation's RMS
LAT_PEAK_MAX_MPS2 = 0.08
RMS_PCT_MAX = 1.0
LAG_MAX_MS = 1.0  # a tenth of the frame period
SPEED_ERROR_MAX_KPH = 0.5
# Perturbed case: "clearly not near zero" is at least four times the matched bound.
PERTURBED_RMS_PCT_MIN = 4.0 * RMS_PCT_MAX


def perturbed(params: VehicleParams, scale: float) -> VehicleParams:
    """``params`` with both axles' cornering stiffness times ``scale``."""
    lat = params.tyres.lateral
    lateral = lat.model_copy(update={
        "cornering_stiffness_front_n_per_rad": lat.cornering_stiffness_front_n_per_rad * scale,
        "cornering_stiffness_rear_n_per_rad": lat.cornering_stiffness_rear_n_per_rad * scale,
    })
    return params.model_copy(update={"tyres": params.tyres.model_copy(
        update={"lateral": lateral})})


@pytest.fixture(scope="module")
def swd_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A candump log of the whole closed loop of a sine with dwell, default parameters."""
    path = tmp_path_factory.mktemp("validate") / "swd.log"
    options = ScenarioOptions(swa_a_deg=SWD_A_DEG, amplitude=SWD_AMPLITUDE)
    with BusLog(path) as log:
        run_offline(SCENARIOS["swd"], options, params=default_vehicle_params(), bus_log=log)
    return path


@pytest.fixture(scope="module")
def perturbed_params_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped parameter file with both cornering stiffnesses 20 % low."""
    text = default_params_text()
    lat = default_vehicle_params().tyres.lateral
    for key in ("cornering_stiffness_front_n_per_rad", "cornering_stiffness_rear_n_per_rad"):
        pattern = re.compile(rf"({key}\s*=\s*\{{\s*value\s*=\s*)([0-9.eE+-]+)")
        assert len(pattern.findall(text)) == 1, key
        value = float(getattr(lat, key)) * STIFFNESS_SCALE
        text = pattern.sub(rf"\g<1>{value!r}", text)
    path = tmp_path_factory.mktemp("params") / "soft_tyres.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _rewrite(src: Path, dst: Path, keep: Callable[[can.Message], can.Message | None]) -> Path:
    """Copy the log ``src`` to ``dst`` through ``keep`` (None drops a frame)."""
    with can.LogReader(src) as reader, can.Logger(dst) as writer:
        for msg in reader:
            out = keep(msg)
            if out is not None:
                writer.on_message_received(out)
    return dst


def test_matched_parameters_reproduce_the_recorded_drive(swd_log: Path) -> None:
    """Same parameters as the recording: errors at the sensor quantisation, no lag."""
    drive = read_drive(can.LogReader(swd_log), source=str(swd_log))
    result = validate(drive, default_vehicle_params())
    yaw, lat = result.yaw_rate, result.lat_accel
    # The manoeuvre happened: the comparison is not of two flat lines.
    assert yaw.recorded_peak > 10.0
    assert lat.recorded_peak > 4.0
    assert yaw.rms_error <= YAW_RMS_MAX_DPS
    assert yaw.peak_error <= YAW_PEAK_MAX_DPS
    assert lat.rms_error <= LAT_RMS_MAX_MPS2
    assert lat.peak_error <= LAT_PEAK_MAX_MPS2
    assert yaw.rms_error_pct <= RMS_PCT_MAX
    assert lat.rms_error_pct <= RMS_PCT_MAX
    assert abs(yaw.lag_ms) <= LAG_MAX_MS
    assert abs(lat.lag_ms) <= LAG_MAX_MS
    assert result.speed_error_max_kph <= SPEED_ERROR_MAX_KPH
    assert result.passed, result.failures
    # Every frame of the four needed messages decoded; the window is the whole drive.
    assert not drive.stats.rejected
    assert result.end_s - result.start_s > 5.0


def test_cornering_stiffness_20_pct_low_fails(swd_log: Path) -> None:
    """Softer tyres: a lower, later yaw and lateral response, far beyond the matched case."""
    drive = read_drive(can.LogReader(swd_log), source=str(swd_log))
    result = validate(drive, perturbed(default_vehicle_params(), STIFFNESS_SCALE))
    yaw, lat = result.yaw_rate, result.lat_accel
    assert yaw.rms_error_pct >= PERTURBED_RMS_PCT_MIN
    assert lat.rms_error_pct >= PERTURBED_RMS_PCT_MIN
    assert yaw.rms_error >= 10 * YAW_RMS_MAX_DPS
    assert lat.rms_error >= 5 * LAT_RMS_MAX_MPS2
    # Less stiff tyres build their side force later: the model lags the recording.
    assert lat.lag_ms > 5 * LAG_MAX_MS
    # The default limits fail it: the lateral acceleration, the more sensitive of the two
    # (its RMS error is about twice the yaw rate's, in %), by more than twice the limit.
    assert not result.passed
    assert lat.rms_error_pct > 2 * Thresholds().max_rms_pct
    assert any(f.startswith("lateral acceleration: RMS error") for f in result.failures)


def test_cli_writes_csv_json_png_and_passes(swd_log: Path, tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    """``validate LOG``: exit 0, the three files, the JSON the same metrics as the API."""
    out = tmp_path / "out"
    assert main(["validate", str(swd_log), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "verdict: PASS" in printed
    report = json.loads((out / "validate.json").read_text(encoding="utf-8"))
    assert report["passed"] is True
    assert report["failures"] == []
    assert report["params"] == "default"
    api = validate(read_drive(can.LogReader(swd_log), source=str(swd_log)),
                   default_vehicle_params())
    assert report["yaw_rate"]["rms_error"] == pytest.approx(api.yaw_rate.rms_error)
    assert report["lat_accel"]["phase_lag_ms"] == pytest.approx(api.lat_accel.lag_ms)
    assert report["frames"]["used"]["ESP_Dynamics"] == api.drive.stats.used["ESP_Dynamics"]
    rows = np.genfromtxt(out / "validate.csv", delimiter=",", names=True)
    assert rows.size == api.t_s.size
    assert np.allclose(rows["yaw_rate_simulated_dps"], api.yaw_simulated_dps, atol=1e-4)
    assert (out / "validate.png").stat().st_size > 0


def test_cli_perturbed_params_file_fails(swd_log: Path, perturbed_params_file: Path,
                                         tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """``--params`` with soft tyres: exit 1, the failures printed and in the JSON."""
    out = tmp_path / "out"
    code = main(["validate", str(swd_log), "--params", str(perturbed_params_file),
                 "--out", str(out), "--no-plot"])
    assert code == validate_cmd.EXIT_FAILED
    printed = capsys.readouterr().out
    assert "verdict: FAIL" in printed
    assert "lateral acceleration: RMS error" in printed
    report = json.loads((out / "validate.json").read_text(encoding="utf-8"))
    assert report["passed"] is False
    assert report["yaw_rate"]["rms_error_pct_of_recorded_rms"] >= PERTURBED_RMS_PCT_MIN
    assert not (out / "validate.png").exists()


def test_looser_thresholds_pass_the_perturbed_case(swd_log: Path) -> None:
    """The verdict follows the thresholds: limits above the soft tyres' errors pass them."""
    drive = read_drive(can.LogReader(swd_log), source=str(swd_log))
    loose = Thresholds(max_rms_pct=20.0, max_peak_pct=40.0, max_lag_ms=60.0)
    assert validate(drive, perturbed(default_vehicle_params(), STIFFNESS_SCALE),
                    thresholds=loose).passed


def test_log_without_the_needed_frames_names_them(swd_log: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """No ESP_Steering and no INV_Status: one line naming both, with ids, exit 2."""
    codec = Codec()
    drop = {codec.frame_id(EspSteering), codec.frame_id(InverterStatus)}
    log = _rewrite(swd_log, tmp_path / "partial.log",
                   lambda m: None if m.arbitration_id in drop else m)
    with pytest.raises(ValidationError) as info:
        read_drive(can.LogReader(log), source=str(log))
    text = str(info.value)
    assert "ESP_Steering (0x0B2, 0 valid) for the steering-wheel angle" in text
    assert "INV_Status (0x110, 0 valid) for the motor torque" in text
    assert "ESP_Dynamics" not in text
    assert "ESP_WheelSpeeds" not in text
    assert main(["validate", str(log), "--out", str(tmp_path / "out")]) == validate_cmd.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.startswith(f"asr-gateway validate: {log}: the log lacks the frames")
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_corrupt_frames_are_left_out_and_named(swd_log: Path, tmp_path: Path) -> None:
    """Every ESP_Dynamics frame with a broken CRC: the error says how many and why."""
    dyn_id = Codec().frame_id(EspDynamics)

    def corrupt(msg: can.Message) -> can.Message:
        if msg.arbitration_id == dyn_id:
            msg.data[7] ^= 0x01  # a payload bit the CRC covers
        return msg

    log = _rewrite(swd_log, tmp_path / "corrupt.log", corrupt)
    with pytest.raises(ValidationError, match=r"ESP_Dynamics \(0x0B1, 0 valid, rejected: "
                                              r"\d+ CRC\) for the recorded yaw rate"):
        read_drive(can.LogReader(log), source=str(log))


def test_other_channel_and_no_manoeuvre_are_errors(swd_log: Path) -> None:
    """A channel not in the log, and a window of straight running, each say what is wrong."""
    with pytest.raises(ValidationError, match=r"no frames on channel 'can1' "
                                              r"\(channels in the log: can0\)"):
        read_drive(can.LogReader(swd_log), source=str(swd_log), channel="can1")
    drive = read_drive(can.LogReader(swd_log), source=str(swd_log), channel="can0")
    # The sine starts after the 2 s settle phase: before it the car runs straight.
    with pytest.raises(ValidationError, match="no manoeuvre to compare"):
        validate(drive, default_vehicle_params(), end_s=1.9)
    with pytest.raises(ValidationError, match="shorter than 1 s"):
        validate(drive, default_vehicle_params(), start_s=3.0, end_s=3.5)


def test_format_option_overrides_the_suffix(swd_log: Path, tmp_path: Path) -> None:
    """A candump log under another name reads with ``--format log``, as the replay does."""
    renamed = tmp_path / "drive.txt"
    renamed.write_bytes(swd_log.read_bytes())
    out = tmp_path / "out"
    assert main(["validate", str(renamed), "--format", "log", "--channel", "can0",
                 "--out", str(out), "--no-plot"]) == validate_cmd.EXIT_PASS
    assert json.loads((out / "validate.json").read_text(encoding="utf-8"))["channel"] == "can0"
    assert main(["validate", str(renamed), "--out", str(out)]) == validate_cmd.EXIT_USAGE


def test_unreadable_log_is_a_usage_error(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A missing file goes through the replay's reader: one line, exit 2."""
    missing = tmp_path / "nope.log"
    assert main(["validate", str(missing)]) == validate_cmd.EXIT_USAGE
    assert capsys.readouterr().err == f"asr-gateway validate: {missing}: no such file\n"


@pytest.mark.parametrize("delay_ms", [-37.0, 0.0, 12.5, 80.0])
def test_phase_lag_of_a_delayed_signal(delay_ms: float) -> None:
    """A 0.7 Hz burst delayed by a known time: the lag is found to well under 1 ms."""
    t = np.arange(0.0, 6.0, 0.01)

    def burst(time_s: np.ndarray) -> np.ndarray:
        on = (time_s > 2.0) & (time_s < 2.0 + 1 / 0.7)
        return np.where(on, np.sin(2 * np.pi * 0.7 * (time_s - 2.0)), 0.0)

    sim_t = np.arange(0.0, 6.0, 0.001)
    lag = phase_lag_ms(t, burst(t), sim_t, burst(sim_t - delay_ms / 1000.0))
    assert lag == pytest.approx(delay_ms, abs=0.5)


def test_cli_defaults_are_the_threshold_defaults() -> None:
    """The --help defaults (kept numpy-free in the command) equal :class:`Thresholds`."""
    th = Thresholds()
    cli = (validate_cmd.DEFAULT_MAX_RMS_PCT, validate_cmd.DEFAULT_MAX_PEAK_PCT,
           validate_cmd.DEFAULT_MAX_LAG_MS, validate_cmd.DEFAULT_MAX_SPEED_ERROR_KPH)
    assert cli == (th.max_rms_pct, th.max_peak_pct, th.max_lag_ms, th.max_speed_error_kph)


def test_csv_columns_are_documented() -> None:
    """The validate.csv column reference generated from the writer is on the docs page."""
    page = (Path(__file__).resolve().parents[2] / "docs" / "validate.md").read_text(
        encoding="utf-8")
    missing = [line for line in column_reference_markdown().splitlines() if line not in page]
    assert not missing, f"docs/validate.md lacks {missing}"
