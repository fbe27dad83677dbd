"""The evaluation pipeline behind ``bench run`` and :func:`bench.run`.

Resolve the config, list the pairs, evaluate each pair (load, resize, transform,
match) on a process pool, store per-pair records as they finish, then summarise.
"""

from __future__ import annotations

import functools
import os
import sys
import time
import traceback
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench import registry
from bench.config import ConfigError, check_seed, stable_hash
from bench.datasets import Dataset, Pair, RoutesDataset, load_dataset
from bench.executor import interrupted_by_user, parallel_imap
from bench.images import ImageError, ResizePolicy, exif_orientation, read_rgb, resize_rgb
from bench.matching import FeatureCache, MatchResult
from bench.metrics import ground_truth_metrics
from bench.plugins import build_matcher, transform_class
from bench.store import DEFAULT_LOCK_TIMEOUT, SUMMARY_FILES, PairFailures, RunStore, provenance


class MatchResultError(ValueError):
    """A matcher returned something the harness cannot count (checked at the boundary)."""


class TransformOutputError(ValueError):
    """A transform returned grays the harness cannot use (checked at the boundary)."""

DEFAULT_DATASET = "synth"
#: Seconds one pair may take in a worker before it is failed and its worker replaced
#: (``--pair-timeout``): far above any built-in front end at the sizes a run uses (a
#: SIFT pair at 8000x8000 takes about a minute), short enough that a hung plugin costs minutes.
DEFAULT_PAIR_TIMEOUT = 600.0
IMAGE_CACHE_SIZE = 32  # decoded images kept per worker (an image's pairs run back to back)


# ----------------------------------------------------------------------------- worker

_STATE: dict[str, Any] = {}


def init_worker(job: dict) -> None:
    """Build the per-process state once: dataset (for image loading), transform, matcher."""
    from bench.learn.checkpoint import load_transform

    registry.load_plugins(job["plugins"])
    _STATE["resize"] = ResizePolicy(**{k: (tuple(v) if k == "size" and v else v) for k, v in job["resize"].items()})
    _STATE["bayer"] = job["bayer"]
    _STATE["transform"] = load_transform(job["transform"], job["transform_conf"], job["weights"])
    _STATE["matcher"] = build_matcher(job["matcher"], job["seed"], job["matcher_conf"])
    _STATE["names"] = (job["matcher"], job["transform"])
    # Per-run, per-worker caches (pairs sharing an image are scheduled to one worker):
    # decoded images by path, and the matcher's per-image features by image bytes.
    _STATE["features"] = FeatureCache(_STATE["matcher"])
    _STATE["images"] = OrderedDict()


def _load(path: str) -> tuple[np.ndarray, tuple[int, int]]:
    images = _STATE.get("images")
    if images is not None and path in images:
        images.move_to_end(path)
        return images[path]
    raw = read_rgb(path, _STATE["bayer"])
    loaded = resize_rgb(raw, _STATE["resize"]), raw.shape[:2]
    if images is not None:
        images[path] = loaded
        if len(images) > IMAGE_CACHE_SIZE:
            images.popitem(last=False)
    return loaded


def pair_images(pair: Pair) -> tuple[str, str]:
    """The affinity keys of a pair for the scheduler: pairs sharing an image meet in one worker."""
    return pair.image1, pair.image2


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
    cache = _STATE.get("features")
    before = cache.extractions if cache is not None else 0
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gray1, gray2 = apply_transform(_STATE["transform"], img1, img2, _STATE["names"][1])
        result = _STATE["matcher"].match(gray1, gray2, cache=cache)
    check_match_result(result, gray1.shape, gray2.shape, _STATE["names"][0])
    extractions = cache.extractions - before if cache is not None and _STATE["matcher"].splits() else 2
    record = {
        "pair_id": pair.pair_id, "sequence": pair.sequence, "conditions": pair.conditions,
        "map_index": pair.map_index, "query_index": pair.query_index, **pair.trace,
        "qx": pair.query_position[0] if pair.query_position else np.nan,
        "qy": pair.query_position[1] if pair.query_position else np.nan,
        "qz": pair.query_position[2] if pair.query_position else np.nan,
        "inliers": result.num_inliers, "matches": result.num_matches,
        "keypoints1": len(result.keypoints1), "keypoints2": len(result.keypoints2),
        "height": img1.shape[0], "width": img1.shape[1], "extractions": extractions,
        "seconds": time.perf_counter() - t0,
        "warning": "; ".join(str(w.message) for w in caught) or result.info.get("warning", ""),
    }
    if pair.gt:
        p1, p2 = result.inlier_points()
        record.update(ground_truth_metrics(pair.gt, p1, p2, native1, img1.shape[:2], native2, img2.shape[:2]))
    record["seconds"] = time.perf_counter() - t0  # the ground-truth checks included
    return record


