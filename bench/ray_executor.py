"""Ray backend of the executor interface (``--executor ray``; ``pip install matchbench[ray]``).

Each :meth:`RayExecutor.imap` starts one actor per CPU it may use (``workers``, or all
CPUs of the cluster); an actor runs ``initializer(*initargs)`` once, like a process of
the local pool, and then evaluates batches of items. Items go out in batches large
enough that Ray's per-task cost (about a millisecond) stays small against the work of
a batch, at most two batches in flight per actor; results come back to the driver in
item order, so the driver writes exactly what a local run writes.

What the workers need (see ``docs/scaling.md``):

* matchbench installed (same version) on every node; a local Ray instance shares
  this machine's installation;
* the dataset's images at the same absolute path on every node as on the driver,
  which resolves the pairs' paths (a shared file system, or ``--data-root`` pointing at
  a copy placed at one path everywhere);
* ``--plugin`` modules importable there; ``--plugin file.py`` files are shipped by the
  driver and loaded from a node-local copy when the node does not have the file.
"""

from __future__ import annotations

import hashlib
import math
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

#: Items per batch are chosen so each actor gets about this many batches of a call
#: (keeps every actor busy to the end) but never fewer items than ``min_batch``.
BATCHES_PER_ACTOR = 4


def _require_ray():
    try:
        import ray
    except ImportError:  # pragma: no cover - exercised only without the extra
        raise RuntimeError("--executor ray needs Ray: pip install 'matchbench[ray]' (or pip install ray)") from None
    return ray


def _plugin_files(plugins: Sequence[str]) -> list[tuple[str, str, bytes]]:
    """``(spec as given, resolved path, source)`` of each ``.py`` plugin, read on the driver."""
    out = []
    for spec in plugins:
        path = Path(spec)
        if spec.endswith(".py") or path.is_file():
            if not path.is_file():
                raise FileNotFoundError(f"plugin file {spec!r} does not exist; pass a .py file or an importable module path")
            out.append((str(spec), str(path.resolve()), path.read_bytes()))
    return out


def _install_plugin_copies(files: list[tuple[str, str, bytes]]) -> None:
    """On a worker: where the driver's plugin file is missing or differs, write the shipped
    source to a node-local file of the same name and point the registry at it."""
    import tempfile

    from bench import registry

    for spec, resolved, source in files:
        here = Path(resolved)
        if here.is_file() and here.read_bytes() == source:
            continue
        digest = hashlib.sha1(source).hexdigest()[:12]
        copy = Path(tempfile.gettempdir()) / "matchbench-plugins" / digest / here.name
        if not copy.is_file():
            from bench.store import atomic_write

            atomic_write(copy, source)
        registry.alias_plugin_file(spec, str(copy))
        registry.alias_plugin_file(resolved, str(copy))


class _Worker:
    """Actor body: one per CPU; state built once by the initializer."""

    def __init__(self, init: tuple) -> None:
        from bench.executor import single_thread

        plugin_files, initializer, initargs = init
        single_thread()
        _install_plugin_copies(plugin_files)
        if initializer is not None:
            initializer(*initargs)

    def ready(self) -> bool:
        return True

    def run(self, fn, batch: list) -> list:
        return [fn(item) for item in batch]


#: Seconds to wait for a TCP connection to a Ray address before giving up on it.
CONNECT_TIMEOUT = 5.0


def _check_reachable(address: str) -> None:
    """Fail in seconds when nothing listens at ``HOST:PORT`` (or ``ray://HOST:PORT``):
    ``ray.init`` itself retries such an address for minutes before it says so."""
    import socket

    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--ray-address {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT).close()
    except OSError as exc:
        raise RuntimeError(f"--ray-address {address}: nothing answers there ({exc.strerror or exc}); start a cluster "
                           "with `ray start --head`, or leave --ray-address out for a local instance") from None


def _require_ray_client(address: str) -> None:
    """A ``ray://`` address goes through Ray Client, which needs ``grpcio`` (the
    ``ray[client]`` extra, which ``matchbench[ray]`` installs): say so before any work."""
    import importlib.util

    if importlib.util.find_spec("grpc") is None:
        raise RuntimeError(f"--ray-address {address}: a ray:// address connects through Ray Client, which needs "
                           "grpcio: pip install 'ray[client]' (or 'matchbench[ray]'), or run on a cluster node with "
                           "--ray-address auto")


