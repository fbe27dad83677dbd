"""``bench headroom``: the best constant SumLog weights for a matcher, by grid search.

Before training anything, a user wants to know how much a constant RGB-to-gray
transform can gain over Gray for a front end on their data: the spec's headroom
check, and the upper bound a learned ``sumlog`` competes with. This searches a coarse
grid of L1-normalised weights ``(w_R, w_G, w_B)`` for ``sumlog-fixed`` on a sample of
the *training* split's cross-condition pairs, through the same matcher and transform
code as ``bench run``, and prints the best weights with the command that evaluates
them on the test split (so the reported figure is held out from the search).

With transform options (``--transform-opt local_contrast=true``) the family searched is
the learned ``sumlog`` at its start, ``init_weights`` = each grid point, with those
options: the constant start a training run would begin from, the local-contrast stage
included. The winner is then a start for ``bench train`` (``sumlog``, ``sumlog-e``
take ``init_weights``), not a transform ``bench run`` evaluates untrained.
"""

from __future__ import annotations

import argparse
import itertools
import json
from typing import Any

import numpy as np

from bench.config import ConfigError, parse_options


def weight_grid(step: float = 0.25) -> np.ndarray:
    """L1-normalised weights from a grid of ``step`` over [-1, 1]^3, duplicates removed.

    ``w`` and ``-w`` both stay: after the Eq. 6 rescaling they give inverted images,
    and ORB-like detectors are not invariant to inversion. ``(K, 3)`` float64.
    """
    if not 0 < step <= 1:
        raise ConfigError(f"--step {step}: expected a grid step in (0, 1]")
    vals = np.arange(-1.0, 1.0 + 1e-9, step)
    seen: dict[tuple, np.ndarray] = {}
    for w in itertools.product(vals, repeat=3):
        w = np.asarray(w)
        n = np.abs(w).sum()
        if n > 0:
            w = np.round(w / n, 6)
            seen.setdefault(tuple(np.round(w, 4)), w)
    return np.array(list(seen.values()))


_STATE: dict[str, Any] = {}
#: ITU-R 601 luma, the learned ``sumlog``'s default ``init_weights``
LUMA_WEIGHTS = (0.299, 0.587, 0.114)


def _init(job: dict, paths: list[tuple[str, str]], transform_conf: dict) -> None:
    from bench.pair_worker import init_worker, load_image, worker_matcher

    init_worker(job)
    _STATE["matcher"] = worker_matcher()
    _STATE["images"] = [(load_image(a)[0], load_image(b)[0]) for a, b in paths]
    _STATE["transform_conf"] = transform_conf


def candidate(weights: list[float], transform_conf: dict | None = None):
    """The transform scored for one grid point: ``sumlog-fixed(weights)``, or with
    ``transform_conf`` the learned ``sumlog`` at its start ``init_weights = weights``."""
    from bench.plugins import build_transform

    if not transform_conf:
        return build_transform("sumlog-fixed", {"weights": list(weights)})
    return build_transform("sumlog", {**transform_conf, "init_weights": list(weights)}).eval()


def _score(weights: tuple[float, float, float]) -> list[int]:
    """Inliers of every sampled pair with the grid point's :func:`candidate`."""
    transform = candidate(list(weights), _STATE["transform_conf"])
    return [int(_STATE["matcher"].match(*transform.apply_uint8(a, b)).num_inliers) for a, b in _STATE["images"]]


