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


def frame_numbers(files: list[Path]) -> list[int] | None:
    """Each file's frame number from the digits ending its name, counted from the first file's; None unless every
    name has them and they increase (then the files are simply taken in order)."""
    numbers = []
    for path in files:
        match = re.search(r"(\d+)$", path.stem)
        if match is None:
            return None
        numbers.append(int(match.group(1)))
    if any(b <= a for a, b in zip(numbers, numbers[1:])):
        return None
    return [n - numbers[0] for n in numbers]


class ImageSequenceSource(VideoSource):
    """A folder of single-frame images read one after another."""

    def __init__(self, folder: Path, fps: float | None = None) -> None:
        self._files = list_frames(folder)
        super().__init__(folder, fps, header_fps(folder), "Photron header")
        self._numbers = frame_numbers(self._files)
        if self._numbers is not None and self._numbers[-1] != len(self._files) - 1:
            self._check_sidecar_gaps()
        first = self._read(0)
        self.size = (first.shape[1], first.shape[0])
        self.bit_depth = 16 if first.dtype == np.uint16 else 8
        self.frame_count = len(self._files)
        self._first = first

    def _check_sidecar_gaps(self) -> None:
        """A sidecar that times the frames on both sides of a numbering gap one period apart contradicts the
        file names (which frames exist): a one-line error naming both, never a silent choice."""
        numbers, sidecar = self._numbers, self._sidecar
        if numbers is None or sidecar is None:
            return
        for index in range(len(numbers) - 1):
            skipped = numbers[index + 1] - numbers[index]
            if skipped > 1 and index in sidecar and index + 1 in sidecar:
                periods = (sidecar[index + 1] - sidecar[index]) * self.fps
                if abs(periods - skipped) > 0.5:
                    raise VideoError(f"{self.path.name}: {skipped - 1} frame(s) missing after "
                                     f"{self._files[index].name} by the file numbers, but the timestamps sidecar "
                                     f"puts the next frame {periods:.2f} periods later — fix or delete the sidecar")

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
