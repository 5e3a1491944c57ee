"""The read-only live view (`labrig live SESSION`): state from the folder alone, updates, refusal of control."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("live_readonly")

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")

from live_helpers import EventReader, finished_sim_session, get, post, strict_json  # noqa: E402

from labrig.cli.main import run as cli  # noqa: E402
from labrig.events import Prompt, encode  # noqa: E402
from labrig.live.app import create_app  # noqa: E402
from labrig.live.folder import SessionFolder  # noqa: E402
from labrig.live.server import LiveServer, bind  # noqa: E402


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return finished_sim_session(tmp_path_factory.mktemp("live-ro"))


@pytest.fixture
def served(finished):
    with LiveServer(create_app(SessionFolder(finished.path)), bind("127.0.0.1", 0)) as server:
        yield server


def test_state_has_the_documented_fields_and_strict_json(served, finished) -> None:
    status, body, kind = get(served.url + "api/state")
    assert status == 200 and kind.startswith("application/json")
    state = strict_json(body.decode())
    for key in ("session", "status", "done", "total", "freq_hz", "output_on", "points"):
        assert key in state
    assert state["session"] == finished.manifest.session_id and state["status"] == "complete"
    assert state["done"] == state["total"] == finished.manifest.plan.n_steps
    assert state["mode"] == "read-only" and state["output_on"] is False  # OFF confirmed after the last step
    assert len(state["points"]) == state["total"]
    measured = {row.step_id: row for row in finished.speeds().itertuples()}
    for point in state["points"]:
        assert set(point) >= {"run", "freq_hz", "speed_mm_s", "speed_se_mm_s"}
        assert math.isclose(point["speed_mm_s"], measured[point["step_id"]].speed_mm_s, rel_tol=1e-9)
    assert len(state["model"]["freq_hz"]) > 10 and state["regions"]
    assert any("output OFF confirmed" in entry["message"] for entry in state["log"])


@pytest.mark.parametrize("nan", ['"NaN"', "NaN"])  # as the worker writes it now, and as older files have it
def test_nan_speeds_become_null(served, finished, nan) -> None:
    """A lost step's NaN speed reaches the page as null, never NaN."""
    summary_file = next((finished.path / "tracks").glob("*.json"))
    original = summary_file.read_text()
    try:
        summary_file.write_text(original.replace('"speed_mm_s": ', f'"speed_mm_s": {nan}, "was": ', 1))
        state = strict_json(get(served.url + "api/state")[1].decode())
        lost = [p for p in state["points"] if p["step_id"] == summary_file.stem]
        assert lost and lost[0]["speed_mm_s"] is None
    finally:
        summary_file.write_text(original)


def test_read_only_view_follows_the_event_log(served, finished) -> None:
    """A prompt appended to events.jsonl (by the process running the sweep) shows, but cannot be answered here."""
    events = finished.path / "events.jsonl"
    original = events.read_bytes()
    state = strict_json(get(served.url + "api/state")[1].decode())
    assert any(e["message"].startswith("run ended: complete") for e in state["log"]) and state["output_on"] is False
    try:
        prompt = Prompt(message="Put the robot back, then press Enter... ", session=finished.path.name)
        with events.open("a") as handle:
            handle.write(encode(prompt) + "\n" + encode(prompt)[:20])  # the second line is still being written
        state = strict_json(get(served.url + "api/state")[1].decode())
        assert state["prompt"] == {"id": prompt.prompt_id, "message": prompt.message, "choices": {}, "details": {}}
        status, reply = post(served.url + "api/prompt", {"id": prompt.prompt_id, "token": "x"})
        assert status == 403 and "read-only" in reply["error"]
    finally:
        events.write_bytes(original)


def test_read_only_view_refuses_stop_and_prompts(served) -> None:
    for body, token in (({}, None), ({"token": "guess"}, "guess")):
        status, reply = post(served.url + "api/stop", body, token)
        assert status == 403 and "read-only" in reply["error"]
        status, reply = post(served.url + "api/prompt", {"id": "p1", **body}, token)
        assert status == 403 and "read-only" in reply["error"]
    state = strict_json(get(served.url + "api/state")[1].decode())
    assert state["stop_requested"] is False and state["status"] == "complete"


