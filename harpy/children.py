"""The processes harpy starts for itself (the walk's figure process, a campaign's local
workers) leave Ctrl-C and SIGTERM to the process that started them, which answers them and
ends its children, and end by themselves once it is gone: a parent killed with SIGKILL
leaves no child waiting on its pipes for ever."""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterator

# How often a child looks whether its parent is still there (s).
PARENT_POLL = 0.5


def worker_start_method() -> str:
    """How a campaign's workers start: forked from this process where it runs one thread
    (they begin with harpy imported, 1.4 s a worker sooner), else spawned afresh, since a
    fork copies the locks other threads may hold at that moment (a notebook's kernel)."""
    if threading.active_count() == 1 and "fork" in multiprocessing.get_all_start_methods():
        return "fork"
    return "spawn"


def freeze_for(method: str) -> bool:
    """Before workers start by ``method``: for a fork, this process's objects are moved out
    of the collector's reach (``gc.freeze``), so that the workers' collections neither walk
    nor write them (a write copies a page the parent shares). True if frozen: the caller
    unfreezes (``gc.unfreeze``) once its workers have started."""
    if method != "fork":
        return False
    gc.freeze()
    return True


@contextlib.contextmanager
def forking(method: str) -> Iterator[None]:
    """The block in which workers start by ``method``, ``freeze_for`` it."""
    frozen = freeze_for(method)
    try:
        yield
    finally:
        if frozen:
            gc.unfreeze()


def start_child(parent: int) -> None:
    """The initializer of a child process of ``parent`` (its pid, taken in the parent)."""
    ignore_stops()
    watch_parent(parent)


def ignore_stops() -> None:
    """Ctrl-C and SIGTERM left to the parent, which answers them and ends its children."""
    for stop in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop, signal.SIG_IGN)


def watch_parent(parent: int) -> None:
    """End this process once ``parent`` is gone (a thread of its own)."""
    threading.Thread(target=_end_with, args=(parent,), name="harpy-parent-watch",
                     daemon=True).start()


def _end_with(parent: int) -> None:
    # An orphan is given another parent (init, or a subreaper): never the same pid again.
    while os.getppid() == parent:
        time.sleep(PARENT_POLL)
    os._exit(1)
