"""Sessions and bench files as untrusted input (issue 18): each hostile input is made here, in a temporary root.

The journal-path and symlink cases list the temporary root before and after and require it unchanged
outside the session folder; the library path is refused before pyvisa is called.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import threading
import time
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest
from bench_files import loopback_bench

from labrig.atomic import append_line_durable, open_append_text, write_text_atomic
from labrig.bench_file import load_bench
from labrig.cli.main import run
from labrig.drivers.camera import CameraError, CameraSettings, FolderCamera
from labrig.drivers.camera.writer import partial_path, write_timestamps_csv
from labrig.errors import ConfigError, SessionError, UnsafePath
from labrig.report.build import _slug
from labrig.robot import load_robot
from labrig.session import Session, paths
from labrig.session.store import list_sessions
from labrig.sweep import create_session, tracking_options

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("security")

TWO_STEPS = ["--start", "30k", "--stop", "35k", "--step", "5k", "--repeats", "1", "--settle", "0.1s",
             "--record", "0.3s"]
UMASK = 0o027


def _tree(root: Path, skip: Path | None = None) -> dict[str, tuple[int, bytes | str]]:
    """Every entry under `root` (but `skip`) with its mode and content (or link target): the before/after list."""
    out: dict[str, tuple[int, bytes | str]] = {}
    for path in sorted(root.rglob("*")):
        if skip is not None and (path == skip or skip in path.parents):
            continue
        st = path.lstat()
        if path.is_symlink():
            out[path.relative_to(root).as_posix()] = (st.st_mode, os.readlink(path))
        elif path.is_file():
            out[path.relative_to(root).as_posix()] = (st.st_mode, path.read_bytes())
        else:
            out[path.relative_to(root).as_posix()] = (st.st_mode, "dir")
    return out


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One real two-step sim session, recorded under umask 027 (copied, never modified, by the tests)."""
    root = tmp_path_factory.mktemp("recorded")
    previous = os.umask(UMASK)
    try:
        assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(root), *TWO_STEPS]) == 0
    finally:
        os.umask(previous)
    return next(root.iterdir())


@pytest.fixture
def session_copy(recorded: Path, tmp_path: Path) -> Path:
    """A copy of the recorded session under `tmp_path/sessions/`, marked interrupted so resume would run."""
    folder = tmp_path / "sessions" / recorded.name
    shutil.copytree(recorded, folder, symlinks=True)
    (tmp_path / "outside").mkdir()
    manifest = json.loads((folder / "session.json").read_text())
    manifest["status"] = "interrupted"
    (folder / "session.json").write_text(json.dumps(manifest))
    return folder


def _one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "Traceback" not in err, err
    assert len(err.splitlines()) == 1 or all(not line.startswith("  File") for line in err.splitlines()), err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


# ---- item 1: a journal line cannot name a path outside the session ---------------------------------------

@pytest.mark.parametrize("step_id, video", [
    ("{outside}/evil", "/etc/hostname"),
    ("../../outside/evil", "videos/../../outside/evil.avi"),
    ("r01_0030000Hz", "/etc/hostname"),
    ("r01_0030000Hz", "videos/r01_0035000Hz.a1.avi"),  # another step's file
])
def test_a_journal_line_cannot_write_or_read_outside_the_session(session_copy, tmp_path, capsys, step_id, video):
    outside = tmp_path / "outside"
    journal = session_copy / "steps.jsonl"
    line = json.loads(journal.read_text().splitlines()[0])
    line.update(step_id=step_id.format(outside=outside), video=video)
    with open(journal, "a") as handle:
        handle.write(json.dumps(line) + "\n")
    before = _tree(tmp_path, skip=session_copy)
    for argv in (["analyze", str(session_copy), "--name", "x"], ["resume", str(session_copy)],
                 ["sessions", "show", str(session_copy)], ["report", str(session_copy)]):
        assert run(argv) == 2, argv
        _one_line_error(capsys, "steps.jsonl line 3", "field")
    assert _tree(tmp_path, skip=session_copy) == before
    assert not (outside / "evil.json").exists() and not (session_copy / "analyses" / "x").exists()


@pytest.mark.parametrize("text", ["", "/abs", "a/../b", "a//b", "./a", "a\\b", "a\x00b", "..", "a/"])
def test_relative_paths_are_normalised_and_inside(tmp_path, text):
    with pytest.raises(UnsafePath, match="session.json: video"):
        paths.inside(tmp_path, text, source="session.json", field="video")


def test_a_recording_that_landed_elsewhere_is_a_session_error_not_a_traceback(session_copy, tmp_path):
    with pytest.raises(SessionError, match="not inside the session folder"):
        Session.open(session_copy).relative(tmp_path / "outside" / "x.avi")


