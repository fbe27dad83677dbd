"""``python -m bench perf --differentiable``: what training through a differentiable
front end costs, per pair, on the training pairs of a dataset (default synth).

For each ``--matcher`` (default: every differentiable front end usable here) it prints,
in seconds per pair (median of ``--repeat`` passes over ``--pairs`` pairs, one pair =
two images in one ``features()`` batch):

* **forward**: ``features()`` without gradient + the shared matching and F-RANSAC
  (``verify``): what ``bench run`` and the direct trainer's real counts cost;
* **forward + backward**: ``features()`` on images that require grad, the direct
  objective's surrogate (:func:`bench.learn.direct.soft_counts`) with the pair's
  ground truth, and its backward pass to the images;
* **stages**: the forward time of the front end's kornia/torch modules (forward hooks,
  two levels down), and what is left outside them;
* **direct step**: pairs per second of the direct trainer's step (``--train-transform``
  on RGB batches of the preset's batch size, the surrogate, backward, Adam), as
  ``bench train --objective direct`` runs it.

``--matcher-opt KEY=VALUE`` sets front-end options (``max_features=1000``). Torch uses
``--threads`` threads (default: what torch picks). On a machine shared with
other work, 1 thread is often faster than 2 (threads wait for each other).
"""

from __future__ import annotations

import argparse
import time

from bench.perf_probe import median_seconds


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--differentiable", action="store_true",
                   help="seconds per pair of each differentiable front end (forward; forward+backward through the "
                        "direct objective) and the direct training step's pairs/s")
    p.add_argument("--threads", type=int, default=None, help="--differentiable: torch threads (default: torch's)")
    p.add_argument("--matcher-opt", "-M", action="append", default=[], metavar="KEY=VALUE",
                   help="--differentiable: option of the front ends timed (e.g. max_features=1000)")


def stage_seconds(module, run) -> dict[str, float]:
    """Seconds spent in each submodule of ``module`` (two levels down) during ``run()``,
    measured by forward hooks; ``"outside modules"`` is the rest of ``run()``."""
    spent: dict[str, float] = {}
    started: dict[str, float] = {}
    handles = []
    for name, sub in module.named_modules():
        if not name or name.count(".") > 1:
            continue

        def pre(_m, _inp, name=name):
            started[name] = time.perf_counter()

        def post(_m, _inp, _out, name=name):
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - started[name]

        handles += [sub.register_forward_pre_hook(pre), sub.register_forward_hook(post)]
    try:
        t0 = time.perf_counter()
        run()
        total = time.perf_counter() - t0
    finally:
        for h in handles:
            h.remove()
    top = sum(v for k, v in spent.items() if "." not in k)
    return {**spent, "outside modules": total - top}


def differentiable_lines(args: argparse.Namespace) -> list[str]:
    import torch

    from bench import registry
    from bench.config import ConfigError, parse_options
    from bench.datasets import load_dataset
    from bench.learn.config import TrainConfig
    from bench.learn.direct import pair_geometry, soft_counts
    from bench.learn.pairsets import load_pairsets
    from bench.matching import DifferentiableMatcher
    from bench.plugins import PluginUnavailable, build_matcher, differentiable_matcher_class

    if args.threads:
        torch.set_num_threads(args.threads)
    def usable_here(name: str) -> bool:
        try:
            differentiable_matcher_class(name)
        except (PluginUnavailable, ConfigError):
            return False
        return True

    names = args.matcher or [n for n in registry.names("matcher") if usable_here(n)]
    for name in names:
        differentiable_matcher_class(name)  # a named front end that is not differentiable is refused here
    ds = load_dataset(args.dataset or "synth")
    n_pairs = args.pairs or 4
    options = parse_options(args.matcher_opt, "--matcher-opt")
    lines = []
    for name in names:
        cfg = TrainConfig(transform=args.train_transform, matcher=name, dataset=str(ds.spec_path), preset="quick",
                          max_train_pairs=n_pairs, max_val_pairs=2, max_fidelity_pairs=2, device="cpu",
                          objective="direct").resolved()
        _ds, tr, _va, _he = load_pairsets(cfg, ds)
        geos = [pair_geometry(ds, p, tr.image_size) for p in tr.pairs]
        m = build_matcher(name, conf={"device": "cpu", **options})
        assert isinstance(m, DifferentiableMatcher)
        idx = list(range(len(tr)))
        grays = [tuple(t for t in tr.gray_batch([i], "cpu")) for i in idx]

        def forward(m=m, grays=grays):
            for g1, g2 in grays:
                with torch.no_grad():
                    f1, f2 = m.features(torch.cat([g1, g2]))
                m.verify(f1, f2)

        def forward_backward(m=m, grays=grays, geos=geos, conf=cfg.surrogate_conf):
            for (g1, g2), geo in zip(grays, geos):
                x = torch.cat([g1, g2]).requires_grad_()
                soft_counts(m, x[:1], x[1:], [geo], conf).sum().backward()

        forward()  # warm (allocator, first-call setup)
        t_fwd = median_seconds(forward, args.repeat) / len(idx)
        t_bwd = median_seconds(forward_backward, args.repeat) / len(idx)
        stages = stage_seconds(m.module, forward)
        shown = "".join(f", {k}={v}" for k, v in options.items())
        lines.append(f"== {name}{shown} (differentiable), {len(idx)} training pairs of {ds.name} at "
                     f"{tr.image_size[0]}x{tr.image_size[1]}, {torch.get_num_threads()} torch threads, "
                     f"median of {args.repeat}")
        lines.append(f"forward (features + matching + F-RANSAC): {t_fwd:7.3f} s per pair")
        lines.append(f"forward + backward (direct surrogate):    {t_bwd:7.3f} s per pair")
        lines.append("  forward stages, s per pair: "
                     + ", ".join(f"{k} {v / len(idx):.3f}" for k, v in stages.items()))
        lines.append(_direct_step_line(cfg, tr, geos, m, args.repeat))
    return lines


def _direct_step_line(cfg, tr, geos, front_end, repeat: int) -> str:
    """Pairs per second of the direct trainer's step on batches of ``cfg.batch_size`` pairs."""
    import numpy as np
    import torch

    from bench.learn.direct import direct_step
    from bench.learn.loop import new_transform

    transform, _fit = new_transform(cfg, tr.image_size)
    opt = torch.optim.Adam(transform.param_groups(cfg.lr))
    B = min(cfg.batch_size, len(tr))
    batches = [np.arange(i, i + B) for i in range(0, len(tr) - B + 1, B)]

    def steps():
        for idx in batches:
            direct_step(transform, opt, front_end, tr.rgb_batch(idx, "cpu"), [geos[i] for i in idx],
                        cfg.surrogate_conf)

    seconds = median_seconds(steps, repeat)
    pairs = B * len(batches)
    return (f"direct step ({cfg.transform}, batch {B}, {pairs} pairs): {pairs / seconds:6.2f} pairs/s "
            f"({seconds / pairs:.3f} s per pair)")
