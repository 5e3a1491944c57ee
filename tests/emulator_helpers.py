"""Helpers for the emulator tests."""

from __future__ import annotations


class SettableClock:
    """A clock the test moves by hand (`clock.now = ...`), so emulator timestamps and delays are exact."""

    def __init__(self, now: float = 100.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now
