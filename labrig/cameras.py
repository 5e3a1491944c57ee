"""The camera backend registry: each bench-file `camera.backend` names a config model and a factory.

A new camera is one entry here (plus its config model in `labrig.bench_file` and its driver under
`drivers/camera/`); the rig, the dry-run estimate and `bench check` find it by name.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import TYPE_CHECKING

from labrig.bench_file import BaslerCameraConfig, CameraConfig, FolderCameraConfig, OpenCVCameraConfig, SimCameraConfig
from labrig.drivers.camera.base import Camera, CameraSettings
from labrig.errors import ConfigError

if TYPE_CHECKING:
    from labrig.simworld.world import SimWorld


@dataclass(frozen=True)
class CameraContext:
    """What a factory may use besides the camera's own config: the sim world, and the operator's console."""

    world: SimWorld | None
    operator_message: Callable[[str], None]


def settings_of(config: CameraConfig) -> CameraSettings:
    """The recording settings every backend shares."""
    return CameraSettings(fps=config.fps, width=config.width, height=config.height, codec=config.codec)


@dataclass(frozen=True)
class CameraBackend:
    """One backend: where its driver class lives (imported only when used) and how to build it from config."""

    driver: str  # "module:Class"
    build: Callable[[CameraConfig, CameraContext], Camera]
    settings: Callable[[CameraConfig], CameraSettings] = settings_of

    def driver_class(self) -> type[Camera]:
        module, name = self.driver.split(":")
        return getattr(import_module(module), name)


def _sim(config: CameraConfig, context: CameraContext) -> Camera:
    assert isinstance(config, SimCameraConfig)
    if context.world is None:
        raise ConfigError("camera.backend = 'sim' needs the simulated generator (generator.resource = 'sim')",
                          "use a real camera backend (opencv, folder or basler) on a real bench")
    return context.world.camera


def _opencv(config: CameraConfig, context: CameraContext) -> Camera:
    from labrig.drivers.camera.opencv import OpenCVCamera

    assert isinstance(config, OpenCVCameraConfig)
    return OpenCVCamera(config.source, settings_of(config))


def _folder(config: CameraConfig, context: CameraContext) -> Camera:
    from labrig.drivers.camera.folder import FolderCamera

    assert isinstance(config, FolderCameraConfig)
    return FolderCamera(Path(config.watch_dir), timeout_s=config.handoff_timeout_s, settings=settings_of(config),
                        trigger=context.operator_message)


def _basler_settings(config: CameraConfig) -> CameraSettings:
    from labrig.drivers.camera.basler import BaslerSettings

    assert isinstance(config, BaslerCameraConfig)
    return BaslerSettings(fps=config.fps, width=config.width, height=config.height, codec=config.codec,
                          exposure_us=config.exposure_us, pixel_format=config.pixel_format,
                          offset_x=config.offset_x, offset_y=config.offset_y, trigger_line=config.trigger_line)


def _basler(config: CameraConfig, context: CameraContext) -> Camera:
    from labrig.drivers.camera.basler import BaslerCamera, BaslerSettings

    assert isinstance(config, BaslerCameraConfig)
    settings = _basler_settings(config)
    assert isinstance(settings, BaslerSettings)
    # On the sim bench the (emulated) camera is shown the simulated robot's frames.
    feed = context.world.render if context.world is not None else None
    return BaslerCamera(config.serial, settings, image_feed=feed)


CAMERA_BACKENDS: dict[str, CameraBackend] = {
    "sim": CameraBackend("labrig.drivers.camera.sim:SimCamera", _sim),
    "opencv": CameraBackend("labrig.drivers.camera.opencv:OpenCVCamera", _opencv),
    "folder": CameraBackend("labrig.drivers.camera.folder:FolderCamera", _folder),
    "basler": CameraBackend("labrig.drivers.camera.basler:BaslerCamera", _basler, _basler_settings),
}


def make_camera(config: CameraConfig, context: CameraContext) -> Camera:
    """Build the bench's camera (not yet opened) from its config."""
    return CAMERA_BACKENDS[config.backend].build(config, context)


def bytes_per_frame(config: CameraConfig) -> float:
    """Disk bytes per recorded frame for the dry-run estimate, as the backend's driver says."""
    backend = CAMERA_BACKENDS[config.backend]
    return backend.driver_class().bytes_per_frame(backend.settings(config))
