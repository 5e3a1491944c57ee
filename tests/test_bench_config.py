"""Bench files: the built-ins load, the example documents every field, mistakes give one line."""

import math
import re
from pathlib import Path

import pytest
from pydantic import ValidationError

from labrig.bench_file import AmplifierConfig, BenchConfig, load_bench
from labrig.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "labrig" / "bench_files" / "real-example.toml"


def test_sim_bench_loads():
    bench = load_bench("sim")
    assert bench.is_simulated and bench.camera.backend == "sim" and bench.sim is not None
    assert math.isinf(bench.amplifier.generator_load_ohm)


def test_example_bench_loads_and_documents_every_field():
    bench = load_bench(EXAMPLE)
    assert not bench.is_simulated
    text = EXAMPLE.read_text()
    for section in ("generator", "amplifier", "pzt", "camera", "safety"):
        model = type(getattr(bench, section))
        for field in model.model_fields:
            assert re.search(rf"^#?\s*{field}\s*=", text, re.M), f"{section}.{field} is not documented"
    for resource in ("USB0::0x0957::0x0407", "GPIB0::", "::5025::SOCKET", "::inst0::INSTR"):
        assert resource in text


def test_low_impedance_amplifier_input_sets_that_load():
    amp = AmplifierConfig(gain_v_per_v=10, max_output_v_peak=100, max_current_a_peak=1, input_impedance_ohm=50)
    assert amp.generator_load_ohm == 50


@pytest.mark.parametrize(("content", "message"), [
    ("[generator\nresource = 1", "not valid TOML"),
    ("name = 'x'\n[generator]\nresource = 'sim'\n", "amplifier: Field required"),
    (EXAMPLE.read_text().replace("gain_v_per_v = 20.0", "gain_v_per_v = -1"), "amplifier.gain_v_per_v"),
    (EXAMPLE.read_text().replace("max_pzt_volts = 100.0", "max_pzt_volts = 500.0"), "exceeds the amplifier"),
    (EXAMPLE.read_text().replace('backend = "folder"', 'backend = "webcam"'), "camera.backend"),
    (EXAMPLE.read_text() + "\n[extra]\nx = 1\n", "extra"),
])
def test_malformed_bench_files_give_one_line(tmp_path, content, message):
    path = tmp_path / "bad.toml"
    path.write_text(content)
    with pytest.raises(ConfigError) as info:
        load_bench(path)
    text = str(info.value)
    assert message in text and "\n" not in text


def test_unknown_bench_name():
    with pytest.raises(ConfigError, match="no bench named 'lab9'.*use one of sim"):
        load_bench("lab9")


def test_bench_model_is_frozen():
    bench = load_bench("sim")
    with pytest.raises(ValidationError):
        bench.name = "other"  # type: ignore[misc]
    assert isinstance(bench, BenchConfig)


def _with_camera(camera_toml: str) -> str:
    start = EXAMPLE.read_text().index("[camera]")
    end = EXAMPLE.read_text().index("[safety]")
    return EXAMPLE.read_text()[:start] + camera_toml + "\n" + EXAMPLE.read_text()[end:]


def test_each_camera_backend_has_its_own_config_model(tmp_path):
    path = tmp_path / "b.toml"
    path.write_text(_with_camera('[camera]\nbackend = "basler"\nserial = "40012345"\npixel_format = "Mono12"\n'
                                 'start_on = "sync"\n'))
    camera = load_bench(path).camera
    assert type(camera).__name__ == "BaslerCameraConfig" and camera.serial == "40012345"
    assert camera.pixel_format == "Mono12" and camera.start_on == "sync" and camera.trigger_line == "Line1"
    path.write_text(_with_camera('[camera]\nbackend = "opencv"\nsource = 0\n'))
    assert type(load_bench(path).camera).__name__ == "OpenCVCameraConfig"
    path.write_text(_with_camera("[camera]\nfps = 30.0\n"))  # no backend: the simulated camera, as before
    assert load_bench(path).camera.backend == "sim"


@pytest.mark.parametrize(("camera_toml", "message"), [
    ('[camera]\nbackend = "opencv"\nsource = 0\nwatch_dir = "/data"\n',
     "camera.watch_dir belongs to the folder backend, not 'opencv': remove it, or set camera.backend = 'folder'"),
    ('[camera]\nbackend = "folder"\nwatch_dir = "/data"\nserial = "1"\n', "camera.serial belongs to the basler"),
    ('[camera]\nbackend = "opencv"\n', "camera.opencv.source: Field required"),
    ('[camera]\nbackend = "basler"\npixel_format = "Mono10"\n', "camera.basler.pixel_format"),
    ('[camera]\nbackend = "sim"\nstart_on = "gate"\n', "camera.sim.start_on"),
])
def test_a_field_of_another_backend_is_a_one_line_migration_error(tmp_path, camera_toml, message):
    path = tmp_path / "b.toml"
    path.write_text(_with_camera(camera_toml))
    with pytest.raises(ConfigError) as info:
        load_bench(path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_manifest_written_with_the_flat_camera_model_still_loads():
    data = load_bench("sim").model_dump(mode="json")
    data["camera"].update({"source": None, "watch_dir": None, "handoff_timeout_s": 120.0})
    data["camera"].pop("start_on")
    bench = BenchConfig.model_validate(data)
    assert bench.camera.backend == "sim" and bench.camera.start_on == "time"
