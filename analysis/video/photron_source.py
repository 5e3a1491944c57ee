"""Read Photron recordings: a .cih/.cihx header beside a headerless .mraw of 8-, 12- (packed) or 16-bit frames.

Headers are parsed with pyMRAW; frames are memory-mapped one at a time (12-bit frames unpacked with pyMRAW's
kernel per frame), so a long recording does not have to fit in memory and a truncated file still yields
its complete frames.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from labrig.analysis.video.errors import VideoError
from labrig.analysis.video.source import VideoSource

HEADER_SUFFIXES = (".cihx", ".cih")


def find_header(path: Path) -> Path:
    """The .cihx/.cih header for `path` (a header itself, or the .mraw beside one)."""
    if path.suffix.lower() in HEADER_SUFFIXES:
        return path
    for suffix in HEADER_SUFFIXES:
        candidate = path.with_suffix(suffix)
        if candidate.is_file():
            return candidate
    raise VideoError(f"{path.name} has no .cihx/.cih header beside it — copy the header saved with the recording")


def read_cih(header: Path) -> dict[str, Any]:
    """Parse a Photron header with pyMRAW into its .cih-style key/value dict."""
    import pyMRAW

    try:
        cih = pyMRAW.get_cih(str(header))
    except Exception as exc:  # pyMRAW raises bare Exception/KeyError/XML errors on malformed headers
        raise VideoError(f"cannot parse Photron header {header.name} ({type(exc).__name__}: {exc}) — "
                         "check it is the .cih/.cihx saved by PFV") from None
    needed = ("Record Rate(fps)", "Total Frame", "Image Width", "Image Height", "Color Bit")
    missing = [key for key in needed if key not in cih]
    if missing:
        raise VideoError(f"Photron header {header.name} lacks {', '.join(missing)} — check it is the file PFV saved")
    return cih


class PhotronSource(VideoSource):
    """A Photron .mraw recording described by its .cih/.cihx header."""

    def __init__(self, path: Path, fps: float | None = None) -> None:
        header = find_header(path)
        cih = read_cih(header)
        try:
            width, height = int(cih["Image Width"]), int(cih["Image Height"])
            total, bits = int(cih["Total Frame"]), int(cih["Color Bit"])
            native_fps = float(cih["Record Rate(fps)"])
        except (TypeError, ValueError) as exc:
            raise VideoError(f"Photron header {header.name} has a non-numeric size, count or rate ({exc})") from None
        file_format = str(cih.get("File Format", "MRaw")).lower()
        if file_format != "mraw":
            raise VideoError(f"{header.name} describes a {cih.get('File Format')} export, not MRAW — open the "
                             "folder of exported frames instead")
        if bits not in (8, 12, 16):
            raise VideoError(f"{header.name} says {bits}-bit pixels; only 8, 12 and 16 bit are supported")
        if bits == 12 and (width * height) % 2:
            raise VideoError(f"{header.name}: 12-bit packed frames need an even pixel count, got {width}x{height}")
        super().__init__(path, fps, native_fps, "Photron header")
        mraw = header.with_suffix(".mraw")
        if not mraw.is_file():
            raise VideoError(f"{mraw.name} is missing beside {header.name} — copy the .mraw saved with it")
        depth = int(cih.get("EffectiveBit Depth", bits) or bits)
        side = str(cih.get("EffectiveBit Side", "Lower")).lower()
        self._shift = (16 - depth) if (bits == 16 and side == "higher" and 0 < depth < 16) else 0
        self.bit_depth = min(depth, bits) if bits == 16 else bits
        self.size = (width, height)
        self.frame_count = total
        self._announced = total  # the header's count, always known for an MRAW
        self._bits = bits
        self._frame_bytes = width * height * bits // 8
        self._mraw = mraw
        self._complete = mraw.stat().st_size // self._frame_bytes
        if str(cih.get("Color Type", "Mono")).lower() not in ("mono", ""):
            self.warnings.append(f"{header.name} is a colour ({cih.get('Color Type')}) recording; it is read as "
                                 "raw mono values")

    def _frames(self) -> Iterator[tuple[int, np.ndarray, float | None]]:
        width, height = self.size
        usable = min(self._complete, self._announced)
        if usable > 0:
            raw = np.memmap(str(self._mraw), dtype=np.uint8, mode="r", shape=(usable * self._frame_bytes,))
            unpack = _uint12_unpacker() if self._bits == 12 else _not_packed
            for index in range(usable):
                frame: np.ndarray
                chunk = raw[index * self._frame_bytes:(index + 1) * self._frame_bytes]
                if self._bits == 8:
                    frame = np.asarray(chunk).reshape(height, width)
                elif self._bits == 16:
                    frame = np.asarray(chunk).view("<u2").reshape(height, width)
                    if self._shift:
                        frame = frame >> self._shift
                else:
                    frame = unpack(np.asarray(chunk)).reshape(height, width)
                yield index, frame, None
        if usable < self._announced:
            raise VideoError(f"{self._mraw.name} holds {usable} complete frames of the {self.frame_count} its "
                             "header announces — the file is truncated; the good frames were kept",
                             good_frames=usable)


def _not_packed(chunk: np.ndarray) -> np.ndarray:
    raise VideoError("internal: only 12-bit MRAW frames are unpacked")


def _uint12_unpacker() -> Callable[[np.ndarray], np.ndarray]:
    """pyMRAW's numba kernel turning packed 12-bit bytes (3 per 2 pixels) into uint16 values."""
    import pyMRAW

    return pyMRAW.nb_read_uint12
