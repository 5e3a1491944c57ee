"""The sweep plan: which frequencies, at what voltage, how often, in which order, for how long."""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from labrig.analysis.adaptive import AdaptiveSettings, coarse_pass, lattice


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
    adaptive: AdaptiveSettings | None = Field(None, description="refine the sweep where the data call for it "
                                              "(step_hz is then the coarse pass's step); None: a fixed grid")

    @model_validator(mode="after")
    def _range(self) -> SweepPlan:
        problem = grid_problem(self.start_hz, self.stop_hz, self.step_hz)
        if problem is not None:
            raise ValueError(problem)
        if self.n_grid > 100_000:
            raise ValueError(f"{self.n_grid} frequencies per repeat is more than 100000")
        if self.adaptive is not None:
            if self.n_grid > self.adaptive.budget:
                raise ValueError(f"the coarse pass has {self.n_grid} frequencies (step {self.step_hz:g} Hz), more "
                                 f"than the budget of {self.adaptive.budget}: raise the step or the budget")
            if lattice(self.start_hz, self.stop_hz, self.adaptive).size > 1_000_000:
                raise ValueError("the minimum step is too fine for the range (over a million frequencies)")
        return self

    @property
    def n_grid(self) -> int:
        """Frequencies of the fixed grid (of an adaptive plan: its coarse pass)."""
        return int(np.floor((self.stop_hz - self.start_hz) / self.step_hz + 1e-9)) + 1

    @property
    def n_frequencies(self) -> int:
        """Frequencies per repeat (of an adaptive plan: the most it may place, its budget)."""
        return self.adaptive.budget if self.adaptive is not None else self.n_grid

    def frequencies(self) -> np.ndarray:
        """The fixed grid's frequencies in ascending order (start, start+step, ... ≤ stop); of an adaptive plan
        its coarse pass."""
        if self.adaptive is not None:
            return np.array([p.freq_hz for p in coarse_pass(self.start_hz, self.stop_hz, self.step_hz)])
        return self.start_hz + self.step_hz * np.arange(self.n_grid)

    def possible_frequencies(self) -> np.ndarray:
        """Every frequency the plan may ever drive (what the limits are checked for before anything is on)."""
        if self.adaptive is not None:
            return lattice(self.start_hz, self.stop_hz, self.adaptive)
        return self.frequencies()

    def steps(self) -> list[PlannedStep]:
        """Every step in the order it is run: repeats one after another, each in the plan's order (of an
        adaptive plan: its coarse pass; `labrig.adaptive_plan` adds the rounds decided since)."""
        return self.round_steps(self.frequencies(), first_index=0, round_number=0)

    def round_steps(self, freqs: np.ndarray, first_index: int, round_number: int) -> list[PlannedStep]:
        """`freqs` in every repeat, each repeat in the plan's order; indices continue from `first_index`."""
        freqs = np.sort(np.asarray(freqs, dtype=float))
        rng = np.random.default_rng(self.seed if round_number == 0 else [self.seed, round_number])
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
            steps.extend(PlannedStep(run=run, index=first_index + i, freq_hz=float(f), volts=self.volts)
                         for i, f in enumerate(order))
        return steps

    @property
    def n_steps(self) -> int:
        return self.n_frequencies * self.repeats

    @property
    def drive_on_per_step_s(self) -> float:
        return self.settle_s + self.record_s
