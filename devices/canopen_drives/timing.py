"""The bus-timing process: SYNC producer and host heartbeat in an OS process of their own.

In the host's process, the numba kernels' compilation and Drake's simulator hold the GIL
for up to ~150 ms, longer than a drive's watch on the host heartbeat (0x1016). SYNC and the
host's NMT heartbeat (COB-ID 0x700 + host node id, state 0x05) are therefore sent by a
separate Python interpreter with its own python-can bus on the same interface, channel and
bit rate (SocketCAN and the ``udp_host`` interface deliver one process's frames to the
others'; an in-process ``virtual`` bus cannot, and keeps the cycle thread of
:class:`~.drive.AxisGroup`). The process is started with ``subprocess`` (a fresh
interpreter that imports only python-can, as multiprocessing's spawn would, without
re-importing the caller's ``__main__``; Linux only), and runs under SCHED_FIFO where the OS permits it,
else at a raised nice priority, else normally; what took effect is logged.

Fail-safe, both ways:

* the host feeds a keep-alive (its ``time.monotonic()``, s, in shared memory) every cycle;
  when it is older than ``host_stall_timeout`` the timing process stops the host heartbeat
  (latched until :meth:`BusTiming.rearm`), so the drives' consumer-heartbeat watch runs
  out and they quick-stop by themselves; if the host dies (its end of the control pipe
  closes) the timing process stops at once and exits;
* the host polls the timing process every cycle: an exit is seen within one cycle,
  a process that stopped sending SYNC (``stalled_for``) as well.

Shared memory (an anonymous file mapped by both, float64 slots): SYNC count and times (a
ring), heartbeat count, keep-alive, armed/expired flags, worst wake-up lateness.
"""
from __future__ import annotations

import json
import logging
import mmap
import os
import select
import struct
import subprocess
import sys
import time
from typing import Optional

__all__ = ["BusTiming", "TimingError", "IN_PROCESS_INTERFACES", "SUPPORTED"]

log = logging.getLogger(__name__)

IN_PROCESS_INTERFACES = ("virtual", "virtual_rated")   # buses that link only the buses of one process
SUPPORTED = hasattr(os, "memfd_create") and sys.platform.startswith("linux")   # anonymous shared memory, pipes in select

# slots (float64) of the shared memory
SYNC_COUNT, LAST_SYNC, HB_COUNT, LAST_HB, KEEPALIVE, ARMED, EXPIRED, EXPIRED_AGE, PRODUCE_HB, \
    REARM, LATE_MAX, SEND_ERRORS, KEEPALIVE_AGE_MAX, SYNC_GAP_MAX = range(14)
RING0, RING = 16, 64
_SIZE = 8 * (RING0 + RING)


class TimingError(RuntimeError):
    """The bus-timing process could not be started (its message says why)."""


def _set_priority(priority: int) -> str:
    """SCHED_FIFO at ``priority``, else nice -10, else nothing: what took effect (text)."""
    why = []
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            return f"SCHED_FIFO priority {priority}"
        except (AttributeError, OSError) as e:
            why.append(f"SCHED_FIFO {priority}: {e}")
    try:
        os.setpriority(os.PRIO_PROCESS, 0, -10)
        return "nice -10 (SCHED_FIFO not permitted: " + "; ".join(why) + ")" if why else "nice -10"
    except (AttributeError, OSError) as e:
        why.append(f"nice -10: {e}")
    return "normal scheduling (" + "; ".join(why) + "; grant CAP_SYS_NICE or an rtprio limit)"


