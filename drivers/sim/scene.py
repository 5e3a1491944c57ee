"""Render a top view of a bristle-bot with a painted dot, with the dot's centre known to sub-pixel accuracy.

Used by the synthetic-video generator and the simulated camera. Coordinates follow OpenCV: the centre of the
top-left pixel is (0, 0), x points right, y points down, and a heading of +pi/2 points down the image.
Only a patch around the robot is drawn per frame, onto a background rendered once, so a 1280x720 frame costs a
few milliseconds.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.special import erfc

from labrig.drivers.errors import DriverError


class SceneStyle(BaseModel):
    """Look of the simulated scene: geometry, grey levels and the impairments a real recording has."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    width: int = Field(1280, ge=16)
    height: int = Field(720, ge=16)
    px_per_mm: float = Field(10.0, gt=0)
    body_length_mm: float = Field(12.0, gt=0, description="along the heading")
    body_width_mm: float = Field(8.0, gt=0)
    dot_radius_px: float = Field(8.0, gt=0.5)
    dot_edge_px: float = Field(0.8, gt=0, description="sigma of the dot's soft (optical) edge")
    background_level: float = Field(150.0, ge=0, le=255)
    background_texture: float = Field(10.0, ge=0, description="std of the smooth floor texture, grey levels")
    grid_mm: float = Field(5.0, ge=0, description="spacing of faint floor grid lines; 0 for none")
    specks: int = Field(25, ge=0, description="small static bright specks on the floor, as bright as the dot")
    body_level: float = Field(45.0, ge=0, le=255)
    dot_level: float = Field(225.0, ge=0, le=255)
    noise_sigma: float = Field(0.0, ge=0, description="Gaussian sensor noise, grey levels")
    blur_px: float = Field(0.0, ge=0, description="motion-blur streak length along the motion (heading at rest)")
    defocus_px: float = Field(0.0, ge=0, description="sigma of a Gaussian defocus of the whole image")
    illumination_drift_per_s: float = Field(0.0, ge=0, description="fractional change of brightness per second")
    illumination_drift_limit: float = Field(0.3, ge=0, lt=1, description="drift bounces between 1 -/+ this")
    glint: bool = Field(False, description="a saturated specular highlight on the body near the dot")
    glint_radius_px: float = Field(3.0, gt=0)
    glint_offset_px: tuple[float, float] = Field((30.0, 12.0), description="from the dot, in the body frame")
    seed: int = 0


_NOISE_SPARE = 1 << 20  # extra noise samples so each frame can take a fresh random window


