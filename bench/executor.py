"""The executor interface: map a function over items on a local process pool.

Evaluation grids and label generation both go through :func:`parallel_imap`, so a
different backend (Ray, a cluster) replaces one function. Workers are started with
``spawn`` (safe with torch and OpenMP threads in the parent), run single-threaded
OpenCV and torch so N workers use N cores, and call an initializer once to build
their heavy state (matcher, transform, dataset) instead of receiving it per item.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from typing import Any, Callable, Hashable, Iterable, Iterator, Sequence


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def single_thread() -> None:
    """One thread per process for OpenCV and torch (their pools would oversubscribe cores)."""
    import cv2

    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def init_worker_process(initializer: Callable | None, initargs: tuple) -> None:
    single_thread()
    if initializer is not None:
        initializer(*initargs)


def parallel_imap(
    fn: Callable[[Any], Any],
    items: Sequence[Any] | Iterable[Any],
    workers: int | None = None,
    initializer: Callable | None = None,
    initargs: tuple = (),
    desc: str | None = None,
    progress: bool = True,
    chunksize: int = 1,
    affinity: Callable[[Any], Iterable[Hashable]] | None = None,
) -> Iterator[Any]:
    """Yield ``fn(item)`` for each item, in order, computed by ``workers`` processes.

    ``workers`` <= 1 runs in this process (after calling ``initializer`` here), which
    is what tests and debuggers want. ``fn`` and ``initializer`` must be importable
    module-level functions.

    ``affinity(item)`` gives keys (e.g. the images of a pair): items sharing a key run
    back to back in one worker, so a per-worker cache sees them together (see
    :func:`bench.schedule.affinity_units`). Results then come in that schedule's
    order, not the input order; on a pool a unit's results arrive when the whole unit
    is done, so an interruption loses at most the units in flight (64 items each).
    """
    from tqdm.auto import tqdm

    items = list(items)
    workers = default_workers() if workers is None else int(workers)
    units = None
    if affinity is not None:
        from bench.schedule import affinity_units

        units = [[items[i] for i in unit] for unit in affinity_units(items, affinity, max(1, workers))]
        items = [item for unit in units for item in unit]
    bar = tqdm(total=len(items), desc=desc, disable=not progress or not items, leave=False, dynamic_ncols=True)
    try:
        if workers <= 1 or len(items) <= 1:
            if initializer is not None:
                initializer(*initargs)
            for item in items:
                yield fn(item)
                bar.update()
            return
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(min(workers, len(items)), mp_context=ctx, initializer=init_worker_process,
                                 initargs=(initializer, initargs)) as pool:
            # A unit is one task (its items in one worker, results back as one list).
            results = (pool.map(fn, items, chunksize=max(1, chunksize)) if units is None
                       else (r for rs in pool.map(partial(_run_unit, fn), units) for r in rs))
            for result in results:
                yield result
                bar.update()
    finally:
        bar.close()


def _run_unit(fn: Callable[[Any], Any], unit: list) -> list:
    return [fn(item) for item in unit]


def parallel_map(fn, items, workers=None, initializer=None, initargs=(), desc=None, progress=True, chunksize=1) -> list:
    """List form of :func:`parallel_imap`."""
    return list(parallel_imap(fn, items, workers, initializer, initargs, desc, progress, chunksize))
