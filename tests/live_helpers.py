"""Helpers for the live-view tests: a finished sim session, HTTP calls, strict JSON and a server-sent-event reader."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from labrig.plan import SweepPlan
from runner_helpers import new_session, run

TINY_PLAN = SweepPlan(start_hz=33e3, stop_hz=35e3, step_hz=1e3, repeats=1, settle_s=0.2, record_s=0.4)


def finished_sim_session(tmp_path: Path):
    """A short sweep run to the end on the sim bench (virtual clock): real videos, tracks and predictions."""
    session = new_session(tmp_path, TINY_PLAN)
    run(session)
    return session


def strict_json(text: str) -> Any:
    """Parse as a browser would: NaN/Infinity are errors."""
    def reject(constant: str) -> None:
        pytest.fail(f"the JSON contains {constant}, which a browser's JSON.parse rejects")
    return json.loads(text, parse_constant=reject)


def get(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=10) as reply:
            return reply.status, reply.read(), reply.headers.get("content-type", "")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), exc.headers.get("content-type", "")


def post(url: str, body: dict[str, Any], token: str | None = None) -> tuple[int, Any]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Labrig-Token"] = token
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, strict_json(reply.read().decode())
    except urllib.error.HTTPError as exc:
        return exc.code, strict_json(exc.read().decode())


class EventReader:
    """Reads `event: state` messages from /api/events, one at a time."""

    def __init__(self, url: str) -> None:
        self._reply = urllib.request.urlopen(url, timeout=10)

    def next_state(self) -> dict[str, Any]:
        event, data = None, []
        while True:
            line = self._reply.readline().decode().rstrip("\r\n")
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                data.append(line.split(":", 1)[1].strip())
            elif not line and data:
                if event == "state":
                    return strict_json("\n".join(data))
                event, data = None, []

    def close(self) -> None:
        self._reply.close()
