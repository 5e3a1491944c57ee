"""The in-process live view on a real event bus with a fake runner publishing: bench state from the events,
prompts raced between the terminal and the page (first answer wins), Stop behind the token through the cancel
token, and the protocol log's OFF verdict."""

from __future__ import annotations

import threading
import time

import pytest

#: One worker runs this module (pytest-xdist --dist loadgroup): its module-scoped fixtures are built once.
pytestmark = pytest.mark.xdist_group("live_control")

pytest.importorskip("uvicorn", reason="the live view needs the live extra: pip install -e '.[live]'")

from live_helpers import finished_sim_session, get, post, strict_json  # noqa: E402

from labrig.events import EventBus, OutputOff, OutputOn, RunFinished, RunWarning, StepStarted  # noqa: E402
from labrig.live.app import create_app  # noqa: E402
from labrig.live.feed import LiveFeed  # noqa: E402
from labrig.live.folder import SessionFolder, output_from_protocol  # noqa: E402
from labrig.live.server import LiveServer, bind, is_loopback  # noqa: E402
from labrig.runner import prompt_answerer  # noqa: E402

TOKEN = "s3cret-token"


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return finished_sim_session(tmp_path_factory.mktemp("live-ctl"))


@pytest.fixture
def live(finished):
    stops: list[str] = []
    bus = EventBus(finished.path.name)
    feed = bus.subscribe(LiveFeed(on_stop=stops.append))
    app = create_app(SessionFolder(finished.path, with_events=False), feed, TOKEN)
    with LiveServer(app, bind("127.0.0.1", 0)) as server:
        yield server, bus, stops
    bus.close()


def _state(server) -> dict:
    return strict_json(get(server.url + "api/state")[1].decode())


def _messages(server) -> list[str]:
    return [entry["message"] for entry in _state(server)["log"]]


def test_stop_needs_the_token_and_fires_once(live) -> None:
    server, bus, stops = live
    assert post(server.url + "api/stop", {})[0] == 403
    status, reply = post(server.url + "api/stop", {}, token="wrong")
    assert status == 403 and "token" in reply["error"] and not stops
    assert post(server.url + "api/stop", {}, token=TOKEN) == (200, {"stopping": True})
    assert post(server.url + "api/stop", {"token": TOKEN})[0] == 403  # the header only: checked before the body
    assert post(server.url + "api/stop", {}, token=TOKEN) == (200, {"stopping": False})
    assert stops == ["Stop on the live view"] and _state(server)["stop_requested"] is True
    assert any("Stop pressed" in message for message in _messages(server))


def test_stop_interrupts_the_sweep_thread_like_ctrl_c(finished) -> None:
    """Through the bus's cancel token the main thread gets KeyboardInterrupt wherever it waits."""
    bus = EventBus(finished.path.name)
    bus.cancel.bind_to_current_thread()
    app = create_app(SessionFolder(finished.path, with_events=False), LiveFeed(on_stop=bus.cancel.cancel), TOKEN)
    with LiveServer(app, bind("127.0.0.1", 0)) as server:
        threading.Timer(0.3, post, args=(server.url + "api/stop", {}, TOKEN)).start()
        with pytest.raises(KeyboardInterrupt):
            time.sleep(10)
    assert bus.cancel.reason == "Stop on the live view"


def _ask_in_runner_thread(bus: EventBus) -> tuple[threading.Thread, list]:
    replies: list = []
    thread = threading.Thread(target=lambda: replies.append(bus.ask("Put the robot back, then press Enter... ")),
                              daemon=True)
    thread.start()
    return thread, replies


def _open_prompt(server) -> dict:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        prompt = _state(server)["prompt"]
        if prompt:
            return prompt
        time.sleep(0.05)
    pytest.fail("the prompt never reached the page state")


def _asked_with_terminal_waiting(live):
    """A prompt asked on the runner's thread, open on the page, while a terminal waits for the operator's Enter."""
    server, bus, _ = live
    enter = threading.Event()
    bus.subscribe(prompt_answerer(lambda message: enter.wait(), "terminal"))
    runner, replies = _ask_in_runner_thread(bus)
    return server, bus, enter, runner, replies, _open_prompt(server)


