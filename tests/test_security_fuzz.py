"""Random journal lines and manifests fed to `sessions show`, `analyze` and `resume` (issue 18).

Each example copies a real recorded sim session into a fresh temporary root, damages it, runs the three
commands and checks: exit 0 or 2, at most a one-line `error:` (never a traceback), and nothing written
outside the session folder (the root is listed before and after).
"""

from __future__ import annotations

import concurrent.futures
import json
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_security import _tree, recorded  # noqa: F401 - the module-scoped recorded session fixture

import labrig.cli.session_cmds
import labrig.sweep
from labrig.cli.main import run
from labrig.errors import LabrigError

HOSTILE_NAMES = ["/tmp/labrig-fuzz-evil", "../../outside/evil", "..", "", ".", "videos/../../outside/x.avi",
                 "r01_0030000Hz", "r01_0035000Hz", "videos/r01_0030000Hz.a1.avi", "videos/r01_0035000Hz.a1.avi",
                 "/etc/hostname", "videos", "videos/", "r01_0030000Hz/../x", "C:\\x", "a\x00b", "[red]x[/]"]
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=12),
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                    max_leaves=6)
NAMEISH = st.sampled_from(HOSTILE_NAMES) | st.text(max_size=20)
FUZZ = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


class _InlinePool(ThreadPoolExecutor):
    """`analyze`'s process pool run in threads, so each example takes a second, not a process start-up."""

    def __init__(self, max_workers: int | None = None, mp_context=None, initializer=None,  # noqa: ANN001
                 initargs: tuple = ()) -> None:
        super().__init__(max_workers=1)  # no initializer: the worker's parent watch is for processes


class _NoBench(LabrigError):
    """The fuzzed `resume` stops where the bench would open: what matters here is what it read and wrote."""


def _no_bench(*args, **kwargs):  # noqa: ANN002, ANN003
    raise _NoBench("no bench in the fuzz test", "nothing")


@pytest.fixture
def cheap_commands(monkeypatch):
    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", _InlinePool)  # analyze imports it per call
    monkeypatch.setattr(labrig.sweep, "make_bench", _no_bench)


def _copy(recorded: Path, root: Path) -> Path:  # noqa: F811
    folder = root / "sessions" / recorded.name
    shutil.copytree(recorded, folder)
    (root / "outside").mkdir()
    manifest = json.loads((folder / "session.json").read_text())
    manifest["status"] = "interrupted"
    (folder / "session.json").write_text(json.dumps(manifest))
    return folder


def _run_all(folder: Path, root: Path, capsys) -> None:
    before = _tree(root, skip=folder)
    for argv in (["sessions", "show", str(folder)], ["analyze", str(folder), "--name", "fuzz"],
                 ["resume", str(folder), "--yes"]):  # --yes: a manifest turned "real bench" asks no question
        code = run(argv)
        err = capsys.readouterr().err.strip()
        assert code in (0, 2), (argv, code, err)
        event(f"{argv[0]} exit {code}" + (" (unsafe name)" if "field" in err and "line" in err else ""))
        assert "Traceback" not in err
        lines = [line for line in err.splitlines() if line.strip()]
        if code == 2:
            assert lines and lines[0].startswith("error:") and not any(line.startswith("  File") for line in lines)
    assert _tree(root, skip=folder) == before
    assert not list(Path("/tmp").glob("labrig-fuzz-evil*"))


@st.composite
def journal_lines(draw) -> str:
    """A garbage line, or a real journal line with some fields replaced by hostile or random values."""
    if draw(st.booleans()):
        return draw(st.text(max_size=60).map(lambda t: t.replace("\n", " ")))
    line = draw(st.sampled_from(["base0", "base1"]))
    fields = draw(st.dictionaries(st.sampled_from(["step_id", "video", "run", "freq_hz", "frames", "fps", "extra",
                                                   "video_sha256", "output_on_utc"]),
                                  NAMEISH | JSON, max_size=3))
    return json.dumps({"__base__": line, **fields})


@FUZZ
@given(lines=st.lists(journal_lines(), min_size=1, max_size=3))
def test_random_journal_lines_one_line_errors_nothing_outside(recorded, tmp_path_factory, capsys,  # noqa: F811
                                                              cheap_commands, lines):
    root = tmp_path_factory.mktemp("fuzz-journal")
    folder = _copy(recorded, root)
    journal = folder / "steps.jsonl"
    base = [json.loads(line) for line in journal.read_text().splitlines()]
    with open(journal, "a", encoding="utf-8") as handle:
        for line in lines:
            try:
                data = json.loads(line)
            except ValueError:
                data = None
            if isinstance(data, dict) and "__base__" in data:
                record = dict(base[int(data.pop("__base__")[-1])])
                record.update(data)
                line = json.dumps(record)
            handle.write(line + "\n")
    capsys.readouterr()
    _run_all(folder, root, capsys)


@st.composite
def manifest_edits(draw) -> list[tuple[list[str], object]]:
    """Replacements at random places of the manifest (top level, bench, plan, robot), hostile names included."""
    places = st.sampled_from([["session_id"], ["robot_name"], ["status"], ["status_detail"], ["plan", "volts"],
                              ["plan", "start_hz"], ["plan", "repeats"], ["bench", "name"], ["bench"],
                              ["bench", "generator", "visa_backend"], ["bench", "generator", "resource"],
                              ["bench", "camera", "source"], ["bench", "camera", "watch_dir"], ["robot"],
                              ["tracking"], ["tracking", "px_per_mm"], ["instruments"], ["invocations"], ["extra"]])
    return draw(st.lists(st.tuples(places, NAMEISH | JSON), min_size=1, max_size=3))


@FUZZ
@given(edits=manifest_edits())
def test_random_manifests_one_line_errors_nothing_outside(recorded, tmp_path_factory, capsys,  # noqa: F811
                                                         cheap_commands, edits):
    root = tmp_path_factory.mktemp("fuzz-manifest")
    folder = _copy(recorded, root)
    manifest = json.loads((folder / "session.json").read_text())
    for place, value in edits:
        target = manifest
        for key in place[:-1]:
            if not isinstance(target.get(key), dict):
                target[key] = {}
            target = target[key]
        target[place[-1]] = value
    (folder / "session.json").write_text(json.dumps(manifest))
    capsys.readouterr()
    _run_all(folder, root, capsys)
