"""``python -m bench perf --training``: throughput of the two training stages.

Each training stage has two costs that compete for the same cores:

* **labels**: the real front end counting inliers of (I1, I1), (I1, I2), (I2, I2) for
  every pair, on the label worker pool (stage 1: Gray pairs, cached on disk; stage 2:
  the transform's outputs, every step);
* **network steps**: the proxy's pre-training step (stage 1) and, in stage 2, the
  transform step of Eq. 7 followed by the proxy's update on Gray and output triplets.

This module times each one separately, in pairs per second, and stage 2's step as the
trainer runs it (labels counted on the pool while the next network step runs), on real
training pairs of the dataset, for each ``--preset``. From them it estimates the
whole training time of the preset on the dataset's full training split (the formula is
printed; validation and fidelity passes are counted as label work).

The probe runs in a child process per checkout: this one and, with ``--baseline DIR``,
another commit's, alternating, on the same decoded images; every figure is the median
of the rounds, so the ratio this/baseline is measured side by side under the same load.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

#: What the probe reports (pairs/s), in the order printed. The stage-2 label figure goes
#: through the trainer's path for outputs (float batches -> uint8 -> pool) on Gray batches.
FIGURES = (
    ("labels", "labels, Gray triplets (stage 1)"),
    ("labels_outputs", "labels, stage-2 path (float batches)"),
    ("net1", "stage-1 proxy step"),
    ("net2", "stage-2 transform + proxy step"),
    ("step2", "stage-2 step as trained (labels overlapped)"),
)

# Runs inside the checkout under test (its root first on sys.path) and prints one JSON
# line. It uses only what both this commit and earlier ones have (Labeller,
# MatcherProxy, triplet_batch, transform_step, Trainer's proxy step); where the newer
# code moved a step into a function, the older inline code is the fallback.
_PROBE = r"""
import json, os, pickle, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, os.getcwd())
out = os.fdopen(os.dup(1), "w")
os.dup2(2, 1)
job = pickle.load(sys.stdin.buffer)
import numpy as np
import torch
import bench
from bench.learn import trainer as T
from bench.learn.config import TrainConfig
from bench.learn.labels import Labeller, _DoneFuture
from bench.learn.pairsets import PairSet
from bench.learn.paths import resolve_matcher_conf
from bench.learn.proxy import MatcherProxy, triplet_batch

torch.set_num_threads(job["threads"])
cfg = TrainConfig(transform=job["transform"], matcher=job["matcher"], preset=job["preset"], workers=job["workers"],
                  resume=False, device="cpu").resolved()
cfg.matcher_conf = resolve_matcher_conf(cfg.matcher, cfg.matcher_conf, cfg.seed)
T._seed_all(cfg.seed)
ps = PairSet(job["rgb"], cross=job["cross"])
B = cfg.batch_size
batches = [np.arange(i, i + B) for i in range(0, len(ps) - B + 1, B)]
res = {"files": [bench.__file__, T.__file__], "batch": B, "pairs": len(ps)}
with tempfile.TemporaryDirectory() as tmp:
    tr = T.Trainer(cfg, ps, ps, PairSet([]), {"name": "perf", "id": "perf"}, Path(tmp) / "t", log=lambda *a: None)
    tr.labeller.close()
    tr.labeller = Labeller(cfg.matcher, cfg.matcher_conf, cfg.seed, tr.workers, use_cache=False)
    try:
        warm = PairSet(job["rgb"][:2], cross=job["cross"][:2])
        tr.labeller.triplets_cached(warm, None)  # pool start, kernels compiled
        t0 = time.perf_counter()
        lab = tr.labeller.triplets_cached(ps, None)
        res["labels"] = len(ps) / (time.perf_counter() - t0)
        res["label_counts"] = lab.tolist()
        t0 = time.perf_counter()
        for idx in batches:
            g1, g2 = ps.gray_batch(idx, "cpu")
            tr.labeller.submit_outputs(g1, g2).result()
        res["labels_outputs"] = len(batches) * B / (time.perf_counter() - t0)
        scale = float(max(1.0, np.mean(lab[:, [0, 2]])))
        size = tuple(min(int(a), b) for a, b in zip(cfg.proxy_size, ps.image_size)) if cfg.proxy_size else ps.image_size
        labt = torch.from_numpy(lab).float()
        proxy = MatcherProxy(size, scale)
        opt = torch.optim.Adam(proxy.parameters(), lr=cfg.proxy_lr)

        def pretrain_step(idx):
            step = getattr(tr, "_pretrain_step", None)
            if step is not None:
                return step(proxy, opt, labt, idx)
            g1, g2 = ps.gray_batch(idx, tr.device)
            c = labt[torch.as_tensor(idx)]
            x1, x2, y = triplet_batch(g1, g2, c[:, 0], c[:, 1], c[:, 2])
            loss = proxy.loss(x1, x2, y, tr._weights(idx))
            opt.zero_grad()
            loss.backward()
            opt.step()
            return float(loss.detach())

        def timed(fn, rounds):
            fn(batches[0])  # warm-up (allocator, first-call dispatch)
            t0 = time.perf_counter()
            n = 0
            for r in range(rounds):
                for idx in batches:
                    fn(idx)
                    n += len(idx)
            return n / (time.perf_counter() - t0)

        proxy.train()
        res["net1"] = timed(pretrain_step, job["rounds"])
        transform = tr._make_transform()
        t_opt = torch.optim.Adam(transform.parameters(), lr=cfg.lr * float(transform.lr_scale))
        p_opt = torch.optim.Adam(proxy.parameters(), lr=cfg.proxy_lr)
        import inspect
        # older checkouts take triplet_batch as the proxy step's last argument
        extra = (triplet_batch,) if "triplet_batch" in inspect.signature(tr._proxy_step).parameters else ()

        def net2(idx):
            rgb1, rgb2 = ps.rgb_batch(idx, tr.device)
            _, o1, o2 = T.transform_step(transform, proxy, t_opt, rgb1, rgb2)
            fut = _DoneFuture(labt[torch.as_tensor(idx)].numpy())  # labels known: network alone
            tr._proxy_step(proxy, p_opt, labt, idx, o1, o2, fut, *extra)

        res["net2"] = timed(net2, job["rounds"])

        def epoch():
            pending = None
            n = 0
            for idx in batches:
                rgb1, rgb2 = ps.rgb_batch(idx, tr.device)
                _, o1, o2 = T.transform_step(transform, proxy, t_opt, rgb1, rgb2)
                fut = tr.labeller.submit_outputs(o1, o2)
                if pending is not None:
                    tr._proxy_step(proxy, p_opt, labt, *pending, *extra)
                pending = (idx, o1, o2, fut)
                n += len(idx)
            tr._proxy_step(proxy, p_opt, labt, *pending, *extra)
            return n

        epoch()
        t0 = time.perf_counter()
        n = sum(epoch() for _ in range(job["rounds"]))
        res["step2"] = n / (time.perf_counter() - t0)
    finally:
        tr.labeller.close()
