"""The run log survives SIGKILL mid-run: a real run in a subprocess, killed with kill -9
while it simulates, leaves a log (under its temporary name, ``<log>.partial``) whose every
complete line parses, with the header and samples up to (about) the moment of the kill;
the previous run's log under the final name is left as it was."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from catheter_drake.systems.logger import read_log

ROOT = Path(__file__).resolve().parent.parent


def _children(pid: int) -> list[int]:
    """PIDs of the live children of ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    if int(f.read().rsplit(")", 1)[1].split()[1]) == pid:
                        out.append(int(d))
            except (OSError, ValueError, IndexError):
                pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_log_survives_sigkill(tmp_path):
    previous = tmp_path / "killed.log.jsonl"
    previous.write_text('{"kind": "header", "scenario": "previous run"}\n')
    log = tmp_path / "killed.log.jsonl.partial"
    cmd = [sys.executable, "-m", "catheter_drake.cli.run_scenario", "contact_force_rod", "--out", str(tmp_path),
           "--name", "killed", "--duration", "60", "--quiet"]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90
        n = 0
        while time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.2)
            if log.exists():
                n = log.read_text().count("\n")
                if n >= 12:          # header + >= 11 samples (0.5 s of simulated time at 20 Hz)
                    break
        assert p.poll() is None, p.stderr.read().decode()[-2000:]
        assert n >= 12
        workers = _children(p.pid)            # the simulated robot's forked FE worker
        os.kill(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL
    # the worker notices its parent is gone and exits (no orphan left holding memory)
    assert workers, "expected the plant's worker process"
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not any(_alive(w) for w in workers), f"orphaned workers {workers}"
    assert previous.read_text() == '{"kind": "header", "scenario": "previous run"}\n'
    header, samples, end = read_log(log)
    assert header["kind"] == "header" and header["scenario"] == "killed"
    assert end is None                                  # killed: no end record
    assert len(samples) >= n - 1
    t = [s["t"] for s in samples]
    assert t == sorted(t) and t[0] == 0.0 and all(abs(b - a - 0.05) < 1e-9 for a, b in zip(t, t[1:]))
    for s in samples:                                    # complete records
        assert len(s["tip_position"]) == 3 and len(s["cable_displacement"]) == 4
    # every line but possibly a cut last one is valid JSON
    lines = log.read_text().split("\n")
    for line in lines[:-2]:
        json.loads(line)
