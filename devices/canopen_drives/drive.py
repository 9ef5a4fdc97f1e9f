"""Host side of the catheter robot's five CiA 402 stepper drives over CANopen.

:class:`AxisGroup` brings the drives up (NMT reset, boot-up, SDO configuration, PDO mapping,
NMT start), runs the cyclic exchange in one thread at ``bus.sync_period``:

    watchdog  ->  one RPDO per drive (controlword, target position, mode)  ->  SYNC
              ->  host heartbeat (every ``bus.host_heartbeat_period``)

and the drives answer every SYNC with one TPDO (statusword, position actual value).
With ``bus.timing`` ``process`` (``auto``: every bus but python-can's in-process
``virtual`` ones), SYNC and host heartbeat come from the bus-timing process instead
(:mod:`.timing`), which the host's GIL cannot hold up; the cycle thread feeds its keep-alive
and trips on its loss (``timing_process_lost``, ``timing_stalled``, ``host_stalled``).

Units: the public API is SI — cable displacements (4,) and insertion in m; conversion to
drive counts is :mod:`axes`. Commands are limited in range (software limits of the axis
file, also written to the drives' 0x607D) and in rate (``max_velocity``) before they reach
the bus.

Safety. Any fault — an EMCY, a drive's statusword fault/following-error bit, a lost
heartbeat (host-side consumer timeout), missing TPDOs, a silent bus, a bus-off/error
burst, a measured position outside the limits, an exception in the cycle — *trips* the
group: a quick-stop controlword (0x0002) is sent to every drive at once (from whichever
thread saw the fault; no SDO is ever issued from a receive callback), and is repeated in
every cycle until the operator calls :meth:`acknowledge_fault` and then :meth:`enable`.
The drives are configured with quick stop option 6 (ramp on 0x6085, then stay in Quick
stop active, holding); the host never sends transition 16 (Quick stop active -> Operation
enabled), so a quick-stopped drive cannot resume (the ``BaseNode402`` pitfall). The host
sends its own heartbeat, which the drives consume (0x1016), so a dead host stops them too.

``canopen`` pitfalls worked around: no host-side heartbeat timeout (watchdog here), error
frames dropped by its listener (own listener here), LocalNode not applying PDOs (the
emulator does it), SDO calls inside callbacks (none; callbacks only record and send raw
frames), BaseNode402 quick stop re-enabling (not used; see above).

For a Drake LeafSystem: :meth:`send_targets` (publish event) and :meth:`read_positions`
(latching) never block and never raise on a tripped group.
"""
from __future__ import annotations

import collections
import dataclasses
import logging
import math
import select
import struct
import threading
import time
from pathlib import Path
from typing import Callable, Optional

import can
import canopen
import numpy as np

from .axes import AxesConfig, AxisConfig
from .cia402 import (CW, SW, State, MODE_CSP, MODE_HOMING, MODE_PROFILE_POSITION, QS_OPTION_RAMP_AND_STAY,
                     SUPPORTS_CSP,
                     command_towards, decode_state)
from .emulator import EDS_FILE
from .timing import IN_PROCESS_INTERFACES, BusTiming, TimingError
from .timing import SUPPORTED as timing_supported
from .udpbus import enlarge_receive_buffer

__all__ = ["AxisGroup", "FaultRecord", "DriveError", "LimitError", "FaultActive"]

log = logging.getLogger(__name__)

RPDO = struct.Struct("<Hib")     # controlword 0x6040, target position 0x607A, modes of operation 0x6060
TPDO = struct.Struct("<Hi")      # statusword 0x6041, position actual value 0x6064
RPDO_MAP = [(0x6040, 0, 16), (0x607A, 0, 32), (0x6060, 0, 8)]
TPDO_MAP = [(0x6041, 0, 16), (0x6064, 0, 32)]
CAN_ERR_BUSOFF = 0x040           # SocketCAN error class bit (linux/can/error.h)
ERROR_BURST = 5                  # error frames within 1 s that trip the group

# fault kinds
EMCY = "emcy"
DRIVE_FAULT = "drive_fault"
FOLLOWING_ERROR = "following_error"
HEARTBEAT_LOST = "heartbeat_lost"
PDO_LOST = "pdo_lost"
BUS_SILENT = "bus_silent"
BUS_ERROR = "bus_error"
POSITION_LIMIT = "position_limit"
NMT_STATE = "nmt_state"
OPERATOR = "operator_quick_stop"
INTERNAL = "internal_error"
TIMING_LOST = "timing_process_lost"     # the bus-timing process ended
TIMING_STALLED = "timing_stalled"       # it runs but sends no SYNC
HOST_STALLED = "host_stalled"           # it stopped the host heartbeat: this process fed no keep-alive


# objects the host cannot do without (index -> what for); all others are written where the EDS has them
_REQUIRED = {0x1017: "producer heartbeat time", 0x6040: "controlword", 0x6041: "statusword",
             0x6060: "modes of operation", 0x6064: "position actual value", 0x607A: "target position",
             0x605A: "quick stop option code", 0x6085: "quick stop deceleration"}
# optional objects whose absence weakens a safety function (warned at start-up)
_SAFETY_OPTIONAL = {0x1016: "consumer heartbeat: the drive does not watch the host",
                    0x6007: "abort connection option: the drive may not stop on its own when the host is lost",
                    0x607D: "software position limits: only the host clips targets",
                    0x6065: "following error window: no drive-side following-error monitoring"}
ABORT_CONNECTION_QUICK_STOP = 3       # 0x6007 value (CiA 402): quick stop command
ERROR_BEHAVIOUR_PRE_OPERATIONAL = 0   # 0x1029 sub 1 value (CiA 301): change to pre-operational


def _request_realtime(priority: int) -> bool:
    """SCHED_FIFO at ``priority`` for the calling thread (Linux: pid 0 = this thread)."""
    if not priority:
        return False
    try:
        import os
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, OSError) as e:
        log.warning("CAN cycle thread: real-time priority %d not permitted (%s); running normally "
                    "(grant it with: ulimit -r %d, or CAP_SYS_NICE)", priority, e, priority)
        return False


