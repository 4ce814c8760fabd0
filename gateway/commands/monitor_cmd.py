"""``asr-gateway monitor --broker URL [--vehicle ID]``: a live terminal view of the telemetry.

A lab tool, and the only MQTT subscriber in the project: it runs beside the gateway,
never inside it. Without ``--vehicle`` it lists the vehicles seen under the prefix
(status, state, last message); with it, one vehicle's state, its torques as bars, the
last interventions and its health. The view is drawn with rich; the model behind it
(:class:`MonitorModel`) is plain data, fed one message at a time.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import json
import ssl
import sys
import time
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiomqtt
from rich.console import Console, ConsoleRenderable, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from gateway.service.telemetry.credentials import CredentialsError, read_credentials

EXIT_USAGE = 2
EXIT_BROKER = 1
DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}
REFRESH_PER_S = 4  # the eye does not need more; state arrives at up to 50 Hz
LAST_EVENTS = 8  # interventions and faults kept for the view
BAR_WIDTH = 30  # characters of a torque bar
# Full scale of the torque bars (Nm): the reference torque a vehicle advertises, or this
# before its first state message.
DEFAULT_SCALE_NM = 260.0
# A vehicle whose last message is older than this is shown as quiet (s).
QUIET_AFTER_S = 3.0


@dataclass
class VehicleView:
    """What the monitor knows of one vehicle."""

    vehicle_id: str
    status: str = "?"
    version: str = ""
    state: dict[str, Any] | None = None
    health: dict[str, Any] | None = None
    events: collections.deque[dict[str, Any]] = field(
        default_factory=lambda: collections.deque(maxlen=LAST_EVENTS))
    last_seen_s: float = 0.0
    messages: int = 0


class MonitorModel:
    """Telemetry messages by vehicle; :meth:`feed` takes one (topic, payload)."""

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.vehicles: dict[str, VehicleView] = {}
        self.bad_messages = 0

    def feed(self, topic: str, payload: bytes, now_s: float) -> None:
        """Take one message received at ``now_s`` (monotonic s); ignore what is not ours."""
        head = self.prefix + "/"
        if not topic.startswith(head):
            return
        parts = topic[len(head):].split("/")
        if len(parts) != 2:  # <vehicle_id>/<kind>
            return
        vehicle_id, kind = parts
        try:
            data = json.loads(payload)
        except (json.JSONDecodeError, UnicodeDecodeError):
            self.bad_messages += 1
            return
        if not isinstance(data, dict):
            self.bad_messages += 1
            return
        view = self.vehicles.setdefault(vehicle_id, VehicleView(vehicle_id))
        view.last_seen_s = now_s
        view.messages += 1
        if kind == "status":
            view.status = str(data.get("status", "?"))
            view.version = str(data.get("gateway_version", ""))
        elif kind == "state":
            view.state = data
        elif kind == "health":
            view.health = data
        elif kind == "events":
            view.events.append(data)


def _bar(value: float | None, scale: float, style: str) -> Text:
    if value is None:
        return Text("n/a".ljust(BAR_WIDTH), style="dim")
    filled = round(min(abs(value) / scale, 1.0) * BAR_WIDTH) if scale > 0 else 0
    return Text("█" * filled + "·" * (BAR_WIDTH - filled), style=style)


def _num(value: object, fmt: str = ".1f") -> str:
    return format(value, fmt) if isinstance(value, int | float) else "n/a"


def render_vehicles(model: MonitorModel, now_s: float) -> Table:
    """Build the table of every vehicle seen: status, gateway state, last message's age."""
    table = Table(title=f"vehicles under {model.prefix}/", expand=False)
    for column in ("vehicle", "status", "state", "intervention", "torque Nm", "last seen"):
        table.add_column(column)
    for vid in sorted(model.vehicles):
        v = model.vehicles[vid]
        s = v.state or {}
        age = now_s - v.last_seen_s
        table.add_row(vid, Text(v.status, style="green" if v.status == "online" else "red"),
                      str(s.get("gateway_state", "?")), str(s.get("intervention_state", "?")),
                      _num(s.get("torque_command_nm")),
                      f"{age:.1f} s ago" + (" (quiet)" if age > QUIET_AFTER_S else ""))
    if not model.vehicles:
        table.caption = "no vehicle seen yet"
    return table


