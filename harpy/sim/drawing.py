"""The walk's figures and video drawn in two processes of their own, beside the walk.

The first starts as the walk does, imports matplotlib and draws a small figure while the
walk runs (the walk's modules import ``scipy.optimize``, a slow import, where the walk
first finds a root, so that it happens beside this), then forks the second: so the second
begins with matplotlib imported and warm, where its own import would take a core while the
figures wait. Once the walk has ended the two draw side by side, the second the video
first, each then taking the next figure not yet drawn (a count they share; the longest
first), while the main process writes the data and the replay.

The processes leave Ctrl-C and SIGTERM to the walk in the main process, and end when their
parent does, however it ends (``harpy.children``); leaving the ``with`` block waits for
the drawing it was asked for. They start the platform's way (a fork on Linux, so a script
that calls the walk needs no ``if __name__ == "__main__"`` guard; where processes are
spawned, the second imports matplotlib itself).
"""

from __future__ import annotations

import gc
import multiprocessing
import os
from concurrent.futures import Future, ProcessPoolExecutor

from harpy.children import freeze_for, start_child

# The first process and the second it forks. Two: the main process only waits for them
# once the walk has ended, and the video takes about three figures' time, so the two end
# within a figure of each other.
DRAWING_PROCESSES = 2

# In the drawing processes: the index of the next figure to draw, shared by the two, and
# in the first, the second process.
_next_figure = None
_second: ProcessPoolExecutor | None = None


def _start_second(parent: int, next_figure) -> None:
    global _next_figure
    start_child(parent)
    _next_figure = next_figure


def _get_ready() -> None:
    """In the first process: import and warm matplotlib, then fork the second (once)."""
    global _next_figure, _second
    if _second is not None:
        return
    import harpy.sim.video  # noqa: F401  (matplotlib: the slow import)
    from harpy.sim.figures import warm_up

    warm_up()
    # What this process holds now lives to its end: out of the collector's reach, in here
    # and in the second, which inherits it.
    gc.freeze()
    context = multiprocessing.get_context()
    _next_figure = context.Value("i", 0)
    _second = ProcessPoolExecutor(1, mp_context=context, initializer=_start_second,
                                  initargs=(os.getpid(), _next_figure))
    _second.submit(int).result()  # started now, idle until the walk has ended


def _take_figure() -> int:
    with _next_figure.get_lock():
        taken = _next_figure.value
        _next_figure.value += 1
    return taken


def _write_figures(trajectory, summary, limits, out):
    """The walk's figures not yet taken, one at a time until none is left; the first figure
    comes with the captions of all."""
    from harpy.sim.figures import drawing_order, figure_names, write_figures

    names, paths = drawing_order(figure_names(trajectory)), []
    while (k := _take_figure()) < len(names):
        paths += write_figures(trajectory, summary, limits, out, names[k:k + 1],
                               captions=k == 0)
    return paths


def _draw_second(figures, video):
    from harpy.sim.video import write_video

    return ([] if video is None else [write_video(*video)]) + _write_figures(*figures)


def _draw(figures, video) -> tuple[list, list]:
    """In the first process: the paths each process drew, the first's and the second's."""
    _get_ready()  # ready since the block began, or this raises what kept it from being so
    _next_figure.value = 0
    second = _second.submit(_draw_second, figures, video)
    return _write_figures(*figures), second.result()


def _stop_second() -> None:
    if _second is not None:  # None: the first could not get ready (its draw said why)
        _second.shutdown(wait=True)


class FigureProcess:
    """``with FigureProcess() as figures: ... figures.write(...).result()``: ``write`` takes
    the arguments of ``harpy.sim.figures.write_figures`` and, as ``video``, those of
    ``harpy.sim.video.write_video``, and returns a future of the paths each process drew
    (one ``write`` at a time: they share the count of figures taken)."""

    def __enter__(self) -> FigureProcess:
        context = multiprocessing.get_context()
        self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=start_child,
                                         initargs=(os.getpid(),))
        frozen = freeze_for(context.get_start_method())
        try:
            self._pool.submit(_get_ready)  # forks the first process now
        finally:
            if frozen:
                gc.unfreeze()
        self._writing: Future | None = None
        return self

    def write(self, trajectory, summary, limits, out, video: tuple | None = None
              ) -> Future[tuple[list, list]]:
        if self._writing is not None and not self._writing.done():
            raise RuntimeError("FigureProcess.write: the figures of the last write are still"
                               " being drawn; wait for its future first")
        self._writing = self._pool.submit(_draw, (trajectory, summary, limits, out), video)
        return self._writing

    def __exit__(self, *exc) -> None:
        # The second ends with the first's last task. After an error, the main process
        # does not wait for either: they end with it.
        self._pool.submit(_stop_second)
        self._pool.shutdown(wait=exc[0] is None)
