"""Proxy training labels: real inlier counts, computed in parallel and cached.

A label is the number of inliers the real matcher finds for two ``uint8`` gray
images. Labels of fixed images (the Gray pairs of stage 1 and validation) are
cached on disk under ``${BENCH_CACHE:-~/.cache/matchbench}/labels/``, in one
folder per (matcher name, resolved matcher conf, seed) with one small file per
(image 1 content hash, image 2 content hash); a second training run, or the
training of another transform for the same matcher, reuses them. Files are
written to a temporary name and renamed, so concurrent runs and interrupted runs
never leave a half-written label.

Labels of a transform's outputs change every step and are not cached; they are
computed on the same worker pool, asynchronously (:meth:`LabelComputer.submit_triplets`),
so the training loop can run the next network step meanwhile. :class:`Labeller`
is what the trainer uses: the paper's three labels per pair, (I1, I1), (I1, I2),
(I2, I2), counted in one worker from one detection per image
(:func:`count_triplets`) where the front end has the per-image step.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from bench.config import stable_hash
from bench.datasets import cache_dir
from bench.plugins import build_matcher
from bench.store import atomic_write

GrayPair = tuple[np.ndarray, np.ndarray]


def image_digest(img: np.ndarray) -> str:
    """Content hash of an image array (shape and dtype included)."""
    a = np.ascontiguousarray(img)
    h = hashlib.sha1(f"{a.shape}{a.dtype.str}".encode())
    h.update(a.data)
    return h.hexdigest()[:24]


class LabelCache:
    """On-disk inlier counts for one matcher configuration.

    Args:
        matcher_name: registry name.
        matcher_conf: the matcher's *resolved* conf (defaults merged), so that a
            default changing upstream does not silently reuse stale labels.
        seed: the matcher's RANSAC seed.
        root: defaults to ``cache_dir() / "labels"``.
    """

    def __init__(self, matcher_name: str, matcher_conf: dict[str, Any], seed: int = 0, root: Path | None = None) -> None:
        key = {"matcher": matcher_name, "conf": matcher_conf, "seed": int(seed)}
        self.dir = Path(root or cache_dir() / "labels") / f"{matcher_name}-{stable_hash(key, 12)}"
        self.key = key
        self.hits = 0
        self.misses = 0
        info = self.dir / "matcher.json"
        if not info.exists():
            atomic_write(info, json.dumps(key, indent=1, sort_keys=True, default=str))

    def _path(self, d1: str, d2: str) -> Path:
        return self.dir / d1[:2] / f"{d1}_{d2}.txt"

    def get(self, d1: str, d2: str) -> int | None:
        try:
            value = int(self._path(d1, d2).read_text().strip())
        except (FileNotFoundError, ValueError):
            self.misses += 1
            return None
        self.hits += 1
        return value

    def put(self, d1: str, d2: str, count: int) -> None:
        atomic_write(self._path(d1, d2), f"{int(count)}\n")


# ----------------------------------------------------------------- worker side

_WORKER_MATCHER = None


def _init_worker(name: str, conf: dict[str, Any], seed: int, plugin: str | None) -> None:
    global _WORKER_MATCHER
    from bench import registry

    if plugin:
        registry.load_plugin(plugin)
    _WORKER_MATCHER = build_matcher(name, seed, conf)


def _count_chunk(pairs: Sequence[GrayPair]) -> list[int]:
    return [int(_WORKER_MATCHER.match(a, b).num_inliers) for a, b in pairs]


def count_triplets(matcher, pairs: Sequence[GrayPair]) -> list[tuple[int, int, int]]:
    """Counts of (I1, I1), (I1, I2), (I2, I2) for each pair, each image detected once.

    A matcher with the per-image step (:meth:`~bench.matching.Matcher.splits`) extracts
    I1 and I2 once and matches the three pairs from those features: two detections per
    triplet instead of six, with the same counts (``match`` is ``_match_features`` of two
    ``_extract`` results by contract). Others match the three pairs whole.
    """
    from bench.matching import FeatureCache

    out = []
    for a, b in pairs:
        cache = FeatureCache(matcher, size=2)
        out.append(tuple(int(matcher.match(x, y, cache=cache).num_inliers) for x, y in ((a, a), (a, b), (b, b))))
    return out


def _count_triplet_chunk(pairs: Sequence[GrayPair]) -> list[tuple[int, int, int]]:
    return count_triplets(_WORKER_MATCHER, pairs)


class _DoneFuture(Future):
    def __init__(self, value):
        super().__init__()
        self.set_result(value)


class LabelComputer:
    """Counts inliers with the real matcher over a persistent process pool.

    Args:
        matcher_name, matcher_conf, seed: what to build in each worker.
        workers: processes; 0 computes in this process (tests, debugging).
        cache: a :class:`LabelCache` for :meth:`count_cached`; None disables it.

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        matcher_name: str,
        matcher_conf: dict[str, Any] | None = None,
        seed: int = 0,
        workers: int = 0,
        cache: LabelCache | None = None,
    ) -> None:
        self.matcher_name = matcher_name
        self.matcher_conf = dict(matcher_conf or {})
        self.seed = int(seed)
        self.workers = int(workers)
        self.cache = cache
        self._pool: ProcessPoolExecutor | None = None
        self._local = None
        self.computed = 0

    # -- pool management ------------------------------------------------------
    def _ensure(self) -> None:
        if self.workers <= 0:
            if self._local is None:
                self._local = build_matcher(self.matcher_name, self.seed, self.matcher_conf)
            return
        if self._pool is None:
            import multiprocessing as mp

            from bench import registry
            from bench.executor import init_worker_process
            from bench.plugins import matcher_class

            # spawn, not fork: a fork taken after torch/OpenCV started their thread
            # pools deadlocks the child. Runtime-registered matchers (--plugin, tests)
            # are re-imported in the worker from the module that registered them.
            plugin = registry.plugin_source(matcher_class(self.matcher_name))
            self._pool = ProcessPoolExecutor(
                self.workers, mp_context=mp.get_context("spawn"), initializer=init_worker_process,
                initargs=(_init_worker, (self.matcher_name, self.matcher_conf, self.seed, plugin)),
            )

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LabelComputer:  # noqa: PYI034 (typing.Self needs Python 3.11)
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- counting -------------------------------------------------------------
    def submit(self, pairs: Sequence[GrayPair]) -> Future:
        """Start counting ``pairs`` (uncached); the future's result is an ``int64`` array."""
        self._ensure()
        pairs = list(pairs)
        self.computed += len(pairs)
        if self._pool is None:
            return _DoneFuture(np.array([self._local.match(a, b).num_inliers for a, b in pairs], np.int64))
        return self._gather([self._pool.submit(_count_chunk, part) for part in self._parts(pairs)],
                            lambda counts: np.array(counts, np.int64))

    def count(self, pairs: Sequence[GrayPair]) -> np.ndarray:
        """Counts for ``pairs`` now, uncached: ``(N,)`` int64."""
        return self.submit(pairs).result()

    def submit_triplets(self, pairs: Sequence[GrayPair]) -> Future:
        """Start counting the triplets of ``pairs`` (:func:`count_triplets`, uncached);
        the future's result is ``(N, 3)`` int64. A pair's three matches run in one
        worker, so its two images are sent and detected once."""
        self._ensure()
        pairs = list(pairs)
        self.computed += 3 * len(pairs)
        if self._pool is None:
            return _DoneFuture(np.array(count_triplets(self._local, pairs), np.int64).reshape(-1, 3))
        return self._gather([self._pool.submit(_count_triplet_chunk, part) for part in self._parts(pairs)],
                            lambda rows: np.array(rows, np.int64).reshape(-1, 3))

    def _parts(self, items: list) -> list[list]:
        """``items`` in one contiguous chunk per worker."""
        size = max(1, -(-len(items) // max(1, self.workers)))
        return [items[i : i + size] for i in range(0, len(items), size)]

    def _gather(self, parts: list[Future], build) -> Future:
        """One future of ``build(concatenated part results)``, failing when a part fails."""
        out: Future = Future()
        remaining = [len(parts)]

        def done(_):
            remaining[0] -= 1
            if remaining[0] == 0 and not out.done():
                try:
                    out.set_result(build([c for p in parts for c in p.result()]))
                except BaseException as exc:  # noqa: BLE001 - a worker failed: surface it to the caller
                    out.set_exception(exc)

        if not parts:
            out.set_result(build([]))
        for p in parts:
            p.add_done_callback(done)
        return out

    def count_triplets_cached(self, pairs: Sequence[GrayPair], progress: str | None = None) -> np.ndarray:
        """``(N, 3)`` triplet counts of ``pairs`` through the on-disk cache (one entry per
        ordered image pair); a pair with any of its three missing is counted whole, in
        chunks that bound memory and are saved as they land."""
        if self.cache is None:
            return self.submit_triplets(pairs).result()
        digests = [(image_digest(a), image_digest(b)) for a, b in pairs]
        keys = [((d1, d1), (d1, d2), (d2, d2)) for d1, d2 in digests]
        out = np.full((len(pairs), 3), -1, np.int64)
        todo: list[int] = []
        for i, ks in enumerate(keys):
            got = [self.cache.get(*k) for k in ks]
            if any(v is None for v in got):
                todo.append(i)
            else:
                out[i] = got
        chunk = max(8, 4 * max(1, self.workers))
        bar = None
        if progress and todo:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(todo), desc=progress, unit="pair", leave=False)
        for s in range(0, len(todo), chunk):
            idx = todo[s : s + chunk]
            counts = self.submit_triplets([pairs[i] for i in idx]).result()
            for i, c in zip(idx, counts):
                out[i] = c
                for k, v in zip(keys[i], c):
                    self.cache.put(*k, int(v))
            if bar is not None:
                bar.update(len(idx))
        if bar is not None:
            bar.close()
        return out


# ----------------------------------------------------------------- training labels


class Labeller:
    """Real-matcher labels of pair sets (cached) and of transform outputs (on the fly)."""

    def __init__(self, matcher: str, matcher_conf: dict[str, Any], seed: int, workers: int, use_cache: bool = True) -> None:
        cache = LabelCache(matcher, matcher_conf, seed) if use_cache else None
        self.computer = LabelComputer(matcher, matcher_conf, seed, workers, cache)

    def close(self) -> None:
        self.computer.close()

    def triplets_cached(self, ps, desc: str | None) -> np.ndarray:
        """``(N, 3)`` counts of (I1, I1), (I1, I2), (I2, I2) on the Gray pairs of ``ps``."""
        return self.computer.count_triplets_cached(ps.gray, progress=desc)

    def submit_outputs(self, out1, out2):
        """Start labelling transform outputs ``(B, 1, H, W)``; result ``(B, 3)`` counts."""
        from bench.transform_base import to_uint8

        return self.computer.submit_triplets(list(zip(to_uint8(out1), to_uint8(out2))))
