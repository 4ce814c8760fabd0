"""``asr-gateway validate LOG``: the vehicle model against a recorded drive (paper section 3).

The log is read with the replay's reader (every python-can format, ``--format``,
``--channel``, ``.gz``), the frames are decoded by the project's codec and the
double-track model is driven with the recorded steering-wheel angle, motor torque and
brake pressure from the recorded initial speed (:mod:`gateway.sim.validation`). Writes
``validate.csv``, ``validate.json`` and ``validate.png``, and prints the metrics.

Exit status: 0 when every threshold held, 1 when one did not (the validation ran; its
result is the failure), 2 for a usage or parameter error, a log that cannot be read or
lacks the needed frames, or a missing ``sim`` extra.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from gateway.commands.extras import require_sim_extra
from gateway.config import ConfigError
from gateway.replay.fleet import log_stem
from gateway.replay.run import READERS, ReplayError, open_log

EXIT_PASS = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
DEFAULT_OUT = Path("build/validate")
# The defaults of gateway.sim.validation.Thresholds, repeated for --help without importing
# numpy (a test holds them equal).
DEFAULT_MAX_RMS_PCT = 5.0
DEFAULT_MAX_PEAK_PCT = 15.0
DEFAULT_MAX_LAG_MS = 30.0
DEFAULT_MAX_SPEED_ERROR_KPH = 3.0


def _positive(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return value


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``validate`` subcommand."""
    p = sub.add_parser(
        "validate",
        help="compare the vehicle model with a recorded drive (yaw rate, lateral acceleration)",
        description=(
            "Drive the double-track vehicle model with the steering-wheel angle, motor "
            "torque and brake pressure of a recorded CAN log (ESP_Steering, INV_Status, "
            "ESP_Dynamics), from the speed of its rear wheels (ESP_WheelSpeeds), and "
            "compare the model's yaw rate and lateral acceleration with the recorded ones: "
            "RMS error, peak error and phase lag (paper section 3, Fig. 8). Writes "
            "validate.csv, validate.json and validate.png. Exit 0 when every threshold "
            "held, 1 when one did not, 2 on a usage error or a log that cannot be used. "
            "Needs the sim extra (numpy, matplotlib)."
        ),
    )
    p.add_argument("log", type=Path, metavar="LOG", help="the log file")
    p.add_argument("--params", type=Path, default=None,
                   help="vehicle parameter file (default: the shipped Doblò-class FEV)")
    p.add_argument("--out", type=Path, default=None,
                   help="output directory (default build/validate/LOG_STEM)")
    p.add_argument("--format", choices=tuple(READERS), default=None,
                   help="the log format, overriding the file suffix")
    p.add_argument("--channel", default=None,
                   help="use only the frames of this bus channel (e.g. can0 for candump, "
                        "0 for the first ASC/BLF channel); default: every channel. Frames "
                        "the log records without a channel are kept.")
    p.add_argument("--mu", type=_positive, default=1.0,
                   help="road friction under every wheel, not in the log (default 1.0, dry)")
    p.add_argument("--start", type=_finite, default=None, metavar="S",
                   help="start of the compared window, s since the log's first frame "
                        "(default: where every needed frame has begun); choose straight "
                        "running before the manoeuvre, the model starts without yaw")
    p.add_argument("--end", type=_finite, default=None, metavar="S",
                   help="end of the compared window, s since the log's first frame")
    p.add_argument("--max-rms-pct", type=_positive, default=DEFAULT_MAX_RMS_PCT,
                   help="largest RMS error, in %% of the recorded signal's RMS, for yaw rate "
                        "and lateral acceleration (default %(default)s)")
    p.add_argument("--max-peak-pct", type=_positive, default=DEFAULT_MAX_PEAK_PCT,
                   help="largest peak error, in %% of the recorded peak (default %(default)s)")
    p.add_argument("--max-lag-ms", type=_positive, default=DEFAULT_MAX_LAG_MS,
                   help="largest phase lag, ms either way (default %(default)s)")
    p.add_argument("--max-speed-error-kph", type=_positive, default=DEFAULT_MAX_SPEED_ERROR_KPH,
                   help="largest difference of the rear-wheel speed, km/h (default "
                        "%(default)s)")
    p.add_argument("--no-plot", action="store_true", help="write no validate.png")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Validate the model against the log of ``args``; see the module docstring."""
    if (missing := require_sim_extra("validate")) is not None:
        return missing
    from gateway.sim.scenarios.runner_support import load_params  # noqa: PLC0415
    from gateway.sim.validation import (  # noqa: PLC0415
        Thresholds,
        ValidationError,
        read_drive,
        validate,
    )
    from gateway.sim.validation.outputs import (  # noqa: PLC0415
        summary_text,
        write_csv,
        write_json,
    )

    try:
        params = load_params(args.params)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_USAGE
    log: Path = args.log
    thresholds = Thresholds(max_rms_pct=args.max_rms_pct, max_peak_pct=args.max_peak_pct,
                            max_lag_ms=args.max_lag_ms,
                            max_speed_error_kph=args.max_speed_error_kph)
    try:
        drive = read_drive(open_log(log, args.format), source=str(log), channel=args.channel)
        result = validate(drive, params, mu=args.mu, start_s=args.start, end_s=args.end,
                          thresholds=thresholds)
    except (ReplayError, ValidationError) as exc:
        print(f"asr-gateway validate: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out_dir: Path = args.out if args.out is not None else DEFAULT_OUT / log_stem(log)
    out_dir.mkdir(parents=True, exist_ok=True)
    run_info = {"params": str(args.params) if args.params is not None else "default",
                "channel": args.channel}
    written = [write_csv(out_dir / "validate.csv", result),
               write_json(out_dir / "validate.json", result, run_info)]
    if not args.no_plot:
        from gateway.sim.validation.plot import plot_validation  # noqa: PLC0415

        written.append(plot_validation(result, out_dir / "validate.png", log.name))
    print(summary_text(result))
    print("wrote " + ", ".join(str(p) for p in written))
    return EXIT_PASS if result.passed else EXIT_FAILED
