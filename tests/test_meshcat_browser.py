"""A real browser renders the live Meshcat page and the saved HTML replay of a short
closed-loop run in contact, and the screenshots show the catheter and a contact arrow.

Checked from pixels: the catheter is drawn opaque green (hue ~120 deg) and the contact
arrows magenta-to-red (hue 300-360 deg), colours nothing else in the scene has (tube and
obstacles are grey, the FE model translucent blue, the tip trace yellow). A negative
control hides the arrows on the live page and checks the arrow-colour count drops to ~0,
so the count measures the arrows and not something else.

Needs the Debian package ``chromium`` (DESIGN.md section 7); skipped without it.
"""
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from catheter_drake.scenario import load_scenario
from catheter_drake.systems.run import run_scenario

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install -y chromium)")


def screenshot(url: str, png: Path, attempts: int = 3, timeout: float = 75.0) -> np.ndarray:
    """Headless Chromium screenshot (DESIGN.md section 7 flags). Measured here: a render takes
    10-30 s, but on a loaded machine headless Chromium sometimes never returns (same page,
    same flags, next try fine), so a hung attempt is killed after ``timeout`` and retried."""
    err = ""
    for _ in range(attempts):
        with tempfile.TemporaryDirectory() as profile:
            cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                   "--disable-background-networking", "--disable-component-update", "--disable-sync",
                   f"--user-data-dir={profile}", "--enable-unsafe-swiftshader", "--virtual-time-budget=10000",
                   "--window-size=800,600", f"--screenshot={png}", url]
            try:
                p = subprocess.run(cmd, capture_output=True, timeout=timeout)
            except subprocess.TimeoutExpired:
                err = f"timed out after {timeout} s"
                continue
        if p.returncode == 0 and png.exists():
            return np.asarray(Image.open(png).convert("RGB"), float) / 255.0
        err = p.stderr.decode()[-1500:]
    raise AssertionError(f"chromium screenshot of {url} failed {attempts} times: {err}")


def hsv(img):
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    mx, mn = img.max(axis=-1), img.min(axis=-1)
    d = np.where(mx - mn > 1e-9, mx - mn, 1.0)
    h = np.where(mx == r, ((g - b) / d) % 6, np.where(mx == g, (b - r) / d + 2, (r - g) / d + 4)) * 60.0
    s = np.where(mx > 0, (mx - mn) / np.where(mx > 0, mx, 1), 0.0)
    return h, s, mx


def counts(img):
    h, s, v = hsv(img)
    strong = (s > 0.5) & (v > 0.25)
    catheter = strong & (h > 95) & (h < 145)
    arrow = strong & ((h > 290) | (h < 8))
    return int(catheter.sum()), int(arrow.sum())


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    from pydrake.geometry import Meshcat, MeshcatParams
    out = tmp_path_factory.mktemp("meshcat")
    mc = Meshcat(MeshcatParams(host="localhost"))
    assert mc.web_url().startswith("http://localhost:")
    sc = load_scenario("contact_force_rod", {"plant.tracker.noise_rms": 0.0})
    r = run_scenario(sc, out, meshcat=mc, duration=2.0, progress=False)
    assert r.summary["contact_force_estimated_final_N"] > 0      # the FE model is in contact at the end
    return mc, r, out


def test_live_page_shows_catheter_and_contact_arrow(run):
    mc, r, out = run
    cat, arrow = counts(screenshot(mc.web_url(), out / "live.png"))
    assert cat > 800, cat
    assert arrow > 40, arrow
    mc.SetProperty("/catheter_drake/contacts", "visible", False)   # negative control
    cat2, arrow2 = counts(screenshot(mc.web_url(), out / "live_no_arrows.png"))
    assert cat2 > 800 and arrow2 < 0.1 * arrow, (cat2, arrow2, arrow)
    mc.SetProperty("/catheter_drake/contacts", "visible", True)


def test_html_replay_shows_catheter_and_contact_arrow(run):
    mc, r, out = run
    html = r.html_path.read_text()
    assert "<html" in html.lower() and "animation" in html.lower()
    cat, arrow = counts(screenshot(r.html_path.as_uri(), out / "replay.png"))
    assert cat > 800, cat
    assert arrow > 40, arrow