def can_error_hint(e: BaseException, bus_args: dict) -> str:
    """What an exception from opening or using a python-can bus means, and what to do."""
    import errno
    iface, chan = bus_args.get("interface"), bus_args.get("channel")
    rate = bus_args.get("bitrate", 1_000_000)
    up = f"sudo ip link set {chan} up type can bitrate {rate}"
    code = getattr(e, "errno", None)
    text = str(e)
    if isinstance(e, can.CanInterfaceNotImplementedError) and "Unknown interface" in text:
        from can.interfaces import VALID_INTERFACES
        if iface is None:
            return ("no CAN interface given: set can_interface and can_channel in the device file, or "
                    "python-can's CAN_INTERFACE / CAN_CHANNEL or ~/.canrc")
        return f"unknown CAN interface {iface!r}; python-can offers {', '.join(sorted(VALID_INTERFACES))}"
    if code == errno.EAFNOSUPPORT or "Address family not supported" in text:
        return ("this kernel has no SocketCAN: load it (sudo modprobe can_raw, and the adapter's driver, "
                "e.g. sudo modprobe peak_usb or gs_usb)")
    if code == errno.ENODEV or "No such device" in text:
        return f"no CAN network interface {chan!r}: plug in the adapter, then bring it up: {up}"
    if code == errno.ENETDOWN or "Network is down" in text:
        return f"{chan} is down: {up}"
    if "pcanbasic" in text.lower() or "PCAN-Basic" in text:
        return ("the PCAN-Basic library is not installed (Linux: PEAK-System's libpcanbasic; Windows: "
                "PCANBasic.dll); or use interface socketcan with the peak_usb kernel driver")
    if iface == "kvaser" or "canlib" in text.lower():
        return "Kvaser CANlib is not installed (Kvaser's linuxcan driver and CANlib SDK)"
    if code == errno.EACCES or "Permission denied" in text:
        return "permission denied (add yourself to the group that owns the device, e.g. dialout, and log in again)"
    return f"{type(e).__name__}: {text}"


def _abort_text(e) -> str:
    text = str(e)
    return text.split(", ", 1)[1] if ", " in text else text


class DriveError(RuntimeError):
    """A drive operation failed (time-out, refused by a drive, bad state)."""


class LimitError(DriveError, ValueError):
    """A commanded position lies outside an axis's software limits."""


class FaultActive(DriveError):
    """The group is tripped; acknowledge_fault() (operator) is needed first."""


@dataclasses.dataclass(frozen=True)
class FaultRecord:
    """One fault: ``t`` is time.monotonic() when the host saw it."""

    t: float
    kind: str
    axis: Optional[str]
    node_id: Optional[int]
    detail: str

    def __str__(self):
        where = f" on {self.axis} (node {self.node_id})" if self.axis else ""
        return f"{self.kind}{where}: {self.detail}"


@dataclasses.dataclass
class _Axis:
    cfg: AxisConfig
    node: canopen.RemoteNode
    statusword: int = 0
    position: int = 0               # counts, last TPDO
    rx_time: float = 0.0
    rx_sync: int = -1               # SYNC index the last TPDO answered
    rx_count: int = 0
    hb_time: Optional[float] = None
    hb_state: Optional[int] = None
    booted: threading.Event = dataclasses.field(default_factory=threading.Event)
    request: Optional[int] = None   # requested target (counts), already range-limited
    rate_limited: bool = True
    issued: int = 0                 # target on the bus (counts)
    issued_t: float = 0.0
    cw: int = 0
    mode: int = MODE_PROFILE_POSITION
    setpoint_busy: bool = False     # bit 4 set, waiting for bit 12
    seq_sent: int = 0               # set-points issued (for move completion)
    seq_acked: int = 0
    fault_bit: bool = False
    stale_ack: int = 0              # cycles with bit 12 set and no set-point of ours pending
    csp: bool = False               # the drive offers cyclic synchronous position (0x6502 bit 7)


