"""Test-only scenes with exact sub-pixel truth: an area-integrated (anti-aliased) dot on a dark body, glints,
vignetting, sensor noise and MJPEG at a chosen quality. They are independent of `labrig.drivers.sim.scene`, so
the tracker is tested on images its own renderer never made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.special import erfc

SUPERSAMPLE = 5  # sub-samples per pixel side for the area integration
EDGE_PX = 0.5  # sigma of the lens blur on every edge; with it 5x5 sub-samples give the centre to < 1e-4 px


@dataclass(frozen=True)
class Glint:
    """A saturated specular spot: static at (x, y), or at an offset from the dot when `follows_dot`."""

    x: float
    y: float
    radius: float = 3.0
    level: float = 255.0
    follows_dot: bool = False
    velocity: tuple[float, float] = (0.0, 0.0)  # px per frame, for a glint that passes over the dot
    period: int = 1  # shown only in frames whose index is a multiple of this (2: a glint flickering on and off)

    def centre(self, dot_x: float, dot_y: float, index: int) -> tuple[float, float]:
        x, y = self.x + self.velocity[0] * index, self.y + self.velocity[1] * index
        return (dot_x + x, dot_y + y) if self.follows_dot else (x, y)


@dataclass(frozen=True)
class Occluder:
    """A body-coloured disk (a bristle, debris) covering `cover` of the dot's area in frames `first`..`last`,
    from the side `angle_deg` points to."""

    first: int
    last: int
    cover: float = 0.4
    radius: float = 10.0
    angle_deg: float = 0.0

    def centre(self, dot_x: float, dot_y: float, dot_radius: float) -> tuple[float, float]:
        distance = _distance_for_overlap(dot_radius, self.radius, self.cover)
        a = math.radians(self.angle_deg)
        return dot_x + distance * math.cos(a), dot_y + distance * math.sin(a)


def _distance_for_overlap(r1: float, r2: float, fraction: float) -> float:
    """Centre distance at which a disk of radius r2 covers `fraction` of a disk of radius r1 (bisection)."""
    def covered(d: float) -> float:
        if d >= r1 + r2:
            return 0.0
        if d <= abs(r2 - r1):
            return min(1.0, (r2 / r1) ** 2)
        a1 = r1 * r1 * math.acos((d * d + r1 * r1 - r2 * r2) / (2 * d * r1))
        a2 = r2 * r2 * math.acos((d * d + r2 * r2 - r1 * r1) / (2 * d * r2))
        a3 = 0.5 * math.sqrt((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2))
        return (a1 + a2 - a3) / (math.pi * r1 * r1)
    low, high = abs(r2 - r1), r1 + r2
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if covered(middle) > fraction else (low, middle)
    return 0.5 * (low + high)


@dataclass(frozen=True)
class TestScene:
    __test__ = False  # a scene, not a test class

    """A 2-D grey scene; the dot's true centre is exactly the (x, y) passed to `frame`."""

    width: int = 320
    height: int = 240
    dot_radius: float = 6.0
    dot_level: float = 220.0
    body_radius: float = 22.0
    body_level: float = 50.0
    floor_level: float = 140.0
    noise_sigma: float = 2.0
    vignetting: float = 0.0  # gain falls to 1 - vignetting at the frame corners (cos^4-like, quadratic)
    glints: tuple[Glint, ...] = ()
    occluders: tuple[Occluder, ...] = ()
    jpeg_quality: int | None = None
    seed: int = 0
    _rng: np.random.Generator = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rng", np.random.default_rng(self.seed))

    def gain(self) -> np.ndarray:
        ys, xs = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        cx, cy = (self.width - 1) / 2, (self.height - 1) / 2
        r2 = ((xs - cx) ** 2 + (ys - cy) ** 2) / (cx * cx + cy * cy)
        return 1.0 - self.vignetting * r2

    def frame(self, x: float, y: float, index: int = 0) -> np.ndarray:
        """One uint8 frame with the dot at (x, y), fresh noise, glints, vignetting and JPEG as configured."""
        image = np.full((self.height, self.width), self.floor_level, np.float64)
        _paint_disk(image, x, y, self.body_radius, self.body_level)
        _paint_disk(image, x, y, self.dot_radius, self.dot_level)
        for occluder in self.occluders:
            if occluder.first <= index <= occluder.last:
                _paint_disk(image, *occluder.centre(x, y, self.dot_radius), occluder.radius, self.body_level)
        for glint in self.glints:
            if index % glint.period:
                continue
            gx, gy = glint.centre(x, y, index)
            _paint_disk(image, gx, gy, glint.radius, glint.level)
        if self.vignetting:
            image *= self.gain()
        if self.noise_sigma:
            image += self._rng.normal(0.0, self.noise_sigma, image.shape)
        out = np.clip(np.rint(image), 0, 255).astype(np.uint8)
        if self.jpeg_quality is not None:
            ok, data = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            assert ok
            out = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
        return out

    def frames(self, positions: np.ndarray) -> list[np.ndarray]:
        return [self.frame(float(px), float(py), i) for i, (px, py) in enumerate(positions)]


def _paint_disk(image: np.ndarray, x: float, y: float, radius: float, level: float, edge: float = EDGE_PX) -> None:
    """Paint a disk with an optical (erfc, sigma `edge`) edge, area-integrated over each pixel (centres at integers)."""
    h, w = image.shape
    reach = radius + 5 * edge
    x0, x1 = max(0, int(math.floor(x - reach)) - 1), min(w, int(math.ceil(x + reach)) + 2)
    y0, y1 = max(0, int(math.floor(y - reach)) - 1), min(h, int(math.ceil(y + reach)) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    offsets = (np.arange(SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5
    ys = (np.arange(y0, y1)[:, None] + offsets[None, :]).ravel()
    xs = (np.arange(x0, x1)[:, None] + offsets[None, :]).ravel()
    distance = np.sqrt((xs[None, :] - x) ** 2 + (ys[:, None] - y) ** 2)
    inside = 0.5 * erfc((distance - radius) / (math.sqrt(2.0) * edge))
    coverage = inside.reshape(y1 - y0, SUPERSAMPLE, x1 - x0, SUPERSAMPLE).mean(axis=(1, 3))
    patch = image[y0:y1, x0:x1]
    patch += coverage * (level - patch)


def steady_track(frames: int, start: tuple[float, float], speed_px_per_frame: float,
                 angle_deg: float = 0.0) -> np.ndarray:
    """N x 2 true positions of a dot moving steadily along `angle_deg`."""
    a = math.radians(angle_deg)
    steps = np.arange(frames) * speed_px_per_frame
    return np.column_stack([start[0] + steps * math.cos(a), start[1] + steps * math.sin(a)])


def write_video(path: Path, frames: list[np.ndarray], fps: float, mjpeg_quality: int | None = None) -> Path:
    """Write grey frames as an MJPEG AVI (OpenCV's own encoder, at `mjpeg_quality`) or a raw AVI."""
    height, width = frames[0].shape
    if mjpeg_quality is None:
        writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, 0, fps, (width, height), False)
    else:
        writer = cv2.VideoWriter(str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), fps,
                                 (width, height), [cv2.VIDEOWRITER_PROP_QUALITY, mjpeg_quality])
    assert writer.isOpened(), path
    for frame in frames:
        writer.write(frame if mjpeg_quality is None else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()
    return path
