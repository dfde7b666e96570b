"""A run's recording opens in Rerun's web viewer in a real browser (headless Chromium, Playwright).

The test records a short S2 run, serves it with :class:`nnmpc.viz.web.WebViewer` (127.0.0.1, free
ports, ``renderer=webgl``), waits until the 3D view and the time-series panels are drawn, takes a
screenshot into the test's directory, and checks that the viewer did not crash, that the idle
server does not spin, and that every process it started is gone afterwards. Rerun's viewer draws
everything (panel titles included) into one canvas and exposes no accessibility text, so "drawn"
is judged from the screenshot's pixels; the page's text only carries the crash message, when there
is one, and the viewer's console says when it has decoded the file and which backend it uses.

Chromium comes from the system (Debian's ``chromium``; ``.ci/run`` installs it): Playwright cannot
download its own browser here.
"""

from __future__ import annotations

import io
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

from nnmpc.runner import CONF_DIR, run
from nnmpc.viz.web import WebViewer

CHROMIUM = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEWPORT = {"width": 1600, "height": 900}
LOAD_TIMEOUT_S = 150.0
LOADED = "Finished decoding .rrd file"  # the viewer's console, once the whole recording is in
WEBGL = "Forcing graphics backend to Gl"  # the viewer's console with renderer=webgl
#: S2's panels (blueprint.panels: no link mass panel without a mass change), in a 3 × 4 grid.
N_PANELS, GRID = 11, (4, 3)


def _chromium() -> str | None:
    for name in CHROMIUM:
        found = shutil.which(name) or (name if Path(name).is_file() else None)
        if found:
            return found
    return None


# --- what the screenshot shows ---------------------------------------------------------------------
def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def scene_box(img: np.ndarray) -> np.ndarray:
    """The 3D view's pixels: the left half, below the top bar, above the events log."""
    h, w = img.shape[:2]
    return img[int(0.06 * h):int(0.7 * h), : w // 2 - 4]


def panel_cells(img: np.ndarray) -> list[np.ndarray]:
    """The right half's grid cells (rows × cols of GRID), between the top bar and the time bar."""
    h, w = img.shape[:2]
    top, bottom, left = int(0.045 * h), int(0.955 * h), w // 2 + 4
    rows, cols = GRID
    ys, xs = np.linspace(top, bottom, rows + 1).astype(int), np.linspace(left, w, cols + 1).astype(int)
    return [img[ys[r]:ys[r + 1], xs[c]:xs[c + 1]] for r in range(rows) for c in range(cols)]


def coloured_share(px: np.ndarray) -> float:
    """Share of saturated (not grey, not white) pixels: plot lines, legend dots, the arm."""
    sat = px.max(axis=-1) - px.min(axis=-1)
    return float(np.mean(sat > 60))


def red_share(px: np.ndarray) -> float:
    """Share of the box obstacle's red."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return float(np.mean((r > 120) & (r > g + 60) & (r > b + 60)))


def blue_share(px: np.ndarray) -> float:
    """Share of the arm capsules' blue."""
    r, g, b = px[..., 0], px[..., 1], px[..., 2]
    return float(np.mean((b > r + 40) & (b > g + 10)))


def drawn(img: np.ndarray) -> tuple[bool, int]:
    """(the scene shows the box and the arm, number of panel cells with plotted colour)."""
    scene = scene_box(img)
    cells = sum(coloured_share(c) > 1e-3 for c in panel_cells(img))
    return red_share(scene) > 1e-4 and blue_share(scene) > 1e-4, cells


def viewer_crashed(text: str) -> bool:
    """The web viewer's crash page (``Rerun has crashed``, a Rust panic) or its load failure."""
    t = text.lower()
    return "has crashed" in t or "panicked" in t or "failed to fetch" in t


def test_screenshot_checks_tell_blank_from_drawn():
    blank = np.full((900, 1600, 3), 250, dtype=np.int16)
    assert drawn(blank) == (False, 0)
    img = blank.copy()
    img[200:260, 300:360] = (200, 50, 40)  # a red box in the scene
    img[300:500, 200:215] = (90, 140, 230)  # a blue capsule
    for cell in panel_cells(img)[:5]:
        cell[40:42, 10:200] = (31, 119, 180)  # a plotted line in five panels
    assert drawn(img) == (True, 5)
    assert viewer_crashed("Rerun has crashed.\ncreateBuffer failed, size (33554432) is too large")
    assert not viewer_crashed("")


@pytest.mark.browser
def test_recording_opens_in_headless_chromium(tmp_path):
    import psutil
    from playwright.sync_api import sync_playwright

    chromium = _chromium()
    if chromium is None:
        pytest.skip("no Chromium found (looked for " + ", ".join(CHROMIUM) + "); `.ci/run` installs Debian's "
                    "chromium with apt-get")
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("config", overrides=["experiment=paper_fig15", "scenario.duration=3", "progress=false",
                                           f"run_dir={tmp_path / 'run'}"])
    run(cfg)
    shot = tmp_path / "viewer.png"
    messages: list[str] = []
    console: list[str] = []
    with WebViewer(tmp_path / "run" / "run.rrd") as viewer:
        pids = list(viewer.pids)
        assert viewer.url.startswith("http://127.0.0.1:") and "renderer=webgl" in viewer.url
        with sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=chromium, headless=True, args=CHROMIUM_ARGS,
                viewport=VIEWPORT)
            try:
                page = browser.pages[0] if browser.pages else browser.new_page()
                page.on("pageerror", lambda e: messages.append(str(e)))
                page.on("console", lambda m: console.append(m.text))
                page.goto(viewer.url)
                deadline = time.monotonic() + LOAD_TIMEOUT_S
                while True:
                    time.sleep(2.0)
                    scene_ok, cells = drawn(_rgb(page.screenshot()))
                    text = page.inner_text("body")
                    loaded = any(LOADED in m for m in console)
                    if (loaded and scene_ok and cells >= N_PANELS) or viewer_crashed(text) \
                            or time.monotonic() > deadline:
                        break
                time.sleep(1.0)  # one more frame for the screenshot kept for inspection
                page.screenshot(path=str(shot))
            finally:
                browser.close()
        server = psutil.Process(pids[-1])
        cpu0 = sum(server.cpu_times()[:2])
        time.sleep(2.0)
        idle_cpu = sum(server.cpu_times()[:2]) - cpu0
    assert not viewer_crashed(text), text
    assert not [m for m in messages + console if "panicked" in m.lower()], messages
    assert any(LOADED in m for m in console), "the viewer never finished decoding the recording"
    assert any(WEBGL in m for m in console), "renderer=webgl was not honoured"
    scene_ok, cells = drawn(_rgb(shot.read_bytes()))
    assert scene_ok, f"the 3D view shows no box or arm; see {shot}"
    assert cells >= N_PANELS, f"only {cells} of {N_PANELS} time-series panels drawn; see {shot}"
    assert idle_cpu < 1.0, f"the idle viewer server used {idle_cpu:.2f} s of CPU in 2 s"
    for pid in pids:
        assert not psutil.pid_exists(pid), f"process {pid} ({psutil.Process(pid).name()}) left behind"
