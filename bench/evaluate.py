"""The evaluation pipeline behind ``bench run`` and :func:`bench.run`: orchestration.

:func:`resolve` turns the arguments into a resolved config, the dataset, its pairs and
the job a worker needs (finding, or training, a learned transform's checkpoint);
:func:`run` fingerprints the data, hashes the config into the run id
(:mod:`bench.identity`), evaluates the pairs not yet recorded on a process pool
(:mod:`bench.pair_worker`, whose output checks are :mod:`bench.validation`), stores
per-pair records as they finish, then summarises.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from bench import registry
from bench.config import ConfigError, check_seed, stable_hash
from bench.datasets import Dataset, Pair, RoutesDataset, load_dataset
from bench.executor import Executor, LocalExecutor, duration, parallel_imap, require
from bench.identity import code_identity, data_fingerprint, pairs_digest, plugin_provenance, run_identity
from bench.images import ResizePolicy
from bench.metrics import check_ground_truth
from bench.pair_worker import error_record, evaluate_pair_or_error, init_worker, pair_images
from bench.plugins import build_matcher, transform_class
from bench.store import DEFAULT_LOCK_TIMEOUT, SUMMARY_FILES, PairFailures, RunStore, provenance

DEFAULT_DATASET = "synth"
#: Seconds one pair may take in a worker before it is failed and its worker replaced
#: (``--pair-timeout``): far above any built-in front end at the sizes a run uses (a
#: SIFT pair at 8000x8000 takes about a minute), short enough that a hung plugin costs minutes.
DEFAULT_PAIR_TIMEOUT = 600.0


def resolve(
    matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, *, split: str = "test",
    map_condition: str | None = None, query_condition: str | None = None, query_offset: int | None = None,
    matcher_conf: dict | None = None, transform_conf: dict | None = None, weights: str | None = None,
    seed: int = 0, data_root: str | None = None, resize: ResizePolicy | None = None, plugins: tuple = (),
    no_train: bool = False, limit: int | None = None, train_dataset: str | Dataset | None = None,
    executor: Executor | None = None, pretrained: bool = True,
) -> tuple[dict, Dataset, list[Pair], dict]:
    """Resolve everything a run depends on: ``(config, dataset, pairs, worker job)``.

    A learned transform uses ``weights`` when given, else the checkpoint trained for
    this matcher on ``train_dataset`` (default: this dataset when it has a ``train``
    split, else ``synth``) with the pair's default recipe: finished in the model cache,
    else shipped with matchbench (not with ``pretrained=False``), else trained first
    unless ``no_train``, with its labels
    counted on ``executor`` (None: the local pool). Either way its training images must
    not be among the evaluated ones.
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
                                    no_train=no_train, pretrained=pretrained, seed=seed,
                                    train_dataset=train_dataset, eval_split=split,
                                    eval_pairs=pairs, executor=executor))
    from bench.checkpoints import load_transform

    t = load_transform(transform, transform_conf, weights)
    weights_id = None
    if weights:
        from bench.checkpoints import checkpoint_digest, checkpoint_meta
        from bench.learn import objectives
        from bench.learn.config import preset_departures

        meta = checkpoint_meta(weights)
        weights_id = {"path": str(weights), "sha1": checkpoint_digest(weights),
                      "trained_for": meta.get("matcher"), "trained_on": (meta.get("dataset") or {}).get("name"),
                      "preset": meta.get("preset"), "epoch": meta.get("epoch"),
                      "objective": meta.get("objective") or (meta.get("config") or {}).get("objective", objectives.DEFAULT),
                      "departures": preset_departures(meta.get("config") or {}), "teacher": meta.get("teacher")}
    matcher_id: dict[str, Any] = {"name": matcher, "conf": m_conf, "code": code_identity("matcher", matcher)}
    pretrained = registry.get("matcher", matcher).weights
    if pretrained:  # only for front ends with weights, so the other runs keep their identity
        matcher_id["weights"] = {wf.name: wf.sha256 for wf in pretrained}
    config = {
        "dataset": ds.describe(), "split": split,
        "protocol": {"condition_pairs": sorted({p.conditions for p in pairs}), "query_offset": query_offset,
                     "num_pairs": len(pairs), "limit": limit},
        "matcher": matcher_id,
        "transform": {"name": transform, "conf": dict(t.conf), "weights": weights_id,
                      "code": code_identity("transform", transform)},
        "seed": seed, "plugins": list(plugins),
    }
    job = {"plugins": list(plugins), "resize": ds.resize.as_dict(), "bayer": ds.bayer, "transform": transform,
           "transform_conf": transform_conf or {}, "weights": weights, "matcher": matcher,
           "matcher_conf": matcher_conf or {}, "seed": seed}
    return config, ds, pairs, job


def _identify(config: dict, ds: Dataset, pairs: list[Pair], matcher: str, transform: str) -> tuple[str, str]:
    """``(run id, config hash)`` of a resolved run; records the data's fingerprint and the
    pairs' digest in ``config``, which the hash covers."""
    config["dataset"]["fingerprint"] = data_fingerprint(ds, pairs)
    config["protocol"]["pairs_digest"] = pairs_digest(ds, pairs)
    config_hash = stable_hash(run_identity(config, ds))
    return f"{ds.name}-{matcher}-{transform}-{config_hash}", config_hash


