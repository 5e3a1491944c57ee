"""Pixel-to-millimetre calibration of the floor plane, as one 3x3 homography (px -> mm).

A camera square to the floor needs only a scale: from the bench's px-per-mm or two points a known distance
apart. A tilted camera needs a homography, fitted to a checkerboard (or any >= 4 point pairs). The dot sits
above the floor, so a floor calibration over-scales it by D / (D - h) for a lens D mm above the floor and a
dot h mm high; `with_height_correction` removes that (exact for any camera tilt: it is a scaling about the
point below the lens).
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from labrig.analysis.errors import AnalysisError

Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


class CalibrationError(AnalysisError):
    """Calibration input that cannot define a scale (coincident points, no checkerboard found, ...)."""


def _as_matrix(matrix: np.ndarray) -> Matrix3:
    m = np.asarray(matrix, dtype=float) / float(matrix[2][2])
    return tuple(tuple(float(v) for v in row) for row in m)  # type: ignore[return-value]


class Calibration(BaseModel):
    """Maps image pixels to floor millimetres; `source` says how it was made, `rms_mm` how well it fits.

    `scale_rel_se` is the relative standard uncertainty of the scale (a 1 % error in px/mm is a 1 % error
    in every speed); it enters the speed's SE.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    homography: Matrix3
    source: str
    rms_mm: float | None = None
    scale_rel_se: float = 0.0

    @field_validator("homography")
    @classmethod
    def _invertible(cls, value: Matrix3) -> Matrix3:
        m = np.asarray(value, dtype=float)
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(m)) < 1e-15:
            raise ValueError("homography must be finite and invertible")
        return value

    @classmethod
    def from_px_per_mm(cls, px_per_mm: float, origin_px: tuple[float, float] = (0.0, 0.0),
                       rel_se: float = 0.0) -> Calibration:
        """A camera square to the floor with `px_per_mm` (relative uncertainty `rel_se`); mm axes follow the image."""
        if not (math.isfinite(px_per_mm) and px_per_mm > 0):
            raise CalibrationError(f"px per mm must be a positive number, got {px_per_mm} — e.g. 10")
        k = 1.0 / px_per_mm
        return cls(homography=((k, 0.0, -k * origin_px[0]), (0.0, k, -k * origin_px[1]), (0.0, 0.0, 1.0)),
                   source=f"{px_per_mm:g} px/mm", scale_rel_se=rel_se)

    @classmethod
    def from_two_points(cls, p1_px: tuple[float, float], p2_px: tuple[float, float],
                        distance_mm: float) -> Calibration:
        """Scale from two image points `distance_mm` apart on the floor (a ruler, two marks)."""
        length = math.hypot(p2_px[0] - p1_px[0], p2_px[1] - p1_px[1])
        if not (math.isfinite(distance_mm) and distance_mm > 0):
            raise CalibrationError(f"distance must be a positive number of mm, got {distance_mm}")
        if not math.isfinite(length) or length < 1.0:
            raise CalibrationError(f"points {p1_px} and {p2_px} are less than 1 px apart — pick points far apart")
        # each end is placed to about 0.5 px (a click or a mark's centre): the length is known to 0.5 sqrt(2) px
        scale = cls.from_px_per_mm(length / distance_mm, origin_px=p1_px, rel_se=0.5 * math.sqrt(2) / length)
        return scale.model_copy(update={"source": f"two points {length:.2f} px = {distance_mm:g} mm"})

    @classmethod
    def from_point_pairs(cls, image_px: np.ndarray, floor_mm: np.ndarray) -> Calibration:
        """Least-squares homography from >= 4 image points and their floor positions in mm."""
        image_px = np.asarray(image_px, dtype=np.float64).reshape(-1, 2)
        floor_mm = np.asarray(floor_mm, dtype=np.float64).reshape(-1, 2)
        if len(image_px) < 4 or len(image_px) != len(floor_mm):
            raise CalibrationError(f"need at least 4 matching point pairs, got {len(image_px)} and {len(floor_mm)}")
        matrix, _ = cv2.findHomography(image_px, floor_mm, 0)
        if matrix is None:
            raise CalibrationError("the points do not define a homography (collinear?) — spread them over the floor")
        mapped = cv2.perspectiveTransform(image_px.reshape(-1, 1, 2), matrix).reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((mapped - floor_mm) ** 2, axis=1))))
        extent = float(np.max(np.ptp(floor_mm, axis=0)))
        # the scale over the extent is fitted from n points with scatter rms:
        # relative error ~ rms / extent / sqrt(n / 2)
        rel = rms / extent / math.sqrt(len(image_px) / 2.0) if extent > 0 else 0.0
        return cls(homography=_as_matrix(matrix), source=f"homography from {len(image_px)} points", rms_mm=rms,
                   scale_rel_se=rel)

    @classmethod
    def from_checkerboard(cls, image: np.ndarray, inner_corners: tuple[int, int], square_mm: float) -> Calibration:
        """Homography from a checkerboard lying on the floor; `inner_corners` is (columns, rows) of corners.

        The floor origin is the first corner OpenCV reports and the x axis runs along its first row.
        """
        if not (math.isfinite(square_mm) and square_mm > 0):
            raise CalibrationError(f"square size must be a positive number of mm, got {square_mm}")
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        if gray.dtype != np.uint8:
            gray = cv2.normalize(gray, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        cols, rows = inner_corners
        found, corners = cv2.findChessboardCornersSB(gray, (cols, rows),
                                                     flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not found:
            raise CalibrationError(f"no {cols}x{rows} inner-corner checkerboard found — check the corner count "
                                   "(squares minus one each way) and that the whole board is in view")
        grid = np.array([(i * square_mm, j * square_mm) for j in range(rows) for i in range(cols)], np.float64)
        fitted = cls.from_point_pairs(corners.reshape(-1, 2), grid)
        return fitted.model_copy(update={"source": f"checkerboard {cols}x{rows} x {square_mm:g} mm"})

    def with_height_correction(self, camera_height_mm: float, dot_height_mm: float,
                               nadir_mm: tuple[float, float] = (0.0, 0.0)) -> Calibration:
        """The calibration for a dot `dot_height_mm` above the floor, seen from a lens `camera_height_mm` up.

        Positions shrink by (D - h) / D about `nadir_mm`, the floor point below the lens; speeds shrink by
        the same factor wherever the nadir is.
        """
        if not (0 <= dot_height_mm < camera_height_mm):
            raise CalibrationError(f"dot height {dot_height_mm} mm must be between 0 and the camera height "
                                   f"{camera_height_mm} mm")
        k = (camera_height_mm - dot_height_mm) / camera_height_mm
        cx, cy = nadir_mm
        shrink = np.array([[k, 0.0, (1 - k) * cx], [0.0, k, (1 - k) * cy], [0.0, 0.0, 1.0]])
        matrix = shrink @ np.asarray(self.homography)
        return self.model_copy(update={"homography": _as_matrix(matrix),
                                       "source": f"{self.source}, dot {dot_height_mm:g} mm up / lens "
                                                 f"{camera_height_mm:g} mm"})

    def to_mm(self, x_px: np.ndarray, y_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Floor positions in mm of image points (NaN in, NaN out)."""
        m = np.asarray(self.homography)
        x = np.asarray(x_px, dtype=float)
        y = np.asarray(y_px, dtype=float)
        w = m[2, 0] * x + m[2, 1] * y + m[2, 2]
        return (m[0, 0] * x + m[0, 1] * y + m[0, 2]) / w, (m[1, 0] * x + m[1, 1] * y + m[1, 2]) / w

    def to_px(self, x_mm: np.ndarray, y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image points of floor positions in mm (the inverse of `to_mm`)."""
        m = np.linalg.inv(np.asarray(self.homography))
        x = np.asarray(x_mm, dtype=float)
        y = np.asarray(y_mm, dtype=float)
        w = m[2, 0] * x + m[2, 1] * y + m[2, 2]
        return (m[0, 0] * x + m[0, 1] * y + m[0, 2]) / w, (m[1, 0] * x + m[1, 1] * y + m[1, 2]) / w

    def px_per_mm_at(self, x_px: float, y_px: float) -> float:
        """Local image scale at a point: 1 / sqrt(|det J|) of the px -> mm mapping there."""
        m = np.asarray(self.homography)
        w = m[2, 0] * x_px + m[2, 1] * y_px + m[2, 2]
        u = (m[0, 0] * x_px + m[0, 1] * y_px + m[0, 2]) / w
        v = (m[1, 0] * x_px + m[1, 1] * y_px + m[1, 2]) / w
        j00, j01 = (m[0, 0] - u * m[2, 0]) / w, (m[0, 1] - u * m[2, 1]) / w
        j10, j11 = (m[1, 0] - v * m[2, 0]) / w, (m[1, 1] - v * m[2, 1]) / w
        return 1.0 / math.sqrt(abs(j00 * j11 - j01 * j10))

    def direction_to_mm(self, x_px: float, y_px: float, angle_deg: float) -> float:
        """The floor angle (deg) of an image direction `angle_deg` taken at image point (x_px, y_px)."""
        d = 5.0
        a = math.radians(angle_deg)
        xs, ys = self.to_mm(np.array([x_px, x_px + d * math.cos(a)]), np.array([y_px, y_px + d * math.sin(a)]))
        return math.degrees(math.atan2(ys[1] - ys[0], xs[1] - xs[0])) % 360.0

    def image_angle_deg(self, x_px: float, y_px: float, floor_deg: float) -> float:
        """The image direction (deg) at image point (x_px, y_px) that points along floor direction `floor_deg`."""
        fx, fy = self.to_mm(np.array([x_px]), np.array([y_px]))
        d = 0.5
        a = math.radians(floor_deg)
        xs, ys = self.to_px(np.array([fx[0], fx[0] + d * math.cos(a)]), np.array([fy[0], fy[0] + d * math.sin(a)]))
        return math.degrees(math.atan2(ys[1] - ys[0], xs[1] - xs[0])) % 360.0
