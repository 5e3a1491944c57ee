"""One way to put a simulated instrument on any of the links a real 33220A has: a raw SCPI socket, VXI-11,
or USBTMC on an emulated USB bus.  Each served link has `start()`, `stop()`, `resource` and `faults`."""

from __future__ import annotations

from typing import Literal, Protocol

from labrig.drivers.sim.scpi_server import Faults, LineHandler, SCPIServer

LinkKind = Literal["socket", "vxi11", "usb"]
LINK_KINDS: tuple[LinkKind, ...] = ("socket", "vxi11", "usb")


class ServedLink(Protocol):
    """What the sim world and `labrig emulate` need from a served link."""

    faults: Faults

    @property
    def resource(self) -> str: ...

    def start(self) -> object: ...

    def stop(self) -> None: ...


class USBLink:
    """The emulator as a USBTMC device on an emulated pyusb bus, installed as pyusb's default backend
    while started (so it is reachable only from this process)."""

    def __init__(self, handler: LineHandler, serial: str = "MY44012345") -> None:
        from labrig.drivers.sim.pyusb_backend import EmulatedUSB

        self.bus = EmulatedUSB()
        self.device = self.bus.add(handler, serial)
        self._undo: object | None = None

    @property
    def faults(self) -> Faults:
        return self.device.function.faults

    @faults.setter
    def faults(self, faults: Faults) -> None:
        self.device.function.faults = faults

    @property
    def resource(self) -> str:
        return self.device.resource

    def start(self) -> USBLink:
        if self._undo is None:
            self._undo = self.bus.install()
        return self

    def stop(self) -> None:
        undo, self._undo = self._undo, None
        if callable(undo):
            undo()


def serve(handler: LineHandler, kind: LinkKind, host: str = "127.0.0.1", port: int = 0,
          portmap_port: int | None = None, serial: str = "MY44012345") -> ServedLink:
    """A not yet started link of `kind` serving `handler` (VXI-11 without a portmapper unless one is given)."""
    if kind == "socket":
        return SCPIServer(handler, host=host, port=port)
    if kind == "vxi11":
        from labrig.drivers.sim.vxi11_server import VXI11Server

        return VXI11Server(handler, host=host, portmap_port=portmap_port)
    if kind == "usb":
        return USBLink(handler, serial)
    raise ValueError(f"unknown link {kind!r}: use one of {', '.join(LINK_KINDS)}")
