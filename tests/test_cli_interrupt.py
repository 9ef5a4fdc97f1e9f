"""Ctrl-C on ``catheter-run-scenario``: SIGINT sent to the command's process group (as a
terminal does, so the plant's forked FE worker gets it too) while it simulates stops the
run cleanly: exit status 130, no traceback from either process, the log finished (end
record) under its final name, and the summary of what ran written."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from catheter_drake.systems.logger import read_log

BIN = Path(sys.executable).parent


@pytest.mark.parametrize("presses", ["once", "twice", "again while exiting"])
def test_ctrl_c_stops_cleanly_and_keeps_what_ran(tmp_path, presses):
    """``twice``: Ctrl-C twice in quick succession (the second reaches the parent mid-step
    or while it writes its files, and the worker, which inherited the parent's handler
    when it was forked). ``again while exiting``: the second once the command has said it
    was interrupted (it reached the exit, where the worker is stopped at interpreter exit)."""
    out = tmp_path / "runs"
    partial = out / "contact_force_rod.log.jsonl.partial"
    p = subprocess.Popen([str(BIN / "catheter-run-scenario"), "contact_force_rod", "--out", str(out),
                          "--duration", "120"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.2)
            if partial.exists() and partial.read_text().count("\n") >= 21:  # header + 1 s of samples
                break
        assert p.poll() is None, p.stderr.read()[-3000:]
        os.killpg(p.pid, signal.SIGINT)
        head = ""
        if presses == "twice":
            time.sleep(0.02)
            os.killpg(p.pid, signal.SIGINT)
        elif presses == "again while exiting":
            while "interrupted at t = " not in head:
                line = p.stderr.readline()
                assert line, head
                head += line
            os.killpg(p.pid, signal.SIGINT)
        stdout, stderr = p.communicate(timeout=120)
        stderr = head + stderr
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, (stdout[-2000:], stderr[-3000:])
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr[-3000:]
    assert "interrupted at t = " in stderr
    log = out / "contact_force_rod.log.jsonl"
    assert not partial.exists()
    header, samples, end = read_log(log)
    assert end is not None and end["interrupted"] is True
    summary = json.loads((out / "contact_force_rod.summary.json").read_text())
    assert summary["interrupted"] is True
    t_last = samples[-1]["t"]
    assert 0.5 <= summary["sim_time_s"] < 120 and abs(summary["sim_time_s"] - t_last) < 0.1
    assert summary["samples"] == len(samples)
    assert "true error (mm)" in stdout and "interrupted" in stdout
