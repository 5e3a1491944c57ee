"""Issue 28 item 3: the one reader of session files (labrig/session/untrusted.py) against FIFOs, sparse files,
huge lines and links at any depth. Every hostile file is made here, in a temporary folder."""

from __future__ import annotations

import json
import os
import shutil
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from live_helpers import finished_sim_session

from labrig.cli.main import run
from labrig.errors import UnsafePath
from labrig.session import Session, untrusted
from labrig.session.check import check_session

#: A FIFO open or read that blocks would hang; every refusal must come well within this.
QUICK_S = 1.0  # the refusals take ~0.03 s here (checked before anything is read)


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    return finished_sim_session(tmp_path_factory.mktemp("untrusted")).path


@pytest.fixture
def copy(finished: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "sessions" / finished.name
    shutil.copytree(finished, folder, symlinks=True)
    (tmp_path / "outside").mkdir()
    return folder


def _one_line(text: str) -> str:
    text = text.strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1, text
    return text


def _timed(argv: list[str]) -> tuple[int, float]:
    """Run the CLI in a thread, so a hang fails the test instead of blocking it."""
    result: list[int] = []
    started = time.monotonic()
    thread = threading.Thread(target=lambda: result.append(run(argv)), daemon=True)
    thread.start()
    thread.join(30)
    assert not thread.is_alive(), f"{argv} hung on a FIFO"
    return result[0], time.monotonic() - started


def _fifo(path: Path) -> None:
    path.unlink(missing_ok=True)
    os.mkfifo(path)


# ---- FIFOs ---------------------------------------------------------------------------------------------------

def test_a_fifo_journal_is_refused_by_show_list_and_check(copy, capsys):
    run(["sessions", "show", str(copy)])  # warm the imports, so the timings below are the refusal alone
    capsys.readouterr()
    _fifo(copy / "steps.jsonl")
    code, took = _timed(["sessions", "show", str(copy)])
    err = _one_line(capsys.readouterr().err)
    assert code == 2 and took < QUICK_S and "FIFO" in err and "steps.jsonl" in err, (took, err)
    code, took = _timed(["sessions", "list", "--sessions-dir", str(copy.parent)])
    out = capsys.readouterr().out
    assert code == 0 and took < QUICK_S and "FIFO" in out, (took, out)
    code, took = _timed(["sessions", "check", str(copy)])
    captured = capsys.readouterr()
    assert code in (1, 2) and took < QUICK_S and "FIFO" in captured.out + captured.err, (took, captured)


@pytest.mark.parametrize("victim", ["video", "track"])
def test_a_fifo_video_or_track_does_not_hang_check(copy, capsys, victim):
    record = Session(copy).steps()[0]
    target = copy / record.video if victim == "video" else copy / "tracks" / f"{record.step_id}.json"
    _fifo(target)
    code, took = _timed(["sessions", "check", str(copy)])
    captured = capsys.readouterr()
    assert took < QUICK_S and "Traceback" not in captured.err, (took, captured)
    assert code == 2 and (record.video if victim == "video" else f"tracks/{record.step_id}.json") in captured.out


def test_the_reader_refuses_fifos_devices_and_folders(tmp_path):
    _fifo(tmp_path / "pipe")
    for path, kind in ((tmp_path / "pipe", "FIFO"), (Path("/dev/null"), "device"), (tmp_path, "folder")):
        started = time.monotonic()
        with pytest.raises(UnsafePath, match=kind):
            untrusted.read_bytes(path, max_bytes=100)
        assert time.monotonic() - started < QUICK_S


# ---- sparse and oversized files --------------------------------------------------------------------------------

def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 1e6


def test_a_sparse_40_gb_manifest_is_refused_quickly_without_memory(copy, capsys):
    run(["sessions", "show", str(copy)])
    capsys.readouterr()
    with open(copy / "session.json", "r+b") as handle:
        handle.truncate(40 * 1024**3)  # no disk used: a hole
    before = _rss_mb()
    for argv in (["sessions", "show", str(copy)], ["resume", str(copy)], ["sessions", "check", str(copy)]):
        code, took = _timed(argv)
        captured = capsys.readouterr()
        assert code in (1, 2) and took < QUICK_S, (argv, took)
        assert "Traceback" not in captured.err and "40.0 GB" in captured.out + captured.err, captured
    assert _rss_mb() - before < 200


def test_a_sparse_journal_and_track_summary_are_refused(copy, capsys):
    step = Session(copy).steps()[0].step_id
    with open(copy / "tracks" / f"{step}.json", "r+b") as handle:
        handle.truncate(8 * 1024**3)
    assert step not in Session(copy).step_summaries(copy)  # too large to be a summary: counted as not analysed
    with open(copy / "steps.jsonl", "ab") as handle:
        handle.truncate(40 * 1024**3)
    code, took = _timed(["sessions", "show", str(copy)])
    assert code == 2 and took < QUICK_S and "40.0 GB" in _one_line(capsys.readouterr().err)


def test_a_huge_journal_line_is_never_held_in_memory(copy, capsys):
    with open(copy / "steps.jsonl", "ab") as handle:
        handle.write(b'{"step_id": "r01_0033000Hz", "x": "' + b"A" * (300 * 1024**2) + b'"}\n')
    before = _rss_mb()
    code, _ = _timed(["sessions", "show", str(copy)])
    err = _one_line(capsys.readouterr().err)
    assert code == 2 and "line 4" in err and "bytes long" in err, err
    findings = check_session(copy, repair=True)
    assert any("line 4" in f.where and f.repaired for f in findings)
    assert _rss_mb() - before < 250  # the line is 300 MB; it is skipped in 1 MB pieces
    kept = [p for p in copy.iterdir() if p.name.startswith("steps.jsonl.before-repair-")]
    assert len(kept) == 1 and kept[0].stat().st_size > 300 * 1024**2  # the raw bytes are kept aside, not deleted
    assert run(["sessions", "show", str(copy)]) == 0


def test_a_sparse_video_is_refused_before_decoding(copy, capsys):
    record = Session(copy).steps()[0]
    video = copy / record.video
    with open(video, "r+b") as handle:
        handle.truncate(20 * 1024**3)
    started = time.monotonic()
    with pytest.raises(UnsafePath, match="sparse"):
        Session.open(copy).video_path(record)
    assert time.monotonic() - started < QUICK_S  # refused by its holes, before a byte is decoded
    started = time.monotonic()
    assert run(["analyze", str(copy), "--name", "again"]) == 2
    assert time.monotonic() - started < 30 and "sparse" in _one_line(capsys.readouterr().err)


def test_an_mraw_longer_than_its_header_declares_is_refused(tmp_path):
    (tmp_path / "videos").mkdir()
    header = tmp_path / "videos" / "r01_0033000Hz.a1.cih"
    header.write_text("#Camera Information Header\nRecord Rate(fps) : 500\nTotal Frame : 2\nImage Width : 8\n"
                      "Image Height : 8\nColor Bit : 8\nFile Format : MRaw\nEffectiveBit Depth : 8\n")
    (tmp_path / "videos" / "r01_0033000Hz.a1.mraw").write_bytes(bytes(2 * 64))
    untrusted.check_video(tmp_path, header)  # as declared: fine
    (tmp_path / "videos" / "r01_0033000Hz.a1.mraw").write_bytes(bytes(3 * 64))
    with pytest.raises(UnsafePath, match="more than the 128 bytes its header"):
        untrusted.check_video(tmp_path, header)


# ---- links at every depth --------------------------------------------------------------------------------------

def _frames_video(copy: Path, outside: Path) -> tuple[str, Path]:
    """The last step's journaled video replaced by an image folder whose only frame links to a private image."""
    private = outside / "private.png"
    secret = np.full((48, 64), 123, np.uint8)
    secret[10:20, 10:20] = 7
    cv2.imwrite(str(private), secret)
    journal = copy / "steps.jsonl"
    lines = journal.read_text().splitlines()
    record = json.loads(lines[-1])
    frames = copy / "videos" / f"{record['step_id']}.a1.frames"
    frames.mkdir()
    (frames / "0001.png").symlink_to(private)
    (frames / "r.cih").write_text("Record Rate(fps) : 60\n")
    record["video"] = f"videos/{frames.name}"
    journal.write_text("\n".join(lines[:-1] + [json.dumps(record)]) + "\n")
    return record["step_id"], private


def _audit_opens(target: Path) -> list[str]:
    """Python-level opens of `target` from now on (the hook stays installed; it only records this path)."""
    opened: list[str] = []
    wanted = os.fsencode(target)

    def hook(event: str, args: tuple) -> None:
        if event == "open" and args and isinstance(args[0], str | bytes | os.PathLike):
            if os.fsencode(args[0]) == wanted:
                opened.append(event)
    sys.addaudithook(hook)
    return opened


def test_a_nested_link_in_a_frames_folder_is_never_served(copy, tmp_path):
    pytest.importorskip("uvicorn")
    from live_helpers import get

    from labrig.live.app import create_app
    from labrig.live.folder import SessionFolder
    from labrig.live.server import LiveServer, bind

    step_id, private = _frames_video(copy, tmp_path / "outside")
    opened = _audit_opens(private)
    with LiveServer(create_app(SessionFolder(copy)), bind("127.0.0.1", 0)) as server:
        status, body, _ = get(server.url + f"api/frame/{step_id}.jpg")
    assert status == 404 and b"symbolic link" in body, body
    assert opened == []


def test_a_nested_link_is_refused_by_analyze_check_and_the_hash(copy, tmp_path, capsys):
    from labrig.integrity import check_record

    step_id, private = _frames_video(copy, tmp_path / "outside")
    opened = _audit_opens(private)
    record = next(r for r in Session(copy).steps() if r.step_id == step_id)
    assert "symbolic link" in (check_record(copy, record) or "")
    assert run(["analyze", str(copy), "--name", "again"]) == 2
    assert "symbolic link" in _one_line(capsys.readouterr().err)
    assert any("symbolic link" in f.problem for f in check_session(copy))
    assert opened == [] and not (copy / "analyses" / "again" / "tracks" / f"{step_id}.json").exists()


def test_the_link_rule_holds_at_every_depth(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "outside.txt").write_text("private")
    (tmp_path / "a" / "b" / "c").symlink_to(tmp_path / "outside.txt")
    with pytest.raises(UnsafePath, match="symbolic link"):
        untrusted.read_bytes(tmp_path / "a" / "b" / "c", max_bytes=100, root=tmp_path)
    (tmp_path / "real").mkdir()
    (tmp_path / "linked").symlink_to(tmp_path / "real")
    (tmp_path / "real" / "f").write_text("x")
    with pytest.raises(UnsafePath, match="symbolic link"):
        untrusted.read_bytes(tmp_path / "linked" / "f", max_bytes=100, root=tmp_path)
    with pytest.raises(UnsafePath, match="symbolic link"):
        untrusted.tree_files(tmp_path / "a", root=tmp_path)


def test_read_lines_streams_and_marks_overlong_lines(tmp_path):
    path = tmp_path / "lines"
    path.write_bytes(b"one\n" + b"x" * 5000 + b"\nthree\nfour")
    lines = list(untrusted.read_lines(path, max_line_bytes=100))
    assert [(line.number, line.text, line.terminated) for line in lines] == [
        (1, "one", True), (2, None, True), (3, "three", True), (4, "four", False)]
    assert lines[1].length == 5000


# ---- item 4: terminal escapes from files are never printed raw -------------------------------------------------

ESCAPES = ["\x1b[2J", "\x1b]0;owned\x07", "\x1b]8;;http://evil.example\x1b\\link\x1b]8;;\x1b\\", "\x9b31m",
           "\u202eevil"]


def test_escapes_from_a_session_are_never_printed_raw(copy, capsys):
    from labrig.cli.common import console, err_console

    manifest = json.loads((copy / "session.json").read_text())
    manifest["robot_name"] = "bot" + "".join(ESCAPES)
    manifest["status_detail"] = "detail" + "".join(ESCAPES)
    manifest["instruments"] = {"generator" + ESCAPES[0]: "AGILENT" + ESCAPES[1]}
    for name in ("session.json", "session.json.bak"):
        (copy / name).write_text(json.dumps(manifest))
    odd = copy.parent / ("odd" + ESCAPES[0] + "name")
    shutil.copytree(copy, odd)
    (odd / "speeds.csv").write_text("not,a\n\x1b[2J\n")  # damaged: its problem is printed by check
    for stream in (console, err_console):
        stream.force_terminal = True  # as on a real terminal, where rich would pass them through
    try:
        outputs = []
        for argv in (["sessions", "show", str(copy)], ["sessions", "list", "--sessions-dir", str(copy.parent)],
                     ["sessions", "check", str(copy)], ["sessions", "check", str(odd)],
                     ["sessions", "show", str(copy.parent / ("nothing" + ESCAPES[1]))]):
            run(argv)
            captured = capsys.readouterr()
            outputs.append(captured.out + captured.err)
    finally:
        for stream in (console, err_console):
            stream.force_terminal = None
    everything = "".join(outputs)
    for escape in ESCAPES:
        assert escape not in everything
    assert not {c for c in everything if c in "\x07\x9b\u202e"} and "\x1b]" not in everything  # no BEL, CSI, OSC
    assert "\\x1b[2J" in outputs[0] and "bot" in outputs[0] and "\\x1b]0;owned\\x07" in outputs[0]
    assert "\\x1b[2J" in outputs[1]  # the odd folder's name, shown escaped


def test_printable_escapes_every_control_character():
    from labrig.terminal_text import printable, shown

    assert printable("a\x1b[2Jb\x07\x9b\u202e\n") == "a\\x1b[2Jb\\x07\\x9b\\u202e\\x0a"
    assert shown("[red]x\x1b") == "\\[red]x\\x1b"
    assert printable("µm/s — 30 kHz") == "µm/s — 30 kHz"


# ---- item 5: one-line errors, not tracebacks ---------------------------------------------------------------------

def test_a_deeply_nested_journal_line_is_one_line(copy, capsys):
    with open(copy / "steps.jsonl", "a") as handle:
        handle.write('{"void": ' + "[" * 100_000 + "]" * 100_000 + ', "attempt": 1}\n')
        handle.write('{"step_id": ' + "[" * 100_000 + "]" * 100_000 + "}\n")
    for argv in (["sessions", "check", str(copy)], ["sessions", "show", str(copy)],
                 ["sessions", "check", str(copy), "--repair"]):
        code = run(argv)
        captured = capsys.readouterr()
        assert code in (0, 2) and "Traceback" not in captured.err and "RecursionError" not in captured.err, argv
    assert run(["sessions", "check", str(copy)]) == 0, capsys.readouterr()


@pytest.mark.parametrize("name", ["steps.quarantine.jsonl", "speeds.csv", "session.json.bak"])
def test_a_folder_where_check_repair_writes_is_one_line(copy, capsys, name):
    with open(copy / "steps.jsonl", "a") as handle:
        handle.write("garbage line\n")
    (copy / "speeds.csv").unlink()
    (copy / name).unlink(missing_ok=True)
    (copy / name).mkdir()
    code = run(["sessions", "check", str(copy), "--repair"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error:") and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and name in err, err
