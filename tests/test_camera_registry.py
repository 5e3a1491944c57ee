"""The camera backend registry: every bench-file backend has a config model, a driver and a factory."""

from __future__ import annotations

import builtins
from pathlib import Path

import pytest

from labrig.bench_file import CAMERA_CONFIGS, BaslerCameraConfig, FolderCameraConfig, SimCameraConfig
from labrig.cameras import CAMERA_BACKENDS, CameraContext, bytes_per_frame, make_camera
from labrig.drivers.camera.base import Camera, CameraError
from labrig.drivers.camera.folder import FolderCamera
from labrig.errors import ConfigError


def test_every_configurable_backend_is_registered_with_a_camera_driver() -> None:
    assert set(CAMERA_BACKENDS) == set(CAMERA_CONFIGS)
    for backend in CAMERA_BACKENDS.values():
        assert issubclass(backend.driver_class(), Camera)


def test_the_factory_builds_the_configured_backend(tmp_path: Path) -> None:
    config = FolderCameraConfig(backend="folder", watch_dir=tmp_path, handoff_timeout_s=5.0, fps=30.0)
    camera = make_camera(config, CameraContext(world=None, operator_message=print))
    assert isinstance(camera, FolderCamera) and camera.settings.fps == 30.0


def test_the_sim_camera_needs_the_sim_world() -> None:
    with pytest.raises(ConfigError, match="needs the simulated generator"):
        make_camera(SimCameraConfig(), CameraContext(world=None, operator_message=print))


def test_disk_estimate_per_frame_comes_from_the_backend() -> None:
    assert bytes_per_frame(SimCameraConfig(width=100, height=10, codec="FFV1")) == pytest.approx(600)
    mono12 = BaslerCameraConfig(backend="basler", width=100, height=10, pixel_format="Mono12")
    assert bytes_per_frame(mono12) == pytest.approx(2000)  # 16-bit frames, not the codec's video


def test_basler_without_pypylon_names_the_extra(monkeypatch) -> None:
    real_import = builtins.__import__

    def no_pypylon(name, *args, **kwargs):
        if name.startswith("pypylon"):
            raise ImportError("No module named 'pypylon'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_pypylon)
    camera = make_camera(BaslerCameraConfig(backend="basler"), CameraContext(world=None, operator_message=print))
    with pytest.raises(CameraError, match=r"needs pypylon.*pip install -e '\.\[basler\]'"):
        camera.open()
