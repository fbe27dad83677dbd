"""The evaluation pipeline behind ``bench run`` and :func:`bench.run`.

Resolve the config, list the pairs, evaluate each pair (load, resize, transform,
match) on a process pool, store per-pair records as they finish, then summarise.
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench import registry
from bench.config import ConfigError, stable_hash
from bench.datasets import Dataset, Pair, load_dataset
from bench.executor import parallel_imap
from bench.images import ImageError, ResizePolicy, read_rgb, resize_rgb
from bench.metrics import ground_truth_metrics
from bench.store import RunStore, provenance

DEFAULT_DATASET = "synth"


def make_transform(name: str, conf: dict | None = None, weights: str | None = None):
    """A ready transform; a trainable one is loaded from ``weights`` (a checkpoint),
    which must hold a trained ``name``."""
    cls = registry.get("transform", name)
    if weights:
        from bench.learn.checkpoint import load_trained_transform

        return load_trained_transform(weights, expected=name)
    return cls(**(conf or {}))


def make_matcher(name: str, seed: int = 0, conf: dict | None = None):
    cls = registry.get("matcher", name)
    reason = cls.availability()
    if reason:
        raise RuntimeError(f"matcher {name!r} is not available here: {reason}")
    return cls(seed=seed, **(conf or {}))


# ----------------------------------------------------------------------------- worker

_STATE: dict[str, Any] = {}


def init_worker(job: dict) -> None:
    """Build the per-process state once: dataset (for image loading), transform, matcher."""
    registry.load_plugins(job["plugins"])
    _STATE["resize"] = ResizePolicy(**{k: (tuple(v) if k == "size" and v else v) for k, v in job["resize"].items()})
    _STATE["bayer"] = job["bayer"]
    _STATE["transform"] = make_transform(job["transform"], job["transform_conf"], job["weights"]).eval()
    _STATE["matcher"] = make_matcher(job["matcher"], job["seed"], job["matcher_conf"])


def _load(path: str) -> tuple[np.ndarray, tuple[int, int]]:
    raw = read_rgb(path, _STATE["bayer"])
    return resize_rgb(raw, _STATE["resize"]), raw.shape[:2]


def evaluate_pair(pair: Pair) -> dict:
    """One record of ``pairs.csv``."""
    t0 = time.perf_counter()
    img1, native1 = _load(pair.image1)
    img2, native2 = _load(pair.image2)
    if img1.shape != img2.shape:
        raise ImageError(
            f"pair {pair.pair_id}: images differ in size ({pair.image1}: {img1.shape[1]}x{img1.shape[0]}, "
            f"{pair.image2}: {img2.shape[1]}x{img2.shape[0]}); set a resize policy (spec [images] resize = 'HxW' "
            "or --resize HxW)"
        )
    gray1, gray2 = _STATE["transform"].apply_uint8(img1, img2)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        result = _STATE["matcher"].match(gray1, gray2)
    record = {
        "pair_id": pair.pair_id, "sequence": pair.sequence, "conditions": pair.conditions,
        "map_index": pair.map_index, "query_index": pair.query_index,
        "qx": pair.query_position[0] if pair.query_position else np.nan,
        "qy": pair.query_position[1] if pair.query_position else np.nan,
        "qz": pair.query_position[2] if pair.query_position else np.nan,
        "inliers": result.num_inliers, "matches": result.num_matches,
        "keypoints1": len(result.keypoints1), "keypoints2": len(result.keypoints2),
        "height": img1.shape[0], "width": img1.shape[1],
        "seconds": time.perf_counter() - t0,
        "warning": "; ".join(str(w.message) for w in caught) or result.info.get("warning", ""),
    }
    if pair.gt:
        p1, p2 = result.inlier_points()
        record.update(ground_truth_metrics(pair.gt, p1, p2, native1, img1.shape[:2], native2, img2.shape[:2]))
    return record


# ----------------------------------------------------------------------------- run


def resolve(
    matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, *, split: str = "test",
    map_condition: str | None = None, query_condition: str | None = None, query_offset: int | None = None,
    matcher_conf: dict | None = None, transform_conf: dict | None = None, weights: str | None = None,
    seed: int = 0, data_root: str | None = None, resize: ResizePolicy | None = None, plugins: tuple = (),
    no_train: bool = False, limit: int | None = None, train_dataset: str | Dataset | None = None,
) -> tuple[dict, Dataset, list[Pair], dict]:
    """Resolve everything a run depends on: ``(config, dataset, pairs, worker job)``.

    A learned transform uses ``weights`` when given, else the checkpoint trained for
    this matcher on ``train_dataset`` (default: this dataset when it has a ``train``
    split, else ``synth``), training it first unless ``no_train``. Either way its
    training images must not be among the evaluated ones.
    """
    from bench.pairs import test_pairs

    registry.load_plugins(plugins)
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset or DEFAULT_DATASET, data_root, resize)
    tcls = registry.get("transform", transform)
    # Instantiate once here so option errors surface before any work starts.
    m_conf = make_matcher(matcher, seed, matcher_conf).conf
    if (map_condition is None) != (query_condition is None):
        raise ConfigError("give both --map-condition and --query-condition, or neither")
    cps = [(map_condition, query_condition)] if map_condition else None
    pairs = test_pairs(ds, split, cps, query_offset)
    if limit:
        pairs = pairs[: int(limit)]
    if not pairs:
        raise ConfigError(f"dataset {ds.name!r} split {split!r}: no pairs to evaluate")
    if weights and not tcls.trainable:
        raise ConfigError(f"--weights is for a trainable transform; {transform!r} has nothing to load")
    if tcls.trainable:
        from bench.learn.find import find_or_train

        weights = str(find_or_train(transform, matcher, m_conf, ds, transform_conf or {}, weights=weights,
                                    no_train=no_train, seed=seed, train_dataset=train_dataset, eval_pairs=pairs))
    t = make_transform(transform, transform_conf, weights)
    weights_id = None
    if weights:
        from bench.learn.checkpoint import checkpoint_digest, checkpoint_meta

        meta = checkpoint_meta(weights)
        weights_id = {"path": str(weights), "sha1": checkpoint_digest(weights),
                      "trained_for": meta.get("matcher"), "trained_on": (meta.get("dataset") or {}).get("name"),
                      "preset": meta.get("preset"), "epoch": meta.get("epoch")}
    config = {
        "dataset": ds.describe(), "split": split,
        "protocol": {"condition_pairs": sorted({p.conditions for p in pairs}), "query_offset": query_offset,
                     "num_pairs": len(pairs), "limit": limit},
        "matcher": {"name": matcher, "conf": m_conf},
        "transform": {"name": transform, "conf": dict(getattr(t, "conf", {})), "weights": weights_id},
        "seed": seed, "plugins": list(plugins),
    }
    job = {"plugins": list(plugins), "resize": ds.resize.as_dict(), "bayer": ds.bayer, "transform": transform,
           "transform_conf": transform_conf or {}, "weights": weights, "matcher": matcher,
           "matcher_conf": matcher_conf or {}, "seed": seed}
    return config, ds, pairs, job


def run(
    matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, *, workers: int | None = None,
    out: str | Path = "results", progress: bool = True, verbose: bool = True, **kwargs: Any,
) -> pd.DataFrame:
    """Evaluate ``transform`` x ``matcher`` on a dataset's test split.

    Returns the per-pair table (one row per pair: inliers, matches, ...) as a
    DataFrame; ``df.attrs["run_dir"]`` is the run folder with config, provenance and
    summaries. An identical config reuses pairs already evaluated; results do not
    depend on ``workers``. Other keyword arguments: see :func:`resolve`.
    """
    from bench import report

    config, ds, pairs, job = resolve(matcher, transform, dataset, **kwargs)
    ds.prepare(pairs)
    config["dataset"]["fingerprint"] = _fingerprint(ds, pairs)
    # Which images pair up and their ground truth are part of a run's identity: a spec
    # edit that re-pairs frames or changes ground truth must not reuse old records.
    config["protocol"]["pairs_digest"] = stable_hash(
        [(p.pair_id, p.image1, p.image2, _plain(p.gt)) for p in pairs], 12)
    config_hash = stable_hash(config)
    run_id = f"{ds.name}-{matcher}-{transform}-{config_hash}"
    store = RunStore(Path(out), run_id, config, config_hash)
    store.open()
    done = store.finished()
    todo = [p for p in pairs if p.pair_id not in done]
    if verbose:
        print(f"[bench] {run_id}: {len(pairs)} pairs ({len(pairs) - len(todo)} reused), "
              f"{ds.name} split {kwargs.get('split', 'test')}, resize {ds.resize.describe()}", file=sys.stderr)
    t0 = time.perf_counter()
    fresh: list[dict] = []
    for rec in parallel_imap(evaluate_pair, todo, workers, init_worker, (job,), desc=run_id, progress=progress):
        store.append([rec])  # one line per pair, flushed: an interruption loses nothing finished
        fresh.append(rec)
    done.update({r["pair_id"]: r for r in fresh})
    table = pd.DataFrame([done[p.pair_id] for p in pairs])
    store.write("provenance.json", _json(provenance(kwargs.get("seed", 0), {
        "run_id": run_id, "config_hash": config_hash, "wall_seconds": time.perf_counter() - t0,
        "pairs_evaluated": len(todo), "pairs_reused": len(pairs) - len(todo), "workers": workers,
    })))
    report.write_run_summaries(store, table, config)
    table.attrs["run_dir"] = str(store.dir)
    table.attrs["run_id"] = run_id
    return table


def _fingerprint(ds: Dataset, pairs: list[Pair]) -> str:
    """Sizes and mtimes of the images used: regenerated data gives a new run id."""
    files = ds.fingerprint_files(pairs)
    stats = []
    for f in files:
        try:
            st = f.stat()
        except FileNotFoundError:
            raise ImageError(f"{f}: image file not found (dataset {ds.name!r}, spec {ds.spec_path})") from None
        stats.append((str(f), st.st_size, st.st_mtime_ns))
    return stable_hash(stats, 12)


def _plain(obj):
    """``obj`` with arrays as lists, for hashing (``str`` of a big array elides values)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj.tolist() if isinstance(obj, np.ndarray) else obj


def _json(obj) -> str:
    import json

    return json.dumps(obj, indent=2, default=str) + "\n"

