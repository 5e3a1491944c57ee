"""Issue 28 item 1: VISA resource strings from files are checked against the VISA grammar before pyvisa sees them.

pyvisa-py hands an ASRL board to pyserial's `serial_for_url`, whose `spy://` handler opens `?file=` for writing:
the victim file below would be truncated by `labrig bench check` if the string reached it."""

from __future__ import annotations

import hashlib
import json
import shutil

import pytest
from bench_files import loopback_bench

from labrig.bench_file import BenchConfig, load_bench
from labrig.cli.main import run
from labrig.drivers.errors import ConnectionFailed
from labrig.drivers.scpi import VisaOpener
from labrig.drivers.visa_resource import resource_problem, serial_device_problem
from labrig.errors import ConfigError
from labrig.integrity import plan_hash

VICTIM_TEXT = "seventeen bytes!\n"

HOSTILE = [
    "ASRLspy://loop://?file={victim}&raw::INSTR",
    "ASRLspy://loop://?file={victim}::INSTR",
    "ASRLloop://::INSTR",
    "ASRL{victim}::INSTR",
    "ASRL/etc/passwd::INSTR",
    "ASRL/dev/../tmp/x::INSTR",
    "ASRLsocket://127.0.0.1:9::INSTR",
    "ASRLrfc2217://127.0.0.1:9::INSTR",
    "ASRLhwgrep://.*::INSTR",
    "TCPIP0::127.0.0.1?file={victim}::INSTR",
    "TCPIP0::a b::INSTR",
    "TCPIP0::127.0.0.1::70000::SOCKET",
    "TCPIP0::[zz::1]::5025::SOCKET",
    "USB0::0x0957::0x0407::MY44\x1b[2J::INSTR",
    "VICP::127.0.0.1::INSTR",
    "PRLGX-TCPIP0::127.0.0.1::5025::INTFC",
    "GPIB0::31::INSTR",
    "GPIB0::10::INSTR\n",
    "file:///etc/passwd",
    "",
]
GOOD = [
    "TCPIP0::192.168.1.5::5025::SOCKET", "tcpip0::192.168.1.5::5025::socket", "TCPIP::lab-gen.example.org::INSTR",
    "TCPIP0::192.168.1.5::inst0::INSTR", "TCPIP0::10.0.0.5::hislip0::INSTR", "TCPIP0::[::1]::5025::SOCKET",
    "USB0::0x0957::0x0407::MY44012345::INSTR", "USB::2391::1031::MY44012345::0::INSTR", "GPIB0::10::INSTR",
    "GPIB::10", "GPIB1::10::5::INSTR", "ASRL1::INSTR", "ASRL3", "ASRL/dev/ttyUSB0::INSTR",
]


@pytest.fixture
def victim(tmp_path):
    path = tmp_path / "victim.txt"
    path.write_text(VICTIM_TEXT)
    return path


def _listing(folder):
    return sorted((p.name, p.read_bytes()) for p in folder.iterdir() if p.is_file())


@pytest.mark.parametrize("template", HOSTILE)
def test_hostile_resources_are_refused_by_name(template, victim):
    resource = template.format(victim=victim)
    assert resource_problem(resource) is not None
    with pytest.raises(ValueError, match="VISA resource"):
        BenchConfig.model_validate({**load_bench("sim").model_dump(), "generator": {"resource": resource}})


@pytest.mark.parametrize("resource", GOOD)
def test_the_supported_interfaces_are_accepted(resource):
    assert resource_problem(resource) is None, resource_problem(resource)


def test_bench_check_with_a_spy_resource_leaves_the_victim_unchanged(tmp_path, victim, capsys):
    spy = f"ASRLspy://loop://?file={victim}&raw::INSTR"
    bench = loopback_bench(tmp_path / "bench.toml", spy, tmp_path)
    before = _listing(tmp_path)
    for argv in (["bench", "check", "--bench", str(bench)], ["safe", "--bench", str(bench)]):
        code = run(argv)
        assert victim.read_text() == VICTIM_TEXT and _listing(tmp_path) == before, argv  # today's code: 0 bytes
        err = capsys.readouterr().err.strip()
        assert code == 2 and err.startswith("error:") and len(err.splitlines()) == 1 and "URL" in err, err


