"""What every console command shares: ``--version``, the ``error: ...`` convention
(DESIGN.md section 12) and argument types that reject bad numbers at the boundary.

A user mistake ends a command with one line ``error: <what and where>`` on stderr and exit
status 2 (argument errors print the usage line first, as argparse does); nothing is
written. :class:`Parser` is an ``argparse.ArgumentParser`` with ``--version`` and that error
format; :func:`guard` turns :class:`UsageError` and
:class:`~catheter_drake.yamlio.ConfigError` raised by a ``main`` into that line.
"""
from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from importlib.metadata import PackageNotFoundError, version as _dist_version

from catheter_drake.yamlio import ConfigError, load_yaml

__all__ = ["Parser", "UsageError", "guard", "error", "package_version", "number", "set_item", "run_name"]

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention for a command stopped by Ctrl-C
EXIT_BROKEN_PIPE = 141  # 128 + SIGPIPE


class UsageError(ValueError):
    """A user mistake found after argument parsing (bad combination, bad value in context)."""


def package_version() -> str:
    """The installed distribution's version (importlib.metadata), or 'unknown' when the
    package runs from a source tree that was never installed."""
    try:
        return _dist_version("catheter_drake")
    except PackageNotFoundError:
        return "unknown"


def error(message: str) -> int:
    """Print ``error: message`` (one line) on stderr; return the usage exit status (2)."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr, flush=True)
    return EXIT_USAGE


class Parser(argparse.ArgumentParser):
    """argparse with ``--version`` and errors printed as the usage line + ``error: ...``."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")

    def error(self, message):  # argparse's hook: exit 2 after printing
        self.print_usage(sys.stderr)
        error(message)
        raise SystemExit(EXIT_USAGE)


def guard(main):
    """Decorate a ``main(argv=None) -> int``: UsageError / ConfigError become ``error: ...``
    and exit status 2; a Ctrl-C the command did not handle itself becomes ``interrupted``
    and status 130; a closed stdout (a pipe into ``head``) ends quietly with status 141
    (no traceback in any case)."""
    @functools.wraps(main)
    def wrapped(argv=None):
        try:
            return main(argv)
        except (UsageError, ConfigError) as e:
            return error(str(e))
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr, flush=True)
            return EXIT_INTERRUPTED
        except BrokenPipeError:
            # the reader went away (`... | head`): stop quietly, as a shell tool killed by SIGPIPE
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return EXIT_BROKEN_PIPE
    return wrapped


def number(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
           unit: str = "", integer: bool = False):
    """An argparse ``type``: a finite number in [lo, hi] (open ends with ``lo_open`` /
    ``hi_open``); ``unit`` is named in the message (e.g. 'm: metres')."""
    def parse(text: str):
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if integer else 'a number'}")
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        bad_lo = lo is not None and (v <= lo if lo_open else v < lo)
        bad_hi = hi is not None and (v >= hi if hi_open else v > hi)
        if bad_lo or bad_hi:
            left = "" if lo is None else ("(" if lo_open else "[") + f"{lo:g}"
            right = "" if hi is None else f"{hi:g}" + (")" if hi_open else "]")
            rule = (f"in {left}, {right}" if lo is not None and hi is not None
                    else f"{'>' if lo_open else '>='} {lo:g}" if lo is not None
                    else f"{'<' if hi_open else '<='} {hi:g}")
            raise argparse.ArgumentTypeError(f"{text} must be {rule}{' ' + unit if unit else ''}")
        return v
    parse.__name__ = "integer" if integer else "number"
    return parse


def set_item(text: str) -> tuple[str, object]:
    """An argparse ``type`` for ``--set KEY=VALUE``: (key, value text), the value checked to
    be YAML (``load_scenario`` parses it)."""
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expects KEY=VALUE (e.g. robot_loop.K_P=0.3), got {text!r}")
    key, value = (s.strip() for s in text.split("=", 1))
    if not key:
        raise argparse.ArgumentTypeError(f"{text!r}: the key before '=' is empty")
    try:
        load_yaml(value)
    except Exception as e:  # noqa: BLE001 - yaml's errors: report them on one line
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not valid YAML ({problem})")
    return key, value


set_item.__name__ = "KEY=VALUE"


def run_name(text: str) -> str:
    """An argparse ``type`` for ``--name``: a file name stem, no path separators."""
    import os
    if not text or text in (".", "..") or "/" in text or (os.altsep and os.altsep in text) or "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r} must be a plain name (no path separators; use --out for "
                                         f"the folder)")
    return text


run_name.__name__ = "name"


def has_display() -> bool:
    """Whether a browser window could be shown: a graphical session on Linux (DISPLAY or
    WAYLAND_DISPLAY), always elsewhere."""
    import os
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def quiet_meshcat():
    """Drake's Meshcat bound to loopback, without Drake's own log line of its URL (the
    caller prints it once, with what it shows)."""
    import logging

    from pydrake.geometry import Meshcat, MeshcatParams
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)
    try:
        return Meshcat(MeshcatParams(host="localhost"))
    finally:
        drake_log.setLevel(level)


def start_meshcat(what: str, open_browser: bool, realtime: float, keep_open: bool):
    """Drake's Meshcat on localhost (DESIGN.md section 7), its URL printed once with ``what``
    (the scenario's name and duration). With ``open_browser`` a browser is opened when the
    machine has a display; otherwise the message says that none could be. The live view
    ends with the run unless ``keep_open``; the message says how to watch it at real speed."""
    import webbrowser
    meshcat = quiet_meshcat()
    url = meshcat.web_url()
    notes = []
    if realtime == 0:
        notes.append("the run goes as fast as it can: add --realtime 1 to watch it at real speed")
    if not keep_open:
        notes.append("the live view closes when the run ends (--keep-open keeps it until Enter; "
                     "the HTML replay stays)")
    print(f"Meshcat for {what}: {url}" + "".join(f"\n  {n}" for n in notes), flush=True)
    if open_browser:
        if not has_display() or not webbrowser.open(url):
            print("  no browser could be opened (no display): open the URL in a browser yourself", flush=True)
    return meshcat


def wait_for_enter(meshcat) -> None:
    """Keep ``meshcat`` serving until Enter (or end of input) on stdin."""
    print(f"Meshcat still serving at {meshcat.web_url()}; press Enter to close it", flush=True)
    try:
        sys.stdin.readline()
    except (KeyboardInterrupt, OSError):
        pass

