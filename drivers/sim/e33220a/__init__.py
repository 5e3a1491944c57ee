"""Agilent 33220A SCPI emulator, one module per subsystem (see docs/instruments.md for what it models)."""

from labrig.drivers.sim.e33220a.core import ERROR_QUEUE_DEPTH
from labrig.drivers.sim.e33220a.emulator import Emulator33220A, EmulatorSnapshot, Session
from labrig.drivers.sim.e33220a.timeline import TimelineEvent

__all__ = ["ERROR_QUEUE_DEPTH", "Emulator33220A", "EmulatorSnapshot", "Session", "TimelineEvent"]
