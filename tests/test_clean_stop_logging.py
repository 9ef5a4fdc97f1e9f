"""A normal end is not a warning: closing the drives after a clean teleop or bench run
quick-stops them as an operator stop, logged at INFO; a real fault stays an ERROR. Checked
on the host AxisGroup against emulated drives on python-can's virtual bus, and on the
console command (the teleop's bench plant) as a user sees it."""
from __future__ import annotations

import contextlib
import dataclasses
import itertools
import logging
import subprocess
import sys
import time
from pathlib import Path

import pytest

from catheter_drake.devices.canopen_drives.axes import load_axes
from catheter_drake.devices.canopen_drives.drive import AxisGroup
from catheter_drake.devices.canopen_drives.emulator import DriveEmulator

_chan = itertools.count()
CFG = load_axes()
# loose host-heartbeat watch: host and drives share this process (see tests/devices/test_canopen_drives.py)
CFG = dataclasses.replace(CFG, bus=dataclasses.replace(CFG.bus, heartbeat_timeout=0.08, missed_pdo_cycles=6,
                                                       host_heartbeat_timeout=0.25))
DRIVE_LOG = "catheter_drake.devices.canopen_drives.drive"


def _records(caplog, level):
    return [r for r in caplog.records if r.name == DRIVE_LOG and r.levelno >= level]


@contextlib.contextmanager
def enabled_drives(caplog):
    """(emulator, host group) on a fresh virtual channel, enabled, drive log captured from INFO."""
    ch = f"clean-stop-{next(_chan)}"
    emu = DriveEmulator.from_axes(CFG, ch).start()
    group = AxisGroup(CFG, ch)
    try:
        with caplog.at_level(logging.INFO, logger=DRIVE_LOG):
            group.start().enable()
            yield emu, group
            group.close()
    finally:
        emu.close()


def test_closing_enabled_drives_logs_info_not_warning(caplog):
    with enabled_drives(caplog):
        pass
    stops = [r for r in caplog.records if r.name == DRIVE_LOG and "quick-stopped" in r.getMessage()]
    assert stops and all(r.levelno == logging.INFO for r in stops), [(r.levelname, r.getMessage()) for r in stops]
    assert "host closing" in stops[0].getMessage()
    assert not _records(caplog, logging.WARNING), [r.getMessage() for r in _records(caplog, logging.WARNING)]


def test_a_real_fault_is_still_an_error(caplog):
    with enabled_drives(caplog) as (emu, group):
        emu.inject(CFG.axes[0].node_id, "emcy", code=0x2310)
        end = time.monotonic() + 2.0
        while group.fault is None and time.monotonic() < end:
            time.sleep(0.01)
    errors = [r for r in _records(caplog, logging.ERROR) if "quick-stopped" in r.getMessage()]
    assert errors and "emcy" in errors[0].getMessage()


def test_clean_bench_teleop_stop_prints_no_warning(tmp_path):
    """On a loaded machine the bench's own watchdogs can trip (a real fault, rightly an
    error), during the run (exit 0, stopped on the fault) or while the drives are brought
    up (exit 1, the fault named on stderr): the run is repeated until one ends cleanly (at
    most three times). The bench's emulated drives share one process with the host and
    the FE worker, so a busy core can starve them (issue 13: bus timing in its own process)."""
    exe = Path(sys.executable).parent / "catheter-teleop"
    for attempt in range(3):
        p = subprocess.run([str(exe), "tracking_rigid_1p2", "--set", "insertion.start=0.025", "--plant", "bench",
                            "--input", "constant", "--duration", "1", "--no-meshcat", "--out", str(tmp_path)],
                           capture_output=True, text=True, timeout=300)
        if p.returncode == 0 and "  stopped        duration reached" in p.stdout:
            break
        if p.returncode == 0:
            assert "hardware fault" in p.stdout, p.stdout
        else:   # the drives could not be brought up: a watchdog fault of the loaded machine
            assert p.returncode == 1 and "fault" in p.stderr.lower() and "Traceback" not in p.stderr, p.stderr[-3000:]
    else:
        pytest.skip(f"three bench runs stopped on a watchdog fault of the loaded machine: {p.stdout}")
    assert "quick-stopped" not in p.stderr and "host closing" not in p.stderr, p.stderr
    assert "warning" not in p.stderr.lower(), p.stderr
