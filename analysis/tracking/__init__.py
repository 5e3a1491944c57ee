"""Dot tracking: find the painted dot, follow it with sub-pixel accuracy, and summarise the robot's motion."""

from labrig.analysis.tracking.detect import Candidate, find_candidates
from labrig.analysis.tracking.options import TrackOptions
from labrig.analysis.tracking.overlay import plot_overlay
from labrig.analysis.tracking.pipeline import (TRACK_COLUMNS, TrackSummary, VideoAnalysis, analyze_video, format_track_csv,
                                       write_track_csv)
from labrig.analysis.tracking.tracker import DotTracker, Fix

__all__ = ["TRACK_COLUMNS", "Candidate", "DotTracker", "Fix", "TrackOptions", "TrackSummary", "VideoAnalysis",
           "analyze_video", "find_candidates", "format_track_csv", "plot_overlay", "write_track_csv"]
