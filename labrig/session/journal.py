"""The grammar of `steps.jsonl`, shared by every reader (resume, analyze, `sessions check`, its repair).

A journal holds, one JSON object a line, in the order they were written:

- a **step record** (`StepRecord`): an attempt of a step, recorded and verified;
- a **void line** `{"void": step_id, "attempt": n, "reason": ..., "utc": ...}`: that attempt is not to be
  trusted (its video was damaged, its timing stretched, ...); resume records the step again;
- anything else is a **bad line**: cut short by a crash (`torn`) or damaged; `sessions check --repair` moves it
  to `steps.quarantine.jsonl`.

The attempt **in force** for a step is its latest record (by position) whose attempt no void line names, so
any order of resume, check, repair and analyze leaves the latest good attempt in force. `parse` classifies a whole
journal's text (for `sessions check` and its repair); `read_attempts` streams one (for the session store and the
Python API), with the same rules, and refuses a line whose names would leave the session.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Literal

from pydantic import ValidationError

from labrig.errors import UnsafePath
from labrig.session import paths
from labrig.session.manifest import StepRecord

VOID_KEYS = frozenset({"void", "attempt", "reason", "utc"})
_STEP_ID = re.compile(r'"(?:step_id|void)"\s*:\s*"([^"]+)"')


@dataclass(frozen=True)
class BadLine:
    """A non-blank journal line that is neither a step record nor a void line."""

    number: int  # 1-based line number in steps.jsonl
    text: str
    step_id: str | None
    torn: bool  # looks like a line cut short by a crash (its step is simply redone)
    reason: str = "not a step record"  # e.g. "field step_id: 'x' is not a step id such as r01_0010000Hz"
    unsafe: bool = False  # a name in it would leave the session folder
    overlong: bool = False  # longer than untrusted.LINE_BYTES: its text is not held (see `check._quarantine`)


@dataclass(frozen=True)
class VoidLine:
    number: int
    step_id: str
    attempt: int
    reason: str


@dataclass
class Journal:
    """Every line of a journal, classified."""

    records: list[tuple[int, StepRecord]] = field(default_factory=list)  # (line number, record), in order
    voids: list[VoidLine] = field(default_factory=list)
    bad: list[BadLine] = field(default_factory=list)

    @property
    def voided(self) -> set[tuple[str, int]]:
        return {(v.step_id, v.attempt) for v in self.voids}

    def in_force(self) -> dict[str, StepRecord]:
        """The latest unvoided record of each step, in the order the steps first appear."""
        voided = self.voided
        out: dict[str, StepRecord] = {}
        for _, record in self.records:
            if (record.step_id, record.attempt) in voided:
                continue
            out[record.step_id] = record  # a later attempt replaces an earlier one in place
        return out

    def in_force_lines(self) -> dict[str, int]:
        """Line number of each step's record in force."""
        voided = self.voided
        out: dict[str, int] = {}
        for number, record in self.records:
            if (record.step_id, record.attempt) not in voided:
                out[record.step_id] = number
        return out


def classify(number: int, line: str) -> StepRecord | VoidLine | BadLine:
    """One non-blank journal line: a step record, a void line, or a bad line (the grammar above)."""
    if line.lstrip().startswith('{"void"'):
        return _void(number, line)
    try:
        return StepRecord.model_validate_json(line)
    except ValueError as exc:
        return _bad(number, line, exc)


def parse(text: str) -> Journal:
    """Classify every non-blank line of a journal's text."""
    journal = Journal()
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        item = classify(number, line)
        if isinstance(item, VoidLine):
            journal.voids.append(item)
        elif isinstance(item, BadLine):
            journal.bad.append(item)
        else:
            journal.records.append((number, item))
    return journal


def void_text(step_id: str, attempt: int, reason: str, utc: str) -> str:
    """The one line that voids an attempt (the only writer of void lines)."""
    return json.dumps({"void": step_id, "attempt": attempt, "reason": reason, "utc": utc})