def test_prompt_answered_from_the_page_while_the_terminal_waits(live) -> None:
    server, bus, enter, runner, replies, prompt = _asked_with_terminal_waiting(live)
    assert "Put the robot back" in prompt["message"]
    assert post(server.url + "api/prompt", {"id": prompt["id"]})[0] == 403  # no token
    assert post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN) == (200, {"answered": True})
    runner.join(timeout=5)
    assert not runner.is_alive() and replies[0].source == "live view"
    bus.flush()
    assert _state(server)["prompt"] is None
    status, reply = post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN)
    assert status == 409 and "no longer open" in reply["error"]
    assert "prompt answered from the live view" in _messages(server)
    enter.set()  # the terminal's late Enter changes nothing
    bus.flush()
    assert replies[0].source == "live view"


def test_prompt_answered_at_the_terminal_closes_it_on_the_page(live) -> None:
    server, bus, enter, runner, replies, prompt = _asked_with_terminal_waiting(live)
    enter.set()  # the operator presses Enter
    runner.join(timeout=5)
    assert not runner.is_alive() and replies[0].source == "terminal"
    assert post(server.url + "api/prompt", {"id": prompt["id"]}, token=TOKEN)[0] == 409
    bus.flush()
    assert "prompt answered from the terminal" in _messages(server)


def test_a_prompt_with_choices_takes_only_those_from_the_page(live) -> None:
    """The gain-knob confirmation's shape: yes/no buttons and the facts to check, both in the page state."""
    server, bus, _ = live
    replies: list = []
    runner = threading.Thread(target=lambda: replies.append(bus.ask(
        "Is the gain set as stated? (y/N) ", choices={"yes": "Yes", "no": "No"},
        details={"amplifier gain knob": "20 V/V"})), daemon=True)
    runner.start()
    prompt = _open_prompt(server)
    assert prompt["choices"] == {"yes": "Yes", "no": "No"} and prompt["details"] == {"amplifier gain knob": "20 V/V"}
    status, reply = post(server.url + "api/prompt", {"id": prompt["id"], "answer": ""}, token=TOKEN)
    assert status == 422 and "not one of yes, no" in reply["error"] and runner.is_alive()
    assert post(server.url + "api/prompt", {"id": prompt["id"], "answer": "no"}, token=TOKEN)[0] == 200
    runner.join(timeout=5)
    assert (replies[0].text, replies[0].source) == ("no", "live view")


def test_bench_state_follows_the_events(live) -> None:
    server, bus, _ = live
    bus.publish(StepStarted(step_id="r01_0034000Hz", run=1, freq_hz=34e3, volts=75.0, done=1, total=3))
    bus.publish(OutputOn(step_id="r01_0034000Hz", freq_hz=34000.0, vpp=7.5, load_ohm=1e6))
    bus.flush()
    state = _state(server)
    assert (state["freq_hz"], state["pzt_volts"], state["output_on"], state["mode"]) == (34e3, 75.0, True, "live")
    bus.publish(OutputOff(step_id="r01_0034000Hz", confirmed=False))
    bus.publish(RunWarning(message="the dot is near the frame edge"))
    bus.flush()
    state = _state(server)
    assert state["output_on"] is None  # sent, not confirmed: the page says unknown, not off
    assert "OUTP OFF sent but not confirmed by read-back" in _messages(server)
    bus.publish(RunFinished(status="interrupted", detail="Stop on the live view", safe_state="off_confirmed"))
    bus.flush()
    assert _state(server)["output_on"] is False
    assert any(m.startswith("run ended: interrupted (Stop on the live view); output OFF confirmed")
               for m in _messages(server))


def test_output_verdict_from_the_protocol_log(finished) -> None:
    line = "2026-01-01 00:00:00,000 DEBUG labrig.drivers.scpi: TCPIP0::127.0.0.1::1::SOCKET "
    assert output_from_protocol("") is None
    assert output_from_protocol(line + ">> OUTP ON\n") is True
    off = line + ">> OUTP ON\n" + line + ">> OUTP OFF\n" + line + ">> SYST:ERR?\n" + line + '<< +0,"No error"\n'
    assert output_from_protocol(off) is None  # sent, not read back
    assert output_from_protocol(off + line + ">> OUTP?\n" + line + "<< 0\n") is False
    assert output_from_protocol(off + line + ">> OUTP?\n" + line + "<< 1\n") is None
    assert SessionFolder(finished.path).output_state() is False  # the sim run ended with OFF read back


def test_only_loopback_addresses_count_as_private() -> None:
    assert all(is_loopback(host) for host in ("127.0.0.1", "127.1.2.3", "::1", "localhost"))
    assert not any(is_loopback(host) for host in ("0.0.0.0", "192.168.1.20", "::", "lab-pc"))
