"""The emulator: executes SCPI messages on the core, and tells the simulated world what the output does.

`handle(line)` runs one message for the controlling client; `session(controller=False)` gives a
read-only client (its settings, except `OUTP OFF`, are refused with -203; it has its own error queue); `write`/`read`
model a bus where the controller decides when to read, which is where -410 and -420 arise.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from labrig.drivers.sim.e33220a import trigger
from labrig.drivers.sim.e33220a.common import COMMON
from labrig.drivers.sim.e33220a.core import SOURCE_IMPEDANCE_OHM, Core, ErrorQueue
from labrig.drivers.sim.e33220a.output import set_output
from labrig.drivers.sim.e33220a.parsing import (
    MAX_MNEMONIC,
    MNEMONIC,
    CommandError,
    boolean,
    split_commands,
    split_header,
    upper,
)
from labrig.drivers.sim.e33220a.spec import Node, resolve
from labrig.drivers.sim.e33220a.timeline import TimelineEvent
from labrig.drivers.sim.e33220a.tree import ROOT


def _switches_off(handler: object, params: list[str]) -> bool:
    """`OUTP OFF` is allowed from any client: an emergency stop from another terminal must always work."""
    if handler is not set_output or len(params) != 1:
        return False
    try:
        return boolean(params[0]) is False
    except CommandError:
        return False


@dataclass(frozen=True)
class EmulatorSnapshot:
    """The generator's state at one instant; terminal values are what the attached load really sees."""

    output_on: bool
    function: str
    frequency_hz: float
    amplitude_vpp: float      # displayed, i.e. scaled to the OUTP:LOAD setting
    amplitude_unit: str
    offset_v: float           # displayed
    load_ohm: float           # the OUTP:LOAD setting (math.inf for INF)
    attached_load_ohm: float  # what is really connected
    terminal_vpp: float       # real peak-to-peak volts across the attached load; 0 while output is off
    terminal_offset_v: float  # real DC volts across the attached load; 0 while output is off
    remote_state: str
    changed_at: float
    mode: str = "CONT"        # CONT, BURST, SWEEP, AM, FM, PM, FSK or PWM
    burst_mode: str = "TRIG"
    burst_cycles: float = 1.0
    trigger_source: str = "IMM"
    sync_on: bool = True


class Session:
    """One client's view: its error queue and, for a bus, its unread reply."""

    def __init__(self, emulator: Emulator33220A, controller: bool) -> None:
        self.emulator = emulator
        self.controller = controller
        self.errors: ErrorQueue = emulator.errors if controller else ErrorQueue()
        self._unread: str | None = None

    def handle(self, line: str) -> str | None:
        """Execute one message and return the joined query replies (or None)."""
        return self.emulator.execute(line, self)

    def write(self, line: str) -> None:
        """Bus model: a new message discards an unread reply (-410); replies wait for `read()`."""
        with self.emulator.lock:
            if self._unread is not None:
                self._unread = None
                self.emulator.queue_error_in(self, -410)
        reply = self.handle(line)
        self._unread = reply

    def read(self) -> str | None:
        """Bus model: the pending reply, or None with -420 when nothing was asked (the read times out)."""
        reply, self._unread = self._unread, None
        if reply is None:
            with self.emulator.lock:
                self.emulator.queue_error_in(self, -420)
        return reply


