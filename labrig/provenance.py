"""Provenance for manifests: labrig version, git commit, Python, packages, host."""

from __future__ import annotations

import getpass
import platform
import socket
import subprocess
from importlib import metadata
from pathlib import Path

from labrig import __version__
from labrig.session.manifest import Provenance

_PACKAGES = ("numpy", "scipy", "pandas", "pydantic", "typer", "pyvisa", "pyvisa-py", "opencv-python-headless",
             "numba", "pyMRAW", "matplotlib")


def collect() -> Provenance:
    """Describe the software and machine taking the data."""
    commit, dirty = _git_state()
    return Provenance(
        labrig_version=__version__, git_commit=commit, git_dirty=dirty,
        python=platform.python_version(), platform=platform.platform(), host=socket.gethostname(),
        user=_user(), packages={name: _version(name) for name in _PACKAGES},
    )


def _version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def _user() -> str | None:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return None


def _git_state() -> tuple[str | None, bool | None]:
    repo = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=5, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                                capture_output=True, text=True, timeout=5, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None, None
    return commit or None, bool(status.strip())