class BusTiming:
    """Host-side handle of the bus-timing process (see module doc). Times in s (monotonic).

    ``bus_args``: python-can ``can.Bus`` keyword arguments (interface, channel, bitrate...);
    ``sync_period``, ``heartbeat_period``: SYNC and host-heartbeat periods; ``host_node_id``;
    ``stall_timeout``: keep-alive age at which the heartbeat stops; ``priority``: SCHED_FIFO
    priority to ask for (0: nice only)."""

    def __init__(self, bus_args: dict, sync_period: float, heartbeat_period: float, host_node_id: int,
                 stall_timeout: float, priority: int = 0, sync_cob: int = 0x80):
        self.params = dict(bus_args=bus_args, sync_period=sync_period, heartbeat_period=heartbeat_period,
                           host_node_id=host_node_id, stall_timeout=stall_timeout, priority=priority,
                           sync_cob=sync_cob)
        self.proc: Optional[subprocess.Popen] = None
        self.scheduling = ""
        self._fd = os.memfd_create("catheter-bus-timing", os.MFD_CLOEXEC)
        os.ftruncate(self._fd, _SIZE)
        self._mem = mmap.mmap(self._fd, _SIZE)
        self._slots = memoryview(self._mem).cast("d")
        self._slots[PRODUCE_HB] = 1.0

    # ------------------------------------------------------------------ life cycle
    def launch(self) -> "BusTiming":
        """Start the process (it opens its bus, then waits for arm(); see ready())."""
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", __name__, str(self._fd), json.dumps(self.params)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None,
                                     pass_fds=(self._fd,), env=env, close_fds=True)
        return self

    def start(self, timeout: float = 20.0) -> "BusTiming":
        """launch(), then ready()."""
        return self.launch().ready(timeout)

    def ready(self, timeout: float = 20.0) -> "BusTiming":
        """Wait until the process has opened its bus; raises TimingError if it could not."""
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        line = self.proc.stdout.readline().decode(errors="replace").strip() if ready else ""
        if not line.startswith("ok "):
            ended = self.proc.poll()
            self.stop()
            if line.startswith("error "):
                raise TimingError(line[6:])
            raise TimingError(f"the bus-timing process ended before opening its bus (exit code {ended}; see its "
                              f"error above)" if ended is not None else
                              f"the bus-timing process did not open its bus within {timeout} s")
        self.scheduling = line[3:]
        (log.info if self.scheduling.startswith("SCHED_FIFO") else log.warning)(
            "bus-timing process pid %d: SYNC every %.0f ms, host heartbeat every %.0f ms, %s", self.proc.pid,
            1e3 * self.params["sync_period"], 1e3 * self.params["heartbeat_period"], self.scheduling)
        return self

    def arm(self) -> None:
        """Feed the keep-alive and let the process produce SYNC and heartbeat from now on."""
        self.feed()
        self._slots[ARMED] = 1.0

    def feed(self, now: Optional[float] = None) -> None:
        """The host's keep-alive (call every cycle)."""
        self._slots[KEEPALIVE] = time.monotonic() if now is None else now

    def rearm(self) -> None:
        """After a host stall: heartbeat on again (operator acknowledgement)."""
        self.feed()
        self._slots[REARM] = self._slots[REARM] + 1.0

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the process (closing its pipe ends it) and wait for it."""
        if self.proc is not None:
            try:
                self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
            self.proc.stdout.close()
        if self._fd >= 0:
            self._slots.release()
            self._mem.close()
            os.close(self._fd)
            self._fd = -1

    # ------------------------------------------------------------------ state
    @property
    def pid(self) -> Optional[int]:
        return self.proc.pid if self.proc else None

    def ended(self) -> Optional[str]:
        """None while the process runs, else how it ended (text)."""
        if self.proc is None or self.proc.poll() is None:
            return None
        rc = self.proc.returncode
        return f"killed by signal {-rc}" if rc < 0 else f"exit code {rc}"

    @property
    def sync_count(self) -> int:
        return int(self._slots[SYNC_COUNT]) if self._fd >= 0 else 0

    def sync_times(self, n: int) -> list[float]:
        """time.monotonic() of the last ``n`` SYNCs sent (oldest first; fewer at the start)."""
        if self._fd < 0:
            return []
        k = int(self._slots[SYNC_COUNT])
        return [self._slots[RING0 + (i % RING)] for i in range(max(0, k - min(n, RING)), k)]

    def stalled_for(self, now: float) -> float:
        """s since the last SYNC (0 before arm())."""
        if self._fd < 0 or not self._slots[ARMED] or not self._slots[SYNC_COUNT]:
            return 0.0
        return max(0.0, now - self._slots[LAST_SYNC])

    @property
    def expired(self) -> Optional[float]:
        """Keep-alive age (s) at which the process stopped the heartbeat, or None."""
        return self._slots[EXPIRED_AGE] if self._fd >= 0 and self._slots[EXPIRED] else None

    @property
    def produce_heartbeat(self) -> bool:
        return bool(self._slots[PRODUCE_HB])

    @produce_heartbeat.setter
    def produce_heartbeat(self, on: bool) -> None:
        self._slots[PRODUCE_HB] = 1.0 if on else 0.0

    @property
    def keepalive_age_max(self) -> float:
        """Oldest keep-alive the timing process has seen so far (s): the host's worst stall."""
        return self._slots[KEEPALIVE_AGE_MAX] if self._fd >= 0 else float("nan")

    @property
    def sync_gap_max(self) -> float:
        """Longest interval between two SYNCs sent, as the timing process measured it (s)."""
        return self._slots[SYNC_GAP_MAX] if self._fd >= 0 else float("nan")

    @property
    def late_max(self) -> float:
        """Worst wake-up lateness of the timing loop so far (s)."""
        return self._slots[LATE_MAX] if self._fd >= 0 else float("nan")


