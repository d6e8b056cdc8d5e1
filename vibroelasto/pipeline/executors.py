"""Where a batch's scans run: in this process, a local process pool, or dask.distributed.

Every executor takes picklable tasks and a module-level function, and yields
``(task, result)`` pairs in completion order; the coordinating process (the only one that
writes the manifest) consumes them as they come. A worker that dies (killed, out of
memory) fails the tasks it held; the others go on.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
from typing import Callable, Iterable, Iterator

from vibroelasto.errors import ConfigError

DASK_EXTRA = "pip install 'vibroelasto[dask]'"


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def _set_numba_threads(threads: int) -> None:
    import numba

    numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))


def _init_worker(threads: int = 0) -> None:
    """Worker initializer: share the cores among the workers (``threads`` Numba threads
    each, 0: Numba's default), and die with the coordinating process."""
    if threads:
        if "numba" not in sys.modules:   # before the first import: applies to every thread
            os.environ["NUMBA_NUM_THREADS"] = str(int(threads))
        else:
            _set_numba_threads(threads)
    _die_with_parent()


def _die_with_parent() -> None:
    """On Linux, receive SIGKILL when the coordinating process dies, so no orphan keeps
    writing into a batch folder after ``kill -9`` of the batch."""
    if sys.platform.startswith("linux"):
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):  # not glibc: workers may then outlive the parent
            pass


def run_serial(fn: Callable, tasks: Iterable) -> Iterator:
    for task in tasks:
        yield task, fn(task)


@contextlib.contextmanager
def _sigint_blocked():
    """Block SIGINT while worker processes are started: they inherit the blocked signal
    through exec, so a Ctrl-C reaches the coordinating process alone (which stops them)
    instead of printing a traceback from every worker. A SIGINT that arrives meanwhile is
    delivered when the block ends."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _stop_pool(pool) -> None:
    """Stop a process pool at once: queued tasks cancelled, running workers terminated
    (their temporary files are then a dead process's, removed by the caller or the next
    writer)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.terminate()
    for p in procs:
        with contextlib.suppress(OSError, ValueError, AttributeError):
            p.join(timeout=10)


def run_processes(fn: Callable, tasks: Iterable, *, workers: int) -> Iterator:
    """A ``ProcessPoolExecutor`` (spawned workers: no state inherited from the parent).
    Interrupted (Ctrl-C) or closed early, it terminates its workers before returning."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    tasks = list(tasks)
    ctx = multiprocessing.get_context("spawn")
    threads = max(1, default_workers() // workers)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(threads,))
    try:
        with _sigint_blocked():
            futures = {pool.submit(fn, t): t for t in tasks}
        for fut in as_completed(futures):
            task = futures[fut]
            try:
                result = fut.result()
            except BrokenProcessPool:
                result = {"status": "failed",
                          "error": "a worker process died (killed, or out of memory) while "
                                   "this scan was queued or running"}
            yield task, result
    except BaseException:   # Ctrl-C, or the consumer stopped early: not a scan's failure
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def dask_client(*, scheduler: str = "", workers: int = 0):
    """A dask.distributed ``Client``: to ``scheduler``, or a LocalCluster on 127.0.0.1 with
    ``workers`` single-threaded worker processes."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ImportError(f"the dask executor needs dask.distributed ({exc}); install it with "
                          f"{DASK_EXTRA}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect to the Dask scheduler "
                              f"({exc}); start one with `dask scheduler` and workers with "
                              f"`dask worker {scheduler}`, or leave --scheduler out to run a "
                              "local cluster") from None
    n = workers or default_workers()
    threads = max(1, default_workers() // n)   # share the cores among the workers' kernels
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           host="127.0.0.1", dashboard_address=None, silence_logs=40,
                           env={"NUMBA_NUM_THREADS": str(threads)})
    client = Client(cluster)
    client._vibroelasto_cluster = cluster  # closed with the client below
    return client


def _worker_version() -> str:
    from vibroelasto.pipeline.hashing import code_version

    return code_version()


def check_worker_versions(client) -> None:
    """Refuse a cluster whose workers run other vibroelasto code than this process (another
    version or edited sources: their products would be labelled with this process's code
    version but computed by other code)."""
    from vibroelasto.pipeline.hashing import code_version

    versions = client.run(_worker_version)
    if not versions:
        raise ConfigError("the Dask cluster has no workers; start some with "
                          "`dask worker SCHEDULER_ADDRESS`")
    mine = code_version()
    other = {w: v for w, v in versions.items() if v != mine}
    if other:
        listed = ", ".join(f"{w} has {v}" for w, v in sorted(other.items()))
        raise ConfigError(f"Dask workers run other vibroelasto code than this process "
                          f"({mine}): {listed}; install the same version, from the same "
                          "sources, on every worker")


def run_dask(fn: Callable, tasks: Iterable, *, scheduler: str = "", workers: int = 0) \
        -> Iterator:
    """One dask task per scan; each worker opens its own files (paths must be visible
    to the workers, for example on a shared file system)."""
    tasks = list(tasks)
    client = dask_client(scheduler=scheduler, workers=workers)   # ImportError names the extra
    from dask.distributed import as_completed

    try:
        check_worker_versions(client)
        futures = client.map(fn, tasks, pure=False)
        by_key = {f.key: t for f, t in zip(futures, tasks)}
        for fut in as_completed(futures):
            task = by_key[fut.key]
            try:
                result = fut.result()
            except Exception as exc:  # KilledWorker, lost connection: this scan failed
                result = {"status": "failed",
                          "error": f"dask: {type(exc).__name__}: {exc}"}
            yield task, result
    finally:
        cluster = getattr(client, "_vibroelasto_cluster", None)
        client.close()
        if cluster is not None:
            cluster.close()


def run_tasks(fn: Callable, tasks: Iterable, *, executor: str, workers: int = 0,
              scheduler: str = "") -> Iterator:
    """Dispatch to the named executor (``serial``, ``processes``, ``dask``)."""
    if executor == "serial":
        return run_serial(fn, tasks)
    if executor == "processes":
        return run_processes(fn, tasks, workers=workers or default_workers())
    if executor == "dask":
        return run_dask(fn, tasks, scheduler=scheduler, workers=workers)
    raise ConfigError(f"executor={executor!r} must be serial, processes or dask")
