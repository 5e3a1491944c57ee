"""Sessions on disk: manifest, append-only journal, raw videos, tracks, speeds, predictions, analyses."""

from labrig.session.manifest import Invocation, SessionManifest, StepRecord
from labrig.session.store import Session

__all__ = ["Invocation", "Session", "SessionManifest", "StepRecord"]
