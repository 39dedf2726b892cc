"""Where campaign samples run: a local process pool (``LocalPool``, the default) or a Dask
distributed cluster (``DaskCluster``, the ``cluster`` extra), and the loop that feeds either.

A task is a chunk of samples: ``run_chunk(spec, indices)`` walks them one after the other
in a worker that keeps its robots, gaits and kernels; each sample is drawn from its own seed
and its solvers built inside the worker, so the rows do not depend on the engine, the
number of workers, the chunks or the order in which samples finish.
"""

from __future__ import annotations

import gc
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

from harpy.campaign.results import Journal
from harpy.campaign.sample import ChunkResult, run_chunk
from harpy.campaign.spec import CampaignSpec
from harpy.children import forking, freeze_for, start_child, worker_start_method
from harpy.errors import InputError

# How long the loop waits for a sample before it looks at the stop flag again (s).
POLL_INTERVAL = 0.5
# How long a scheduler may take to answer before the run is refused (s).
SCHEDULER_TIMEOUT = 10.0
# Chunks submitted per worker on the local pool: one, since its workers take what is
# submitted into their queue, where it can no longer be cancelled; a worker waits for its
# next chunk only for the loop to see the last one end (its rows are written after).
QUEUE_PER_WORKER = 1
# On Dask, two: its scheduler holds what a worker has not started, and cancels it; the
# second chunk covers the round trip through the scheduler.
DASK_QUEUE_PER_WORKER = 2
# Samples per chunk, at most: a task's round trip is paid once a chunk, and a stop waits for
# the chunks running (a sample of the default campaign walks 1-3 s).
MAX_CHUNK = 2
# Chunks per worker, at least, so that the last ones end close together.
CHUNKS_PER_WORKER = 8


class Engine(Protocol):
    """Runs samples somewhere: ``workers`` at a time, up to ``queue_per_worker`` chunks
    submitted per worker."""

    workers: int
    queue_per_worker: int

    def submit(self, spec: CampaignSpec, indices: tuple[int, ...]) -> Any:
        """A future of ``run_chunk(spec, indices)``."""
        ...

    def wait(self, futures: set, timeout: float) -> set:
        """The futures of ``futures`` that are done, after at most ``timeout`` s."""
        ...

    def cancel(self, future: Any) -> bool:
        """Cancel a future; True if it will not run (or not be waited for)."""
        ...

    def close(self) -> None: ...


def _import_for_workers() -> None:
    """What every worker imports at its first walk, imported before they fork, so that they
    share it: scipy.optimize (``harpy.dynamics.integration.root``)."""
    import scipy.optimize  # noqa: F401


class LocalPool:
    """A pool of ``workers`` processes on this machine (``worker_start_method``)."""

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers, self.queue_per_worker = workers, QUEUE_PER_WORKER
        # Ctrl-C and SIGTERM are the main process's: it stops submitting and keeps what
        # finished. A worker whose main process is gone (killed) ends (harpy.children).
        method = worker_start_method()
        _import_for_workers()
        # The pool forks its workers at the first submit: frozen until it closes.
        self._frozen = freeze_for(method)
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method),
                                         initializer=start_child, initargs=(os.getpid(),))

    def submit(self, spec: CampaignSpec, indices: tuple[int, ...]):
        return self._pool.submit(run_chunk, spec, indices)

    def wait(self, futures: set, timeout: float) -> set:
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(futures, timeout=timeout, return_when=FIRST_COMPLETED).done

    def cancel(self, future) -> bool:
        return future.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        if self._frozen:
            gc.unfreeze()


class DaskCluster:
    """Dask distributed: the scheduler at ``address`` (``tcp://HOST:8786``), whose workers
    have harpy installed, or ``local`` for a LocalCluster of ``workers`` processes with one
    thread each."""

    def __init__(self, address: str, workers: int):
        check_scheduler(address)
        import dask
        from distributed import Client, LocalCluster

        self._cluster = None
        # A LocalCluster's nannies write their workers' environment (OMP_NUM_THREADS=1, ...)
        # into this process's os.environ; libraries loaded later here would read it.
        self._environ = dict(os.environ)
        try:
            if address == "local":
                # Workers started as the local pool's are, and without their statistical
                # profiler, which samples their stacks every 10 ms: it made each walk 25%
                # slower here.
                method = worker_start_method()
                _import_for_workers()
                with forking(method), dask.config.set({
                        "distributed.worker.profile.enabled": False,
                        "distributed.worker.multiprocessing-method": method}):
                    self._cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                                 processes=True, dashboard_address=None)
                self._restore_environ()
                self._client = Client(self._cluster)
            else:
                self._client = Client(address, timeout=SCHEDULER_TIMEOUT)
        except (OSError, TimeoutError) as error:
            if self._cluster is not None:
                self._cluster.close()
            self._restore_environ()
            raise InputError(f"--scheduler {address}: cannot reach it ({error}); start a"
                             " scheduler there (dask scheduler) or use --scheduler local")\
                from None
        self.workers = max(1, sum(self._client.nthreads().values()))
        self.queue_per_worker = DASK_QUEUE_PER_WORKER

    def submit(self, spec: CampaignSpec, indices: tuple[int, ...]):
        return self._client.submit(run_chunk, spec, indices, pure=False)

    def wait(self, futures: set, timeout: float) -> set:
        from distributed import wait
        from distributed.utils import TimeoutError as DaskTimeout

        try:
            return set(wait(list(futures), timeout=timeout, return_when="FIRST_COMPLETED").done)
        except (TimeoutError, DaskTimeout):
            return set()

    def cancel(self, future) -> bool:
        future.cancel()
        return True

    def _restore_environ(self) -> None:
        os.environ.clear()
        os.environ.update(self._environ)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._restore_environ()


