"""The executor interface: map a function over items on a local process pool or Ray.

Evaluation and the headroom grid go through :func:`parallel_imap`. Which backend
runs it is chosen by the caller with :func:`use` (``bench run --executor ray``): the
local process pool below (:class:`LocalExecutor`, the default), or
:class:`bench.ray_executor.RayExecutor`. A backend only maps; the driver consumes
the results in order and is the only process that writes the run store. Workers are started with
``spawn`` (safe with torch and OpenMP threads in the parent), run single-threaded
OpenCV and torch so N workers use N cores, and call an initializer once to build
their heavy state (matcher, transform, dataset) instead of receiving it per item.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any, Callable, Iterable, Iterator, Protocol, Sequence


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
) -> Iterator[Any]:
    """Yield ``fn(item)`` for each item, in order, computed by ``workers`` processes.

    ``workers`` <= 1 runs in this process (after calling ``initializer`` here), which
    is what tests and debuggers want. ``fn`` and ``initializer`` must be importable
    module-level functions.
    """
    from tqdm.auto import tqdm

    backend = active()
    if backend is not None and not isinstance(backend, LocalExecutor):
        yield from backend.imap(fn, items, initializer, initargs, desc=desc, progress=progress, chunksize=chunksize,
                                workers=workers)
        return
    if backend is not None and workers is None:
        workers = backend.workers
    items = list(items)
    workers = default_workers() if workers is None else int(workers)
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
            for result in pool.map(fn, items, chunksize=max(1, chunksize)):
                yield result
                bar.update()
    finally:
        bar.close()


def parallel_map(fn, items, workers=None, initializer=None, initargs=(), desc=None, progress=True, chunksize=1) -> list:
    """List form of :func:`parallel_imap`."""
    return list(parallel_imap(fn, items, workers, initializer, initargs, desc, progress, chunksize))


# ----------------------------------------------------------------------------- backends


class Executor(Protocol):
    """A backend for :func:`parallel_imap`: an ordered map whose workers each call
    ``initializer(*initargs)`` once before their first item. ``fn``, ``initializer``
    and the items must be picklable; results come back to the calling process."""

    name: str

    def imap(self, fn: Callable[[Any], Any], items: Sequence[Any], initializer: Callable | None = None,
             initargs: tuple = (), desc: str | None = None, progress: bool = True, chunksize: int = 1,
             workers: int | None = None) -> Iterator[Any]:
        """``workers``: at most this many workers for this call (None: the backend's own)."""

    def close(self) -> None: ...


class LocalExecutor:
    """The local process pool of :func:`parallel_imap` (``workers`` None: all cores)."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = workers

    def imap(self, fn, items, initializer=None, initargs=(), desc=None, progress=True, chunksize=1, workers=None):
        with use(self):
            yield from parallel_imap(fn, items, workers or self.workers, initializer, initargs, desc, progress, chunksize)

    def close(self) -> None:
        pass


_ACTIVE: list[Executor] = []


def active() -> Executor | None:
    """The backend chosen by the innermost :func:`use`, None for the default local pool."""
    return _ACTIVE[-1] if _ACTIVE else None


@contextmanager
def use(executor: Executor | None):
    """Run every :func:`parallel_imap` inside the block on ``executor`` (None: local pool)."""
    if executor is None:
        yield None
        return
    _ACTIVE.append(executor)
    try:
        yield executor
    finally:
        _ACTIVE.remove(executor)


EXECUTORS = ("local", "ray")


def make_executor(kind: str = "local", workers: int | None = None, address: str | None = None,
                  plugins: Sequence[str] = ()) -> Executor:
    """``local`` (process pool of ``workers``) or ``ray`` (``address``: None starts a local
    Ray instance of ``workers`` CPUs, ``auto`` joins the cluster of this node,
    ``ray://host:port`` a remote one; ``plugins``: ``--plugin`` specs shipped to the workers)."""
    if kind == "local":
        if address:
            raise ValueError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        from bench.ray_executor import RayExecutor

        return RayExecutor(address=address, workers=workers, plugins=plugins)
    raise ValueError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")


def add_executor_options(p) -> None:
    """``--executor`` and ``--ray-address`` of the commands that evaluate pairs."""
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where pairs are evaluated: local process pool (default) or a Ray cluster "
                        "(pip install 'matchbench[ray]'); only this process writes the run store")
    p.add_argument("--ray-address", default=None, metavar="auto|ray://HOST:PORT",
                   help="Ray cluster to join (default: start a local Ray instance); the dataset's images must be "
                        "readable at the same path on every node (see docs/scaling.md)")


@contextmanager
def executor_from_args(args):
    """The backend ``args`` ask for, active for the block and closed after it."""
    ex = make_executor(args.executor, getattr(args, "workers", None), args.ray_address, tuple(getattr(args, "plugin", ())))
    try:
        with use(ex):
            yield ex
    finally:
        ex.close()
