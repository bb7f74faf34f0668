"""The served dashboard in a real browser: Playwright drives Debian's Chromium (headless, software
rendering) against ``--live serve`` of a run on the simulated beam in another process.

The run (80 Hz on Act2, quartered at 8 s with a ``controller_on`` event, Act1 driven after it) goes
on, paced to the wall clock, until the test has looked. The first viewer opens the address the run
printed and must draw the data views (the 80 Hz test's tab: sensor envelope, lock-in amplitude,
Act1 against its red limits, the spectrum on white); a second viewer joining at least 10 s into
the run must draw them within 5 s of its application starting (the time to fetch and compile the
viewer's WebAssembly is measured and printed, but is not the join). On a machine so loaded that
the first viewer, with no backlog, takes longer than 2.5 s to draw after its application starts,
the limit is twice that time (the anchor measured in the same run), since a software-rendered
frame alone can then take seconds. What the
screen cannot show exactly (aggregation, envelope values, spectrum peak) is checked on the
recording in test_live.py.

Screenshots go to the test's tmp_path; with ``LABRIG_SCREENSHOTS=docs/img`` they are also copied
there (the ones in docs/img were made so).
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1024, "height": 640}

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(1800),
    pytest.mark.skipif(not CHROMIUM.is_file(), reason=(
        "the browser test needs Debian's Chromium at /usr/bin/chromium: "
        "apt-get update && apt-get install -y chromium (CI's .ci/run installs it)")),
]

RUN = """
import sys
from pathlib import Path
import numpy as np
from labrig.experiment import Experiment
from labrig.live import ExperimentView
from labrig.rig import Rig

out, grpc_port, web_port, stop = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
view = ExperimentView("80 Hz test", sensor="sensor", lockin_hz=80.0, actuator="act1")
with Rig.open("beam", backend="sim") as rig:
    fs = rig.sample_rate_hz
    options = {"view": view, "grpc_port": grpc_port, "web_port": web_port, "keep_viewer": False}
    with Experiment("browser", rig=rig, out=out, live="serve", live_options=options) as run:
        t, segment = 0.0, 2.0
        while not stop.exists() and t < 300.0:
            k = np.arange(int(segment * fs)) / fs + t
            gain = 1.0 if t < 8.0 else 0.25
            drive = {"act2": 40.0 * gain * np.sin(2 * np.pi * 80.0 * k),
                     "act1": (20.0 if t >= 8.0 else 0.0) * np.sin(2 * np.pi * 80.0 * k + 2.0)}
            rig.acquire(n_samples=k.size, excitation=drive, paced=True)
            t += segment
            if t == 8.0:
                run.event("controller_on", "disturbance quartered")
            print(f"run at {t:g} s", file=sys.stderr, flush=True)
