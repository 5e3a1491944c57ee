"""Hand-off camera for vendor software (Photron FASTCAM Viewer and the like) that saves into a folder.

`record()` notes what the watched folder holds, calls the `trigger` hook (prompt the operator or fire
a TTL), then polls until exactly one NEW recording has appeared and stopped changing for `stable_s`:
a `.cih`/`.cihx` header with its `.mraw`, a video file (`.avi`, `.mp4`, `.mkv`, `.mov`), or a
sub-folder of images (`.tif`/`.tiff`/`.png`), possibly holding the pair or a video instead.
It is checked against the expected settings and then adopted under `dest_stem`:

- `adopt="move"` (default): the files leave the watch folder, so the folder stays an inbox and a
  recording is never adopted twice; `adopt="copy"` leaves the originals where they are.
- `<stem>.cih[x]` + `<stem>.mraw` (renamed to share the stem, as pyMRAW needs), `<stem>.<video
  suffix>`, or folder `<stem>.frames/` for an image sequence; plus `<path>.timestamps.csv`.

The vendor software does not hand over per-frame times, so timestamps are nominal (`i / fps`, clock
"nominal") and `started_at_s` is the host's `time.monotonic()` when the trigger hook returned.
A recording that fails the checks is left untouched in the watch folder.
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import shutil
import time
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2

from labrig.drivers.camera.base import (
    Camera,
    CameraError,
    CameraSettings,
    CameraWarning,
    Recording,
    RecordingFormat,
)
from labrig.drivers.camera.writer import (
    IMAGE_FOLDER_SUFFIX,
    ensure_not_taken,
    fsync_path,
    partial_path,
    sha256_file,
    sha256_listing,
    timestamps_path_for,
    with_suffix_appended,
    write_timestamps_csv,
)

HEADER_SUFFIXES = (".cih", ".cihx")
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")
IMAGE_SUFFIXES = (".tif", ".tiff", ".png")
DEFAULT_PATTERNS: tuple[str, ...] = tuple(f"*{s}" for s in HEADER_SUFFIXES + VIDEO_SUFFIXES + IMAGE_SUFFIXES)
_IGNORED_ENDINGS = (".partial", ".tmp", ".part", ".crdownload")

AdoptMode = Literal["move", "copy"]
TriggerHook = Callable[[str], None]


@dataclass(frozen=True)
class PhotronHeader:
    """The fields of a .cih/.cihx header needed to adopt its .mraw."""

    frames: int
    fps: float
    width: int
    height: int
    color_bit: int

    @property
    def mraw_bytes(self) -> int:
        """Size the .mraw must have: frames × pixels × bits / 8 (12-bit data is packed)."""
        return self.frames * self.width * self.height * self.color_bit // 8


def read_photron_header(path: Path) -> PhotronHeader:
    """Parse a text `.cih` (`Key : Value` lines) or an XML `.cihx` header; CameraError if unreadable."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    try:
        if path.suffix.lower() == ".cihx":
            return _parse_cihx(text)
        return _parse_cih(text)
    except (KeyError, ValueError, ET.ParseError) as err:
        raise CameraError(
            f"cannot read Photron header {path} ({err})", "re-save the recording from the camera software"
        ) from None


def _parse_cih(text: str) -> PhotronHeader:
    fields: dict[str, str] = {}
    for line in text.splitlines():
        if not line.strip():
            break  # the header ends at the first blank line
        key, sep, value = line.partition(":")
        if sep:
            fields.setdefault(key.strip(), value.strip())
    return PhotronHeader(
        frames=int(fields["Total Frame"]),
        fps=float(fields["Record Rate(fps)"]),
        width=int(fields["Image Width"]),
        height=int(fields["Image Height"]),
        color_bit=int(fields["Color Bit"]),
    )


def _parse_cihx(text: str) -> PhotronHeader:
    start, end = text.find("<cih>"), text.rfind("</cih>")
    if start < 0 or end < 0:
        raise ValueError("no <cih> element")
    root = ET.fromstring(text[start : end + len("</cih>")])

    def field(route: str) -> str:
        node = root.find(route)
        if node is None or node.text is None:
            raise KeyError(route)
        return node.text.strip()

    return PhotronHeader(
        frames=int(field("frameInfo/totalFrame")),
        fps=float(field("recordInfo/recordRate")),
        width=int(field("imageDataInfo/resolution/width")),
        height=int(field("imageDataInfo/resolution/height")),
        color_bit=int(field("imageDataInfo/colorInfo/bit")),
    )


