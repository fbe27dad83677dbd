"""``python -m bench train``: train a proxy and a learned transform for a matcher."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from bench.checkpoints import checkpoint_meta
from bench.config import parse_options
from bench.learn import objectives
from bench.learn.config import PRESETS, SELECTIONS, TrainConfig
from bench.learn.fidelity import describe
from bench.learn.objectives.direct import SURROGATE_CONF
from bench.learn.recipes import Recipe, default_recipe
from bench.learn.runner import train


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of ``python -m bench train``."""
    parser.add_argument("--matcher", required=True, help="front end whose inlier counts the proxy learns (e.g. orb)")
    parser.add_argument("--matcher-opt", "-M", action="append", default=[], metavar="KEY=VALUE", help="matcher option")
    parser.add_argument("--transform", required=True, help="learned transform: sumlog, sumlog-e, mlp, mlp-e")
    parser.add_argument("--transform-opt", "-T", action="append", default=[], metavar="KEY=VALUE", help="transform option")
    parser.add_argument("--dataset", default="synth", help="dataset name or spec path (default: synth)")
    parser.add_argument("--data-root", default=None, help="root for relative dataset paths")
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="quick: 192 training pairs, 3 epochs (tests and smoke runs); cpu: the teacher route's, "
                             "twice quick's pairs, 4 epochs; paper: Adam lr 1e-4, batch 8, 10 epochs, all pairs "
                             "(default: the pair's default recipe's, else quick). The line before training gives "
                             "this machine's estimate")
    parser.add_argument("--epochs", type=int, default=None, help="transform epochs (stage 2)")
    parser.add_argument("--proxy-epochs", type=int, default=None, help="proxy pre-training epochs (stage 1)")
    parser.add_argument("--batch-size", type=int, default=None, help="pairs per training step (preset default)")
    parser.add_argument("--lr", type=float, default=None, help="learning rate of the transform, times its lr_scale (SumLog's three weights: 20), "
                        "and of the proxy unless --proxy-lr")
    parser.add_argument("--proxy-lr", type=float, default=None, help="learning rate of the proxy (default: --lr)")
    parser.add_argument("--cross-weight", type=float, default=None,
                        help="weight of cross-condition pairs in the proxy loss (preset default)")
    parser.add_argument("--max-pairs", type=int, default=None, help="subsample training pairs (0 = all)")
    parser.add_argument("--max-val-pairs", type=int, default=None,
                        help="subsample the validation pairs the best epoch is chosen on (0 = all)")
    parser.add_argument("--select", choices=SELECTIONS, default=None,
                        help="choose the best checkpoint on the mean real inliers of all validation pairs, or of the "
                             "cross-condition ones only (the appearance change being trained for); default: the pair's "
                             "default recipe's, else all")
    parser.add_argument("--max-fidelity-pairs", type=int, default=None,
                        help="subsample the held-out pairs fidelity is reported on (0 = all)")
    parser.add_argument("--objective", choices=objectives.names(), default=None,
                        help="; ".join(f"{name}: {objectives.get(name).description}" for name in objectives.names())
                        + f" (default: the pair's default recipe's, else {objectives.DEFAULT}; another objective than "
                          "the default recipe's sets that recipe aside)")
    parser.add_argument("--teacher", default=None,
                        help="with --objective direct: train through this differentiable front end's surrogate "
                             "(e.g. kornia-dense-sift) and choose the best epoch on --matcher's real validation "
                             "inliers (default: through --matcher itself)")
    parser.add_argument("--teacher-opt", action="append", default=[], metavar="KEY=VALUE", help="teacher option")
    parser.add_argument("--surrogate-opt", action="append", default=[], metavar="KEY=VALUE",
                        help="option of the direct surrogate (temperature, score_half, sigma_px)")
    parser.add_argument("--es-opt", action="append", default=[], metavar="KEY=VALUE",
                        help="option of the es objective (sigma, directions); its --lr is a step in units of each "
                             "weight tensor's RMS (default 0.05)")
    parser.add_argument("--surrogate-grid", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="with --objective direct: print the surrogate's fidelity on the training split's "
                             "validation pairs (Gray) for each value, and exit without training")
    parser.add_argument("--memory-limit", type=float, default=None, metavar="GIB",
                        help="GiB this training may use (default: the memory available at the start, less 1 GiB); "
                             "--objective direct splits each step's backward pass into chunks of pairs to stay under "
                             "it, and refuses at the start when one pair needs more")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                        help="torch device (auto: CUDA when torch sees one)")
    parser.add_argument("--seed", type=int, default=0, help="seed of initialisation, sampling and the matcher")
    parser.add_argument("--workers", type=int, default=None,
                        help="label worker processes (default: one per core; 0: in this process)")
    from bench.executor import add_executor_options

    add_executor_options(parser)
    parser.add_argument("--out", default=None, help="models folder (default ${BENCH_CACHE:-~/.cache/matchbench}/models)")
    parser.add_argument("--no-resume", action="store_true", help="start over instead of resuming a partial run or reusing a teacher's trajectory")
    return parser


