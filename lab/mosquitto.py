"""A real mosquitto broker on a free loopback port, for the telemetry tests and benchmarks.

:class:`Broker` writes a mosquitto config into a directory of its own, starts Debian's
``mosquitto`` on ``127.0.0.1:<free port>`` and stops it. Variants: plain TCP, TLS with a
test CA (:func:`make_pki`, generated with the ``openssl`` command line), a password file
(``mosquitto_passwd``), or both. :meth:`Broker.kill` and :meth:`Broker.start` again on the
same port play a broker outage. :class:`SilentBroker` accepts TCP connections and never
answers, as a hung broker does. :class:`Subscriber` is a paho-mqtt client (not the
gateway's code) that records what arrives.
"""

from __future__ import annotations

import contextlib
import getpass
import itertools
import json
import os
import shutil
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

LOOPBACK = "127.0.0.1"
START_TIMEOUT_S = 10.0  # mosquitto is listening within milliseconds; a loaded machine
STOP_TIMEOUT_S = 5.0
POLL_S = 0.02
CERT_DAYS = 2  # the test certificates outlive any test run, and nothing else
# EC P-256 keys: generated in milliseconds (RSA takes seconds on a loaded machine), and
# accepted by OpenSSL 3's default security level.
KEY_ARGS = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1")


class BrokerError(RuntimeError):
    """mosquitto is missing, or did not start; the message carries its output."""


def mosquitto_path() -> str | None:
    """Where the ``mosquitto`` binary is (Debian installs it in /usr/sbin), or None."""
    found = shutil.which("mosquitto")
    if found is not None:
        return found
    sbin = Path("/usr/sbin/mosquitto")
    return str(sbin) if sbin.exists() else None


def free_port() -> int:
    """A TCP port on loopback nobody listens on now (the kernel's choice)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        port: int = s.getsockname()[1]
        return port


@dataclass(frozen=True)
class Pki:
    """A test CA and the certificates it signed (PEM files)."""

    ca_cert: Path
    server_cert: Path
    server_key: Path
    client_cert: Path
    client_key: Path


def _openssl(*args: str, cwd: Path) -> None:
    done = subprocess.run(["openssl", *args], cwd=cwd, capture_output=True, text=True,
                          check=False)
    if done.returncode != 0:
        msg = f"openssl {' '.join(args)} failed: {done.stderr.strip()}"
        raise BrokerError(msg)


def make_pki(directory: Path) -> Pki:
    """Generate a CA, a server certificate for 127.0.0.1/localhost and a client one."""
    directory.mkdir(parents=True, exist_ok=True)
    d = directory
    _openssl("req", "-x509", *KEY_ARGS, "-nodes", "-keyout", "ca.key",
             "-out", "ca.crt", "-days", str(CERT_DAYS), "-subj", "/CN=asr-gateway test CA",
             "-addext", "basicConstraints=critical,CA:TRUE",
             "-addext", "keyUsage=critical,keyCertSign,cRLSign", cwd=d)
    server_ext = "subjectAltName=IP:127.0.0.1,DNS:localhost\nextendedKeyUsage=serverAuth\n"
    for name, ext in (("server", server_ext),
                      ("client", "extendedKeyUsage=clientAuth\n")):
        (d / f"{name}.ext").write_text(ext, encoding="ascii")
        _openssl("req", *KEY_ARGS, "-nodes", "-keyout", f"{name}.key",
                 "-out", f"{name}.csr", "-subj", f"/CN=asr-gateway test {name}", cwd=d)
        _openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.crt", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{name}.crt", "-days", str(CERT_DAYS),
                 "-extfile", f"{name}.ext", cwd=d)
    for key in d.glob("*.key"):
        key.chmod(0o600)
    return Pki(d / "ca.crt", d / "server.crt", d / "server.key", d / "client.crt",
               d / "client.key")


def write_password_file(path: Path, username: str, password: str) -> Path:
    """A mosquitto password file with one user (``mosquitto_passwd -b -c``), mode 0600."""
    path.write_text("", encoding="ascii")
    path.chmod(0o600)
    done = subprocess.run(["mosquitto_passwd", "-b", str(path), username, password],
                          capture_output=True, text=True, check=False)
    if done.returncode != 0:
        msg = f"mosquitto_passwd failed: {done.stderr.strip() or done.stdout.strip()}"
        raise BrokerError(msg)
    return path


def write_credentials(path: Path, username: str, password: str, mode: int = 0o600) -> Path:
    """The gateway's credentials file (username, password on two lines) with ``mode``."""
    path.write_text(f"{username}\n{password}\n", encoding="utf-8")
    path.chmod(mode)
    return path


