"""An adaptive session's decided steps: the rounds the planner placed, journaled in `plan.jsonl` before they run.

`plan.jsonl` holds one line per round, `{"round": n, "placements": [{"freq_hz", "rule"}, ...], "utc": ...}`,
appended with fsync before any step of the round is switched on. A line cut short by a crash is skipped (that
round is decided again from the same data, so the same); a line that is not a round of this plan (off the
plan's lattice, outside its range, an unknown rule, a round out of order) is refused as damage. The steps of a
session are the plan's rounds, in order, each measured in every repeat (`SweepPlan.round_steps`).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from labrig.analysis.adaptive import RULES, Placement, coarse_pass, next_round
from labrig.analysis.compare import SpeedCurve
from labrig.atomic import append_line_durable, read_bytes_nofollow
from labrig.errors import SessionError
from labrig.events import utc_now
from labrig.plan import PlannedStep, SweepPlan

if TYPE_CHECKING:
    import pandas as pd

log = logging.getLogger(__name__)
PLAN_JOURNAL = "plan.jsonl"
#: Most lines plan.jsonl may hold (a hostile file cannot make labrig read forever).
MAX_ROUNDS = 100_000


class PlacementLine(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    freq_hz: float
    rule: str


class RoundLine(BaseModel):
    """One round of plan.jsonl."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    round: int = Field(ge=0)
    placements: list[PlacementLine]
    utc: str = ""


def read_rounds(session_path: Path, plan: SweepPlan) -> list[RoundLine]:
    """The rounds journaled so far, checked against the plan; damage is a SessionError naming the line."""
    path = Path(session_path) / PLAN_JOURNAL
    if not path.exists() and not path.is_symlink():
        return []
    try:
        text = read_bytes_nofollow(path).decode("utf-8", errors="replace")
    except OSError as exc:
        raise SessionError(f"cannot read {path} ({exc.strerror})", "check the file's permissions (ls -l)") from None
    lines = text.split("\n")
    complete = lines[:-1]  # the last piece has no newline: cut short by a crash (or empty)
    if lines[-1].strip():
        log.warning("%s: its last line was cut short (a crash while writing); that round is decided again", path)
    if len(complete) > MAX_ROUNDS:
        raise SessionError(f"{path} has more than {MAX_ROUNDS} lines", "restore it from a backup")
    allowed = set(np.round(plan.possible_frequencies(), 3).tolist()) if plan.adaptive else set()
    rounds: list[RoundLine] = []
    for number, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        fix = "restore plan.jsonl from a backup (it must hold only the rounds labrig placed)"
        try:
            entry = RoundLine.model_validate_json(line)
        except ValidationError:
            raise SessionError(f"{path} line {number} is not a round of the adaptive plan", fix) from None
        if entry.round != len(rounds):
            raise SessionError(f"{path} line {number} is round {entry.round}, expected {len(rounds)}", fix)
        for placement in entry.placements:
            if placement.rule not in RULES:
                raise SessionError(f"{path} line {number}: unknown rule {placement.rule!r}", fix)
            if round(placement.freq_hz, 3) not in allowed:
                raise SessionError(f"{path} line {number}: {placement.freq_hz:g} Hz is not a frequency this plan "
                                   "may place (outside its range or off its lattice)", fix)
        rounds.append(entry)
    return rounds


def decided_steps(plan: SweepPlan, rounds: list[RoundLine]) -> list[PlannedStep]:
    """Every step of the decided rounds in run order (round by round, each round in every repeat)."""
    steps: list[PlannedStep] = []
    first = 0
    for entry in rounds:
        freqs = np.array([p.freq_hz for p in entry.placements], dtype=float)
        steps.extend(plan.round_steps(freqs, first_index=first, round_number=entry.round))
        first += freqs.size
    return steps


def session_steps(session_path: Path, plan: SweepPlan) -> list[PlannedStep]:
    """The session's steps: the fixed grid, or an adaptive plan's coarse pass and the rounds decided since."""
    if plan.adaptive is None:
        return plan.steps()
    rounds = read_rounds(session_path, plan)
    return decided_steps(plan, rounds) if rounds else plan.steps()


def rules_by_frequency(session_path: Path, plan: SweepPlan) -> dict[float, str]:
    """Which rule placed each frequency (the fixed grid's are all "grid")."""
    if plan.adaptive is None:
        return {round(float(f), 3): "grid" for f in plan.frequencies()}
    rounds = read_rounds(session_path, plan)
    if not rounds:
        return {p.freq_hz: p.rule for p in coarse_pass(plan.start_hz, plan.stop_hz, plan.step_hz)}
    return {round(p.freq_hz, 3): p.rule for entry in rounds for p in entry.placements}