class Emulator33220A(Core):
    """SCPI state machine of a 33220A: `handle(line)` executes one message and returns its reply or None."""

    model = "33220A"

    def __init__(self, serial: str = "MY44012345", firmware: str = "2.02-2.02-22-2",
                 attached_load_ohm: float = math.inf, clock: Callable[[], float] = time.monotonic,
                 command_delay_s: float = 1e-3, reset_delay_s: float = 50e-3,
                 manufacturer: str = "Agilent Technologies") -> None:
        super().__init__(clock, attached_load_ohm)
        self.serial, self.firmware, self.manufacturer = serial, firmware, manufacturer
        self.command_delay_s = command_delay_s
        self.reset_delay_s = reset_delay_s
        self.lock = threading.RLock()
        self._changed_at = clock()
        self._controller = Session(self, controller=True)

    @property
    def identity(self) -> str:
        return f"{self.manufacturer},{self.model},{self.serial},{self.firmware}"

    # ----- clients -------------------------------------------------------------------------------

    def handle(self, line: str) -> str | None:
        """Execute one message (commands joined by `;`) for the controlling client."""
        return self._controller.handle(line)

    def session(self, controller: bool = True) -> Session:
        """A client session: the controller shares the unit's error queue, others are read-only."""
        return self._controller if controller else Session(self, controller=False)

    def queue_error_in(self, session: Session, code: int) -> None:
        saved = self.errors
        self.errors = session.errors
        try:
            self.queue_error(code)
        finally:
            self.errors = saved

    def execute(self, line: str, session: Session) -> str | None:
        with self.lock:
            before = (id(self.state), self.state.version(), self.attached_load_ohm_value)
            saved = self.errors
            self.errors = session.errors
            try:
                replies = self._execute_message(line, session.controller)
            finally:
                self.errors = saved
            trigger.update_regime(self)
            if (id(self.state), self.state.version(), self.attached_load_ohm_value) != before:
                self._changed_at = max(self._changed_at, self.clock())
        return ";".join(replies) if replies else None

    # ----- the simulated world's side ------------------------------------------------------------

    def snapshot(self) -> EmulatorSnapshot:
        """A consistent copy of the physical state, safe to take from any thread."""
        with self.lock:
            s = self.state
            factor = self.display_factor()
            attached = self.attached_load_ohm_value
            divider = 1.0 if math.isinf(attached) else attached / (attached + SOURCE_IMPEDANCE_OHM)
            on = s.output.on
            return EmulatorSnapshot(
                output_on=on, function=s.source.function, frequency_hz=s.source.frequency_hz,
                amplitude_vpp=s.source.emf_vpp * factor, amplitude_unit=s.source.unit,
                offset_v=s.source.emf_offset_v * factor, load_ohm=s.output.load_ohm, attached_load_ohm=attached,
                terminal_vpp=s.source.emf_vpp * divider if on else 0.0,
                terminal_offset_v=s.source.emf_offset_v * divider if on else 0.0,
                remote_state=self.remote_state, changed_at=self._changed_at, mode=s.source.mode,
                burst_mode=s.burst.mode, burst_cycles=s.burst.ncycles, trigger_source=s.trigger.source,
                sync_on=s.output.sync)

    def carrying(self, t0: float, t1: float) -> float:
        """Fraction of the clock interval [t0, t1] during which the output carries the programmed sine."""
        with self.lock:
            return self.recorder.carrying(t0, t1)

    @property
    def timeline(self) -> list[TimelineEvent]:
        """Output on/off, triggers, burst starts and ends and resets, in time order."""
        with self.lock:
            return self.recorder.events(self.clock())

    def external_trigger(self) -> bool:
        """A pulse on the rear-panel Trig In (TRIG:SOUR EXT); returns True if it started a burst."""
        with self.lock:
            if self.state.trigger.source != "EXT":
                return False
            return trigger.fire(self, "EXT")

    def front_panel_reset(self) -> None:
        """An operator at the front panel recalls the factory state (as *RST) and takes the unit local."""
        with self.lock:
            self.set_output(False)
            self.state = type(self.state)()
            self.remote_state = "LOC"
            self.recorder.event(self.clock(), "reset", "front panel")
            trigger.update_regime(self)
            self._changed_at = max(self._changed_at, self.clock())

    def set_gate(self, high: bool) -> None:
        """The level on Trig In, which a gated burst follows."""
        with self.lock:
            trigger.update_regime(self)
            self.recorder.gate(self.clock(), high)

    @property
    def attached_load_ohm(self) -> float:
        """Resistance really connected to the output (math.inf for an open or high-Z input)."""
        return self.attached_load_ohm_value

    @attached_load_ohm.setter
    def attached_load_ohm(self, ohms: float) -> None:
        with self.lock:
            self.attached_load_ohm_value = ohms
            self._changed_at = max(self._changed_at, self.clock())

    def error_queue(self) -> list[tuple[int, str]]:
        """A copy of the pending errors, oldest first (the unit's queue, without reading it)."""
        with self.lock:
            return list(self._controller.errors.entries)

    # ----- parsing -------------------------------------------------------------------------------

    def _execute_message(self, line: str, controller: bool) -> list[str]:
        replies: list[str] = []
        current, current_typed = ROOT, False
        for raw in split_commands(line.strip("\r\n")):
            command = raw.strip()
            if not command:
                continue
            try:
                if command.startswith("*"):
                    reply = self._execute_common(command, controller)
                else:
                    reply, current, current_typed = self._execute_tree(command, current, current_typed, controller)
            except CommandError as exc:
                self.queue_error(exc.code)
                if -199 <= exc.code <= -100:
                    break  # a command error discards the rest of the message
                continue
            if reply is not None:
                replies.append(reply)
        return replies

    def _execute_common(self, command: str, controller: bool) -> str | None:
        header, params = split_header(command)
        query = header.endswith("?")
        entry = COMMON.get(upper(header[:-1] if query else header))
        handler = None if entry is None else (entry.get("get") if query else entry.get("set"))
        if handler is None:
            raise CommandError(-113)
        if not query and not controller:
            raise CommandError(-203)
        self._pause(self.reset_delay_s if header.upper() == "*RST" else self.command_delay_s)
        return handler(self, params)

    def _execute_tree(self, command: str, current: Node, current_typed: bool,
                      controller: bool) -> tuple[str | None, Node, bool]:
        header, params = split_header(command)
        query = header.endswith("?")
        path_text = header[:-1] if query else header
        absolute = path_text.startswith(":")
        tokens = path_text[1:].split(":") if absolute else path_text.split(":")
        if not all(MNEMONIC.fullmatch(token) for token in tokens):
            raise CommandError(-113 if all(tokens) else -102)
        if any(len(token) > MAX_MNEMONIC for token in tokens):
            raise CommandError(-112)
        start = ROOT if absolute else current
        path = resolve(start, tokens)
        if path is None and start is not ROOT and not current_typed:
            start, path = ROOT, resolve(ROOT, tokens)  # the present path was only implied: use the root
        if path is None:
            raise CommandError(-113)
        leaf = path[-1][0]
        handler = leaf.get if query else leaf.set
        if handler is None:
            raise CommandError(-113)
        if not query and not controller and not _switches_off(handler, params):
            raise CommandError(-203)
        self._pause(self.command_delay_s)
        reply = handler(self, params)
        parents = [start] + [node for node, _ in path[:-1]]
        typed_parent = (start is not ROOT and current_typed) or any(typed for _, typed in path[:-1])
        return (reply if query else None), parents[-1], typed_parent

    def _pause(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