def search(matcher: str, dataset: str | None = None, *, split: str = "train", max_pairs: int = 40, step: float = 0.5,
           matcher_conf: dict | None = None, transform_conf: dict | None = None, seed: int = 0,
           workers: int | None = None, data_root: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Grid-search constant SumLog weights on ``split``'s cross-condition pairs.

    ``transform_conf``: options of the learned ``sumlog`` whose start is searched
    (``{"local_contrast": True}``); none searches ``sumlog-fixed``.
    Returns ``{"weights", "mean_inliers", "gray_mean_inliers", "pairs", "grid_size", ...}``;
    same-condition pairs are left out (there is no appearance gap to close).
    """
    from bench.evaluate import resolve
    from bench.executor import parallel_map
    from bench.pair_worker import evaluate_pair, init_worker

    _, ds, pairs, job = resolve(matcher, "gray", dataset, split=split, matcher_conf=matcher_conf, seed=seed,
                                data_root=data_root)
    cross = [p for p in pairs if p.map_condition != p.query_condition] or pairs
    rng = np.random.default_rng(seed)
    if len(cross) > max_pairs:
        cross = [cross[i] for i in sorted(rng.choice(len(cross), max_pairs, replace=False))]
    ds.prepare(cross)
    transform_conf = dict(transform_conf or {})
    if "init_weights" in transform_conf:
        raise ConfigError("--transform-opt init_weights: the grid sets the weights; give only the other options")
    candidate([1.0, 0.0, 0.0], transform_conf)  # a bad option fails here, once, not in every worker
    grid = [tuple(map(float, w)) for w in weight_grid(step)]
    paths = [(p.image1, p.image2) for p in cross]
    # the family at the luma weights rides along: where sumlog's training starts by default
    *scores, luma = parallel_map(_score, grid + [LUMA_WEIGHTS], workers, _init, (job, paths, transform_conf),
                                 desc="headroom grid", progress=progress)
    init_worker(job)  # the Gray baseline through the very code bench run uses
    gray_counts = [evaluate_pair(p)["inliers"] for p in cross]
    means = np.array([np.mean(s) for s in scores])
    best = int(np.argmax(means))
    return {
        "matcher": matcher, "dataset": ds.name, "split": split, "pairs": len(cross),
        "transform": "sumlog" if transform_conf else "sumlog-fixed", "transform_conf": transform_conf,
        "condition_pairs": sorted({p.conditions for p in cross}), "grid_step": step, "grid_size": len(grid),
        "weights": [round(x, 6) for x in grid[best]], "mean_inliers": float(means[best]),
        "gray_mean_inliers": float(np.mean(gray_counts)), "luma_mean_inliers": float(np.mean(luma)),
    }


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--matcher", required=True, help="front end whose inliers the weights are searched for")
    parser.add_argument("--matcher-opt", "-M", action="append", default=[], metavar="KEY=VALUE",
                        help="matcher option (repeatable)")
    parser.add_argument("--transform-opt", "-T", action="append", default=[], metavar="KEY=VALUE",
                        help="search the learned sumlog's start with this option, e.g. local_contrast=true "
                             "(repeatable; default: sumlog-fixed)")
    parser.add_argument("--dataset", default=None, help="dataset name or spec (default: synth)")
    parser.add_argument("--data-root", default=None, help="folder that relative dataset roots resolve against")
    parser.add_argument("--split", default="train", help="split searched on (default: train; report on test)")
    parser.add_argument("--pairs", type=int, default=40, help="cross-condition pairs sampled for the search")
    parser.add_argument("--step", type=float, default=0.5, help="grid step over [-1, 1] per weight")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pair sample and the matcher")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes (default: one per core; 0: in this process)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    return parser


def main(args: argparse.Namespace) -> int:
    res = search(args.matcher, args.dataset, split=args.split, max_pairs=args.pairs, step=args.step,
                 matcher_conf=parse_options(args.matcher_opt, "--matcher-opt"),
                 transform_conf=parse_options(args.transform_opt, "--transform-opt"), seed=args.seed,
                 workers=args.workers, data_root=args.data_root)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    w = ",".join(f"{x:g}" for x in res["weights"])
    family = res["transform"] + "".join(f" {k}={v}" for k, v in res["transform_conf"].items())
    gray = max(res["gray_mean_inliers"], 1e-9)
    print(f"{res['matcher']} on {res['dataset']} split {res['split']}: {res['pairs']} cross-condition pairs, "
          f"{res['grid_size']} weight vectors (step {res['grid_step']}) of {family}")
    print(f"  Gray:                    {res['gray_mean_inliers']:.1f} mean inliers")
    print(f"  at the luma weights:     {res['luma_mean_inliers']:.1f} ({res['luma_mean_inliers'] / gray:.2f}x Gray)")
    print(f"  best constant weights:   {res['mean_inliers']:.1f} ({res['mean_inliers'] / gray:.2f}x Gray), [{w}]")
    ds = f" --dataset {args.dataset}" if args.dataset else ""
    if not res["transform_conf"]:
        print("evaluate it held out:")
        print(f"  python -m bench run --matcher {res['matcher']} --transform sumlog-fixed{ds} "
              f"--transform-opt weights=[{w}]")
        return 0
    opts = "".join(f" -T {k}={str(v).lower() if isinstance(v, bool) else v}" for k, v in res["transform_conf"].items())
    print("train from it (the checkpoint's validation and the test split stay held out):")
    for name in ("sumlog", "sumlog-e"):
        print(f"  python -m bench train --matcher {res['matcher']} --transform {name}{ds} -T init_weights=[{w}]{opts}")
    return 0
