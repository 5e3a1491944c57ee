"""Session ids: `<UTC second>_<robot>` from the robot profile's own name, safe as one folder name."""

from __future__ import annotations

import re
from datetime import UTC, datetime

#: Longest robot label kept in a session id.
MAX_LABEL = 48


def robot_label(profile_name: str) -> str:
    """The profile name reduced to letters, digits, '_' and '-' (runs of anything else become one '-')."""
    label = re.sub(r"[^A-Za-z0-9_-]+", "-", profile_name).strip("-_")[:MAX_LABEL].strip("-_")
    return label or "robot"


def new_session_id(profile_name: str, now: datetime | None = None) -> str:
    """The id of a session started at `now`; `Session.create` appends `-2`, `-3`... if it is taken."""
    stamp = (now or datetime.now(UTC)).strftime("%Y%m%dT%H%M%SZ")
    return f"{stamp}_{robot_label(profile_name)}"
