"""The configuration reference, generated from the pydantic models so it cannot drift.

``asr-gateway check-config --reference`` prints it; the configuration page of the docs
holds it, and a test checks that the page and the models agree.
"""

from __future__ import annotations

import typing
from collections.abc import Iterator
from dataclasses import dataclass

import annotated_types
from pydantic import BaseModel
from pydantic.fields import FieldInfo

from gateway.config.models import GatewayConfig

# Units follow from the field-name suffixes (units are in the names); longest suffix first.
_UNIT_SUFFIXES = (
    ("_radps_per_sqrt_s", "rad/s/√s"),
    ("_rad_per_sqrt_s", "rad/√s"),
    ("_v_s_per_rad", "V·s/rad"),
    ("_n_per_rad", "N/rad"),
    ("_kg_m2", "kg·m²"),
    ("_nm_per_a", "Nm/A"),
    ("_nm_per_s", "Nm/s"),
    ("_cycles", "cycles (10 ms)"),
    ("_frames", "frames"),
    ("_rpm", "rpm"),
    ("_pct", "%"),
    ("_bps", "bit/s"),
    ("_ohm", "Ω"),
    ("_radps", "rad/s"),
    ("_mps2", "m/s²"),
    ("_mps", "m/s"),
    ("_rad", "rad"),
    ("_kg", "kg"),
    ("_m", "m"),
    ("_nm", "Nm"),
    ("_v", "V"),
    ("_kw", "kW"),
    ("_hz", "Hz"),
    ("_a", "A"),
    ("_h", "H"),
    ("_s", "s"),
)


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