class AxisGroup:
    """The five drives as one group. ``AxisGroup(config, channel, interface='virtual').start().enable()``.

    The bus is opened with ``can.Bus(interface=..., channel=..., bitrate=config.bus.bitrate,
    **bus_kwargs)``; a None ``interface``, ``channel`` or bit rate is left out, so that
    python-can's own configuration (``~/.canrc``, ``CAN_INTERFACE``/``CAN_CHANNEL``/
    ``CAN_BITRATE``) supplies it.
    """

    def __init__(self, config: AxesConfig, channel: Optional[str] = None, interface: Optional[str] = "virtual",
                 eds: Path = EDS_FILE, bus: Optional[can.BusABC] = None,
                 on_fault: Optional[Callable[[FaultRecord], None]] = None, **bus_kwargs):
        self.config = config
        self.bus_cfg = config.bus
        args = dict(interface=interface, channel=channel, bitrate=config.bus.bitrate, **bus_kwargs)
        self._bus_args = {k: v for k, v in args.items() if v is not None}
        self._eds = eds
        self._new_network(bus)
        self._tx_lock = threading.RLock()      # orders every RPDO frame against a trip
        self._fault: Optional[FaultRecord] = None
        self._fault_log: list[FaultRecord] = []
        self._active_conditions: set[tuple[str, Optional[int]]] = set()
        self._on_fault = [on_fault] if on_fault else []
        self._mode = "idle"                   # idle | disabled | enabling | enabled | resetting
        self._thread: Optional[threading.Thread] = None
        self._running = False
        self._started = False
        self._last_any_rx = 0.0
        self._error_frames: list[float] = []
        self._sync_times: collections.deque[float] = collections.deque(maxlen=16)
        self._sync_count = 0
        self._produce_heartbeat = True
        self._timing: Optional[BusTiming] = None
        self._own_bus = bus is None
        self.timing_mode = "thread"           # where SYNC and host heartbeat come from (set by start())
        self.cycle_stats = _CycleStats()
        self.cycle_cpu = 0.0
        self.overruns = 0                     # cycles that woke > 2 periods late
        self.rx_postponed = 0                 # watchdog verdicts put off: received frames not yet handed over
        self.realtime = False                 # the cycle thread runs under SCHED_FIFO

    def _new_network(self, bus=None):
        """A fresh canopen Network with this host's listener and one RemoteNode per axis."""
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05   # receive-thread poll: close() returns promptly
        self._listener = _HostTap(self)
        self.network.listeners.append(self._listener)
        self.axes = [_Axis(a, canopen.RemoteNode(a.node_id, str(self._eds))) for a in self.config.axes]
        self._by_id = {ax.cfg.node_id: ax for ax in self.axes}

    def reconnect(self, timeout: float = 3.0) -> "AxisGroup":
        """Reopen the bus after the CAN adapter dropped out (unplugged, bus-off, driver
        reset): stop the cycle, close the old bus, open it again, re-run the whole start-up
        (NMT reset, boot-up, SDO configuration, NMT start). The axes stay disabled: motion
        needs the operator's enable() (and acknowledge_fault() if a drive reports a fault).
        The fault log is kept; raises DriveError, as start() does, if the bus or a drive
        is still missing (call again once it is back)."""
        with self._tx_lock:
            self._running = False
            self._mode = "idle"
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)
        self._thread = None
        self._started = False
        self._stop_timing()
        try:
            self.network.disconnect()
        except Exception as e:     # the old bus is gone already: nothing to close cleanly
            log.info("closing the dropped bus: %s", e)
        with self._tx_lock:
            self._fault = None
            self._active_conditions.clear()
            self._error_frames.clear()
            self._sync_times.clear()
            self._sync_count = 0
        self._new_network()
        log.warning("CAN bus reopened (%s); drives brought up again, disabled", self._bus_text())
        return self.start(timeout)

    # ------------------------------------------------------------------ properties
    @property
    def sync_count(self) -> int:
        """SYNCs sent since start (by the cycle thread or the bus-timing process)."""
        return self._timing.sync_count if self._timing is not None else self._sync_count

    def _recent_syncs(self, n: int) -> list[float]:
        """time.monotonic() of the last ``n`` SYNCs sent, oldest first."""
        if self._timing is not None:
            return self._timing.sync_times(n)
        return list(self._sync_times)[-n:]

    @property
    def produce_heartbeat(self) -> bool:
        """Bench switch: False stops the host heartbeat (a hung host) while the cycle runs on."""
        return self._produce_heartbeat

    @produce_heartbeat.setter
    def produce_heartbeat(self, on: bool) -> None:
        self._produce_heartbeat = bool(on)
        if self._timing is not None:
            self._timing.produce_heartbeat = bool(on)

    @property
    def timing(self) -> Optional[BusTiming]:
        """The bus-timing process's handle (None with timing in the cycle thread)."""
        return self._timing

    @property
    def fault(self) -> Optional[FaultRecord]:
        """The fault that tripped the group (None when healthy). Cleared only by acknowledge_fault()."""
        return self._fault

    @property
    def fault_log(self) -> list[FaultRecord]:
        """Every fault seen since start (oldest first), including those after the trip."""
        with self._tx_lock:
            return list(self._fault_log)

    def states(self) -> dict[str, State]:
        """CiA 402 state of each axis from its last TPDO."""
        return {ax.cfg.name: decode_state(ax.statusword) for ax in self.axes}

    def statuswords(self) -> dict[str, int]:
        return {ax.cfg.name: ax.statusword for ax in self.axes}

    @property
    def enabled(self) -> bool:
        return self._mode == "enabled" and self._fault is None

    # ------------------------------------------------------------------ start-up
    def start(self, timeout: float = 3.0) -> "AxisGroup":
        """NMT reset, wait for every boot-up, configure by SDO, NMT start, begin the cycle.

        A bus that cannot be opened, or a drive that does not boot, raises DriveError
        whose message says what failed and what to do."""
        try:
            self.network.connect(**self._bus_args)
        except Exception as e:      # python-can raises OSError, CanError, NameError... by interface
            raise DriveError(f"cannot open the CAN bus ({self._bus_text()}): {can_error_hint(e, self._bus_args)}") \
                from e
        sock = getattr(self.network.bus, "socket", None)      # SocketCAN: frames survive a stall of this process
        if sock is not None and hasattr(sock, "setsockopt"):
            try:
                enlarge_receive_buffer(sock)
            except OSError as e:
                log.info("CAN receive buffer not enlarged: %s", e)
        try:
            self._launch_timing()
        except BaseException:
            self.network.disconnect()
            raise
        for ax in self.axes:
            self.network.add_node(ax.node)
            ax.node.nmt.add_heartbeat_callback(lambda st, ax=ax: self._on_heartbeat(ax, st))
            ax.node.emcy.add_callback(lambda e, ax=ax: self._on_emcy(ax, e))
        for ax in self.axes:
            ax.booted.clear()
        try:
            self.network.nmt.send_command(0x82)       # reset communication, all nodes
        except (can.CanError, OSError) as e:
            raise DriveError(f"cannot send on the CAN bus ({self._bus_text()}): {can_error_hint(e, self._bus_args)}") \
                from e
        try:
            self._wait_boot(self.axes, timeout)
            for ax in self.axes:
                self._configure(ax)
            if self._timing is not None:
                try:
                    self._timing.ready()
                except TimingError as e:
                    raise DriveError(f"bus-timing process ({self._bus_text()}): {e}; or run SYNC and heartbeat "
                                     f"in the host's thread with bus.timing: thread") from None
        except BaseException:
            self._stop_timing()
            raise
        self.network.nmt.send_command(0x01)           # start remote nodes, all
        now = time.monotonic()
        for ax in self.axes:
            ax.rx_time = now
        self._last_any_rx = now
        if self._timing is not None:
            self._timing.arm()
        self._running = True
        self._mode = "disabled"
        self._thread = threading.Thread(target=self._cycle_loop, name="can-cycle", daemon=True)
        self._thread.start()
        self._wait(lambda: all(ax.rx_count > 0 for ax in self.axes), timeout, "first TPDO from every drive")
        self._started = True
        return self

    def _launch_timing(self):
        """Start the bus-timing process where the bus reaches other processes (see bus.timing)."""
        b = self.bus_cfg
        from can.interfaces.virtual import VirtualBus
        in_process = isinstance(self.network.bus, VirtualBus) or self._bus_args.get("interface") in IN_PROCESS_INTERFACES
        reachable = self._own_bus and not in_process        # another process can open this bus too
        want = b.timing == "process" or (b.timing == "auto" and reachable and timing_supported)
        if want and not reachable:
            raise DriveError(f"bus.timing: process needs a bus that other processes reach (socketcan, pcan, "
                             f"udp_host, ...), not {'a given bus object' if not self._own_bus else self._bus_text()}")
        if want and not timing_supported:
            raise DriveError("bus.timing: process is implemented for Linux only; use bus.timing: thread")
        if b.timing == "auto" and reachable and not timing_supported:
            log.warning("SYNC and host heartbeat from the host's cycle thread: the bus-timing process needs Linux")
        self.timing_mode = "process" if want else "thread"
        if want:
            self._timing = BusTiming(self._bus_args, b.sync_period, b.host_heartbeat_period, b.host_node_id,
                                     b.host_stall_timeout, b.timing_priority).launch()
            self._timing.produce_heartbeat = self._produce_heartbeat

    def _stop_timing(self):
        if self._timing is not None:
            self._timing.stop()
            self._timing = None

    def _wait_boot(self, axes, timeout):
        end = time.monotonic() + timeout
        for ax in axes:
            if not ax.booted.wait(max(0.0, end - time.monotonic())):
                rate = self._bus_args.get("bitrate", "the interface's default")
                raise DriveError(f"{ax.cfg.name} (node {ax.cfg.node_id}) sent no boot-up message within {timeout} s "
                                 f"({self._bus_text()}): check the drive's power, the CAN cable and its 120 ohm "
                                 f"termination at both ends, the node id and the bit rate ({rate} bit/s)")

    def _bus_text(self) -> str:
        a = self._bus_args
        return ", ".join(f"{k} {a[k]}" for k in ("interface", "channel", "bitrate") if k in a) or \
            "python-can configuration"

    def _configure(self, ax: _Axis):
        """SDO configuration of one drive (user thread only).

        Objects are written only when the drive's EDS has them (``_REQUIRED`` must be
        there); a refused write (SDO abort) or a drive that does not answer is a DriveError
        naming the drive, the object and the abort code.
        """
        a, b = ax.cfg, self.bus_cfg
        lo, hi = a.count_limits
        missing = [f"0x{i:04X} ({what})" for i, what in _REQUIRED.items() if i not in ax.node.object_dictionary]
        if missing:
            raise DriveError(f"{a.name} (node {a.node_id}): its EDS lacks {', '.join(missing)}, which the host "
                             f"needs to run and stop the drive")
        w = lambda index, sub, value: self._sdo_write(ax, index, sub, value)
        w(0x1017, None, int(round(b.heartbeat_period * 1000)))
        w(0x1016, 1, (b.host_node_id << 16) | int(round(b.host_heartbeat_timeout * 1000)))
        w(0x1005, None, 0x80)
        w(0x1006, None, int(round(b.sync_period * 1e6)))
        # a drive that loses the host stops by itself: quick stop, and leave OPERATIONAL
        # (no PDO set-point is taken until the host starts it again)
        w(0x6007, None, ABORT_CONNECTION_QUICK_STOP)
        w(0x1029, 1, ERROR_BEHAVIOUR_PRE_OPERATIONAL)
        w(0x605A, None, QS_OPTION_RAMP_AND_STAY)
        w(0x6085, None, a.speed_counts(a.qs_deceleration))
        w(0x607D, 1, lo)
        w(0x607D, 2, hi)
        w(0x6065, None, a.speed_counts(a.following_error_window))
        w(0x6066, None, int(round(a.following_error_timeout * 1000)))
        w(0x6081, None, a.speed_counts(a.max_velocity))
        w(0x6083, None, a.speed_counts(a.max_acceleration))
        w(0x6084, None, a.speed_counts(a.max_acceleration))
        w(0x6060, None, MODE_PROFILE_POSITION)
        ax.csp = False
        if 0x6502 in ax.node.object_dictionary:
            try:
                ax.csp = bool(ax.node.sdo[0x6502].raw & SUPPORTS_CSP)
            except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as e:
                log.info("%s: supported drive modes 0x6502 not readable (%s): profile position only", a.name, e)
        if ax.csp:
            # interpolation time period = the SYNC period (0x60C2: value, index of 10^index s)
            w(0x60C2, 1, int(round(b.sync_period * 1000)))
            w(0x60C2, 2, -3 & 0xFF)
        node = ax.node
        node.rpdo.read()
        node.tpdo.read()
        for maps in (node.rpdo.map, node.tpdo.map):
            for pdo in maps.values():
                pdo.clear()
                pdo.enabled = False
        r = node.rpdo[1]
        for idx, sub, _ in RPDO_MAP:
            r.add_variable(idx, sub)
        r.cob_id, r.trans_type, r.enabled = 0x200 + a.node_id, 255, True   # applied on reception
        t = node.tpdo[1]
        for idx, sub, _ in TPDO_MAP:
            t.add_variable(idx, sub)
        t.cob_id, t.trans_type, t.enabled = 0x180 + a.node_id, 1, True     # on every SYNC
        node.rpdo.save()
        node.tpdo.save()
        t.add_callback(lambda m, ax=ax: self._on_tpdo(ax, m.data))
        ax.mode = MODE_PROFILE_POSITION
        ax.booted.clear()

    def _sdo_write(self, ax: _Axis, index: int, sub: Optional[int], value: int) -> bool:
        """Write one object by SDO if the drive's EDS has it; False if it has not."""
        od = ax.node.object_dictionary
        if index not in od or (sub is not None and sub not in od[index]):
            log.info("%s: EDS has no 0x%04X%s; not configured", ax.cfg.name, index,
                     "" if sub is None else f" sub {sub}")
            if index in _SAFETY_OPTIONAL:
                log.warning("%s (node %d): no 0x%04X (%s) in its EDS", ax.cfg.name, ax.cfg.node_id, index,
                            _SAFETY_OPTIONAL[index])
            return False
        name = od[index].name if sub is None else f"{od[index].name}/{od[index][sub].name}"
        where = f"0x{index:04X}" + ("" if sub is None else f" sub {sub}")
        try:
            (ax.node.sdo[index] if sub is None else ax.node.sdo[index][sub]).raw = value
        except canopen.SdoAbortedError as e:
            raise DriveError(f"{ax.cfg.name} (node {ax.cfg.node_id}) refused {where} ({name}) = {value}: "
                             f"SDO abort code 0x{e.code:08X} ({_abort_text(e)})") from None
        except canopen.SdoCommunicationError as e:
            raise DriveError(f"{ax.cfg.name} (node {ax.cfg.node_id}) did not answer the SDO write of {where} "
                             f"({name}): {e}") from None
        return True

    # ------------------------------------------------------------------ receive callbacks (no SDO here)
    def _on_heartbeat(self, ax: _Axis, state: int):
        now = time.monotonic()
        ax.hb_time, ax.hb_state = now, state
        if state == 0:
            ax.booted.set()
            if self._started:
                self._trip(NMT_STATE, ax, "drive rebooted (boot-up message)")
        elif self._started and state != 5 and self._mode != "idle":
            self._trip(NMT_STATE, ax, f"NMT state {canopen.nmt.NMT_STATES.get(state, state)} instead of OPERATIONAL")

    def _on_emcy(self, ax: _Axis, e):
        if e.code & 0xFF00 == 0:
            log.info("%s: EMCY error reset", ax.cfg.name)
            return
        self._trip(EMCY, ax, f"EMCY 0x{e.code:04X} ({e.get_desc()}), error register 0x{e.register:02X}")

    def _on_tpdo(self, ax: _Axis, data: bytes):
        if len(data) < TPDO.size:
            self._trip(PDO_LOST, ax, f"TPDO of {len(data)} bytes, expected {TPDO.size}")
            return
        sw, pos = TPDO.unpack_from(data)
        ax.statusword, ax.position = sw, pos
        ax.rx_time, ax.rx_sync = time.monotonic(), self.sync_count
        ax.rx_count += 1
        if ax.setpoint_busy and sw & SW.SET_POINT_ACK:
            ax.seq_acked = ax.seq_sent
        fault_bit = bool(sw & SW.FAULT)
        if fault_bit and not ax.fault_bit:
            self._trip(DRIVE_FAULT, ax, f"statusword 0x{sw:04X} reports FAULT")
        ax.fault_bit = fault_bit
        if ax.mode in (MODE_PROFILE_POSITION, MODE_CSP) and sw & SW.FOLLOWING_ERROR:
            self._trip(FOLLOWING_ERROR, ax, f"statusword 0x{sw:04X} following error bit")
        lo, hi = ax.cfg.count_limits
        margin = max(2, int(0.001 * (hi - lo)))
        if not lo - margin <= pos <= hi + margin:
            self._trip(POSITION_LIMIT, ax, f"position {ax.cfg.to_metres(pos):.6f} m outside "
                                           f"[{ax.cfg.min_position}, {ax.cfg.max_position}] m")

    def _on_any_frame(self, msg: can.Message):
        now = time.monotonic()
        if msg.is_error_frame:
            self._error_frames = [t for t in self._error_frames if now - t < 1.0] + [now]
            log.warning("CAN error frame 0x%X %s", msg.arbitration_id, bytes(msg.data).hex())
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self._trip(BUS_ERROR, None, "bus-off reported by the CAN controller")
            elif len(self._error_frames) >= ERROR_BURST:
                self._trip(BUS_ERROR, None, f"{len(self._error_frames)} CAN error frames within 1 s")
            return
        if msg.arbitration_id in (0x80, 0x700 + self.bus_cfg.host_node_id):
            return       # SYNC and heartbeat of the bus-timing process (other processes' frames reach us)
        self._last_any_rx = now

    # ------------------------------------------------------------------ trip / quick stop
    def _trip(self, kind: str, ax: Optional[_Axis], detail: str):
        key = (kind, ax.cfg.node_id if ax else None)
        with self._tx_lock:
            if key in self._active_conditions and self._fault is not None:
                return
            self._active_conditions.add(key)
            rec = FaultRecord(time.monotonic(), kind, ax.cfg.name if ax else None,
                              ax.cfg.node_id if ax else None, detail)
            self._fault_log.append(rec)
            first = self._fault is None
            if first:
                self._fault = rec
                self._send_quick_stop_all()
        if first:
            # an operator's stop (the host closing included) is a normal end, not a warning
            (log.info if kind == OPERATOR else log.error)("all axes quick-stopped: %s", rec)
            for cb in self._on_fault:
                try:
                    cb(rec)
                except Exception:
                    log.exception("on_fault callback failed")
        else:
            log.warning("further fault while stopped: %s", rec)

    def _send_quick_stop_all(self):
        for ax in self.axes:
            ax.cw = CW.QUICK_STOP_CMD
            ax.setpoint_busy = False
            ax.request = None
            self._send_rpdo(ax)

    def _send_rpdo(self, ax: _Axis):
        try:
            self.network.send_message(0x200 + ax.cfg.node_id, RPDO.pack(ax.cw, ax.issued, ax.mode))
        except can.CanError as e:
            log.error("RPDO to %s not sent: %s", ax.cfg.name, e)

    def quick_stop(self, reason: str = "operator request"):
        """Operator quick stop of all axes; latched like any fault."""
        self._trip(OPERATOR, None, reason)

    # ------------------------------------------------------------------ the cycle
    def _cycle_loop(self):
        self.realtime = _request_realtime(self.bus_cfg.realtime_priority)
        period = self.bus_cfg.sync_period
        hb_every = max(1, int(round(self.bus_cfg.host_heartbeat_period / period)))
        next_t = time.monotonic()
        k = 0
        while self._running:
            t0 = time.monotonic()
            if t0 - next_t > 2 * period:
                # This thread was not scheduled for a while: what it did not see (frames from
                # the drives) is no evidence against them. Restart the timeout clocks and count it.
                self.overruns += 1
                with self._tx_lock:
                    for ax in self.axes:
                        if ax.hb_time is not None:
                            ax.hb_time = max(ax.hb_time, t0 - self.bus_cfg.heartbeat_period)
                        ax.rx_sync = max(ax.rx_sync, self.sync_count - 1)
                    self._last_any_rx = max(self._last_any_rx, t0)
            overran = t0 - next_t > 2 * period
            try:
                if self._timing is not None:
                    self._timing.feed(t0)
                    self._check_timing(t0, overran)
                self._cycle(t0, send_heartbeat=(k % hb_every == 0))
            except Exception as e:   # a bug here must stop the robot, not hide
                log.exception("CAN cycle failed")
                self._trip(INTERNAL, None, f"cycle raised {type(e).__name__}: {e}")
            k += 1
            self.cycle_cpu = time.thread_time()      # CPU s used by the cycle thread so far
            t1 = time.monotonic()
            self.cycle_stats.add(t0 - next_t, t1 - t0)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.5 * period:
                next_t = time.monotonic()     # late: do not burst SYNCs to catch up

    def _cycle(self, now: float, send_heartbeat: bool):
        self._watchdog(now)
        with self._tx_lock:
            for ax in self.axes:
                self._compose(ax, now)
                self._send_rpdo(ax)
            if self._timing is not None:
                return
            self.network.send_message(0x80, b"")
            self._sync_times.append(time.monotonic())
            self._sync_count += 1
        if send_heartbeat and self._produce_heartbeat:
            self.network.send_message(0x700 + self.bus_cfg.host_node_id, b"\x05")

    def _check_timing(self, now: float, overran: bool):
        """Trip on the loss of the bus-timing process (named faults; see the module doc)."""
        t, b = self._timing, self.bus_cfg
        ended = t.ended()
        if ended:
            self._trip(TIMING_LOST, None, f"the bus-timing process (pid {t.pid}) ended ({ended}): no SYNC and no "
                                          f"host heartbeat any more")
        elif t.expired is not None:
            self._trip(HOST_STALLED, None, f"this process fed the bus-timing process no keep-alive for "
                                           f"{1e3 * t.expired:.0f} ms (allowed {1e3 * b.host_stall_timeout:.0f} ms): "
                                           f"it stopped the host heartbeat, the drives stop by themselves")
        elif not overran and t.stalled_for(now) > b.host_heartbeat_timeout:
            self._trip(TIMING_STALLED, None, f"no SYNC from the bus-timing process (pid {t.pid}) for "
                                             f"{1e3 * t.stalled_for(now):.0f} ms")

    def _watchdog(self, now: float):
        b = self.bus_cfg
        lost: list[tuple[str, _Axis, str]] = []
        sync_count = self.sync_count
        evidence = 0.0          # s, the oldest of the missing frames' ages
        for ax in self.axes:
            nid = ax.cfg.node_id
            missed = sync_count - 1 - ax.rx_sync
            if ax.rx_count and missed >= b.missed_pdo_cycles:
                lost.append((PDO_LOST, ax, f"no TPDO for {missed} SYNC cycles"))
                evidence = max(evidence, now - ax.rx_time)
            elif missed < b.missed_pdo_cycles:
                self._active_conditions.discard((PDO_LOST, nid))
            age = now - ax.hb_time if ax.hb_time is not None else math.inf
            if self._started and age > b.heartbeat_timeout:
                lost.append((HEARTBEAT_LOST, ax, f"no heartbeat for {min(age, 99.0) * 1000:.0f} ms "
                                                 f"(timeout {b.heartbeat_timeout * 1000:.0f} ms)"))
                evidence = max(evidence, age)
            elif age <= b.heartbeat_timeout:
                self._active_conditions.discard((HEARTBEAT_LOST, nid))
        # Every drive answers every SYNC, so on a live bus some frame follows each SYNC. Nothing
        # received since the SYNC sent `missed_pdo_cycles` cycles ago is one fault of the bus
        # (cable, transceiver, supply), not of a drive. Referenced to SYNCs actually sent, so a
        # late host cycle (no SYNC, no answer expected) is not mistaken for a silent bus.
        n = b.missed_pdo_cycles
        syncs = self._recent_syncs(n)
        ref = syncs[0] if len(syncs) >= n else None
        quiet = ref is not None and self._last_any_rx < ref and now - ref >= (n - 0.5) * b.sync_period
        silent_for = now - self._last_any_rx
        if (quiet or lost) and max(evidence, silent_for if quiet else 0.0) < b.host_stall_timeout \
                and self._rx_pending():
            # frames have arrived that the receive thread has not handed over yet (this process
            # was held up: the GIL, the CPU): the evidence is not in; judge in the next cycle
            self.rx_postponed += 1
            return
        if quiet or (lost and syncs and self._last_any_rx < syncs[-1] - b.sync_period):
            self._trip(BUS_SILENT, None, f"no frame from any drive for {silent_for * 1000:.0f} ms")
            return
        self._active_conditions.discard((BUS_SILENT, None))
        for kind, ax, detail in lost:
            self._trip(kind, ax, detail)

    def _rx_pending(self) -> bool:
        """True if received frames wait for the receive thread (python-can's virtual queue,
        or a readable socket: SocketCAN, udp_host); False where that cannot be seen."""
        bus = self.network.bus
        q = getattr(bus, "queue", None)
        if q is not None and hasattr(q, "qsize"):
            return q.qsize() > 0
        try:
            fd = bus.fileno()
            return fd is not None and fd >= 0 and bool(select.select([fd], [], [], 0)[0])
        except (AttributeError, NotImplementedError, OSError, ValueError):
            return False

    def _compose(self, ax: _Axis, now: float):
        """Next controlword/target for one axis (called with _tx_lock held)."""
        if self._fault is not None:
            ax.cw = CW.QUICK_STOP_CMD
            return
        state = decode_state(ax.statusword)
        if self._mode in ("idle", "disabled"):
            ax.cw = CW.DISABLE_VOLTAGE
        elif self._mode == "resetting":
            if state == State.FAULT:
                ax.cw = CW.FAULT_RESET_CMD if not ax.cw & CW.FAULT_RESET else CW.DISABLE_VOLTAGE
            else:
                ax.cw = CW.DISABLE_VOLTAGE
        elif self._mode == "enabling" or state != State.OPERATION_ENABLED:
            if state == State.OPERATION_ENABLED:
                ax.cw = CW.ENABLE_OPERATION_CMD
            elif state in (State.QUICK_STOP_ACTIVE, State.FAULT, State.FAULT_REACTION_ACTIVE) \
                    and self._mode == "enabled":
                # left Operation enabled on its own: never re-enable from here (trip instead)
                self._trip(DRIVE_FAULT, ax, f"drive left OPERATION ENABLED for {state.value}")
                ax.cw = CW.QUICK_STOP_CMD
            else:
                ax.cw = command_towards(state, State.OPERATION_ENABLED)
        else:
            self._compose_set_point(ax, now)

    def _compose_set_point(self, ax: _Axis, now: float):
        base = CW.ENABLE_OPERATION_CMD
        if ax.mode == MODE_HOMING:
            ax.cw = base | (CW.NEW_SET_POINT if ax.setpoint_busy else 0)
            return
        if ax.csp and ax.rate_limited and ax.request is not None and not ax.setpoint_busy:
            # cyclic synchronous position: a rate-limited target every SYNC, no handshake
            dt = min(max(now - ax.issued_t, 0.0), 3.0 * self.bus_cfg.sync_period)
            step = ax.cfg.max_velocity * ax.cfg.counts_per_metre * dt
            ax.mode = MODE_CSP
            ax.issued = ax.issued + int(max(-step, min(step, ax.request - ax.issued)))
            ax.issued_t = now
            ax.cw = base
            return
        if ax.mode == MODE_CSP:
            if ax.request is None or ax.rate_limited:
                ax.cw = base                        # holding the last target
                return
            ax.mode = MODE_PROFILE_POSITION         # a point-to-point move: back to profile position
            ax.cw = base | CW.CHANGE_SET_IMMEDIATELY
            return
        if ax.setpoint_busy:
            if ax.statusword & SW.SET_POINT_ACK:
                ax.setpoint_busy = False            # drive took it: release bit 4
                ax.cw = base | CW.CHANGE_SET_IMMEDIATELY
            else:
                ax.cw = base | CW.NEW_SET_POINT | CW.CHANGE_SET_IMMEDIATELY
            return
        if ax.statusword & SW.SET_POINT_ACK:
            # an acknowledge still set with no set-point of ours pending: left over from a
            # stop (some drives clear bit 12 only on a falling edge of bit 4). Pulse bit 4
            # with the target the drive already holds, so it sees the edge and clears it.
            ax.stale_ack += 1
            if ax.stale_ack >= 5:
                ax.stale_ack = 0
                ax.setpoint_busy = True
                ax.seq_sent += 1
                ax.cw = base | CW.NEW_SET_POINT | CW.CHANGE_SET_IMMEDIATELY
                log.info("%s: stale set-point acknowledge; pulsing new-set-point at the held target", ax.cfg.name)
                return
            ax.cw = base | CW.CHANGE_SET_IMMEDIATELY
            return
        ax.stale_ack = 0
        if ax.request is None or ax.request == ax.issued:
            ax.cw = base | CW.CHANGE_SET_IMMEDIATELY
            return
        target = ax.request
        if ax.rate_limited:
            # the elapsed time is capped (a handshake takes 2 cycles) so that idling does not
            # bank a jump: a streamed target moves by at most max_velocity * elapsed
            dt = min(max(now - ax.issued_t, 0.0), 3.0 * self.bus_cfg.sync_period)
            step = ax.cfg.max_velocity * ax.cfg.counts_per_metre * dt
            target = ax.issued + int(max(-step, min(step, target - ax.issued)))
        if target == ax.issued:
            ax.cw = base | CW.CHANGE_SET_IMMEDIATELY
            return
        ax.issued, ax.issued_t = target, now
        ax.seq_sent += 1
        ax.setpoint_busy = True
        ax.cw = base | CW.NEW_SET_POINT | CW.CHANGE_SET_IMMEDIATELY

    # ------------------------------------------------------------------ operator actions
    def enable(self, timeout: float = 2.0) -> None:
        """Bring every drive to OPERATION ENABLED holding its present position."""
        self._require_started()
        if self._fault is not None:
            raise FaultActive(f"cannot enable: fault {self._fault} not acknowledged (call acknowledge_fault())")
        with self._tx_lock:
            now = time.monotonic()
            for ax in self.axes:
                ax.issued = ax.position
                ax.issued_t = now
                ax.request = None
                ax.setpoint_busy = False
                ax.mode = MODE_PROFILE_POSITION
            self._mode = "enabling"
        self._wait(lambda: all(s == State.OPERATION_ENABLED for s in self.states().values()), timeout,
                   "OPERATION ENABLED on every drive")
        with self._tx_lock:
            if self._fault is None:
                self._mode = "enabled"

    def disable(self, timeout: float = 1.0) -> None:
        """Disable voltage on every drive (SWITCH ON DISABLED)."""
        self._require_started()
        self._mode = "disabled"
        if self._fault is None:
            self._wait(lambda: all(s == State.SWITCH_ON_DISABLED for s in self.states().values()), timeout,
                       "SWITCH ON DISABLED on every drive")

    def acknowledge_fault(self, timeout: float = 2.0) -> None:
        """Operator acknowledgement: check the cause is gone, reset drive faults, leave drives disabled.

        Raises FaultActive (and stays tripped) if a drive is still silent or faulty.
        Motion needs a further, explicit enable().
        """
        self._require_started()
        now = time.monotonic()
        b = self.bus_cfg
        if self._timing is not None:
            ended = self._timing.ended()
            if ended:
                raise FaultActive(f"cannot acknowledge: the bus-timing process ended ({ended}); call reconnect()")
            if self._timing.expired is not None:
                self._timing.rearm()      # host heartbeat on again; drives that left OPERATIONAL restart below
                self._wait(lambda: self._timing.expired is None, 1.0, "the host heartbeat to resume")
                time.sleep(2 * b.host_heartbeat_period)
                now = time.monotonic()
        # a drive that sent a boot-up message lost its configuration (heartbeat producer
        # included): it is configured and started again here, by SDO, in this (user) thread
        rebooted = [ax for ax in self.axes if ax.booted.is_set()]
        # the cause of every latched condition must be gone, not only the heartbeat: a drive
        # that died a moment ago still has a recent heartbeat but no longer answers SYNC
        for ax in self.axes:
            if ax in rebooted:
                continue
            if ax.hb_time is None or now - ax.hb_time > b.heartbeat_timeout:
                raise FaultActive(f"cannot acknowledge: {ax.cfg.name} (node {ax.cfg.node_id}) has no heartbeat")
            if ax.hb_state in (0x04, 0x7F):
                continue            # stopped / pre-operational (0x1029 after losing the host): no TPDO until started below
            missed = self.sync_count - 1 - ax.rx_sync
            if missed >= b.missed_pdo_cycles or (PDO_LOST, ax.cfg.node_id) in self._active_conditions and missed > 1:
                raise FaultActive(f"cannot acknowledge: {ax.cfg.name} (node {ax.cfg.node_id}) has not answered the "
                                  f"last {missed} SYNC cycles")
        if now - self._last_any_rx > b.missed_pdo_cycles * b.sync_period:
            raise FaultActive(f"cannot acknowledge: no frame from any drive for {1e3 * (now - self._last_any_rx):.0f} ms")
        for ax in rebooted:
            self._configure(ax)
            ax.node.nmt.send_command(0x01)
        # a drive that left OPERATIONAL by itself (0x1029 after losing the host) is started again
        left = [ax for ax in self.axes if ax not in rebooted and ax.hb_state in (0x04, 0x7F)]
        for ax in left:
            ax.node.nmt.send_command(0x01)
        restarted = rebooted + left
        if restarted:
            n0 = {ax.cfg.node_id: ax.rx_count for ax in restarted}
            self._wait(lambda: all(ax.hb_state == 5 and ax.rx_count > n0[ax.cfg.node_id] + 1 for ax in restarted),
                       timeout,
                       "restarted drives OPERATIONAL and answering SYNC")
        with self._tx_lock:
            self._fault = None
            self._active_conditions.clear()
            self._error_frames.clear()
            self._mode = "resetting"
            for ax in self.axes:
                ax.cw = CW.DISABLE_VOLTAGE
        sync0 = self.sync_count

        def reset_done():
            if self._fault is not None:         # the watchdog saw the cause again: still tripped
                raise FaultActive(f"fault again while acknowledging: {self._fault}")
            return self.sync_count > sync0 + 2 and all(s == State.SWITCH_ON_DISABLED for s in self.states().values())
        try:
            self._wait(reset_done, timeout, "SWITCH ON DISABLED on every drive after fault reset")
        finally:
            with self._tx_lock:
                if self._mode == "resetting":
                    self._mode = "disabled"
        if self._fault is not None:
            raise FaultActive(f"fault again while acknowledging: {self._fault}")

    # ------------------------------------------------------------------ commands
    def send_targets(self, cable_displacement, insertion: float) -> bool:
        """Stream new targets (m): clipped to the software limits, rate-limited to max_velocity.

        Non-blocking; returns False (and sends nothing new) while the group is tripped or
        not enabled. Non-finite values or a wrong shape raise ValueError.
        """
        c = np.asarray(cable_displacement, dtype=float).reshape(-1)
        if c.shape != (4,):
            raise ValueError(f"send_targets: cable_displacement must have 4 entries (m), got shape {c.shape}")
        vals = [float(x) for x in c] + [float(insertion)]
        for ax, v in zip(self.axes, vals):
            if not math.isfinite(v):
                raise ValueError(f"send_targets: {ax.cfg.name} target {v!r} is not finite")
        if not self.enabled:
            return False
        with self._tx_lock:
            for ax, v in zip(self.axes, vals):
                v = min(max(v, ax.cfg.min_position), ax.cfg.max_position)
                ax.request, ax.rate_limited = ax.cfg.to_counts(v), True
        return True

    def move_to(self, cable_displacement, insertion: float, wait: bool = True, timeout: float = 10.0) -> None:
        """Point-to-point move of all axes in profile position mode (profile limits of the axis file).

        Out-of-limit targets raise LimitError before anything is sent.
        """
        c = np.asarray(cable_displacement, dtype=float).reshape(-1)
        if c.shape != (4,):
            raise ValueError(f"move_to: cable_displacement must have 4 entries (m), got shape {c.shape}")
        vals = [float(x) for x in c] + [float(insertion)]
        for ax, v in zip(self.axes, vals):
            a = ax.cfg
            if not (math.isfinite(v) and a.min_position <= v <= a.max_position):
                raise LimitError(f"move_to: {a.name} target {v!r} m outside software limits "
                                 f"[{a.min_position}, {a.max_position}] m")
        self._require_enabled()
        with self._tx_lock:
            for ax, v in zip(self.axes, vals):
                ax.request, ax.rate_limited = ax.cfg.to_counts(v), False
            goal = [ax.request for ax in self.axes]
        if wait:
            self.wait_until_reached(goal, timeout)

    def wait_until_reached(self, goal_counts, timeout: float) -> None:
        def done():
            if self._fault is not None:
                raise FaultActive(f"move aborted: {self._fault}")
            return all(ax.issued == g and not ax.setpoint_busy and not ax.statusword & SW.SET_POINT_ACK
                       and ax.statusword & SW.TARGET_REACHED and ax.position == g
                       for ax, g in zip(self.axes, goal_counts))
        self._wait(done, timeout, "target reached on every axis")

    def home(self, method: int = 37, timeout: float = 5.0) -> None:
        """Homing mode (0x6098 = method, default 37: home on the present position), then back to pp."""
        self._require_enabled()
        for ax in self.axes:
            ax.node.sdo[0x6098].raw = method
        with self._tx_lock:
            for ax in self.axes:
                ax.mode, ax.setpoint_busy, ax.request = MODE_HOMING, False, None
        self._wait_syncs(2)
        with self._tx_lock:
            for ax in self.axes:
                ax.setpoint_busy = True              # bit 4 = homing operation start
        try:
            def done():
                if self._fault is not None:
                    raise FaultActive(f"homing aborted: {self._fault}")
                bad = [ax.cfg.name for ax in self.axes if ax.statusword & SW.HOMING_ERROR]
                if bad:
                    raise DriveError(f"homing error (method {method}) on {', '.join(bad)}")
                return all(ax.statusword & SW.HOMING_ATTAINED and ax.statusword & SW.TARGET_REACHED
                           for ax in self.axes)
            self._wait(done, timeout, "homing attained on every axis")
        finally:
            with self._tx_lock:
                for ax in self.axes:
                    ax.setpoint_busy = False
                    ax.mode = MODE_PROFILE_POSITION
            self._wait_syncs(2)
        with self._tx_lock:
            now = time.monotonic()
            for ax in self.axes:
                ax.issued, ax.issued_t, ax.request = ax.position, now, None

    # ------------------------------------------------------------------ measurements
    def read_positions(self) -> tuple[np.ndarray, float, float]:
        """(cable displacements (4,) m, insertion m, time.monotonic() of the oldest sample)."""
        counts = [ax.position for ax in self.axes]
        cable, ins = self.config.counts_to_si(counts)
        return cable, ins, min(ax.rx_time for ax in self.axes)

    def pdo_stats(self) -> dict:
        """SYNCs sent and TPDOs received per axis (lost = syncs - received, minus the one in flight)."""
        return {"syncs": self.sync_count, "received": {ax.cfg.name: ax.rx_count for ax in self.axes}}

    # ------------------------------------------------------------------ helpers
    def _require_started(self):
        if not self._started:
            raise DriveError("AxisGroup not started (call start())")

    def _require_enabled(self):
        self._require_started()
        if self._fault is not None:
            raise FaultActive(f"group is stopped by fault {self._fault}; acknowledge_fault() then enable()")
        if self._mode != "enabled":
            raise DriveError("drives not enabled (call enable())")

    def _wait(self, cond, timeout: float, what: str):
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise DriveError(f"timed out after {timeout} s waiting for {what}; states {self._state_text()}"
                                 + (f"; fault {self._fault}" if self._fault else ""))
            time.sleep(0.002)

    def _wait_syncs(self, n: int):
        s0 = self.sync_count
        self._wait(lambda: self.sync_count >= s0 + n, 1.0 + n * self.bus_cfg.sync_period, f"{n} SYNC cycles")

    def _state_text(self) -> str:
        out = []
        for ax in self.axes:
            try:
                out.append(f"{ax.cfg.name}={decode_state(ax.statusword).value}")
            except ValueError:
                out.append(f"{ax.cfg.name}=0x{ax.statusword:04X}")
        return ", ".join(out)

    def close(self) -> None:
        """Quick-stop (if enabled), stop the cycle, NMT pre-operational, disconnect."""
        if self._running:
            if self._mode in ("enabled", "enabling") and self._fault is None:
                self._trip(OPERATOR, None, "host closing")
            time.sleep(2 * self.bus_cfg.sync_period)
            self._running = False
            if self._thread is not None:
                self._thread.join(1.0)
            try:
                self.network.nmt.send_command(0x80)
            except Exception:
                pass
        self._stop_timing()
        self._started = False
        self.network.disconnect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class _HostTap(can.Listener):
    """Sees every frame, error frames included (canopen's own listener drops those)."""

    def __init__(self, group: AxisGroup):
        self.group = group
        self._asked = False

    def on_message_received(self, msg):
        if not self._asked:       # runs in the receive (notifier) thread: it gets the cycle's priority
            self._asked = True
            _request_realtime(self.group.bus_cfg.realtime_priority)
        self.group._on_any_frame(msg)

    def stop(self):
        pass


class _CycleStats:
    """Wake-up lateness and busy time of the cycle thread (s), last 100 000 cycles."""

    def __init__(self, keep: int = 100_000):
        self.keep = keep
        self.late: list[float] = []
        self.busy: list[float] = []

    def add(self, late: float, busy: float):
        if len(self.late) >= self.keep:
            del self.late[: self.keep // 10], self.busy[: self.keep // 10]
        self.late.append(late)
        self.busy.append(busy)

    def summary(self) -> dict:
        def q(xs, p):
            xs = sorted(xs)
            return xs[min(len(xs) - 1, int(p * len(xs)))] if xs else float("nan")
        return {"n": len(self.late), "late_median": q(self.late, 0.5), "late_p95": q(self.late, 0.95),
                "late_max": max(self.late, default=float("nan")),
                "busy_median": q(self.busy, 0.5), "busy_p95": q(self.busy, 0.95)}