def _void(number: int, line: str) -> VoidLine | BadLine:
    torn = not line.rstrip().endswith("}")
    try:
        data = json.loads(line)
    except (ValueError, RecursionError):  # RecursionError: nesting deeper than the parser follows
        return _bad_void(number, line, torn, "not JSON")
    if not isinstance(data, dict) or not set(data) <= VOID_KEYS:
        return _bad_void(number, line, torn, "a void line with unknown fields")
    step_id, attempt, reason = data.get("void"), data.get("attempt"), data.get("reason", "")
    if not isinstance(step_id, str) or not paths.STEP_ID.fullmatch(step_id):
        return _bad_void(number, line, torn, "field void: not a step id")
    if isinstance(attempt, bool) or not isinstance(attempt, int) or attempt < 1:
        return _bad_void(number, line, torn, "field attempt: not a positive whole number")
    return VoidLine(number, step_id, attempt, str(reason))


def _bad_void(number: int, line: str, torn: bool, reason: str) -> BadLine:
    match = _STEP_ID.search(line)
    return BadLine(number, line, match.group(1) if match else None, torn, reason)


def _bad(number: int, line: str, exc: ValueError) -> BadLine:
    match = _STEP_ID.search(line)
    torn = line.lstrip().startswith('{"step_id"') and not line.rstrip().endswith("}")
    unsafe = [e for e in exc.errors() if e["type"] == paths.UNSAFE_ERROR] if isinstance(exc, ValidationError) else []
    reason = (f"field {'.'.join(str(p) for p in unsafe[0]['loc']) or 'video'}: {unsafe[0]['msg']}" if unsafe
              else _reason(exc))
    return BadLine(number, line, match.group(1) if match else None, torn, reason, bool(unsafe))


def _reason(exc: ValueError) -> str:
    """What is wrong with a journal line, naming the field where pydantic can."""
    errors = getattr(exc, "errors", None)
    if not callable(errors) or not errors():
        return "not a step record"
    first = errors()[0]
    where = ".".join(str(p) for p in first.get("loc", ())) or "video"
    return "not JSON" if first.get("type") == "json_invalid" else f"field {where}: {first.get('msg', '')}"


# ---- attempts, streamed (the session store and the Python API) ------------------------------------------------

#: What became of an attempt: in force, voided by a void line, or superseded by a later unvoided attempt of the
#: same step (the latest good attempt is the one in force).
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
    """Every step record in the journal's `(line number, text)` lines (from the file `where`), in journal order,
    each with its state by the grammar above; bad lines are skipped (their steps are redone), except one whose
    names would leave the session, which is an error."""
    records: list[tuple[int, StepRecord]] = []
    voids: dict[tuple[str, int], str] = {}
    for number, line in lines:
        if not line.strip():
            continue
        item = classify(number, line)
        if isinstance(item, VoidLine):
            voids[(item.step_id, item.attempt)] = item.reason
        elif isinstance(item, BadLine):
            if item.unsafe:
                raise UnsafePath(f"{where} line {number}: {item.reason}", paths.JOURNAL_FIX)
        else:
            records.append((number, item))
    latest: dict[str, int] = {}  # step id -> index of its latest unvoided record
    for index, (_, record) in enumerate(records):
        if (record.step_id, record.attempt) not in voids:
            latest[record.step_id] = index
    in_force_at = set(latest.values())
    attempts = []
    for index, (number, record) in enumerate(records):
        key = (record.step_id, record.attempt)
        state: AttemptState = ("voided" if key in voids else "in force" if index in in_force_at else "shadowed")
        attempts.append(Attempt(number, record, state, voids.get(key) if state == "voided" else None))
    return attempts


def in_force(attempts: list[Attempt]) -> list[StepRecord]:
    """The records that count, one per step, in the order the steps first appear in the journal."""
    first: dict[str, int] = {}
    for position, attempt in enumerate(attempts):
        if attempt.state != "voided":
            first.setdefault(attempt.record.step_id, position)
    chosen = {a.record.step_id: a.record for a in attempts if a.in_force}
    return [chosen[step] for step, _ in sorted(first.items(), key=lambda kv: kv[1]) if step in chosen]


def is_void_line(line: str) -> bool:
    """True for a well-formed void line (`Session.void_step`): part of the journal, not damage."""
    return line.lstrip().startswith('{"void"') and isinstance(_void(0, line), VoidLine)