out.write(json.dumps(res) + "\n")
out.flush()
"""


def _probe(root: Path, job: dict[str, Any]) -> dict[str, Any]:
    """Run :data:`_PROBE` in checkout ``root``; its JSON result."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", _PROBE], cwd=root, env=env, input=pickle.dumps(job),
                          capture_output=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"error: the training probe in {root} failed (exit status {done.returncode}):\n"
                         f"{done.stderr.decode(errors='replace')[-3000:]}")
    res = json.loads(done.stdout.decode().strip().splitlines()[-1])
    outside = [f for f in res["files"] if not str(Path(f).resolve()).startswith(str(root))]
    if outside:
        raise SystemExit(f"error: the probe for {root} imported {outside[0]}, not that checkout's code")
    return res


def split_sizes(ds, preset: str, seed: int = 0) -> dict[str, int]:
    """Training, validation and fidelity pairs a ``preset`` uses on ``ds`` (synth: train/test)."""
    from bench.learn.config import PRESETS
    from bench.learn.pairsets import training_split_pairs

    p = PRESETS[preset]
    train, val = training_split_pairs(ds, "train", seed)
    held = ds.pairs("test") if "test" in ds.split_names() else []
    cap = lambda n, m: min(n, m) if m else n
    return {"train": cap(len(train), p["max_train_pairs"]), "val": cap(len(val), p["max_val_pairs"]),
            "held": cap(len(held), p["max_fidelity_pairs"])}


def estimate_seconds(fig: dict[str, float], sizes: dict[str, int], preset: str) -> dict[str, float]:
    """Whole-training estimate from measured rates (pairs/s) and split sizes.

    stage 1 = (train + val) / labels + proxy_epochs * train / net1
    stage 2 = epochs * (train / step2 + val / labels_outputs) + val / labels_outputs (the start
              is a candidate) + 2 * held / labels_outputs (fidelity on Gray and on outputs)
    """
    from bench.learn.config import PRESETS

    p = PRESETS[preset]
    n_tr, n_val, n_held = sizes["train"], sizes["val"], sizes["held"]
    s1 = (n_tr + n_val) / fig["labels"] + p["proxy_epochs"] * n_tr / fig["net1"]
    s2 = (p["epochs"] * (n_tr / fig["step2"] + n_val / fig["labels_outputs"])
          + n_val / fig["labels_outputs"] + 2 * n_held / fig["labels_outputs"])
    return {"stage1": s1, "stage2": s2, "total": s1 + s2}


def _fmt_time(s: float) -> str:
    return f"{s / 3600:.1f} h" if s >= 5400 else f"{s / 60:.1f} min"