def append_round(session_path: Path, number: int, placements: list[Placement]) -> RoundLine:
    """Journal a round durably (fsync) before any of its steps runs."""
    entry = RoundLine(round=number, placements=[PlacementLine(freq_hz=p.freq_hz, rule=p.rule) for p in placements],
                      utc=utc_now().isoformat())
    append_line_durable(Path(session_path) / PLAN_JOURNAL, entry.model_dump_json())
    return entry


#: Builds the model-guided rule's predictor from the coarse curve (None: no fit possible).
ModelGuessFactory = Callable[[SpeedCurve], Callable[[np.ndarray], np.ndarray] | None]


class AdaptiveSource:
    """The runner's steps for an adaptive plan: what is decided, and the next round from the data so far."""

    def __init__(self, session_path: Path, plan: SweepPlan, speeds: Callable[[], pd.DataFrame],
                 model: ModelGuessFactory | None = None) -> None:
        if plan.adaptive is None:
            raise ValueError("an adaptive source needs an adaptive plan")
        self.path = Path(session_path)
        self.plan = plan
        self.settings = plan.adaptive
        self._speeds = speeds
        self._model = model

    def start(self) -> list[RoundLine]:
        """Journal the coarse pass (round 0) if nothing is decided yet; the rounds decided so far."""
        rounds = read_rounds(self.path, self.plan)
        if not rounds:
            rounds = [append_round(self.path, 0, coarse_pass(self.plan.start_hz, self.plan.stop_hz,
                                                               self.plan.step_hz))]
        return rounds

    def steps(self) -> list[PlannedStep]:
        return decided_steps(self.plan, self.start())

    def extend(self) -> tuple[RoundLine, list[PlannedStep]] | None:
        """Decide the next round from every analysed step, journal it, and return it with its steps; None when the
        plan is complete (budget spent, or nothing left that is wider than the minimum step where it matters)."""
        from labrig.analysis.compare import aggregate_repeats
        from labrig.analysis.errors import AnalysisError

        rounds = self.start()
        placed = [p.freq_hz for entry in rounds for p in entry.placements]
        table = self._speeds()
        try:
            curve = aggregate_repeats(table)
        except AnalysisError:
            curve = None
        number = len(rounds)
        chosen = next_round(self.settings, self.plan.start_hz, self.plan.stop_hz, placed, curve, number,
                            seed=self.plan.seed, model=self._model)
        if not chosen:
            return None
        entry = append_round(self.path, number, chosen)
        first = len(set(round(f, 3) for f in placed))
        freqs = np.array([p.freq_hz for p in chosen], dtype=float)
        return entry, self.plan.round_steps(freqs, first_index=first, round_number=number)


def kappa_guess(params: object, amplitude_m: float) -> ModelGuessFactory:
    """The model-guided rule's predictor: the model with kappa fitted (cheaply: 15 model evaluations in the first
    stage) to the curve so far; None if the fit fails."""
    from labrig.analysis.errors import AnalysisError
    from labrig.analysis.fit import FitOptions, fit_speed_curve, model_speeds_mm_s
    from labrig.analysis.model import RobotParams

    nominal = params if isinstance(params, RobotParams) else RobotParams.model_validate(params)

    def factory(curve: SpeedCurve) -> Callable[[np.ndarray], np.ndarray] | None:
        try:
            result = fit_speed_curve(curve, nominal, amplitude_m, fit=("kappa",), options=FitOptions(design_points=15))
        except (AnalysisError, ValueError, FloatingPointError) as exc:
            log.warning("model-guided rule skipped: the kappa fit failed (%s)", exc)
            return None
        if not math.isfinite(result.kappa) or result.at_search_edge:
            return None
        fitted = nominal.model_copy(update={"kappa": result.kappa})
        return lambda freqs: model_speeds_mm_s(fitted, amplitude_m, np.asarray(freqs, dtype=float))

    return factory


def placements_json(entry: RoundLine) -> list[dict[str, object]]:
    return [json.loads(p.model_dump_json()) for p in entry.placements]


__all__ = ["PLAN_JOURNAL", "AdaptiveSource", "RoundLine", "append_round", "decided_steps", "kappa_guess",
           "placements_json", "read_rounds", "rules_by_frequency", "session_steps"]
