"""Sessions as data for notebooks and scripts: `open_session` (one session, read-only) and `open_sessions` (many)."""

from labrig.data.fits import FitData
from labrig.data.many import SessionSet, Skipped, open_sessions
from labrig.data.session import SessionData, open_session

__all__ = ["FitData", "SessionData", "SessionSet", "Skipped", "open_session", "open_sessions"]
