"""The grammar of `steps.jsonl`, shared by every reader (resume, analyze, `sessions check`, its repair).

A journal holds, one JSON object a line, in the order they were written:

- a **step record** (`StepRecord`): an attempt of a step, recorded and verified;
- a **void line** `{"void": step_id, "attempt": n, "reason": ..., "utc": ...}`: that attempt is not to be
  trusted (its video was damaged, its timing stretched, ...); resume records the step again;
- anything else is a **bad line**: cut short by a crash (`torn`) or damaged; `sessions check --repair` moves it
  to `steps.quarantine.jsonl`.

The attempt **in force** for a step is its latest record (by position) whose attempt no void line names, so
any order of resume, check, repair and analyze leaves the latest good attempt in force.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field

from pydantic import ValidationError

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


def parse(text: str) -> Journal:
    """Classify every non-blank line of a journal's text."""
    journal = Journal()
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if line.lstrip().startswith('{"void"'):
            void = _void(number, line)
            if isinstance(void, VoidLine):
                journal.voids.append(void)
            else:
                journal.bad.append(void)
            continue
        try:
            record = StepRecord.model_validate_json(line)
        except ValueError as exc:
            journal.bad.append(_bad(number, line, exc))
            continue
        journal.records.append((number, record))
    return journal


def void_text(step_id: str, attempt: int, reason: str, utc: str) -> str:
    """The one line that voids an attempt (the only writer of void lines)."""
    return json.dumps({"void": step_id, "attempt": attempt, "reason": reason, "utc": utc})


def _void(number: int, line: str) -> VoidLine | BadLine:
    torn = not line.rstrip().endswith("}")
    try:
        data = json.loads(line)
    except ValueError:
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
