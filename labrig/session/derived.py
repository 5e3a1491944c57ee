"""The derived tables (`speeds.csv`) kept current while a sweep runs: refreshed as each step's analysis ends."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from labrig.session.store import Session

log = logging.getLogger(__name__)
#: Analysis results arrive on the worker pool's callback thread while the main thread may rebuild too.
_REFRESH_LOCK = threading.Lock()


def refresh_derived(session: Session, root: Path | None = None) -> bool:
    """Rebuild `speeds.csv` (atomically) from the journal and `tracks/`; True if it was written.

    Called after every finished step analysis, so `sessions list/show` and `report` see measured speeds
    mid-run. A failure is logged, not raised: the journal and tracks stay the truth and the next call retries.
    """
    with _REFRESH_LOCK:
        try:
            session.rebuild_speeds(root)
        except Exception as exc:  # noqa: BLE001 - never stop a sweep over a derived table
            log.warning("could not refresh %s: %s", (root or session.path) / "speeds.csv", exc)
            return False
    return True
