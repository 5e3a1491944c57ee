"""The gain-knob confirmation with `--live` on a real (non-sim) bench: a 33220A emulator in another process reached
over pyvisa-py and a folder camera. The question waits on the page and at the terminal with the generator's output
off; no from the page ends the run with OFF confirmed and nothing switched on; `resume --live` asks again and the
terminal's yes wins over the page."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")

from live_helpers import REAL_PLAN, RealBench, get, open_prompt, post, strict_json, wait_for_live_url  # noqa: E402

from labrig.live.app import create_app  # noqa: E402
from labrig.live.folder import SessionFolder  # noqa: E402
from labrig.live.server import LiveServer, bind  # noqa: E402
from labrig.session.store import Session  # noqa: E402


@pytest.fixture
def bench(tmp_path):
    rig = RealBench(tmp_path)
    yield rig
    rig.close()


def _sweep_with_live(tmp_path: Path, bench: RealBench) -> tuple[subprocess.Popen, Path, str, str]:
    """`run-sweep --live` on the bench, without --yes: the process, its output file, the page's URL and token."""
    out = tmp_path / "run-sweep.out"
    sweep = bench.start("run-sweep", "--robot", "60deg", "--bench", str(bench.bench), *REAL_PLAN, "--live",
                        "--port", "0", "--sessions-dir", str(tmp_path / "sessions"), out=out)
    return (sweep, out, *wait_for_live_url(out, sweep))


def _session(sessions: Path) -> Session:
    return Session.open(next(sessions.iterdir()))


def _checks_gain_with_output_off(bench: RealBench, url: str, prompt: dict, session: Session) -> None:
    assert strict_json(get(url + "api/state")[1].decode())["output_on"] is False  # not "unknown"
    assert "gain knob is at 20 V/V" in prompt["message"] and "7.5 Vpp" in prompt["message"]
    assert prompt["details"] == {"amplifier gain knob": "20 V/V", "PZT drive": "75 V peak (generator 7.5 Vpp)",
                                 "limit": "100 V peak at the PZT (safety.max_pzt_volts; generator capped at 10 Vpp)"}
    assert set(prompt["choices"]) == {"yes", "no"}
    assert not bench.generator.output_on()
    assert ">> OUTP ON" not in (session.path / "protocol.log").read_text()  # bench open, output never switched on
    assert ">> OUTP OFF" in (session.path / "protocol.log").read_text()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_gain_declined_on_the_page_then_confirmed_at_the_terminal_on_resume(tmp_path: Path, bench) -> None:
    sweep, out, url, token = _sweep_with_live(tmp_path, bench)
    prompt = open_prompt(url)
    session = _session(tmp_path / "sessions")
    _checks_gain_with_output_off(bench, url, prompt, session)
    assert post(url + "api/prompt", {"id": prompt["id"], "answer": "yes"})[0] == 403  # no token
    with LiveServer(create_app(SessionFolder(session.path)), bind("127.0.0.1", 0)) as read_only:  # labrig live
        seen = open_prompt(read_only.url, 30)
        assert seen["id"] == prompt["id"] and seen["choices"] == prompt["choices"]
        assert strict_json(get(read_only.url + "api/state")[1].decode())["output_on"] is False
        assert post(read_only.url + "api/prompt", {"id": prompt["id"], "answer": "yes"}, token)[0] == 403
    status, reply = post(url + "api/prompt", {"id": prompt["id"], "answer": "maybe"}, token)
    assert status == 422 and "yes, no" in reply["error"]
    assert post(url + "api/prompt", {"id": prompt["id"], "answer": "no"}, token) == (200, {"answered": True})

    assert sweep.wait(timeout=60) == 2
    text = out.read_text()
    assert "error: the amplifier's gain was not confirmed (answered on the live view)" in text
    assert text.rstrip().endswith("generator output OFF confirmed") and "Traceback" not in text
    manifest = session.manifest
    assert manifest.status == "interrupted" and "gain was not confirmed" in manifest.status_detail
    assert session.steps() == [] and ">> OUTP ON" not in (session.path / "protocol.log").read_text()
    assert not bench.generator.output_on()

    resumed_out = tmp_path / "resume.out"
    resumed = bench.start("resume", str(session.path), "--live", "--port", "0", out=resumed_out,
                          stdin=subprocess.PIPE)
    try:
        url, token = wait_for_live_url(resumed_out, resumed)
        prompt = open_prompt(url)
        _checks_gain_with_output_off(bench, url, prompt, session)
        resumed.stdin.write("y\n")  # the operator answers at the terminal first
        resumed.stdin.flush()
        assert resumed.wait(timeout=240) == 0, resumed_out.read_text()[-1500:]
    finally:
        if resumed.poll() is None:
            resumed.kill()
    text = resumed_out.read_text()
    assert "complete: 2 steps recorded" in text and "generator output OFF confirmed" in text
    assert session.manifest.status == "complete" and len(session.steps()) == 2
    log = (session.path / "events.jsonl").read_text()
    assert '"source":"terminal"' in log and '"source":"live view"' in log  # first run: the page; resume: terminal


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_stop_while_the_gain_question_waits_interrupts_like_ctrl_c(tmp_path: Path, bench) -> None:
    sweep, out, url, token = _sweep_with_live(tmp_path, bench)
    open_prompt(url)
    assert post(url + "api/stop", {}, token) == (200, {"stopping": True})
    assert sweep.wait(timeout=60) == 130
    text = out.read_text()
    assert "interrupted (Stop on the live view)" in text and text.rstrip().endswith("generator output OFF confirmed")
    session = _session(tmp_path / "sessions")
    assert (session.manifest.status, session.manifest.status_detail) == ("interrupted", "Stop on the live view")
    assert ">> OUTP ON" not in (session.path / "protocol.log").read_text() and "Traceback" not in text