# ---------------------------------------------------------------------- the process
def _serve(fd: int, p: dict) -> int:
    import can                 # only python-can: the process starts quickly and holds no GIL of the host's

    mem = mmap.mmap(fd, _SIZE)
    s = memoryview(mem).cast("d")
    out = sys.stdout
    try:
        bus = can.Bus(**p["bus_args"])
    except Exception as e:     # python-can raises OSError, CanError, ... by interface
        out.write(f"error cannot open the CAN bus for SYNC/heartbeat: {type(e).__name__}: {e}\n")
        out.flush()
        return 2
    scheduling = _set_priority(int(p["priority"]))
    out.write(f"ok {scheduling}\n")
    out.flush()
    period, stall = float(p["sync_period"]), float(p["stall_timeout"])
    hb_every = max(1, int(round(float(p["heartbeat_period"]) / period)))
    sync = can.Message(arbitration_id=int(p["sync_cob"]), data=b"", is_extended_id=False)
    beat = can.Message(arbitration_id=0x700 + int(p["host_node_id"]), data=b"\x05", is_extended_id=False)
    stdin = sys.stdin.buffer
    rearm_seen = 0.0
    last_sent = 0.0
    k = 0
    next_t = time.monotonic()
    try:
        while True:
            now = time.monotonic()
            if s[ARMED]:
                if k:
                    s[LATE_MAX] = max(s[LATE_MAX], now - next_t)
                if s[REARM] != rearm_seen:
                    rearm_seen = s[REARM]
                    s[EXPIRED] = 0.0
                age = now - s[KEEPALIVE]
                if not s[EXPIRED]:
                    s[KEEPALIVE_AGE_MAX] = max(s[KEEPALIVE_AGE_MAX], age)
                if age > stall and not s[EXPIRED]:
                    s[EXPIRED_AGE] = age
                    s[EXPIRED] = 1.0                    # latched: the host heartbeat stops
                n = int(s[SYNC_COUNT])
                s[RING0 + (n % RING)] = now
                s[LAST_SYNC] = now
                s[SYNC_COUNT] = n + 1                   # counted before the frame: a TPDO never precedes it
                try:
                    bus.send(sync)
                    sent = time.monotonic()
                    if k:
                        s[SYNC_GAP_MAX] = max(s[SYNC_GAP_MAX], sent - last_sent)
                    last_sent = sent
                    if k % hb_every == 0 and not s[EXPIRED] and s[PRODUCE_HB]:
                        bus.send(beat)
                        s[HB_COUNT] += 1
                        s[LAST_HB] = now
                except can.CanError:
                    s[SEND_ERRORS] += 1
                k += 1
                next_t += period
            else:
                next_t = now + period
            delay = next_t - time.monotonic()
            if delay < -0.5 * period:
                next_t = time.monotonic()               # late: no burst of SYNCs to catch up
                delay = 0.0
            ready, _, _ = select.select([stdin], [], [], max(0.0, delay))
            if ready and not stdin.read1(64):
                return 0                                # the host closed the pipe or died: stop at once
    finally:
        bus.shutdown()


if __name__ == "__main__":
    raise SystemExit(_serve(int(sys.argv[1]), json.loads(sys.argv[2])))
