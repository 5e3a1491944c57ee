"""Errors from reading videos; each message is one line naming the problem and the fix."""

from __future__ import annotations

from labrig.analysis.errors import AnalysisError


class VideoError(AnalysisError):
    """A video that cannot be opened, is empty, or stops decoding part-way.

    `good_frames` says how many frames were decoded before the problem (0 when the file cannot be opened).
    """

    def __init__(self, message: str, good_frames: int = 0) -> None:
        super().__init__(message)
        self.good_frames = good_frames
