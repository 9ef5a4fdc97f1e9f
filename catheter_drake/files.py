"""Writing output files so that a failure never leaves a half-written one in place: each
is written under a temporary name beside it (``<name>.partial``) and renamed into place
when complete (``os.replace``, atomic on one file system)."""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

__all__ = ["partial_path", "atomic_path", "write_text_atomic"]


def partial_path(path) -> Path:
    """The temporary name ``path`` is written under until it is complete."""
    path = Path(path)
    return path.with_name(path.name + ".partial")


@contextlib.contextmanager
def atomic_path(path):
    """``with atomic_path(p) as tmp:`` write ``tmp``; on success it is renamed to ``p``, on
    an exception it is removed and ``p`` is left as it was."""
    tmp = partial_path(path)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


def write_text_atomic(path, text: str) -> None:
    """Write ``text`` to ``path`` under its temporary name, then rename it into place."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
