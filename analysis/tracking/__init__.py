"""Dot tracking: find the painted dot, follow it with sub-pixel accuracy, and summarise the robot's motion."""

from labrig.analysis.tracking.detect import Candidate, find_candidates
from labrig.analysis.tracking.files import json_safe, write_step_files
from labrig.analysis.tracking.options import TrackOptions
from labrig.analysis.tracking.overlay import plot_overlay
from labrig.analysis.tracking.pipeline import (
                                       TRACK_COLUMNS,
                                       TrackSummary,
                                       VideoAnalysis,
                                       analyze_video,
                                       format_track_csv,
                                       write_track_csv,
)
from labrig.analysis.tracking.tracker import AmbiguousDot, DotTracker, Fix

__all__ = ["TRACK_COLUMNS", "AmbiguousDot", "Candidate", "DotTracker", "Fix", "TrackOptions", "TrackSummary",
           "VideoAnalysis", "analyze_video", "find_candidates", "format_track_csv", "json_safe", "plot_overlay",
           "write_step_files", "write_track_csv"]
