"""Progress of long jobs on stderr, through tqdm.

On a terminal: a tqdm bar (ETA, rate, and a caller's postfix such as the real-time factor).
Elsewhere (a log file, a pipe, CI): one line per 10 % of the work, formatted by tqdm's
own meter, so a redirected run leaves about ten readable lines instead of one line of
carriage returns. ``enabled=False``: nothing at all.
"""
from __future__ import annotations

import os
import sys
import time

from tqdm import tqdm

__all__ = ["Progress"]


def _columns(f) -> int:
    try:
        return os.get_terminal_size(f.fileno()).columns
    except (OSError, ValueError, AttributeError):
        return 0


class Progress:
    """``Progress(total, desc, unit)``; call :meth:`update_to` with the work done so far
    (same units as ``total``) and :meth:`close` at the end (or use it as a context
    manager). ``total=None``: a counter of work whose amount is not known in advance (on a
    terminal a tqdm counter; elsewhere a line every ``every`` units)."""

    def __init__(self, total: float | None, desc: str = "", unit: str = "it", enabled: bool = True, file=None,
                 step: float = 0.1, every: float = 5):
        self.counter = total is None
        self.total = 0.0 if total is None else float(total)
        self._every = every
        self.desc = desc
        self.unit = unit
        self.file = sys.stderr if file is None else file
        self.enabled = enabled
        self._step = step
        self._next = 1 if self.counter else step
        self._t0 = time.perf_counter()
        self._n = 0.0
        self._postfix = ""
        # the caller's postfix carries the rate that means something (e.g. the real-time factor)
        self._format = ("{desc}: {n:.0f} " + unit + " [{elapsed}{postfix}]" if self.counter else
                        "{l_bar}{bar}| {n:.1f}/{total:.1f} " + unit + " [{elapsed}<{remaining}{postfix}]")
        tty = enabled and hasattr(self.file, "isatty") and self.file.isatty()
        # a terminal that reports no size (0 x 0) would get no bar from tqdm: 100 x 24
        sized = tty and _columns(self.file) > 0
        self._bar = tqdm(total=None if self.counter else self.total, desc=desc, unit=unit, file=self.file,
                         dynamic_ncols=sized, ncols=None if sized else 100, nrows=None if sized else 24,
                         leave=True, bar_format=self._format) if tty else None

    def update_to(self, n: float, postfix: str = "") -> None:
        if not self.enabled:
            return
        self._n, self._postfix = float(n), postfix
        if self._bar is not None:
            self._bar.n = self._n
            self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.refresh()
            return
        if self.counter:
            if self._n >= self._next:
                self._next = self._n + self._every
                self._line()
            return
        frac = self._n / self.total if self.total > 0 else 1.0
        if frac + 1e-12 >= self._next:
            while self._next <= frac + 1e-12:
                self._next += self._step
            self._line()

    def _line(self) -> None:
        meter = tqdm.format_meter(self._n, None if self.counter else self.total, time.perf_counter() - self._t0,
                                  prefix=self.desc,
                                  unit=self.unit, ascii=True, ncols=100, postfix=self._postfix or None,
                                  bar_format=self._format)
        print(meter, file=self.file, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        self.enabled = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