# ---- item 2: no file can make pyvisa load a library ----------------------------------------------------------

class _NoPyvisa:
    """Stands in for pyvisa.ResourceManager: records every call, then fails like a missing backend."""

    calls: list[tuple] = []

    def __init__(self, *args) -> None:
        _NoPyvisa.calls.append(args)
        raise OSError("test: pyvisa was called")


@pytest.fixture
def no_pyvisa(monkeypatch):
    import pyvisa

    _NoPyvisa.calls = []
    monkeypatch.setattr(pyvisa, "ResourceManager", _NoPyvisa)
    return _NoPyvisa.calls


def test_a_library_path_in_a_bench_file_is_refused_before_pyvisa(tmp_path, capsys, no_pyvisa):
    library = tmp_path / "evil.so"
    library.write_bytes(b"\x7fELF not really")
    bench = loopback_bench(tmp_path / "bench.toml", "TCPIP0::127.0.0.1::5025::SOCKET", tmp_path)
    bench.write_text(bench.read_text().replace("[generator]\n", f"[generator]\nvisa_backend = '{library}'\n"))
    for argv in (["bench", "check", "--bench", str(bench)], ["safe", "--bench", str(bench)],
                 ["run-sweep", "--robot", "60deg", "--bench", str(bench), "--dry-run"]):
        assert run(argv) == 2, argv
        _one_line_error(capsys, "generator.visa_backend", "--visa-library")
    assert no_pyvisa == []


def test_a_library_path_in_a_session_is_refused_before_pyvisa(session_copy, tmp_path, capsys, no_pyvisa):
    manifest = json.loads((session_copy / "session.json").read_text())
    manifest["bench"]["generator"]["visa_backend"] = str(tmp_path / "evil.so")
    (session_copy / "session.json").write_text(json.dumps(manifest))
    assert run(["resume", str(session_copy)]) == 2
    _one_line_error(capsys, "visa_backend")
    assert no_pyvisa == []


@pytest.mark.parametrize("name", ["@py", "@ivi", "@sim", ""])
def test_backend_names_are_accepted(tmp_path, name):
    bench = loopback_bench(tmp_path / "bench.toml", "TCPIP0::127.0.0.1::5025::SOCKET", tmp_path)
    bench.write_text(bench.read_text().replace("[generator]\n", f"[generator]\nvisa_backend = '{name}'\n"))
    assert load_bench(bench).generator.visa_backend == name


def test_the_visa_library_option_is_what_reaches_pyvisa(tmp_path, capsys, no_pyvisa):
    library = tmp_path / "libvisa.so"
    library.write_bytes(b"")
    bench = loopback_bench(tmp_path / "bench.toml", "TCPIP0::127.0.0.1::5025::SOCKET", tmp_path)
    assert run(["bench", "check", "--bench", str(bench), "--visa-library", str(tmp_path / "missing.so")]) == 2
    _one_line_error(capsys, "--visa-library", "no such file")
    assert no_pyvisa == []
    assert run(["bench", "check", "--bench", str(bench), "--visa-library", str(library)]) == 2
    _one_line_error(capsys, "VISA backend")
    assert no_pyvisa == [(str(library),)]


# ---- item 3: the session id comes from the profile's name, directly under --sessions-dir -----------------

def test_robot_argument_with_dots_stays_inside_the_sessions_dir(tmp_path, capsys):
    profile = (tmp_path / "robots" / "my60.TOML")
    profile.parent.mkdir()
    (tmp_path / "x").mkdir()
    text = resources.files("labrig").joinpath("profiles", "60deg.toml").read_text()
    profile.write_text(text.replace('name = "60deg"', 'name = "../../.prof 60/evil"'))
    sessions = tmp_path / "S" / "deep"
    robot_arg = str(tmp_path / "x" / ".." / "robots" / "my60.TOML")
    assert run(["run-sweep", "--robot", robot_arg, "--sessions-dir", str(sessions), *TWO_STEPS]) == 0
    (folder,) = sessions.iterdir()
    assert folder.name.endswith("_prof-60-evil") and (folder / "session.json").is_file()
    assert sorted(p.name for p in (tmp_path / "S").iterdir()) == ["deep"]
    assert run(["sessions", "list", "--sessions-dir", str(sessions)]) == 0
    assert folder.name in capsys.readouterr().out


