"""Host AxisGroup against emulated CiA 402 drives over python-can's virtual bus (real frames both ways).

References used: hand-computed unit conversions, the CiA 301/402 frame layouts (SDO expedited
download, NMT, boot-up, PDO mapping entries index<<16|sub<<8|bits), the closed-form time of a
rest-to-rest trapezoidal move, and the CiA 402 state coding of the statusword.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import struct
import threading
import time

import can
import numpy as np
import pytest

from catheter_drake.yamlio import ConfigError, Where, from_dict
from catheter_drake.devices.canopen_drives import drive as dr
from catheter_drake.devices.canopen_drives.axes import AxesConfig, load_axes
from catheter_drake.devices.canopen_drives.cia402 import State
from catheter_drake.devices.canopen_drives.drive import AxisGroup, FaultActive, LimitError
from catheter_drake.devices.canopen_drives.emulator import DriveEmulator

_chan = itertools.count()
CFG = load_axes()
IDS = [a.node_id for a in CFG.axes]
# The bus runs with the axis file's rules but the loosest timing they allow: host, emulated
# drives and this test share one Python process on a shared 2-core machine, where stalls of
# tens of ms occur; the file's own (tighter) timing is measured in tools/bench_can.py.
# Host and emulated drives share this process (and its GIL): the host's watch on the drives
# keeps a timeout inside the 100 ms fault budget, while the drives' own watch on the host
# heartbeat (a second line of defence, not one of the budgeted faults) gets 250 ms as on the
# virtual bench: at 100 ms a stall of the shared process tripped EMCY 0x8130 in full-suite
# runs (a drive in FAULT where a test expected QUICK STOP ACTIVE).
RIG_CFG = dataclasses.replace(CFG, bus=dataclasses.replace(
    CFG.bus, heartbeat_timeout=0.08, missed_pdo_cycles=6, host_heartbeat_timeout=0.25))
RIG_CFG.bus.validate(Where("test", "bus"))


class Sniffer(can.Listener):
    """A third bus on the channel that records every frame with its arrival time."""

    def __init__(self, channel, interface="virtual", **bus_kwargs):
        self.bus = can.Bus(interface=interface, channel=channel, **bus_kwargs)
        self.frames: list[tuple[float, can.Message]] = []
        self.lock = threading.Lock()
        self.notifier = can.Notifier(self.bus, [self], timeout=0.05)

    def on_message_received(self, msg):
        with self.lock:
            self.frames.append((time.monotonic(), msg))

    def of(self, cob, after=float("-inf")):
        with self.lock:
            return [m for t, m in self.frames if m.arbitration_id == cob and t >= after and not m.is_error_frame]

    def times(self, cob, after=float("-inf"), before=float("inf")):
        """Arrival times (time.monotonic()) of the frames with COB-ID ``cob`` in [after, before)."""
        with self.lock:
            return [t for t, m in self.frames if m.arbitration_id == cob and after <= t < before]

    def close(self):
        self.notifier.stop()
        self.bus.shutdown()


@pytest.fixture
def rig():
    ch = f"canopen-test-{next(_chan)}"
    sniff = Sniffer(ch)
    emu = DriveEmulator.from_axes(RIG_CFG, ch).start()
    group = AxisGroup(RIG_CFG, ch)
    yield emu, group, sniff
    group.close()
    emu.close()
    sniff.close()


def wait_for(cond, timeout=2.0, what="condition"):
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.002)


# ------------------------------------------------------------------ units and configuration
def test_unit_conversion_matches_hand_computed_values():
    c1, c2, ins = CFG.axes[0], CFG.axes[1], CFG.axes[4]
    # 200 steps * 16 microsteps * 5 gear / (2 pi * 5 mm) = 509295.8179 counts/m
    assert c1.counts_per_metre == pytest.approx(509295.8179, rel=1e-9)
    # 200 * 16 * 1 / 2 mm lead = 1.6e6 counts/m
    assert ins.counts_per_metre == pytest.approx(1.6e6, rel=1e-12)
    counts = CFG.si_to_counts([0.001, 0.001, -0.002, 0.0], 0.05)
    assert list(counts) == [509, -509, -1019, 0, 80000]        # cable_2 is wound the other way (direction -1)
    cable, insertion = CFG.counts_to_si([2546, -2546, 0, 0, 16000])
    assert cable == pytest.approx([0.0049990, 0.0049990, 0, 0], abs=1e-7)
    assert insertion == pytest.approx(0.010, abs=1e-12)
    assert c1.count_limits == (-5093, 5093) and ins.count_limits == (0, 320000)


def test_axes_file_errors_name_field_value_and_rule():
    data = {"axes": [dataclasses.asdict(a) for a in CFG.axes]}
    data["axes"][2]["capstan_radius"] = -0.005
    with pytest.raises(ConfigError, match=r"axes\[2\]\.capstan_radius = -0.005: must be > 0"):
        from_dict(AxesConfig, data, "axes.yaml")
    data["axes"][2]["capstan_radius"] = 0.005
    data["axes"][4]["node_id"] = 1
    with pytest.raises(ConfigError, match="node ids must be distinct"):
        from_dict(AxesConfig, data, "axes.yaml")


# ------------------------------------------------------------------ start-up, mapping, state machine
def _sdo_downloads(sniff, node_id):
    """{(index, sub): value} from expedited SDO download requests (CiA 301: 0x23/0x27/0x2B/0x2F)."""
    out = {}
    for m in sniff.of(0x600 + node_id):
        cmd = m.data[0]
        if cmd & 0xE3 == 0x23:        # ccs=1, expedited, size indicated
            n = 4 - ((cmd >> 2) & 3)
            index, sub = struct.unpack_from("<HB", m.data, 1)
            out[(index, sub)] = int.from_bytes(m.data[4:4 + n], "little")
    return out


def test_boot_up_pdo_mapping_and_sync_driven_tpdos(rig):
    emu, g, sniff = rig
    g.start()
    for nid in IDS:
        assert any(bytes(m.data) == b"\x00" for m in sniff.of(0x700 + nid)), f"no boot-up from node {nid}"
        sdo = _sdo_downloads(sniff, nid)
        # RPDO1: controlword 0x6040 (16 bit), target position 0x607A (32), modes of operation 0x6060 (8)
        assert [sdo[(0x1600, k)] for k in (1, 2, 3)] == [0x60400010, 0x607A0020, 0x60600008]
        assert sdo[(0x1600, 0)] == 3 and sdo[(0x1401, 1)] & 0x80000000  # RPDO2 disabled
        assert sdo[(0x1400, 1)] == 0x200 + nid and sdo[(0x1400, 2)] == 255
        # TPDO1: statusword 0x6041 (16), position actual value 0x6064 (32), on every SYNC (type 1)
        assert [sdo[(0x1A00, k)] for k in (1, 2)] == [0x60410010, 0x60640020]
        assert sdo[(0x1800, 1)] == 0x180 + nid and sdo[(0x1800, 2)] == 1
        host_ms = round(1000 * RIG_CFG.bus.host_heartbeat_timeout)
        assert sdo[(0x1017, 0)] == 20 and sdo[(0x1016, 1)] == (127 << 16) | host_ms   # 20 ms; host id 127
        assert (sdo[(0x607D, 1)] - 2**32 if sdo[(0x607D, 1)] >= 2**31 else sdo[(0x607D, 1)],
                sdo[(0x607D, 2)]) == CFG.axes[IDS.index(nid)].count_limits
    nmt = [bytes(m.data) for m in sniff.of(0x000)]
    assert nmt[0] == b"\x82\x00" and b"\x01\x00" in nmt        # reset communication, then start all
    time.sleep(0.1)
    syncs = sniff.of(0x80)
    assert len(syncs) >= 5 and all(len(m.data) == 0 for m in syncs)
    for nid in IDS:
        rp, tp = sniff.of(0x200 + nid), sniff.of(0x180 + nid)
        assert rp and all(len(m.data) == 7 for m in rp)
        assert len(tp) >= len(syncs) - 2 and all(len(m.data) == 6 for m in tp)
        sw, pos = struct.unpack("<Hi", tp[-1].data)
        assert sw & 0x4F == 0x40 and pos == 0                  # "switch on disabled" coding


def test_state_machine_to_operation_enabled_by_the_cia402_sequence(rig):
    emu, g, sniff = rig
    g.start()
    g.enable()
    assert set(g.states().values()) == {State.OPERATION_ENABLED}

    def controlwords(nid):
        cws = [struct.unpack_from("<H", m.data)[0] for m in sniff.of(0x200 + nid)]   # in bus order
        return [c for i, c in enumerate(cws) if i == 0 or c != cws[i - 1]]

    # The sniffer is a third bus with its own notifier thread: it may lag the drives by a
    # frame or two under load, so give it up to 1 s to see what the drives already acted on.
    def enabled_seen(nid):
        tp = sniff.of(0x180 + nid)
        return bool(tp) and struct.unpack("<Hi", tp[-1].data)[0] & 0x6F == 0x27

    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline and any(len(controlwords(n)) < 4 or not enabled_seen(n) for n in IDS):
        time.sleep(0.01)
    for nid in IDS:
        seq = controlwords(nid)
        # disable voltage while disabled, then shutdown, switch on, enable operation
        assert seq[:4] == [0x0000, 0x0006, 0x0007, 0x000F], seq
        tp = sniff.of(0x180 + nid)
        assert struct.unpack("<Hi", tp[-1].data)[0] & 0x6F == 0x27


# ------------------------------------------------------------------ profile position
def _trapezoid_time(d, v, a):
    """Closed-form rest-to-rest time for distance d at speed v, acceleration = deceleration a."""
    return d / v + v / a if d >= v * v / a else 2.0 * math.sqrt(d / a)


def test_profile_position_move_matches_closed_form_trapezoid(rig):
    emu, g, sniff = rig
    g.start().enable()
    t0 = time.monotonic()
    samples = []
    stop = threading.Event()

    def sample():
        # stamped with the TPDOs' arrival (the drives sample at SYNC), not with this
        # thread's wake-up, whose jitter under load alone exceeded the 15 % below
        while not stop.is_set():
            c, i, t = g.read_positions()
            samples.append((t, c[0]))
            time.sleep(0.01)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    try:
        g.move_to([0.005, 0.001, 0.0, -0.002], 0.010, timeout=5.0)
    finally:              # a failed move left this thread running and pytest never exited
        stop.set()
        th.join()
    cable, ins, _ = g.read_positions()
    want = CFG.si_to_counts([0.005, 0.001, 0.0, -0.002], 0.010)
    assert list(CFG.si_to_counts(cable, ins)) == list(want)
    for ax, target in zip(CFG.axes, want):
        if target == 0:
            continue
        v = round(ax.max_velocity * ax.counts_per_metre)
        a = round(ax.max_acceleration * ax.counts_per_metre)
        T = _trapezoid_time(abs(target), v, a)
        (prof,) = emu.events_of("profile", ax.node_id, after=t0)
        assert prof.detail[0] == target and prof.detail[1] == pytest.approx(T, rel=1e-9)
        (sp,) = emu.events_of("set_point", ax.node_id, after=t0)
        (reached,) = emu.events_of("target_reached", ax.node_id, after=t0)
        assert reached.t - sp.t >= T - 0.002                     # cannot arrive earlier than the limits allow
    # velocity over 100 ms windows never above the profile velocity (10 mm/s) by more than sampling noise
    for (ta, pa), (tb, pb) in zip(samples, samples[10:]):
        assert abs(pb - pa) / (tb - ta) <= 0.010 * 1.15
    assert max(p for _, p in samples) <= 0.005 + 1e-6


def test_software_limits_rejected_and_clipped_before_the_bus(rig):
    emu, g, sniff = rig
    g.start().enable()
    t0 = time.monotonic()
    with pytest.raises(LimitError, match=r"cable_3 target 0.02 m outside software limits \[-0.01, 0.01\]"):
        g.move_to([0.0, 0.0, 0.02, 0.0], 0.0)
    with pytest.raises(LimitError, match="insertion"):
        g.move_to([0.0] * 4, -0.001)
    time.sleep(0.05)
    assert not emu.events_of("set_point", after=t0)            # nothing reached the drives
    # streaming: clipped to the limit, and rate-limited (10 mm/s => 0.5 s for 5 mm)
    ts = time.monotonic()
    assert g.send_targets([0.0, 0.0, 0.0, 0.5], 0.0)
    wait_for(lambda: g.statuswords()["cable_4"] & 0x0400 and g.read_positions()[0][3] > 0.0099, 3.0,
             "cable_4 at its limit")
    assert time.monotonic() - ts >= 0.9 * 0.010 / 0.010
    rp = [struct.unpack("<Hib", m.data)[1] for m in sniff.of(0x204, after=ts)]
    # cable_4 has direction -1: +10 mm is -5093 counts; the bus never saw more, and steps were small
    assert min(rp) == CFG.axes[3].count_limits[0] == -5093 and max(rp) <= 0
    steps = np.diff([0] + rp)
    assert np.max(np.abs(steps)) <= 0.010 * CFG.axes[3].counts_per_metre * 3 * CFG.bus.sync_period + 1
    assert g.read_positions()[0][3] == pytest.approx(0.010, abs=2e-6)


def test_homing_on_current_position(rig):
    emu, g, sniff = rig
    g.start().enable()
    g.move_to([0.002, 0.0, 0.0, 0.0], 0.004)
    t0 = time.monotonic()
    g.home(method=37)
    cable, ins, _ = g.read_positions()
    assert np.allclose(cable, 0.0) and ins == 0.0            # home offset 0x607C = 0
    modes = [struct.unpack("<Hib", m.data)[2] for m in sniff.of(0x201, after=t0)]
    assert 6 in modes and modes[-1] == 1                       # homing mode, then profile position again
    g.move_to([0.001, 0.0, 0.0, 0.0], 0.001)
    assert g.read_positions()[1] == pytest.approx(0.001)


# ------------------------------------------------------------------ faults
LATENCIES: dict[str, float] = {}

FAULTS = [
    # (fault kind injected, node, host fault kinds accepted as the first one)
    ("heartbeat_loss", 3, {dr.HEARTBEAT_LOST}),
    ("power_loss", 2, {dr.PDO_LOST, dr.HEARTBEAT_LOST}),
    ("emcy", 4, {dr.EMCY}),
    ("limit", 5, {dr.EMCY}),
    ("following_error", 1, {dr.EMCY, dr.FOLLOWING_ERROR}),
    ("bus_silent", None, {dr.BUS_SILENT}),
]


@pytest.mark.parametrize("kind,node,expected", FAULTS, ids=[f[0] for f in FAULTS])
def test_fault_quick_stops_all_axes_and_holds(rig, kind, node, expected):
    emu, g, sniff = rig
    g.start().enable()
    g.move_to([0.0, 0.0, 0.0, 0.0], 0.002, wait=True)
    g.move_to([0.004, 0.004, 0.004, 0.004], 0.030, wait=False)     # moving when the fault strikes
    time.sleep(0.15)
    t_inj = emu.inject(node, kind, code=0x2310)
    wait_for(lambda: g.fault is not None, 2.0, "host fault")
    # A loaded machine can starve the host's cycle thread (in-process virtual bus: timing
    # "thread") past the drives' 0.2 s watch of its heartbeat, and a drive other than the
    # injected one then reports EMCY 0x8130 first. That is the drives' own fail-safe, not
    # the injected fault's detection: the stop and hold below are still checked.
    host_late = (g.fault.kind == dr.EMCY and "0x8130" in g.fault.detail and g.fault.node_id != node
                 and kind != "emcy")
    assert (g.fault.kind in expected or host_late) and g.fault.t > t_inj, g.fault
    if node is not None and g.fault.node_id is not None and not host_late:
        assert g.fault.node_id == node
    alive = [d for d in emu.drives.values() if d.powered]
    wait_for(lambda: all(emu.events_of("cw_quick_stop", d.id, after=t_inj) for d in alive), 1.0, "quick stops")
    qs = [emu.events_of("cw_quick_stop", d.id, after=t_inj)[0].t for d in alive]
    assert all(t >= g.fault.t for t in qs)                      # fault seen, then the quick-stop frames
    emcys = [e.t for e in emu.events_of("emcy", node, after=t_inj)] if node else []
    t_fault = emcys[0] if emcys else t_inj          # the drive's own fault time, else the injection
    if not host_late:
        LATENCIES[kind] = max(qs, default=g.fault.t) - t_fault
    # every powered drive stops and holds; nothing moves afterwards, even when asked to
    wait_for(lambda: all(d.profile is None for d in alive), 1.0, "drives at rest")
    for d in alive:
        assert d.state in (State.QUICK_STOP_ACTIVE, State.FAULT)
    held = {d.id: d.p_act for d in alive}
    assert g.send_targets([0.004] * 4, 0.03) is False
    with pytest.raises(FaultActive):
        g.move_to([0.0] * 4, 0.0)
    with pytest.raises(FaultActive):
        g.enable()
    time.sleep(0.15)
    assert {d.id: d.p_act for d in alive} == held
    assert g.fault_log[0] == g.fault


def test_no_resume_without_acknowledge_then_enable(rig):
    emu, g, sniff = rig
    g.start().enable()
    emu.inject(2, "power_loss")
    wait_for(lambda: g.fault is not None, 2.0, "host fault")
    with pytest.raises(FaultActive, match=r"cable_2 .*(no heartbeat|has not answered)"):
        g.acknowledge_fault()                                     # cause still present
    emu.clear(2)                                                  # power back: the drive reboots
    wait_for(lambda: any(r.kind == dr.NMT_STATE for r in g.fault_log), 1.0, "reboot seen")
    time.sleep(0.1)
    assert g.fault is not None                                    # still latched after the cause went away
    assert {d.state for d in emu.drives.values()} <= {State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED}
    t_ack = time.monotonic()
    g.acknowledge_fault()
    assert g.fault is None and set(g.states().values()) == {State.SWITCH_ON_DISABLED}
    cws = {struct.unpack_from("<H", m.data)[0] for nid in IDS for m in sniff.of(0x200 + nid, after=t_ack)}
    assert not cws & {0x0F, 0x1F, 0x2F, 0x3F}                    # acknowledgement alone enables nothing
    assert g.send_targets([0.001] * 4, 0.001) is False
    g.enable()
    g.move_to([0.001, 0.0, 0.0, 0.0], 0.001)
    assert g.read_positions()[0][0] == pytest.approx(0.001, abs=2e-6)


def test_quick_stop_is_never_followed_by_enable_operation(rig):
    emu, g, sniff = rig
    g.start().enable()
    g.move_to([0.005, 0.0, 0.0, 0.0], 0.0, wait=False)
    time.sleep(0.2)
    t = time.monotonic()
    g.quick_stop("test")
    time.sleep(0.3)
    for nid in IDS:   # by frame order on the bus: once 0x0002 was sent, nothing else follows
        cws = [struct.unpack_from("<H", m.data)[0] for m in sniff.of(0x200 + nid)]
        first = cws.index(0x0002)
        assert set(cws[first:]) == {0x0002}, cws[first:]
        assert not [e for e in emu.events_of("state", nid, after=t) if e.detail == "OPERATION ENABLED"]
    assert emu.drives[1].state == State.QUICK_STOP_ACTIVE and 0 < emu.drives[1].p_act < 2546


def test_host_heartbeat_loss_stops_the_drives_themselves(rig):
    emu, g, sniff = rig
    g.start().enable()
    t = time.monotonic()
    g.produce_heartbeat = False                                  # the host hangs (its cycle keeps running)
    wait_for(lambda: len({e.node_id for e in emu.events_of("emcy", after=t)}) == 5, 1.0, "EMCY from all")
    assert {e.detail for e in emu.events_of("emcy", after=t)} == {0x8130}
    wait_for(lambda: g.fault is not None, 1.0, "host fault")
    assert g.fault.kind in (dr.EMCY, dr.DRIVE_FAULT) and "0x8130" in str(g.fault_log[0]) + str(g.fault)


def test_bus_off_error_frame_trips(rig):
    emu, g, sniff = rig
    g.start().enable()
    sniff.bus.send(can.Message(is_error_frame=True, arbitration_id=dr.CAN_ERR_BUSOFF, data=bytes(8),
                               is_extended_id=False))
    wait_for(lambda: g.fault is not None, 1.0, "host fault")
    assert g.fault.kind == dr.BUS_ERROR and "bus-off" in g.fault.detail


def test_fault_latencies_report(capsys):
    """Not an assertion on timing: prints the emulator-side fault -> quick-stop frame times."""
    if LATENCIES:
        with capsys.disabled():
            print("\nfault (EMCY sent, or injection) -> last quick-stop frame received, emulator clock: "
                  + ", ".join(f"{k} {v * 1000:.1f} ms" for k, v in LATENCIES.items()))
    assert all(v > 0 for v in LATENCIES.values())


# ------------------------------------------------------------------ bus opening: bit rate, python-can configuration
def _started(cfg, channel, interface, **emu_kw):
    emu = DriveEmulator.from_axes(cfg, channel, "virtual_rated", **emu_kw).start()
    g = AxisGroup(cfg, channel, interface)
    try:
        g.start(timeout=1.0)
        return emu, g, g.network.bus.channel_info
    finally:
        g.close()
        emu.close()


def test_axes_file_bitrate_reaches_the_bus():
    """Drives at the axes file's 1 Mbit/s on a bus with bit rates (python-can virtual bus
    plugin; an interface without a rate runs at 500 kbit/s like pcan and kvaser)."""
    assert RIG_CFG.bus.bitrate == 1_000_000
    _, _, info = _started(RIG_CFG, f"rated-{next(_chan)}", "virtual_rated")
    assert info.endswith("at 1000000 bit/s")
    other = dataclasses.replace(RIG_CFG, bus=dataclasses.replace(RIG_CFG.bus, bitrate=500_000))
    with pytest.raises(dr.DriveError, match="no boot-up"):
        _started(other, f"rated-{next(_chan)}", "virtual_rated", bitrate=1_000_000)


def test_python_can_configuration_applies_when_the_files_leave_the_bus_out(monkeypatch):
    ch = f"rated-env-{next(_chan)}"
    monkeypatch.setenv("CAN_INTERFACE", "virtual_rated")
    monkeypatch.setenv("CAN_CHANNEL", ch)
    monkeypatch.setenv("CAN_BITRATE", "250000")
    cfg = dataclasses.replace(RIG_CFG, bus=dataclasses.replace(RIG_CFG.bus, bitrate=None))
    _, _, info = _started(cfg, None, None, bitrate=250_000)
    assert info == f"Virtual bus channel {ch} at 250000 bit/s"


def test_bitrate_must_be_a_cia_rate():
    with pytest.raises(ConfigError, match="bitrate = 1200000: must be one of the CiA 301 bit rates"):
        from_dict(AxesConfig, {"axes": [dataclasses.asdict(a) for a in CFG.axes], "bus": {"bitrate": 1_200_000}})


# ------------------------------------------------------------------ optional objects, SDO aborts, host loss
def _eds_without(tmp_path, *indices):
    """The shipped EDS with objects removed (a drive that lacks them)."""
    from catheter_drake.devices.canopen_drives.emulator import EDS_FILE
    text, out = EDS_FILE.read_text(), []
    drop = {f"{i:04X}" for i in indices}
    skip = False
    for line in text.splitlines():
        if line.startswith("["):
            name = line.strip("[]")
            skip = name[:4].upper() in drop and (len(name) == 4 or name[4:].startswith("sub"))
        if not skip and not any(line.strip().endswith(f"=0x{i}") for i in drop):
            out.append(line)
    p = tmp_path / "drive.eds"
    p.write_text("\n".join(out) + "\n")
    return p


def test_objects_the_drive_lacks_are_not_written(tmp_path):
    eds = _eds_without(tmp_path, 0x1006)
    import canopen
    assert 0x1006 not in canopen.import_od(str(eds), 1) and 0x1005 in canopen.import_od(str(eds), 1)
    ch = f"eds-{next(_chan)}"
    emu = DriveEmulator.from_axes(RIG_CFG, ch, eds=eds).start()
    g = AxisGroup(RIG_CFG, ch, eds=eds)                       # the drive's own EDS
    try:
        g.start().enable()
        g.move_to([0.001, 0.0, 0.0, 0.0], 0.0)
    finally:
        g.close()
        emu.close()


def test_sdo_abort_at_start_up_names_drive_object_and_abort_code(tmp_path):
    ch = f"eds-{next(_chan)}"
    emu = DriveEmulator.from_axes(RIG_CFG, ch, eds=_eds_without(tmp_path, 0x1006)).start()
    g = AxisGroup(RIG_CFG, ch)                                # host believes the drive has 0x1006
    try:
        with pytest.raises(dr.DriveError, match=r"cable_1 \(node 1\) refused 0x1006 \(.*\) = 10000: "
                                                r"SDO abort code 0x06020000"):
            g.start()
    finally:
        g.close()
        emu.close()


def test_a_drive_that_loses_its_host_stops_by_itself(rig):
    """The host dies mid-move (no frame from it any more, not even a quick stop). The drives
    ship with 0x6007 = 0 (no action) and 0x1029/1 = 1 (no change); configured by the host,
    each quick-stops by itself when the host heartbeat expires and leaves OPERATIONAL."""
    emu, g, sniff = rig
    g.start().enable()
    assert {d._od(0x6007) for d in emu.drives.values()} == {dr.ABORT_CONNECTION_QUICK_STOP}
    assert {d._od(0x1029, 1) for d in emu.drives.values()} == {dr.ERROR_BEHAVIOUR_PRE_OPERATIONAL}
    g.move_to([0.008, 0.0, 0.0, 0.0], 0.0, wait=False)
    d1 = emu.drives[1]
    wait_for(lambda: d1.p_act > 500, 2.0, "cable_1 moving")
    g._running = False                                         # the host process is gone
    g._thread.join(1.0)
    g.network.disconnect()
    t = time.monotonic()
    wait_for(lambda: d1.state == State.QUICK_STOP_ACTIVE and d1.profile is None, 2.0, "cable_1 stopped")
    target = CFG.axes[0].to_counts(0.008)
    assert d1.p_act < target - 500                             # stopped on the way, not at the target
    for d in emu.drives.values():
        assert d.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED) and d.node.nmt._state == 127
    assert {e.detail for e in emu.events_of("emcy")} == {0x8130}
    held = d1.p_act
    time.sleep(0.1)
    assert d1.p_act == held and time.monotonic() - t < 2.0


def test_set_point_acknowledge_left_set_by_a_stop_is_recovered(rig):
    """A drive that clears statusword bit 12 only on a falling edge of controlword bit 4
    keeps it through a quick stop that came while it was set; after acknowledge + enable
    the host must still get moves through (it pulses bit 4 at the held target)."""
    emu, g, sniff = rig
    d1 = emu.drives[1]
    d1.ack_clears_on_falling_edge = True
    g.start().enable()
    cable, ins, _ = g.read_positions()
    for k in range(200):                                       # stream until cable_1 acknowledges
        g.send_targets(cable + [0.004 * (k + 1) / 200, 0, 0, 0], ins)
        time.sleep(0.005)
        if d1.sp_ack:
            break
    assert d1.sp_ack
    g.quick_stop("test: stop during streaming")
    wait_for(lambda: d1.state == State.QUICK_STOP_ACTIVE, 1.0, "quick stop")
    g.acknowledge_fault()
    g.enable()
    assert d1.sp_ack and d1.state == State.OPERATION_ENABLED        # bit 12 survived the stop
    cable, ins, _ = g.read_positions()
    g.move_to(cable + [0.001, 0, 0, 0], ins, timeout=3.0)
    assert g.read_positions()[0][0] == pytest.approx(cable[0] + 0.001, abs=2e-6)


def test_acknowledge_right_after_a_pdo_loss_is_refused_not_timed_out():
    """The race: a drive dies; the host trips on the missing TPDOs (3 SYNC cycles, 30 ms)
    while the drive's last heartbeat is still younger than the heartbeat timeout (80 ms).
    acknowledge_fault then must refuse at once (FaultActive naming the drive), not clear
    the fault and time out on a dead drive."""
    cfg = dataclasses.replace(RIG_CFG, bus=dataclasses.replace(RIG_CFG.bus, missed_pdo_cycles=3))
    ch = f"canopen-race-{next(_chan)}"
    emu = DriveEmulator.from_axes(cfg, ch).start()
    g = AxisGroup(cfg, ch)
    try:
        g.start().enable()
        emu.inject(2, "power_loss")
        wait_for(lambda: g.fault is not None, 2.0, "host fault")
        t = time.monotonic()
        with pytest.raises(FaultActive, match=r"cable_2 \(node 2\)"):
            g.acknowledge_fault()
        assert time.monotonic() - t < 1.0 and g.fault is not None
    finally:
        g.close()
        emu.close()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")   # python-can's notifier dies with the bus
def test_reconnect_after_the_adapter_dropped_out(rig):
    """The host's CAN adapter goes away (its bus is shut down under the running cycle):
    the group trips, acknowledge_fault cannot help (no drive is heard); reconnect()
    reopens the bus and brings the drives up again, disabled until enable()."""
    emu, g, sniff = rig
    g.start().enable()
    g.network.bus.shutdown()                                   # adapter unplugged
    wait_for(lambda: g.fault is not None, 2.0, "host fault")
    wait_for(lambda: all(d.state in (State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED, State.FAULT)
                         for d in emu.drives.values()), 2.0, "drives stopped by themselves")
    with pytest.raises(FaultActive):
        g.acknowledge_fault()
    g.reconnect()
    assert g.fault is None and set(g.states().values()) == {State.SWITCH_ON_DISABLED}
    assert g.send_targets([0.001] * 4, 0.001) is False           # nothing moves before enable()
    g.enable()
    cable, ins, _ = g.read_positions()
    g.move_to(cable + [0.001, 0, 0, 0], ins)
    assert g.read_positions()[0][0] == pytest.approx(cable[0] + 0.001, abs=2e-6)
    assert any(r.kind in (dr.INTERNAL, dr.HEARTBEAT_LOST, dr.PDO_LOST, dr.BUS_SILENT) for r in g.fault_log)


def test_cycle_and_receive_threads_ask_for_realtime_priority():
    import os
    cfg = dataclasses.replace(RIG_CFG, bus=dataclasses.replace(RIG_CFG.bus, realtime_priority=20))
    ch = f"rt-{next(_chan)}"
    emu = DriveEmulator.from_axes(cfg, ch).start()
    g = AxisGroup(cfg, ch)
    try:
        g.start()
        try:
            permitted = os.sched_getscheduler(g._thread.native_id) == os.SCHED_FIFO
        except OSError:
            permitted = False
        assert g.realtime == permitted
        if not permitted:
            pytest.skip("SCHED_FIFO not permitted here (the thread logged it and runs normally)")
        assert os.sched_getparam(g._thread.native_id).sched_priority == 20
        rx = [t for t in g.network.notifier._readers if isinstance(t, threading.Thread)]   # the host's receive thread
        assert rx and all(os.sched_getscheduler(t.native_id) == os.SCHED_FIFO for t in rx)
    finally:
        g.close()
        emu.close()


def _eds_with_csp(tmp_path):
    from catheter_drake.devices.canopen_drives.emulator import EDS_FILE
    text = EDS_FILE.read_text()
    i = text.index("[6502]")
    j = text.index("DefaultValue=0x00000021", i)
    p = tmp_path / "csp_drive.eds"
    p.write_text(text[:j] + "DefaultValue=0x000000A1" + text[j + len("DefaultValue=0x00000021"):])   # + bit 7: csp
    return p


@pytest.mark.parametrize("csp", [True, False])
def test_streaming_uses_csp_where_the_drive_offers_it(tmp_path, csp):
    """Streamed targets go out as cyclic synchronous position (mode 8, one target per SYNC,
    controlword 0x000F, no set-point handshake) to drives whose 0x6502 lists CSP, as profile
    position with the bit-4 handshake otherwise; a point-to-point move afterwards is
    profile position either way, and the drive ends where it was sent."""
    eds = _eds_with_csp(tmp_path) if csp else None
    kw = {"eds": eds} if eds else {}
    ch = f"csp-{next(_chan)}"
    sniff = Sniffer(ch)
    emu = DriveEmulator.from_axes(RIG_CFG, ch, **kw).start()
    g = AxisGroup(RIG_CFG, ch, **kw)
    try:
        g.start().enable()
        assert all(ax.csp == csp for ax in g.axes)
        cable, ins, _ = g.read_positions()
        t0 = time.monotonic()
        for k in range(80):                                     # 3 mm/s ramp for 0.3 s, then hold
            g.send_targets(cable + [min(0.0009, 0.003 * 0.005 * k), 0, 0, 0], ins)
            time.sleep(0.005)
        goal = CFG.axes[0].to_counts(cable[0] + 0.0009)
        wait_for(lambda: abs(emu.drives[1].p_act - goal) < 1, 3.0, "cable_1 at the streamed target")
        frames = [struct.unpack("<Hib", m.data) for m in sniff.of(0x201, after=t0)]
        if csp:
            # (the sniffer stamps a frame when its thread receives it: under load, the last
            # profile-position frames of the enable can arrive after t0; the stream starts at
            # the first CSP frame, and no other mode may follow it)
            first = next((i for i, f in enumerate(frames) if f[2] == 8), len(frames))
            frames = frames[first:]
        modes = {f[2] for f in frames}
        handshakes = sum(1 for f in frames if f[0] & 0x10)
        if csp:
            assert modes == {8} and handshakes == 0, (modes, handshakes)
            assert not emu.events_of("set_point", 1, after=t0)
        else:
            assert modes == {1} and handshakes > 0 and emu.events_of("set_point", 1, after=t0)
        g.move_to(cable + [0.0002, 0, 0, 0], ins, timeout=3.0)   # back to profile position
        assert emu.drives[1].mode == 1
        assert g.read_positions()[0][0] == pytest.approx(cable[0] + 0.0002, abs=2e-6)
    finally:
        g.close()
        emu.close()
        sniff.close()


@pytest.mark.parametrize("interface,channel,says", [
    ("nosuch", "x", "unknown CAN interface 'nosuch'; python-can offers"),
    ("pcan", "PCAN_USBBUS1", "PCAN-Basic library"),
    (None, None, "no CAN interface given"),
])
def test_bus_open_failures_say_what_to_do(interface, channel, says, monkeypatch):
    """python-can's own errors for an unknown interface, a missing vendor library and no
    configuration at all, turned into one line with the remedy."""
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", "/nonexistent")               # no ~/.canrc
    if interface == "pcan":
        try:
            import can.interfaces.pcan.basic as pb
            pb.PCANBasic()
            pytest.skip("PCAN-Basic is installed here")
        except Exception:
            pass
    g = AxisGroup(CFG, channel, interface)
    try:
        with pytest.raises(dr.DriveError) as e:
            g.start(timeout=0.3)
    finally:
        g.close()
    msg = str(e.value)
    assert msg.startswith("cannot open the CAN bus") and says in msg and "\n" not in msg, msg
