"""The forked FE worker (catheter_drake/systems/worker.py) stops when its parent stops it,
whatever signal handlers the parent had when it forked."""
import signal
import time

from catheter_drake.systems.worker import start_worker, stop_worker


def _echo(msg):
    return msg


def test_worker_answers_and_stops():
    conn, proc = start_worker(_echo, "echo")
    conn.send(41)
    assert conn.recv() == 41
    stop_worker(conn, proc)
    assert not proc.is_alive() and proc.exitcode == 0


def test_terminate_stops_a_worker_forked_under_a_sigterm_handler():
    # teleop installs a SIGTERM handler (a stop request) while it runs; a worker forked
    # then must still die on terminate(), which multiprocessing's exit sends to its
    # daemonic children before waiting for them (a hang at exit before the fix)
    previous = signal.signal(signal.SIGTERM, lambda *_: None)
    try:
        conn, proc = start_worker(_echo, "echo")
    finally:
        signal.signal(signal.SIGTERM, previous)
    try:
        conn.send(1)               # the worker is serving (past its start-up)
        assert conn.recv() == 1
        proc.terminate()
        proc.join(10.0)
        assert not proc.is_alive(), "the worker ignored SIGTERM"
        assert proc.exitcode == -signal.SIGTERM
    finally:
        if proc.is_alive():
            proc.kill()
            proc.join(5.0)
        conn.close()


def test_worker_ignores_ctrl_c_of_the_process_group():
    conn, proc = start_worker(_echo, "echo")
    try:
        import os
        os.kill(proc.pid, signal.SIGINT)
        time.sleep(0.2)
        assert proc.is_alive()
        conn.send("still here")
        assert conn.recv() == "still here"
    finally:
        stop_worker(conn, proc)


def _twice(msg: bytes):
    import numpy as np
    x = np.frombuffer(msg, float)
    return None if x.size == 1 else 2.0 * x


def test_raw_worker_answers_bytes_none_as_empty_and_stops():
    import numpy as np
    conn, proc = start_worker(_twice, "twice", raw=True)
    try:
        buf = np.empty(4)
        for k in range(3):
            conn.send_bytes(np.arange(4.0) + k)
            assert conn.recv_bytes_into(buf) == 32
            assert buf.tolist() == [2.0 * (i + k) for i in range(4)]
        conn.send_bytes(np.zeros(1))            # the handler's None arrives as an empty message
        assert conn.recv_bytes_into(buf) == 0
    finally:
        stop_worker(conn, proc, raw=True)
    assert not proc.is_alive() and proc.exitcode == 0