class RayExecutor:
    """Map over a Ray cluster (or a local Ray instance) with per-actor initialisation.

    Args:
        address: None starts a local instance of ``workers`` CPUs (all cores when
            None); ``"auto"`` joins the cluster this node belongs to;
            ``"ray://host:port"`` connects through Ray Client.
        workers: most actors per :meth:`imap` call (None: every CPU of the cluster).
        plugins: ``--plugin`` specs; ``.py`` files are shipped to the workers.
        min_batch: fewest items per task.
    """

    name = "ray"
    concurrent_maps = True

    def __init__(self, address: str | None = None, workers: int | None = None, plugins: Sequence[str] = (),
                 min_batch: int = 4) -> None:
        if address:
            _check_reachable(address)  # before any work: ray.init would retry for minutes
        if address and address.startswith("ray://"):
            _require_ray_client(address)
        self.address = address
        self.workers = workers
        self.min_batch = max(1, int(min_batch))
        self.plugin_files = _plugin_files(plugins)
        self._ray = None
        self._started_here = False

    # -- cluster ------------------------------------------------------------
    def _connect(self):
        if self._ray is not None:
            return self._ray
        ray = _require_ray()
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": True,
                                      "configure_logging": False}
            if self.address:
                kwargs["address"] = self.address
            elif self.workers:
                kwargs["num_cpus"] = int(self.workers)
            try:
                ray.init(**kwargs)
            except ConnectionError as exc:
                raise RuntimeError(f"--ray-address {self.address}: cannot connect to a Ray cluster ({exc}); "
                                   "start one with `ray start --head`, or leave --ray-address out for a local instance") from None
            self._started_here = True
        self._ray = ray
        return ray

    def cpus(self) -> int:
        """The cluster's CPUs (connecting first)."""
        ray = self._connect()
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def close(self) -> None:
        if self._started_here and self._ray is not None and self._ray.is_initialized():
            self._ray.shutdown()
        self._ray = None
        self._started_here = False

    def __enter__(self) -> RayExecutor:  # noqa: PYI034 (typing.Self needs Python 3.11)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- mapping ------------------------------------------------------------
    def batch_size(self, n_items: int, n_actors: int) -> int:
        """Items per task for ``n_items`` over ``n_actors``."""
        return max(self.min_batch, math.ceil(n_items / max(1, n_actors * BATCHES_PER_ACTOR)))

    def start(self, initializer: Callable | None = None, initargs: tuple = (),
              workers: int | None = None) -> RayWorkers:
        """Actors kept for many maps (the training labels): ``workers`` of them (None or 0:
        the executor's ``workers``, else one per CPU of the cluster)."""
        return RayWorkers(self, initializer, initargs, workers or self.workers or self.cpus())

    def imap(self, fn: Callable[[Any], Any], items: Sequence[Any], initializer: Callable | None = None,
             initargs: tuple = (), desc: str | None = None, progress: bool = True,
             workers: int | None = None) -> Iterator[Any]:
        """Yield ``fn(item)`` for each item, in order, on at most ``workers`` actors
        (None: the executor's ``workers``, else every CPU of the cluster), started for
        this call and stopped after it."""
        from tqdm.auto import tqdm

        items = list(items)
        if not items:
            return
        n_actors = min(workers or self.workers or self.cpus(), len(items))
        n_actors = min(n_actors, math.ceil(len(items) / self.batch_size(len(items), n_actors)))
        actors = RayWorkers(self, initializer, initargs, n_actors)
        bar = tqdm(total=len(items), desc=desc, disable=not progress, leave=False, dynamic_ncols=True)
        try:
            for result in actors.imap(fn, items):
                bar.update()
                yield result
        finally:
            bar.close()
            actors.close()


