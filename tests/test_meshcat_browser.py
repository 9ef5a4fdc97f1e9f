"""A real browser renders the live Meshcat page and the saved HTML replay of a short
closed-loop run in contact, and the screenshots show the catheter and a contact arrow.

Checked from pixels: the catheter is drawn opaque green (hue ~120 deg) and the contact
arrows magenta-to-red (hue 300-360 deg), colours nothing else in the scene has (tube and
obstacles are grey, the FE model translucent blue, the tip trace yellow). A negative
control hides the arrows on the live page and checks the arrow-colour count drops to ~0,
so the count measures the arrows and not something else.

Needs the Debian package ``chromium`` (DESIGN.md section 7); skipped without it.
"""
import os
import re
import shutil
import signal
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


def chromium(url: str, output: list[str], ok, attempts: int = 3, timeout: float = 75.0):
    """Run headless Chromium (DESIGN.md section 7 flags) with ``output`` flags on ``url``
    until ``ok(process)`` holds. With the virtual-time budget alone, Chromium 156 often
    never wrote the screenshot of a WebGL page (two runs in three on an idle machine):
    ``--run-all-compositor-stages-before-draw`` makes the compositor draw each frame
    within virtual time, so a screenshot is taken of a drawn frame and the same page gives
    the same pixels. A hung attempt is still killed after ``timeout`` and retried."""
    err = ""
    for _ in range(attempts):
        # (a hung Chromium's helper processes outlive the browser process and keep writing
        # to the profile: the whole process group is killed, and the profile's clean-up
        # tolerates what they left)
        with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as profile:
            cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                   "--disable-background-networking", "--disable-component-update", "--disable-sync",
                   f"--user-data-dir={profile}", "--enable-unsafe-swiftshader", "--virtual-time-budget=10000",
                   "--run-all-compositor-stages-before-draw",
                   "--window-size=800,600", *output, url]
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
            try:
                out, errout = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.communicate()
                err = f"timed out after {timeout} s"
                continue
            finally:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)   # helpers left behind by a browser that exited
                except ProcessLookupError:
                    pass
            p = subprocess.CompletedProcess(cmd, proc.returncode, out, errout)
        if p.returncode == 0 and ok(p):
            return p
        err = p.stderr.decode()[-1500:]
    raise AssertionError(f"chromium {output} of {url} failed {attempts} times: {err}")


def screenshot(url: str, png: Path) -> np.ndarray:
    chromium(url, [f"--screenshot={png}"], lambda p: png.exists())
    return np.asarray(Image.open(png).convert("RGB"), float) / 255.0


def dom(url: str) -> str:
    """The page's DOM after the virtual-time budget (``--dump-dom``)."""
    return chromium(url, ["--dump-dom"], lambda p: b"<body" in p.stdout).stdout.decode()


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
    (out / "drake_static.html").write_text(mc.StaticHtml())   # Drake's page as is: the negative control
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


def test_html_replay_plays_on_load_with_the_controls_open(run):
    """The viewer's own state (dat.gui closed flag, animator.playing, its tracks), as the
    replay page mirrors it on <body data-*>, read from the DOM of a real browser."""
    mc, r, out = run
    body = re.search(r"<body[^>]*>", dom(r.html_path.as_uri())).group(0)
    assert 'data-controls="open"' in body, body
    assert 'data-animation="playing"' in body, body
    assert int(re.search(r'data-tracks="(\d+)"', body).group(1)) > 0, body


def dark(img):
    return img.max(axis=-1) < 0.2


def test_html_replay_draws_the_legend_and_the_open_controls(run):
    """Pixels: the open controls panel (dat.gui's dark background, top right) and the
    legend's text and swatches (bottom left) against Drake's own StaticHtml of the same
    recording, which has neither."""
    mc, r, out = run
    ours = screenshot(r.html_path.as_uri(), out / "replay_legend.png")
    drake = screenshot((out / "drake_static.html").as_uri(), out / "drake_static.png")
    h, w = ours.shape[:2]
    panel = (slice(0, h // 2), slice(w - 260, w))
    legend = (slice(h - 170, h), slice(0, 340))    # (seven rows, bottom left)
    assert dark(ours[panel]).sum() > dark(drake[panel]).sum() + 5000, (dark(ours[panel]).sum(), dark(drake[panel]).sum())
    assert dark(ours[legend]).sum() > dark(drake[legend]).sum() + 300, (dark(ours[legend]).sum(),
                                                                        dark(drake[legend]).sum())
    cat_ours, _ = counts(ours[legend])
    cat_drake, _ = counts(drake[legend])
    assert cat_ours >= cat_drake + 100        # the catheter's green swatch (22 x 10 px)
