"""A forked worker process that answers requests from its parent over a Pipe.

Used to run an FE model's step on the second core (the simulated robot's step ahead of
time, the virtual bench's robot). Forked, so the model and everything it needs are the
parent's memory at the fork (nothing is pickled but the requests and the replies; with
``raw`` not even those: they are bytes, e.g. a float64 array's).
"""
from __future__ import annotations

import multiprocessing
import os
import signal
from typing import Any, Callable

__all__ = ["start_worker", "stop_worker"]

_PARENT_CHECK = 1.0  # s between checks that the parent is still alive while idle


def _serve(conn, handle: Callable[[Any], Any], parent_end=None, parent_pid: int | None = None,
           raw: bool = False) -> None:
    """Reply ``handle(request)`` to every request until ``None`` (with ``raw``: an empty
    message), the pipe closes or the parent dies. With ``raw`` requests and replies are
    bytes (a reply None is sent as an empty message). The parent's end of the pipe, inherited by the fork, is closed here: else
    this process itself would keep the pipe open and never see the parent go. A pipe end
    inherited by another child of the parent can still hide that, so while idle the
    worker also checks that its parent is the one that forked it (a SIGKILLed parent
    leaves it to init). Ctrl-C in the terminal signals the whole process group: the worker
    ignores SIGINT, the parent decides how to stop and then stops it. SIGTERM and SIGHUP
    get their default action back: a handler the parent had installed when it forked
    (teleop's and catheter-paper's stop requests) would otherwise keep the worker alive
    through the parent's terminate(), and multiprocessing's exit would wait for it forever."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    if parent_end is not None:
        parent_end.close()
    while True:
        try:
            if not conn.poll(_PARENT_CHECK):
                if parent_pid is not None and os.getppid() != parent_pid:
                    return
                continue
            msg = conn.recv_bytes() if raw else conn.recv()
        except (EOFError, OSError):
            return
        if msg is None or (raw and not msg):
            return
        reply = handle(msg)
        try:
            if raw:
                conn.send_bytes(b"" if reply is None else reply)
            else:
                conn.send(reply)
        except (OSError, ValueError):
            return


def start_worker(handle: Callable[[Any], Any], name: str, raw: bool = False):
    """Fork a daemon process serving ``handle`` (``raw``: bytes in and out, see the module
    doc); returns (parent connection, process)."""
    ctx = multiprocessing.get_context("fork")
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=_serve, args=(child, handle, conn, os.getpid(), raw), name=name, daemon=True)
    proc.start()
    child.close()
    return conn, proc


def stop_worker(conn, proc, timeout: float = 1.0, raw: bool = False) -> None:
    """Ask the worker to stop (``raw``: it was started raw), then terminate it if it does not."""
    try:
        if raw:
            conn.send_bytes(b"")
        else:
            conn.send(None)
    except (OSError, ValueError):
        pass
    proc.join(timeout)
    if proc.is_alive():
        proc.terminate()
        proc.join(timeout)
    conn.close()