@dataclass(frozen=True)
class _Candidate:
    """A new entry of the watch folder that looks like a recording."""

    entry: Path  # the top-level file or folder in the watch folder
    format: RecordingFormat
    primary: Path  # header, video file, or image folder
    files: tuple[Path, ...]  # every file that belongs to it

    def signature(self) -> tuple[tuple[str, int, int], ...]:
        """Sizes and modification times; unchanged signature over `stable_s` = writing has finished."""
        rows = []
        for f in self.files:
            try:
                st = f.stat()
            except FileNotFoundError:
                return ()
            rows.append((str(f), st.st_size, st.st_mtime_ns))
        return tuple(rows)


@dataclass(frozen=True)
class _Facts:
    """What a candidate holds, read before it is adopted."""

    frames: int
    fps: float
    width: int
    height: int


class FolderCamera(Camera):
    """Adopts the recording that vendor software saves into `watch_dir` after each trigger.

    `timeout_s` counts from the expected end of the recording (trigger + duration); `stable_s` is how
    long the files must stay unchanged; `patterns` are the file-name globs that count as recordings
    (case-insensitive; headers need their .mraw). `settings` are what the operator set in the vendor
    software: an adopted recording must match their size exactly and their fps within `fps_tolerance`.
    `trigger(prompt)` is called after the folder is noted and before waiting.
    """

    def __init__(
        self,
        watch_dir: Path | str,
        timeout_s: float = 60.0,
        stable_s: float = 1.0,
        patterns: Sequence[str] = DEFAULT_PATTERNS,
        *,
        settings: CameraSettings | None = None,
        adopt: AdoptMode = "move",
        trigger: TriggerHook | None = None,
        poll_s: float = 0.2,
        fps_tolerance: float = 0.01,
    ) -> None:
        super().__init__()
        if adopt not in ("move", "copy"):
            raise CameraError(f"adopt mode {adopt!r} is unknown", "use 'move' or 'copy'")
        if timeout_s <= 0 or stable_s < 0 or poll_s <= 0:
            raise CameraError(
                "folder camera timeout_s and poll_s must be positive and stable_s non-negative", "fix the bench file"
            )
        self.watch_dir = Path(watch_dir)
        self.timeout_s = float(timeout_s)
        self.stable_s = float(stable_s)
        self.patterns = tuple(p.lower() for p in patterns)
        self.adopt: AdoptMode = adopt
        self.trigger_hook: TriggerHook | None = trigger
        self.poll_s = float(poll_s)
        self.fps_tolerance = fps_tolerance
        self._settings = settings or CameraSettings(codec="raw")

    @property
    def settings(self) -> CameraSettings:
        """The settings the operator set in the vendor software; every adopted recording is checked against them."""
        return self._settings

    def describe(self) -> str:
        s = self._settings
        return (
            f"folder camera watching {self.watch_dir} (vendor software hand-off, {self.adopt} on adopt), "
            f"expecting {s.width}x{s.height} @ {s.fps:g} fps"
        )

    def _open(self) -> None:
        if not self.watch_dir.is_dir():
            raise CameraError(f"watch folder {self.watch_dir} does not exist", "create it or fix camera.watch_dir")

    def _close(self) -> None:
        """Nothing to release."""

    def _record(self, duration_s: float, dest_stem: Path) -> Recording:
        before = self._snapshot()
        prompt = (
            f"start recording now: {duration_s:g} s at {self._settings.fps:g} fps, "
            f"{self._settings.width}x{self._settings.height}, and save it into {self.watch_dir}"
        )
        if self.trigger_hook is not None:
            self.trigger_hook(prompt)
        started_at_s = time.monotonic()
        candidate = self._wait_for_new(before, deadline=started_at_s + duration_s + self.timeout_s)
        facts = self._read_facts(candidate)
        self._check_facts(candidate, facts, duration_s)
        return self._adopt(candidate, facts, dest_stem, started_at_s)

    # --- watching -------------------------------------------------------------------------------

    def _snapshot(self) -> dict[str, tuple[bool, int, int]]:
        """Signature (is folder, mtime, size) of every entry and of the files one folder down, by relative
        name: a rewritten name counts as new, and so does a new file saved into an existing folder."""
        snapshot = {}
        for entry in self._entries():
            paths = [entry] + (_visible_files(entry) if entry.is_dir() else [])
            for path in paths:
                signature = _signature(path)
                if signature is not None:
                    snapshot[path.relative_to(self.watch_dir).as_posix()] = signature
        return snapshot

    def _entries(self) -> list[Path]:
        try:
            names = os.listdir(self.watch_dir)
        except OSError as err:
            raise CameraError(
                f"cannot list watch folder {self.watch_dir} ({err.strerror})", "check it is mounted and readable"
            ) from err
        return [
            self.watch_dir / name
            for name in names
            if not name.startswith((".", "~")) and not name.lower().endswith(_IGNORED_ENDINGS)
        ]

    def _wait_for_new(self, before: dict[str, tuple[bool, int, int]], deadline: float) -> _Candidate:
        first_seen: dict[Path, tuple[tuple[tuple[str, int, int], ...], float]] = {}
        while True:
            now = time.monotonic()
            candidates = [c for c in self._candidates(before) if c.signature()]
            stable: list[_Candidate] = []
            waiting: list[_Candidate] = []
            for c in candidates:
                sig = c.signature()
                seen = first_seen.get(c.entry)
                if seen is None or seen[0] != sig:
                    first_seen[c.entry] = (sig, now)
                    seen = first_seen[c.entry]
                complete = now - seen[1] >= self.stable_s and self._mraw_complete(c) is None
                (stable if complete else waiting).append(c)
            if len(stable) > 1 and not waiting:
                names = ", ".join(sorted(c.entry.name for c in stable))
                raise CameraError(
                    f"several new recordings appeared in {self.watch_dir} ({names})",
                    "save exactly one recording per step",
                )
            if len(stable) == 1 and not waiting:
                return stable[0]
            if now >= deadline:
                raise self._timeout(waiting)
            time.sleep(min(self.poll_s, max(0.0, deadline - now)))

    def _timeout(self, waiting: list[_Candidate]) -> CameraError:
        if waiting:
            problems = [self._mraw_complete(c) or f"{c.entry.name} was still changing" for c in waiting]
            detail = f" ({'; '.join(problems)})"
        else:
            detail = ""
        return CameraError(
            f"no new complete recording appeared in {self.watch_dir} "
            f"within {self.timeout_s:g} s after the step{detail}",
            "record and save it into that folder in the camera software, or raise the hand-off timeout",
        )

    def _matches(self, path: Path) -> bool:
        name = path.name.lower()
        return any(fnmatch.fnmatchcase(name, p) for p in self.patterns)

    def _candidates(self, before: dict[str, tuple[bool, int, int]]) -> list[_Candidate]:
        def is_new(path: Path) -> bool:
            return before.get(path.relative_to(self.watch_dir).as_posix()) != _signature(path)

        found = []
        for entry in self._entries():
            if not is_new(entry):
                continue
            if entry.is_dir():
                folder_is_new = entry.relative_to(self.watch_dir).as_posix() not in before
                candidate = self._classify_folder(entry, [f for f in _visible_files(entry) if is_new(f)], folder_is_new)
            else:
                candidate = self._classify_file(entry)
            if candidate is not None:
                _refuse_links(candidate)
                found.append(candidate)
        return found

    def _classify_file(self, path: Path) -> _Candidate | None:
        suffix = path.suffix.lower()
        if not self._matches(path):
            return None
        if suffix in HEADER_SUFFIXES:
            mraw = _sibling_mraw(path)
            return _Candidate(path, "mraw", path, (path, mraw)) if mraw is not None else None
        if suffix in VIDEO_SUFFIXES:
            return _Candidate(path, "video", path, (path,))
        return None  # loose images: only folders of images make a sequence

    def _classify_folder(self, folder: Path, new_files: list[Path], folder_is_new: bool) -> _Candidate | None:
        """A pair or a video among the folder's new files; an image sequence only if the whole folder is new."""
        for f in new_files:
            if f.suffix.lower() in HEADER_SUFFIXES and self._matches(f) and (mraw := _sibling_mraw(f)) is not None:
                return _Candidate(folder, "mraw", f, (f, mraw))
        if folder_is_new and any(f.suffix.lower() in IMAGE_SUFFIXES and self._matches(f) for f in new_files):
            return _Candidate(folder, "images", folder, tuple(_visible_files(folder)))
        videos = [f for f in new_files if f.suffix.lower() in VIDEO_SUFFIXES and self._matches(f)]
        if len(videos) == 1:
            return _Candidate(folder, "video", videos[0], (videos[0],))
        return None

    def _mraw_complete(self, candidate: _Candidate) -> str | None:
        """None if the candidate is not a pair or its .mraw has the size its header describes, else why not."""
        if candidate.format != "mraw":
            return None
        header_path, mraw = candidate.files
        try:
            header = read_photron_header(header_path)
        except CameraError:
            return f"{header_path.name} is not a readable header yet"
        size = mraw.stat().st_size if mraw.exists() else 0
        if size < header.mraw_bytes:
            return f"{mraw.name} is incomplete ({size} of {header.mraw_bytes} bytes)"
        return None

    # --- checking -------------------------------------------------------------------------------

    def _read_facts(self, candidate: _Candidate) -> _Facts:
        if candidate.format == "mraw":
            header_path, mraw = candidate.files
            header = read_photron_header(header_path)
            if mraw.stat().st_size != header.mraw_bytes:
                raise CameraError(
                    f"{mraw} holds {mraw.stat().st_size} bytes but its header describes {header.mraw_bytes}",
                    "re-save the recording from the camera software",
                )
            return _Facts(header.frames, header.fps, header.width, header.height)
        if candidate.format == "video":
            return _video_facts(candidate.primary)
        return self._image_facts(candidate)

    def _image_facts(self, candidate: _Candidate) -> _Facts:
        images = [f for f in candidate.files if f.suffix.lower() in IMAGE_SUFFIXES]
        shapes = {_image_shape(images[0]), _image_shape(images[-1])}
        if len(shapes) != 1:
            raise CameraError(f"images in {candidate.entry} differ in size", "save the sequence with one resolution")
        height, width = shapes.pop()
        headers = [f for f in candidate.files if f.suffix.lower() in HEADER_SUFFIXES]
        fps = read_photron_header(headers[0]).fps if headers else self._settings.fps
        return _Facts(len(images), fps, width, height)

    def _check_facts(self, candidate: _Candidate, facts: _Facts, duration_s: float) -> None:
        want = self._settings
        if (facts.width, facts.height) != (want.width, want.height):
            raise CameraError(
                f"new recording {candidate.entry.name} is {facts.width}x{facts.height}, not the expected "
                f"{want.width}x{want.height}",
                "set that resolution in the camera software or change camera width/height",
            )
        if abs(facts.fps - want.fps) > self.fps_tolerance * want.fps:
            raise CameraError(
                f"new recording {candidate.entry.name} is at {facts.fps:g} fps, not the expected {want.fps:g}",
                "set that frame rate in the camera software or change camera fps",
            )
        recorded_s = facts.frames / facts.fps
        if recorded_s < 0.9 * duration_s:
            warnings.warn(
                f"recording {candidate.entry.name} covers {recorded_s:.3g} s of the {duration_s:g} s asked for",
                CameraWarning,
                stacklevel=5,
            )

    # --- adopting -------------------------------------------------------------------------------

    def _adopt(self, candidate: _Candidate, facts: _Facts, dest_stem: Path, started_at_s: float) -> Recording:
        if candidate.format == "images":
            path = with_suffix_appended(dest_stem, IMAGE_FOLDER_SUFFIX)
            moves = [(candidate.entry, path)]
        elif candidate.format == "mraw":
            header, mraw = candidate.files
            path = with_suffix_appended(dest_stem, header.suffix.lower())
            # The .mraw is placed before its header: a header under its final name means a complete pair.
            moves = [(mraw, with_suffix_appended(dest_stem, ".mraw")), (header, path)]
        else:
            path = with_suffix_appended(dest_stem, candidate.primary.suffix.lower())
            moves = [(candidate.primary, path)]
        for _, final in moves:
            ensure_not_taken(final)
        sidecar = timestamps_path_for(path)
        timestamps_s = [i / facts.fps for i in range(facts.frames)]
        staged: list[tuple[Path, Path, Path]] = []  # (source, temp, final)
        temps = [partial_path(final) for _, final in moves]  # random names: nothing can be planted there
        try:
            for (source, final), temp in zip(moves, temps):
                self._transfer(source, temp)
                staged.append((source, temp, final))
            for _, temp, _ in staged:
                for f in _files_under(temp):
                    fsync_path(f)
            sha256 = _staged_sha256(candidate.format, staged)
            write_timestamps_csv(sidecar, timestamps_s)
        except BaseException as err:
            self._roll_back(staged)
            for (source, _), temp in list(zip(moves, temps))[len(staged) :]:
                if source.exists():  # the transfer that failed left at most a partial copy
                    _remove_stale(temp)
            if isinstance(err, OSError):
                raise CameraError(
                    f"cannot adopt {candidate.entry} into {dest_stem.parent} ({err.strerror})",
                    "check free disk space and permissions",
                ) from err
            raise
        try:
            for _, temp, final in staged:
                os.replace(temp, final)
            fsync_path(dest_stem.parent)
        except OSError as err:
            raise CameraError(
                f"cannot rename the adopted recording into {path} ({err.strerror})", "check the session folder"
            ) from err
        if self.adopt == "move" and candidate.entry.is_dir() and candidate.format != "images":
            _remove_if_empty(candidate.entry)
        return Recording(
            path=path,
            timestamps_path=sidecar,
            frames=facts.frames,
            fps=facts.fps,
            width=facts.width,
            height=facts.height,
            format=candidate.format,
            clock="nominal",
            started_at_s=started_at_s,
            timestamps_s=timestamps_s,
            sha256=sha256,
        )

    def _transfer(self, source: Path, temp: Path) -> None:
        if self.adopt == "move":
            shutil.move(source, temp)
        elif source.is_dir():
            shutil.copytree(source, temp)
        else:
            shutil.copy2(source, temp)

    def _roll_back(self, staged: list[tuple[Path, Path, Path]]) -> None:
        """Undo a failed adoption: moved files go back to the watch folder, copies are deleted."""
        for source, temp, _ in reversed(staged):
            try:
                if self.adopt == "move":
                    shutil.move(temp, source)
                elif temp.is_dir():
                    shutil.rmtree(temp)
                else:
                    temp.unlink(missing_ok=True)
            except OSError:
                pass  # best effort: a hidden .partial file is all that can remain