def training_lines(args: argparse.Namespace) -> list[str]:
    """The report of ``bench perf --training`` for each ``--matcher`` and ``--preset``."""
    from bench.datasets import load_dataset
    from bench.executor import default_workers
    from bench.learn.config import TrainConfig
    from bench.learn.pairsets import load_pairsets

    here = Path(__file__).resolve().parents[1]
    sides: dict[str, Path] = {"this": here}
    if args.baseline:
        base = Path(args.baseline).resolve()
        if not (base / "bench" / "__init__.py").is_file():
            raise SystemExit(f"error: --baseline {args.baseline}: no bench/__init__.py there; give the root of a "
                             "checkout (e.g. git worktree add ../base main)")
        sides["baseline"] = base
    ds = load_dataset(args.dataset or "synth")
    workers = default_workers()
    lines = []
    for matcher in args.matcher or ["viso2"]:
        # The probe pairs: the first --pairs training pairs of the quick preset's sample.
        cfg = TrainConfig(transform=args.train_transform, matcher=matcher, dataset=str(ds.spec_path),
                          max_train_pairs=args.pairs or 32, max_val_pairs=2, max_fidelity_pairs=2).resolved()
        _ds, tr, _va, _he = load_pairsets(cfg, ds)
        for preset in args.preset or ["quick", "paper"]:
            job = {"matcher": matcher, "transform": args.train_transform, "preset": preset, "rgb": tr.rgb,
                   "cross": [bool(c) for c in tr.cross], "workers": workers, "threads": workers,
                   "rounds": max(1, args.rounds)}
            runs: dict[str, list[dict]] = {side: [] for side in sides}
            for r in range(max(1, args.repeat)):
                order = list(sides) if r % 2 == 0 else list(sides)[::-1]
                for side in order:
                    runs[side].append(_probe(sides[side], job))
            sizes = split_sizes(ds, preset)
            lines.append(f"== training throughput: {matcher}, {args.train_transform}, {preset} preset, "
                         f"{len(tr)} training pairs of {ds.name} ({tr.image_size[1]}x{tr.image_size[0]}), "
                         f"{workers} label workers + {workers} torch threads, median of {args.repeat} rounds"
                         + (f" alternating with baseline {sides['baseline']}" if args.baseline else ""))
            med = {side: {k: statistics.median(run[k] for run in rs) for k, _ in FIGURES} for side, rs in runs.items()}
            head = f"  {'':46s}{'this':>10s}" + (f"{'baseline':>10s}{'ratio':>8s}" if args.baseline else "")
            lines.append(head + "   (pairs/s; ratio = speed-up this/baseline)")
            for key, label in FIGURES:
                row = f"  {label:46s}{med['this'][key]:10.2f}"
                if args.baseline:
                    row += f"{med['baseline'][key]:10.2f}{med['this'][key] / med['baseline'][key]:8.2f}x"
                lines.append(row)
            if args.baseline:
                same = runs["this"][0]["label_counts"] == runs["baseline"][0]["label_counts"]
                lines.append(f"  Gray triplet labels of both checkouts: {'identical' if same else 'DIFFER'}")
            lines.append(f"  estimated {preset} training on all of it ({sizes['train']} train / {sizes['val']} val / "
                         f"{sizes['held']} fidelity pairs):")
            for side in sides:
                est = estimate_seconds(med[side], sizes, preset)
                lines.append(f"    {side:8s} stage 1 {_fmt_time(est['stage1'])}, stage 2 {_fmt_time(est['stage2'])}, "
                             f"total {_fmt_time(est['total'])}")
            share = _largest_cost(med["this"], sizes, preset)
            lines.append(f"  largest cost (this): {share}")
    lines.append("  estimate: stage 1 = (train+val)/labels + proxy_epochs*train/net1; stage 2 = epochs*(train/step2 "
                 "+ val/labels_outputs) + val/labels_outputs + 2*fidelity/labels_outputs")
    return lines


def _largest_cost(fig: dict[str, float], sizes: dict[str, int], preset: str) -> str:
    from bench.learn.config import PRESETS

    p = PRESETS[preset]
    n = sizes["train"]
    parts = {
        "stage-1 proxy steps": p["proxy_epochs"] * n / fig["net1"],
        "stage-1 labels": (n + sizes["val"]) / fig["labels"],
        "stage-2 network steps (if labels were free)": p["epochs"] * n / fig["net2"],
        "stage-2 labels (if the network were free)": p["epochs"] * n / fig["labels_outputs"],
    }
    name = max(parts, key=parts.get)
    return ", ".join(f"{k} {_fmt_time(v)}" for k, v in sorted(parts.items(), key=lambda kv: -kv[1])) + f" -> {name}"


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--training", action="store_true",
                   help="throughput of the training stages (labels and network steps), per --preset")
    p.add_argument("--preset", action="append", default=[], choices=["quick", "paper"],
                   help="--training: preset(s) to time (default both)")
    p.add_argument("--train-transform", default="mlp-e", help="--training: the learned transform (default mlp-e)")
    p.add_argument("--rounds", type=int, default=1, help="--training: epochs over the probe pairs per figure")