def recipe_of(args: argparse.Namespace) -> Recipe:
    """The recipe ``bench train`` trains: the pair's default recipe
    (:func:`bench.learn.recipes.default_recipe`), each recipe option given replacing its
    field; an ``--objective`` other than the default recipe's sets the recipe aside
    (its teacher and schedule belong to its objective), as does a pair without one."""
    default = default_recipe(args.transform, args.matcher)
    if args.objective is not None and args.objective != default.objective:
        default = Recipe(args.transform, objective=args.objective)
    teacher_opt = parse_options(args.teacher_opt, "--teacher-opt")
    teacher = args.teacher if args.teacher is not None else default.teacher
    return dataclasses.replace(
        default, objective=args.objective or default.objective, teacher=teacher,
        teacher_opt=teacher_opt if (teacher_opt or args.teacher is not None) else default.teacher_opt,
        preset=args.preset or default.preset, select=args.select or default.select,
        lr=args.lr if args.lr is not None else default.lr, epochs=args.epochs if args.epochs is not None else default.epochs,
        surrogate_opt=_objective_conf(args.surrogate_opt, "direct") or default.surrogate_opt,
        es_opt=_objective_conf(args.es_opt, "es") or default.es_opt)


def main(args: argparse.Namespace) -> int:
    """Entry of ``python -m bench train``; returns the exit status."""
    started = time.perf_counter()
    recipe = recipe_of(args)  # the plan line before training says what it is (bench.learn.timings)
    lr = recipe.lr
    cfg = TrainConfig(
        transform=args.transform, matcher=args.matcher,
        matcher_conf=parse_options(args.matcher_opt, "--matcher-opt"),
        transform_conf={**recipe.transform_opt, **parse_options(args.transform_opt, "--transform-opt")},
        dataset=args.dataset, data_root=args.data_root, preset=recipe.preset, seed=args.seed, device=args.device,
        workers=args.workers, epochs=recipe.epochs, proxy_epochs=args.proxy_epochs, batch_size=args.batch_size,
        lr=lr, proxy_lr=args.proxy_lr if args.proxy_lr is not None else lr, max_train_pairs=args.max_pairs,
        max_val_pairs=args.max_val_pairs, max_fidelity_pairs=args.max_fidelity_pairs,
        cross_weight=args.cross_weight,
        out=args.out, resume=not args.no_resume, objective=recipe.objective,
        surrogate_conf=dict(recipe.surrogate_opt), es_conf=dict(recipe.es_opt), teacher=recipe.teacher,
        teacher_conf=dict(recipe.teacher_opt), select=recipe.select,
        memory_limit=args.memory_limit,
    )
    if args.surrogate_grid:
        return _tune(cfg, args.surrogate_grid)
    from bench.executor import duration, executor_from_args

    with executor_from_args(args) as executor:  # the label workers run there
        path = train(cfg, executor=executor)
    meta = checkpoint_meta(path)
    fid = meta.get("fidelity", {})
    fid_gray = meta.get("fidelity_gray", {})
    print(f"best checkpoint: {path}")
    estimate = objectives.get(cfg.objective).estimate
    if fid_gray:
        print(f"{estimate} fidelity on held-out Gray pairs: {describe(fid_gray)}")
    if fid:
        print(f"{estimate} fidelity on held-out {args.transform} outputs: {describe(fid)}")
    # the command's last line, as a finished `bench run` ends with its time
    print(f"[bench] train {args.transform} for {args.matcher} ({cfg.objective}, {cfg.preset} preset): "
          f"done in {duration(time.perf_counter() - started)}", file=sys.stderr)
    return 0


def _objective_conf(options: list[str], objective: str) -> dict:
    """The ``KEY=VALUE`` options of ``objective`` (its ``--<...>-opt`` flag): the keys
    given, their types coerced to its ``default_conf``'s; an unknown key refused, naming the flag."""
    from bench.config import merge_conf

    obj = objectives.get(objective)
    flag = obj.conf_flag or f"--{objective}-opt"
    given = parse_options(options, flag)
    merged = merge_conf(obj.default_conf, given, flag)
    return {k: merged[k] for k in given}


def _tune(cfg: TrainConfig, specs: list[str]) -> int:
    """``--surrogate-grid``: fidelity per surrogate option value, best by cross-condition r."""
    import itertools
    import math

    from bench.config import merge_conf, parse_key_values
    from bench.learn.direct import tune_surrogate

    axes = {}
    for key, values in parse_key_values(specs, "--surrogate-grid", "temperature=0.005,0.01,0.02").items():
        # each value checked and coerced as --surrogate-opt would (unknown keys refused)
        axes[key] = [merge_conf(SURROGATE_CONF, {key: v}, "--surrogate-grid")[key]
                     for v in (values if isinstance(values, list) else [values])]
    grid = [dict(zip(axes, combo)) for combo in itertools.product(*axes.values())]
    rows = tune_surrogate(cfg, grid)
    print(f"surrogate fidelity on the validation pairs of {cfg.dataset} (Gray triplets), {cfg.matcher}:")
    for row in rows:
        print(f"  {row['options']}: {describe(row['fidelity'])}")
    cross = lambda r: r["fidelity"]["by_kind"].get("cross-condition", {}).get("pearson_r", math.nan)
    ranked = [r for r in rows if not math.isnan(cross(r))]
    if ranked:
        best = max(ranked, key=cross)
        opts = " ".join(f"--surrogate-opt {k}={v}" for k, v in best["options"].items())
        print(f"best cross-condition r {cross(best):.3f}: train with {opts}")
    return 0