def _staged_sha256(fmt: RecordingFormat, staged: list[tuple[Path, Path, Path]]) -> str:
    """The Recording hash of staged files, computed from the temp copies under their final names."""
    if fmt == "images":
        folder = staged[0][1]
        return sha256_listing({f.relative_to(folder).as_posix(): f for f in _files_under(folder)})
    if fmt == "mraw":
        return sha256_listing({final.name: temp for _, temp, final in staged})
    return sha256_file(staged[0][1])


def _signature(path: Path) -> tuple[bool, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return (path.is_dir(), st.st_mtime_ns, st.st_size)


def _visible_files(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith("."))
    except OSError:
        return []


def _sibling_mraw(header: Path) -> Path | None:
    for suffix in (".mraw", ".MRAW"):
        mraw = header.with_suffix(suffix)
        if mraw.is_file():
            return mraw
    return None


def _video_facts(path: Path) -> _Facts:
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise CameraError(f"cannot read the new video {path}", "save it as AVI/MP4/MKV with a codec FFmpeg decodes")
        frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
        fps = float(capture.get(cv2.CAP_PROP_FPS))
        width = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH))
        height = int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        capture.release()
    if frames <= 0 or fps <= 0 or width <= 0 or height <= 0:
        raise CameraError(
            f"video {path} reports {frames} frames at {fps:g} fps, {width}x{height}",
            "re-export it from the camera software",
        )
    return _Facts(frames, fps, width, height)


def _image_shape(path: Path) -> tuple[int, int]:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise CameraError(f"cannot read image {path}", "save the sequence as TIFF or PNG")
    return int(image.shape[0]), int(image.shape[1])


def _refuse_links(candidate: _Candidate) -> None:
    """A recording is adopted only as real files: a link would carry a file from elsewhere into the session."""
    inner = list(candidate.entry.rglob("*")) if candidate.entry.is_dir() and not candidate.entry.is_symlink() else []
    for path in [candidate.entry, *candidate.files, *inner]:
        if path.is_symlink():
            raise CameraError(
                f"the new recording {path} in the watch folder is a symbolic link",
                "save the recording itself into the watch folder; labrig does not adopt links",
            )


def _files_under(path: Path) -> list[Path]:
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def _remove_stale(temp: Path) -> None:
    """Delete the hidden partial copy a failed transfer left behind."""
    if temp.is_dir():
        shutil.rmtree(temp)
    else:
        temp.unlink(missing_ok=True)


def _remove_if_empty(folder: Path) -> None:
    with contextlib.suppress(OSError):  # other files remain: leave them to the operator
        folder.rmdir()
