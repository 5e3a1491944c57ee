"""Cameras behind one interface: `sim` (rendered), `opencv` (UVC/USB/stream/file), `folder` (vendor hand-off)."""

from __future__ import annotations

from typing import Any

from labrig.drivers.camera.base import Camera, CameraError, CameraSettings, CameraWarning, Recording
from labrig.drivers.camera.folder import FolderCamera
from labrig.drivers.camera.opencv import OpenCVCamera
from labrig.drivers.camera.sim import SimCamera

CAMERA_KINDS: dict[str, type[Camera]] = {"sim": SimCamera, "opencv": OpenCVCamera, "folder": FolderCamera}

__all__ = [
    "CAMERA_KINDS",
    "Camera",
    "CameraError",
    "CameraSettings",
    "CameraWarning",
    "FolderCamera",
    "OpenCVCamera",
    "Recording",
    "SimCamera",
    "make_camera",
]


def make_camera(kind: str, **kwargs: Any) -> Camera:
    """Build a camera by backend name with that backend's constructor arguments."""
    try:
        cls = CAMERA_KINDS[kind]
    except KeyError:
        raise CameraError(f"camera backend {kind!r} is unknown", f"use one of {', '.join(CAMERA_KINDS)}") from None
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise CameraError(
            f"camera backend {kind!r} got wrong arguments ({err})", "check the camera section of the bench file"
        ) from None
