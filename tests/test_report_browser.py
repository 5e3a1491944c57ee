"""The report as a browser shows it: headless Chromium takes a screenshot, which must show the plots."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from session_factory import make_session
from test_report import ReportPage, decode_image

from labrig.report import build_report

WIDTH, HEIGHT = 1280, 4500


def _chromium() -> str:
    for candidate in ("/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and Path(candidate).is_file():
            return candidate
    pytest.skip("headless Chromium not found (install Debian's package: apt-get install -y chromium)")


def _screenshot(browser: str, page: Path, shot: Path, profile: Path) -> None:
    command = [browser, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               "--hide-scrollbars", f"--user-data-dir={profile}", f"--screenshot={shot}",
               f"--window-size={WIDTH},{HEIGHT}", page.resolve().as_uri()]
    try:
        done = subprocess.run(command, capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired:
        pytest.fail("chromium did not finish the screenshot within 90 s")
    if not shot.is_file():
        pytest.skip(f"chromium could not run here (exit {done.returncode}: {done.stderr.strip()[-200:]})")


def _share(pixels: np.ndarray, colour: str, tolerance: int = 40) -> float:
    """Share of pixels within `tolerance` (per channel) of the hex `colour`."""
    target = np.array([int(colour[i:i + 2], 16) for i in (1, 3, 5)])
    return float(np.mean(np.all(np.abs(pixels.astype(int) - target) <= tolerance, axis=-1)))


def _problems(shot: Path) -> list[str]:
    """What is wrong with the screenshot of a report: blank, too short, or plots missing."""
    with Image.open(shot) as image:
        pixels = np.asarray(image.convert("RGB"))
    assert pixels.shape[:2] == (HEIGHT, WIDTH)
    grey = pixels.mean(axis=-1)
    problems = []
    if grey.std() < 20:
        problems.append("the screenshot is blank")
    content = np.flatnonzero((grey < 250).any(axis=1))
    if not content.size or content[-1] < 2500:
        problems.append("the page is far shorter than its figures")
    # The speed plot (SVG) is drawn in matplotlib's first colour; the path mosaics (PNG) frame steps in
    # green (ok) and red (lost). A broken image shows a small icon and its alt text instead.
    if _share(pixels[:1600], "#1f77b4") < 0.0005:
        problems.append("the speed plot is not visible")
    if _share(pixels, "#2ca02c", 30) < 0.002:
        problems.append("the path thumbnails are not visible")
    if _share(pixels, "#d62728", 30) < 0.00002:
        problems.append("the lost step's red frame is not visible")
    return problems


def test_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    browser = _chromium()
    session = make_session(tmp_path / "sessions", "60deg", step_hz=2e3, repeats=2, lost=((1, 50e3),), seed=3)
    report = build_report([session], out=tmp_path / "report.html")
    text = report.read_text(encoding="utf-8")
    page = ReportPage(text)
    assert len(page.images) == 3 and all(decode_image(img["src"]) for img in page.images)

    shot = tmp_path / "shot.png"
    _screenshot(browser, report, shot, tmp_path / "chromium-profile")
    assert _problems(shot) == []

    # The same checks catch a page whose images are broken (payloads cut short).
    broken = tmp_path / "broken.html"
    broken.write_text(re.sub(r"(;base64,)([A-Za-z0-9+/=]{64})[A-Za-z0-9+/=]+", r"\1\2", text), encoding="utf-8")
    _screenshot(browser, broken, tmp_path / "broken.png", tmp_path / "chromium-profile")
    found = _problems(tmp_path / "broken.png")
    assert "the speed plot is not visible" in found and "the path thumbnails are not visible" in found
