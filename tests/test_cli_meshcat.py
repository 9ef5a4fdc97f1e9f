"""The Meshcat messages of ``catheter-run-scenario --meshcat`` as a user sees them: the URL
printed once (Drake's own log line of it suppressed), with the scenario's name and
duration; without --headless on a machine with no display, a line saying no browser could
be opened; the advice to use --realtime 1; and --keep-open serving the page until Enter."""
from __future__ import annotations

import os
import re
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

EXE = Path(sys.executable).parent / "catheter-run-scenario"


def _env():
    return {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER")}


def test_url_once_with_the_scenario_and_no_display_message(tmp_path):
    p = subprocess.run([str(EXE), "contact_force_rod", "--meshcat", "--duration", "0.5", "--quiet",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300, env=_env())
    assert p.returncode == 0, p.stderr[-3000:]
    both = p.stdout + p.stderr
    urls = re.findall(r"http://localhost:\d+", both)
    assert len(urls) == 1, both
    line = next(ln for ln in p.stdout.splitlines() if urls[0] in ln)
    assert line == f"Meshcat for contact_force_rod (0.5 s simulated): {urls[0]}", line
    assert "add --realtime 1 to watch it at real speed" in p.stdout
    assert "no browser could be opened (no display)" in p.stdout
    assert (tmp_path / "contact_force_rod.html").is_file()


def test_headless_opens_no_browser_and_realtime_run_has_no_advice(tmp_path):
    p = subprocess.run([str(EXE), "contact_force_rod", "--meshcat", "--headless", "--realtime", "1",
                        "--duration", "0.3", "--quiet", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, env=_env())
    assert p.returncode == 0, p.stderr[-3000:]
    assert "no browser could be opened" not in p.stdout and "--realtime 1" not in p.stdout, p.stdout


def test_keep_open_serves_the_page_until_enter(tmp_path):
    p = subprocess.Popen([str(EXE), "contact_force_rod", "--meshcat", "--headless", "--keep-open", "--duration",
                          "0.3", "--quiet", "--out", str(tmp_path)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=_env())
    try:
        lines = []
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            ln = p.stdout.readline()
            if not ln:
                break
            lines.append(ln)
            if "press Enter to close it" in ln:
                break
        assert any("press Enter" in ln for ln in lines), "".join(lines) + p.stderr.read()[-2000:]
        url = re.search(r"http://localhost:\d+", "".join(lines)).group(0)
        assert (tmp_path / "contact_force_rod.summary.json").is_file()      # the run has ended
        time.sleep(1.0)
        assert p.poll() is None                                            # and the server is still up
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and b"meshcat" in r.read().lower()
        p.stdin.write("\n")
        p.stdin.flush()
        assert p.wait(timeout=60) == 0
    finally:
        if p.poll() is None:
            p.kill()
