"""``asr-gateway check-config FILE``: validate a configuration file.

``asr-gateway check-config --reference`` prints the configuration reference (Markdown),
generated from the pydantic models so that it cannot drift from them.
"""

from __future__ import annotations

import argparse
import sys
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from gateway.config import ConfigError, GatewayConfig, load_config

EXIT_CONFIG_ERROR = 2

# Units follow from the field-name suffixes (units are in the names); longest suffix first.
_UNIT_SUFFIXES = (
    ("_v_s_per_rad", "V·s/rad"),
    ("_nm_per_a", "Nm/A"),
    ("_nm_per_s", "Nm/s"),
    ("_cycles", "cycles (10 ms)"),
    ("_frames", "frames"),
    ("_rpm", "rpm"),
    ("_pct", "%"),
    ("_bps", "bit/s"),
    ("_ohm", "Ω"),
    ("_nm", "Nm"),
    ("_v", "V"),
    ("_kw", "kW"),
    ("_a", "A"),
    ("_h", "H"),
    ("_s", "s"),
)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``check-config`` subcommand."""
    p = sub.add_parser(
        "check-config",
        help="validate a gateway configuration file",
        description=(
            "Validate a gateway TOML configuration file. Prints a short summary and exits 0 "
            "when it is valid; prints each bad field with its value and the reason and "
            "exits 2 when it is not."
        ),
    )
    p.add_argument("file", type=Path, nargs="?",
                   help="the TOML configuration file, e.g. deploy/gateway.toml")
    p.add_argument("--reference", action="store_true",
                   help="print the reference of every configuration field (Markdown) and exit")
    p.set_defaults(func=run)


def summary(cfg: GatewayConfig) -> str:
    """Describe a valid configuration in a few lines."""
    m = cfg.speed_torque_map
    a = cfg.adaptation
    mo = cfg.motor
    ref = (
        f"fixed {a.fixed_reference_torque_nm:g} Nm" if a.reference == "fixed"
        else "available torque at the present speed (map)"
    )
    peak_motoring = max(p.motoring_torque_nm for p in m.points)
    peak_regen = max(p.regen_torque_nm for p in m.points)
    bus = f"{cfg.can.interface} channel {cfg.can.channel}"
    if cfg.can.interface == "udp_loopback":
        bus += f" port {cfg.can.port} (confined to lo)"
    lines = [
        f"  bus:        {bus} @ {cfg.can.bitrate_bps} bit/s",
        (f"  motor:      K_t {mo.torque_constant_nm_per_a:g} Nm/A, peak {mo.peak_current_a:g} A, "
         f"{mo.peak_power_kw:g} kW, k = {mo.reduction_ratio:g}"),
        (f"  map:        {len(m.points)} rows, 0..{m.max_speed_rpm:g} rpm, "
         f"peak {peak_motoring:g} Nm motoring / {peak_regen:g} Nm regen"),
        (f"  adaptation: mode {a.mode}, reference {ref}, "
         f"slow-path tau {a.slow_path_time_constant_s:g} s, "
         f"recovery {a.recovery_rate_nm_per_s:g} Nm/s"),
        f"  monitor:    {cfg.monitor.tolerance_nm:g} Nm for {cfg.monitor.debounce_s * 1e3:g} ms",
        f"  mqtt:       {'enabled' if cfg.mqtt.enabled else 'disabled'}",
        f"  logging:    {cfg.logging.level}, format {cfg.logging.format}",
    ]
    return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class FieldDoc:
    """One row of the configuration reference."""

    path: str
    type: str
    unit: str
    default: str
    allowed: str
    meaning: str


def _unit(name: str) -> str:
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "-"


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value)  # shortest exact form, always with a decimal point: 220.0, 0.00012
    return str(value)


def _nested_model(annotation: object) -> type[BaseModel] | None:
    for candidate in (annotation, *typing.get_args(annotation)):
        if isinstance(candidate, type) and issubclass(candidate, BaseModel):
            return candidate
    return None


def _type_and_allowed(info: FieldInfo) -> tuple[str, str]:
    annotation = info.annotation
    bounds = []
    for meta in info.metadata:
        if isinstance(meta, annotated_types.Gt):
            bounds.append(f"> {_toml_value(meta.gt)}")
        elif isinstance(meta, annotated_types.Ge):
            bounds.append(f">= {_toml_value(meta.ge)}")
        elif isinstance(meta, annotated_types.Lt):
            bounds.append(f"< {_toml_value(meta.lt)}")
        elif isinstance(meta, annotated_types.Le):
            bounds.append(f"<= {_toml_value(meta.le)}")
        elif isinstance(meta, annotated_types.MinLen):
            if annotation is not str:
                bounds.append(f"at least {meta.min_length} rows")
            elif meta.min_length == 1:
                bounds.append("non-empty")
            else:
                bounds.append(f"at least {meta.min_length} chars")
        elif isinstance(meta, annotated_types.MaxLen):
            bounds.append(f"at most {meta.max_length} chars")
    if typing.get_origin(annotation) is typing.Literal:
        return "string", " \\| ".join(_toml_value(v) for v in typing.get_args(annotation))
    names = {str: "string", int: "integer", float: "float", bool: "boolean"}
    if annotation in names:
        finite = annotation is float and any(
            getattr(m, "allow_inf_nan", True) is False for m in info.metadata)
        return names[annotation], ", ".join(bounds + (["finite"] if finite else []))
    return "array of tables", ", ".join(bounds)


def field_docs(model: type[BaseModel] = GatewayConfig, prefix: str = "") -> Iterator[FieldDoc]:
    """Every leaf field of ``model`` with its path, type, unit, default, bounds and meaning."""
    for name, info in model.model_fields.items():
        path = f"{prefix}{name}"
        nested = _nested_model(info.annotation)
        if nested is not None and typing.get_origin(info.annotation) is not tuple:
            yield from field_docs(nested, f"{path}.")
            continue
        kind, allowed = _type_and_allowed(info)
        if nested is not None:
            rows = info.get_default(call_default_factory=True)
            default = f"{len(rows)} rows (see the example file)"
            yield FieldDoc(path, kind, "-", default, allowed, info.description or "")
            yield from field_docs(nested, f"{path}[].")
            continue
        default = ("required" if info.is_required()
                   else _toml_value(info.get_default(call_default_factory=True)))
        yield FieldDoc(path, kind, _unit(name), default, allowed, info.description or "")


def reference_markdown() -> str:
    """Render the configuration reference as a Markdown table, one row per field."""
    lines = ["| Field | Type | Unit | Default | Allowed | Meaning |",
             "|---|---|---|---|---|---|"]
    lines.extend(
        f"| `{d.path}` | {d.type} | {d.unit} | {d.default} | {d.allowed or '-'} | {d.meaning} |"
        for d in field_docs())
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Validate the file; 0 if valid, 2 with the error on stderr if not."""
    if args.reference:
        print(reference_markdown())
        return 0
    path: Path | None = args.file
    if path is None:
        print("asr-gateway check-config: give a FILE to check (or --reference)", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    try:
        cfg = load_config(path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(f"{path}: OK")
    print(summary(cfg))
    return 0
