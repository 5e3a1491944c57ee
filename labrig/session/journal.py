"""The journal `steps.jsonl` read line by line: every attempt of every step, and which one is in force.

The one reading of the journal's rules: a line cut short by a crash is skipped (its step is redone), a void line
(`{"void": step_id, "attempt": n, ...}`) drops that attempt, the first attempt of a step not voided is the one in
force, and a line whose names would leave the session is an error, not a line to skip.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from pydantic import ValidationError

from labrig.errors import UnsafePath
from labrig.session import paths
from labrig.session.manifest import StepRecord

#: What became of an attempt: in force, voided by a later (or earlier) void line, or shadowed by an attempt of the
#: same step that was already in force when it was journaled.
AttemptState = Literal["in force", "voided", "shadowed"]


@dataclass(frozen=True)
class Attempt:
    """One journaled attempt at a step: its record, the journal line it is on, and whether it counts."""

    line: int  # 1-based line number in steps.jsonl
    record: StepRecord
    state: AttemptState
    void_reason: str | None = None

    @property
    def in_force(self) -> bool:
        return self.state == "in force"


def read_attempts(lines: Iterable[tuple[int, str]], where: str) -> list[Attempt]:
    """Every readable attempt in the journal's `(line number, text)` lines (from the file `where`), in journal
    order, each with its state."""
    records: list[tuple[int, StepRecord]] = []
    in_force: dict[str, int] = {}  # step id -> index into records
    voided: dict[tuple[str, int], str] = {}
    shadowed: set[int] = set()
    voided_now: set[int] = set()
    for number, line in lines:
        if not line.strip():
            continue
        if line.startswith('{"void"'):
            void = _void_line(line)
            if void is not None:
                key, reason = void
                voided[key] = reason
                index = in_force.get(key[0])
                if index is not None and records[index][1].attempt == key[1]:
                    del in_force[key[0]]
                    voided_now.add(index)
            continue
        try:
            record = StepRecord.model_validate_json(line)
        except ValidationError as exc:
            raise_if_unsafe(exc, f"{where} line {number}")
            continue
        except ValueError:
            continue
        records.append((number, record))
        if (record.step_id, record.attempt) in voided:
            voided_now.add(len(records) - 1)
        elif record.step_id in in_force:
            shadowed.add(len(records) - 1)
        else:
            in_force[record.step_id] = len(records) - 1
    attempts = []
    for index, (number, record) in enumerate(records):
        state: AttemptState = ("voided" if index in voided_now else "shadowed" if index in shadowed else "in force")
        attempts.append(Attempt(number, record, state, voided.get((record.step_id, record.attempt))
                                if state == "voided" else None))
    return attempts


def in_force(attempts: list[Attempt]) -> list[StepRecord]:
    """The records that count, in the order their steps were first recorded for good."""
    return [a.record for a in attempts if a.in_force]


def is_void_line(line: str) -> bool:
    """True for a well-formed void line (`Session.void_step`): part of the journal, not damage."""
    return line.startswith('{"void"') and _void_line(line) is not None


def _void_line(line: str) -> tuple[tuple[str, int], str] | None:
    try:
        data = json.loads(line)
        return (str(data["void"]), int(data["attempt"])), str(data.get("reason") or "")
    except (ValueError, KeyError, TypeError, RecursionError):
        return None


def raise_if_unsafe(exc: ValidationError, where: str) -> None:
    """A journal line whose names would leave the session is an error, not a line to skip silently."""
    for error in exc.errors():
        if error["type"] == paths.UNSAFE_ERROR:
            field = ".".join(str(p) for p in error["loc"]) or "video"
            raise UnsafePath(f"{where}: field {field}: {error['msg']}", paths.JOURNAL_FIX)
