"""The live page's ASGI app (Starlette): the page, its state as JSON, an event stream, the frame, and control.

State = what the session folder says, overlaid (in-process, `--live`) with the runner's feed. Control (Stop,
answering a prompt) needs the token the terminal printed, in the `X-Labrig-Token` header: it is checked before
a byte of the body is read, and a body is at most `limits.MAX_BODY_BYTES` (413 beyond). The read-only view (no
feed) refuses control outright. Event streams are capped (`limits.stream_cap`, 503 beyond).
"""

from __future__ import annotations

import asyncio
import json
import secrets
import threading
from collections import OrderedDict
from collections.abc import AsyncIterator
from importlib import resources
from pathlib import Path
from typing import Any

from sse_starlette.sse import EventSourceResponse
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from labrig.analysis.video import VideoError
from labrig.errors import SessionError
from labrig.live import frame, limits
from labrig.live.feed import LiveFeed
from labrig.live.folder import SessionFolder
from labrig.live.jsonsafe import dumps

STATIC = Path(__file__).with_name("static")
#: How often the event stream looks for changes; an update reaches the page within this plus the send time.
POLL_S = 0.25
#: Rendered frames kept in memory (each some 30 kB); older ones are rendered again if asked for.
FRAMES_KEPT = 16
READ_ONLY = ("this is the read-only view (labrig live): Stop and prompts are answered only where the sweep runs "
             "(run-sweep/resume --live, with the token printed in its terminal)")


class SafeJSON(JSONResponse):
    """JSON without NaN/Infinity (browsers' JSON.parse rejects them)."""

    def render(self, content: Any) -> bytes:
        return dumps(content).encode("utf-8")


class LiveState:
    """The page state: the folder's view with the feed's bench state, log and prompt laid over it."""

    def __init__(self, folder: SessionFolder, feed: LiveFeed | None) -> None:
        self.folder = folder
        self.feed = feed

    def version(self) -> tuple:
        return self.folder.signature(), self.feed.version if self.feed else None

    def build(self) -> dict[str, Any]:
        state = self.folder.state()
        state["mode"] = "live" if self.feed else "read-only"
        state.setdefault("prompt", None)  # read-only: shown (from events.jsonl), not answerable
        state["stop_requested"] = False
        if self.feed is not None:
            snap = self.feed.snapshot()
            state.update(snap["bench"])
            state["log"] = snap["log"]
            state["prompt"] = snap["prompt"]
            state["stop_requested"] = snap["stop_requested"]
        return state


