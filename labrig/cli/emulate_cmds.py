"""`labrig emulate 33220a`: serve the 33220A emulator on a socket so any script or driver can try it."""

from __future__ import annotations

import signal
import threading
import time

import typer
from pydantic import BaseModel, ConfigDict, Field

from labrig.cli.common import console
from labrig.drivers.sim.e33220a import Emulator33220A
from labrig.drivers.sim.links import ServedLink
from labrig.drivers.sim.scpi_server import SCPIServer
from labrig.drivers.sim.vxi11_server import VXI11Server
from labrig.errors import LabrigError

emulate_app = typer.Typer(help="Serve a simulated instrument on a socket (no hardware).", no_args_is_help=True)

FAULT_HELP = ("arm a fault (repeatable): delay=SECONDS (every reply late), drop=N (cut the link after the Nth "
              "message), garbage (junk replies), vanish=SECONDS (gone after that time: connections cut and "
              "refused), reset=SECONDS (front-panel reset after that time)")


class FaultPlan(BaseModel):
    """The faults `--fault` arms, validated."""

    model_config = ConfigDict(extra="forbid")

    delay: float | None = Field(None, ge=0.0, le=60.0)
    drop: int | None = Field(None, ge=1)
    garbage: bool = False
    vanish: float | None = Field(None, ge=0.0)
    reset: float | None = Field(None, ge=0.0)


def parse_faults(specs: list[str]) -> FaultPlan:
    """`["delay=0.5", "garbage"]` -> FaultPlan; a one-line LabrigError for anything else."""
    values: dict[str, object] = {}
    for spec in specs:
        name, _, text = spec.partition("=")
        name = name.strip().lower()
        if name not in FaultPlan.model_fields:
            raise LabrigError(f"unknown fault {spec!r}", f"use one of: {FAULT_HELP.split(': ', 1)[1]}")
        if name == "garbage":
            if text:
                raise LabrigError(f"fault {spec!r} takes no value", "write --fault garbage")
            values[name] = True
            continue
        try:
            values[name] = float(text) if name != "drop" else int(text)
        except ValueError:
            raise LabrigError(f"fault {spec!r} needs a number", f"e.g. --fault {name}=2") from None
    try:
        return FaultPlan(**values)
    except ValueError as exc:
        raise LabrigError(f"fault value out of range ({exc.errors()[0]['msg']})",  # type: ignore[attr-defined]
                          "delays 0–60 s, drop ≥ 1, vanish/reset ≥ 0 s") from None


def _arm(server: ServedLink, emulator: Emulator33220A, plan: FaultPlan) -> list[threading.Timer]:
    """Set the wire faults now and schedule the timed ones; returns the timers to cancel on exit."""
    if plan.delay:
        server.faults.delay_s = plan.delay
    if plan.drop:
        server.faults.drop_at_command = plan.drop
    server.faults.garbage = plan.garbage
    timers = []
    if plan.vanish is not None:
        def vanish() -> None:
            if isinstance(server, VXI11Server):
                server.refuse(True)
                server.drop_connections()
            elif isinstance(server, SCPIServer):
                server.faults.refuse = True
                server.drop_connections()
            console.print("fault: the instrument vanished (connections cut, new ones refused)")
        timers.append(threading.Timer(plan.vanish, vanish))
    if plan.reset is not None:
        def reset() -> None:
            emulator.front_panel_reset()
            console.print("fault: front-panel reset (factory state, output OFF, local)")
        timers.append(threading.Timer(plan.reset, reset))
    for timer in timers:
        timer.daemon = True
        timer.start()
    return timers


def _listen_fix(host: str, exc: OSError) -> str:
    """The advice for a failed listen: a bad or foreign --host is not cured by another port."""
    import errno
    import socket

    try:
        socket.getaddrinfo(host, None)
    except (socket.gaierror, UnicodeError):
        return f"--host {host!r} is not an address or a known name: give one of this machine's, e.g. 127.0.0.1"
    if exc.errno == errno.EADDRNOTAVAIL:
        return f"--host {host} is not an address of this machine: give one of its own, e.g. 127.0.0.1"
    if exc.errno in (errno.EACCES, errno.EPERM):
        return "ports below 1024 need privileges: choose another --port (or --port 0 for any free one)"
    return "choose another --port (or --port 0 for any free one)"


@emulate_app.command("33220a")
def emulate_33220a(
    port: int = typer.Option(5025, "--port", min=0, max=65535,
                             help="TCP port of the raw SCPI socket (0: any free port); with --vxi11 the core "
                                  "channel's port (default: any free port)"),
    host: str = typer.Option("127.0.0.1", "--host", help="address to listen on (loopback by default)"),
    vxi11: bool = typer.Option(False, "--vxi11", help="serve VXI-11 (TCPIP0::<host>::inst0::INSTR) instead of "
                                                      "a raw SCPI socket"),
    portmap_port: int = typer.Option(111, "--portmap-port", min=0, max=65535,
                                     help="with --vxi11: the portmapper's port (111, which needs root or a network "
                                          "namespace such as `unshare -rn`; 0: no portmapper, clients use "
                                          "TCPIP0::<host>,<port>::inst0::INSTR)"),
    fault: list[str] = typer.Option([], "--fault", help=FAULT_HELP),
) -> None:
    """Serve a simulated Agilent 33220A until Ctrl-C and print its VISA resource string."""
    plan = parse_faults(fault)
    emulator = Emulator33220A()
    server: ServedLink
    if vxi11:
        server = VXI11Server(emulator, host=host, portmap_port=portmap_port or None,
                             core_port=0 if port == 5025 else port)
        where = f"{host}:{portmap_port} (portmapper)" if portmap_port else f"{host} (core channel, no portmapper)"
        fix = ("run it as root or inside a network namespace (unshare -rn), or give --portmap-port 0 to go "
               "without a portmapper" if portmap_port else "choose another --port")
    else:
        server = SCPIServer(emulator, host=host, port=port)
        where, fix = f"{host}:{port}", ""
    try:
        server.start()
    except OSError as exc:
        advice = _listen_fix(host, exc)
        if vxi11 and not advice.startswith("--host"):
            advice = fix  # the portmapper's port 111 is the usual reason
        raise LabrigError(f"cannot listen on {where} ({exc.strerror or exc})", advice) from None
    timers = _arm(server, emulator, plan)
    console.print(f"simulated 33220A (no hardware) serving on {server.resource}", highlight=False)
    console.print(f"resource: {server.resource}", highlight=False, soft_wrap=True)
    console.print("Ctrl-C stops it.")
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        while True:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        for timer in timers:
            timer.cancel()
        server.stop()
    console.print("emulator stopped")


def _raise_interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def register(app: typer.Typer) -> None:
    """Add `emulate 33220a` to the labrig app."""
    app.add_typer(emulate_app, name="emulate")
