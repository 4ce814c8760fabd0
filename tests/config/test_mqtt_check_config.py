"""``check-config`` on the files the [mqtt] section names: credentials and TLS files."""

from __future__ import annotations

from pathlib import Path

import pytest

from gateway.cli import main


def _config(tmp_path: Path, extra: str) -> Path:
    path = tmp_path / "gateway.toml"
    path.write_text("[mqtt]\nenabled = true\n" + extra, encoding="utf-8")
    return path


def _creds(tmp_path: Path, mode: int) -> Path:
    path = tmp_path / "mqtt-credentials"
    path.write_text("gateway\nsecret\n", encoding="utf-8")
    path.chmod(mode)
    return path


def test_a_private_credentials_file_passes(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """Mode 0600 (or 0640): OK, and the summary says how it connects."""
    creds = _creds(tmp_path, 0o640)
    assert main(["check-config", str(_config(tmp_path, f'credentials_file = "{creds}"\n'))]) == 0
    out = capsys.readouterr().out
    assert "mqtt:       127.0.0.1:1883 as asr-gateway/vehicle-1, plain TCP, credentials" in out


def test_a_world_readable_credentials_file_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Mode 0644: exit 2, naming the field, the file, its mode and the fix."""
    creds = _creds(tmp_path, 0o644)
    config = _config(tmp_path, f'credentials_file = "{creds}"\n')
    assert main(["check-config", str(config)]) == 2
    err = capsys.readouterr().err
    assert f"config error in {config}:" in err
    assert f"mqtt.credentials_file: {creds}: mode 0644 lets every user read" in err
    assert f"chmod o-rw {creds}" in err
    assert "secret" not in err


def test_a_missing_credentials_file_and_tls_files_are_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Every missing file is named; a world-readable client key is refused too."""
    key = tmp_path / "client.key"
    key.write_text("not really a key", encoding="ascii")
    key.chmod(0o644)
    config = _config(tmp_path, (
        f'credentials_file = "{tmp_path / "nope"}"\nca_file = "{tmp_path / "ca.crt"}"\n'
        f'client_cert_file = "{key}"\nclient_key_file = "{key}"\n'))
    assert main(["check-config", str(config)]) == 2
    err = capsys.readouterr().err
    assert f"mqtt.credentials_file: cannot read {tmp_path / 'nope'}" in err
    assert f"mqtt.ca_file: cannot read {tmp_path / 'ca.crt'}: No such file" in err
    assert f"mqtt.client_key_file: {key}: mode 0644 lets every user read the private key" in err


def test_the_files_are_not_checked_while_mqtt_is_disabled(tmp_path: Path) -> None:
    """A deployment that does not publish does not need the files."""
    path = tmp_path / "gateway.toml"
    path.write_text(f'[mqtt]\ncredentials_file = "{tmp_path / "nope"}"\n', encoding="utf-8")
    assert main(["check-config", str(path)]) == 0