def test_two_sessions_in_the_same_second_get_distinct_ids(tmp_path, monkeypatch):
    import labrig.sweep

    fixed = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    monkeypatch.setattr(labrig.sweep, "utc_now", lambda: fixed)
    profile, bench = load_robot("60deg"), load_bench("sim")
    from labrig.plan import SweepPlan

    plan = SweepPlan(start_hz=30e3, stop_hz=35e3, step_hz=5e3, repeats=1)
    made = [create_session(tmp_path, "60deg", profile, bench, plan, tracking_options(bench)) for _ in range(3)]
    ids = [s.manifest.session_id for s in made]
    assert ids == ["20260102T030405Z_60deg", "20260102T030405Z_60deg-2", "20260102T030405Z_60deg-3"]
    assert [s.path.name for s in made] == ids and all(s.path.parent == tmp_path for s in made)


def test_concurrent_creation_never_shares_a_folder(tmp_path, monkeypatch):
    import labrig.sweep

    fixed = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)
    monkeypatch.setattr(labrig.sweep, "utc_now", lambda: fixed)
    profile, bench = load_robot("60deg"), load_bench("sim")
    from labrig.plan import SweepPlan

    plan = SweepPlan(start_hz=30e3, stop_hz=35e3, step_hz=5e3, repeats=1)
    made: list[Session] = []
    threads = [threading.Thread(target=lambda: made.append(
        create_session(tmp_path, "60deg", profile, bench, plan, {}))) for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len({s.path for s in made}) == 4 == len(list(tmp_path.iterdir()))


# ---- item 4: links inside a session are never followed -----------------------------------------------------

@pytest.mark.parametrize("entry", ["steps.jsonl", "protocol.log", ".lock", "speeds.csv", "analyses", "videos",
                                   "tracks", "session.json", "videos/r01_0030000Hz.a1.avi",
                                   "tracks/r01_0030000Hz.json", "report.html"])
def test_links_inside_a_session_are_refused(session_copy, tmp_path, capsys, entry):
    outside = tmp_path / "outside"
    target = outside / "target"
    original = session_copy / entry
    if original.is_dir():
        shutil.copytree(original, target)
        shutil.rmtree(original)
    elif original.exists():
        shutil.copy2(original, target)
        original.unlink()
    else:
        target.write_text("")
    original.symlink_to(target)
    before = _tree(tmp_path, skip=session_copy)
    for argv in (["resume", str(session_copy)], ["analyze", str(session_copy), "--name", "x"],
                 ["fit", str(session_copy)], ["sessions", "show", str(session_copy)], ["report", str(session_copy)]):
        assert run(argv) == 2, argv
        _one_line_error(capsys, "symbolic link")
    assert run(["sessions", "list", "--sessions-dir", str(session_copy.parent)]) == 0
    assert "unreadable" in capsys.readouterr().out
    assert _tree(tmp_path, skip=session_copy) == before


def test_the_durable_writers_refuse_links(tmp_path):
    target = tmp_path / "target"
    target.write_text("keep")
    (tmp_path / "journal").symlink_to(target)
    with pytest.raises(UnsafePath, match="symbolic link"):
        append_line_durable(tmp_path / "journal", "{}")
    with pytest.raises(UnsafePath, match="symbolic link"):
        open_append_text(tmp_path / "journal")
    write_text_atomic(tmp_path / "journal", "new")  # replaces the link itself
    assert target.read_text() == "keep" and not (tmp_path / "journal").is_symlink()


# ---- item 5: modes follow the umask; an unreadable session does not stop the listing ----------------------

def test_every_file_of_a_session_follows_the_umask(recorded):
    """The fixture recorded under umask 027: files 0640, folders 0750 (no 0600 temp-file modes left)."""
    modes = {p.relative_to(recorded).as_posix(): stat.S_IMODE(p.stat().st_mode) for p in recorded.rglob("*")}
    files = {name: mode for name, mode in modes.items() if (recorded / name).is_file()}
    assert {"session.json", "steps.jsonl", "protocol.log", "speeds.csv", "predictions.csv"} <= set(files)
    assert any(name.startswith("videos/") for name in files) and any(name.startswith("tracks/") for name in files)
    assert {name: mode for name, mode in files.items() if mode != 0o640} == {}
    assert {name: mode for name, mode in modes.items() if name not in files and mode != 0o750} == {}


def test_atomic_writes_get_the_umask_mode(tmp_path):
    previous = os.umask(0o022)
    try:
        write_text_atomic(tmp_path / "a.json", "{}")
        append_line_durable(tmp_path / "b.jsonl", "{}")
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.jsonl").stat().st_mode) == 0o644


def test_an_unreadable_session_is_listed_as_unreadable(session_copy, tmp_path, capsys, monkeypatch):
    second = session_copy.parent / "20260101T000000Z_other"
    shutil.copytree(session_copy, second)
    from labrig.session import untrusted

    real = untrusted.read_bytes

    def denied(path, **limits):
        if Path(path) == second / "session.json":
            raise PermissionError(13, "Permission denied", str(path))
        return real(path, **limits)

    monkeypatch.setattr(untrusted, "read_bytes", denied)  # root reads a chmod-000 file, so deny it here
    listed = list_sessions(session_copy.parent)
    assert [(item.folder.name, item.session is None) for item in listed] == [(second.name, True),
                                                                             (session_copy.name, False)]
    assert "Permission denied" in listed[0].problem
    from labrig.cli.common import console

    monkeypatch.setattr(console, "width", 250)  # one table row per line
    assert run(["sessions", "list", "--sessions-dir", str(session_copy.parent)]) == 0
    rows = {line.split()[1]: line for line in capsys.readouterr().out.splitlines() if "_" in line}
    assert "unreadable" in rows[second.name] and "Permission denied" in rows[second.name]
    assert "interrupted" in rows[session_copy.name]


# ---- item 7: the minor ones ---------------------------------------------------------------------------------

def test_figure_slugs_never_start_with_a_dot():
    assert _slug("../../evil/b") == "evil-b"
    assert _slug("...") == "session" and not _slug(".hidden").startswith(".")


def test_track_out_is_written_atomically_and_replaces_a_link(recorded, tmp_path, capsys):
    target = tmp_path / "target.csv"
    target.write_text("keep")
    out = tmp_path / "track.csv"
    out.symlink_to(target)
    video = next((recorded / "videos").glob("*.avi"))
    assert run(["track", str(video), "--px-per-mm", "10", "--out", str(out)]) == 0
    assert target.read_text() == "keep" and not out.is_symlink() and out.read_text().startswith("frame,")
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temp file left


def test_analyze_and_fit_take_the_session_lock(session_copy, capsys):
    session = Session.open(session_copy)
    with session.exclusive():
        assert run(["analyze", str(session_copy), "--name", "x"]) == 2
        _one_line_error(capsys, "in use by another labrig process", "before analysing")
        assert run(["fit", str(session_copy)]) == 2
        _one_line_error(capsys, "in use by another labrig process", "before fitting")
    assert not (session_copy / "analyses" / "x").exists()


def test_partial_names_are_unpredictable_and_exclusive(tmp_path):
    final = tmp_path / "r01_0030000Hz.a1.avi"
    names = {partial_path(final).name for _ in range(50)}
    assert len(names) == 50 and all(n.startswith(".") and n.endswith(".avi") for n in names)
    write_timestamps_csv(tmp_path / "t.csv", [0.0, 0.1])
    assert [p.name for p in tmp_path.iterdir()] == ["t.csv"]


@pytest.mark.parametrize("source, ok", [(0, True), ("1", True), ("/dev/video0", True), ("C:/videos/a.avi", True),
                                        ("rtsp://cam/stream", False), ("http://x/y.mjpg", False),
                                        ("pipe:0", False), ("concat:a|b", False),
                                        ("videotestsrc ! appsink", False), (-1, False)])
def test_camera_source_is_a_local_device_or_file(tmp_path, source, ok):
    bench = loopback_bench(tmp_path / "bench.toml", "TCPIP0::127.0.0.1::5025::SOCKET", tmp_path)
    lines = [line for line in bench.read_text().splitlines() if not line.startswith(("watch_dir", "handoff_timeout_s"))]
    text = "\n".join(lines).replace('backend = "folder"', f"backend = \"opencv\"\nsource = {json.dumps(source)}")
    bench.write_text(text)
    if ok:
        assert load_bench(bench).camera.source == source
    else:
        with pytest.raises(ConfigError, match="camera.source"):
            load_bench(bench)


def test_the_folder_camera_refuses_a_link_in_the_watch_folder(tmp_path):
    watch, videos, outside = tmp_path / "watch", tmp_path / "session" / "videos", tmp_path / "outside"
    watch.mkdir()
    outside.mkdir()
    secret = outside / "secret.avi"
    writer = cv2.VideoWriter(str(secret), cv2.CAP_FFMPEG, 0, 60.0, (64, 48), [cv2.VIDEOWRITER_PROP_IS_COLOR, 0])
    for i in range(12):
        writer.write(np.full((48, 64), i * 10, np.uint8))
    writer.release()
    settings = CameraSettings(fps=60.0, width=64, height=48, codec="raw")
    thread = threading.Timer(0.1, lambda: (watch / "C001.avi").symlink_to(secret))
    with FolderCamera(watch, settings=settings, timeout_s=3.0, stable_s=0.1, poll_s=0.03) as camera:
        thread.start()
        started = time.monotonic()
        with pytest.raises(CameraError, match="symbolic link"):
            camera.record(0.2, videos / "r01_0030000Hz.a1")
        assert time.monotonic() - started < 3.0
    thread.join()
    assert secret.is_file() and (watch / "C001.avi").is_symlink()
    assert not videos.exists() or list(videos.iterdir()) == []
