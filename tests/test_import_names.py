"""Issue 17: labrig installs under one import root, so a researcher's own analysis.py/drivers.py cannot break it."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
FOLDERS = {"labrig": REPO / "labrig", "labrig.drivers": REPO / "drivers", "labrig.analysis": REPO / "analysis"}


def _source_packages() -> set[str]:
    """Every package folder (with an __init__.py) under the three mapped roots, as its installed dotted name."""
    names: set[str] = set()
    for root_name, root in FOLDERS.items():
        for init in root.rglob("__init__.py"):
            rel = init.parent.relative_to(root)
            if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
                continue
            names.add(".".join([root_name, *rel.parts]) if rel.parts else root_name)
    return names


def _all_modules() -> list[str]:
    """Every importable module's dotted name under the three roots."""
    modules: list[str] = []
    for root_name, root in FOLDERS.items():
        for py in root.rglob("*.py"):
            rel = py.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if any(p.startswith(".") or p == "__pycache__" for p in rel.parts):
                continue
            if root_name == "labrig" and parts and parts[0] in ("drivers", "analysis"):
                continue
            modules.append(".".join([root_name, *parts]))
    return sorted(set(modules))


def test_pyproject_lists_every_package_folder() -> None:
    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert set(config["packages"]) == _source_packages()
    assert config["package-dir"] == {"labrig": "labrig", "labrig.drivers": "drivers", "labrig.analysis": "analysis"}


def test_own_analysis_and_drivers_files_do_not_shadow_labrig(tmp_path: Path) -> None:
    """A notebook folder with its own analysis.py, drivers.py and drivers/ first on sys.path: every module imports."""
    (tmp_path / "analysis.py").write_text("x = 1\n")
    (tmp_path / "drivers.py").write_text("y = 2\n")
    script = (
        "import importlib, sys\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "import analysis, drivers\n"
        "assert analysis.x == 1 and drivers.y == 2\n"
        f"for name in {_all_modules()!r}:\n"
        "    importlib.import_module(name)\n"
        "import labrig.report.build\n"
        "from labrig.session.store import Session\n"
        "from labrig.analysis.model import (RobotParams, Drive, resonances, speed_bound, simulate, sweep,\n"
        "    sweep_details)\n"
        "print('ok', len(sys.modules))\n"
    )
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.startswith("ok")


@pytest.mark.slow
def test_normal_install_has_no_top_level_analysis_or_drivers(tmp_path: Path) -> None:
    """A normal (non-editable) install into a fresh target folder: only `labrig` at its top, and it imports from there.

    The dependencies come from this test's environment; the target folder goes first on sys.path so the
    installed copy, not the editable one, is the one imported.
    """
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target",
         str(tmp_path / "site"), str(REPO)],
        capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stderr[-3000:]
    site = tmp_path / "site"
    top = {p.name for p in site.iterdir() if not p.name.endswith((".dist-info", ".egg-info"))}
    assert "labrig" in top
    assert not ({"analysis", "drivers", "analysis.py", "drivers.py"} & top), top
    assert (site / "labrig" / "drivers" / "agilent33220a.py").is_file()
    assert (site / "labrig" / "analysis" / "model" / "__init__.py").is_file()
    assert (site / "labrig" / "profiles" / "60deg.toml").is_file()
    (tmp_path / "work").mkdir()
    (tmp_path / "work" / "analysis.py").write_text("x = 1\n")
    check = subprocess.run(
        [sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); "
         "import labrig.analysis.model, labrig.drivers.agilent33220a, labrig.cli.main; "
         "print(labrig.analysis.model.__file__)", str(site)],
        cwd=tmp_path / "work", capture_output=True, text=True, timeout=300)
    assert check.returncode == 0, check.stderr[-3000:]
    assert str(site) in check.stdout
