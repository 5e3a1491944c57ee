"""The VISA resource strings labrig opens, checked against the VISA grammar of the interfaces it supports.

A resource string is handed to pyvisa-py, which hands a serial board string to pyserial's `serial_for_url`: there
`spy://`, `loop://`, `socket://`, `rfc2217://` and `?file=` options open network connections or *write files*,
and a board that is a path (`ASRL/any/path::INSTR`) opens any file or device read-write. So a resource read from a
bench file or a session is accepted only if it is one of

- `GPIB[n]::<primary 0-30>[::<secondary 0-30>][::INSTR]`
- `USB[n]::<vendor id>::<product id>::<serial>[::<interface>][::INSTR]` (ids decimal or 0x hex)
- `TCPIP[n]::<host>[,<port>][::<LAN device name>][::INSTR]` (`,<port>`: pyvisa-py's form without the
  portmapper) and `TCPIP[n]::<host>::<port>::SOCKET`
- `ASRL<n>[::INSTR]` (a board number) or `ASRL/dev/tty<name>[::INSTR]` (a serial device, which must be a character
  device when it is opened: `serial_device_problem`)

and refused by name otherwise: no URL handlers, no options, no paths. Interface and class names are
case-insensitive, as in VISA.
"""

from __future__ import annotations

import ipaddress
import os
import re
import stat

_BOARD = r"(?:0|[1-9][0-9]{0,2})?"
_ADDRESS = r"(?:[0-9]|[12][0-9]|30)"
_ID = r"(?:0[xX][0-9A-Fa-f]{1,4}|[0-9]{1,5})"
_HOSTNAME = r"[A-Za-z0-9](?:[A-Za-z0-9-]{0,62})(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,62}))*"
_HOST = rf"(?:{_HOSTNAME}|\[[0-9A-Fa-f:.]{{2,45}}\])"

GPIB = re.compile(rf"GPIB{_BOARD}::{_ADDRESS}(?:::{_ADDRESS})?(?:::INSTR)?", re.IGNORECASE)
USB = re.compile(rf"USB{_BOARD}::{_ID}::{_ID}::[A-Za-z0-9_.-]{{1,64}}(?:::[0-9]{{1,3}})?(?:::INSTR)?", re.IGNORECASE)
# VXI-11 INSTR; pyvisa-py also takes `<host>,<port>` to reach the core channel without the portmapper (port 111)
TCPIP_INSTR = re.compile(rf"TCPIP{_BOARD}::(?P<host>{_HOST})(?:,(?P<port>[1-9][0-9]{{0,4}}))?"
                         r"(?:::[A-Za-z][A-Za-z0-9_]{0,31}(?:,[0-9]{1,3})?)?(?:::INSTR)?", re.IGNORECASE)
TCPIP_SOCKET = re.compile(rf"TCPIP{_BOARD}::(?P<host>{_HOST})::(?P<port>[1-9][0-9]{{0,4}})::SOCKET", re.IGNORECASE)
ASRL_BOARD = re.compile(r"ASRL(?:0|[1-9][0-9]{0,2})(?:::INSTR)?", re.IGNORECASE)
ASRL_DEVICE = re.compile(r"ASRL(?P<device>/dev/tty[A-Za-z0-9_]{1,32})(?:::INSTR)?", re.IGNORECASE)

EXAMPLES = ("TCPIP0::192.168.1.5::5025::SOCKET, TCPIP0::192.168.1.5::INSTR, USB0::0x0957::0x0407::<serial>::INSTR, "
            "GPIB0::10::INSTR, ASRL1::INSTR or ASRL/dev/ttyUSB0::INSTR")


def resource_problem(text: object) -> str | None:
    """Why `text` is not a resource string labrig opens, or None if it is one."""
    if not isinstance(text, str) or not text:
        return "is empty"
    if any(ord(c) < 0x21 or ord(c) > 0x7E for c in text):
        return "holds spaces, control or non-ASCII characters"
    if "://" in text or "?" in text or "&" in text:
        return "holds a URL or options (pyserial's URL handlers such as spy:// or loop:// can write files)"
    if ASRL_BOARD.fullmatch(text) or ASRL_DEVICE.fullmatch(text):
        return None
    if text[:4].upper() == "ASRL":
        return ("names a serial port that is neither a board number (ASRL1::INSTR) nor a /dev/tty device "
                "(ASRL/dev/ttyUSB0::INSTR)")
    if GPIB.fullmatch(text) or USB.fullmatch(text):
        return None
    for pattern in (TCPIP_SOCKET, TCPIP_INSTR):
        match = pattern.fullmatch(text)
        if match is not None:
            return _host_problem(match["host"]) or _port_problem(match.groupdict().get("port"))
    kind = re.match(r"[A-Za-z]+", text)
    if kind is not None and kind.group(0).upper() not in ("GPIB", "USB", "TCPIP"):
        return f"uses the interface {kind.group(0)!r}, which labrig does not open (GPIB, USB, TCPIP and ASRL only)"
    return "is not a GPIB, USB, TCPIP or ASRL resource string of the VISA grammar"


def _host_problem(host: str) -> str | None:
    if host.startswith("["):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"names the host {host}, which is not an IPv6 address"
    return None


def _port_problem(port: str | None) -> str | None:
    if port is not None and not 1 <= int(port) <= 65535:
        return f"names the port {port}, which is not a TCP port (1-65535)"
    return None


def check_resource(text: str) -> str:
    """`text` if it is a resource string labrig opens, else `ValueError` saying why and what to write."""
    problem = resource_problem(text)
    if problem is not None:
        raise ValueError(f"VISA resource {text!r} {problem}; use e.g. {EXAMPLES}")
    return text


def serial_device_problem(text: str) -> str | None:
    """For `ASRL/dev/tty...`: why the device cannot be opened as a serial port (not a character device)."""
    match = ASRL_DEVICE.fullmatch(text)
    if match is None:
        return None
    device = match["device"]
    try:
        mode = os.stat(device).st_mode
    except OSError as exc:
        return f"the serial device {device} cannot be found ({exc.strerror})"
    if not stat.S_ISCHR(mode):
        return f"{device} is not a character device (a serial port is one)"
    return None


__all__ = ["EXAMPLES", "check_resource", "resource_problem", "serial_device_problem"]
