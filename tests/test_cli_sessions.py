"""Sessions through the CLI (issue 12): live derived tables, damage found and repaired, names and paths,
messages that say what is wrong, the help text, and the executor seam of `analyze` (issue 19)."""

from __future__ import annotations

import hashlib
import json
import shutil
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pandas as pd
import pytest
from runner_helpers import new_session
from runner_helpers import run as run_runner

from labrig.cli.main import run
from labrig.reanalysis import reanalyze
from labrig.runner import RunnerHooks
from labrig.session.check import QUARANTINE, check_session
from labrig.session.store import MANIFEST_COPY, Session

SHORT = ["--start", "30k", "--stop", "40k", "--step", "5k", "--repeats", "1", "--settle", "0.1s", "--record", "0.5s"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One short complete sim session (3 steps, 1 repeat), recorded once; tests work on copies."""
    sessions = tmp_path_factory.mktemp("recorded") / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    return next(sessions.iterdir())


@pytest.fixture
def copy(recorded, tmp_path) -> Path:
    target = tmp_path / "sessions" / recorded.name
    shutil.copytree(recorded, target)
    return target


def _err(capsys) -> str:
    return capsys.readouterr().err.replace("\n", " ")


# ---- item 2: speeds.csv is current while the run goes on --------------------------------------------------------

def test_speeds_csv_is_refreshed_as_each_analysis_finishes(tmp_path):
    session = new_session(tmp_path)
    seen: list[set[str]] = []

    def on_analysis(step_id: str, summary: dict) -> None:
        table = pd.read_csv(session.path / "speeds.csv")
        seen.append({step_id} - set(table["step_id"]))

    run_runner(session, RunnerHooks(on_analysis=on_analysis))
    assert seen and all(missing == set() for missing in seen)  # each step is in speeds.csv when announced


# ---- item 3: damaged files ----------------------------------------------------------------------------------------

def test_garbage_journal_line_is_found_quarantined_and_resumable(copy, capsys):
    lines = (copy / "steps.jsonl").read_text().splitlines()
    lines[1] = "#### garbage ####"
    (copy / "steps.jsonl").write_text("\n".join(lines) + "\n")
    for command in (["sessions", "show", str(copy)], ["report", str(copy)], ["resume", str(copy)],
                    ["fit", str(copy)]):
        assert run(command) == 2
        err = _err(capsys)
        assert "steps.jsonl is damaged, line 2" in err and "labrig sessions check" in err, command
    assert run(["sessions", "check", str(copy)]) == 2
    assert "moved to steps.quarantine.jsonl" in capsys.readouterr().out
    assert run(["sessions", "check", str(copy), "--repair"]) == 0
    quarantined = [json.loads(line) for line in (copy / QUARANTINE).read_text().splitlines()]
    assert quarantined[0]["text"] == "#### garbage ####" and quarantined[0]["line"] == 2
    manifest = Session.open(copy).manifest
    assert manifest.status == "interrupted" and len(Session.open(copy).steps()) == 2
    assert run(["resume", str(copy)]) == 0
    assert len(Session.open(copy).steps()) == 3 and Session.open(copy).manifest.status == "complete"
    assert check_session(copy) == []


@pytest.mark.parametrize("damage", ["header", "missing"])
def test_damaged_or_missing_speeds_csv_points_at_check_and_is_rebuilt(copy, capsys, damage):
    original = pd.read_csv(copy / "speeds.csv")
    if damage == "header":
        (copy / "speeds.csv").write_text("run,freq_hz\n1,oops,3\n")
    else:
        (copy / "speeds.csv").unlink()
    for command in (["sessions", "show", str(copy)], ["report", str(copy)], ["fit", str(copy)]):
        assert run(command) == 2
        err = _err(capsys)
        assert "speeds.csv" in err and f"labrig sessions check {copy} --repair" in err, command
    assert run(["sessions", "check", str(copy), "--repair"]) == 0
    assert "rebuilt from the journal and tracks/" in capsys.readouterr().out
    pd.testing.assert_frame_equal(pd.read_csv(copy / "speeds.csv"), original)


def test_truncated_manifest_is_restored_from_its_copy(copy, capsys):
    assert (copy / MANIFEST_COPY).read_text() == (copy / "session.json").read_text()
    text = (copy / "session.json").read_text()
    (copy / "session.json").write_text(text[: len(text) // 2])
    assert run(["sessions", "show", str(copy)]) == 2
    assert f"labrig sessions check {copy} --repair to restore it from session.json.bak" in _err(capsys)
    assert run(["sessions", "check", str(copy), "--repair"]) == 0
    assert Session.open(copy).manifest.status == "complete"
    assert list(copy.glob("session.json.damaged-*"))  # the damaged file is kept, not deleted


def test_check_of_an_intact_session_says_so(copy, capsys):
    assert run(["sessions", "check", str(copy)]) == 0
    assert "is intact" in capsys.readouterr().out


# ---- item 7: names and paths ----------------------------------------------------------------------------------------

def test_sessions_are_addressable_by_id_path_and_latest(copy, capsys, monkeypatch):
    sessions = copy.parent
    for ref in ([copy.name, "--sessions-dir", str(sessions)], [str(copy)], ["latest", "--sessions-dir", str(sessions)],
                ["--sessions-dir", str(sessions)]):
        assert run(["sessions", "show", *ref]) == 0, ref
        assert copy.name in capsys.readouterr().out
    monkeypatch.chdir(sessions.parent)  # the default sessions folder is ./sessions
    assert run(["report", "latest"]) == 0
    assert (copy / "report.html").exists()
    assert run(["sessions", "show", "nosuch"]) == 2
    assert "no session 'nosuch'" in _err(capsys)


def test_missing_files_and_misspelt_keys_are_named(tmp_path, capsys):
    assert run(["run-sweep", "--robot", "nosuch.toml", "--dry-run"]) == 2
    assert "no such file" in _err(capsys)
    assert run(["run-sweep", "--robot", "60deg", "--bench", "nosuch.toml", "--dry-run"]) == 2
    assert "no such file" in _err(capsys)
    example = Path(__file__).parents[1] / "labrig" / "bench_files" / "real-example.toml"
    bad = tmp_path / "bench.toml"
    bad.write_text(example.read_text().replace("gain_v_per_v =", "gain_v_per_vv ="))
    assert run(["bench", "check", "--bench", str(bad)]) == 2
    assert "unknown field(s) amplifier.gain_v_per_vv" in _err(capsys)


# ---- item 5 and item 8: limits and messages -----------------------------------------------------------------------

def test_bench_check_volts_checks_the_plan_wide_limits(capsys):
    assert run(["bench", "check", "--volts", "500"]) == 2
    assert "--volts 500 V exceeds safety.max_pzt_volts = 100 V" in _err(capsys)
    assert run(["bench", "check", "--volts", "75mV"]) == 2
    err = _err(capsys)
    assert "0.075 V at the PZT is below what the bench can drive" in err and "give at least 0.2 V" in err


def test_messages_say_what_is_wrong(tmp_path, capsys):
    assert run(["run-sweep", "--robot", "60deg", "--volts", "75mV", "--dry-run"]) == 2
    assert "at the PZT is below what the bench can drive" in _err(capsys)
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", "/proc/nope", *SHORT]) == 2
    err = _err(capsys)
    assert "/proc is not a writable folder" in err and "MiB" not in err
    assert run(["run-sweep", "--robot", "60deg", "--start", "0", "--dry-run"]) == 2
    assert "--start: Input should be greater than 0" in _err(capsys)
    assert run(["run-sweep", "--robot", "60deg", "--repeats", "1", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "× 1 repeat," in out and "1 repeats" not in out


def test_report_out_folder_gets_report_html(copy, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    assert run(["report", str(copy), "--out", str(out)]) == 0
    assert (out / "report.html").exists() and ".tmp" not in capsys.readouterr().out


def test_resume_of_a_session_in_use_refuses_before_any_prompt_or_bar(copy, capsys):
    manifest = Session.open(copy).manifest
    manifest.status = "interrupted"
    Session(copy).save_manifest(manifest)
    with Session(copy).exclusive():
        assert run(["resume", str(copy)]) == 2
    captured = capsys.readouterr()
    assert "in use by another labrig process" in captured.err.replace("\n", " ")
    assert "resuming" not in captured.out and "sweep" not in captured.out


# ---- item 9: help --------------------------------------------------------------------------------------------------

def test_help_shows_defaults_flags_and_plain_usage(capsys):
    assert run(["report", "--help"]) == 0
    text = capsys.readouterr().out
    assert "[default: SESSION/report.html" in text and "Usage: labrig report [OPTIONS] SESSION..." in text
    for command in (["resume", "--help"], ["run-sweep", "--help"], ["sessions", "show", "--help"]):
        assert run(command) == 0
        text = capsys.readouterr().out
        assert "<bool>" not in text and "{" not in text.splitlines()[0], command


def _commands(group, prefix=()):  # noqa: ANN001
    for name, command in group.commands.items():
        if hasattr(command, "commands"):
            yield from _commands(command, prefix + (name,))
        else:
            yield prefix + (name,), command


def test_readme_cli_table_lists_every_command_and_option():
    import typer

    from labrig.cli.main import _register, app

    _register()
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    rows = {line.split("`")[1]: line for line in readme.splitlines() if line.startswith("| `labrig ")}
    for path, command in _commands(typer.main.get_command(app)):
        key = next((k for k in rows if k.split("[")[0].split(" ")[1:len(path) + 1] == list(path)), None)
        assert key is not None, f"README's CLI table has no row for labrig {' '.join(path)}"
        for param in command.params:
            for opt in param.opts:
                if opt.startswith("--") and opt != "--help":
                    assert opt in rows[key], f"README row of labrig {' '.join(path)} lacks {opt}"


# ---- issue 19: one writer whatever the executor ----------------------------------------------------------------------

def _tree(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "analysis.json"}


def test_reanalysis_is_byte_identical_whatever_the_executor(copy):
    session = Session.open(copy)
    options = dict(session.manifest.tracking)
    serial = reanalyze(session, options, name="serial")
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = reanalyze(session, options, name="threads", executor=pool)
    assert serial.measured == threaded.measured == 3
    assert _tree(serial.root) == _tree(threaded.root)
    assert (_tree(copy / "tracks") == {k.removeprefix("tracks/"): v for k, v in _tree(serial.root).items()
                                       if k.startswith("tracks/")})  # the live analysis wrote the same files


# ---- item 6: fast start (timings are measured by bench/cli_startup.py, not asserted here) ------------------------

@pytest.mark.parametrize("code", ["from labrig.cli.main import _register\n_register()",
                                  "import labrig.session.store", "import labrig.session.find"])
def test_help_and_the_session_store_load_no_heavy_library(code):
    import subprocess
    import sys

    probe = f"import sys\n{code}\nprint(sorted(m for m in ('cv2', 'numba', 'pandas', 'matplotlib', 'scipy') " \
            "if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_version_is_answered_without_loading_the_commands(capsys):
    assert run(["--version"]) == 0
    assert capsys.readouterr().out.startswith("labrig ")


def test_usb_bench_without_pyusb_is_one_line_naming_pyusb(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("usb") is not None:
        pytest.skip("pyusb is installed here")
    example = Path(__file__).parents[1] / "labrig" / "bench_files" / "real-example.toml"
    bench = tmp_path / "usb.toml"
    lines = [('resource = "USB0::0x0957::0x0407::MY44012345::INSTR"' if line.startswith("resource =") else line)
             for line in example.read_text().splitlines()]
    bench.write_text("\n".join(lines) + "\n")
    assert run(["bench", "check", "--bench", str(bench)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pyusb" in err.lower() and "Traceback" not in err
