"""The walk's figures and video drawn in processes of their own: one imports matplotlib
while the walk runs; once it has ended, the two draw side by side (the video first, then
the figures in parts) while the main process writes the data and the replay.

The processes leave Ctrl-C and SIGTERM to the walk in the main process, and end when that
process does, however it ends (``harpy.children``); leaving the ``with`` block waits for
the figures it was asked for. They start the platform's way (a fork on Linux, so a script
that calls the walk needs no ``if __name__ == "__main__"`` guard).
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ProcessPoolExecutor

from harpy.children import start_child

# Two: the main process only waits for them once the walk has ended. The second stays idle
# (it imports nothing) while the walk runs, so the walk keeps a core of its own.
DRAWING_PROCESSES = 2
# The figures go in parts of about two each, so that the two processes end close together
# whatever else they draw (the video: about three figures' time).
FIGURE_PARTS = 4


def _import_figures() -> None:
    import harpy.sim.video  # noqa: F401  (matplotlib: the slow import)
    from harpy.sim.figures import warm_up

    warm_up()


def _write_figures(trajectory, summary, limits, out, part: int):
    """Every FIGURE_PARTS-th figure of the walk from its ``part``-th; the first part writes
    the captions of all."""
    from harpy.sim.figures import figure_names, write_figures

    names = figure_names(trajectory)[part::FIGURE_PARTS]
    return write_figures(trajectory, summary, limits, out, names, captions=part == 0)


def _write_video(*args):
    from harpy.sim.video import write_video

    return write_video(*args)


class FigureProcess:
    """``with FigureProcess() as figures: ... [f.result() for f in figures.write(...)]``:
    ``write`` takes the arguments of ``harpy.sim.figures.write_figures`` and returns the
    futures of its parts; ``write_video`` takes those of ``harpy.sim.video.write_video``
    and returns its future. Drawn in the order asked for."""

    def __enter__(self) -> FigureProcess:
        self._pool = ProcessPoolExecutor(DRAWING_PROCESSES, initializer=start_child,
                                         initargs=(os.getpid(),))
        self._pool.submit(_import_figures)
        return self

    def write(self, trajectory, summary, limits, out) -> list[Future]:
        return [self._pool.submit(_write_figures, trajectory, summary, limits, out, part)
                for part in range(FIGURE_PARTS)]

    def write_video(self, *args) -> Future:
        return self._pool.submit(_write_video, *args)

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
