"""The live view in a real headless Chromium, driven by Playwright, during sweeps run with `--live`.

Sim bench: watch the plotted point count grow, answer a reposition prompt from the page, press Stop with the
token: the session is `interrupted` with OUTP OFF read back as 0 in protocol.log, and `resume` completes it.
Real (non-sim) bench: the gain-knob confirmation waits on the page with the output off; a page without the
token cannot answer it; the page with the token does, and the sweep runs to the end.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")
sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (uses Debian's chromium)")

from live_helpers import REAL_PLAN, RealBench, wait_for_live_url  # noqa: E402

from labrig.session.store import Session  # noqa: E402

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
# Near the f_y resonance the sim robot is fast: with --reposition prompt (and the sim bench's virtual clock, so
# the run is the same on a loaded machine) the operator is asked before the 5th step and again before the 6th.
SWEEP = ["run-sweep", "--robot", "60deg", "--bench", "sim", "--start", "33k", "--stop", "37k", "--step", "500",
         "--repeats", "3", "--settle", "0.3s", "--record", "0.7s", "--reposition", "prompt", "--live", "--port", "0"]
PLOTTED = """() => (document.getElementById('plot').data || []).filter(t => t.meta === 'measured')
                    .reduce((n, t) => n + t.x.length, 0)"""


def _chromium() -> str:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file():
            return candidate
    pytest.skip("headless Chromium not found (install Debian's package: apt-get install -y chromium)")


def _labrig(*args: str, out: Path, cwd: Path) -> subprocess.Popen:
    """The CLI as an operator starts it, in its own process; no terminal input (the page must answer)."""
    return subprocess.Popen([str(Path(sys.executable).with_name("labrig")), *args], cwd=cwd,
                            stdin=subprocess.DEVNULL, stdout=out.open("w"), stderr=subprocess.STDOUT)


def _wait_for_url(out: Path, process: subprocess.Popen, timeout_s: float = 240) -> tuple[str, str, Path]:
    url, token = wait_for_live_url(out, process, timeout_s)
    return url, token, Path(re.search(r"session (\S+)", out.read_text())[1])  # printed before the URL


def _last_switch_is_confirmed_off(protocol: str) -> bool:
    sent = [line.split(">> ", 1)[1] for line in protocol.splitlines() if ">> " in line]
    switches = [cmd for cmd in sent if cmd in ("OUTP ON", "OUTP OFF")]
    after = protocol.rsplit(">> OUTP OFF", 1)[-1]
    return bool(switches) and switches[-1] == "OUTP OFF" and re.search(r">> OUTP\?\s*\n.*<< 0", after) is not None


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_live_page_watches_answers_and_stops_a_sim_sweep(tmp_path: Path) -> None:
    browser_path = _chromium()
    out = tmp_path / "run-sweep.out"
    process = _labrig(*SWEEP, "--sessions-dir", str(tmp_path / "sessions"), out=out, cwd=tmp_path)
    try:
        url, token, session_dir = _wait_for_url(out, process)
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=browser_path, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": 412, "height": 1700})  # a phone-sized screen
            page.goto(url + "#token=" + token)
            _watch_answer_and_stop(page, tmp_path)
            browser.close()
        assert process.wait(timeout=60) == 130, out.read_text()[-800:]
    finally:
        if process.poll() is None:
            process.kill()
    session = Session.open(tmp_path / session_dir)
    manifest = session.manifest
    assert manifest.status == "interrupted"
    assert _last_switch_is_confirmed_off((session.path / "protocol.log").read_text())
    assert "generator output OFF confirmed" in out.read_text()
    recorded = len(session.steps())
    assert 0 < recorded < manifest.plan.n_steps

    resumed = subprocess.run([str(Path(sys.executable).with_name("labrig")), "resume", str(session.path)],
                             stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stdout[-800:] + resumed.stderr[-800:]
    assert session.manifest.status == "complete" and len(session.steps()) == manifest.plan.n_steps


def _watch_answer_and_stop(page, tmp_path: Path) -> None:
    page.wait_for_selector("#prompt:not([hidden])", timeout=120_000)  # the run waits for the operator here
    assert "Put the robot back" in page.text_content("#prompt-message")
    first_prompt = page.get_attribute("#prompt", "data-id")
    page.wait_for_function(f"({PLOTTED})() >= 1", timeout=60_000)
    page.screenshot(path=str(tmp_path / "live-view.png"), full_page=True)
    plotted = page.evaluate(PLOTTED)
    done_at_prompt = int(page.text_content("#steps").split()[0])
    page.click("#prompt-answer")

    # The runner goes on after the page's answer: a step more is recorded, analysed and plotted without a reload,
    # and the next reposition prompt arrives.
    page.wait_for_function(f"parseInt(document.getElementById('steps').textContent) > {done_at_prompt}",
                           timeout=60_000)
    page.wait_for_function(f"({PLOTTED})() > {plotted}", timeout=60_000)
    page.wait_for_function(f"document.getElementById('prompt').dataset.id !== {first_prompt!r} && "
                           "!document.getElementById('prompt').hidden", timeout=60_000)
    assert "prompt answered from the live view" in page.text_content("#log")

    page.wait_for_selector("#control:not([hidden])")
    page.click("#stop")
    page.wait_for_function("document.getElementById('status').textContent.startsWith('interrupted')",
                           timeout=60_000)
    assert "Stop on the live view" in page.text_content("#status")
    assert page.text_content("#output") == "off"
    assert "output OFF confirmed by read-back" in page.text_content("#log")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_gain_confirmation_answered_on_the_page_of_a_real_bench_sweep(tmp_path: Path) -> None:
    browser_path = _chromium()
    bench = RealBench(tmp_path)
    out = tmp_path / "run-sweep.out"
    process = bench.start("run-sweep", "--robot", "60deg", "--bench", str(bench.bench), *REAL_PLAN, "--live",
                          "--port", "0", "--sessions-dir", str(tmp_path / "sessions"), out=out)
    try:
        url, token, session_dir = _wait_for_url(out, process)
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=browser_path, args=CHROMIUM_FLAGS)
            _tokenless_page_cannot_confirm(browser.new_page(viewport={"width": 412, "height": 1200}), url, bench)
            page = browser.new_page(viewport={"width": 412, "height": 1200})
            page.goto(url + "#token=" + token)
            page.wait_for_selector("#prompt-choices button[data-answer='yes']", timeout=60_000)
            assert "20 V/V" in page.text_content("#prompt-details") and not bench.generator.output_on()
            assert page.text_content("#output") == "off"
            page.screenshot(path=str(tmp_path / "live-gain-prompt.png"), full_page=True)
            assert page.evaluate("document.documentElement.scrollWidth") <= 412  # no sideways scrolling on a phone
            page.click("#prompt-choices button[data-answer='yes']")
            page.wait_for_function("document.getElementById('status').textContent.startsWith('complete')",
                                   timeout=180_000)
            assert page.text_content("#steps") == "2 of 2" and page.is_hidden("#prompt")
            assert "prompt answered from the live view" in page.text_content("#log")
            browser.close()
        assert process.wait(timeout=60) == 0, out.read_text()[-800:]
    finally:
        if process.poll() is None:
            process.kill()
        bench.close()
    session = Session.open(tmp_path / session_dir)
    assert session.manifest.status == "complete" and len(session.steps()) == 2
    assert "answered on the live view" in out.read_text()


def _tokenless_page_cannot_confirm(page, url: str, bench: RealBench) -> None:
    """A page opened without the token (a colleague's) shows the question and what it asks, but its yes is
    refused and the run keeps waiting with the output off."""
    page.goto(url)
    page.wait_for_selector("#prompt:not([hidden])", timeout=120_000)
    assert "Is the gain set as stated?" in page.text_content("#prompt-message")
    details = page.text_content("#prompt-details")
    assert all(fact in details for fact in ("20 V/V", "75 V peak (generator 7.5 Vpp)", "100 V peak at the PZT"))
    page.click("#prompt-choices button[data-answer='yes']")
    page.wait_for_function("document.getElementById('prompt-error').textContent.includes('token')")
    time.sleep(1.0)  # a refused answer must not start the sweep
    assert page.is_visible("#prompt") and "0 of 2" == page.text_content("#steps")
    assert not bench.generator.output_on()
    page.close()