class Endpoints:
    """The app's request handlers for one session; `feed` and `token` together enable control."""

    def __init__(self, folder: SessionFolder, feed: LiveFeed | None, token: str | None) -> None:
        self.folder = folder
        self.feed = feed
        self.token = token
        self.live = LiveState(folder, feed)
        self.closing = threading.Event()  # set by LiveServer.stop: the event streams end, so the server can stop
        self.frames: OrderedDict[tuple[str, bool], bytes] = OrderedDict()  # the last FRAMES_KEPT rendered
        self.max_streams = limits.stream_cap()
        self._streams = 0
        self._streams_lock = threading.Lock()

    async def index(self, request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def plotly_js(self, request: Request) -> Response:
        return FileResponse(str(resources.files("plotly") / "package_data" / "plotly.min.js"),
                            media_type="text/javascript")

    async def state(self, request: Request) -> Response:
        return SafeJSON(await run_in_threadpool(self.live.build), headers={"Cache-Control": "no-store"})

    async def events(self, request: Request) -> Response:
        with self._streams_lock:
            if self._streams >= self.max_streams:
                return SafeJSON({"error": f"{self.max_streams} event streams are open already; close a page"},
                                status_code=503, headers={"Retry-After": "5", "Connection": "close"})
            self._streams += 1

        async def stream() -> AsyncIterator[dict[str, str]]:
            try:
                seen = None
                while not self.closing.is_set():
                    current = self.live.version()
                    if current != seen:
                        seen = current
                        yield {"event": "state", "data": dumps(await run_in_threadpool(self.live.build))}
                    await asyncio.sleep(POLL_S)
            finally:
                with self._streams_lock:
                    self._streams -= 1

        return EventSourceResponse(stream(), ping=15)

    async def frame(self, request: Request) -> Response:
        step_id = request.path_params["step_id"]
        record = next((r for r in self.folder.session.steps() if r.step_id == step_id), None)
        if record is None:
            return SafeJSON({"error": f"no recorded step {step_id}"}, status_code=404)
        track = self.folder.path / "tracks" / f"{step_id}.csv"
        key = (step_id, track.is_file())
        if key not in self.frames:
            try:
                video = self.folder.session.video_path(record)  # no link at any depth, no FIFO, not sparse
                self.frames[key] = await run_in_threadpool(frame.render, video, self.folder.path if key[1] else None,
                                                           step_id)
            except (VideoError, OSError, SessionError) as exc:
                return SafeJSON({"error": f"cannot show step {step_id}: {exc}"}, status_code=404)
            while len(self.frames) > FRAMES_KEPT:
                self.frames.popitem(last=False)
        return Response(self.frames[key], media_type="image/jpeg", headers={"Cache-Control": "no-cache"})

    async def stop(self, request: Request) -> Response:
        refused = self._refused(request)
        if refused is not None:
            return refused
        body = await _body(request)
        if isinstance(body, Response):
            return body
        assert self.feed is not None  # `_refused` answered 403 without one
        return SafeJSON({"stopping": self.feed.request_stop()})

    async def answer(self, request: Request) -> Response:
        refused = self._refused(request)
        if refused is not None:
            return refused
        body = await _body(request)
        if isinstance(body, Response):
            return body
        assert self.feed is not None  # `_refused` answered 403 without one
        try:
            answered = self.feed.answer(str(body.get("id", "")), str(body.get("answer", "")))
        except ValueError as exc:
            return SafeJSON({"error": str(exc)}, status_code=422)
        if not answered:
            return SafeJSON({"error": "that prompt is no longer open (answered elsewhere?)"}, status_code=409)
        return SafeJSON({"answered": True})

    def _refused(self, request: Request) -> Response | None:
        """403 unless this is the in-process view and the request's X-Labrig-Token header is its token; decided
        from the headers alone, before any of the body is read."""
        if self.feed is None or self.token is None:
            return SafeJSON({"error": READ_ONLY}, status_code=403, headers={"Connection": "close"})
        given = request.headers.get("x-labrig-token") or ""
        if not secrets.compare_digest(given.encode(), self.token.encode()):
            return SafeJSON({"error": "wrong or missing control token (X-Labrig-Token header): copy it from the "
                             "terminal that runs the sweep"}, status_code=403, headers={"Connection": "close"})
        return None


async def _body(request: Request) -> dict[str, Any] | Response:
    """The JSON object of a control request, read at most `limits.MAX_BODY_BYTES` far (413 beyond)."""
    too_large = SafeJSON({"error": f"a control request's body is at most {limits.MAX_BODY_BYTES} bytes"},
                         status_code=413, headers={"Connection": "close"})
    declared = request.headers.get("content-length")
    if declared is not None and (not declared.isdigit() or int(declared) > limits.MAX_BODY_BYTES):
        return too_large
    data = bytearray()
    async for chunk in request.stream():
        data += chunk
        if len(data) > limits.MAX_BODY_BYTES:
            return too_large
    try:
        body = json.loads(bytes(data)) if data else {}
    except (ValueError, RecursionError):
        return {}
    return body if isinstance(body, dict) else {}


def create_app(folder: SessionFolder, feed: LiveFeed | None = None, token: str | None = None) -> Starlette:
    """The app for one session; `feed` and `token` together enable control (in-process runs only)."""
    e = Endpoints(folder, feed, token)
    routes = [
        Route("/", e.index), Route("/api/state", e.state), Route("/api/events", e.events),
        Route("/api/frame/{step_id}.jpg", e.frame), Route("/api/stop", e.stop, methods=["POST"]),
        Route("/api/prompt", e.answer, methods=["POST"]), Route("/static/plotly.min.js", e.plotly_js),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    app = Starlette(routes=routes)
    app.state.closing = e.closing
    return app
