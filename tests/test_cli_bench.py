"""`labrig bench check`, `labrig safe` and the CLI's one-line error style."""

from __future__ import annotations

import pytest
from bench_files import loopback_bench

from labrig.cli.main import run
from labrig.drivers.sim.emulator33220a import Emulator33220A
from labrig.drivers.sim.scpi_server import SCPIServer


def _bench_file(tmp_path, resource):
    return loopback_bench(tmp_path / "bench.toml", resource, tmp_path)


def test_version(capsys):
    assert run(["--version"]) == 0
    assert "labrig 0.1.0" in capsys.readouterr().out


def test_bench_check_sim_prints_identity_and_vpp(capsys):
    assert run(["bench", "check", "--bench", "sim"]) == 0
    out = capsys.readouterr().out
    assert "Agilent Technologies 33220A" in out and "MY44012345" in out
    assert "7.5 Vpp" in out and "OFF (confirmed)" in out


def test_bench_check_real_bench_file_over_loopback_leaves_output_off(tmp_path, capsys):
    emulator = Emulator33220A()
    with SCPIServer(emulator) as server:
        emulator.handle("OUTP ON")
        assert run(["bench", "check", "--bench", str(_bench_file(tmp_path, server.resource))]) == 0
        snap = emulator.snapshot()
    assert not snap.output_on and snap.load_ohm == float("inf")
    assert "7.5 Vpp" in capsys.readouterr().out


def test_safe_switches_output_off(tmp_path, capsys):
    emulator = Emulator33220A()
    with SCPIServer(emulator) as server:
        emulator.handle("OUTP ON")
        assert run(["safe", "--bench", str(_bench_file(tmp_path, server.resource))]) == 0
        assert not emulator.snapshot().output_on
    assert "OFF (confirmed)" in capsys.readouterr().out


def _one_line_error(capsys, argv, *needles):
    assert run(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


def test_wrong_resource_string(tmp_path, capsys):
    _one_line_error(capsys, ["bench", "check", "--bench", str(_bench_file(tmp_path, "TCPIP0::127.0.0.1::9::SOCKET"))],
                    "127.0.0.1", "check")


def test_refused_port(tmp_path, capsys):
    server = SCPIServer(Emulator33220A()).start()
    resource = server.resource
    server.stop()
    _one_line_error(capsys, ["bench", "check", "--bench", str(_bench_file(tmp_path, resource))], resource)


def test_other_instrument_idn(tmp_path, capsys):
    emulator = Emulator33220A(manufacturer="Rigol Technologies")
    with SCPIServer(emulator) as server:
        emulator.handle("OUTP ON")
        _one_line_error(capsys, ["bench", "check", "--bench", str(_bench_file(tmp_path, server.resource))],
                        "not an Agilent/Keysight 33220A")


def test_timeout(tmp_path, capsys):
    emulator = Emulator33220A()
    with SCPIServer(emulator) as server:
        server.faults.delay_s = 1.0
        _one_line_error(capsys, ["bench", "check", "--bench", str(_bench_file(tmp_path, server.resource))],
                        "no reply", "within 0.4 s", "raise the timeout")


def test_malformed_bench_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[generator]\nresource = 'sim'\n")
    _one_line_error(capsys, ["bench", "check", "--bench", str(bad)], "amplifier", "real-example.toml")


@pytest.mark.parametrize("argv", [
    ["run-sweep", "--robot", "60deg", "--start", "ten", "--dry-run"],
    ["run-sweep", "--robot", "60deg", "--volts", "500", "--dry-run"],
    ["run-sweep", "--robot", "60deg", "--start", "90k", "--stop", "20k", "--dry-run"],
    ["run-sweep", "--robot", "60deg", "--reposition", "sometimes", "--dry-run"],
    ["run-sweep", "--robot", "90deg", "--dry-run"],
    ["resume", "/nonexistent/session"],
    ["sessions", "show", "/nonexistent/session"],
])
def test_bad_cli_values_are_one_line(capsys, argv):
    _one_line_error(capsys, argv)


def test_plan_needing_more_current_than_the_amplifier_gives_is_refused(tmp_path, capsys):
    from importlib.resources import files

    bench = tmp_path / "big-pzt.toml"
    sim = files("labrig.bench_files").joinpath("sim.toml").read_text()
    bench.write_text(sim.replace("capacitance_f = 4.7e-9", "capacitance_f = 20e-9"))
    err = _one_line_error(capsys, ["run-sweep", "--robot", "60deg", "--bench", str(bench), "--dry-run",
                                   "--sessions-dir", str(tmp_path / "s")], "current")
    assert "A" in err and not (tmp_path / "s").exists()


def test_safe_switches_off_even_an_instrument_that_fails_identification(tmp_path, capsys):
    emulator = Emulator33220A(manufacturer="Rigol Technologies")
    with SCPIServer(emulator) as server:
        emulator.handle("OUTP ON")
        assert run(["safe", "--bench", str(_bench_file(tmp_path, server.resource))]) == 0
        assert not emulator.snapshot().output_on
    assert "OFF (confirmed)" in capsys.readouterr().out


def test_real_bench_needs_the_gain_confirmed(tmp_path, capsys, monkeypatch):
    import typer

    monkeypatch.setattr(typer, "confirm", lambda *a, **k: False)
    bench = _bench_file(tmp_path, "TCPIP0::127.0.0.1::9::SOCKET")
    err = _one_line_error(capsys, ["run-sweep", "--robot", "60deg", "--bench", str(bench), "--sessions-dir",
                                   str(tmp_path / "s")], "gain was not confirmed")
    assert "gain_v_per_v" in err and not (tmp_path / "s").exists()


class _Recorder:
    """Passes messages to the emulator and remembers them (to find where *RST falls in bench check)."""

    def __init__(self, emulator: Emulator33220A) -> None:
        self.emulator, self.lines = emulator, []

    def handle(self, line: str) -> str | None:
        self.lines.append(line)
        return self.emulator.handle(line)


def test_bench_check_that_fails_at_a_dropped_rst_still_ends_with_the_output_state(tmp_path, capsys):
    recorder = _Recorder(Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0))
    with SCPIServer(recorder) as server:
        bench = str(_bench_file(tmp_path, server.resource))
        assert run(["bench", "check", "--bench", bench]) == 0
        capsys.readouterr()
        position = next(i for i, line in enumerate(recorder.lines) if line.startswith("*RST")) + 1
        server.faults.drop_at_command = position  # *RST executes, then the link is cut before anything else
        recorder.emulator.handle("OUTP ON")
        assert run(["bench", "check", "--bench", bench]) == 2
        assert not recorder.emulator.snapshot().output_on
    captured = capsys.readouterr()
    assert "'*RST'" in captured.err and "may or may not have taken effect" in captured.err
    assert captured.out.strip().splitlines()[-1] == "output: OFF (confirmed)"