def test_events_stream_a_change_within_a_second(served, finished) -> None:
    reader = EventReader(served.url + "api/events")
    try:
        first = reader.next_state()
        assert first["status"] == "complete"
        changed_at = time.monotonic()
        finished.set_status("interrupted", "test")
        update = reader.next_state()
        assert update["status"] == "interrupted" and time.monotonic() - changed_at < 1.0
    finally:
        reader.close()
        finished.set_status("complete")


def test_page_frame_and_offline_assets(served, finished) -> None:
    status, page, kind = get(served.url)
    assert status == 200 and kind.startswith("text/html")
    html = page.decode()
    assert "/static/plotly.min.js" in html and "http" not in html.split("<body>", 1)[0].replace('"/static', "")
    status, js, _ = get(served.url + "static/plotly.min.js")
    assert status == 200 and len(js) > 1_000_000 and b"Plotly" in js[:5000] + js[-5000:]
    assert get(served.url + "static/live.js")[0] == 200 and get(served.url + "static/live.css")[0] == 200
    step = finished.steps()[-1].step_id
    status, jpeg, kind = get(served.url + f"api/frame/{step}.jpg")
    assert status == 200 and kind == "image/jpeg" and jpeg[:2] == b"\xff\xd8"
    assert get(served.url + "api/frame/r09_0000001Hz.jpg")[0] == 404


def test_cli_serves_a_session_and_names_bad_input(finished, tmp_path: Path, capsys) -> None:
    assert cli(["live", str(tmp_path)]) == 2
    assert "is not a labrig session" in capsys.readouterr().err
    busy = bind("127.0.0.1", 0)
    try:
        assert cli(["live", str(finished.path), "--port", str(busy.getsockname()[1])]) == 2
        assert "--port" in capsys.readouterr().err
    finally:
        busy.close()
    assert cli(["live", str(finished.path), "--port", "70000"]) == 2


def test_cli_live_process_serves_until_interrupted(finished) -> None:
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    process = subprocess.Popen([str(Path(sys.executable).with_name("labrig")), "live", str(finished.path), "--port",
                                str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = process.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line and "read-only" in line
        state = strict_json(get(f"http://127.0.0.1:{port}/api/state")[1].decode())
        assert state["session"] == finished.manifest.session_id
    finally:
        process.send_signal(2)
        process.wait(timeout=20)
    assert process.returncode == 0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_read_only_view_follows_a_sweep_another_process_runs(tmp_path: Path) -> None:
    """`labrig live` on the folder of a sweep run by another process (no --live): the prompt it waits at shows,
    the page cannot answer it, the terminal does, and the view follows the run to its end."""
    labrig = str(Path(sys.executable).with_name("labrig"))
    sweep = subprocess.Popen([labrig, "run-sweep", "--robot", "60deg", "--bench", "sim", "--start", "33k",
                              "--stop", "35k", "--step", "500", "--repeats", "1", "--settle", "0.3s", "--record",
                              "0.7s", "--reposition", "prompt", "--sessions-dir", str(tmp_path)],
                             stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, text=True)
    try:
        session_dir = _wait(lambda: next(iter(tmp_path.glob("*/events.jsonl")), None), 300).parent
        with LiveServer(create_app(SessionFolder(session_dir)), bind("127.0.0.1", 0)) as server:
            def state() -> dict:
                return strict_json(get(server.url + "api/state")[1].decode())

            waiting = _wait(lambda: state() if state()["prompt"] else None, 120)
            assert waiting["status"] == "running" and waiting["mode"] == "read-only" and 0 < waiting["done"] < 5
            assert "Put the robot back" in waiting["prompt"]["message"] and waiting["output_on"] is False
            assert post(server.url + "api/prompt", {"id": waiting["prompt"]["id"]}, "x")[0] == 403
            sweep.stdin.write("\n")  # the operator presses Enter in the other terminal
            sweep.stdin.flush()
            final = _wait(lambda: state() if state()["status"] == "complete" else None, 120)
        assert final["done"] == final["total"] == 5 and final["prompt"] is None
        assert "prompt answered from the terminal" in [entry["message"] for entry in final["log"]]
    finally:
        sweep.stdin.close()
        sweep.wait(timeout=60)


def _wait(probe, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = probe()
        if found:
            return found
        time.sleep(0.2)
    pytest.fail(f"not reached within {timeout_s} s")