class SceneRenderer:
    """Draws frames of the scene for a given robot pose; holds the static background and the noise source."""

    def __init__(self, style: SceneStyle | None = None) -> None:
        self.style = style or SceneStyle()
        self._rng = np.random.default_rng(self.style.seed)
        background = _floor(self.style, self._rng)
        if self.style.defocus_px > 0:
            background = cv2.GaussianBlur(background, (0, 0), self.style.defocus_px)
        self._background = background
        self._background_u8 = np.clip(np.rint(background), 0, 255).astype(np.uint8)
        self._noise: np.ndarray | None = None
        if self.style.noise_sigma > 0:
            self._noise = np.empty(self.style.width * self.style.height + _NOISE_SPARE, np.int16)
            cv2.setRNGSeed(self.style.seed)
            cv2.randn(self._noise, np.array([0.0]), np.array([self.style.noise_sigma]))

    @property
    def background(self) -> np.ndarray:
        """The empty floor (float32, before illumination drift and noise)."""
        return self._background

    def illumination_gain(self, t_s: float) -> float:
        """Brightness factor at time `t_s`: a triangle wave of slope `illumination_drift_per_s` around 1."""
        rate, limit = self.style.illumination_drift_per_s, self.style.illumination_drift_limit
        if rate == 0 or limit == 0:
            return 1.0
        period = 4.0 * limit / rate
        phase = (t_s / period) % 1.0
        wave = 4.0 * phase if phase < 0.25 else (2.0 - 4.0 * phase if phase < 0.75 else 4.0 * phase - 4.0)
        return 1.0 + limit * wave

    def render(self, x_px: float, y_px: float, heading_rad: float = 0.0, t_s: float = 0.0,
               velocity_px_s: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """Return a uint8 HxW grey frame with the dot's true centre exactly at (`x_px`, `y_px`)."""
        if not (math.isfinite(x_px) and math.isfinite(y_px) and math.isfinite(heading_rad)):
            raise DriverError(f"robot pose ({x_px}, {y_px}, {heading_rad}) is not finite — pass finite numbers")
        style = self.style
        gain = self.illumination_gain(t_s)
        if gain == 1.0:
            frame = self._background_u8.copy()
        else:
            frame = cv2.convertScaleAbs(self._background, alpha=gain)
        half = self._patch_half_size()
        x0, y0 = int(math.floor(x_px)) - half, int(math.floor(y_px)) - half
        x1, y1 = x0 + 2 * half + 2, y0 + 2 * half + 2
        cx0, cy0 = max(x0, 0), max(y0, 0)
        cx1, cy1 = min(x1, style.width), min(y1, style.height)
        if cx1 > cx0 and cy1 > cy0:
            alpha, layer = self._robot_layer(x_px - x0, y_px - y0, heading_rad, y1 - y0, x1 - x0)
            alpha, layer = self._blur(alpha, layer, heading_rad, velocity_px_s)
            sub = (slice(cy0 - y0, cy1 - y0), slice(cx0 - x0, cx1 - x0))
            floor = self._background[cy0:cy1, cx0:cx1]
            composed = (floor * (1.0 - alpha[sub]) + layer[sub]) * gain
            frame[cy0:cy1, cx0:cx1] = np.clip(np.rint(composed), 0, 255).astype(np.uint8)
        if self._noise is not None:
            start = int(self._rng.integers(0, _NOISE_SPARE))
            noise = self._noise[start:start + style.width * style.height].reshape(style.height, style.width)
            frame = cv2.add(frame, noise, dtype=cv2.CV_8U)
        return frame

    def _patch_half_size(self) -> int:
        style = self.style
        body = 0.5 * math.hypot(style.body_length_mm, style.body_width_mm) * style.px_per_mm
        glint = math.hypot(*style.glint_offset_px) + style.glint_radius_px if style.glint else 0.0
        reach = max(body, glint, style.dot_radius_px + 4 * style.dot_edge_px)
        return int(math.ceil(reach + 0.5 * style.blur_px + 4 * style.defocus_px)) + 4

    def _robot_layer(self, x: float, y: float, heading: float, rows: int, cols: int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Coverage of the body (alpha) and the premultiplied grey level of body, dot and glint."""
        style = self.style
        ys, xs = np.mgrid[0:rows, 0:cols].astype(np.float32)
        dx, dy = xs - np.float32(x), ys - np.float32(y)
        cos_h, sin_h = np.float32(math.cos(heading)), np.float32(math.sin(heading))
        along = dx * cos_h + dy * sin_h
        across = -dx * sin_h + dy * cos_h
        half_len = 0.5 * style.body_length_mm * style.px_per_mm
        half_wid = 0.5 * style.body_width_mm * style.px_per_mm
        alpha = (np.clip(half_len + 0.5 - np.abs(along), 0, 1) * np.clip(half_wid + 0.5 - np.abs(across), 0, 1))
        layer = alpha * np.float32(style.body_level)
        reach = int(math.ceil(style.dot_radius_px + 6 * style.dot_edge_px))
        dot = _disk(x, y, reach, style.dot_radius_px, style.dot_edge_px, (rows, cols))
        if dot is not None:
            window, coverage = dot
            layer[window] += coverage * np.float32(style.dot_level - style.body_level) * alpha[window]
        if style.glint:
            gx = x + style.glint_offset_px[0] * cos_h - style.glint_offset_px[1] * sin_h
            gy = y + style.glint_offset_px[0] * sin_h + style.glint_offset_px[1] * cos_h
            glint = _disk(float(gx), float(gy), int(math.ceil(style.glint_radius_px + 3)), style.glint_radius_px, 0.5,
                          (rows, cols))
            if glint is not None:
                window, coverage = glint
                saturated = np.float32(400.0)  # brighter than white so it clips whatever the illumination
                layer[window] += coverage * (saturated * alpha[window] - layer[window])
        return alpha, layer

    def _blur(self, alpha: np.ndarray, layer: np.ndarray, heading: float,
              velocity_px_s: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
        """Average the robot layer over the exposure (a symmetric streak) and defocus it."""
        style = self.style
        if style.blur_px > 0:
            vx, vy = float(velocity_px_s[0]), float(velocity_px_s[1])
            angle = math.atan2(vy, vx) if math.hypot(vx, vy) > 1e-9 else heading
            kernel = _streak_kernel(style.blur_px, angle)
            alpha = cv2.filter2D(alpha, -1, kernel, borderType=cv2.BORDER_CONSTANT)
            layer = cv2.filter2D(layer, -1, kernel, borderType=cv2.BORDER_CONSTANT)
        if style.defocus_px > 0:
            alpha = cv2.GaussianBlur(alpha, (0, 0), style.defocus_px, borderType=cv2.BORDER_CONSTANT)
            layer = cv2.GaussianBlur(layer, (0, 0), style.defocus_px, borderType=cv2.BORDER_CONSTANT)
        return alpha, layer


def _disk(x: float, y: float, reach: int, radius: float, edge: float, shape: tuple[int, int]
          ) -> tuple[tuple[slice, slice], np.ndarray] | None:
    """Coverage of a soft-edged disk centred at (x, y) in an array of `shape`, only where it can reach."""
    rows, cols = shape
    r0, r1 = max(int(math.floor(y)) - reach, 0), min(int(math.floor(y)) + reach + 2, rows)
    c0, c1 = max(int(math.floor(x)) - reach, 0), min(int(math.floor(x)) + reach + 2, cols)
    if r1 <= r0 or c1 <= c0:
        return None
    ys, xs = np.mgrid[r0:r1, c0:c1]
    distance = np.hypot(xs - x, ys - y)
    coverage = (0.5 * erfc((distance - radius) / (math.sqrt(2.0) * edge))).astype(np.float32)
    return (slice(r0, r1), slice(c0, c1)), coverage


def _streak_kernel(length: float, angle: float) -> np.ndarray:
    """Normalised line kernel of `length` px at `angle`, point-symmetric so it does not move the centroid."""
    half = int(math.ceil(0.5 * length)) + 1
    size = 2 * half + 1
    kernel = np.zeros((size, size), np.float64)
    samples = max(16, 4 * int(math.ceil(length)))
    offsets = (np.arange(samples) + 0.5) / samples * length - 0.5 * length
    for t in offsets:
        px, py = half + t * math.cos(angle), half + t * math.sin(angle)
        ix, iy = int(math.floor(px)), int(math.floor(py))
        fx, fy = px - ix, py - iy
        kernel[iy, ix] += (1 - fx) * (1 - fy)
        kernel[iy, ix + 1] += fx * (1 - fy)
        kernel[iy + 1, ix] += (1 - fx) * fy
        kernel[iy + 1, ix + 1] += fx * fy
    kernel = 0.5 * (kernel + kernel[::-1, ::-1])  # exact point symmetry despite rounding
    return (kernel / kernel.sum()).astype(np.float32)


def _floor(style: SceneStyle, rng: np.random.Generator) -> np.ndarray:
    """The static floor: smooth texture, a faint mm grid and a few bright specks (float32 grey levels)."""
    h, w = style.height, style.width
    floor = np.full((h, w), style.background_level, np.float32)
    if style.background_texture > 0:
        fine = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 3.0)
        coarse = cv2.GaussianBlur(rng.standard_normal((h // 8 + 1, w // 8 + 1)).astype(np.float32), (0, 0), 5.0)
        coarse = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
        for part, share in ((fine, 0.4), (coarse, 0.6)):
            floor += part * np.float32(share * style.background_texture / max(float(part.std()), 1e-6))
    if style.grid_mm > 0:
        step = style.grid_mm * style.px_per_mm
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        for coords in (xs, ys):
            distance = np.abs(((coords + 0.5 * step) % step) - 0.5 * step)
            floor -= np.float32(12.0) * np.clip(1.0 - distance, 0, 1)
    if style.specks:
        for _ in range(style.specks):
            sx, sy = rng.uniform(0, w), rng.uniform(0, h)
            radius = rng.uniform(1.5, 3.0)
            speck = _disk(sx, sy, 6, radius, 0.6, (h, w))
            if speck is not None:
                window, coverage = speck
                floor[window] += coverage * (np.float32(style.dot_level) - floor[window])
    return np.clip(floor, 0, 255).astype(np.float32)