class RayWorkers:
    """``size`` actors of one :class:`RayExecutor`, each initialised once, mapping any
    number of times (a :class:`bench.executor.WorkerSet`). A map sends its items in
    batches (:meth:`RayExecutor.batch_size`), two in flight per actor, and yields the
    results in item order. An item that raises re-raises on the driver; Ray has no
    per-item crash isolation or timeout here (``on_crash``, ``timeout`` are the local pool's)."""

    def __init__(self, executor: RayExecutor, initializer: Callable | None, initargs: tuple, size: int) -> None:
        self._ray = ray = executor._connect()
        self.size = max(1, int(size))
        self._batch_size = executor.batch_size
        actor_cls = ray.remote(num_cpus=1)(_Worker)
        # Initializer and its arguments go to the object store once, not once per actor.
        init_ref = ray.put((executor.plugin_files, initializer, initargs))
        self.actors = [actor_cls.remote(init_ref) for _ in range(self.size)]

    def imap(self, fn: Callable[[Any], Any], items: Sequence[Any], *, ordered: bool = True,
             on_crash: Callable[[Any, str], Any] | None = None, timeout: float | None = None) -> Iterator[Any]:
        items = list(items)
        if not items:
            return
        ray = self._ray
        size = self._batch_size(len(items), len(self.actors))
        batches = [items[i:i + size] for i in range(0, len(items), size)]
        fn_ref = ray.put(fn)
        pending: dict[Any, tuple[int, Any]] = {}  # ref -> (batch index, actor)
        done: dict[int, list] = {}
        queue = deque(range(len(batches)))
        next_out = 0

        def submit(actor) -> None:
            if queue:
                b = queue.popleft()
                pending[actor.run.remote(fn_ref, batches[b])] = (b, actor)

        for actor in self.actors:  # two in flight each: the next batch is queued while one runs
            submit(actor)
            submit(actor)
        while next_out < len(batches):
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            b, actor = pending.pop(ref)
            done[b] = ray.get(ref)  # re-raises the worker's exception here
            submit(actor)
            while next_out in done:
                yield from done.pop(next_out)
                next_out += 1

    def close(self) -> None:
        for actor in self.actors:  # also drops batches still queued on them
            self._ray.kill(actor)
        self.actors = []


# ----------------------------------------------------------------------------- measurement


def compare_executors(matcher: str = "orb", transform: str = "gray", dataset: str = "synth", workers: int | None = None,
                      repeat: int = 2, limit: int | None = None) -> list[str]:
    """Pairs per second of ``bench run`` on the local pool and on a local Ray instance,
    measured alternately in this process (``bench perf --executors``).

    Every timed run writes a fresh run folder (nothing reused). The Ray instance is
    started once before the timings, as a cluster would be; its start is reported on
    its own line, the actors' start is inside each Ray timing as the pool's spawn is
    inside each local one. Records (less their scheduling fields) must agree.
    """
    import contextlib
    import io
    import statistics
    import tempfile
    import time

    import bench
    from bench.executor import LocalExecutor, default_workers, use

    workers = workers or default_workers()
    t0 = time.perf_counter()
    ray_ex = RayExecutor(workers=workers)
    ray_ex.cpus()
    ray_start = time.perf_counter() - t0
    times: dict[str, list[float]] = {"local": [], "ray": []}
    tables = {}
    try:
        for _ in range(repeat):
            for name, ex in (("local", LocalExecutor(workers)), ("ray", ray_ex)):
                with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()), use(ex):
                    t = time.perf_counter()
                    df = bench.run(matcher, transform, dataset, workers=workers, out=out, progress=False, verbose=False,
                                   limit=limit)
                    times[name].append(time.perf_counter() - t)
                # how a pair was scheduled (its time; images detected by itself where workers cache features)
                tables[name] = df.drop(columns=["seconds", "extractions"], errors="ignore")
    finally:
        ray_ex.close()
    n = len(tables["local"])
    same = tables["local"].equals(tables["ray"])
    med = {k: statistics.median(v) for k, v in times.items()}
    lines = [(f"== executors: {matcher} x {transform} on {dataset}, {n} pairs, {workers} workers/CPUs, "
             f"median of {repeat} alternating runs (each a fresh run folder)"),
             f"local Ray instance start: {ray_start:.1f} s (once per session; a cluster is already up)"]
    for k in ("local", "ray"):
        lines.append(f"{k:6s}: {n / med[k]:7.1f} pairs/s  ({med[k]:.2f} s; runs: " + ", ".join(f"{t:.2f}" for t in times[k]) + ")")
    lines.append(f"Ray overhead: {100 * (med['ray'] / med['local'] - 1):+.1f} % (time ratio {med['ray'] / med['local']:.3f}); "
                 f"records identical: {'yes' if same else 'NO'}")
    return lines
