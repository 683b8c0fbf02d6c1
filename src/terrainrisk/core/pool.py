"""A process pool over frames whose results come back in task order (``<stage>.jobs``).

Stages that loop over camera frames (clouds, labels, score) hand contiguous chunks of frames to
``Pool.map``. Results are returned in task order whatever order the workers finish in, so a
stage's outputs do not depend on the number of workers: ``jobs=N`` writes the same bytes as
``jobs=1``. ``jobs=1`` runs every task in the calling process (no pool, the same code).

Workers are forked from a ``forkserver`` (never from the stage's process itself, whose OpenMP,
BLAS or OpenCV thread pools may be running: a fork copies their locks, not their threads): the
server, started once per process, imports the stage's modules (``preload``) and forks a worker
per slot in milliseconds, instead of each ``spawn``-ed worker importing numpy, scipy, pandas and
OpenCV again (seconds each). Every worker runs one BLAS / OpenMP / OpenCV / torch / Open3D
thread, so N workers use N cores and do not oversubscribe them; a library whose threads are held
that way only once it is loaded (Open3D, loaded lazily by the stages) goes into ``preload``. What every task needs (the drive's configuration, poses, paths) is
handed to each worker once, as ``state``, and read by the task functions from ``STATE``; a task
itself is a small picklable value (usually a ``range`` of frame indices).

A task that raises stops the run: the tasks after it that have not started are cancelled, those
before it run to their end, and the exception of the lowest failing task index is raised as it
is, the one ``jobs=1`` would stop at (an ``InputError`` keeps its one-line message), so the
caller's ``atomic_dir`` removes the half-written output as with ``jobs=1``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import importlib
import multiprocessing as mp
import os
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

from tqdm import tqdm

from terrainrisk.core.errors import ConfigError

STATE: dict[str, Any] = {}
"""What the tasks of the current pool share (set in every worker, and in-process for jobs=1)."""

THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")  # fmt: skip


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_jobs(jobs: int | None, key: str = "jobs") -> int:
    """``jobs`` worker processes; 0 or None means one per usable core."""
    if jobs is None or jobs == 0:
        return usable_cores()
    if not isinstance(jobs, int) or isinstance(jobs, bool) or jobs < 0:
        raise ConfigError(f"params '{key}' must be an integer >= 0 (0 or null: all cores), got {jobs!r}")  # fmt: skip
    return jobs


def check_jobs(jobs: int | None, key: str) -> None:
    """Schema check of a ``<section>.jobs`` key."""
    resolve_jobs(jobs, key)


def chunks(n: int, jobs: int, per_job: int = 4) -> list[range]:
    """``range(n)`` cut into contiguous chunks, about ``per_job`` per worker (one for jobs=1)."""
    if n == 0:
        return []
    parts = 1 if jobs <= 1 else min(n, jobs * per_job)
    bounds = [round(k * n / parts) for k in range(parts + 1)]
    return [range(a, b) for a, b in zip(bounds, bounds[1:], strict=False) if b > a]


def in_order(
    fn: Callable[[Any], Any], items: Iterable[Any], threads: int, ahead: int = 2
) -> Iterator[Any]:
    """``fn(item)`` for each item, yielded in item order, computed by ``threads`` worker threads
    at most ``ahead * threads`` items ahead of the consumer: memory stays bounded whatever the
    number of items. For work that spends its time in code that releases the GIL (numpy on large
    arrays, open3d, OpenCV) and shares big read-only state (the simulator's world), where
    processes would each need a copy. ``fn`` must not touch shared mutable state. A call that
    raises re-raises here, at its item; ``threads`` <= 1 calls ``fn`` in this thread."""
    if threads <= 1:
        yield from (fn(item) for item in items)
        return
    window: deque[cf.Future] = deque()
    ex = cf.ThreadPoolExecutor(threads)
    try:
        for item in items:
            window.append(ex.submit(fn, item))
            if len(window) > ahead * threads:
                yield window.popleft().result()
        while window:
            yield window.popleft().result()
    finally:
        for f in window:
            f.cancel()
        ex.shutdown(wait=True)


def _open3d_threads(n: int) -> int | None:
    """Open3D's thread limit set to ``n`` where it is loaded; returns the one before (None where
    it is not). Open3D runs on oneTBB, which neither the thread environment variables nor
    threadpoolctl reach: unlimited, each worker's registrations ran on every core, and two
    workers on 2 cores were slower than one process."""
    o3d = sys.modules.get("open3d")
    if o3d is None or not hasattr(o3d, "utility"):
        return None
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(n)
    return before


def _limit_threads() -> None:
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # pragma: no cover - threadpoolctl comes with scikit-learn
        pass
    for name, call in (("cv2", "setNumThreads"), ("torch", "set_num_threads")):
        mod = sys.modules.get(name)
        if mod is not None:
            getattr(mod, call)(1)
    _open3d_threads(1)


def warm_up(preload: Sequence[str] = ()) -> None:
    """Start this process's fork server now (it imports ``preload`` in the background, while the
    stage reads its inputs), with one thread per library in its environment; idempotent."""
    from multiprocessing import forkserver

    saved = {name: os.environ.get(name) for name in THREAD_ENV}
    os.environ.update({name: "1" for name in THREAD_ENV})
    try:
        mp.get_context("forkserver").set_forkserver_preload(["__main__", *preload])
        forkserver.ensure_running()
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextlib.contextmanager
def _one_thread() -> Iterator[None]:
    """This process's BLAS / OpenMP and Open3D threads held to one while it runs tasks beside
    the workers."""
    try:
        from threadpoolctl import threadpool_limits

        limits = threadpool_limits(1)
    except ImportError:  # pragma: no cover
        limits = contextlib.nullcontext()
    before = _open3d_threads(1)
    try:
        with limits:
            yield
    finally:
        if before is not None:
            _open3d_threads(before)


def _init_worker(state: dict[str, Any], preload: Sequence[str] = ()) -> None:
    # the modules are the fork server's already, unless it was started for another pool with
    # another preload: then they are imported here, before the threads are limited
    for name in preload:
        if name != "__main__":
            importlib.import_module(name)
    _limit_threads()
    STATE.clear()
    STATE.update(state)


class Pool:
    """``with Pool(jobs, state) as pool: results = pool.map(fn, tasks, ...)``."""

    def __init__(self, jobs: int, state: dict[str, Any], preload: Sequence[str] = ()):
        self.jobs = max(1, int(jobs))
        self.state = state
        self.preload = ["__main__", *preload]
        self._ex: cf.ProcessPoolExecutor | None = None
        # a worker has answered: the workers are up, and this process takes no more tasks (in a
        # later map it would be one process more than cores: clouds' frames pass ran 1.2x the
        # work of jobs=1 with it, 1.0x without)
        self._workers_up = False

    def __enter__(self) -> Pool:
        if self.jobs == 1:
            self._saved = dict(STATE)
            STATE.clear()
            STATE.update(self.state)
            return self
        warm_up(self.preload)  # the preload applies to the server's first start only
        for name in self.preload[1:]:  # here too: this process runs tasks with one thread each
            importlib.import_module(name)
        self._saved = dict(STATE)  # this process runs tasks too while the workers start
        STATE.clear()
        STATE.update(self.state)
        self._ex = cf.ProcessPoolExecutor(
            self.jobs,
            mp_context=mp.get_context("forkserver"),
            initializer=_init_worker,
            initargs=(self.state, self.preload),
        )
        return self

    def __exit__(self, *exc) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True, cancel_futures=True)
            self._ex = None
        STATE.clear()
        STATE.update(self._saved)

    def map(
        self,
        fn: Callable[[Any], Any],
        tasks: Sequence[Any],
        desc: str | None = None,
        unit: str = "frame",
        size: Callable[[Any], int] = len,
    ) -> list[Any]:
        """``[fn(t) for t in tasks]``, in task order; a tqdm bar (``desc``; None: no bar) advances
        by ``size(task)`` as each task finishes."""
        total = sum(size(t) for t in tasks)
        bar = tqdm(total=total, desc=desc, unit=unit, **({"disable": True} if desc is None else {}))
        with bar:
            if self._ex is None:
                out = []
                for t in tasks:
                    out.append(fn(t))
                    bar.update(size(t))
                return out
            return self._map_parallel(fn, tasks, bar, size)

    def _map_parallel(
        self, fn: Callable[[Any], Any], tasks: Sequence[Any], bar: tqdm, size: Callable[[Any], int]
    ) -> list[Any]:
        # Tasks are handed out from both ends: a thread submits them to the workers from the
        # first, and until a worker has answered, this process takes the last ones not yet
        # submitted, one at a time, and runs them itself. The first submission waits for the
        # fork server to finish its imports and start a worker (a second or more on 2 cores);
        # submitting in a thread lets this process work through that wait instead of idling.
        # Once a worker has answered, in this map or an earlier one, it only waits.
        assert self._ex is not None
        results: list[Any] = [None] * len(tasks)
        failed: dict[int, BaseException] = {}
        submitted: list[tuple[int, cf.Future]] = []
        ends = [0, len(tasks)]  # next task to submit; one past the last task left unsubmitted
        claim = threading.Lock()

        def submit_all() -> None:
            while True:
                with claim:
                    if ends[0] >= ends[1]:
                        return
                    k = ends[0]
                    ends[0] += 1
                try:
                    submitted.append((k, self._ex.submit(fn, tasks[k])))
                except Exception as exc:  # noqa: BLE001 - a broken pool: raised below
                    with claim:
                        failed[k] = exc
                        ends[1] = ends[0]
                    return

        submitter = threading.Thread(target=submit_all, name="pool-submit", daemon=True)
        submitter.start()
        try:
            while (
                not self._workers_up
                and not failed
                and not any(f.done() for _, f in list(submitted))
            ):
                with claim:
                    if ends[0] >= ends[1]:
                        break
                    ends[1] -= 1
                    k = ends[1]
                try:
                    with _one_thread():
                        results[k] = fn(tasks[k])
                except Exception as exc:  # noqa: BLE001 - raised below, by task order
                    failed[k] = exc
                    break
                bar.update(size(tasks[k]))
            # every task below those this process took is (being) submitted: a failure there
            # may come before one here, as it would with jobs=1
            submitter.join()
            index = {f: k for k, f in submitted}
            for fut in cf.as_completed(index):
                self._workers_up = True
                k = index[fut]
                if fut.cancelled():
                    continue
                exc = fut.exception()
                if exc is None:
                    results[k] = fut.result()
                    bar.update(size(tasks[k]))
                    continue
                failed[k] = exc
                # the tasks after the first failure are not needed; those before it are, so that
                # the error raised is the one jobs=1 would meet first (running tasks finish)
                for f, j in index.items():
                    if j > min(failed):
                        f.cancel()
        except BaseException:
            with claim:  # interrupted: submit nothing more, start nothing queued
                ends[1] = ends[0]
            submitter.join()
            for _, fut in submitted:
                fut.cancel()
            cf.wait([f for _, f in submitted])
            raise
        if failed:
            raise failed[min(failed)]
        return results


def run_chunks(
    jobs: int,
    state: dict[str, Any],
    fn: Callable[[range], Any],
    n: int,
    desc: str | None,
    unit: str = "frame",
) -> list[Any]:
    """``fn`` over contiguous chunks of ``range(n)`` with ``jobs`` workers; results in order."""
    with Pool(jobs, state, [fn.__module__]) as pool:
        return pool.map(fn, chunks(n, jobs), desc, unit)


def flatten(parts: Iterable[list]) -> list:
    return [x for part in parts for x in part]
