"""What `labrig resume` (and every run of a session) checks before anything is switched on: the session is not
complete, session.json still has the plan and bench it was started with, the journal matches the plan, and the
limits are the stricter of the session's and of its bench file as it is now."""

from __future__ import annotations

import logging
from pathlib import Path

from labrig.bench_file import BenchConfig, load_bench
from labrig.errors import LabrigError, SessionError
from labrig.integrity import check_journal, verify_hash
from labrig.rig import check_plan
from labrig.session.manifest import SessionManifest
from labrig.session.store import Session

log = logging.getLogger(__name__)


def resumable(session: Session) -> Session:
    """Refuse to resume a session that is complete, unless a journaled video is missing or no longer matches
    its checksum: then that step is recorded again (the damaged file is set aside, never deleted)."""
    from labrig.integrity import check_record

    manifest = session.manifest
    if manifest.status == "complete" and not any(check_record(session.path, r) for r in session.steps()):
        raise SessionError(f"session {session.path.name} is already complete",
                           "start a new sweep with labrig run-sweep, or re-analyse it with labrig analyze")
    return session


def verified_manifest(session: Session) -> SessionManifest:
    """The manifest, after checking its plan hash and every journal line against its plan."""
    manifest = session.manifest
    from labrig.adaptive_plan import session_steps

    verify_hash(manifest.plan_sha256, manifest.plan, manifest.bench, session.path / "session.json")
    check_journal(session.steps(), manifest.plan, session_steps(session.path, manifest.plan))
    return manifest


def effective_bench(manifest: SessionManifest) -> BenchConfig:
    """The session's bench with the stricter of its limits and those of its bench file as it is now (if the
    file is still there); the plan is checked against the result."""
    bench = manifest.bench
    source = manifest.bench_source
    current = _current_bench(source)
    if current is not None:
        safety = bench.safety.model_copy(update={
            "max_pzt_volts": min(bench.safety.max_pzt_volts, current.safety.max_pzt_volts),
            "max_drive_on_s": min(bench.safety.max_drive_on_s, current.safety.max_drive_on_s)})
        if safety != bench.safety:
            log.warning("bench file %s has stricter limits than the session: using %s", source, safety)
        bench = bench.model_copy(update={"safety": safety})
    try:
        check_plan(bench, manifest.plan)
    except LabrigError as exc:
        where = f" (limits tightened in {source})" if current is not None and bench != manifest.bench else ""
        raise type(exc)(f"{exc.problem}{where}", exc.fix) from None
    return bench


def _current_bench(source: str | None) -> BenchConfig | None:
    if source is None:
        return None
    if "/" in source or source.endswith(".toml"):
        if not Path(source).is_file():
            log.warning("bench file %s is no longer there: using the limits stored in the session", source)
            return None
    return load_bench(source)
