"""An emulated USB bus for pyusb: a `usb.backend.IBackend` whose one device is a USBTMC instrument.

pyvisa-py finds USB instruments with `usb.core.find()` and no backend argument, so pyusb picks its default
backend itself (libusb1, then OpenUSB, then libusb0: each module's `get_backend()`).  `EmulatedUSB.install()`
puts this backend first in that lookup, at pyusb's seam, so every pyvisa-py code path (device matching by
VID/PID/serial, string descriptors, configuration, the USBTMC framing of `pyvisa_py.protocols.usbtmc`) runs
unchanged against the emulated device.  Nothing here is hardware; the device answers like a 33220A would:
VID 0x0957, PID 0x0407, one configuration with one USBTMC/USB488 interface (class 0xFE, subclass 3,
protocol 1) holding a Bulk-OUT, a Bulk-IN and an Interrupt-IN endpoint.
"""

from __future__ import annotations

import array
import errno
import importlib
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

import usb.backend
import usb.backend.libusb1
import usb.core

from labrig.drivers.sim.scpi_server import Faults, LineHandler
from labrig.drivers.sim.usbtmc_device import BULK_PACKET_BYTES, TransferError, USBTMCFunction

AGILENT_VID = 0x0957
PRODUCT_33220A = 0x0407
BULK_OUT_EP = 0x02
BULK_IN_EP = 0x86
INTERRUPT_IN_EP = 0x83
#: USB 2.0 standard requests answered on the control endpoint (the rest goes to the USBTMC function)
GET_DESCRIPTOR = 6
DESCRIPTOR_STRING = 3
LANGID_US_ENGLISH = 0x0409


@dataclass
class EmulatedUSBDevice:
    """One USBTMC instrument on the emulated bus: descriptors, strings and the USBTMC function behind them."""

    function: USBTMCFunction
    serial: str
    manufacturer: str = "Agilent Technologies"
    product: str = "33220A Function/Arbitrary Waveform Generator"
    vendor_id: int = AGILENT_VID
    product_id: int = PRODUCT_33220A
    bus: int = 1
    address: int = 7
    configuration: int = 1
    claimed: set[int] = field(default_factory=set)

    @property
    def resource(self) -> str:
        """The VISA resource string a user would type (interface number 0 implied)."""
        return f"USB0::0x{self.vendor_id:04X}::0x{self.product_id:04X}::{self.serial}::INSTR"

    def strings(self) -> dict[int, str]:
        return {1: self.manufacturer, 2: self.product, 3: self.serial, 4: "USBTMC USB488"}

    def device_descriptor(self) -> SimpleNamespace:
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0, bDeviceProtocol=0,
            bMaxPacketSize0=64, idVendor=self.vendor_id, idProduct=self.product_id, bcdDevice=0x0202,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1, address=self.address,
            bus=self.bus, port_number=1, port_numbers=(1,), speed=usb.util.SPEED_FULL)

    def configuration_descriptor(self, index: int) -> SimpleNamespace:
        if index != 0:
            raise IndexError(index)
        return SimpleNamespace(bLength=9, bDescriptorType=2, wTotalLength=9 + 9 + 3 * 7, bNumInterfaces=1,
                               bConfigurationValue=1, iConfiguration=0, bmAttributes=0xC0, bMaxPower=1,
                               extra_descriptors=array.array("B"))

    def interface_descriptor(self, interface: int, alternate: int, configuration: int) -> SimpleNamespace:
        if (interface, alternate, configuration) != (0, 0, 0):
            raise IndexError((interface, alternate, configuration))
        return SimpleNamespace(bLength=9, bDescriptorType=4, bInterfaceNumber=0, bAlternateSetting=0,
                               bNumEndpoints=3, bInterfaceClass=0xFE, bInterfaceSubClass=0x03,
                               bInterfaceProtocol=0x01, iInterface=4, extra_descriptors=array.array("B"))

    def endpoint_descriptor(self, endpoint: int, interface: int, alternate: int,
                            configuration: int) -> SimpleNamespace:
        if (interface, alternate, configuration) != (0, 0, 0) or not 0 <= endpoint < 3:
            raise IndexError((endpoint, interface, alternate, configuration))
        address, attributes, size, interval = (
            (BULK_OUT_EP, usb.util.ENDPOINT_TYPE_BULK, BULK_PACKET_BYTES, 0),
            (BULK_IN_EP, usb.util.ENDPOINT_TYPE_BULK, BULK_PACKET_BYTES, 0),
            (INTERRUPT_IN_EP, usb.util.ENDPOINT_TYPE_INTR, 2, 1),
        )[endpoint]
        return SimpleNamespace(bLength=7, bDescriptorType=5, bEndpointAddress=address, bmAttributes=attributes,
                               wMaxPacketSize=size, bInterval=interval, bRefresh=0, bSynchAddress=0,
                               extra_descriptors=array.array("B"))

    def string_descriptor(self, index: int, langid: int) -> bytes:
        if index == 0:
            return bytes([4, DESCRIPTOR_STRING]) + LANGID_US_ENGLISH.to_bytes(2, "little")
        text = self.strings().get(index)
        if text is None or langid != LANGID_US_ENGLISH:
            raise _usb_error(errno.EPIPE, "Pipe error (no such string descriptor)")
        encoded = text.encode("utf-16-le")
        return bytes([2 + len(encoded), DESCRIPTOR_STRING]) + encoded


