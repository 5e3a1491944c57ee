"""Tables of one session for people and notebooks: the journal's attempts, tidy speeds, per-frequency summary.

Pure functions of what was read from the session (records, summaries, the speed table); the statistics are the
ones of `labrig.analysis.compare` (`aggregate_repeats`), so the report, `sessions show` and a notebook agree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
import pandas as pd

from labrig.analysis.compare import SpeedCurve, predicted_at
from labrig.session.journal import Attempt

#: Shown as a flag when fewer than this share of a step's frames had the dot.
MIN_FOUND_SHARE = 0.9
#: The columns of `SessionData.speeds`, in order.
SPEED_COLUMNS = ["run", "freq_hz", "speed_mm_s", "speed_se_mm_s", "quality", "flags", "step_id", "volts",
                 "direction", "frames", "frames_found", "lost_reason", "paper_speed_mm_s", "predicted_speed_mm_s"]
#: The columns of `SessionData.summary`, in order.
SUMMARY_COLUMNS = ["freq_hz", "n", "mean_mm_s", "std_mm_s", "sem_mm_s", "tracking_se_mm_s", "bar_mm_s",
                   "nominal_mm_s"]
_STEP_FIELDS = ["step_id", "run", "index", "freq_hz", "volts", "attempt"]
#: How a step's tracking went: usable, usable with warnings, or no speed.
Quality = Literal["ok", "warn", "lost"]


def as_quality(text: object) -> Quality:
    """A quality read back from a table; anything unknown counts as lost."""
    return text if text in ("ok", "warn", "lost") else "lost"


def step_quality(summary: Mapping[str, Any] | None, has_track: bool) -> tuple[Quality, list[str]]:
    """'ok', 'warn' or 'lost' and the flags behind it, from a step's tracking summary."""
    if summary is None:
        return "lost", ["not analysed"]
    flags = [str(w) for w in summary.get("warnings") or []]
    speed = summary.get("speed_mm_s")
    lost = summary.get("lost_reason")
    if lost or speed is None or (isinstance(speed, float) and math.isnan(speed)):
        return "lost", [str(lost or "no speed")] + flags
    frames, found = summary.get("frames") or 0, summary.get("frames_found") or 0
    if frames and found / frames < MIN_FOUND_SHARE:
        flags.append(f"dot found in {100 * found / frames:.0f} % of frames")
    if not has_track:
        flags.append("no track file")
    flags = list(dict.fromkeys(flags))
    return ("warn" if flags else "ok"), flags


def steps_frame(attempts: Sequence[Attempt], analysed: set[str]) -> pd.DataFrame:
    """One row per journaled attempt, in journal order: the record's fields, its state and whether it counts."""
    rows = []
    for attempt in attempts:
        row = attempt.record.model_dump(mode="python")
        row.update(state=attempt.state, in_force=attempt.in_force, void_reason=attempt.void_reason,
                   journal_line=attempt.line, analysed=attempt.in_force and attempt.record.step_id in analysed)
        rows.append(row)
    from labrig.session.manifest import StepRecord

    columns = _STEP_FIELDS + ["in_force", "state", "void_reason", "analysed", "journal_line"]
    columns += [c for c in StepRecord.model_fields if c not in columns]
    table = pd.DataFrame(rows, columns=columns)
    for name in ("output_on_utc", "output_off_utc"):
        table[name] = pd.to_datetime(table[name], utc=True)
    return table.astype({"in_force": bool, "analysed": bool})


def speeds_frame(speeds: pd.DataFrame, summaries: Mapping[str, Mapping[str, Any]],
                 has_track: Mapping[str, bool]) -> pd.DataFrame:
    """The derived `speeds.csv` as a tidy table, each step with its quality ('ok', 'warn', 'lost') and flags."""
    table = speeds.copy()
    for name in SPEED_COLUMNS:
        if name not in table.columns:
            table[name] = None
    quality, flags = [], []
    for step_id in table["step_id"]:
        key = str(step_id)
        q, f = step_quality(summaries.get(key), has_track.get(key, False))
        quality.append(q)
        flags.append("; ".join(f))
    table["quality"], table["flags"] = quality, flags
    for name in ("speed_mm_s", "speed_se_mm_s", "paper_speed_mm_s", "predicted_speed_mm_s", "freq_hz", "volts"):
        table[name] = pd.to_numeric(table[name], errors="coerce").astype(float)
    table = table[SPEED_COLUMNS + [c for c in table.columns if c not in SPEED_COLUMNS]]
    return table.sort_values(["run", "freq_hz"], kind="stable").reset_index(drop=True)


def summary_frame(curve: SpeedCurve | None, nominal: pd.DataFrame) -> pd.DataFrame:
    """Per frequency: repeats with a speed (n), mean, std between repeats, the effective standard error the report
    tests significance with, the tracking-only error, the error bar the report draws, and the nominal prediction."""
    if curve is None:
        return pd.DataFrame(columns=SUMMARY_COLUMNS)
    tracking = curve.tracking_se_mm_s if curve.tracking_se_mm_s is not None else np.zeros(curve.freq_hz.size)
    plan = nominal[nominal["grid"] == "plan"] if "grid" in nominal.columns else nominal
    if len(plan):
        predicted = predicted_at(curve.freq_hz, plan["freq_hz"].to_numpy(float), plan["speed_mm_s"].to_numpy(float))
    else:
        predicted = np.full(curve.freq_hz.size, np.nan)
    table = pd.DataFrame({"freq_hz": curve.freq_hz, "n": curve.n.astype(int), "mean_mm_s": curve.mean_mm_s,
                          "std_mm_s": curve.std_mm_s, "sem_mm_s": curve.sem_mm_s, "tracking_se_mm_s": tracking,
                          "bar_mm_s": curve.bars_mm_s, "nominal_mm_s": predicted}, columns=SUMMARY_COLUMNS)
    table.attrs.update(error_kind=curve.error_kind, sem_kind=curve.sem_kind, repeats=curve.repeats)
    return table
