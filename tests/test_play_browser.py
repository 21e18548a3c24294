"""`graphmoglow play` in a real headless browser (Debian's chromium, driven by playwright).

The test starts ``graphmoglow play`` as a user would (its own process, a free port), opens
the page, steers with the keyboard and reads what arrived from ``window.playState`` (the
page's record of every frame) and from a screenshot.  A second test opens a file that
``graphmoglow reconstruct`` wrote and reads the timeline's gap marks from the page.

Without /usr/bin/chromium (or the playwright package) the tests skip with the reason, unless
GRAPHMOGLOW_REQUIRE_BROWSER=1 (CI sets it), where that is a failure.  GRAPHMOGLOW_SCREENSHOT
names a file to keep the steering test's screenshot in (the README's docs/play.png is one).
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path(os.environ.get("GRAPHMOGLOW_CHROMIUM", "/usr/bin/chromium"))
REQUIRED = os.environ.get("GRAPHMOGLOW_REQUIRE_BROWSER") == "1"
#: What Playwright does not pass itself, for a headless chromium with no network and no GPU.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
FPS_TARGET = 20.0


def _unavailable() -> str | None:
    if not CHROMIUM.exists():
        return f"no browser at {CHROMIUM} (apt-get install chromium)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install -e .[test])"
    from graphmoglow.play.server import vendor_missing

    if vendor_missing():
        return "three.js is not bundled (run ./setup.sh, which needs npm)"
    return None


def _launcher(folder: Path) -> Path:
    """The browser to start.  Run as root, chromium raises its GPU thread to nice -8, and its
    software renderer (no GPU here) then takes the CPU from the server under test on a small
    machine; started without CAP_SYS_NICE (as an ordinary user's browser is) it cannot."""
    setpriv = shutil.which("setpriv")
    if os.geteuid() != 0 or setpriv is None:
        return CHROMIUM
    wrapper = folder / "chromium"
    wrapper.write_text(f'#!/bin/sh\nexec {setpriv} --bounding-set -sys_nice {CHROMIUM} "$@"\n')
    wrapper.chmod(0o755)
    return wrapper


@pytest.fixture(scope="module")
def browser():
    reason = _unavailable()
    if reason:
        if REQUIRED:
            pytest.fail(f"GRAPHMOGLOW_REQUIRE_BROWSER=1 but {reason}")
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    folder = Path(tempfile.mkdtemp(prefix="graphmoglow-chromium-"))
    profile = folder / "profile"
    with sync_playwright() as p:
        # A persistent context gives chromium the fresh --user-data-dir asked for.
        context = p.chromium.launch_persistent_context(
            str(profile), executable_path=str(_launcher(folder)), headless=True, args=CHROMIUM_ARGS,
            viewport={"width": 960, "height": 600}, accept_downloads=True)
        yield context
        context.close()
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture(scope="module")
def play_url():
    """``graphmoglow play --port 0 --no-browser`` in its own process; its printed URL."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "graphmoglow", "play", "--port", "0", "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    url, lines = None, []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            url = m.group(1)
            break
    if url is None:
        proc.kill()
        pytest.fail("graphmoglow play did not start:\n" + "".join(lines))
    yield url
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def open_page(browser, url):
    page = browser.new_page()
    problems: list[str] = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.goto(url)
    return page, problems


def _stats(url: str) -> dict:
    with urllib.request.urlopen(url + "stats", timeout=10) as r:
        return json.loads(r.read())


def _figure_pixels(png: bytes) -> tuple[int, int]:
    """(distinct colours, pixels of the figure's blues) right of the panel in a screenshot."""
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))[:, 320:].astype(int)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = (b > r + 40) & (b > g + 10)
    return len(np.unique(img.reshape(-1, 3), axis=0)), int(blue.sum())