@dataclass
class _Handle:
    device: EmulatedUSBDevice
    open: bool = True


def _usb_error(code: int, text: str) -> usb.core.USBError:
    return usb.core.USBError(text, -code, code)


def _timeout_ms(timeout: int | None) -> float | None:
    """pyusb passes milliseconds; 0 means no timeout (libusb's convention)."""
    return None if not timeout else timeout / 1000.0


class EmulatedUSB(usb.backend.IBackend):
    """pyusb backend serving the emulated devices; install it with `installed()` (or `install()`)."""

    def __init__(self) -> None:
        super().__init__()
        self.devices: list[EmulatedUSBDevice] = []
        self._lock = threading.Lock()

    def add(self, handler: LineHandler, serial: str) -> EmulatedUSBDevice:
        """Plug a USBTMC instrument serving `handler` (e.g. an `Emulator33220A`) into the bus."""
        device = EmulatedUSBDevice(USBTMCFunction(handler), serial)
        with self._lock:
            self.devices.append(device)
        return device

    # ----- enumeration and descriptors -----------------------------------------------------------

    def enumerate_devices(self) -> Iterator[EmulatedUSBDevice]:
        with self._lock:
            plugged = [device for device in self.devices if device.function.plugged]
        yield from plugged

    def get_device_descriptor(self, dev: EmulatedUSBDevice) -> SimpleNamespace:
        return dev.device_descriptor()

    def get_configuration_descriptor(self, dev: EmulatedUSBDevice, config: int) -> SimpleNamespace:
        return dev.configuration_descriptor(config)

    def get_interface_descriptor(self, dev: EmulatedUSBDevice, intf: int, alt: int, config: int) -> SimpleNamespace:
        return dev.interface_descriptor(intf, alt, config)

    def get_endpoint_descriptor(self, dev: EmulatedUSBDevice, ep: int, intf: int, alt: int,
                                config: int) -> SimpleNamespace:
        return dev.endpoint_descriptor(ep, intf, alt, config)

    # ----- device handles ------------------------------------------------------------------------

    def open_device(self, dev: EmulatedUSBDevice) -> _Handle:
        if not dev.function.plugged:
            raise _usb_error(errno.ENODEV, "No such device (it may have been disconnected)")
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        dev_handle.open = False

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._live(dev_handle).configuration = config_value

    def get_configuration(self, dev_handle: _Handle) -> int:
        return self._live(dev_handle).configuration

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        if (intf, altsetting) != (0, 0):
            raise _usb_error(errno.EINVAL, "Invalid parameter")

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._live(dev_handle).claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        dev_handle.device.claimed.discard(intf)

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        return None

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        return None

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        self._live(dev_handle)

    def reset_device(self, dev_handle: _Handle) -> None:
        self._live(dev_handle)

    # ----- transfers -----------------------------------------------------------------------------

    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data: array.array, timeout: int) -> int:
        device = self._live(dev_handle)
        if ep != BULK_OUT_EP:
            raise _usb_error(errno.EPIPE, "Pipe error")
        return self._transfer(lambda: device.function.bulk_out(bytes(data)))

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array, timeout: int) -> int:
        device = self._live(dev_handle)
        if ep != BULK_IN_EP:
            raise _usb_error(errno.EPIPE, "Pipe error")
        size = len(buff) * buff.itemsize
        data = self._transfer(lambda: device.function.bulk_in(size, _timeout_ms(timeout)))
        view = memoryview(buff).cast("B")
        view[:len(data)] = data
        return len(data)

    def intr_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array, timeout: int) -> int:
        device = self._live(dev_handle)
        if ep != INTERRUPT_IN_EP:
            raise _usb_error(errno.EPIPE, "Pipe error")
        size = len(buff) * buff.itemsize
        data = self._transfer(lambda: device.function.interrupt_in(size, _timeout_ms(timeout)))
        view = memoryview(buff).cast("B")
        view[:len(data)] = data
        return len(data)

    def ctrl_transfer(self, dev_handle: _Handle, bmRequestType: int, bRequest: int, wValue: int,  # noqa: N803
                      wIndex: int, data: array.array, timeout: int) -> int:
        device = self._live(dev_handle)
        kind = bmRequestType & (3 << 5)
        if kind == usb.util.CTRL_TYPE_STANDARD and bRequest == GET_DESCRIPTOR and wValue >> 8 == DESCRIPTOR_STRING:
            reply = device.string_descriptor(wValue & 0xFF, wIndex)
        elif kind == usb.util.CTRL_TYPE_CLASS and bmRequestType & 0x80:
            length = len(data) * data.itemsize
            reply = self._transfer(lambda: device.function.control_in(bRequest, wValue, wIndex, length))
        else:
            raise _usb_error(errno.EPIPE, "Pipe error (request not supported)")
        view = memoryview(data).cast("B")
        count = min(len(reply), len(view))
        view[:count] = reply[:count]
        return count

    # ----- helpers -------------------------------------------------------------------------------

    def _live(self, dev_handle: _Handle) -> EmulatedUSBDevice:
        if not dev_handle.open:
            raise _usb_error(errno.EBADF, "Invalid parameter (the device handle is closed)")
        if not dev_handle.device.function.plugged:
            raise _usb_error(errno.ENODEV, "No such device (it may have been disconnected)")
        return dev_handle.device

    @staticmethod
    def _transfer(action: Any) -> Any:
        """Run a device action; its `TransferError` becomes the USBError libusb would raise."""
        try:
            return action()
        except TransferError as exc:
            if exc.kind == "timeout":
                raise usb.core.USBTimeoutError("Operation timed out", -7, errno.ETIMEDOUT) from None
            if exc.kind == "gone":
                raise _usb_error(errno.ENODEV, "No such device (it may have been disconnected)") from None
            raise _usb_error(errno.EPIPE, f"Pipe error ({exc})") from None

    # ----- installation as pyusb's default backend -----------------------------------------------

    @contextmanager
    def installed(self) -> Iterator[EmulatedUSB]:
        """Make this pyusb's default backend (ahead of libusb1) for the block, and pyvisa-py's USB available."""
        undo = self.install()
        try:
            yield self
        finally:
            undo()

    def install(self) -> Any:
        """Put this backend first in pyusb's default lookup; returns a function that undoes it."""
        module = usb.backend.libusb1
        original = module.get_backend

        def get_backend(*args: Any, **kwargs: Any) -> EmulatedUSB:
            return self

        module.get_backend = get_backend
        _load_pyvisa_py_usb()

        def undo() -> None:
            module.get_backend = original

        return undo


def _load_pyvisa_py_usb() -> None:
    """pyvisa-py registers its USB sessions only if `usb.core.find()` worked when `pyvisa_py.usb` was first
    imported; on a machine without libusb that import failed, so run it again now that a backend exists."""
    from pyvisa import constants
    from pyvisa_py.sessions import Session, UnavailableSession

    registered = Session._session_classes.get((constants.InterfaceType.usb, "INSTR"))
    if registered is not None and not issubclass(registered, UnavailableSession):
        return
    if "pyvisa_py.usb" in sys.modules:
        importlib.reload(sys.modules["pyvisa_py.usb"])
    else:
        importlib.import_module("pyvisa_py.usb")


def usb_fault_names() -> tuple[str, ...]:
    """The `Faults` fields the USB device honours."""
    return tuple(name for name in Faults.__dataclass_fields__ if not name.startswith("_"))