def render_vehicle(model: MonitorModel, vehicle_id: str, now_s: float) -> Group:
    """Build the view of one vehicle: state and torques as bars, the last interventions, health."""
    v = model.vehicles.get(vehicle_id)
    if v is None:
        return Group(Text(f"waiting for {model.prefix}/{vehicle_id}/... "
                          f"({len(model.vehicles)} other vehicle(s) seen)"))
    s = v.state or {}
    scale = float(s.get("reference_torque_nm") or DEFAULT_SCALE_NM)
    head = Text.assemble(
        (f"{vehicle_id}  ", "bold"),
        (v.status, "green" if v.status == "online" else "red"),
        f"  gateway {v.version}  state ", (str(s.get("gateway_state", "?")), "bold"),
        "  intervention ", (str(s.get("intervention_state", "?")), "bold yellow"),
        f"  last message {now_s - v.last_seen_s:.1f} s ago")
    torques = Table.grid(padding=(0, 1))
    for label, key, style in (("command", "torque_command_nm", "cyan"),
                              ("actual", "actual_torque_nm", "green"),
                              ("driver demand", "driver_demand_nm", "white"),
                              ("ASR limit", "asr_limit_nm", "yellow")):
        value = s.get(key)
        torques.add_row(label, _bar(value, scale, style), f"{_num(value)} Nm")
    faults = ", ".join(s.get("faults") or []) or "none"
    lines: list[ConsoleRenderable] = [torques, Text(
        f"ASR ack {s.get('asr_ack', '?')}  MSR ack {s.get('msr_ack', '?')}  faults: {faults}"
        f"  rx errors {s.get('rx_error_count', '?')}")]
    if s.get("ysc_active") is not None:  # the gateway runs the generic yaw controller
        brakes = s.get("brake_request_nm") or []
        lines.append(Text.assemble(
            "yaw control ", ("ACTIVE" if s.get("ysc_active") else "standby",
                             "bold red" if s.get("ysc_active") else "green"),
            f"  M {_num(s.get('ysc_yaw_moment_nm'))} Nm  brake request FL/FR/RL/RR "
            + " / ".join(_num(b) for b in brakes) + " Nm"))
    state_panel = Panel(Group(*lines), title="Torques")
    events = Table("time s", "event", "name", "peak Nm", "duration s", expand=False)
    for e in reversed(v.events):
        peak = next((e[k] for k in ("peak_reduction_nm", "peak_increase_nm",
                                    "peak_yaw_moment_nm") if e.get(k) is not None), None)
        events.add_row(_num(e.get("time_s"), ".2f"), str(e.get("event")), str(e.get("name")),
                       _num(peak), _num(e.get("duration_s"), ".3f"))
    h = v.health or {}
    health = Text(
        f"cycle period max {_num(h.get('cycle_period_max_ms'), '.2f')} ms, mean "
        f"{_num(h.get('cycle_period_mean_ms'), '.2f')} ms; overruns {h.get('cycle_overruns', '?')}"
        f"; bus {'up' if h.get('bus_up') else 'down'}, error frames "
        f"{h.get('bus_error_frames', '?')}; rx {h.get('rx_frames', '?')} frames, "
        f"{h.get('rx_errors', '?')} rejected; telemetry dropped "
        f"{h.get('telemetry_dropped_samples', '?')} samples / "
        f"{h.get('telemetry_dropped_events', '?')} events; RSS {_num(h.get('rss_mb'))} MiB")
    return Group(head, state_panel, Panel(events, title="Last interventions and faults"),
                 Panel(health, title="Health"))


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is: host, port and whether to use TLS."""

    host: str
    port: int
    tls: bool


def parse_broker_url(url: str) -> BrokerAddress:
    """Parse ``mqtt://host[:port]`` or ``mqtts://host[:port]`` (TLS).

    :raises ValueError: naming what is wrong with the URL
    """
    parsed = urllib.parse.urlsplit(url)
    if parsed.scheme not in DEFAULT_PORTS:
        msg = f"--broker {url!r}: the scheme must be mqtt:// or mqtts://"
        raise ValueError(msg)
    if not parsed.hostname:
        msg = f"--broker {url!r}: no host"
        raise ValueError(msg)
    try:
        port = parsed.port or DEFAULT_PORTS[parsed.scheme]
    except ValueError:
        msg = f"--broker {url!r}: the port must be a number from 1 to 65535"
        raise ValueError(msg) from None
    return BrokerAddress(parsed.hostname, port, parsed.scheme == "mqtts")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``monitor`` subcommand."""
    p = sub.add_parser(
        "monitor", help="live terminal view of the MQTT telemetry",
        description=("Subscribe to the gateway's telemetry on a broker and show it live: "
                     "without --vehicle the vehicles seen, with it one vehicle's state, "
                     "torques, last interventions and health. Ctrl-C ends it."))
    p.add_argument("--broker", required=True,
                   help="mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (TLS), e.g. "
                        "mqtt://127.0.0.1:1883")
    p.add_argument("--vehicle", help="the vehicle id to show (mqtt.vehicle_id)")
    p.add_argument("--prefix", default="asr-gateway",
                   help="the topic prefix (mqtt.topic_prefix; default asr-gateway)")
    p.add_argument("--ca-file", type=Path, help="CA of the broker's certificate (mqtts)")
    p.add_argument("--credentials-file", type=Path,
                   help="username and password on two lines, as the gateway's")
    p.add_argument("--duration-s", type=float, default=None,
                   help="exit after this long (default: run until Ctrl-C)")
    p.set_defaults(func=run)


