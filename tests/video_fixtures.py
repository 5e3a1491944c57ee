"""Helpers for video and tracking tests: small scenes, Photron .cih/.cihx/.mraw writers, accuracy figures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from labrig.drivers.sim.scene import SceneRenderer, SceneStyle
from labrig.drivers.sim.synthvideo import pose_velocities

FPS = 60.0


def small_style(**changes: object) -> SceneStyle:
    """A 320x240 scene (same robot and dot as the full one) for tests that need files but not full HD."""
    return SceneStyle(width=320, height=240, **changes)


def render_frames(poses: np.ndarray, style: SceneStyle, fps: float = FPS) -> list[np.ndarray]:
    """Frames of the scene for each pose, as the synthetic-video writer would encode them."""
    renderer = SceneRenderer(style)
    velocity = pose_velocities(poses, fps)
    return [renderer.render(x, y, h, i / fps, tuple(velocity[i])) for i, (x, y, h) in enumerate(poses)]


def position_errors(track: pd.DataFrame, poses: np.ndarray) -> np.ndarray:
    """Distance (px) between tracked and true positions of the frames that were found."""
    found = track["found"].to_numpy(dtype=bool)
    return np.hypot(track["x_px"].to_numpy() - poses[:, 0], track["y_px"].to_numpy() - poses[:, 1])[found]


def rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


def pack_uint12(values: np.ndarray) -> bytes:
    """Pack 12-bit values two per three bytes, as Photron's 12-bit MRAW stores them."""
    flat = np.asarray(values, dtype=np.uint16).ravel()
    assert flat.size % 2 == 0 and int(flat.max(initial=0)) < 4096
    p0, p1 = flat[0::2], flat[1::2]
    packed = np.empty((flat.size // 2, 3), np.uint8)
    packed[:, 0] = p0 >> 4
    packed[:, 1] = ((p0 & 0x0F) << 4) | (p1 >> 8)
    packed[:, 2] = p1 & 0xFF
    return packed.tobytes()


def mraw_bytes(frames: np.ndarray, bits: int) -> bytes:
    """Headerless MRAW data of `frames` (N x H x W) at 8, 12 (packed) or 16 bit (little-endian)."""
    if bits == 8:
        return np.asarray(frames, dtype=np.uint8).tobytes()
    if bits == 12:
        return pack_uint12(frames)
    return np.asarray(frames, dtype="<u2").tobytes()


def write_cih(path: Path, width: int, height: int, frames: int, bits: int, fps: float,
              effective_depth: int | None = None, side: str = "Lower", file_format: str = "MRaw") -> Path:
    """A text .cih header as PFV writes it (Key : Value lines ending at a blank line)."""
    depth = effective_depth if effective_depth is not None else (12 if bits == 16 else bits)
    lines = [
        "#Camera Information Header",
        "Camera Type : FASTCAM SA3 model 120K",
        f"Record Rate(fps) : {fps:g}",
        "Shutter Speed(s) : 1/1000",
        f"Total Frame : {frames}",
        f"Original Total Frame : {frames}",
        "Start Frame : 0",
        "Trigger Mode : Start",
        f"Image Width : {width}",
        f"Image Height : {height}",
        "Color Type : Mono",
        f"Color Bit : {bits}",
        f"File Format : {file_format}",
        f"EffectiveBit Depth : {depth}",
        f"EffectiveBit Side : {side}",
        "",
        "END",
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_cihx(path: Path, width: int, height: int, frames: int, bits: int, fps: float,
               effective_depth: int | None = None, side: str = "Lower") -> Path:
    """A .cihx header: PFV's text preamble, then the XML <cih> document."""
    depth = effective_depth if effective_depth is not None else (12 if bits == 16 else bits)
    xml = f"""<cih>
<fileInfo><date>2026/01/01</date><time>12:00:00</time></fileInfo>
<basicInfo><comment>labrig test fixture</comment></basicInfo>
<deviceInfo><deviceName>FASTCAM SA3</deviceName><ipAddress>192.168.0.10</ipAddress></deviceInfo>
<recordInfo><recordRate>{fps:g}</recordRate><shutterSpeed>0.001</shutterSpeed><triggerMode>Start</triggerMode></recordInfo>
<frameInfo><recordedFrame>{frames}</recordedFrame><totalFrame>{frames}</totalFrame><startFrame>0</startFrame><skipFrame>1</skipFrame></frameInfo>
<imageFileInfo><fileFormat>MRaw</fileFormat></imageFileInfo>
<imageDataInfo>
<resolution><width>{width}</width><height>{height}</height></resolution>
<colorInfo><type>Mono</type><bit>{bits}</bit></colorInfo>
<effectiveBit><depth>{depth}</depth><side>{side}</side></effectiveBit>
</imageDataInfo>
</cih>
"""
    path.write_text("!!! This file can not be edited. !!!\nCIHX\n" + xml, encoding="utf-8")
    return path


def write_photron(folder: Path, frames: np.ndarray, bits: int, fps: float = FPS, header: str = ".cih",
                  name: str = "rec", **header_options: object) -> Path:
    """Write `frames` as `<name>.mraw` plus a .cih or .cihx header; returns the header path."""
    count, height, width = frames.shape
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.mraw").write_bytes(mraw_bytes(frames, bits))
    writer = write_cih if header == ".cih" else write_cihx
    return writer(folder / f"{name}{header}", width, height, count, bits, fps, **header_options)  # type: ignore[arg-type]
