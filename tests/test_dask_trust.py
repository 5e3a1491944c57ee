"""Issue 28 item 7: Dask pickles tasks and results, so a scheduler is trusted code. labrig refuses an unencrypted
(tcp://, ucx://) scheduler on another machine unless the operator sets LABRIG_TRUST_SCHEDULER=1; loopback, tls://
and scheduler files on loopback are accepted."""

from __future__ import annotations

import json

import pytest

from labrig.cli.main import run
from labrig.errors import ConfigError
from labrig.executor import TRUST_ENV, parse_scheduler


@pytest.fixture(autouse=True)
def untrusted(monkeypatch):
    monkeypatch.delenv(TRUST_ENV, raising=False)


@pytest.mark.parametrize("address", ["tcp://10.0.0.5:8786", "tcp://head:8786", "tcp://[2001:db8::1]:8786",
                                     "ucx://10.0.0.5:13337"])
def test_a_plain_text_scheduler_elsewhere_is_refused(address, monkeypatch):
    with pytest.raises(ConfigError, match="unpickles"):
        parse_scheduler(address)
    monkeypatch.setenv(TRUST_ENV, "1")
    assert parse_scheduler(address).address == address


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:8786", "tcp://localhost:8786", "tcp://[::1]:8786",
                                     "tls://10.0.0.5:8786", "inproc://10.0.0.5/1/1"])
def test_loopback_and_tls_are_accepted(address):
    assert parse_scheduler(address).address == address


def test_a_scheduler_file_naming_another_machine_is_refused(tmp_path, capsys):
    remote = tmp_path / "remote.json"
    remote.write_text(json.dumps({"type": "Scheduler", "address": "tcp://10.0.0.5:8786"}))
    with pytest.raises(ConfigError, match="10.0.0.5"):
        parse_scheduler("local", remote)
    local = tmp_path / "local.json"
    local.write_text(json.dumps({"type": "Scheduler", "address": "tcp://127.0.0.1:8786"}))
    assert parse_scheduler("local", local).kind == "file"


def test_the_cli_refuses_it_in_one_line(tmp_path, capsys):
    argv = ["predict", "--robot", "60deg", "--start", "30k", "--stop", "31k", "--step", "1k",
            "--scheduler", "tcp://10.0.0.5:8786"]
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and len(err.splitlines()) == 1 and TRUST_ENV in err, err