async def _monitor(args: argparse.Namespace, address: BrokerAddress, console: Console) -> None:
    model = MonitorModel(args.prefix)
    creds = read_credentials(args.credentials_file) if args.credentials_file else None
    tls = None
    if address.tls:
        tls = ssl.create_default_context(
            cafile=str(args.ca_file) if args.ca_file else None)
    topic = f"{args.prefix}/{args.vehicle}/#" if args.vehicle else f"{args.prefix}/+/+"

    def view() -> Table | Group:
        now = time.monotonic()
        return (render_vehicle(model, args.vehicle, now) if args.vehicle
                else render_vehicles(model, now))

    deadline = (time.monotonic() + args.duration_s) if args.duration_s is not None else None
    async with aiomqtt.Client(address.host, address.port,
                              username=creds.username if creds else None,
                              password=creds.password if creds else None,
                              tls_context=tls) as client:
        await client.subscribe(topic, qos=1)

        async def consume() -> None:
            async for message in client.messages:
                payload = message.payload
                if isinstance(payload, bytes | bytearray):
                    model.feed(str(message.topic), bytes(payload), time.monotonic())

        # One task takes every message; this loop only redraws. (A timeout around the
        # message iterator would cancel it between messages and could drop one.)
        consumer = asyncio.create_task(consume())
        try:
            with Live(view(), console=console, refresh_per_second=REFRESH_PER_S) as live:
                while deadline is None or time.monotonic() < deadline:
                    done, _ = await asyncio.wait({consumer}, timeout=1.0 / REFRESH_PER_S)
                    if done:
                        consumer.result()  # the connection broke: raise its error
                    live.update(view())
        finally:
            consumer.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await consumer


def run(args: argparse.Namespace) -> int:
    """Show the telemetry until Ctrl-C (or --duration-s); 1 when the broker fails."""
    try:
        address = parse_broker_url(args.broker)
    except ValueError as exc:
        print(f"asr-gateway monitor: {exc}", file=sys.stderr)
        return EXIT_USAGE
    console = Console()
    try:
        asyncio.run(_monitor(args, address, console))
    except KeyboardInterrupt:
        return 0
    except CredentialsError as exc:
        print(f"asr-gateway monitor: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except (aiomqtt.MqttError, OSError) as exc:
        print(f"asr-gateway monitor: broker {address.host}:{address.port}: {exc}",
              file=sys.stderr)
        return EXIT_BROKER
    return 0