def test_a_session_whose_manifest_names_a_spy_resource_is_refused(tmp_path, victim, capsys):
    """The plan hash has no secret, so an attacker recomputes it: the resource check must still hold on resume."""
    from live_helpers import finished_sim_session

    session = finished_sim_session(tmp_path / "made")
    folder = tmp_path / "sessions" / session.path.name
    shutil.copytree(session.path, folder)
    manifest = json.loads((folder / "session.json").read_text())
    manifest["bench"]["generator"]["resource"] = f"ASRLspy://loop://?file={victim}&raw::INSTR"
    manifest["status"] = "interrupted"
    assert manifest["plan_sha256"] == plan_hash(session.manifest.plan, session.manifest.bench)
    canonical = json.dumps({"plan": manifest["plan"], "bench": manifest["bench"]}, sort_keys=True,
                           separators=(",", ":"))  # what plan_hash hashes, recomputed over the edited bench
    manifest["plan_sha256"] = hashlib.sha256(canonical.encode()).hexdigest()
    for name in ("session.json", "session.json.bak"):
        (folder / name).write_text(json.dumps(manifest))
    before = _listing(tmp_path)
    for argv in (["resume", str(folder)], ["sessions", "show", str(folder)]):
        assert run(argv) == 2
        err = capsys.readouterr().err.strip()
        assert "generator.resource" in err and "Traceback" not in err, err
    assert victim.read_text() == VICTIM_TEXT and _listing(tmp_path) == before


def test_the_opener_checks_the_resource_before_pyvisa(monkeypatch, victim):
    """Whatever the caller (a script, a future CLI option), the driver itself refuses a URL handler."""
    import pyvisa

    def no_pyvisa(*args):
        raise AssertionError("pyvisa was reached")

    monkeypatch.setattr(pyvisa, "ResourceManager", no_pyvisa)
    with pytest.raises(ConnectionFailed, match="URL"):
        VisaOpener(f"ASRLspy://loop://?file={victim}&raw::INSTR", 1.0)()
    with pytest.raises(ConnectionFailed, match="cannot be found"):
        VisaOpener("ASRL/dev/ttyNoSuchPort0::INSTR", 1.0)()
    assert victim.read_text() == VICTIM_TEXT


def test_a_serial_device_must_be_a_character_device():
    assert serial_device_problem("ASRL/dev/ttyNoSuchPort0::INSTR") is not None
    assert serial_device_problem("ASRL1::INSTR") is None  # a board number: pyvisa-py maps it to a port


def test_load_bench_names_the_field(tmp_path, victim):
    bench = loopback_bench(tmp_path / "bench.toml", f"ASRL{victim}::INSTR", tmp_path)
    with pytest.raises(ConfigError, match="generator.resource"):
        load_bench(str(bench))


def test_a_type_error_from_pyserial_is_a_one_line_connection_failure(monkeypatch):
    """pyserial raises TypeError for some port settings (spy://?raw did, before the grammar check): one line."""
    import pyvisa

    from labrig.drivers.scpi import SCPIConnection

    class Manager:
        def __init__(self, *args):
            pass

        def open_resource(self, *args, **kwargs):
            raise TypeError("unsupported operand type(s) for +: 'int' and 'NoneType'")

        def close(self):
            pass

    monkeypatch.setattr(pyvisa, "ResourceManager", Manager)
    with pytest.raises(ConnectionFailed) as caught:
        SCPIConnection.open("ASRL1::INSTR", timeout_s=0.3)
    assert "\n" not in str(caught.value) and "ASRL1::INSTR" in str(caught.value)
