"""SYNC and host heartbeat from the bus-timing process, with real processes on a real
cross-process bus (``udp_host``), and its fault paths: the timing process killed (the host
names the fault and stops the axes), the host stalled (the timing process stops the
heartbeat and the drives quick-stop by their own CiA 301 consumer-heartbeat watch, as real
drives do), a GIL stall of the host (nothing trips with the process; the drives trip with
SYNC and heartbeat in the host's thread).

References: CiA 301 (SYNC COB-ID 0x080 with no data; heartbeat 0x700 + node id, one byte
of NMT state, 0x05 = operational; EMCY 0x8130 = heartbeat/life guard error) and CiA 402
(abort connection option 3 = quick stop).
"""
from __future__ import annotations

import dataclasses
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from catheter_drake.yamlio import ConfigError, Where
from catheter_drake.devices.canopen_drives import drive as dr
from catheter_drake.devices.canopen_drives.axes import DEFAULT_AXES_FILE, load_axes
from catheter_drake.devices.canopen_drives.cia402 import State
from catheter_drake.devices.canopen_drives.drive import AxisGroup, FaultActive
from catheter_drake.devices.canopen_drives.emulator import DriveEmulator
from catheter_drake.devices.canopen_drives.timing import BusTiming, TimingError
from catheter_drake.systems.hardware_spec import load_devices
from test_canopen_drives import Sniffer   # noqa: E402  (this folder is on sys.path under pytest)

_chan = itertools.count()
CFG = load_axes()
HOST_HB = 0x700 + CFG.bus.host_node_id
CHILD = Path(__file__).with_name("bus_host_child.py")


def channel():
    return f"bus-timing-test-{os.getpid()}-{next(_chan)}"


def wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.005)


@pytest.fixture
def bench():
    ch = channel()
    sniff = Sniffer(ch, "udp_host", bitrate=CFG.bus.bitrate)
    emu = DriveEmulator.from_axes(CFG, ch, "udp_host").start()
    yield ch, emu, sniff
    emu.close()
    sniff.close()


def test_udp_host_links_processes_without_echo_and_keeps_channels_and_rates_apart():
    ch = channel()
    here = can.Bus(interface="udp_host", channel=ch, bitrate=1_000_000)
    other_rate = can.Bus(interface="udp_host", channel=ch, bitrate=500_000)
    other_chan = can.Bus(interface="udp_host", channel=ch + "-x", bitrate=1_000_000)
    try:
        code = ("import can,sys; b=can.Bus(interface='udp_host', channel=sys.argv[1], bitrate=1000000); "
                "b.send(can.Message(arbitration_id=0x123, data=b'\\x01\\x02\\x03', is_extended_id=False)); "
                "b.send(can.Message(arbitration_id=0x1ABCDEF0, data=b'', is_extended_id=True)); b.shutdown()")
        subprocess.run([sys.executable, "-c", code, ch], check=True, timeout=60)
        a, b = here.recv(5.0), here.recv(5.0)
        assert (a.arbitration_id, bytes(a.data), a.is_extended_id) == (0x123, b"\x01\x02\x03", False)
        assert (b.arbitration_id, b.dlc, b.is_extended_id) == (0x1ABCDEF0, 0, True)
        here.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        assert here.recv(0.3) is None                     # no echo of its own frame (as SocketCAN)
        assert other_rate.recv(0.1) is None and other_chan.recv(0.1) is None
    finally:
        for bus in (here, other_rate, other_chan):
            bus.shutdown()


