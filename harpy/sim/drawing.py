"""The walk's figures and video drawn in processes of their own: one imports matplotlib
while the walk runs; once it has ended, the two draw side by side (the video first, then
the figures, each taking the next one not yet drawn) while the main process writes the
data and the replay.

The processes leave Ctrl-C and SIGTERM to the walk in the main process, and end when that
process does, however it ends (``harpy.children``); leaving the ``with`` block waits for
the figures it was asked for. They start the platform's way (a fork on Linux, so a script
that calls the walk needs no ``if __name__ == "__main__"`` guard).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import Future, ProcessPoolExecutor

from harpy.children import start_child

# Two: the main process only waits for them once the walk has ended. The second stays idle
# (it imports nothing) while the walk runs, so the walk keeps a core of its own. Each takes
# the walk's next figure when it is free, so the two end within a figure of each other
# whatever else they draw (the video takes about three figures' time).
DRAWING_PROCESSES = 2

# In a drawing process: the index of the next figure to draw, shared by the processes.
_next_figure = None


def _start_drawing(parent: int, next_figure) -> None:
    global _next_figure
    start_child(parent)
    _next_figure = next_figure


def _take_figure() -> int:
    with _next_figure.get_lock():
        taken = _next_figure.value
        _next_figure.value += 1
    return taken


def _import_figures() -> None:
    import harpy.sim.video  # noqa: F401  (matplotlib: the slow import)
    from harpy.sim.figures import warm_up

    warm_up()


def _write_figures(trajectory, summary, limits, out):
    """The walk's figures not yet taken, one at a time until none is left; the first figure
    comes with the captions of all."""
    from harpy.sim.figures import figure_names, write_figures

    names, paths = figure_names(trajectory), []
    while (k := _take_figure()) < len(names):
        paths += write_figures(trajectory, summary, limits, out, names[k:k + 1],
                               captions=k == 0)
    return paths


def _write_video(*args):
    from harpy.sim.video import write_video

    return write_video(*args)


class FigureProcess:
    """``with FigureProcess() as figures: ... [f.result() for f in figures.write(...)]``:
    ``write`` takes the arguments of ``harpy.sim.figures.write_figures`` and returns a
    future for each process, of the figures it drew (one ``write`` at a time: they share
    the count of figures taken); ``write_video`` takes those of
    ``harpy.sim.video.write_video`` and returns its future. Drawn in the order asked for."""

    def __enter__(self) -> FigureProcess:
        # The shared count goes to each process as it starts: it cannot travel with a task.
        context = multiprocessing.get_context()
        self._next_figure = context.Value("i", 0)
        self._pool = ProcessPoolExecutor(DRAWING_PROCESSES, mp_context=context,
                                         initializer=_start_drawing,
                                         initargs=(os.getpid(), self._next_figure))
        self._pool.submit(_import_figures)
        self._writing: list[Future] = []
        return self

    def write(self, trajectory, summary, limits, out) -> list[Future]:
        if not all(future.done() for future in self._writing):
            raise RuntimeError("FigureProcess.write: the figures of the last write are still"
                               " being drawn; wait for its futures first")
        self._next_figure.value = 0
        self._writing = [self._pool.submit(_write_figures, trajectory, summary, limits, out)
                         for _ in range(DRAWING_PROCESSES)]
        return self._writing

    def write_video(self, *args) -> Future:
        return self._pool.submit(_write_video, *args)

    def __exit__(self, *exc) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