def run_id(matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, **kwargs: Any) -> str:
    """The id (folder name) :func:`run` gives this run, computed without running it
    (``kwargs`` as :func:`resolve` takes them)."""
    config, ds, pairs, _ = resolve(matcher, transform, dataset, **kwargs)
    return _identify(config, ds, pairs, matcher, transform)[0]


def run(
    matcher: str = "orb", transform: str = "gray", dataset: str | Dataset | None = None, *, workers: int | None = None,
    out: str | Path = "results", progress: bool = True, verbose: bool = True, fail_fast: bool = False,
    pair_timeout: float | None = DEFAULT_PAIR_TIMEOUT, lock_timeout: float | None = DEFAULT_LOCK_TIMEOUT,
    executor: Executor | None = None, **kwargs: Any,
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

    ``executor``: where the pairs are evaluated (None: the local process pool;
    ``bench.executor.make_executor("ray")`` for Ray), and where a learned transform
    trained first counts its labels. It does not enter the run id: the records are the same.

    Worker processes re-import the calling script: call this under
    ``if __name__ == "__main__":``. A script with no such guard, or one they cannot
    re-import (stdin), runs in this process, as ``workers=0``, with a warning; a call from
    a script's top level inside a starting worker is refused with that advice instead of
    waiting on its parent's lock.
    """
    from bench import report
    from bench.executor import check_not_in_worker, plan_workers

    started = time.perf_counter()
    check_not_in_worker("bench.run")
    plan_workers(workers, 1)  # a bad count fails before any work
    # Both refused up front, alike: -1 would mean "no limit" while saying "at most -1 s", and NaN compares false.
    for flag, seconds in (("--pair-timeout", pair_timeout), ("--lock-timeout", lock_timeout)):
        if seconds is not None and (isinstance(seconds, bool) or not seconds >= 0):
            raise ConfigError(f"{flag} {seconds}: expected seconds > 0, or 0 for no limit")
    # What the evaluation map below asks of its executor, refused before any work when it lacks it.
    require(executor or LocalExecutor(), on_crash=True, affinity=True, timeout=pair_timeout or None)
    config, ds, pairs, job = resolve(matcher, transform, dataset, executor=executor, **kwargs)
    executor = executor or LocalExecutor()
    ds.prepare(pairs)
    check_ground_truth(pairs)
    run_id, config_hash = _identify(config, ds, pairs, matcher, transform)
    store = RunStore(Path(out), run_id, config, config_hash)
    with store.lock(wait=True, timeout=lock_timeout):
        store.open()
        done = store.finished()
        todo = [p for p in pairs if p.pair_id not in done]
        n_workers, notes = executor.plan(workers, len(todo), estimate_worker_memory(ds, todo, matcher, transform),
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
        computed = 0

        def crashed(pair: Pair, message: str) -> dict:  # message: "WorkerDied: ..." or "PairTimeout: ..."
            return error_record(pair, matcher, transform, message)

        for rec in parallel_imap(evaluate_pair_or_error, todo, n_workers, init_worker, (job,), desc=store.run_id,
                                 progress=progress, ordered=False, on_crash=crashed, affinity=pair_images,
                                 timeout=pair_timeout or None, executor=executor):
            store.append([rec])  # one line per pair, flushed: an interruption loses nothing finished
            computed += 1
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
        eval_seconds = time.perf_counter() - t0
        store.write("provenance.json", _json(provenance(kwargs.get("seed", 0), {
            "run_id": store.run_id, "config_hash": config_hash, "wall_seconds": eval_seconds,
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
    if verbose:  # after the progress bar closed: the run's last line
        print(finished_line(store.run_id, len(pairs), len(pairs) - len(todo), computed, len(failed),
                            time.perf_counter() - started, eval_seconds), file=sys.stderr)
    if failed:
        first = failed[0]
        what = "stopped at the first failed pair (--fail-fast)" if stopped else \
            f"{len(failed)} of {len(pairs)} pairs failed" + ("; the others were evaluated" if len(done) else "")
        raise PairFailures(
            f"{store.run_id}: {what}. First: pair {first['pair_id']} ({first['matcher']} x {first['transform']}): "
            f"{first['error']}. Every failure with its traceback: {store.dir / 'errors.txt'}; rerun the same command "
            "to retry only the failed pairs", table, failed)
    return table


def finished_line(run_id: str, pairs: int, reused: int, computed: int, failed: int, seconds: float,
                  eval_seconds: float) -> str:
    """The line a finished run ends with: its pairs, how many were reused (and failed),
    the time of the whole call (resolving, data checks and any training included) and
    the evaluation's time per pair computed in this call."""
    failures = f", {failed} failed" if failed else ""
    per_pair = f" ({eval_seconds / computed:.3g} s per computed pair)" if computed else ""
    return f"[bench] run {run_id}: {pairs} pairs ({reused} reused{failures}) in {duration(seconds)}{per_pair}"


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


def _warm_up_once(matcher: str, workers: int | None, todo: int) -> None:
    """Compile a matcher's kernels (``warmup()``, e.g. viso2's numba cache) here, once,
    before a pool starts: otherwise every worker compiles the same kernels at once."""
    from bench.executor import default_workers

    cls = registry.get("matcher", matcher)
    if todo > 1 and (default_workers() if workers is None else workers) > 1 and cls.provides("warmup"):
        cls.warmup()


def _json(obj) -> str:
    import json

    return json.dumps(obj, indent=2, default=str) + "\n"
