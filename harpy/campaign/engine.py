"""Where campaign samples run: a local process pool (``LocalPool``, the default) or a Dask
distributed cluster (``DaskCluster``, the ``cluster`` extra), and the loop that feeds either.

A sample is a task: ``run_sample(spec, index)``, which draws it from its own seed and builds
every solver inside the worker, so the rows do not depend on the engine, the number of
workers or the order in which samples finish.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Protocol

from harpy.campaign.results import Journal
from harpy.campaign.sample import run_sample
from harpy.campaign.spec import CampaignSpec
from harpy.children import start_child
from harpy.errors import InputError

# How long the loop waits for a sample before it looks at the stop flag again (s).
POLL_INTERVAL = 0.5
# How long a scheduler may take to answer before the run is refused (s).
SCHEDULER_TIMEOUT = 10.0
# Samples submitted ahead of the workers: enough to keep each busy, few enough that a stop
# leaves little to cancel.
QUEUE_PER_WORKER = 2


class Engine(Protocol):
    """Runs samples somewhere: ``workers`` at a time."""

    workers: int

    def submit(self, spec: CampaignSpec, index: int) -> Any: ...

    def wait(self, futures: set, timeout: float) -> set:
        """The futures of ``futures`` that are done, after at most ``timeout`` s."""
        ...

    def cancel(self, future: Any) -> bool:
        """Cancel a future; True if it will not run (or not be waited for)."""
        ...

    def close(self) -> None: ...


class LocalPool:
    """A pool of ``workers`` fresh (spawned) processes on this machine."""

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        # Ctrl-C and SIGTERM are the main process's: it stops submitting and keeps what
        # finished. A worker whose main process is gone (killed) ends (harpy.children).
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=start_child, initargs=(os.getpid(),))

    def submit(self, spec: CampaignSpec, index: int):
        return self._pool.submit(run_sample, spec, index)

    def wait(self, futures: set, timeout: float) -> set:
        from concurrent.futures import FIRST_COMPLETED, wait

        return wait(futures, timeout=timeout, return_when=FIRST_COMPLETED).done

    def cancel(self, future) -> bool:
        return future.cancel()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskCluster:
    """Dask distributed: the scheduler at ``address`` (``tcp://HOST:8786``), whose workers
    have harpy installed, or ``local`` for a LocalCluster of ``workers`` processes with one
    thread each."""

    def __init__(self, address: str, workers: int):
        check_scheduler(address)
        from distributed import Client, LocalCluster

        self._cluster = None
        # A LocalCluster's nannies write their workers' environment (OMP_NUM_THREADS=1, ...)
        # into this process's os.environ; libraries loaded later here would read it.
        self._environ = dict(os.environ)
        try:
            if address == "local":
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

    def submit(self, spec: CampaignSpec, index: int):
        return self._client.submit(run_sample, spec, index, pure=False)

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
    """How the loop ended: ``stopped`` by the user, or a ``failure`` (a worker that died)."""

    finished: int
    stopped: bool
    failure: str | None


def run_samples(engine: Engine, spec: CampaignSpec, todo: Iterable[int], journal: Journal,
                advance: Callable[[], None], stop: Callable[[], bool]) -> RunEnd:
    """Run the samples ``todo`` on ``engine``, each finished sample's rows into ``journal``
    at once. Once ``stop()`` is true, nothing more is submitted and what the engine can
    cancel is cancelled (the local pool: what has not started; Dask: all); the rest is
    finished and kept."""
    queue = iter(todo)
    running: dict[Any, int] = {}
    finished, failure, stopping = 0, None, False
    while True:
        if not stopping and stop():
            stopping = True
            for future in [f for f in running if engine.cancel(f)]:
                del running[future]
        while not stopping and len(running) < QUEUE_PER_WORKER * engine.workers:
            index = next(queue, None)
            if index is None:
                break
            running[engine.submit(spec, index)] = index
        if not running:
            break
        for future in engine.wait(set(running), POLL_INTERVAL):
            index = running.pop(future)
            try:
                rows = future.result()
            except Exception as error:  # a worker died, or the cluster went away
                failure = failure or f"sample {index} was lost: {type(error).__name__}: {error}"
                continue
            journal.add(rows)
            finished += 1
            advance()
        if failure is not None and not stopping:
            # What finished is kept; what still runs is given up, for a resume to redo.
            stopping = True
            for future in running:
                engine.cancel(future)
            running.clear()
    return RunEnd(finished=finished, stopped=stopping and failure is None, failure=failure)
