"""The walk's figures and video drawn in two processes of their own, beside the walk.

The first starts as the walk does, imports matplotlib and draws a small figure while the
walk runs (the walk imports ``scipy.optimize``, a slow import, at its first root, so that
it happens beside this), then forks the second: so the second begins with matplotlib
imported and warm, where its own import would take a core while the figures wait. Once the
walk has ended the two draw side by side, the second the video first, each then taking the
next figure not yet drawn (a count they share; the longest first), while the main process
writes the data and the replay.

The processes leave Ctrl-C and SIGTERM to the walk in the main process, and end when their
parent does, however it ends (``harpy.children``). Leaving the ``with`` block waits for the
drawing it was asked for; leaving it on an error, only for the figures being drawn (none
is taken after), so that nothing is written once the block is left. They start by a fork
where there is one: the second then inherits the first's matplotlib, and a script that
calls the walk needs no ``if __name__ == "__main__"`` guard. Elsewhere they are spawned,
and the second imports matplotlib itself.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing
import os
from concurrent.futures import Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from harpy.children import forking, ignore_stops, start_child, watch_parent

_START_METHOD = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
# The shared count once the drawing is stopped: past any walk's figures.
_STOPPED = 1 << 30

# In the drawing processes: the index of the next figure to draw, shared by the two, and,
# in the first, the main process's pid, the second process, and what kept it from starting.
_next_figure = None
_parent: int | None = None
_second: ProcessPoolExecutor | None = None
_failure: BaseException | None = None


def _start_first(parent: int, next_figure) -> None:
    global _parent, _next_figure
    ignore_stops()  # its watch of the parent starts once the second is forked (_prepare)
    _parent, _next_figure = parent, next_figure


def _start_second(parent: int, next_figure) -> None:
    global _next_figure
    start_child(parent)
    _next_figure = next_figure


def _started() -> None:
    """A task that does nothing: submitted to start a pool's process."""


def _prepare() -> None:
    """The first process's first task: import and warm matplotlib, then fork the second (from
    this process's one thread, before its watch of the main process starts)."""
    global _second, _failure
    try:
        import harpy.sim.video  # noqa: F401  (matplotlib: the slow import)
        from harpy.sim.figures import warm_up

        warm_up()
        # What this process holds now lives to its end: out of the collector's reach, in
        # here and in the second, which inherits it.
        gc.freeze()
        _second = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context(_START_METHOD),
                                      initializer=_start_second,
                                      initargs=(os.getpid(), _next_figure))
        _second.submit(_started).result()  # started now, idle until the walk has ended
    except BaseException as error:
        _failure = error
        raise
    finally:
        watch_parent(_parent)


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
    if _second is None:
        raise RuntimeError("the drawing processes could not start") from _failure
    second = _second.submit(_draw_second, figures, video)
    try:
        first = _write_figures(*figures)
    finally:
        wait([second])  # a draw ends with both processes' (the next may only start then)
    return first, second.result()


def _stop_second() -> None:
    if _second is not None:
        _second.shutdown(wait=True)


class FigureProcess:
    """``with FigureProcess() as figures: ... figures.write(...).result()``: ``write`` takes
    the arguments of ``harpy.sim.figures.write_figures`` and, as ``video``, those of
    ``harpy.sim.video.write_video``, and returns a future of the paths each process drew,
    the first's and the second's (one ``write`` at a time: they share the count of figures
    taken)."""

    def __enter__(self) -> FigureProcess:
        context = multiprocessing.get_context(_START_METHOD)
        # Made here, so that leaving the block on an error can stop the drawing (__exit__).
        self._next_figure = context.Value("i", 0)
        self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=_start_first,
                                         initargs=(os.getpid(), self._next_figure))
        with forking(_START_METHOD):
            self._pool.submit(_prepare)  # starts the first process now
        self._writing: Future | None = None
        return self

    def write(self, trajectory, summary, limits, out, video: tuple | None = None
              ) -> Future[tuple[list, list]]:
        if self._writing is not None and not self._writing.done():
            raise RuntimeError("FigureProcess.write: the figures of the last write are still"
                               " being drawn; wait for its future first")
        self._next_figure.value = 0
        self._writing = self._pool.submit(_draw, (trajectory, summary, limits, out), video)
        return self._writing

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:
            self._next_figure.value = _STOPPED
            if self._writing is not None:
                self._writing.cancel()
        # The first process's end waits for its children: the second ends first.
        with contextlib.suppress(BrokenProcessPool):  # the first is gone, the second with it
            self._pool.submit(_stop_second)
        self._pool.shutdown(wait=True)
