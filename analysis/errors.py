"""Errors from labrig.analysis the user can act on (a bad video, a model outside its validity)."""


class AnalysisError(Exception):
    """Base of analysis errors; the message is one line naming the problem and the fix."""