def test_steer_forward_then_left(browser, play_url):
    page, problems = open_page(browser, play_url)
    try:
        page.wait_for_function("window.playState && window.playState.frames > 20", timeout=60_000)
        t0 = page.evaluate("performance.now()")
        page.keyboard.down("ArrowUp")
        page.wait_for_timeout(3000)
        page.keyboard.up("ArrowUp")
        t1 = page.evaluate("performance.now()")
        stats = _stats(play_url)
        page.keyboard.down("ArrowLeft")
        page.wait_for_timeout(2000)
        page.keyboard.up("ArrowLeft")
        t2 = page.evaluate("performance.now()")
        log = page.evaluate("window.playState.log")
        errors = page.evaluate("window.playState.errors")
        png = page.screenshot()
    finally:
        page.close()
    shot = os.environ.get("GRAPHMOGLOW_SCREENSHOT")
    if shot:
        Path(shot).write_bytes(png)

    # Poses arrive at the server's pace over the 5 s of steering, none lost.  The server paces one
    # every 1/20 s where generating a frame takes less (`gen_ms` in /stats); on 2 busy cores (the
    # headless browser's software rendering beside it) a frame took 58 ms in one CI run, so the
    # pace this test holds the page to is what the machine allows: 80 % of min(20, 1000 / gen_ms)
    # per second.  How fast the engine is, is benchmarks' business, not a test's.
    window = [e for e in log if t0 < e["t"] <= t2]
    seconds = (t2 - t0) / 1000
    rate = len(window) / seconds
    sent = [e["sent"] for e in window]
    lag = [e["t"] - e["sent"] for e in window]
    report = (f"received {len(window)} poses in {seconds:.2f} s = {rate:.2f} per second (frames {window[0]['i']}-"
              f"{window[-1]['i']}, sent over {(sent[-1] - sent[0]) / 1000:.2f} s, largest gap between sends "
              f"{max(np.diff(sent)):.0f} ms, arrival lag {min(lag) - lag[0]:+.0f}..{max(lag) - lag[0]:+.0f} ms); "
              f"server /stats after 3 s: {stats['clients']}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print("\n" + report)
    assert stats["clients"], report
    possible = min(FPS_TARGET, 1000.0 / max(float(stats["clients"][0]["gen_ms"] or 0.0), 1e-3))
    assert len(window) >= int(0.8 * possible * seconds) - 1, report
    assert [e["i"] for e in window] == list(range(window[0]["i"], window[0]["i"] + len(window)))  # none lost
    assert stats["clients"][0]["fps"] >= 0.8 * possible, report

    # Forward, then a left turn: root = (x, z) cm and heading theta (rad, positive = left).
    fwd = [e["root"] for e in window if e["t"] <= t1]
    left = [e["root"] for e in window if e["t"] > t1]
    (x0, z0, th0), (x1, z1, th1), (_, _, th2) = fwd[0], fwd[-1], left[-1]
    ahead = (x1 - x0) * np.sin(th0) + (z1 - z0) * np.cos(th0)
    assert ahead > 150, f"moved {ahead:.0f} cm forward in 3 s"
    assert abs(th1 - th0) < 0.2, "held forward, yet turned"
    assert th2 - th1 > 0.8, f"turned {th2 - th1:.2f} rad while holding left"

    # The canvas shows something (the character's blues, shading), and nothing went wrong.
    colours, blue = _figure_pixels(png)
    assert colours > 200 and blue > 800, (colours, blue)
    assert problems == [] and errors == []


def _reconstruct_output(folder: Path) -> Path:
    """A take walked by the shipped MG, then ``graphmoglow reconstruct`` with two gaps in the right arm."""
    from graphmoglow.checkpoint import load_checkpoint
    from graphmoglow.io.sequence import save_sequence, sequence_header
    from graphmoglow.play.engine import LiveGenerator, Steer
    from graphmoglow.skeleton import Skeleton

    model, info = load_checkpoint("mg-bandai2")
    skeleton = Skeleton.from_dict(info["skeleton"])
    gen = LiveGenerator(model, skeleton, 20.0, "mg")
    gen.set_steer(Steer(forward=1.0, turn=0.3))
    gen.start_recording()
    for _ in range(60):
        gen.step()
    clips, _, origin = gen.recorded()
    take = folder / "take.npz"
    save_sequence(take, clips[None], np.zeros((1, len(clips), skeleton.n_joints), bool), np.zeros((1, len(clips)), bool),
                  np.zeros(1, np.int64), sequence_header("test", skeleton, 20.0), origin=origin[None])
    out = folder / "filled.npz"
    subprocess.run([sys.executable, "-m", "graphmoglow", "reconstruct", "--checkpoint", "mg-bandai2", "--input", str(take),
                    "--mask", "right_arm", "--gaps", "15:25,40:48", "--samples", "2", "--out", str(out)],
                   check=True, capture_output=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    return out


def test_inspect_a_reconstruct_output_marks_its_gaps(browser, play_url, tmp_path):
    from graphmoglow.io.sequence import load_sequence
    from graphmoglow.play.fillview import runs

    path = _reconstruct_output(tmp_path)
    seq = load_sequence(path)
    expected = runs(seq.hidden[0].any(axis=1))
    assert expected == [[15, 25], [40, 48]]
    page, problems = open_page(browser, play_url)
    try:
        page.wait_for_function("window.playState && window.playState.frames > 0", timeout=60_000)
        page.click("#tab-inspect")
        page.set_input_files("#file", str(path))
        page.wait_for_function("window.playState.fill !== null", timeout=60_000)
        marks = page.eval_on_selector_all("#timeline .gap", "els => els.map(e => [Number(e.dataset.start), Number(e.dataset.end)])")
        frames = page.get_attribute("#timeline", "data-frames")
        rows = page.eval_on_selector_all("#joint-errors td[id^=err-]", "els => els.length")
        page.fill("#scrub", "20")  # scrub into the first gap
        label = page.text_content("#frame-label")
        errors = page.evaluate("window.playState.errors")
    finally:
        page.close()
    assert marks == expected
    assert frames == str(seq.clips.shape[1])
    assert rows == 3  # the right arm's three joints, with their error against the truth
    assert label.startswith("20 /") and "gap" in label
    assert problems == [] and errors == []
