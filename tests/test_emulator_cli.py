"""`labrig emulate 33220a`: serves until Ctrl-C, prints its resource string, arms faults, refuses bad options."""

from __future__ import annotations

import _thread
import socket
import threading
import time

import pytest
import pyvisa

from labrig.cli.emulate_cmds import parse_faults
from labrig.cli.main import run


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _client(port: int, seen: dict) -> None:
    """Talk to the served emulator with plain pyvisa, then press Ctrl-C (interrupt the main thread)."""
    resource = f"TCPIP0::127.0.0.1::{port}::SOCKET"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=1):
                    break
            except OSError:
                time.sleep(0.05)
        manager = pyvisa.ResourceManager("@py")
        gen = manager.open_resource(resource, read_termination="\n", write_termination="\n", timeout=3000)
        seen["idn"] = gen.query("*IDN?")
        started = time.monotonic()
        seen["freq"] = gen.query("FREQ?")
        seen["delay"] = time.monotonic() - started
        gen.close()
        manager.close()
    finally:
        _thread.interrupt_main()


def test_emulate_serves_until_ctrl_c_and_prints_the_resource(capsys):
    port, seen = _free_port(), {}
    thread = threading.Thread(target=_client, args=(port, seen), daemon=True)
    thread.start()
    code = run(["emulate", "33220a", "--port", str(port), "--fault", "delay=0.2"])
    thread.join(timeout=10)
    out = capsys.readouterr().out
    assert code == 0
    assert f"TCPIP0::127.0.0.1::{port}::SOCKET" in out and "simulated" in out and "emulator stopped" in out
    assert seen["idn"].startswith("Agilent Technologies,33220A,")
    assert seen["freq"] == "+1.000000000000000E+03" and seen["delay"] >= 0.2  # the armed delay fault


@pytest.mark.parametrize("argv, message", [
    (["--fault", "bogus"], "unknown fault 'bogus'"),
    (["--fault", "delay=soon"], "needs a number"),
    (["--fault", "drop=0"], "out of range"),
    (["--fault", "garbage=1"], "takes no value"),
])
def test_bad_fault_options_are_one_line_errors(argv, message, capsys):
    assert run(["emulate", "33220a", "--port", "0", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") <= 3 and "Traceback" not in err


def test_a_port_in_use_is_a_one_line_error(capsys):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert run(["emulate", "33220a", "--port", str(port)]) == 2
    assert "cannot listen on 127.0.0.1" in capsys.readouterr().err


def test_fault_plan_parsing():
    plan = parse_faults(["delay=0.5", "drop=3", "garbage", "vanish=2", "reset=1"])
    assert (plan.delay, plan.drop, plan.garbage, plan.vanish, plan.reset) == (0.5, 3, True, 2.0, 1.0)


def test_timed_faults_vanish_and_front_panel_reset():
    from labrig.cli.emulate_cmds import _arm
    from labrig.drivers.sim.e33220a import Emulator33220A
    from labrig.drivers.sim.scpi_server import SCPIServer

    emulator = Emulator33220A(command_delay_s=0.0)
    with SCPIServer(emulator) as server:
        emulator.handle("SYST:COMM:RLST REM;:OUTP ON")
        timers = _arm(server, emulator, parse_faults(["vanish=0.05", "reset=0.05"]))
        for timer in timers:
            timer.join(timeout=10)
        with pytest.raises(OSError):
            socket.create_connection((server.host, server.port), timeout=1).close()
        snap = emulator.snapshot()
        assert not snap.output_on and snap.remote_state == "LOC"
        assert [e.detail for e in emulator.timeline if e.kind == "reset"] == ["front panel"]


VXI11_CLIENT = """
import _thread, socket, sys, threading, time
import pyvisa
from labrig.cli.main import run
seen = {}
def client():
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", 111), timeout=1).close()
                break
            except OSError:
                time.sleep(0.05)
        manager = pyvisa.ResourceManager("@py")
        gen = manager.open_resource("TCPIP0::127.0.0.1::inst0::INSTR", read_termination=chr(10),
                                    write_termination=chr(10), timeout=3000)
        seen["idn"] = gen.query("*IDN?")
        gen.close()
        manager.close()
    finally:
        _thread.interrupt_main()
threading.Thread(target=client, daemon=True).start()
code = run(["emulate", "33220a", "--vxi11"])
print("IDN=" + seen.get("idn", "none"))
sys.exit(code)
"""


def test_emulate_serves_vxi11_with_its_portmapper_on_111_in_a_network_namespace():
    """`labrig emulate 33220a --vxi11` with the portmapper on port 111, in a process of its own user and
    network namespace (`unshare -rn`: port 111 is bindable there and clashes with nothing), reached through
    pyvisa-py as TCPIP0::127.0.0.1::inst0::INSTR."""
    import shutil
    import subprocess
    import sys

    if shutil.which("unshare") is None:
        pytest.skip("unshare (util-linux) is not installed")
    script = f"ip link set lo up 2>/dev/null || true; exec {sys.executable} -c '{VXI11_CLIENT}'"
    done = subprocess.run(["unshare", "-rn", "sh", "-c", script], capture_output=True, text=True, timeout=120)
    if done.returncode != 0 and "unshare" in done.stderr and "Operation not permitted" in done.stderr:
        pytest.skip(f"unshare -rn is not permitted here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    assert "resource: TCPIP0::127.0.0.1::inst0::INSTR" in done.stdout
    assert "IDN=Agilent Technologies,33220A," in done.stdout


def test_emulate_vxi11_without_a_portmapper_prints_the_host_port_resource(capsys):
    port = _free_port()
    seen: dict = {}

    def client() -> None:
        try:
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                try:
                    with socket.create_connection(("127.0.0.1", port), timeout=1):
                        break
                except OSError:
                    time.sleep(0.05)
            manager = pyvisa.ResourceManager("@py")
            gen = manager.open_resource(f"TCPIP0::127.0.0.1,{port}::inst0::INSTR", read_termination="\n",
                                        write_termination="\n", timeout=3000)
            seen["idn"] = gen.query("*IDN?")
            started = time.monotonic()
            seen["freq"] = gen.query("FREQ?")
            seen["delay"] = time.monotonic() - started
            gen.close()
            manager.close()
        finally:
            _thread.interrupt_main()

    threading.Thread(target=client, daemon=True).start()
    assert run(["emulate", "33220a", "--vxi11", "--portmap-port", "0", "--port", str(port),
                "--fault", "delay=0.3"]) == 0
    out = capsys.readouterr().out
    assert f"resource: TCPIP0::127.0.0.1,{port}::inst0::INSTR" in out and "emulator stopped" in out
    assert seen["idn"].startswith("Agilent Technologies,33220A") and seen["delay"] >= 0.3


def test_emulate_vxi11_on_a_taken_portmapper_port_is_one_line(capsys):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = taken.getsockname()[1]
        assert run(["emulate", "33220a", "--vxi11", "--portmap-port", str(busy)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err and "unshare -rn" in err
