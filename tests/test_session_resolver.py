"""Issue 32 item 1: every command that takes SESSION takes a folder, an id or `latest` with `--sessions-dir`, through
one resolver, and says "does not exist" for a missing path and "not a labrig session" for a folder without one."""

from __future__ import annotations

import shutil
import socket
from pathlib import Path

import pytest

from labrig.cli.main import run
from labrig.errors import LabrigError, SessionError
from labrig.session.find import resolve_session
from labrig.session.store import Session

SHORT = ["--start", "30k", "--stop", "31k", "--step", "1k", "--repeats", "1", "--settle", "0.1s", "--record", "0.3s"]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """One short complete sim session (2 steps), recorded once and only read by these tests."""
    sessions = tmp_path_factory.mktemp("resolver") / "sessions"
    assert run(["run-sweep", "--robot", "60deg", "--sessions-dir", str(sessions), *SHORT]) == 0
    return next(sessions.iterdir())


def _err(capsys) -> str:
    return " ".join(capsys.readouterr().err.split())


class Reached(LabrigError):
    """Raised by a stand-in for a command's work: the session was resolved and opened."""


@pytest.fixture
def stand_ins(monkeypatch):
    """Replace the expensive work of report and fit by a check that the session they were given opens."""
    import labrig.report

    def report(paths, **_kwargs):  # noqa: ANN001, ANN003
        names = [Session.open(p).path.name for p in paths]
        raise Reached(f"reached report of {' '.join(names)}")

    def fit(session, **_kwargs):  # noqa: ANN001, ANN003
        raise Reached(f"reached fit of {session.path.name}")

    monkeypatch.setattr(labrig.report, "build_report", report)
    monkeypatch.setattr(labrig.report, "fit_session", fit)


def _busy_port() -> socket.socket:
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    return busy


#: How each command shows that it resolved and opened the session: (argv before SESSION, argv after, proof).
COMMANDS = {
    "sessions show": (["sessions", "show"], [], "out:analysed steps have a speed"),
    "sessions check": (["sessions", "check"], [], "out:is intact"),
    "report": (["report"], [], "err:reached report of"),
    "fit": (["fit"], [], "err:reached fit of"),
    "analyze": (["analyze"], ["--method", "nosuch"], "err:--method 'nosuch' is not known"),
    "resume": (["resume"], [], "err:is already complete"),
    "live": (["live"], ["--port", "{busy}"], "err:--port"),
    "export": (["export"], ["--format", "xls"], "err:--format 'xls' is not known"),
}


def _run(name: str, ref: list[str], capsys) -> tuple[int, str]:  # noqa: ANN001
    """Exit code and "stdout || stderr" (whitespace folded) of the command on `ref`."""
    before, after, _ = COMMANDS[name]
    busy = _busy_port()
    try:
        port = str(busy.getsockname()[1])
        code = run([*before, *ref, *(a.replace("{busy}", port) for a in after)])
    finally:
        busy.close()
    captured = capsys.readouterr()
    return code, " ".join(captured.out.split()) + " || " + " ".join(captured.err.split())


@pytest.mark.parametrize("name", list(COMMANDS))
@pytest.mark.parametrize("how", ["folder", "id", "latest"])
def test_every_command_takes_a_folder_an_id_or_latest(recorded, stand_ins, name, how, capsys):
    ref = {"folder": [str(recorded)], "id": [recorded.name, "--sessions-dir", str(recorded.parent)],
           "latest": ["latest", "--sessions-dir", str(recorded.parent)]}[how]
    code, text = _run(name, ref, capsys)
    where, proof = COMMANDS[name][2].split(":", 1)
    out, err = text.split(" || ")
    assert proof in (out if where == "out" else err), (name, how, text)
    assert "does not exist" not in text and "not a labrig session" not in text
    assert code == (0 if where == "out" else 2)


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_missing_path_does_not_exist(tmp_path, stand_ins, name, capsys):
    code, text = _run(name, [str(tmp_path / "nope" / "s")], capsys)
    assert code == 2 and f"{tmp_path / 'nope' / 's'} does not exist" in text and "not a labrig session" not in text


@pytest.mark.parametrize("name", list(COMMANDS))
def test_a_folder_without_a_manifest_is_not_a_session(tmp_path, stand_ins, name, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    code, text = _run(name, [str(empty)], capsys)
    assert code == 2 and f"{empty} is not a labrig session (no session.json)" in text, text


@pytest.mark.parametrize("name", list(COMMANDS))
def test_an_unknown_id_and_a_missing_sessions_dir_are_named(tmp_path, recorded, stand_ins, name, capsys):
    code, text = _run(name, ["nosuch", "--sessions-dir", str(recorded.parent)], capsys)
    assert code == 2 and f"no session 'nosuch': neither a folder here nor a session id under {recorded.parent}" in text
    code, text = _run(name, ["latest", "--sessions-dir", str(tmp_path / "nowhere")], capsys)
    assert code == 2 and f"the sessions folder {tmp_path / 'nowhere'} does not exist" in text


def test_resolver_cases(tmp_path, recorded):
    sessions = recorded.parent
    assert resolve_session(recorded) == recorded
    assert resolve_session(recorded.name, sessions) == sessions / recorded.name
    assert resolve_session("latest", sessions) == resolve_session(None, sessions) == recorded
    newer = sessions.parent / "two" / ("29991231T000000Z_60deg")
    shutil.copytree(recorded, newer)
    assert resolve_session("latest", newer.parent) == newer  # the newest by its id
    file = tmp_path / "file.txt"
    file.write_text("x")
    link = tmp_path / "dangling"
    link.symlink_to(tmp_path / "gone")
    (tmp_path / "empty").mkdir()
    cases = {
        str(file): f"{file} is a file, not a session folder",
        str(link): f"{link} does not exist (a link to a missing folder)",
        str(tmp_path / "a" / "b"): f"{tmp_path / 'a' / 'b'} does not exist",
        "": "the session given is empty",
    }
    for ref, message in cases.items():
        with pytest.raises(SessionError) as caught:
            resolve_session(ref, sessions)
        assert caught.value.problem == message
    with pytest.raises(SessionError, match="no sessions under"):
        resolve_session("latest", tmp_path / "empty")
    with pytest.raises(SessionError, match="is not a folder"):
        resolve_session("latest", file)
    with pytest.raises(SessionError, match=r"\(that folder does not exist\)"):
        resolve_session("someid", tmp_path / "nowhere")


def test_readme_rows_of_session_commands_offer_sessions_dir():
    readme = (Path(__file__).parents[1] / "README.md").read_text()
    rows = [line for line in readme.splitlines() if line.startswith("| `labrig ") and "SESSION" in line.split("|")[1]]
    assert len(rows) >= 8  # resume, sessions show, sessions check, analyze, report, fit, live, export
    for row in rows:
        assert "--sessions-dir" in row, row
