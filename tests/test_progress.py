"""Progress through tqdm: on a terminal a bar redrawn in place with the real-time factor
and an ETA; elsewhere one line per 10 % of the work (a run used to write one line of
carriage returns, 40 500 characters long, into a redirected stderr); counters for work of
unknown size (the identification's FE evaluations)."""
from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

from catheter_drake.progress import Progress

BIN = Path(sys.executable).parent


def test_not_a_terminal_gets_a_line_per_tenth():
    f = io.StringIO()
    p = Progress(60.0, "demo", "s", file=f)
    for k in range(1, 121):
        p.update_to(k * 0.5, f"{0.5:.2f}x real time")
    p.close()
    lines = f.getvalue().splitlines()
    assert "\r" not in f.getvalue()
    assert [int(re.match(r"demo:\s+(\d+)%", ln).group(1)) for ln in lines] == list(range(10, 101, 10))
    assert all(re.search(r"\[\d\d:\d\d<\d\d:\d\d, 0.50x real time\]$", ln) for ln in lines), lines
    assert all(len(ln) <= 100 for ln in lines)


def test_counter_of_unknown_work():
    f = io.StringIO()
    p = Progress(None, "fit", "FE evaluations", file=f, every=5)
    for k in range(1, 18):
        p.update_to(k)
    p.close()
    assert [int(re.match(r"fit: (\d+) FE evaluations", ln).group(1)) for ln in f.getvalue().splitlines()] == [1, 6, 11,
                                                                                                             16]


def test_disabled_writes_nothing():
    f = io.StringIO()
    p = Progress(10.0, "x", "s", enabled=False, file=f)
    p.update_to(5.0)
    p.close()
    assert f.getvalue() == ""


def test_run_scenario_redirected_progress_is_about_ten_short_lines(tmp_path):
    p = subprocess.run([str(BIN / "catheter-run-scenario"), "contact_force_rod", "--duration", "2", "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    bar = [ln for ln in p.stderr.splitlines() if ln.startswith("contact_force_rod:")]
    assert "\r" not in p.stderr
    assert 9 <= len(bar) <= 10 and "100%" in bar[-1], p.stderr
    assert all("x real time" in ln and len(ln) <= 100 for ln in bar), bar


def test_run_scenario_on_a_terminal_redraws_one_bar(tmp_path):
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))   # 40 rows, 120 columns
    p = subprocess.Popen([str(BIN / "catheter-run-scenario"), "contact_force_rod", "--duration", "1", "--out",
                          str(tmp_path)], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    out = b""
    try:
        while True:
            r, _, _ = select.select([master], [], [], 300)
            if not r:
                break
            try:
                chunk = os.read(master, 65536)
            except OSError:  # the pty closes when the process ends
                break
            if not chunk:
                break
            out += chunk
    finally:
        assert p.wait(timeout=300) == 0
        os.close(master)
    text = out.decode(errors="replace")
    assert text.count("\r") >= 2 and "contact_force_rod: 100%" in text and "x real time" in text, text[-2000:]
