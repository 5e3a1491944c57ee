"""Write synthetic videos of a robot following known poses, for tests, benchmarks and the simulated camera.

Poses are an N x 3 array of (x_px, y_px, heading_rad) per frame; the dot is rendered exactly there, so the
poses are the sub-pixel ground truth. Helpers build poses for a steady run, a reversal and rest.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from labrig.drivers.errors import DriverError
from labrig.drivers.sim.scene import SceneRenderer, SceneStyle

Codec = Literal["MJPG", "FFV1", "raw", "png-seq", "tif-seq"]
_FOURCC = {"MJPG": cv2.VideoWriter.fourcc(*"MJPG"), "FFV1": cv2.VideoWriter.fourcc(*"FFV1"), "raw": 0}


def write_synthetic_video(path: str | Path, poses: np.ndarray, fps: float, style: SceneStyle | None = None,
                          codec: Codec = "MJPG", timestamps: bool = False) -> Path:
    """Render `poses` at `fps` into `path` (a file, or a folder for image sequences) and return the path.

    With `timestamps`, also write the `<path>.timestamps.csv` sidecar (columns frame,t_s) that labrig's
    cameras write; image sequences always get one since they carry no frame rate.
    """
    poses = np.asarray(poses, dtype=float)
    if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) == 0:
        raise DriverError(f"poses must be an N x 3 array (x_px, y_px, heading_rad), got shape {poses.shape}"
                          " — build them with steady_poses(), reversal_poses() or rest_poses()")
    if not (math.isfinite(fps) and fps > 0):
        raise DriverError(f"fps must be a positive number, got {fps} — e.g. 60")
    path = Path(path)
    renderer = SceneRenderer(style)
    velocity = pose_velocities(poses, fps)
    if codec in ("png-seq", "tif-seq"):
        _write_sequence(path, renderer, poses, velocity, fps, ".png" if codec == "png-seq" else ".tif")
        timestamps = True
    elif codec in _FOURCC:
        _write_container(path, renderer, poses, velocity, fps, _FOURCC[codec])
    else:
        raise DriverError(f"unknown codec {codec!r} — use one of MJPG, FFV1, raw, png-seq, tif-seq")
    if timestamps:
        write_timestamps_sidecar(path, np.arange(len(poses)) / fps)
    return path


def write_timestamps_sidecar(video_path: str | Path, times_s: np.ndarray) -> Path:
    """Write `<video_path>.timestamps.csv` with one `frame,t_s` row per frame."""
    sidecar = Path(f"{video_path}.timestamps.csv")
    with sidecar.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["frame", "t_s"])
        for index, t in enumerate(times_s):
            writer.writerow([index, f"{float(t):.9f}"])
    return sidecar


def pose_velocities(poses: np.ndarray, fps: float) -> np.ndarray:
    """Velocity of the dot in px/s per frame (central differences), used to orient the motion blur."""
    if len(poses) < 2:
        return np.zeros((len(poses), 2))
    return np.gradient(poses[:, :2], axis=0) * fps


def poses_from_speed(speed_mm_s: Callable[[np.ndarray], np.ndarray] | float, n_frames: int, fps: float,
                     px_per_mm: float = 10.0, start_px: tuple[float, float] = (400.0, 360.0),
                     heading_rad: float = 0.0) -> np.ndarray:
    """Poses of a robot moving along its heading with signed speed `speed_mm_s` (a constant or a function of t).

    Positions are the exact integral of the speed (sampled finely), so the truth is known at every frame.
    """
    t = np.arange(n_frames) / fps
    if callable(speed_mm_s):
        fine = np.linspace(0.0, t[-1] if n_frames > 1 else 0.0, max(2, 20 * n_frames))
        speed = np.asarray(speed_mm_s(fine), dtype=float)
        travelled = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(fine))])
        distance_mm = np.interp(t, fine, travelled)
    else:
        distance_mm = float(speed_mm_s) * t
    distance_px = distance_mm * px_per_mm
    poses = np.empty((n_frames, 3))
    poses[:, 0] = start_px[0] + distance_px * math.cos(heading_rad)
    poses[:, 1] = start_px[1] + distance_px * math.sin(heading_rad)
    poses[:, 2] = heading_rad
    return poses


def steady_poses(n_frames: int, fps: float, speed_mm_s: float, px_per_mm: float = 10.0,
                 start_px: tuple[float, float] = (400.0, 360.0), heading_rad: float = 0.0) -> np.ndarray:
    """A robot moving at constant signed speed along its heading."""
    return poses_from_speed(speed_mm_s, n_frames, fps, px_per_mm, start_px, heading_rad)


def reversal_poses(n_frames: int, fps: float, speed_mm_s: float, reverse_at_s: float,
                   px_per_mm: float = 10.0, start_px: tuple[float, float] = (640.0, 360.0),
                   heading_rad: float = 0.0, ramp_s: float = 0.05) -> np.ndarray:
    """A robot moving forward at `speed_mm_s`, then backward at the same speed after `reverse_at_s`.

    The speed changes sign smoothly (tanh over `ramp_s`), as a real reversal does.
    """
    def speed(t: np.ndarray) -> np.ndarray:
        return speed_mm_s * np.tanh((reverse_at_s - t) / ramp_s)

    return poses_from_speed(speed, n_frames, fps, px_per_mm, start_px, heading_rad)


def rest_poses(n_frames: int, x_px: float = 640.3, y_px: float = 360.6, heading_rad: float = 0.0) -> np.ndarray:
    """A robot standing still."""
    return np.tile([x_px, y_px, heading_rad], (n_frames, 1)).astype(float)


def _write_container(path: Path, renderer: SceneRenderer, poses: np.ndarray, velocity: np.ndarray,
                     fps: float, fourcc: int) -> None:
    style = renderer.style
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, fourcc, float(fps), (style.width, style.height), False)
    if not writer.isOpened():
        raise DriverError(f"OpenCV cannot write {path.name} with this codec — use .avi for MJPG/raw, .mkv for FFV1")
    try:
        for index, (x, y, heading) in enumerate(poses):
            writer.write(renderer.render(x, y, heading, index / fps, tuple(velocity[index])))
    finally:
        writer.release()


def _write_sequence(folder: Path, renderer: SceneRenderer, poses: np.ndarray, velocity: np.ndarray,
                    fps: float, suffix: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for index, (x, y, heading) in enumerate(poses):
        frame = renderer.render(x, y, heading, index / fps, tuple(velocity[index]))
        target = folder / f"frame_{index:06d}{suffix}"
        if not cv2.imwrite(str(target), frame):
            raise DriverError(f"cannot write {target} — check the folder is writable")