class Broker:
    """mosquitto on ``127.0.0.1:port`` with a config in ``directory``.

    ``pki`` turns on TLS (``require_client_cert`` asks for a client certificate too);
    ``users`` (name -> password) turns anonymous access off. ``persistent`` saves the
    sessions to disk after every change, so that a durable subscriber's session and the
    messages queued for it survive a SIGKILL and a restart.
    """

    def __init__(self, directory: Path, *, port: int | None = None, pki: Pki | None = None,
                 require_client_cert: bool = False, users: dict[str, str] | None = None,
                 persistent: bool = False) -> None:
        binary = mosquitto_path()
        if binary is None:
            msg = "mosquitto is not installed (Debian: apt-get install mosquitto)"
            raise BrokerError(msg)
        self.binary = binary
        self.directory = directory
        directory.mkdir(parents=True, exist_ok=True)
        self.port = port if port is not None else free_port()
        self.host = LOOPBACK
        self.pki = pki
        self.config = directory / "mosquitto.conf"
        self.log = directory / "mosquitto.log"
        lines = [
            f"listener {self.port} {LOOPBACK}",
            # mosquitto drops root to the user "mosquitto", who could not read the
            # generated files; this keeps the user that started it.
            f"user {getpass.getuser()}",
            *(["persistence true", f"persistence_location {directory}/",
               "autosave_interval 1", "autosave_on_changes true"] if persistent
              else ["persistence false"]),
            f"log_dest file {self.log}",
            "log_type error", "log_type warning", "log_type notice",
            "connection_messages true",
        ]
        if users:
            pw = write_password_file(directory / "passwd", *next(iter(users.items())))
            for name, password in list(users.items())[1:]:
                subprocess.run(["mosquitto_passwd", "-b", str(pw), name, password],
                               check=True, capture_output=True)
            lines += ["allow_anonymous false", f"password_file {pw}"]
        else:
            lines.append("allow_anonymous true")
        if pki is not None:
            lines += [f"cafile {pki.ca_cert}", f"certfile {pki.server_cert}",
                      f"keyfile {pki.server_key}", "tls_version tlsv1.2",
                      f"require_certificate {'true' if require_client_cert else 'false'}"]
        self.config.write_text("\n".join(lines) + "\n", encoding="ascii")
        self.proc: subprocess.Popen[str] | None = None

    @property
    def url(self) -> str:
        """``mqtt://127.0.0.1:PORT`` (``mqtts://`` with TLS)."""
        return f"{'mqtts' if self.pki else 'mqtt'}://{self.host}:{self.port}"

    def start(self) -> Broker:
        """Start the broker; return once it accepts TCP connections."""
        self.proc = subprocess.Popen([self.binary, "-c", str(self.config)],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                out = self.proc.stdout.read() if self.proc.stdout else ""
                msg = f"mosquitto exited ({self.proc.returncode}): {out}{self.log_text()}"
                raise BrokerError(msg)
            with contextlib.suppress(OSError), socket.create_connection(
                    (self.host, self.port), timeout=0.5):
                return self
            time.sleep(POLL_S)
        self.stop()
        msg = f"mosquitto did not listen on {self.port} within {START_TIMEOUT_S} s"
        raise BrokerError(msg)

    def log_text(self) -> str:
        """What mosquitto logged so far."""
        try:
            return self.log.read_text(encoding="utf-8", errors="replace")
        except FileNotFoundError:
            return ""

    def kill(self) -> None:
        """SIGKILL the broker (an outage: nothing is said to the clients)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
        self._reap()

    def stop(self) -> None:
        """SIGTERM the broker and wait for it."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
        self._reap()

    def _reap(self) -> None:
        if self.proc is None:
            return
        try:
            self.proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self.proc = None

    def __enter__(self) -> Broker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class SilentBroker:
    """Accepts TCP connections on loopback and never sends a byte (a hung broker).

    What the clients send is read and thrown away, so they never block on a full socket;
    ``connections`` counts the accepted ones.
    """

    def __init__(self) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((LOOPBACK, 0))
        self._sock.listen(64)
        self._sock.settimeout(0.1)
        self.host = LOOPBACK
        self.port: int = self._sock.getsockname()[1]
        self.connections = 0
        self._clients: list[socket.socket] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="silent-broker", daemon=True)

    def start(self) -> SilentBroker:
        """Start accepting in a thread."""
        self._thread.start()
        return self

    def _serve(self) -> None:
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                conn, _ = self._sock.accept()
                conn.setblocking(False)  # noqa: FBT003 (socket API)
                self._clients.append(conn)
                self.connections += 1
            for conn in self._clients:
                with contextlib.suppress(BlockingIOError, OSError):
                    conn.recv(65536)

    def stop(self) -> None:
        """Stop accepting and close every connection."""
        self._stop.set()
        self._thread.join(timeout=STOP_TIMEOUT_S)
        for conn in self._clients:
            conn.close()
        self._sock.close()

    def __enter__(self) -> SilentBroker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


