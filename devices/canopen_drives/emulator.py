"""Emulated CiA 402 stepper drives on a python-can bus (e.g. the in-process ``virtual`` bus).

Each drive is a ``canopen.LocalNode`` whose object dictionary is read from the shipped
``stepper.eds``; its SDO server, NMT slave and EMCY producer are the library's (the
heartbeat is sent from the emulator's motion thread at the 0x1017 period, one thread for all
drives). What the library does not do for a LocalNode is done here, as a real drive would:

* received RPDOs are decoded with the mapping the host wrote (0x1400/0x1600) and applied
  to the object dictionary (``LocalNode`` itself ignores PDOs);
* TPDOs are built from 0x1800/0x1A00 and sent on SYNC (transmission types 1..240);
* boot-up message on power-on and after NMT reset; the 0x1016 consumer heartbeat of the
  host is watched: when it expires, EMCY 0x8130 and the reaction configured in 0x6007
  (abort connection option code) and 0x1029 (error behaviour), see ``_on_host_lost``;
* the CiA 402 state machine (``cia402.next_state``), profile position mode with the
  set-point handshake, homing methods 35/37 (current position), software position limits
  0x607D (targets clipped, bit 11), following-error monitoring 0x6065/0x6066 (EMCY 0x8611),
  quick stop with option code 0x605A and deceleration 0x6085, fault reaction.

The motion model is a time-optimal trapezoid (``profile.plan_move``) with the profile
velocity/acceleration 0x6081/0x6083/0x6084 capped by the motor's limits 0x607F/0x60C5/0x60C6.
Positions are microstep counts.

Faults on demand (``DriveEmulator.inject``): ``limit`` (limit switch hit: EMCY 0x8612),
``following_error`` (the rotor stalls while the demand moves on: EMCY 0x8611 after the
timeout), ``power_loss`` (the node falls silent: no heartbeat, PDO or SDO), ``heartbeat_loss``
(its heartbeat producer stops), ``emcy`` (any error code, with fault reaction), and
``bus_silent`` (no drive's frame reaches the bus any more, while the drives still receive).

Every event of interest is logged with ``time.monotonic()`` in ``DriveEmulator.events`` —
fault injections, EMCYs sent, controlwords received that request a quick stop, state
changes, set-points accepted and targets reached — so tests can measure reaction times
from the drive's side of the bus.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import queue
import threading
import time
import weakref
from pathlib import Path
from typing import Iterable, Optional

import can
import canopen
from can.interfaces.virtual import VirtualBus

from .cia402 import CW, SW, State, MODE_CSP, MODE_HOMING, MODE_PROFILE_POSITION, next_state, statusword_for
from .profile import Profile, plan_move, plan_stop

__all__ = ["EDS_FILE", "EmulatedDrive", "DriveEmulator", "Event", "FAULT_KINDS", "RatedVirtualBus"]

log = logging.getLogger(__name__)

EDS_FILE = Path(__file__).with_name("stepper.eds")
FAULT_KINDS = ("limit", "following_error", "power_loss", "heartbeat_loss", "emcy", "bus_silent")

EMCY_FOLLOWING_ERROR = 0x8611
EMCY_REFERENCE_LIMIT = 0x8612
EMCY_HEARTBEAT = 0x8130
ERR_REG_GENERIC, ERR_REG_COMM, ERR_REG_DEVICE_PROFILE = 0x01, 0x10, 0x20

_NMT_OPERATIONAL = 5


_RATES: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()   # receive queue -> bit rate


class RatedVirtualBus(VirtualBus):
    """python-can's in-process virtual bus with a bit rate, as CAN controllers have: a node
    hears only frames sent at its own rate (at another rate a real controller sees no valid
    frame). Without ``bitrate`` it runs at 500 kbit/s, the default of pcan and kvaser.
    Registered as python-can interface ``virtual_rated`` (entry point ``can.interface``)."""

    DEFAULT_BITRATE = 500_000

    def __init__(self, channel="channel-0", bitrate: Optional[int] = None, **kwargs):
        super().__init__(channel=channel, **kwargs)
        self.bitrate = int(bitrate) if bitrate else self.DEFAULT_BITRATE
        _RATES[self.queue] = self.bitrate
        self.channel_info = f"{self.channel_info} at {self.bitrate} bit/s"

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        self._check_if_open()
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        for q in list(self.channel):
            if (q is self.queue and not self.receive_own_messages) or _RATES.get(q) != self.bitrate:
                continue
            m = copy.deepcopy(msg)
            m.timestamp, m.channel, m.is_rx = stamp, self.channel_id, q is not self.queue
            try:
                q.put(m, block=True, timeout=timeout)
            except queue.Full:
                raise can.CanOperationError("Could not send message to one or more recipients") from None


@dataclasses.dataclass(frozen=True)
class Event:
    t: float          # time.monotonic() on the drive's side
    node_id: int
    kind: str
    detail: object = None


class EmulatedDrive:
    """One emulated stepper drive (call its methods with the emulator's lock held)."""

    LIVE = (0x1001, 0x603F, 0x6041, 0x6061, 0x6062, 0x6064, 0x606C, 0x60F4)

    def __init__(self, emulator: "DriveEmulator", node_id: int, eds: Path,
                 max_velocity: int, max_acceleration: int):
        self.emu = emulator
        self.id = node_id
        self.eds = eds
        self.motor_vmax, self.motor_amax = int(max_velocity), int(max_acceleration)
        self.node = canopen.LocalNode(node_id, str(eds))
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        # NMT commands reach the drive only through DriveEmulator._on_nmt (so the library's
        # NmtSlave and this drive see them in a fixed order, and a powered-off node ignores them)
        self._nmt_on_command = self.node.nmt.on_command
        self.node.nmt.on_command = lambda can_id, data, timestamp: None   # one object per drive
        # heartbeat producer driven by the emulator's motion thread (one thread for all drives,
        # instead of one python-can periodic-send thread per drive)
        self.hb_period = 0.0
        self.hb_next = 0.0
        self.node.nmt.start_heartbeat = self._start_heartbeat
        self.node.nmt.stop_heartbeat = self._stop_heartbeat
        self.powered = False
        self.heartbeat_producing = True
        # quirk of some drives: the set-point acknowledge (statusword bit 12) is cleared only
        # by a falling edge of new-set-point (controlword bit 4) while operating, so it
        # survives a stop that came while it was set
        self.ack_clears_on_falling_edge = False
        self._reset_application()

    # -- power and NMT --------------------------------------------------------------------------
    def _reset_application(self):
        self.node.data_store.clear()
        self._set_od(0x607F, 0, self.motor_vmax)
        self._set_od(0x60C5, 0, self.motor_amax)
        self._set_od(0x60C6, 0, self.motor_amax)
        self.state = State.SWITCH_ON_DISABLED
        self.cw = 0
        self.mode = MODE_PROFILE_POSITION
        self.p_dem = self.p_act = 0.0
        self.v_dem = 0.0
        self.profile: Optional[Profile] = None
        self.target = 0
        self.queued: Optional[int] = None
        self.sp_ack = False
        self.target_reached = True
        self.internal_limit = False
        self.following_error = False
        self.homing_attained = self.homing_error = False
        self.fe_since: Optional[float] = None
        self.stalled = False
        self.error_code = 0
        self.error_register = 0
        self.rpdos: dict[int, list[tuple[int, int, int]]] = {}
        self.tpdos: list[tuple[int, int, list[tuple[int, int, int]]]] = []
        self.sync_count = 0
        self.host_hb_last: Optional[float] = None
        self.host_hb_expired = False
        self._batch = False
        self._pending_cw = None
        self._last_step = None

    def _start_heartbeat(self, heartbeat_time_ms: int):
        self.hb_period = heartbeat_time_ms / 1000.0
        self.hb_next = time.monotonic()

    def _stop_heartbeat(self):
        self.hb_period = 0.0

    def heartbeat_due(self, now: float) -> bool:
        if not (self.powered and self.heartbeat_producing and self.hb_period > 0 and now >= self.hb_next):
            return False
        self.hb_next = max(self.hb_next + self.hb_period, now - self.hb_period)
        return True

    def power_on(self):
        """Boot: reset the application, send the boot-up message, enter PRE-OPERATIONAL."""
        self._reset_application()
        self.powered = True
        self.heartbeat_producing = True
        if not self.node.has_network():
            self.emu.network.add_node(self.node)
        self.node.nmt._state = 0
        self._emit("boot")
        self.node.network.send_message(0x700 + self.id, [0])          # boot-up
        self.node.nmt.send_command(0x80)                                 # -> PRE-OPERATIONAL, heartbeat 0x1017
        self._subscribe_pdos()

    def power_off(self):
        """The node falls silent: no heartbeat, no PDO, no SDO answer."""
        self.powered = False
        self.node.nmt.stop_heartbeat()
        if self.node.has_network():
            del self.emu.network[self.id]
        self.profile = None
        self.v_dem = 0.0

    def on_nmt(self, cmd: int):
        """Called after canopen's NmtSlave has taken the command."""
        if not self.powered:
            return
        if cmd in (0x81, 0x82):   # reset node / reset communication: boot again
            if cmd == 0x81:
                self._reset_application()
            else:                 # communication objects to power-on values: no watch on the host yet
                self.node.data_store.pop(0x1016, None)
                self.host_hb_last, self.host_hb_expired = None, False
            self.node.nmt.stop_heartbeat()
            self.node.nmt._state = 0
            self._emit("boot")
            self.node.network.send_message(0x700 + self.id, [0])
            self.node.nmt.send_command(0x80)
            self._subscribe_pdos()
        elif cmd == 0x01:
            self._load_pdo_config()
            self._emit("nmt", "OPERATIONAL")
        else:
            if self.state == State.OPERATION_ENABLED:   # 0x6007 abort connection: quick stop
                self._enter(State.QUICK_STOP_ACTIVE)
            self._emit("nmt", canopen.nmt.NMT_STATES.get(self.node.nmt._state))
        if not self.heartbeat_producing:
            self.node.nmt.stop_heartbeat()

    @property
    def operational(self) -> bool:
        return self.powered and self.node.nmt._state == _NMT_OPERATIONAL

    # -- object dictionary ---------------------------------------------------------------------------
    def _od(self, index: int, sub: int = 0) -> int:
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        return obj.decode_raw(self.node.get_data(index, sub))

    def _set_od(self, index: int, sub: int, value: int):
        obj = self.node.object_dictionary[index]
        if not isinstance(obj, canopen.objectdictionary.ODVariable):
            obj = obj[sub]
        self.node.data_store.setdefault(index, {})[sub] = obj.encode_raw(value)

    def statusword(self) -> int:
        sw = statusword_for(self.state) | SW.REMOTE
        if self.error_code and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            sw |= SW.WARNING
        if self.target_reached:
            sw |= SW.TARGET_REACHED
        if self.internal_limit:
            sw |= SW.INTERNAL_LIMIT
        if self.mode == MODE_HOMING:
            sw |= (SW.HOMING_ATTAINED if self.homing_attained else 0) | (SW.HOMING_ERROR if self.homing_error else 0)
        elif self.mode == MODE_CSP:     # bit 12: the drive follows the command value
            follows = self.state == State.OPERATION_ENABLED
            sw |= (SW.SET_POINT_ACK if follows else 0) | (SW.FOLLOWING_ERROR if self.following_error else 0)
        else:
            sw |= (SW.SET_POINT_ACK if self.sp_ack else 0) | (SW.FOLLOWING_ERROR if self.following_error else 0)
        return sw

    def _on_read(self, index, subindex, od):
        if index == 0x6041:
            return self.statusword()
        if index == 0x6064:
            return int(round(self.p_act))
        if index == 0x6062:
            return int(round(self.p_dem))
        if index == 0x606C:
            return int(round(self.v_dem))
        if index == 0x60F4:
            return int(round(self.p_dem - self.p_act))
        if index == 0x6061:
            return self.mode
        if index == 0x603F:
            return self.error_code
        if index == 0x1001:
            return self.error_register
        return None

    def _on_write(self, index, subindex, od, data):
        if index == 0x6040:
            self._pending_cw = od.decode_raw(data)
            if not self._batch:
                self._apply_controlword(self._pending_cw)
        elif index == 0x6060:
            self.mode = od.decode_raw(data)
            if self.mode == MODE_HOMING:
                self.homing_attained = self.homing_error = False
        elif index == 0x1016 and subindex == 1:
            self.host_hb_last, self.host_hb_expired = None, False
        elif index == 0x1005:
            cob = od.decode_raw(data) & 0x7FF
            if cob != 0x80:
                self.emu.note_sync_cob(cob)

    # -- PDOs ------------------------------------------------------------------------------------
    def _mapping(self, map_index: int) -> list[tuple[int, int, int]]:
        n = self._od(map_index, 0)
        out = []
        for k in range(1, n + 1):
            v = self._od(map_index, k)
            out.append((v >> 16, (v >> 8) & 0xFF, v & 0xFF))
        return out

    def _subscribe_pdos(self):
        self.rpdos = {}
        for n in range(4):
            if 0x1400 + n in self.node.object_dictionary:
                cob = self._od(0x1400 + n, 1)
                if not cob & 0x80000000:
                    self.rpdos[cob & 0x7FF] = self._mapping(0x1600 + n)
        self.emu.watch_rpdos(self, self.rpdos.keys())

    def _load_pdo_config(self):
        self._subscribe_pdos()
        self.tpdos = []
        for n in range(4):
            if 0x1800 + n in self.node.object_dictionary:
                cob = self._od(0x1800 + n, 1)
                if not cob & 0x80000000:
                    self.tpdos.append((cob & 0x7FF, self._od(0x1800 + n, 2), self._mapping(0x1A00 + n)))

    def on_rpdo(self, cob: int, data: bytes, now: float):
        if not self.operational or cob not in self.rpdos:
            return
        mapping = self.rpdos[cob]
        need = sum(bits for _, _, bits in mapping) // 8
        if len(data) < need:
            self._emcy(0x8210, ERR_REG_COMM, fault=False)        # PDO not processed: length error
            return
        self._batch, self._pending_cw, off = True, None, 0
        try:
            for index, sub, bits in mapping:
                nbytes = bits // 8
                self.node.set_data(index, sub, bytes(data[off:off + nbytes]))
                off += nbytes
        finally:
            self._batch = False
        if self._pending_cw is not None:
            self._apply_controlword(self._pending_cw, now)

    def tpdo_frames(self) -> list[tuple[int, bytes]]:
        if not self.operational:
            return []
        self.sync_count += 1
        frames = []
        for cob, ttype, mapping in self.tpdos:
            if 1 <= ttype <= 240 and self.sync_count % ttype == 0:
                frames.append((cob, b"".join(self.node.get_data(i, s) for i, s, _ in mapping)))
        return frames

    # -- device control ------------------------------------------------------------------------------
    def _apply_controlword(self, cw: int, now: Optional[float] = None):
        now = time.monotonic() if now is None else now
        prev, self.cw = self.cw, cw
        if (cw & 0x06) == 0x02 and (prev & 0x06) != 0x02:
            self._emit("cw_quick_stop", cw, now)
        new = next_state(self.state, cw, prev, self._od(0x605A))
        if new != self.state:
            self._enter(new, now)
        if self.state != State.OPERATION_ENABLED:
            return
        rising = bool(cw & CW.NEW_SET_POINT) and not prev & CW.NEW_SET_POINT
        if self.mode == MODE_PROFILE_POSITION:
            if not self.ack_clears_on_falling_edge and not cw & CW.NEW_SET_POINT:
                self.sp_ack = False
            elif self.ack_clears_on_falling_edge and prev & CW.NEW_SET_POINT and not cw & CW.NEW_SET_POINT:
                self.sp_ack = False
            if rising and not self.sp_ack:
                self._accept_set_point(cw, now)
            if cw & CW.HALT and not prev & CW.HALT:
                self.profile = plan_stop(now, self.p_dem, self.v_dem, self._od(0x6084))
        elif self.mode == MODE_HOMING and rising:
            self._home(now)

    def _enter(self, new: State, now: Optional[float] = None):
        now = time.monotonic() if now is None else now
        old, self.state = self.state, new
        self._emit("state", new.value, now)
        if new in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            self.queued = None
            self.profile = plan_stop(now, self.p_dem, self.v_dem, self._od(0x6085))
            self.target_reached = self.v_dem == 0.0
        elif new in (State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.FAULT):
            # power stage off or not yet operating: no motion; demand follows the rotor
            self.profile, self.queued, self.v_dem = None, None, 0.0
            self.p_dem = self.p_act
            self.fe_since, self.following_error = None, False
            if not self.ack_clears_on_falling_edge:
                self.sp_ack = False
        elif new == State.OPERATION_ENABLED:
            self.p_dem = self.p_act
            self.target = int(round(self.p_act))
            self._set_od(0x607A, 0, self.target)     # hold until the host sends a target
            self.target_reached, self.internal_limit = True, False
        if old == State.FAULT and new == State.SWITCH_ON_DISABLED:
            self.error_code, self.error_register = 0, 0
            self.node.emcy.reset()
            self._emit("emcy_reset", None, now)

    def _limits(self) -> tuple[int, int]:
        return self._od(0x607D, 1), self._od(0x607D, 2)

    def _profile_params(self) -> tuple[float, float, float]:
        v = min(self._od(0x6081), self._od(0x607F))
        a = min(self._od(0x6083), self._od(0x60C5))
        d = min(self._od(0x6084), self._od(0x60C6))
        return float(max(v, 1)), float(max(a, 1)), float(max(d, 1))

    def _accept_set_point(self, cw: int, now: float):
        target = self._od(0x607A)
        if cw & CW.RELATIVE:
            target += self.target
        lo, hi = self._limits()
        self.internal_limit = not lo <= target <= hi
        target = min(max(target, lo), hi)
        self.sp_ack = True
        if cw & CW.CHANGE_SET_IMMEDIATELY or self.profile is None:
            self._start_move(target, now)
        else:
            self.queued = target
        self._emit("set_point", target, now)

    def _start_move(self, target: int, now: float):
        v, a, d = self._profile_params()
        self.target = target
        self.profile = plan_move(now, self.p_dem, self.v_dem, float(target), v, a, d)
        self.target_reached = False
        self._emit("profile", (target, self.profile.duration, v, a, d), now)

    def _home(self, now: float):
        method = self._od(0x6098)
        if method in (35, 37):   # homing on the current position
            offset = self._od(0x607C)
            self.p_act = self.p_dem = float(offset)
            self.target = offset
            self.homing_attained, self.homing_error, self.target_reached = True, False, True
            self._emit("homed", offset, now)
        else:
            self.homing_attained, self.homing_error = False, True
            self._emit("homing_error", method, now)

    def _emcy(self, code: int, register: int, fault: bool, now: Optional[float] = None):
        now = time.monotonic() if now is None else now
        self.error_code, self.error_register = code, register | ERR_REG_GENERIC
        if self.powered:
            self.node.emcy.send(code, self.error_register)
        self._emit("emcy", code, now)
        if fault and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            if self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
                self._enter(State.FAULT_REACTION_ACTIVE, now)
            else:
                self._enter(State.FAULT, now)

    def _emit(self, kind: str, detail=None, now: Optional[float] = None):
        self.emu.events.append(Event(time.monotonic() if now is None else now, self.id, kind, detail))

    # -- time step -----------------------------------------------------------------------------------
    def step(self, now: float):
        if not self.powered:
            return
        dt, self._last_step = (0.0 if self._last_step is None else now - self._last_step), now
        if self.mode == MODE_CSP and self.state == State.OPERATION_ENABLED and self.profile is None and dt > 0:
            # cyclic synchronous position: follow the target at most at the motor's speed
            lo, hi = self._limits()
            target = self._od(0x607A)
            self.internal_limit = not lo <= target <= hi
            target = min(max(target, lo), hi)
            dp = max(-self.motor_vmax * dt, min(self.motor_vmax * dt, target - self.p_dem))
            self.p_dem, self.v_dem = self.p_dem + dp, dp / dt
            self.target, self.target_reached = target, self.p_dem == target
        if self.profile is not None:
            p, v, done = self.profile.at(now)
            if done:
                moving = self.state == State.OPERATION_ENABLED
                p = float(self.target) if moving else p
                self.profile, v = None, 0.0
                if moving and self.queued is not None:
                    q, self.queued = self.queued, None
                    self.p_dem = p
                    self._start_move(q, now)
                    p, v = self.p_dem, 0.0
                else:
                    self.target_reached = True
                    self._emit("target_reached", int(round(p)), now)
            self.p_dem, self.v_dem = p, v
        if not self.stalled:
            self.p_act = self.p_dem
        if self.state == State.FAULT_REACTION_ACTIVE and self.profile is None:
            self._enter(State.FAULT, now)
        elif self.state == State.QUICK_STOP_ACTIVE and self.profile is None and self._od(0x605A) in (1, 2, 3):
            self._enter(State.SWITCH_ON_DISABLED, now)
        if self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE):
            self._check_following_error(now)
            lo, hi = self._limits()
            if not lo <= round(self.p_act) <= hi:
                self.internal_limit = True
                self._emcy(EMCY_REFERENCE_LIMIT, ERR_REG_DEVICE_PROFILE, fault=True, now=now)
        self._check_host_heartbeat(now)

    def _check_following_error(self, now: float):
        err = abs(self.p_dem - self.p_act)
        if err > self._od(0x6065):
            if self.fe_since is None:
                self.fe_since = now
            elif now - self.fe_since > self._od(0x6066) / 1000.0 and not self.following_error:
                self.following_error = True
                self._emcy(EMCY_FOLLOWING_ERROR, ERR_REG_DEVICE_PROFILE, fault=True, now=now)
        else:
            self.fe_since = None

    def on_host_heartbeat(self, now: float):
        self.host_hb_last = now
        self.host_hb_expired = False

    def _check_host_heartbeat(self, now: float):
        entry = self._od(0x1016, 1)
        ms = entry & 0xFFFF
        if not ms or self.host_hb_last is None or self.host_hb_expired:
            return
        if now - self.host_hb_last > ms / 1000.0:
            self.host_hb_expired = True
            self._on_host_lost(now)

    def _on_host_lost(self, now: float):
        """Heartbeat consumer event: EMCY 0x8130 (CiA 301), then what the drive is configured
        to do: 0x6007 abort connection option code (CiA 402: 0 no action, 1 fault, 2 disable
        voltage, 3 quick stop) and 0x1029 sub 1 communication error behaviour (CiA 301:
        0 pre-operational, 1 no change, 2 stopped). Without 0x6007 in its EDS the drive faults."""
        od = self.node.object_dictionary
        action = self._od(0x6007) if 0x6007 in od else 1
        self._emcy(EMCY_HEARTBEAT, ERR_REG_COMM, fault=action == 1, now=now)
        if action == 2 and self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE, State.SWITCHED_ON,
                                          State.READY_TO_SWITCH_ON):
            self._enter(State.SWITCH_ON_DISABLED, now)
        elif action == 3 and self.state == State.OPERATION_ENABLED:
            self._enter(State.QUICK_STOP_ACTIVE, now)
        if 0x1029 in od and self.node.nmt._state == _NMT_OPERATIONAL:
            behaviour = self._od(0x1029, 1)
            if behaviour in (0, 2):
                self.node.nmt.send_command(0x80 if behaviour == 0 else 0x02)
                self._emit("nmt", "PRE-OPERATIONAL" if behaviour == 0 else "STOPPED", now)

    def host_heartbeat_id(self) -> int:
        return (self._od(0x1016, 1) >> 16) & 0x7F