"""

# Colours of the series as labrig.live draws them (sensor and lock-in: blue; act1: orange;
# limits: red); the viewer's own interface uses none of them.
BLUE, ORANGE, RED = (31, 119, 180), (255, 127, 14), (220, 40, 40)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def colour_pixels(png: bytes) -> dict[str, int]:
    """How many pixels of the screenshot have each series colour (within 12 per channel)."""
    from io import BytesIO

    from PIL import Image

    image = np.asarray(Image.open(BytesIO(png)).convert("RGB")).astype(int)
    out = {}
    for name, colour in (("blue", BLUE), ("orange", ORANGE), ("red", RED)):
        out[name] = int(np.all(np.abs(image - colour) <= 12, axis=2).sum())
    out["distinct"] = int(np.unique(image.reshape(-1, 3) // 16, axis=0).shape[0])
    return out


def data_drawn(counts: dict[str, int]) -> bool:
    """The 80 Hz test's views are drawn: the sensor, lock-in and spectrum lines (blue), act1
    (orange) and its limits (red) all cover a visible area."""
    return counts["blue"] >= 1500 and counts["orange"] >= 150 and counts["red"] >= 300


def app_started(png: bytes) -> bool:
    """The viewer's application is up: its light interface has replaced the dark loading page
    ("Loading Application Bundle...")."""
    from io import BytesIO

    from PIL import Image

    return float(np.asarray(Image.open(BytesIO(png)).convert("L")).mean()) > 128.0


def watch(page, deadline_s: float, path: Path) -> tuple[float | None, float | None, dict]:
    """Screenshot ``page`` until it draws the data (:func:`data_drawn`) or ``deadline_s``
    (monotonic) passes; the last screenshot is saved to ``path``. Returns (time the application
    was first seen up, time the data were first seen drawn or None, last pixel counts)."""
    from playwright.sync_api import Error as PlaywrightError

    started = None
    while True:
        try:
            png = page.screenshot(timeout=300_000)
        except PlaywrightError as exc:
            # Chromium refuses a capture while the viewer re-creates its canvas (seen once in
            # CI): no frame this round; a page that never yields one still fails at the deadline
            if "Unable to capture screenshot" not in str(exc) or time.monotonic() > deadline_s:
                raise
            time.sleep(0.5)
            continue
        now = time.monotonic()
        counts = colour_pixels(png)
        if started is None and app_started(png):
            started = now
        if data_drawn(counts) or now > deadline_s:
            path.write_bytes(png)
            return started, (now if data_drawn(counts) else None), counts
        time.sleep(0.2)


def test_served_viewer_draws_the_data_and_a_late_viewer_catches_up(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    grpc_port, web_port = _free_port(), _free_port()
    stop = tmp_path / "stop"
    log_path = tmp_path / "run.log"
    with open(log_path, "w") as log:
        child = subprocess.Popen(
            [sys.executable, "-c", RUN, str(tmp_path / "runs"), str(grpc_port), str(web_port),
             str(stop)], stdout=log, stderr=subprocess.STDOUT)
    try:
        url = None
        deadline = time.monotonic() + 120.0
        while url is None and time.monotonic() < deadline and child.poll() is None:
            found = re.search(r"open (http://\S+)", log_path.read_text())
            url = found.group(1) if found else None
            time.sleep(0.1)
        assert url is not None, f"the run printed no viewer address:\n{log_path.read_text()}"
        run_started = time.monotonic()
        assert url == (f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
                       f"{grpc_port}%2Fproxy")
        with sync_playwright() as playwright:
            context = playwright.chromium.launch_persistent_context(
                str(tmp_path / "profile"), executable_path=str(CHROMIUM), args=CHROMIUM_ARGS,
                headless=True, viewport=VIEWPORT)
            try:
                first = context.new_page()
                first.goto(url, timeout=180_000, wait_until="commit")
                up, drawn, counts = watch(first, time.monotonic() + 600.0,
                                          tmp_path / "viewer1.png")
                assert drawn is not None, (
                    f"the first viewer does not draw the data views (pixels per colour "
                    f"{counts}); see {tmp_path / 'viewer1.png'}")
                assert counts["distinct"] > 20, "the screenshot is (nearly) blank"
                time.sleep(max(0.0, 10.0 - (time.monotonic() - run_started)))
                joined_s = time.monotonic() - run_started
                second = context.new_page()
                opened = time.monotonic()
                second.goto(url, timeout=180_000, wait_until="commit")
                anchor = drawn - (up if up is not None else drawn)
                started, drawn, counts2 = watch(second, time.monotonic() + 600.0,
                                                tmp_path / "viewer2.png")
                (tmp_path / "viewer1_late.png").write_bytes(first.screenshot(timeout=300_000))
                assert started is not None and drawn is not None, (
                    f"the second viewer does not draw the data views (pixels per colour "
                    f"{counts2}); see {tmp_path / 'viewer2.png'}")
                limit = max(5.0, 2.0 * anchor)
                print(f"second viewer: joined {joined_s:.1f} s into the run; application up "
                      f"{started - opened:.1f} s after opening the page, data drawn "
                      f"{drawn - started:.1f} s after that (first viewer, joining at the "
                      f"start: {anchor:.1f} s; limit {limit:.1f} s); load average "
                      f"{os.getloadavg()[0]:.1f}")
                assert drawn - started <= limit, (
                    f"the second viewer took {drawn - started:.1f} s to draw the data after its "
                    f"application started (limit {limit:.1f} s)")
            finally:
                context.close()
    finally:
        stop.touch()
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    assert child.returncode == 0, log_path.read_text()
    keep = os.environ.get("LABRIG_SCREENSHOTS")
    if keep:
        target = Path(keep)
        target.mkdir(parents=True, exist_ok=True)
        for name in ("viewer1.png", "viewer2.png"):
            shutil.copy(tmp_path / name, target / f"live-80hz-{name}")