def test_bench_check_that_never_reaches_the_generator_says_so_last(tmp_path, capsys):
    bench = str(_bench_file(tmp_path, "TCPIP0::127.0.0.1::9::SOCKET"))
    assert run(["bench", "check", "--bench", bench]) == 2
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith("output: never switched on")


def test_bench_check_that_cannot_confirm_off_says_so_loudly_last(tmp_path, capsys):
    recorder = _Recorder(Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0))
    with SCPIServer(recorder) as server:
        bench = str(loopback_bench(tmp_path / "bench.toml", server.resource, tmp_path, timeout_s=0.3))
        assert run(["bench", "check", "--bench", bench]) == 0
        position = next(i for i, line in enumerate(recorder.lines) if line.startswith("*RST")) + 1
        server.faults.drop_at_command = position
        original = recorder.handle

        def vanish_at_reset(line: str) -> str | None:
            if line.startswith("*RST"):
                server.faults.refuse = True  # the unit drops off the network at *RST: no reconnect
            return original(line)

        recorder.handle = vanish_at_reset  # type: ignore[method-assign]
        capsys.readouterr()
        assert run(["bench", "check", "--bench", bench]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("error:") and "'*RST'" in err[0]
    assert err[-1].startswith("output: OFF not confirmed") and "front panel" in err[-1]


def test_bench_check_reports_slow_replies_against_the_timeout(tmp_path, capsys):
    emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    with SCPIServer(emulator) as server:
        server.faults.delay_s = 0.15  # every reply 150 ms late, 15 % of the 1 s timeout
        bench = loopback_bench(tmp_path / "bench.toml", server.resource, tmp_path, timeout_s=1.0)
        assert run(["bench", "check", "--bench", str(bench)]) == 0
    captured = capsys.readouterr()
    assert "slow replies" in captured.err and "of the 1 s timeout" in captured.err
    assert "reply time" in captured.out and "median 15" in captured.out
    assert captured.out.strip().splitlines()[-1] == "output: OFF (confirmed)"


def test_bench_check_with_prompt_replies_says_nothing_about_slowness(tmp_path, capsys):
    emulator = Emulator33220A(command_delay_s=0.0, reset_delay_s=0.0)
    with SCPIServer(emulator) as server:
        assert run(["bench", "check", "--bench", str(_bench_file(tmp_path, server.resource))]) == 0
    captured = capsys.readouterr()
    assert "slow" not in captured.err and captured.out.strip().splitlines()[-1] == "output: OFF (confirmed)"
