"""``asr-gateway check-config FILE``: validate a configuration file.

``asr-gateway check-config --reference`` prints the configuration reference (Markdown),
generated from the pydantic models so that it cannot drift from them.
"""

from __future__ import annotations

import argparse
import stat
import sys
from pathlib import Path

from gateway.commands.ysc_table import load_ysc_gains
from gateway.config import ConfigError, GatewayConfig, load_config
from gateway.config.reference import reference_markdown
from gateway.core.ysc.gains import GainTable
from gateway.service.telemetry.credentials import CredentialsError, read_credentials

EXIT_CONFIG_ERROR = 2


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``check-config`` subcommand."""
    p = sub.add_parser(
        "check-config",
        help="validate a gateway configuration file",
        description=(
            "Validate a gateway TOML configuration file. Prints a short summary and exits 0 "
            "when it is valid; prints each bad field with its value and the reason and "
            "exits 2 when it is not. With MQTT telemetry enabled it also checks the files the "
            "[mqtt] section names: the credentials file must exist, hold a username and a "
            "password, and not be readable by other users; the TLS files must be readable."
        ),
    )
    p.add_argument("file", type=Path, nargs="?",
                   help="the TOML configuration file, e.g. deploy/gateway.toml")
    p.add_argument("--reference", action="store_true",
                   help="print the reference of every configuration field (Markdown) and exit")
    p.set_defaults(func=run)


def summary(cfg: GatewayConfig, ysc_gains: GainTable | None = None) -> str:
    """Describe a valid configuration in a few lines; ``ysc_gains``: its loaded gain table."""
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
        f"  ysc:        {_ysc_summary(cfg, ysc_gains)}",
        f"  mqtt:       {_mqtt_summary(cfg)}",
        f"  logging:    {cfg.logging.level}, format {cfg.logging.format}",
    ]
    return "\n".join(lines)


def _ysc_summary(cfg: GatewayConfig, gains: GainTable | None) -> str:
    if cfg.ysc.mode != "generic":
        return "esp (the production ESP's own yaw control; no GW_BrakeRequest)"
    text = f"generic, gain table {cfg.ysc.gain_table_file}"
    if gains is not None:
        speeds = gains.speeds_mps
        text += (f" ({len(speeds)} rows, {speeds[0]:g}..{speeds[-1]:g} m/s, "
                 f"hash {gains.params_hash[:12]}, matches)")
    return text + f", road friction {cfg.ysc.road_friction:g}"


def _mqtt_summary(cfg: GatewayConfig) -> str:
    q = cfg.mqtt
    if not q.enabled:
        return "disabled"
    security = ("TLS" + (" with client certificate" if q.client_cert_file else "")
                if q.ca_file else "plain TCP")
    auth = "credentials file" if q.credentials_file else "anonymous"
    return (f"{q.host}:{q.port} as {q.topic_prefix}/{q.vehicle_id}, {security}, {auth}, "
            f"state {q.state_rate_hz:g} Hz")


def mqtt_file_problems(cfg: GatewayConfig) -> list[str]:
    """Problems with the files the enabled ``[mqtt]`` section names (none when disabled).

    The credentials file must be usable and not readable by others; the client key must
    not be readable by others either; the CA and certificate files must be readable.
    """
    q = cfg.mqtt
    if not q.enabled:
        return []
    problems = []
    if q.credentials_file:
        try:
            read_credentials(Path(q.credentials_file))
        except CredentialsError as exc:
            problems.append(str(exc))
    for name in ("ca_file", "client_cert_file", "client_key_file"):
        value: str = getattr(q, name)
        if not value:
            continue
        path = Path(value)
        try:
            mode = path.stat().st_mode
            with path.open("rb"):
                pass
        except OSError as exc:
            problems.append(f"mqtt.{name}: cannot read {path}: {exc.strerror or exc}")
            continue
        if name == "client_key_file" and mode & (stat.S_IROTH | stat.S_IWOTH):
            problems.append(f"mqtt.{name}: {path}: mode {stat.S_IMODE(mode):04o} lets every "
                            f"user read the private key; run: chmod o-rw {path}")
    return problems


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
        ysc_gains = load_ysc_gains(cfg, path)
    except ConfigError as exc:
        print(exc.render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    problems = mqtt_file_problems(cfg)
    if problems:
        print(ConfigError(path, problems).render(), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    print(f"{path}: OK")
    print(summary(cfg, ysc_gains))
    return 0