def test_sync_and_heartbeat_come_from_the_timing_process(bench, caplog):
    ch, emu, sniff = bench
    caplog.set_level("INFO", logger="catheter_drake.devices.canopen_drives.timing")
    g = AxisGroup(CFG, ch, "udp_host").start()
    try:
        assert g.timing_mode == "process" and g.timing.pid not in (None, os.getpid())
        assert os.path.exists(f"/proc/{g.timing.pid}")
        line = [r.getMessage() for r in caplog.records if "bus-timing process pid" in r.getMessage()]
        assert line and any(w in line[0] for w in ("SCHED_FIFO", "nice", "normal scheduling"))
        g.enable()
        g.move_to([0.001, -0.0005, 0.0, 0.0], 0.01)
        cable, ins, _ = g.read_positions()
        # the measured positions are the goal to within one count (counts per metre of the axes file)
        assert abs(cable[0] - 0.001) <= 1 / CFG.axes[0].counts_per_metre
        assert abs(ins - 0.01) <= 1 / CFG.axes[4].counts_per_metre
        s0, t0 = g.sync_count, time.monotonic()
        time.sleep(0.5)
        s1, t1 = g.sync_count, time.monotonic()
        syncs = sniff.times(0x80, t0, t1)
        beats = sniff.times(HOST_HB, t0, t1)
        # the SYNCs the timing process counted are the SYNC frames on the bus (one each end in flight)
        assert abs(len(syncs) - (s1 - s0)) <= 2
        # one heartbeat every host_heartbeat_period / sync_period SYNCs
        ratio = round(CFG.bus.host_heartbeat_period / CFG.bus.sync_period)
        assert abs(len(beats) - len(syncs) / ratio) <= 2
        with sniff.lock:
            assert all(m.data == b"\x05" for _, m in sniff.frames if m.arbitration_id == HOST_HB)
        assert g.fault is None and not emu.events_of("emcy")
    finally:
        g.close()
    assert not os.path.exists(f"/proc/{g.timing.pid}") if g.timing else True


def test_killing_the_timing_process_stops_the_axes_with_a_named_fault(bench):
    ch, emu, _ = bench
    g = AxisGroup(CFG, ch, "udp_host").start()
    try:
        g.enable()
        pid = g.timing.pid
        t_kill = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: g.fault is not None, 2.0, "the host to see the timing process gone")
        assert g.fault.kind == dr.TIMING_LOST
        assert f"pid {pid}" in g.fault.detail and "signal 9" in g.fault.detail
        # the host itself quick-stopped every drive (before their own heartbeat watch ran out)
        wait_for(lambda: all(emu.events_of("cw_quick_stop", n, after=t_kill) for n in emu.drives), 2.0,
                 "a quick-stop controlword at every drive")
        assert all(emu.drives[n].state in (State.QUICK_STOP_ACTIVE, State.FAULT, State.FAULT_REACTION_ACTIVE)
                   for n in emu.drives)
        # and, a second line of defence, the drives' own watch on the host heartbeat ran out
        wait_for(lambda: all(e.detail == 0x8130 for n in emu.drives for e in emu.events_of("emcy", n, after=t_kill))
                 and all(emu.events_of("emcy", n, after=t_kill) for n in emu.drives),
                 CFG.bus.host_heartbeat_timeout + 2.0, "EMCY 0x8130 from every drive")
        with pytest.raises(FaultActive, match="bus-timing process ended.*reconnect"):
            g.acknowledge_fault()
        g.reconnect()                              # a new timing process; the axes stay disabled
        assert g.timing.pid != pid and g.fault is None and not g.enabled
    finally:
        g.close()


