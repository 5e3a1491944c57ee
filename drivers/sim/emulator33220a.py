"""Compatibility import path of the 33220A emulator; the implementation lives in `labrig.drivers.sim.e33220a`."""

from labrig.drivers.sim.e33220a import ERROR_QUEUE_DEPTH, Emulator33220A, EmulatorSnapshot, Session, TimelineEvent

__all__ = ["ERROR_QUEUE_DEPTH", "Emulator33220A", "EmulatorSnapshot", "Session", "TimelineEvent"]
