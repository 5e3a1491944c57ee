"""An open live page for benchmarks, in its own process as a browser would be: follows /api/events and fetches
each newly shown frame. Usage: python bench/live_page.py URL (prints the counts when the stream ends)."""

from __future__ import annotations

import json
import subprocess
import sys
import urllib.request


def follow(url: str) -> tuple[int, int]:
    """Read the event stream until it closes; returns (states received, frames fetched)."""
    states, frames, shown = 0, 0, None
    try:
        with urllib.request.urlopen(url + "api/events", timeout=60) as stream:
            for raw in stream:
                line = raw.decode().strip()
                if not line.startswith("data:"):
                    continue
                states += 1
                latest = json.loads(line[5:]).get("latest") or {}
                if latest.get("frame_step_id") not in (None, shown):
                    shown = latest["frame_step_id"]
                    urllib.request.urlopen(url + f"api/frame/{shown}.jpg", timeout=60).read()
                    frames += 1
    except (OSError, ValueError):
        pass  # the server goes away when the run ends
    return states, frames


class PageClient:
    """`follow` in a child process for the duration of a `with` block."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.report = ""

    def __enter__(self) -> PageClient:
        self._process = subprocess.Popen([sys.executable, __file__, self.url], stdout=subprocess.PIPE, text=True)
        return self

    def __exit__(self, *exc: object) -> None:
        self.report = self._process.communicate(timeout=60)[0].strip()


if __name__ == "__main__":
    received, fetched = follow(sys.argv[1])
    print(f"{received} state updates and {fetched} frames")
