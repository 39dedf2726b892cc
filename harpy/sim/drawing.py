"""The walk's figures and video drawn in a process of their own: it imports matplotlib
while the walk runs, and draws while the main process writes the data and the replay.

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
    import harpy.sim.video  # noqa: F401  (matplotlib: the slow import)
    from harpy.sim.figures import warm_up

    warm_up()


def _write_figures(*args):
    from harpy.sim.figures import write_figures

    return write_figures(*args)


def _write_video(*args):
    from harpy.sim.video import write_video

    return write_video(*args)


class FigureProcess:
    """``with FigureProcess() as figures: ... figures.write(...).result()``: ``write`` takes
    the arguments of ``harpy.sim.figures.write_figures``, ``write_video`` those of
    ``harpy.sim.video.write_video``; each returns its future."""

    def __enter__(self) -> FigureProcess:
        self._pool = ProcessPoolExecutor(1, initializer=start_child, initargs=(os.getpid(),))
        self._pool.submit(_import_figures)
        return self

    def write(self, *args) -> Future:
        return self._pool.submit(_write_figures, *args)

    def write_video(self, *args) -> Future:
        return self._pool.submit(_write_video, *args)

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
