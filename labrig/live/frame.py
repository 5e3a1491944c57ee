"""A step's first frame with its tracked path and last position drawn on, as a JPEG for the page.

The first frame is the only one decoded (cheap beside the sweep); the drawn path shows where the dot went."""

from __future__ import annotations

import io
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from labrig.analysis.tracking.overlay import first_frame
from labrig.analysis.video import VideoError
from labrig.session.store import Session

#: Frames wider than this are scaled down: the page is often a phone.
MAX_WIDTH = 640
PATH_BGR = (40, 160, 44)
DOT_BGR = (40, 39, 214)


def render(video: Path, session: Path | None = None, step_id: str | None = None) -> bytes:
    """JPEG of the (checked) video's first frame, with the tracked path (green) and last position (red) when
    `session` holds the step's `tracks/<step_id>.csv` (read through the one reader of session files)."""
    frame = first_frame(video)
    if frame.dtype != np.uint8:  # 10-16 bit cameras: scale to 8 bit for display
        frame = cv2.normalize(frame, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    image = cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    scale = min(1.0, MAX_WIDTH / image.shape[1])
    if scale < 1.0:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    track = Session(session).read_track(session, step_id) if session is not None and step_id is not None else None
    if track is not None:
        _draw_path(image, pd.read_csv(io.BytesIO(track)), scale)
    ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 80])
    if not ok:
        raise VideoError(f"could not encode the last frame of {video.name}")
    return encoded.tobytes()


def _draw_path(image: np.ndarray, track: pd.DataFrame, scale: float) -> None:
    found = track[track["found"].astype(bool)].dropna(subset=["x_px", "y_px"])
    if found.empty:
        return
    points = np.round(found[["x_px", "y_px"]].to_numpy() * scale).astype(np.int32)
    cv2.polylines(image, [points.reshape(-1, 1, 2)], isClosed=False, color=PATH_BGR, thickness=2)
    x, y = points[-1]
    cv2.circle(image, (int(x), int(y)), 9, DOT_BGR, 2)
