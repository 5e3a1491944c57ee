"""Dot tracking: find the painted dot, follow it with sub-pixel accuracy, and summarise the robot's motion."""

from analysis.tracking.detect import Candidate, find_candidates
from analysis.tracking.options import TrackOptions
from analysis.tracking.overlay import plot_overlay
from analysis.tracking.pipeline import (TRACK_COLUMNS, TrackSummary, VideoAnalysis, analyze_video, format_track_csv,
                                       write_track_csv)
from analysis.tracking.tracker import DotTracker, Fix

__all__ = ["TRACK_COLUMNS", "Candidate", "DotTracker", "Fix", "TrackOptions", "TrackSummary", "VideoAnalysis",
           "analyze_video", "find_candidates", "format_track_csv", "plot_overlay", "write_track_csv"]