#: How far a float output may stray outside [0, 1]: float rounding (a luma whose
#: weights sum to 1 in float32), well below half a gray level, so clipping it moves no byte.
OUTPUT_RANGE_SLACK = 1e-4


def apply_transform(transform, img1: np.ndarray, img2: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The two ``(H, W)`` uint8 grays of ``transform`` on a pair, checked where they
    enter the harness (:func:`check_transform_output`). A transform on the default
    path is checked on its float output, before :func:`~bench.transform_base.to_uint8`
    would clip NaN and out-of-range values into plausible bytes."""
    from bench.transform_base import Transform, to_uint8

    if type(transform).apply_uint8 is Transform.apply_uint8:
        out = check_transform_output(transform.apply_float(img1, img2), img1, img2, name)
        gray1, gray2 = to_uint8(out[0])[0], to_uint8(out[1])[0]
    else:
        gray1, gray2 = check_transform_output(transform.apply_uint8(img1, img2), img1, img2, name)
    for which, gray, rgb in ((1, gray1, img1), (2, gray2, img2)):
        if gray.size and gray.min() == gray.max() and rgb.min() != rgb.max():
            warnings.warn(f"transform {name!r} turned image {which} into a constant gray {int(gray.flat[0])}: no "
                          "feature can be found in it (a degenerate transform or checkpoint?)", stacklevel=2)
    return gray1, gray2


def check_transform_output(out: Any, img1: np.ndarray, img2: np.ndarray, transform: str) -> tuple:
    """``out`` if it is a pair of grays the harness can use, else :class:`TransformOutputError`.

    ``(gray1, gray2)``, each either float ``(1, 1, H, W)`` (what ``forward`` returns for
    one pair), finite and in ``[0, 1]``, or ``(H, W)`` uint8 (what ``apply_uint8``
    returns), ``H, W`` those of the input images. Without this a NaN output became 0
    inliers, an out-of-range one was clipped, and a ``(1, 3, H, W)`` one was reduced to
    its first (red) channel, all silently.
    """
    import torch

    where = f"transform {transform!r} returned"
    if not isinstance(out, (tuple, list)) or len(out) != 2:
        raise TransformOutputError(f"{where} {type(out).__name__}; a transform returns a pair (gray1, gray2)")
    for which, gray, rgb in ((1, out[0], img1), (2, out[1], img2)):
        h, w = rgb.shape[:2]
        if torch.is_tensor(gray) and gray.is_floating_point():
            if tuple(gray.shape) != (1, 1, h, w):
                raise TransformOutputError(f"{where} gray{which} of shape {tuple(gray.shape)} for a {w}x{h} image; "
                                           f"expected (1, 1, {h}, {w}): one gray channel per image (B, 1, H, W)")
            bad = int((~torch.isfinite(gray)).sum())
            if bad:
                raise TransformOutputError(f"{where} {bad} non-finite value(s) (NaN or inf) of {gray.numel()} in "
                                           f"gray{which}; its output must be finite, in [0, 1]")
            lo, hi = float(gray.min()), float(gray.max())
            if lo < -OUTPUT_RANGE_SLACK or hi > 1 + OUTPUT_RANGE_SLACK:
                raise TransformOutputError(f"{where} gray{which} with values in [{lo:.4g}, {hi:.4g}]; expected [0, 1] "
                                           "(rescale it, e.g. with bench.transform_base.rescale_pair)")
        elif isinstance(gray, np.ndarray):
            if gray.dtype != np.uint8 or gray.shape != (h, w):
                raise TransformOutputError(f"{where} gray{which} of shape {gray.shape} dtype {gray.dtype} from "
                                           f"apply_uint8 for a {w}x{h} image; expected ({h}, {w}) uint8")
        else:
            kind = f"{type(gray).__name__} {getattr(gray, 'dtype', '')}".strip()
            raise TransformOutputError(f"{where} gray{which} as {kind}; expected a float tensor (B, 1, H, W) in "
                                       "[0, 1] from forward, or an (H, W) uint8 array from apply_uint8")
    return tuple(out)


def check_match_result(result: Any, shape1: tuple[int, int], shape2: tuple[int, int], matcher: str) -> MatchResult:
    """``result`` if it is a :class:`MatchResult` the harness can count, else :class:`MatchResultError`.

    Keypoints ``(N, 2)`` finite and inside their image (``0 <= x <= W``, ``0 <= y <= H``
    with one pixel of slack for sub-pixel refinement at the border), matches ``(M, 2)``
    integer indices in range, inlier mask ``(M,)`` boolean: a NaN keypoint, an integer
    mask or an index past the end would otherwise turn into a wrong count silently.
    """
    where = f"matcher {matcher!r} returned"
    if not isinstance(result, MatchResult):
        raise MatchResultError(f"{where} {type(result).__name__}; match() must return a bench.matching.MatchResult")
    for name, shape in (("keypoints1", shape1), ("keypoints2", shape2)):
        kp = getattr(result, name)
        if not isinstance(kp, np.ndarray) or kp.ndim != 2 or kp.shape[1] != 2 or not np.issubdtype(kp.dtype, np.number):
            raise MatchResultError(f"{where} {name} of shape {getattr(kp, 'shape', type(kp).__name__)}; expected an "
                                   "(N, 2) numeric array of (x, y) pixel coordinates")
        bad = ~np.isfinite(kp).all(axis=1)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MatchResultError(f"{where} {bad.sum()} non-finite {name} (first: row {i}, {kp[i].tolist()})")
        h, w = shape[:2]
        outside = (kp[:, 0] < -1) | (kp[:, 0] > w + 1) | (kp[:, 1] < -1) | (kp[:, 1] > h + 1)
        if outside.any():
            i = int(np.flatnonzero(outside)[0])
            raise MatchResultError(f"{where} {outside.sum()} {name} outside the {w}x{h} image (first: row {i}, "
                                   f"{kp[i].tolist()}); keypoints are (x, y) pixel coordinates")
    m, mask = result.matches, result.inlier_mask
    if not isinstance(m, np.ndarray) or m.ndim != 2 or m.shape[1] != 2 or not np.issubdtype(m.dtype, np.integer):
        raise MatchResultError(f"{where} matches of shape {getattr(m, 'shape', type(m).__name__)} dtype "
                               f"{getattr(m, 'dtype', '?')}; expected an (M, 2) integer array of keypoint indices")
    for col, name in ((0, "keypoints1"), (1, "keypoints2")):
        n = len(getattr(result, name))
        bad = (m[:, col] < 0) | (m[:, col] >= n)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise MatchResultError(f"{where} match {i} index {int(m[i, col])} out of range for {n} {name}")
    if not isinstance(mask, np.ndarray) or mask.dtype != bool or mask.shape != (len(m),):
        raise MatchResultError(f"{where} inlier_mask of dtype {getattr(mask, 'dtype', type(mask).__name__)} and shape "
                               f"{getattr(mask, 'shape', '?')}; expected a boolean array of shape ({len(m)},), one "
                               "entry per match (an integer mask would count its nonzero entries, not the inliers)")
    return result


def _pair_fields(pair: Pair) -> dict:
    # The same trace columns as a successful record (paths relative to the dataset root,
    # native frame ids), plus the absolute paths for errors.txt.
    return {"pair_id": pair.pair_id, "sequence": pair.sequence, "conditions": pair.conditions,
            "map_index": pair.map_index, "query_index": pair.query_index, **pair.trace,
            "path1": pair.image1, "path2": pair.image2}


def evaluate_pair_or_error(pair: Pair) -> dict:
    """:func:`evaluate_pair`, or for a pair that raises an error record (``error``,
    ``traceback``, matcher, transform) so that one bad pair does not stop the run."""
    try:
        return evaluate_pair(pair)
    except BaseException as exc:  # any plugin bug or bad file: record it, go on
        # A plugin calling sys.exit() or raising KeyboardInterrupt fails its pair; only a
        # Ctrl-C (or SIGTERM) this process received stops the run.
        if isinstance(exc, KeyboardInterrupt) and interrupted_by_user():
            raise
        return error_record(pair, *_STATE.get("names", ("?", "?")), f"{type(exc).__name__}: {exc}",
                            traceback.format_exc())


def error_record(pair: Pair, matcher: str, transform: str, error: str, tb: str = "") -> dict:
    return {**_pair_fields(pair), "matcher": matcher, "transform": transform, "error": error, "traceback": tb}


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
    if limit is not None and (isinstance(limit, bool) or int(limit) < 1):
        raise ConfigError(f"--limit {limit}: expected a positive number of pairs (leave it out to evaluate all)")
    check_seed(seed)
    registry.load_plugins(plugins)
    ds = dataset if isinstance(dataset, Dataset) else load_dataset(dataset or DEFAULT_DATASET, data_root, resize)
    tcls = transform_class(transform)
    # Instantiate once here so option errors surface before any work starts.
    m_conf = build_matcher(matcher, seed, matcher_conf).conf
    if (map_condition is None) != (query_condition is None):
        raise ConfigError("give both --map-condition and --query-condition, or neither")
    cps = [(map_condition, query_condition)] if map_condition else None
    pairs = ds.pairs(split, cps, query_offset)
    if limit:
        pairs = pairs[: int(limit)]
    if not pairs:
        raise ConfigError(f"dataset {ds.name!r} split {split!r}: no pairs to evaluate")
    if weights and not tcls.trainable:
        raise ConfigError(f"--weights is for a trainable transform; {transform!r} has nothing to load")
    if tcls.trainable:
        from bench.learn.find import find_or_train

        weights = str(find_or_train(transform, matcher, m_conf, ds, transform_conf or {}, weights=weights,
                                    no_train=no_train, seed=seed, train_dataset=train_dataset, eval_split=split,
                                    eval_pairs=pairs))
    from bench.learn.checkpoint import load_transform

    t = load_transform(transform, transform_conf, weights)
    weights_id = None
    if weights:
        from bench.learn.checkpoint import checkpoint_digest, checkpoint_meta
        from bench.learn.config import preset_departures

        meta = checkpoint_meta(weights)
        weights_id = {"path": str(weights), "sha1": checkpoint_digest(weights),
                      "trained_for": meta.get("matcher"), "trained_on": (meta.get("dataset") or {}).get("name"),
                      "preset": meta.get("preset"), "epoch": meta.get("epoch"),
                      "objective": meta.get("objective") or (meta.get("config") or {}).get("objective", "proxy"),
                      "departures": preset_departures(meta.get("config") or {})}
    config = {
        "dataset": ds.describe(), "split": split,
        "protocol": {"condition_pairs": sorted({p.conditions for p in pairs}), "query_offset": query_offset,
                     "num_pairs": len(pairs), "limit": limit},
        "matcher": {"name": matcher, "conf": m_conf, "code": code_identity("matcher", matcher)},
        "transform": {"name": transform, "conf": dict(t.conf), "weights": weights_id,
                      "code": code_identity("transform", transform)},
        "seed": seed, "plugins": list(plugins),
    }
    job = {"plugins": list(plugins), "resize": ds.resize.as_dict(), "bayer": ds.bayer, "transform": transform,
           "transform_conf": transform_conf or {}, "weights": weights, "matcher": matcher,
           "matcher_conf": matcher_conf or {}, "seed": seed}
    return config, ds, pairs, job


def run(
    matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, *, workers: int | None = None,
    out: str | Path = "results", progress: bool = True, verbose: bool = True, fail_fast: bool = False,
    pair_timeout: float | None = DEFAULT_PAIR_TIMEOUT, lock_timeout: float | None = DEFAULT_LOCK_TIMEOUT,
    **kwargs: Any,
) -> pd.DataFrame:
    """Evaluate ``transform`` x ``matcher`` on a dataset's test split.

    Returns the per-pair table (one row per pair: inliers, matches, ...) as a
    DataFrame; ``df.attrs["run_dir"]`` is the run folder with config, provenance and
    summaries. An identical config reuses pairs already evaluated; results do not
    depend on ``workers`` (None: one per core, capped by a memory estimate; 0: in
    this process). Other keyword arguments: see :func:`resolve`.

    A pair that fails (a plugin raising, an invalid :class:`MatchResult`, an
    unreadable image, a worker process dying) does not stop the run: it is recorded
    with its error, the other pairs are evaluated and summarised, and at the end
    :class:`PairFailures` is raised (``errors.txt`` in the run folder lists every
    failure with its traceback; a rerun retries only the failed pairs). With
    ``fail_fast`` the run stops at the first failure instead. A pair still running in a
    worker after ``pair_timeout`` seconds (None or 0: no limit) fails as ``PairTimeout``
    and its worker is replaced; pairs run in this process (``workers=0``) have no limit.
    Another run of the same config writing to the same folder is waited for up to
    ``lock_timeout`` seconds (None or 0: no limit), then a :class:`ConfigError` says who holds it.

    Worker processes re-import the calling script: call this under
    ``if __name__ == "__main__":`` (a call from a script's top level inside a starting
    worker is refused with that advice instead of waiting on its parent's lock).
    """
    from bench import report
    from bench.executor import check_not_in_worker, plan_workers

    check_not_in_worker("bench.run")
    plan_workers(workers, 1)  # a bad count fails before any work
    if pair_timeout is not None and (isinstance(pair_timeout, bool) or not pair_timeout >= 0):
        raise ConfigError(f"--pair-timeout {pair_timeout}: expected seconds > 0, or 0 for no limit")
    config, ds, pairs, job = resolve(matcher, transform, dataset, **kwargs)
    ds.prepare(pairs)
    check_ground_truth(pairs)
    config["dataset"]["fingerprint"] = _fingerprint(ds, pairs)
    # Which images pair up and their ground truth are part of a run's identity: a spec
    # edit that re-pairs frames or changes ground truth must not reuse old records.
    config["protocol"]["pairs_digest"] = stable_hash(
        [(p.pair_id, ds.portable_path(p.image1), ds.portable_path(p.image2), _portable_gt(ds, p.gt)) for p in pairs], 12)
    config_hash = stable_hash(run_identity(config, ds))
    run_id = f"{ds.name}-{matcher}-{transform}-{config_hash}"
    store = RunStore(Path(out), run_id, config, config_hash)
    with store.lock(wait=True, timeout=lock_timeout):
        store.open()
        done = store.finished()
        todo = [p for p in pairs if p.pair_id not in done]
        n_workers, notes = plan_workers(workers, len(todo), estimate_worker_memory(ds, todo, matcher, transform),
                                        advice="Resize the images (--resize HxW or --height H) or use fewer --workers.")
        if verbose:
            print(f"[bench] {store.run_id}: {len(pairs)} pairs ({len(pairs) - len(todo)} reused), "
                  f"{ds.name} split {kwargs.get('split', 'test')}, resize {ds.resize.describe()}", file=sys.stderr)
            if isinstance(ds, RoutesDataset):
                print(f"[bench] ground truth: {ds.ground_truth_note()}", file=sys.stderr)
        for note in notes:
            print(f"[bench] warning: {note}", file=sys.stderr)
        t0 = time.perf_counter()
        _warm_up_once(matcher, n_workers, len(todo))
        failed: list[dict] = []

        def crashed(pair: Pair, message: str) -> dict:  # message: "WorkerDied: ..." or "PairTimeout: ..."
            return error_record(pair, matcher, transform, message)

        for rec in parallel_imap(evaluate_pair_or_error, todo, n_workers, init_worker, (job,), desc=store.run_id,
                                 progress=progress, ordered=False, on_crash=crashed, affinity=pair_images,
                                 timeout=pair_timeout or None):
            store.append([rec])  # one line per pair, flushed: an interruption loses nothing finished
            if rec.get("error"):
                failed.append(rec)
                if fail_fast:
                    break
            else:
                done[rec["pair_id"]] = rec
        errors_text = _errors_text(failed)
        if failed:
            store.write("errors.txt", errors_text)
        else:
            store.remove("errors.txt")
        by_id = {r["pair_id"]: r for r in failed}
        rows = [done.get(p.pair_id) or by_id.get(p.pair_id) for p in pairs]
        if not (fail_fast and failed):
            # Every pair has its latest record: store them in pair order, the same file
            # whatever executor or schedule produced them.
            store.rewrite_records(r for r in rows if r is not None)
        table = pd.DataFrame([_table_row(r) for r in rows if r is not None])
        store.write("provenance.json", _json(provenance(kwargs.get("seed", 0), {
            "run_id": store.run_id, "config_hash": config_hash, "wall_seconds": time.perf_counter() - t0,
            "pairs_evaluated": len(todo), "pairs_reused": len(pairs) - len(todo), "pairs_failed": len(failed),
            "workers": n_workers, "fail_fast": fail_fast,
            "plugins": plugin_provenance(matcher, transform),
        })))
        stopped = fail_fast and failed and len(table) < len(pairs)
        if not stopped:
            # Also when every pair failed: pairs.csv and the summaries then say so, and
            # `bench table` / `bench plot` can read the run like any other.
            for column in ("inliers", "matches"):
                if column not in table:
                    table[column] = np.nan
            report.write_run_summaries(store, table, config)
        else:
            store.remove(*SUMMARY_FILES)
    table.attrs["run_dir"] = str(store.dir)
    table.attrs["run_id"] = store.run_id
    if failed:
        first = failed[0]
        what = "stopped at the first failed pair (--fail-fast)" if stopped else \
            f"{len(failed)} of {len(pairs)} pairs failed" + ("; the others were evaluated" if len(done) else "")
        raise PairFailures(
            f"{store.run_id}: {what}. First: pair {first['pair_id']} ({first['matcher']} x {first['transform']}): "
            f"{first['error']}. Every failure with its traceback: {store.dir / 'errors.txt'}; rerun the same command "
            "to retry only the failed pairs", table, failed)
    return table


def check_ground_truth(pairs: list[Pair]) -> None:
    """Read every pair's ground-truth file before any matching, so a missing or
    malformed one fails the run once, naming it, instead of failing each pair; and check
    that correspondences lie inside the images they are for (a file written for
    another scale would otherwise score every inlier as wrong)."""
    from PIL import Image

    from bench.metrics import correspondence_fundamental, read_correspondences, read_homography

    checked: set[tuple[str, str, str]] = set()
    for pair in pairs:
        gt = pair.gt or {}
        if not gt.get("file") or (gt["file"], pair.image1, pair.image2) in checked:
            continue
        checked.add((gt["file"], pair.image1, pair.image2))
        path = Path(gt["file"])
        if gt.get("type") == "homography":
            read_homography(path)
            continue
        if gt.get("type") != "correspondences":
            continue
        points = read_correspondences(path)
        for which, image, cols in ((1, pair.image1, slice(0, 2)), (2, pair.image2, slice(2, 4))):
            try:
                with Image.open(image) as im:
                    w, h = im.size  # the header only
            except Exception:  # noqa: BLE001, S112 - unreadable here: the pair's own evaluation reports it
                continue
            if exif_orientation(image) >= 5:  # stored sideways: read_rgb turns it upright
                w, h = h, w
            xy = points[:, cols]
            outside = (xy[:, 0] < -1) | (xy[:, 0] > w + 1) | (xy[:, 1] < -1) | (xy[:, 1] > h + 1)
            if outside.any():
                i = int(np.flatnonzero(outside)[0])
                raise ConfigError(
                    f"{path}: {int(outside.sum())} of {len(points)} points of image {which} lie outside it ({image} "
                    f"is {w}x{h}; first: row {i + 1}, ({xy[i, 0]:g}, {xy[i, 1]:g})); correspondences are pixels of "
                    "the images as stored: is the file for another scale?")
        correspondence_fundamental(path)


WORKER_BASE_BYTES = 400 * 2**20  # a worker with torch, OpenCV and the plugins imported (measured ~370 MB)


def estimate_worker_memory(ds: Dataset, pairs: list[Pair], matcher: str, transform: str, sample: int = 8) -> float:
    """Peak bytes one worker needs: a base plus, per pixel of the largest of the first
    ``sample`` pairs' images, what the matcher and the transform declare
    (``memory_per_pixel``) and the decoded native and resized RGB images."""
    from PIL import Image

    native = used = 0
    for p in pairs[:sample]:
        for path in (p.image1, p.image2):
            try:
                with Image.open(path) as im:
                    w, h = im.size  # reads the header only
            except Exception:  # noqa: BLE001, S112 - unreadable here: the pair's own evaluation reports it
                continue
            th, tw = ds.resize.target(h, w)
            native, used = max(native, w * h), max(used, th * tw)
    per_pixel = registry.get("matcher", matcher).memory_per_pixel + registry.get("transform", transform).memory_per_pixel
    return WORKER_BASE_BYTES + 2 * 3 * (native + used) + per_pixel * used


@functools.lru_cache(maxsize=1)
def _distributions() -> dict:
    from importlib.metadata import packages_distributions

    return packages_distributions()


def _table_row(rec: dict) -> dict:
    """A record as a row of ``pairs.csv`` (the traceback stays in the records and errors.txt)."""
    return {k: v for k, v in rec.items() if k not in ("traceback", "path1", "path2", "matcher", "transform")}


def _errors_text(failed: list[dict]) -> str:
    parts = [f"{len(failed)} failed pair(s); a rerun of the same command retries only these.\n"]
    for r in failed:
        parts.append(f"\n=== pair {r['pair_id']} (sequence {r['sequence']}, {r['conditions']}): matcher {r['matcher']}, "
                     f"transform {r['transform']}\nimages: {r.get('path1')} | {r.get('path2')}\n{r['error']}\n"
                     + (r.get("traceback") or ""))
    return "".join(parts)


def plugin_provenance(matcher: str, transform: str) -> dict:
    """The code behind this run's matcher and transform (see :func:`code_identity`) and
    every third-party package that registers bench plugins, with its version."""
    from importlib.metadata import entry_points

    packages = {}
    for group in ("bench.matchers", "bench.transforms", "bench.datasets"):
        for ep in entry_points(group=group):
            dist = ep.dist
            if dist is not None and dist.metadata["Name"] != "matchbench":
                packages[dist.metadata["Name"]] = dist.version
    return {"matcher": code_identity("matcher", matcher), "transform": code_identity("transform", transform),
            "third_party_packages": dict(sorted(packages.items()))}


def code_identity(kind: str, name: str) -> dict:
    """What identifies a plugin's code: its module, and the SHA-1 of the code it runs
    (:func:`plugin_code_files`), or for a class from an installed third-party package
    that package's name and version. Part of the run identity, so that editing a
    ``--plugin`` file or a helper it uses (``matchers/_opencv.py``, the viso2 kernels)
    gives a new run instead of reusing records computed by the old code."""
    from importlib.metadata import version

    from bench.datasets import file_digests

    cls = registry.get(kind, name)
    module = cls.__module__
    top = module.split(".")[0]
    dists = [d for d in _distributions().get(top, []) if d != "matchbench"]
    if dists:
        return {"module": module, "package": dists[0], "version": version(dists[0])}
    files = plugin_code_files(cls)
    if not files:
        return {"module": module}
    base = files[0].parent if len(files) == 1 else Path(os.path.commonpath(files))
    digests = file_digests(files)
    return {"module": module, "code_sha1": stable_hash(sorted((f.relative_to(base).as_posix(), digests[str(f)])
                                                               for f in files), 12), "code_files": len(files)}


def plugin_code_files(cls: type) -> list[Path]:
    """The source files behind a plugin class: every ``.py`` file of the package it
    belongs to (``matchers/`` for ``orb``: its own file, the OpenCV glue, the viso2
    kernels), or for a module outside any package (a ``--plugin`` file) that file and
    the modules it imported from its own folder."""
    import inspect

    try:
        own = Path(inspect.getfile(cls)).resolve()
    except (TypeError, OSError):
        return []
    package = sys.modules.get(cls.__module__.split(".")[0])
    folders = [Path(p).resolve() for p in getattr(package, "__path__", [])]
    if folders:
        return sorted({f.resolve() for d in folders for f in d.rglob("*.py")} | {own})
    # Thousands of modules are loaded (torch alone brings over a thousand): each of their
    # folders is compared with the plugin's by identity (one stat) instead of resolving
    # every file's path; a file is resolved only in the plugin's folder or where it is a link.
    own_folder = os.stat(own.parent)
    same_folder: dict[str, bool] = {}
    near = set()
    for m in list(sys.modules.values()):
        file = getattr(m, "__file__", None)
        if not isinstance(file, str):
            continue
        folder = os.path.dirname(file) or "."
        if folder not in same_folder:
            try:
                same_folder[folder] = os.path.samestat(os.stat(folder), own_folder)
            except OSError:
                same_folder[folder] = False
        if same_folder[folder] or os.path.islink(file):
            path = Path(file).resolve()
            if path.parent == own.parent:
                near.add(path)
    return sorted({f for f in near if f.suffix == ".py" and f.is_file()} | {own})


def _warm_up_once(matcher: str, workers: int | None, todo: int) -> None:
    """Compile a matcher's kernels (``warmup()``, e.g. viso2's numba cache) here, once,
    before a pool starts: otherwise every worker compiles the same kernels at once."""
    from bench.executor import default_workers

    cls = registry.get("matcher", matcher)
    if todo > 1 and (default_workers() if workers is None else workers) > 1 and cls.provides("warmup"):
        cls.warmup()


def _fingerprint(ds: Dataset, pairs: list[Pair]) -> str:
    """The content of the images used (:func:`bench.datasets.file_digests`): regenerated
    or edited data gives a new run id, whatever its size and modification time."""
    from bench.datasets import file_digests

    files = ds.fingerprint_files(pairs)
    try:
        digests = file_digests(files)
    except FileNotFoundError as exc:
        raise ImageError(f"{exc.filename}: image file not found (dataset {ds.name!r}, spec {ds.spec_path})") from None
    return stable_hash(sorted((ds.portable_path(f), digests[str(f)]) for f in files), 12)


def run_identity(config: dict, ds: Dataset) -> dict:
    """What a run's id hashes: ``config`` without where things lie on this machine (the
    spec and data folders, the checkpoint's path, ``--plugin`` file paths), which
    ``config.toml`` keeps for the reader. What decides the numbers stays: the options,
    the images' and checkpoint's content, the pairs, the plugins' code
    (:func:`code_identity`), so results can be moved and compared between checkouts."""
    ident = {**config, "dataset": {**ds.identity(), "fingerprint": config["dataset"]["fingerprint"]}}
    weights = config["transform"].get("weights")
    if weights:
        # departures (from the preset) are read from the checkpoint, whose digest is hashed
        ident["transform"] = {**config["transform"], "weights": {k: v for k, v in weights.items() if k not in ("path", "departures")}}
    ident["plugins"] = [Path(p).name if p.endswith(".py") or os.sep in p else p for p in config.get("plugins", [])]
    return ident


def _portable_gt(ds: Dataset, gt: dict | None) -> Any:
    """A pair's ground truth for hashing, its file named as :meth:`Dataset.portable_path` does."""
    if not gt:
        return _plain(gt)
    return _plain({k: ds.portable_path(v) if k == "file" and v else v for k, v in gt.items()})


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

