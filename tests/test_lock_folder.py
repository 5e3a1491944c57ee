"""Issue 28 item 7: the generator lock folder is the user's own (0700, a real folder owned by the user), never a
world-writable folder under /tmp that another account could squat or turn into a link."""

from __future__ import annotations

import os
import stat

import pytest

from labrig.errors import LabrigError
from labrig.safety.genlock import GeneratorBusy, GeneratorLock, lock_dir


@pytest.fixture
def home(tmp_path, monkeypatch):
    monkeypatch.delenv("LABRIG_LOCK_DIR", raising=False)
    monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    (tmp_path / "home").mkdir()
    return tmp_path / "home"


def test_the_default_lock_folder_is_private(home):
    folder = lock_dir()
    assert folder == home / ".cache" / "labrig" / "locks"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and folder.stat().st_uid == os.getuid()
    with GeneratorLock("TCPIP0::10.0.0.5::5025::SOCKET") as lock:
        assert lock.path.parent == folder and not lock.path.is_symlink()
        with pytest.raises(GeneratorBusy):
            GeneratorLock("tcpip0::10.0.0.5::5025::socket").acquire()


def test_the_runtime_folder_is_preferred_when_it_is_the_users(home, tmp_path, monkeypatch):
    runtime = tmp_path / "run-user"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    assert lock_dir() == runtime / "labrig" / "locks"


def test_a_loosened_lock_folder_is_tightened_and_a_link_is_refused(home, tmp_path):
    folder = lock_dir()
    folder.chmod(0o777)
    assert stat.S_IMODE(lock_dir().stat().st_mode) == 0o700
    folder.rmdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir(mode=0o755)
    folder.symlink_to(elsewhere)
    with pytest.raises(LabrigError, match="is a link"):
        lock_dir()
    assert stat.S_IMODE(elsewhere.stat().st_mode) == 0o755  # the old code chmod-ed a link's target to 1777


def test_a_shared_lock_folder_is_used_as_set_and_never_chmodded(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir(mode=0o750)
    shared.chmod(0o2770)
    monkeypatch.setenv("LABRIG_LOCK_DIR", str(shared))
    assert lock_dir() == shared and stat.S_IMODE(shared.stat().st_mode) == 0o2770


def test_another_users_lock_file_is_locked_read_only(tmp_path, monkeypatch):
    """In a shared folder the lock file may belong to a colleague (mode 0644): flock through O_RDONLY still
    excludes. (Tested by making the file read-only: root, which runs these tests, is not refused by a mode.)"""
    monkeypatch.setenv("LABRIG_LOCK_DIR", str(tmp_path))
    lock = GeneratorLock("GPIB0::10::INSTR")
    real_open = os.open

    def denied_write(path, flags, *args):
        if os.fspath(path) == os.fspath(lock.path) and flags & os.O_RDWR:
            raise PermissionError(13, "Permission denied", os.fspath(path))
        return real_open(path, flags, *args)

    lock.path.write_text("")
    monkeypatch.setattr(os, "open", denied_write)
    with lock:
        with pytest.raises(GeneratorBusy):
            GeneratorLock("GPIB0::10::INSTR").acquire()