class DriveEmulator:
    """A set of emulated drives sharing one python-can bus, stepped by one thread at ``tick`` s.

    Parameters: ``node_ids`` with each drive's motor limits (counts/s, counts/s^2) in
    ``max_velocity``/``max_acceleration`` (same for all, or a dict by node id).
    Use ``from_axes(config, ...)`` to build the drives of an ``AxesConfig``.
    """

    def __init__(self, node_ids: Iterable[int], channel: str, interface: str = "virtual",
                 eds: Path = EDS_FILE, max_velocity=200_000, max_acceleration=1_000_000,
                 tick: float = 0.001, bus: Optional[can.BusABC] = None, realtime_priority: int = 0,
                 **bus_kwargs):
        self.realtime_priority = int(realtime_priority)   # SCHED_FIFO for its threads (they stand for hardware)
        self.events: list[Event] = []
        self.lock = threading.RLock()
        self.tick = tick
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05   # receive-thread poll: close() returns promptly
        self._bus_args = dict(interface=interface, channel=channel, **bus_kwargs)
        self.drives: dict[int, EmulatedDrive] = {}
        for nid in node_ids:
            vmax = max_velocity[nid] if isinstance(max_velocity, dict) else max_velocity
            amax = max_acceleration[nid] if isinstance(max_acceleration, dict) else max_acceleration
            self.drives[nid] = EmulatedDrive(self, nid, eds, vmax, amax)
        self._rpdo_owner: dict[int, EmulatedDrive] = {}
        self._sync_cobs = {0x80}
        self._host_hb_cobs: set[int] = set()
        self._thread: Optional[threading.Thread] = None
        self._running = False
        self.muted = False
        send = self.network.send_message

        def send_unless_muted(can_id, data, remote=False):
            if not self.muted:
                send(can_id, data, remote)
        self.network.send_message = send_unless_muted
        self.frames_in = 0
        self.tpdos_sent = 0

    @classmethod
    def from_axes(cls, config, channel: str, interface: str = "virtual", margin: float = 1.5, **kw):
        """Drives for every axis of an ``AxesConfig``; motor limits = ``margin`` x the axis limits."""
        vmax = {a.node_id: a.speed_counts(margin * a.max_velocity) for a in config.axes}
        amax = {a.node_id: a.speed_counts(margin * a.qs_deceleration) for a in config.axes}
        if config.bus.bitrate and "bitrate" not in kw:
            kw["bitrate"] = config.bus.bitrate          # the drives are set up for the rig's bit rate
        return cls([a.node_id for a in config.axes], channel, interface,
                   max_velocity=vmax, max_acceleration=amax, **kw)

    # -- life cycle ------------------------------------------------------------------------------------
    def start(self):
        """Connect, power every drive on (boot-up messages), start the motion thread."""
        self.network.listeners.append(_Tap(self))
        self.network.connect(**self._bus_args)
        self.network.subscribe(0, self._on_nmt)
        with self.lock:
            for d in self.drives.values():
                d.power_on()
        self._running = True
        self._thread = threading.Thread(target=self._run, name="drive-emulator", daemon=True)
        self._thread.start()
        return self

    def close(self):
        self._running = False
        if self._thread is not None:
            self._thread.join(2.0)
        with self.lock:
            for d in self.drives.values():
                d.node.nmt.stop_heartbeat()
        self.network.disconnect()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def _run(self):
        from .drive import _request_realtime
        _request_realtime(self.realtime_priority)
        next_t = time.monotonic()
        while self._running:
            next_t += self.tick
            now = time.monotonic()
            beats = []
            with self.lock:
                for d in self.drives.values():
                    try:
                        d.step(now)
                    except Exception:   # keep the other drives alive; a drive bug is logged
                        log.exception("emulated drive %d step failed", d.id)
                    if d.heartbeat_due(now):
                        beats.append((0x700 + d.id, bytes([d.node.nmt._state])))
            for cob, data in beats:
                self.network.send_message(cob, data)
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_t = time.monotonic()

    # -- bus callbacks (receive thread) ----------------------------------------------------------------
    def watch_rpdos(self, drive: EmulatedDrive, cobs):
        for cob, owner in list(self._rpdo_owner.items()):
            if owner is drive:
                del self._rpdo_owner[cob]
        for cob in cobs:
            self._rpdo_owner[cob] = drive

    def note_sync_cob(self, cob: int):
        self._sync_cobs.add(cob)

    def _on_nmt(self, can_id, data, timestamp):
        cmd, nid = data[0], data[1]
        with self.lock:
            for d in self.drives.values():
                if nid in (0, d.id) and d.powered:
                    d._nmt_on_command(can_id, data, timestamp)
                    d.on_nmt(cmd)

    def on_frame(self, msg: can.Message):
        if msg.is_error_frame or msg.is_remote_frame:
            return
        now = time.monotonic()
        cob = msg.arbitration_id
        self.frames_in += 1
        if cob in self._sync_cobs:
            self._on_sync()
            return
        with self.lock:
            owner = self._rpdo_owner.get(cob)
            if owner is not None:
                owner.on_rpdo(cob, msg.data, now)
                return
            if 0x701 <= cob <= 0x77F:
                for d in self.drives.values():
                    if d.powered and cob == 0x700 + d.host_heartbeat_id():
                        d.on_host_heartbeat(now)

    def _on_sync(self):
        with self.lock:
            frames = [f for d in self.drives.values() for f in d.tpdo_frames()]
        for cob, data in frames:
            self.network.send_message(cob, data)
        self.tpdos_sent += len(frames)

    # -- faults on demand --------------------------------------------------------------------------------
    def inject(self, node_id: Optional[int], kind: str, code: int = 0xFF00) -> float:
        """Inject fault ``kind`` (one of FAULT_KINDS) on ``node_id``; returns the injection time."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; expected one of {FAULT_KINDS}")
        with self.lock:
            now = time.monotonic()
            self.events.append(Event(now, node_id or 0, "inject", kind))
            if kind == "bus_silent":     # every drive's transmissions are lost; they still receive
                self.muted = True
                for d in self.drives.values():
                    d.node.nmt.stop_heartbeat()
                return now
            d = self._drive(node_id)
            if kind == "limit":
                d.internal_limit = True
                d._emcy(EMCY_REFERENCE_LIMIT, ERR_REG_DEVICE_PROFILE, fault=True, now=now)
            elif kind == "following_error":
                d.stalled = True   # rotor stops; demand goes on -> 0x8611 after 0x6066 ms
            elif kind == "power_loss":
                d.power_off()
            elif kind == "heartbeat_loss":
                d.heartbeat_producing = False
                d.node.nmt.stop_heartbeat()
            elif kind == "emcy":
                d._emcy(code, ERR_REG_GENERIC, fault=True, now=now)
            return now

    def clear(self, node_id: Optional[int]):
        """Remove the cause of an injected fault (power back on reboots the drive; None: the bus)."""
        with self.lock:
            if node_id is None:
                self.muted = False
                for d in self.drives.values():
                    if d.powered and d.heartbeat_producing:
                        d.node.nmt.start_heartbeat(d._od(0x1017))
                return
            d = self._drive(node_id)
            d.stalled = False
            if not d.powered:
                d.power_on()
            elif not d.heartbeat_producing:
                d.heartbeat_producing = True
                d.node.nmt.start_heartbeat(d._od(0x1017))

    def _drive(self, node_id) -> EmulatedDrive:
        if node_id not in self.drives:
            raise ValueError(f"no emulated drive with node id {node_id!r} (have {sorted(self.drives)})")
        return self.drives[node_id]

    def events_of(self, kind: str, node_id: Optional[int] = None, after: float = float("-inf")) -> list[Event]:
        with self.lock:
            return [e for e in self.events
                    if e.kind == kind and (node_id is None or e.node_id == node_id) and e.t >= after]


class _Tap(can.Listener):
    """Feeds every frame to the emulator (PDOs, SYNC, host heartbeat), besides canopen's listener."""

    def __init__(self, emu: DriveEmulator):
        self.emu = emu
        self._asked = False

    def on_message_received(self, msg):
        if not self._asked:
            self._asked = True
            from .drive import _request_realtime
            _request_realtime(self.emu.realtime_priority)
        try:
            self.emu.on_frame(msg)
        except Exception:
            log.exception("emulator frame handling failed")

    def stop(self):
        pass