class Host:
    """The host (AxisGroup) in a child process (bus_host_child.py); its output lines are
    collected by a thread."""

    def __init__(self, ch, bus):
        import queue
        self.p = subprocess.Popen([sys.executable, str(CHILD), json.dumps({"channel": ch, "bus": bus})],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        self.pid = self.p.pid
        self.q = queue.Queue()
        threading.Thread(target=lambda: [self.q.put(line.strip()) for line in self.p.stdout], daemon=True).start()
        line = self.line("ready", 60.0).split()
        self.mode, self.timing_pid = line[1], int(line[2])

    def line(self, start, timeout):
        import queue
        end = time.monotonic() + timeout
        seen = []
        while True:
            try:
                line = self.q.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                self.p.kill()
                pytest.fail(f"no {start!r} line from the host process within {timeout} s (got {seen})")
            seen.append(line)
            if line.startswith(start):
                return line

    def ask(self, cmd, answer, timeout=30.0):
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()
        return self.line(answer, timeout)

    def faults(self):
        return json.loads(self.ask("faults", "faults").split(None, 1)[1])

    def close(self):
        os.kill(self.pid, signal.SIGCONT)
        self.p.stdin.close()
        self.p.wait(30)


def test_a_stalled_host_loses_its_heartbeat_and_the_drives_quick_stop_themselves(bench):
    ch, emu, sniff = bench
    stall = 0.3
    host = Host(ch, {"host_stall_timeout": stall})
    tpid = host.timing_pid
    try:
        assert host.mode == "process" and tpid != host.pid
        wait_for(lambda: all(d.state == State.OPERATION_ENABLED for d in emu.drives.values()), 5.0, "enabled drives")
        t_stop = time.monotonic()
        os.kill(host.pid, signal.SIGSTOP)            # the whole host process stalls, every thread
        consumer = CFG.bus.host_heartbeat_timeout
        wait_for(lambda: all(emu.events_of("emcy", n, after=t_stop) for n in emu.drives), stall + consumer + 3.0,
                 "EMCY from every drive")
        t_seen = time.monotonic()
        # CiA 301: the consumer-heartbeat event is EMCY 0x8130; 0x6007 = 3: quick stop
        assert all(e.detail == 0x8130 for n in emu.drives for e in emu.events_of("emcy", n, after=t_stop))
        assert all(d.state == State.QUICK_STOP_ACTIVE for d in emu.drives.values())
        assert not any(emu.events_of("cw_quick_stop", n, after=t_stop) for n in emu.drives)   # not the host's doing
        time.sleep(0.1)
        # the timing process is alive (SYNC goes on) but sends no heartbeat after the stall deadline
        assert os.path.exists(f"/proc/{tpid}") and len(sniff.times(0x80, t_seen)) > 0
        last_beat = max(sniff.times(HOST_HB, before=t_seen))
        assert last_beat - t_stop <= stall + 0.1
        assert not sniff.times(HOST_HB, after=last_beat + 1e-9)
        os.kill(host.pid, signal.SIGCONT)
        wait_for(lambda: any(k == dr.HOST_STALLED for k, _ in host.faults()), 10.0, "the host_stalled fault")
        detail = [d for k, d in host.faults() if k == dr.HOST_STALLED][0]
        assert "stopped the host heartbeat" in detail and f"allowed {1e3 * stall:.0f} ms" in detail
        # the operator's acknowledgement turns the heartbeat on again; the drives restart and enable
        t_ack = time.monotonic()
        host.ask("resume", "resumed")
        assert sniff.times(HOST_HB, after=t_ack)
        wait_for(lambda: all(d.state == State.OPERATION_ENABLED and d.operational for d in emu.drives.values()), 5.0,
                 "every drive operational and enabled again")
    finally:
        host.close()
    # the host closed its pipe: the timing process has ended with it
    wait_for(lambda: _ended(tpid), 5.0, "the timing process to end")


def _ended(pid):
    """The process is gone (or a zombie waiting for its parent)."""
    try:
        return open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def test_a_killed_host_takes_the_heartbeat_with_it_and_the_drives_quick_stop(bench):
    ch, emu, sniff = bench
    host = Host(ch, {})
    tpid = host.timing_pid
    try:
        wait_for(lambda: all(d.state == State.OPERATION_ENABLED for d in emu.drives.values()), 5.0, "enabled drives")
        t_kill = time.monotonic()
        os.kill(host.pid, signal.SIGKILL)            # no close(), no quick stop from the host
        host.p.wait(10)
        # its end of the pipe closed: the timing process stops at once, without waiting out the keep-alive
        wait_for(lambda: _ended(tpid), CFG.bus.host_stall_timeout, "the timing process to end")
        wait_for(lambda: all(d.state == State.QUICK_STOP_ACTIVE for d in emu.drives.values()),
                 CFG.bus.host_heartbeat_timeout + 3.0, "every drive quick-stopped by its own watch")
        assert {e.detail for n in emu.drives for e in emu.events_of("emcy", n, after=t_kill)} == {0x8130}
        assert not sniff.times(HOST_HB, after=t_kill + CFG.bus.host_heartbeat_timeout)
    finally:
        if host.p.poll() is None:
            host.close()


@pytest.mark.parametrize("timing, trips", [("process", False), ("thread", True)])
def test_a_gil_stall_of_the_host_trips_the_drives_only_with_timing_in_its_thread(bench, timing, trips):
    ch, emu, sniff = bench
    consumer = CFG.bus.host_heartbeat_timeout     # the drives' watch on the host heartbeat (0x1016), s
    host = Host(ch, {"timing": timing})
    try:
        assert host.mode == timing
        wait_for(lambda: all(d.state == State.OPERATION_ENABLED for d in emu.drives.values()), 5.0, "enabled drives")
        t0 = time.monotonic()
        held = float(host.ask(f"gil {(consumer + CFG.bus.host_stall_timeout) / 2}", "held").split()[1])
        assert consumer + 0.05 < held < CFG.bus.host_stall_timeout    # outlasts the drives' watch, not the keep-alive's
        time.sleep(0.1)
        beats = sniff.times(HOST_HB, t0 - 0.1)        # from before the stall to after it
        gaps = [b - a for a, b in zip(beats, beats[1:])]
        emcys = [e for n in emu.drives for e in emu.events_of("emcy", n, after=t0)]
        if trips:
            assert max(gaps) > consumer and emcys and all(e.detail == 0x8130 for e in emcys)
        else:
            assert max(gaps) < consumer and not emcys
            assert all(d.state == State.OPERATION_ENABLED for d in emu.drives.values())
            assert host.faults() == []
    finally:
        host.close()


def test_timing_fields_are_checked_with_file_field_and_value():
    where = Where("axes.yaml", "bus")
    for field, bad in (("timing", "fork"), ("timing", 3), ("host_stall_timeout", float("nan")),
                       ("host_stall_timeout", float("inf")), ("host_stall_timeout", 0.01),
                       ("timing_priority", 120), ("timing_priority", -1), ("host_heartbeat_timeout", 0.1)):
        b = dataclasses.replace(CFG.bus, **{field: bad})
        with pytest.raises(ConfigError, match=field) as e:
            b.validate(where)
        assert "axes.yaml" in str(e.value) and repr(bad) in str(e.value) or str(bad) in str(e.value)


def test_device_file_bus_overrides_take_a_timing_word_and_reject_garbage(tmp_path):
    axes = DEFAULT_AXES_FILE
    ok = tmp_path / "ok.yaml"
    ok.write_text(f"axes: {axes}\nbus: {{timing: thread, host_stall_timeout: 0.4}}\n")
    b = load_devices(ok).load_axes().bus
    assert (b.timing, b.host_stall_timeout) == ("thread", 0.4)
    for text, says in (("{timing: 1.5}", "must be a word"), ("{host_stall_timeout: soon}", "must be a finite number"),
                       ("{timing: sometimes}", "must be one of"), ("{host_stall_timeout: .nan}", "must be a finite number"),
                       ("{heartbeat_timeout: .inf}", "must be a finite number"), ("{missed_pdo_cycles: true}", "number")):
        bad = tmp_path / "bad.yaml"
        bad.write_text(f"axes: {axes}\nbus: {text}\n")
        with pytest.raises(ConfigError, match=says) as e:
            load_devices(bad).load_axes()
        assert "bad.yaml" in str(e.value)


def test_process_timing_is_refused_on_an_in_process_bus():
    cfg = dataclasses.replace(CFG, bus=dataclasses.replace(CFG.bus, timing="process"))
    g = AxisGroup(cfg, channel(), "virtual")
    with pytest.raises(dr.DriveError, match="bus.timing: process needs a bus that other processes reach"):
        g.start()
    g.close()


def test_a_timing_process_that_cannot_open_its_bus_says_why():
    for args, says in (({"interface": "no_such_interface", "channel": "x"}, "Unknown interface"),
                       ({"interface": "udp_host", "channel": "x", "bitrate": "fast"}, "invalid literal")):
        t = BusTiming(args, 0.01, 0.02, 127, 1.0)
        with pytest.raises(TimingError, match=f"cannot open the CAN bus for SYNC/heartbeat.*{says}"):
            t.start()
        assert t.proc.returncode == 2
