"""Pick the reader for a path: a folder of frames, a Photron header/.mraw, or a container file."""

from __future__ import annotations

from pathlib import Path

from labrig.analysis.video.errors import VideoError
from labrig.analysis.video.opencv_source import OpenCVSource
from labrig.analysis.video.photron_source import HEADER_SUFFIXES, PhotronSource
from labrig.analysis.video.sequence_source import IMAGE_SUFFIXES, ImageSequenceSource
from labrig.analysis.video.source import VideoSource


def open_video(path: str | Path, fps: float | None = None) -> VideoSource:
    """Open `path` for sequential reading; `fps` is the frame rate when the file has none, checked against its own."""
    path = Path(path)
    if not path.exists():
        raise VideoError(f"{path} does not exist — check the path")
    if path.is_dir():
        return ImageSequenceSource(path, fps)
    suffix = path.suffix.lower()
    if suffix in HEADER_SUFFIXES or suffix == ".mraw":
        return PhotronSource(path, fps)
    if suffix in IMAGE_SUFFIXES:
        raise VideoError(f"{path.name} is a single image — pass the folder that holds the image sequence")
    if path.stat().st_size == 0:
        raise VideoError(f"{path.name} is empty (0 bytes) — check the recording was saved")
    return OpenCVSource(path, fps)