@dataclass(frozen=True)
class Received:
    """One message a :class:`Subscriber` received."""

    t_s: float  # monotonic receive time
    topic: str
    payload: bytes
    retain: bool
    qos: int

    def json(self) -> Any:
        """The payload parsed as JSON."""
        return json.loads(self.payload)


class Subscriber:
    """A paho-mqtt subscriber in a thread of its own: not the gateway's code, on purpose.

    ``durable`` keeps a session (fixed client id, clean_session false, QoS 1) that a
    :class:`Broker` with ``persistent`` keeps across its own restart, so that QoS 1
    messages published while the subscriber reconnects are queued for it, not lost.
    """

    def __init__(self, host: str, port: int, topics: tuple[str, ...] = ("#",), *,
                 durable: bool = False, ca_file: Path | None = None,
                 cert_file: Path | None = None, key_file: Path | None = None,
                 username: str | None = None, password: str | None = None) -> None:
        self.host = host
        self.port = port
        self.topics = topics
        self.messages: list[Received] = []
        self._lock = threading.Lock()
        self._subscribed = threading.Event()
        self.connects = 0
        client_id = f"asr-gateway-test-{os.getpid()}-{next(_SUBSCRIBER_IDS)}"
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                                  clean_session=not durable)
        self.client.reconnect_delay_set(min_delay=1, max_delay=1)
        if ca_file is not None:
            self.client.tls_set(ca_certs=str(ca_file),
                                certfile=str(cert_file) if cert_file else None,
                                keyfile=str(key_file) if key_file else None)
        if username is not None:
            self.client.username_pw_set(username, password)
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = self._on_subscribe
        self.client.on_message = self._on_message

    def _on_connect(self, client: mqtt.Client, _userdata: object, _flags: object,
                    reason_code: Any, _properties: object) -> None:
        if reason_code.is_failure:
            return
        self.connects += 1
        client.subscribe([(t, 1) for t in self.topics])

    def _on_subscribe(self, *_args: object) -> None:
        self._subscribed.set()

    def _on_message(self, _client: mqtt.Client, _userdata: object,
                    msg: mqtt.MQTTMessage) -> None:
        with self._lock:
            self.messages.append(Received(time.monotonic(), msg.topic, bytes(msg.payload),
                                          bool(msg.retain), msg.qos))

    def start(self, timeout_s: float = START_TIMEOUT_S) -> Subscriber:
        """Connect and subscribe; return once the broker acknowledged the subscription."""
        self.client.connect_async(self.host, self.port, keepalive=30)
        self.client.loop_start()
        if not self._subscribed.wait(timeout_s):
            self.stop()
            msg = f"the subscriber did not subscribe at {self.host}:{self.port} in {timeout_s} s"
            raise BrokerError(msg)
        return self

    def on(self, kind: str, since: int = 0) -> list[Received]:
        """Messages (from index ``since``) on a topic ending in ``/kind``."""
        with self._lock:
            return [m for m in self.messages[since:] if m.topic.endswith(f"/{kind}")]

    def count(self) -> int:
        """How many messages so far (a mark for :meth:`on`)."""
        with self._lock:
            return len(self.messages)

    def wait_for(self, kind: str, predicate: Callable[[Received], bool], timeout_s: float,
                 since: int = 0) -> Received | None:
        """Wait (s) for a message on ``kind`` that satisfies ``predicate``; None if none."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = next((m for m in self.on(kind, since) if predicate(m)), None)
            if found is not None:
                return found
            time.sleep(POLL_S)
        return None

    def stop(self) -> None:
        """Disconnect and stop the network thread."""
        self.client.disconnect()
        self.client.loop_stop()


_SUBSCRIBER_IDS = itertools.count()
