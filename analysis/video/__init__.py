"""Video readers: one iterator of grey frames with fps and per-frame timestamps, whatever the file type."""

from labrig.analysis.video.errors import VideoError
from labrig.analysis.video.open import open_video
from labrig.analysis.video.source import Frame, VideoSource, read_timestamps_sidecar, sidecar_path

__all__ = ["Frame", "VideoError", "VideoSource", "open_video", "read_timestamps_sidecar", "sidecar_path"]