def check_scheduler(scheduler: str | None) -> None:
    """InputError unless ``scheduler`` is None (the local pool), ``local`` or a scheduler's
    address, with Dask distributed installed: checked before any work, without connecting."""
    if scheduler is None:
        return
    try:
        from distributed.comm.addressing import get_address_host_port, normalize_address
    except ImportError:
        raise InputError("--scheduler needs Dask distributed: install the cluster extra"
                         " (pip install -e \".[cluster]\")") from None
    if scheduler == "local":
        return
    try:
        host, port = get_address_host_port(normalize_address(scheduler))
        if not host or not 0 < port < 2**16:
            raise ValueError("no host, or a port outside 1 to 65535")
    except (ValueError, TypeError) as error:
        raise InputError(f"--scheduler {scheduler!r} is not a scheduler's address ({error});"
                         " give tcp://HOST:PORT (a Dask scheduler, port 8786 by default) or"
                         " local") from None


def make_engine(workers: int, scheduler: str | None) -> Engine:
    if scheduler is not None:
        return DaskCluster(scheduler, workers)
    return LocalPool(workers)


@dataclass(frozen=True)
class RunEnd:
    """How the loop ended: ``stopped`` by the user, or a ``failure`` (a worker that died);
    and what the run cost (``RunCost``)."""

    finished: int
    stopped: bool
    failure: str | None
    cost: RunCost | None = None


@dataclass(frozen=True)
class RunCost:
    """Where the time of a run went, for the samples it finished: the workers' time less
    their busy time is the engine's (sending chunks and rows, a worker idle at the end, and
    the local pool's workers' start; a Dask cluster starts before the run's clock)."""

    workers: int
    chunk_size: int
    wall_s: float
    busy_s: float               # the workers' time in their chunks
    walk_s: float               # of which in the walks themselves
    peak_rss_mib: float | None  # the largest worker's peak resident memory (None: unknown)

    def to_dict(self, samples: int) -> dict[str, float | None]:
        """Per sample, over the ``samples`` finished (at least one)."""
        per = 1.0 / samples
        return {"workers": self.workers, "chunk_size": self.chunk_size,
                "wall_s": self.wall_s, "samples_per_s": samples / self.wall_s,
                "walk_s_per_sample": self.walk_s * per,
                "sample_overhead_s": (self.busy_s - self.walk_s) * per,
                "engine_overhead_s_per_sample": (self.workers * self.wall_s - self.busy_s) * per,
                "worker_peak_rss_mib": self.peak_rss_mib}


def chunk_size(samples: int, workers: int) -> int:
    """Samples per chunk: up to ``MAX_CHUNK``, at least ``CHUNKS_PER_WORKER`` chunks each."""
    return max(1, min(MAX_CHUNK, samples // (CHUNKS_PER_WORKER * workers)))


def chunks(todo: list[int], size: int) -> Iterator[tuple[int, ...]]:
    """``todo`` in order, ``size`` samples a chunk (the last one shorter)."""
    for start in range(0, len(todo), size):
        yield tuple(todo[start:start + size])


def run_samples(engine: Engine, spec: CampaignSpec, todo: Iterable[int], journal: Journal,
                advance: Callable[[], None], stop: Callable[[], bool]) -> RunEnd:
    """Run the samples ``todo`` on ``engine`` in chunks, each finished sample's rows into
    ``journal`` as its chunk ends. Once ``stop()`` is true, nothing more is submitted and
    what the engine can cancel is cancelled (the local pool: what has not started; Dask:
    all); the rest is finished and kept."""
    todo = list(todo)
    size = chunk_size(len(todo), engine.workers)
    queue = chunks(todo, size)
    running: dict[Any, tuple[int, ...]] = {}
    finished, failure, stopping = 0, None, False
    started, busy, walk, peak = time.perf_counter(), 0.0, 0.0, None

    def submit() -> None:
        while not stopping and len(running) < engine.queue_per_worker * engine.workers:
            indices = next(queue, None)
            if indices is None:
                return
            running[engine.submit(spec, indices)] = indices

    while True:
        if not stopping and stop():
            stopping = True
            for future in [f for f in running if engine.cancel(f)]:
                del running[future]
        submit()
        if not running:
            break
        ended: list[ChunkResult] = []
        for future in engine.wait(set(running), POLL_INTERVAL):
            indices = running.pop(future)
            try:
                ended.append(future.result())
            except Exception as error:  # a worker died, or the cluster went away
                lost = (f"sample {indices[0]} was" if len(indices) == 1
                        else f"samples {', '.join(map(str, indices))} were")
                failure = failure or f"{lost} lost: {type(error).__name__}: {error}"
        if failure is None:
            submit()  # the workers' next chunks before the rows are written
        for chunk in ended:
            for rows in chunk.rows:
                journal.add(rows)
                finished += 1
                advance()
            busy += chunk.busy_s
            walk += sum(row.outcome.wall_time_s for rows in chunk.rows for row in rows)
            if chunk.peak_rss_mib is not None:
                peak = max(peak or 0.0, chunk.peak_rss_mib)
        if failure is not None and not stopping:
            # What finished is kept; what still runs is given up, for a resume to redo.
            stopping = True
            for future in running:
                engine.cancel(future)
            running.clear()
    cost = RunCost(workers=engine.workers, chunk_size=size,
                   wall_s=time.perf_counter() - started, busy_s=busy, walk_s=walk,
                   peak_rss_mib=peak)
    return RunEnd(finished=finished, stopped=stopping and failure is None, failure=failure,
                  cost=cost)
