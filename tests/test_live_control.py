"""The in-process live view against a fake runner: bench state from the hooks, prompts raced between the terminal
and the page (first answer wins), Stop behind the token, and the protocol log's OFF verdict."""

from __future__ import annotations

import logging
import threading
import time

import pytest

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")

from labrig.live.app import create_app  # noqa: E402
from labrig.live.feed import FeedLogHandler, LiveFeed  # noqa: E402
from labrig.live.folder import SessionFolder, output_from_protocol  # noqa: E402
from labrig.live.link import live_hooks, stop_like_ctrl_c  # noqa: E402
from labrig.live.server import LiveServer, bind  # noqa: E402
from labrig.runner import RunnerHooks, StepEvent  # noqa: E402
from live_helpers import TINY_PLAN, finished_sim_session, get, post, strict_json  # noqa: E402

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return finished_sim_session(tmp_path_factory.mktemp("live-ctl"))


@pytest.fixture
def live(finished):
    stops: list[float] = []
    feed = LiveFeed(on_stop=lambda: stops.append(time.monotonic()))
    app = create_app(SessionFolder(finished.path, with_log=False), feed, TOKEN)
    with LiveServer(app, bind("127.0.0.1", 0)) as server:
        yield server, feed, stops


def _state(server) -> dict:
    return strict_json(get(server.url + "api/state")[1].decode())


def test_stop_needs_the_token_and_fires_once(live) -> None:
    server, feed, stops = live
    assert post(server.url + "api/stop", {})[0] == 403
    status, reply = post(server.url + "api/stop", {}, token="wrong")
    assert status == 403 and "token" in reply["error"] and not stops
    assert post(server.url + "api/stop", {}, token=TOKEN) == (200, {"stopping": True})
    assert post(server.url + "api/stop", {"token": TOKEN}) == (200, {"stopping": False})
    assert len(stops) == 1 and _state(server)["stop_requested"] is True
    assert any("Stop pressed" in entry["message"] for entry in _state(server)["log"])


def _prompt_in_runner_thread(hooks: RunnerHooks) -> threading.Thread:
    thread = threading.Thread(target=hooks.prompt, args=("Put the robot back, then press Enter... ",), daemon=True)
    thread.start()
    return thread


def _open_prompt(server) -> dict:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        prompt = _state(server)["prompt"]
        if prompt:
            return prompt
        time.sleep(0.05)
    pytest.fail("the prompt never reached the page state")


def test_prompt_answered_from_the_page_while_the_terminal_waits(live) -> None:
    server, feed, _ = live
    terminal = threading.Event()
    hooks = live_hooks(RunnerHooks(prompt=lambda message: terminal.wait()), feed)
    runner = _prompt_in_runner_thread(hooks)
    prompt = _open_prompt(server)
    assert "Put the robot back" in prompt["message"]
    assert post(server.url + "api/prompt", {"id": prompt["id"]})[0] == 403  # no token
    assert post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN) == (200, {"answered": True})
    runner.join(timeout=5)
    assert not runner.is_alive() and _state(server)["prompt"] is None
    status, reply = post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN)
    assert status == 409 and "no longer open" in reply["error"]
    assert any("answered from the live view" in entry["message"] for entry in _state(server)["log"])
    terminal.set()


def test_prompt_answered_at_the_terminal_closes_it_on_the_page(live) -> None:
    server, feed, _ = live
    enter = threading.Event()
    hooks = live_hooks(RunnerHooks(prompt=lambda message: enter.wait()), feed)
    runner = _prompt_in_runner_thread(hooks)
    prompt = _open_prompt(server)
    enter.set()  # the operator presses Enter
    runner.join(timeout=5)
    assert not runner.is_alive()
    assert post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN)[0] == 409
    assert any("answered from the terminal" in entry["message"] for entry in _state(server)["log"])


def test_terminal_without_input_leaves_the_page_to_answer(live) -> None:
    server, feed, _ = live

    def no_stdin(message: str) -> None:
        raise EOFError

    runner = _prompt_in_runner_thread(live_hooks(RunnerHooks(prompt=no_stdin), feed))
    prompt = _open_prompt(server)
    assert runner.is_alive()  # EOF at the terminal is not an answer
    assert post(server.url + "api/prompt", {"id": prompt["id"], "token": TOKEN})[0] == 200
    runner.join(timeout=5)
    assert any("terminal has no input" in entry["message"] for entry in _state(server)["log"])


def test_bench_state_follows_the_runner_phases(live) -> None:
    server, feed, _ = live
    seen: list[str] = []
    hooks = live_hooks(RunnerHooks(phase=lambda name, step: seen.append(name)), feed)
    step = TINY_PLAN.steps()[1]
    hooks.phase("configure", step)
    state = _state(server)
    assert (state["freq_hz"], state["pzt_volts"], state["mode"]) == (step.freq_hz, step.volts, "live")
    hooks.phase("output_on", step)
    hooks.phase("settle", step)
    assert _state(server)["output_on"] is True
    hooks.phase("persist", step)
    assert _state(server)["output_on"] is False
    hooks.on_step(StepEvent(step, 2, TINY_PLAN.n_steps))
    hooks.on_analysis(step.step_id, {"speed_mm_s": 1.0, "warnings": ["dot near the edge"], "lost_reason": None})
    assert seen == ["configure", "output_on", "settle", "persist"]
    assert any("dot near the edge" in entry["message"] for entry in _state(server)["log"])


def test_application_warnings_reach_the_event_log(live) -> None:
    server, feed, _ = live
    handler = FeedLogHandler(feed)
    logger = logging.getLogger("labrig.live.test")
    logger.addHandler(handler)
    try:
        logger.warning("drive-on time limit of %g s reached", 30)
        logger.info("not shown")
    finally:
        logger.removeHandler(handler)
    messages = [entry["message"] for entry in _state(server)["log"]]
    assert "drive-on time limit of 30 s reached" in messages and "not shown" not in messages


def test_stop_like_ctrl_c_raises_keyboard_interrupt_in_the_main_thread() -> None:
    threading.Timer(0.2, stop_like_ctrl_c).start()
    with pytest.raises(KeyboardInterrupt):
        time.sleep(5)


def test_output_verdict_from_the_protocol_log(finished) -> None:
    line = "2026-01-01 00:00:00,000 DEBUG labrig.drivers.scpi: TCPIP0::127.0.0.1::1::SOCKET "
    assert output_from_protocol("") is None
    assert output_from_protocol(line + ">> OUTP ON\n") is True
    off = line + ">> OUTP ON\n" + line + ">> OUTP OFF\n" + line + ">> SYST:ERR?\n" + line + '<< +0,"No error"\n'
    assert output_from_protocol(off) is None  # sent, not read back
    assert output_from_protocol(off + line + ">> OUTP?\n" + line + "<< 0\n") is False
    assert output_from_protocol(off + line + ">> OUTP?\n" + line + "<< 1\n") is None
    assert SessionFolder(finished.path).output_state() is False  # the sim run ended with OFF read back
