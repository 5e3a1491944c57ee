"""Read a folder of TIFF/PNG frames, as Photron's software exports them, in natural file-name order.

The frame rate comes from the caller, a timestamps sidecar next to the folder, or a .cih/.cihx header in it.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from labrig.analysis.video.errors import VideoError
from labrig.analysis.video.source import VideoSource

IMAGE_SUFFIXES = (".tif", ".tiff", ".png")


def _natural_key(path: Path) -> list[object]:
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", path.name)]


def list_frames(folder: Path) -> list[Path]:
    """The image files of the sequence in `folder` (the most common image type), naturally sorted."""
    images = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    if not images:
        raise VideoError(f"folder {folder.name} holds no .tif/.tiff/.png frames — point at the exported frames")
    kinds = Counter(".tif" if p.suffix.lower() == ".tiff" else p.suffix.lower() for p in images)
    kind = kinds.most_common(1)[0][0]
    chosen = [p for p in images if (".tif" if p.suffix.lower() == ".tiff" else p.suffix.lower()) == kind]
    return sorted(chosen, key=_natural_key)


def header_fps(folder: Path) -> float | None:
    """Record rate from a Photron .cihx/.cih header in `folder`, if there is exactly one readable header."""
    headers = sorted(folder.glob("*.cihx")) + sorted(folder.glob("*.cih"))
    if not headers:
        return None
    from labrig.analysis.video.photron_source import read_cih  # pyMRAW imports numba; only pay that when needed

    return float(read_cih(headers[0])["Record Rate(fps)"])


class ImageSequenceSource(VideoSource):
    """A folder of single-frame images read one after another."""

    def __init__(self, folder: Path, fps: float | None = None) -> None:
        self._files = list_frames(folder)
        super().__init__(folder, fps, header_fps(folder) if fps is None else None, "Photron header")
        first = self._read(0)
        self.size = (first.shape[1], first.shape[0])
        self.bit_depth = 16 if first.dtype == np.uint16 else 8
        self.frame_count = len(self._files)
        self._first = first

    def _read(self, index: int) -> np.ndarray:
        path = self._files[index]
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise VideoError(f"frame {index} ({path.name}) cannot be read; {index} good frames before it — "
                             "re-export or remove the damaged file", good_frames=index)
        if image.ndim == 3:
            code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            image = cv2.cvtColor(image, code)
        if image.dtype not in (np.uint8, np.uint16):
            raise VideoError(f"{path.name} has {image.dtype} pixels; only 8- and 16-bit frames are supported — "
                             "re-export as 8- or 16-bit TIFF/PNG", good_frames=index)
        return image

    def _frames(self) -> Iterator[tuple[int, np.ndarray, float | None]]:
        for index in range(len(self._files)):
            image = self._first if index == 0 else self._read(index)
            if image.shape != self._first.shape or image.dtype != self._first.dtype:
                raise VideoError(f"frame {index} ({self._files[index].name}) is {image.shape[1]}x{image.shape[0]} "
                                 f"{image.dtype}, unlike the first frame; {index} good frames before it — "
                                 "keep one recording per folder", good_frames=index)
            yield index, image, None
