"""What the rig does not control but the runner needs: time passing, where the robot is, putting it back.

The real lab (`Lab`) lets time pass on the wall clock and asks the operator; the simulated world
(`labrig.simworld.world.SimWorld`) implements the same interface on its own clock and moves the robot itself,
so the runner never asks which bench it is on.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from typing import Protocol

Ask = Callable[[str], object]  # asks the operator and waits; what it returns is not used


class Surroundings(Protocol):
    """The bench's surroundings as the rig and the runner see them."""

    def wait(self, seconds: float) -> None:
        """Let `seconds` pass on the bench's clock."""

    def dot_x_px(self) -> float | None:
        """Where the dot is in the image now, if known without analysing the video (else None)."""

    def put_back(self, ask: Ask, message: str, always_ask: bool) -> None:
        """Put the robot back in the middle of the view: ask the operator, or do it if the world can."""

    @property
    def puts_back_unattended(self) -> bool:
        """True when putting the robot back costs nobody anything (then the runner does it more eagerly)."""

    def true_speed_mm_s(self) -> float | None:
        """The robot's true speed in the last recording, where it is known (a simulated robot), else None."""

    def trigger_time_s(self) -> float | None:
        """Camera-clock time of the generator's last trigger, where the rig can see it, else None."""

    def resume(self, earlier_freqs_hz: Iterable[float]) -> None:
        """Remember the drives of an earlier run of this session (on resume)."""


class Lab:
    """The real lab: the wall clock, and an operator who puts the robot back when asked."""

    def wait(self, seconds: float) -> None:
        time.sleep(seconds)

    def dot_x_px(self) -> float | None:
        return None

    def put_back(self, ask: Ask, message: str, always_ask: bool) -> None:
        ask(message)

    @property
    def puts_back_unattended(self) -> bool:
        return False

    def true_speed_mm_s(self) -> float | None:
        return None

    def trigger_time_s(self) -> float | None:
        return None  # a hardware trigger line starts the camera itself

    def resume(self, earlier_freqs_hz: Iterable[float]) -> None:
        """The real robot needs no reminder."""
