"""The walk's figures drawn in a process of their own: it imports matplotlib while
the walk runs, and draws while the main process writes the data and the replay.

The process leaves Ctrl-C and SIGTERM to the walk in the main process, and ends when that
process does, however it ends (``harpy.children``); leaving the ``with`` block waits for
the figures it was asked for. It starts the platform's way (a fork on Linux, so a script
that calls the walk needs no ``if __name__ == "__main__"`` guard).
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ProcessPoolExecutor

from harpy.children import start_child


def _import_figures() -> None:
    import harpy.sim.figures  # noqa: F401  (matplotlib: the slow import)


def _write_figures(*args):
    from harpy.sim.figures import write_figures

    return write_figures(*args)


class FigureProcess:
    """``with FigureProcess() as figures: ... figures.write(...).result()``: ``write`` takes
    the arguments of ``harpy.sim.figures.write_figures`` and returns its future."""

    def __enter__(self) -> FigureProcess:
        self._pool = ProcessPoolExecutor(1, initializer=start_child, initargs=(os.getpid(),))
        self._pool.submit(_import_figures)
        return self

    def write(self, *args) -> Future:
        return self._pool.submit(_write_figures, *args)

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
