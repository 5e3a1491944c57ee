"""The sweep plan: which frequencies, at what voltage, how often, in which order, for how long."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class PlannedStep(BaseModel):
    """One step of the plan; `step_id` names its files and its journal line."""

    model_config = ConfigDict(frozen=True)

    run: int
    index: int
    freq_hz: float
    volts: float

    @property
    def step_id(self) -> str:
        return step_id(self.run, self.freq_hz)


def step_id(run: int, freq_hz: float) -> str:
    """Stable name of a step: the repeat number and the frequency to the millihertz."""
    millihertz = int(round(freq_hz * 1000))
    whole, frac = divmod(millihertz, 1000)
    return f"r{run:02d}_{whole:07d}Hz" + (f"{frac:03d}" if frac else "")


def grid_problem(start_hz: float, stop_hz: float, step_hz: float) -> str | None:
    """What is wrong with a start/stop/step grid, or None: a step wider than a non-empty range would plan the start
    alone, which is never what a range was given for."""
    if stop_hz < start_hz:
        return f"stop ({stop_hz:g} Hz) is below start ({start_hz:g} Hz)"
    if stop_hz > start_hz and step_hz > stop_hz - start_hz + 1e-9 * step_hz:
        return (f"the step ({step_hz:g} Hz) is wider than the range {start_hz:g}-{stop_hz:g} Hz, so only "
                f"{start_hz:g} Hz would be planned; give a step no wider than the range (or --stop = --start)")
    return None


class SweepPlan(BaseModel):
    """A stepped-sine sweep repeated `repeats` times; defaults are the paper's protocol."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    start_hz: float = Field(10e3, gt=0)
    stop_hz: float = Field(100e3, gt=0)
    step_hz: float = Field(1e3, gt=0)
    volts: float = Field(75.0, gt=0, description="peak volts at the PZT (amplifier output)")
    repeats: int = Field(3, ge=1, le=1000)
    order: Literal["ascending", "descending", "shuffled", "alternating"] = "ascending"
    settle_s: float = Field(0.5, ge=0)
    record_s: float = Field(1.0, gt=0)
    seed: int = Field(0, description="seed of the shuffled order, so the order is reproducible")

    @model_validator(mode="after")
    def _range(self) -> SweepPlan:
        problem = grid_problem(self.start_hz, self.stop_hz, self.step_hz)
        if problem is not None:
            raise ValueError(problem)
        if self.n_frequencies > 100_000:
            raise ValueError(f"{self.n_frequencies} frequencies per repeat is more than 100000")
        return self

    @property
    def n_frequencies(self) -> int:
        return int(np.floor((self.stop_hz - self.start_hz) / self.step_hz + 1e-9)) + 1

    def frequencies(self) -> np.ndarray:
        """The plan's frequencies in ascending order (start, start+step, ... ≤ stop)."""
        return self.start_hz + self.step_hz * np.arange(self.n_frequencies)

    def steps(self) -> list[PlannedStep]:
        """Every step in the order it is run: repeats one after another, each in the plan's order."""
        freqs = self.frequencies()
        rng = np.random.default_rng(self.seed)
        steps: list[PlannedStep] = []
        for run in range(1, self.repeats + 1):
            if self.order == "ascending":
                order = freqs
            elif self.order == "descending":
                order = freqs[::-1]
            elif self.order == "alternating":
                order = freqs if run % 2 else freqs[::-1]
            else:
                order = rng.permutation(freqs)
            steps.extend(PlannedStep(run=run, index=i, freq_hz=float(f), volts=self.volts)
                         for i, f in enumerate(order))
        return steps

    @property
    def n_steps(self) -> int:
        return self.n_frequencies * self.repeats

    @property
    def drive_on_per_step_s(self) -> float:
        return self.settle_s + self.record_s
