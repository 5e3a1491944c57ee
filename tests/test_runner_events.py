"""The runner's event stream: typed events on one thread, several subscribers, prompts answered by whichever
subscriber is first, Stop through the cancel token, and JSON a browser accepts."""

from __future__ import annotations

import json
import threading

import pytest
from runner_helpers import assert_complete_and_consistent, new_session, output_is_off, run, sim_bench

from labrig import events as ev
from labrig.plan import SweepPlan
from labrig.runner import RunnerHooks
from labrig.session.store import Session


def _strict_json(text: str):
    """Parse as a browser's JSON.parse would: NaN/Infinity tokens are errors."""
    def refuse(token):
        raise ValueError(f"{token} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_a_run_publishes_typed_events_on_one_thread_to_every_subscriber(tmp_path):
    session = new_session(tmp_path)
    bus = ev.EventBus(session.path.name)
    seen: list[tuple[str, str]] = []
    other: list[str] = []
    bus.subscribe(lambda event: seen.append((event.kind, threading.current_thread().name)))
    bus.subscribe(lambda event: other.append(event.kind))
    bus.subscribe(lambda event: 1 / 0)  # a broken display must not stop the sweep
    bench = sim_bench(session)
    from labrig.sweep import run_session

    run_session(session, bench=bench, bus=bus, command="test")
    bench.close()
    kinds = [kind for kind, _ in seen]
    assert kinds[0] == "run_started" and kinds[-1] == "run_finished" and kinds == other
    assert {thread for _, thread in seen} == {"labrig-events"}
    n = SweepPlan.model_validate(session.manifest.plan).n_steps
    for kind in ("step_started", "output_on", "recording_saved", "step_journaled", "analysis_done"):
        assert kinds.count(kind) == n, kind
    assert kinds.count("output_off") >= n
    lines = (session.path / "events.jsonl").read_text().splitlines()
    decoded = [ev.decode(line) for line in lines]
    for line in lines:
        _strict_json(line)
    finished = decoded[-1]
    assert isinstance(finished, ev.RunFinished) and finished.status == "complete"
    assert finished.safe_state == "off_confirmed"
    phases = [e.phase for e in decoded if isinstance(e, ev.PhaseChanged)]
    assert set(phases) == set(ev.Phase)
    analysed = [e for e in decoded if isinstance(e, ev.AnalysisDone)]
    assert all(e.speed_mm_s is not None and e.speed_se_mm_s is not None for e in analysed)
    assert_complete_and_consistent(session)


def test_journal_and_track_files_hold_no_nan_or_infinity_and_old_files_still_read(tmp_path):
    session = new_session(tmp_path)
    run(session)
    for line in session.journal_path.read_text().splitlines():
        assert _strict_json(line)["readback_load_ohm"] == "Infinity"
    assert all(r.readback_load_ohm == float("inf") for r in session.steps())
    for track in (session.path / "tracks").glob("*.json"):
        _strict_json(track.read_text())
    # a journal written by an older labrig has bare Infinity tokens: still read
    old = session.journal_path.read_text().replace('"Infinity"', "Infinity")
    session.journal_path.write_text(old)
    assert len(session.steps()) == 6 and all(r.readback_load_ohm == float("inf") for r in session.steps())
    assert ev.decode_nonfinite({"a": ["NaN", "-Infinity", 1.0]})["a"][1] == float("-inf")
    assert ev.dumps_safe({"x": float("nan")}) == '{"x": "NaN"}'


def test_first_answer_wins():
    reply = ev.PromptReply()
    assert reply.answer("", "web") is True
    assert reply.answer("late", "terminal") is False
    assert (reply.text, reply.source) == ("", "web")


def test_a_prompt_is_answered_by_whichever_subscriber_is_first(tmp_path):
    plan = SweepPlan(start_hz=35e3, stop_hz=35e3, repeats=3, settle_s=0.2, record_s=1.5)
    session = new_session(tmp_path, plan)
    bus = ev.EventBus(session.path.name)
    never = threading.Event()
    asked: list[str] = []

    def web_page(event):
        if isinstance(event, ev.Prompt):
            asked.append(event.message)
            event.reply.answer("", "web")

    bus.subscribe(web_page)
    from labrig.sweep import run_session

    bench = sim_bench(session)
    run_session(session, bench=bench, bus=bus, reposition="prompt", command="test",
                hooks=RunnerHooks(prompt=lambda message: never.wait()))  # a terminal nobody answers
    bench.close()
    answered = [ev.decode(line) for line in (session.path / "events.jsonl").read_text().splitlines()]
    sources = [e.source for e in answered if isinstance(e, ev.PromptAnswered)]
    assert asked and sources == ["web"] * len(asked)
    assert_complete_and_consistent(session)


def test_stop_from_a_subscriber_ends_the_sweep_like_ctrl_c(tmp_path):
    session = new_session(tmp_path)
    bus = ev.EventBus(session.path.name)

    def stop_button(event):
        if isinstance(event, ev.StepJournaled) and event.done == 2:
            bus.cancel.cancel("Stop pressed on the live page")

    bus.subscribe(stop_button)
    bench = sim_bench(session)
    from labrig.sweep import run_session

    with pytest.raises(KeyboardInterrupt):
        run_session(session, bench=bench, bus=bus, command="test")
    bench.close()
    assert output_is_off(bench)
    manifest = session.manifest
    assert manifest.status == "interrupted" and manifest.status_detail == "Stop pressed on the live page"
    assert 2 <= len(session.steps()) < 6
    run(Session.open(session.path))
    assert_complete_and_consistent(session)
