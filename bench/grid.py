"""``bench grid``: a whole experiment (front ends x transforms x datasets x seeds) in one command.

Every cell is one ``bench run``. The grid first trains what needs training (a learned
transform without ``weights``; the stage-1 proxy of a front end and dataset is trained
once and shared by every transform trained for it), then evaluates every cell, reusing
finished runs and pairs, and writes one report folder ``<out>/grid-<hash>/``:

* ``grid.toml``: the experiment, resolved (rerun it with ``bench grid --config``);
* ``cells.csv``: one row per cell: run folder, checkpoint, pairs, timings;
* ``report.md`` and ``report.tex``: Table I (inlier mean and std, pairs per row) and
  Table II (maximum distance on dead reckoning) across all cells, per dataset, exactly
  as ``bench table`` prints them for the same run folders, and where the dataset has
  camera poses and intrinsics the verified-inlier Tables I/II and the relative pose
  table (``bench table --metrics verified,pose``);
* ``figures/``: box plots, inliers along the route, transform outputs and proxy
  scatters as PNG and PDF (see :mod:`bench.plot`).

The hash covers what defines the experiment (cells, split, limit, protocol, resize),
not where data or results live. An interrupted grid resumes where it stopped: a cell's
finished pairs are kept in its run folder, a trained checkpoint is reused.

The experiment file (TOML; every key optional, command-line flags override it)::

    datasets = ["synth"]                # spec names or paths
    seeds = [0]
    split = "test"
    limit = 0                           # 0: every pair
    matchers = ["orb", {name = "sift", conf = {max_features = 1000}}]
    transforms = ["gray", "mlp-e", {name = "sumlog", weights = "path/to/best.pt"}]

A matcher or transform is a registry name, or a table with ``name`` and optionally
``conf`` (options merged over its ``default_conf``), ``label`` (column name in the
report) and, for a transform, ``weights`` (a checkpoint; skips training). A learned
transform's table may instead carry its training recipe, in the form ``docs/results.toml``
writes a learned column (:func:`bench.learn.recipes.parse_recipe`: ``objective``,
``teacher``, ``preset``, ``lr``, ``epochs``, ``select``, ``transform_opt`` as its
options, ...)::

    transforms = ["gray", { name = "sumlog-e", objective = "direct", teacher = "kornia-dense-sift", preset = "cpu", transform_opt = { local_contrast = true }, label = "sumlog-e+lc" }]

Without one, a learned transform trains its front end's default recipe, as ``bench run``
does. Training goes through the training runner (:func:`bench.learn.find.find_or_train`).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import statistics
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from bench.config import ConfigError, dump_toml, load_toml, stable_hash
from bench.executor import Executor, duration
from bench.learn.recipes import RECIPE_FIELDS, Recipe, parse_recipe
from bench.metrics import DEFAULT_THRESHOLDS
from bench.store import atomic_write

#: A recipe's field values that the table of a recipe leaves out (:class:`Recipe`'s defaults).
RECIPE_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Recipe) if f.default is not dataclasses.MISSING}

GRID_KEYS = {"datasets", "seeds", "split", "limit", "matchers", "transforms", "query_offset", "resize", "height",
             "data_root", "plugins", "out", "workers", "no_train"}


@dataclass(frozen=True)
class Component:
    """A matcher or transform of the grid: registry name, options, optional weights or,
    for a learned transform, its training recipe (its ``transform_opt`` are ``conf``)."""

    name: str
    conf: tuple = ()  # sorted (key, value) items: hashable, order-free
    weights: str | None = None
    label: str | None = None
    recipe: Recipe | None = field(default=None, compare=False, hash=False)

    @property
    def conf_dict(self) -> dict:
        return dict(self.conf)

    def recipe_fields(self) -> dict:
        """The recipe as its table writes it, less ``name`` and ``transform_opt`` (in ``conf``)."""
        if self.recipe is None:
            return {}
        return {k: v for k, v in dataclasses.asdict(self.recipe).items()
                if k not in ("name", "transform_opt") and v not in (None, {}) and v != RECIPE_DEFAULTS.get(k)}

    def ident(self) -> dict:
        ident = {"name": self.name, "conf": self.conf_dict, "weights": self.weights}
        if self.recipe is not None:  # only then, so grids without recipes keep their hashes
            ident["recipe"] = self.recipe_fields()
        return ident


@dataclass(frozen=True)
class Cell:
    dataset: str
    matcher: Component
    transform: Component
    seed: int

    @property
    def key(self) -> str:
        return f"{self.dataset}/{self.matcher.label or self.matcher.name}/{self.transform.label or self.transform.name}/s{self.seed}"


@dataclass
class GridSpec:
    """A resolved experiment; :meth:`cells` is the cross product in a stable order."""

    matchers: list[Component]
    transforms: list[Component]
    datasets: list[str] = field(default_factory=lambda: ["synth"])
    seeds: list[int] = field(default_factory=lambda: [0])
    split: str = "test"
    limit: int | None = None
    query_offset: int | None = None
    resize: str | None = None
    height: int | None = None
    data_root: str | None = None
    plugins: list[str] = field(default_factory=list)
    out: str = "results"
    workers: int | None = None
    no_train: bool = False

    def cells(self) -> list[Cell]:
        return [Cell(d, m, t, s) for d in self.datasets for m in self.matchers for s in self.seeds for t in self.transforms]

    def identity(self) -> dict:
        """What the grid hash covers."""
        return {"datasets": self.datasets, "seeds": self.seeds, "split": self.split, "limit": self.limit,
                "query_offset": self.query_offset, "resize": self.resize, "height": self.height,
                "matchers": [m.ident() for m in self.matchers], "transforms": [t.ident() for t in self.transforms]}

    @property
    def grid_hash(self) -> str:
        return stable_hash(self.identity(), 10)

    @property
    def folder(self) -> Path:
        return Path(self.out) / f"grid-{self.grid_hash}"

    def to_toml(self) -> str:
        def comp(c: Component, with_weights: bool) -> dict:
            d: dict[str, Any] = {"name": c.name}
            if c.conf:
                d["conf"] = c.conf_dict
            if c.label:
                d["label"] = c.label
            if with_weights and c.weights:
                d["weights"] = c.weights
            if c.recipe is not None:
                d.update(c.recipe_fields())
                d["transform_opt"] = d.pop("conf", {})
            return d

        spec = {"datasets": self.datasets, "seeds": self.seeds, "split": self.split, "limit": self.limit or 0,
                "query_offset": self.query_offset, "resize": self.resize, "height": self.height,
                "plugins": self.plugins, "matchers": [comp(c, False) for c in self.matchers],
                "transforms": [comp(c, True) for c in self.transforms]}
        return f"# bench grid experiment {self.grid_hash}\n" + dump_toml(spec)


def _component(entry: Any, where: str, allow_weights: bool) -> Component:
    if isinstance(entry, str):
        return Component(entry)
    if not isinstance(entry, dict) or "name" not in entry:
        raise ConfigError(f"{where}: expected a registry name or a table with 'name' (and optional conf, label"
                          + (", weights or a training recipe" if allow_weights else "") + f"), got {entry!r}")
    recipe_keys = set(RECIPE_FIELDS) - {"name"}
    if allow_weights and set(entry) & recipe_keys:
        clash = sorted(set(entry) & {"conf", "weights"})
        if clash:
            raise ConfigError(f"{where}: a training recipe ({', '.join(sorted(set(entry) & recipe_keys))}) with "
                              f"{' and '.join(clash)}: give the transform's options as transform_opt, and either a "
                              "recipe to train or weights to load")
        recipe = parse_recipe({k: v for k, v in entry.items() if k != "label"}, where)
        return Component(recipe.name, tuple(sorted(recipe.transform_opt.items())), None, entry.get("label"), recipe)
    allowed = {"name", "conf", "label"} | ({"weights"} | recipe_keys if allow_weights else set())
    unknown = set(entry) - allowed
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; allowed: {sorted(allowed)}")
    conf = entry.get("conf", {})
    if not isinstance(conf, dict):
        raise ConfigError(f"{where}.conf: expected a table of options, got {conf!r}")
    return Component(str(entry["name"]), tuple(sorted(conf.items())), entry.get("weights") or None, entry.get("label"))


def _list(value: Any, where: str, kind=str) -> list:
    items = value if isinstance(value, list) else [value]
    try:
        return [kind(v) for v in items]
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected a list of {kind.__name__}, got {value!r}") from None


def load_spec(path: str | Path | None = None, overrides: dict | None = None) -> GridSpec:
    """A :class:`GridSpec` from an experiment file and/or overrides (CLI flags win)."""
    raw: dict[str, Any] = load_toml(path) if path else {}
    where = str(path) if path else "bench grid"
    if "table" in raw:
        raise ConfigError(f"{where} is a results page: each of its [[table]] sections is a grid of one dataset and "
                          f"one front end; build the page with `python -m bench results --config {path}`")
    unknown = set(raw) - GRID_KEYS
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {sorted(unknown)}; an experiment file may hold {sorted(GRID_KEYS)}")
    raw.update({k: v for k, v in (overrides or {}).items() if v not in (None, [], ())})
    return spec_from_dict(raw, where)


def spec_from_dict(raw: dict[str, Any], where: str, distinct_names: bool = True) -> GridSpec:
    """A :class:`GridSpec` from an experiment's keys (:data:`GRID_KEYS`, already checked),
    as an experiment file or a results page's ``[[table]]`` section writes them; ``where``
    names the source in errors. ``distinct_names``: each component's label (else name)
    once, as the keys of ``cells.csv`` need; a page labels its columns by what ran
    instead, so two recipes of one transform may share its name there."""
    matchers = [_component(e, f"{where}: matchers[{i}]", False) for i, e in enumerate(_list(raw.get("matchers", []), "matchers", lambda x: x))]
    transforms = [_component(e, f"{where}: transforms[{i}]", True) for i, e in enumerate(_list(raw.get("transforms", []), "transforms", lambda x: x))]
    if not matchers or not transforms:
        raise ConfigError(f"{where}: a grid needs at least one matcher and one transform "
                          "(--matcher/--transform, or matchers = [...] and transforms = [...] in the experiment file)")
    for label, comps in (("matcher", matchers), ("transform", transforms)) if distinct_names else ():
        keys = [c.label or c.name for c in comps]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ConfigError(f"{where}: {label} {dup} listed twice; give each a distinct label = \"...\"")
    limit = int(raw.get("limit") or 0) or None
    return GridSpec(
        matchers=matchers, transforms=transforms,
        datasets=_list(raw.get("datasets", ["synth"]), "datasets"), seeds=_list(raw.get("seeds", [0]), "seeds", int),
        split=str(raw.get("split", "test")), limit=limit,
        query_offset=int(raw["query_offset"]) if raw.get("query_offset") is not None else None,
        resize=raw.get("resize"), height=raw.get("height"), data_root=raw.get("data_root"),
        plugins=_list(raw.get("plugins", []), "plugins"), out=str(raw.get("out", "results")),
        workers=int(raw["workers"]) if raw.get("workers") is not None else None, no_train=bool(raw.get("no_train", False)),
    )


# ----------------------------------------------------------------------------- running


def _resize(spec: GridSpec):
    from bench.images import ResizePolicy

    return ResizePolicy.parse(spec.resize, spec.height, where="grid resize/height")


def _run_kwargs(spec: GridSpec, cell: Cell, weights: str | None = None) -> dict:
    return {"split": spec.split, "query_offset": spec.query_offset, "matcher_conf": cell.matcher.conf_dict,
            "transform_conf": cell.transform.conf_dict, "weights": weights or cell.transform.weights,
            "seed": cell.seed, "data_root": spec.data_root, "resize": _resize(spec),
            "plugins": tuple(spec.plugins), "limit": spec.limit, "no_train": spec.no_train}


def _needs_training(cell: Cell) -> bool:
    from bench.plugins import transform_class

    return bool(transform_class(cell.transform.name).trainable and not cell.transform.weights)


def train_cell(spec: GridSpec, cell: Cell, executor: Executor | None = None) -> str:
    """Train (or find) the checkpoint of a learned transform cell; returns its path.

    The only place the grid reaches training: the training runner's find-or-train step
    (:func:`bench.learn.find.find_or_train`), which ``bench run`` of the same cell takes
    too: the cell's recipe, else its front end's default recipe; a finished or shipped
    checkpoint is used as it is. Its labels are counted on ``executor``; a training set
    that shares an image with the cell's evaluation pairs is refused.
    """
    from bench.datasets import load_dataset
    from bench.learn import find

    ds = load_dataset(cell.dataset, spec.data_root, _resize(spec))
    pairs = ds.pairs(spec.split, None, spec.query_offset)[: spec.limit or None]
    return str(find.find_or_train(cell.transform.name, cell.matcher.name, cell.matcher.conf_dict, ds,
                                  cell.transform.conf_dict, recipe=cell.transform.recipe, no_train=spec.no_train,
                                  seed=cell.seed, eval_split=spec.split, eval_pairs=pairs, executor=executor))


def run_cell(spec: GridSpec, cell: Cell, progress: bool, workers: int | None = None,
             executor: Executor | None = None, weights: str | None = None) -> dict:
    """Evaluate one cell (resuming its run folder) on ``executor`` (None: the local pool)
    with ``weights`` (what :func:`train_cell` gave; default the cell's own); one row of
    ``cells.csv``."""
    from bench.datasets import is_distractor
    from bench.evaluate import run

    t0 = time.perf_counter()
    table = run(cell.matcher.name, cell.transform.name, cell.dataset, workers=workers or spec.workers, out=spec.out,
                progress=progress, verbose=True, executor=executor, **_run_kwargs(spec, cell, weights))
    run_dir = Path(table.attrs["run_dir"])
    prov = json.loads((run_dir / "provenance.json").read_text())
    config = load_toml(run_dir / "config.toml")
    weights = config["transform"].get("weights")
    wrong_place = (table["conditions"].map(is_distractor).astype(bool) if "conditions" in table
                   else pd.Series(False, index=table.index))
    return {
        "dataset": config["dataset"]["name"], "dataset_spec": cell.dataset, "matcher": cell.matcher.label or cell.matcher.name,
        "transform": cell.transform.label or cell.transform.name, "seed": cell.seed, "run_id": table.attrs["run_id"],
        "run_dir": str(run_dir), "checkpoint": weights.get("path", "") if isinstance(weights, dict) else "",
        "pairs": len(table), "pairs_evaluated": prov.get("pairs_evaluated"), "pairs_reused": prov.get("pairs_reused"),
        "eval_seconds": round(prov.get("wall_seconds", float("nan")), 3), "cell_seconds": round(time.perf_counter() - t0, 3),
        "median_pair_seconds": round(float(table["seconds"].median()), 5) if len(table) else float("nan"),
        # distractors (two different places) are chance level, not localisation: kept apart
        "mean_inliers": _mean(table.loc[~wrong_place, "inliers"]),
        "distractor_mean_inliers": _mean(table.loc[wrong_place, "inliers"]),
    }


def _mean(values) -> float:
    return round(float(values.mean()), 3) if len(values) else float("nan")


class _CellClock:
    """The grid's "cell k of N" lines, with an ETA from the mean time of the cells computed
    so far in this call (a cell whose every pair was reused does not count). Thread-safe:
    on Ray several cells run at once, and the ETA divides by how many."""

    def __init__(self, spec: GridSpec, total: int, log) -> None:
        self.total, self.log = total, log
        self.started = 0
        self.computed: list[float] = []
        self.parallel = 1
        self.shown = [name for name, values in (("dataset", spec.datasets), ("seed", spec.seeds)) if len(values) > 1]
        self._lock = threading.Lock()

    def start(self, cell: Cell) -> None:
        with self._lock:
            self.started += 1
            k = self.started
            left = self.total - k + 1  # this cell and those after it
            eta = (f" (ETA {duration(statistics.fmean(self.computed) * left / min(left, self.parallel))})"
                   if self.computed else "")
        what = {"dataset": cell.dataset, "matcher": cell.matcher.label or cell.matcher.name,
                "transform": cell.transform.label or cell.transform.name, "seed": cell.seed}
        names = [n for n in what if n in ("matcher", "transform") or n in self.shown]
        self.log(f"cell {k} of {self.total}: {' '.join(f'{n}={what[n]}' for n in names)}{eta}")

    def done(self, row: dict) -> None:
        if row.get("pairs_evaluated"):
            with self._lock:
                self.computed.append(float(row["cell_seconds"]))


def _evaluate(spec: GridSpec, cells: list[Cell], progress: bool, log,
              executor: Executor | None = None, trained: dict[str, str] | None = None) -> dict[str, dict]:
    """``cells.csv`` rows of every cell. The first cell of each dataset runs alone: it
    renders or checks the data the others then share. The rest run one after another
    on the local pool, or side by side on an executor that declares concurrent maps
    (Ray, whose scheduler hands free CPUs to whichever cell has work). Keyed by :attr:`Cell.key` (unique: labels are). Each cell
    is announced as "cell k of N", in the order they start."""
    clock = _CellClock(spec, len(cells), log)

    def run_one(cell: Cell, progress: bool, workers: int | None = None) -> dict:
        clock.start(cell)
        row = run_cell(spec, cell, progress, workers, executor, weights=(trained or {}).get(cell.key))
        clock.done(row)
        return row

    rows: dict[str, dict] = {}
    first = {c.dataset: c for c in reversed(cells)}
    rest = [c for c in cells if first[c.dataset] is not c]
    for cell in first.values():
        rows[cell.key] = run_one(cell, progress)
    parallel = 1
    if executor is not None and executor.capabilities.concurrent_maps and rest:
        parallel = min(len(rest), executor.cpus())
    if executor is not None and parallel > 1:
        # CPUs split between the cells running at once: no cell waits for actors
        # another one holds.
        share = max(1, executor.cpus() // parallel)
        log(f"evaluating {len(rest)} cells side by side on --executor {executor.name} ({parallel} at a time, "
            f"{share} CPUs each)")
        clock.parallel = parallel
        with ThreadPoolExecutor(parallel) as pool:
            for cell, row in zip(rest, pool.map(lambda c: run_one(c, False, workers=share), rest)):
                rows[cell.key] = row
    else:
        for cell in rest:
            rows[cell.key] = run_one(cell, progress)
    return rows


def check_grid(spec: GridSpec) -> None:
    """Everything a cell needs that can be checked without work, for every cell, before
    the first is trained or evaluated: names, options, datasets and their split, and
    that each ``weights`` file exists and holds that transform. A mistake in the last
    cell then fails in seconds instead of after the others ran."""
    from bench.checkpoints import load_transform
    from bench.datasets import load_dataset
    from bench.images import ResizePolicy
    from bench.plugins import build_matcher, transform_class

    for c in spec.matchers:  # an unknown name lists the known ones; an unavailable one says why
        build_matcher(c.name, spec.seeds[0] if spec.seeds else 0, c.conf_dict)
    for c in spec.transforms:
        cls = transform_class(c.name)
        where = f"grid: transform {c.label or c.name!r}"
        if c.weights:
            if not cls.trainable:
                raise ConfigError(f"{where}: weights is for a trainable transform; {c.name!r} has nothing to load")
            if not Path(c.weights).is_file():
                raise ConfigError(f"{where}: weights file {c.weights!r} not found (from {Path.cwd()}); train one with "
                                  f"`python -m bench train --transform {c.name}`, or leave weights out to train it")
            load_transform(c.name, c.conf_dict, c.weights)  # a checkpoint of another transform is refused
        else:
            load_transform(c.name, c.conf_dict)
    resize = ResizePolicy.parse(spec.resize, spec.height, where="grid resize/height")
    for name in spec.datasets:
        load_dataset(name, spec.data_root, resize).check_split(spec.split)


def run_grid(spec: GridSpec, *, progress: bool = True, figures: bool = True, log=None,
             executor: Executor | None = None) -> Path:
    """Train, evaluate and report every cell of ``spec`` on ``executor`` (None: the local
    pool); returns the report folder."""
    from bench import registry

    log = log or (lambda msg: print(f"[grid] {msg}", file=sys.stderr))
    registry.load_plugins(spec.plugins)
    check_grid(spec)
    folder = spec.folder
    folder.mkdir(parents=True, exist_ok=True)
    atomic_write(folder / "grid.toml", spec.to_toml())
    cells = spec.cells()
    log(f"{folder}: {len(cells)} cells ({len(spec.datasets)} datasets x {len(spec.matchers)} matchers x "
        f"{len(spec.transforms)} transforms x {len(spec.seeds)} seeds)")

    train_seconds: dict[str, float] = {}
    trained: dict[str, str] = {}
    to_train = [c for c in cells if _needs_training(c)]
    for i, cell in enumerate(to_train, 1):
        log(f"training {i}/{len(to_train)}: {cell.key}")
        t0 = time.perf_counter()
        trained[cell.key] = train_cell(spec, cell, executor)
        train_seconds[cell.key] = round(time.perf_counter() - t0, 3)

    # Each run's own summary would go to stdout; the grid prints one report at the end.
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        rows = _evaluate(spec, cells, progress, log, executor, trained)
    reused = sum(not rows[c.key]["pairs_evaluated"] for c in cells)
    log(f"{len(cells)} cells ({reused} reused) evaluated in {duration(time.perf_counter() - t0)}")
    table = pd.DataFrame([{**rows[c.key], "train_seconds": train_seconds.get(c.key, 0.0)} for c in cells])
    atomic_write(folder / "cells.csv", table.to_csv(index=False))
    write_report(folder, table)
    if figures:
        from bench.plot import grid_figures

        grid_figures(folder, log=log)
    log(f"report: {folder / 'report.md'}")
    return folder


# ----------------------------------------------------------------------------- report


def grid_tables(runs: list[tuple[str, pd.DataFrame]], fmt: str, thresholds=DEFAULT_THRESHOLDS) -> str:
    """The tables of a grid report: ``bench table``'s Tables I and II of ``runs``
    (:func:`bench.report.tables`), and where the dataset has camera poses and
    intrinsics the verified-inlier Tables I/II and the relative pose table, as
    ``bench table --metrics verified,pose`` shows them."""
    from bench.report import available_metrics, tables

    extra = tuple(m for m in ("verified", "pose") if any(m in available_metrics(p) for _, p in runs))
    return tables(runs, fmt, thresholds, metrics=("inliers", *extra))


def write_report(folder: Path, cells: pd.DataFrame) -> None:
    """``report.md`` and ``report.tex`` of a grid folder from its ``cells.csv`` rows."""
    from bench.report import headed, load_run

    md = [f"# Grid {folder.name}\n", (f"{len(cells)} cells; run folders and timings in `cells.csv`, "
          "figures in `figures/`.\n")]
    tex = [f"% bench grid {folder.name}: {len(cells)} cells"]
    # One section per dataset and front end: a row compares transforms for one front end.
    for (dataset, matcher), sub in cells.groupby(["dataset", "matcher"], sort=False):
        loaded = [load_run(d) for d in sub["run_dir"]]
        # the grid's own label of a transform (one plugin twice, with other options) names its column
        configs, names = [config for _, config, _ in loaded], list(sub["transform"])
        labels, notes = headed(configs, names, "md")
        runs = [(label, pairs) for label, (_, _, pairs) in zip(labels, loaded)]
        md += [f"## {dataset}, {matcher}\n", grid_tables(runs, "md") + (f"\n{notes}" if notes else "")]
        labels, notes = headed(configs, names, "tex")
        runs = [(label, pairs) for label, (_, _, pairs) in zip(labels, loaded)]
        tex += [f"% {dataset}, {matcher}", notes
                + grid_tables(runs, "tex").replace("\\caption{", f"\\caption{{{_tex(dataset)}, {_tex(matcher)}: ")]
    atomic_write(folder / "report.md", "\n".join(md))
    atomic_write(folder / "report.tex", "\n".join(tex))


def _tex(s: str) -> str:
    return str(s).replace("_", r"\_")


# ----------------------------------------------------------------------------- CLI


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="experiment file (TOML; see docs/grid.md); flags below override its keys")
    p.add_argument("--matcher", action="append", default=[], help="front end (repeatable)")
    p.add_argument("--transform", action="append", default=[], help="transform (repeatable)")
    p.add_argument("--dataset", action="append", default=[], help="spec name or path (repeatable; default synth)")
    p.add_argument("--seed", action="append", type=int, default=[], help="seed (repeatable; default 0)")
    p.add_argument("--split", default=None, help="split evaluated (default: the file's, else test)")
    p.add_argument("--limit", type=int, help="evaluate only the first N pairs of each cell")
    p.add_argument("--query-offset", type=int, help="routes: query frame = map frame + offset (spec default 1)")
    p.add_argument("--resize", help="HxW for every image")
    p.add_argument("--height", type=int, help="resize to this height keeping the aspect ratio")
    p.add_argument("--data-root", help="folder that relative dataset roots resolve against")
    p.add_argument("--plugin", action="append", default=[], help="module path or .py file registering plugins")
    p.add_argument("--out", default=None, help="results folder (default results/)")
    p.add_argument("--workers", type=int, default=None,
                   help="local processes (default: one per core; 0: in this process)")
    p.add_argument("--no-train", action="store_true", help="fail instead of training a missing checkpoint")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    from bench.executor import add_executor_options

    add_executor_options(p)


def main(args: argparse.Namespace) -> int:
    from bench.executor import make_executor

    overrides = {"matchers": args.matcher, "transforms": args.transform, "datasets": args.dataset, "seeds": args.seed,
                 "split": args.split, "limit": args.limit, "query_offset": args.query_offset, "resize": args.resize,
                 "height": args.height, "data_root": args.data_root, "plugins": args.plugin, "out": args.out,
                 "workers": args.workers, "no_train": args.no_train or None}
    spec = load_spec(args.config, overrides)
    executor = make_executor(args.executor, spec.workers, args.ray_address, spec.plugins)
    try:
        folder = run_grid(spec, progress=not args.quiet, figures=not args.no_figures, executor=executor)
    finally:
        executor.close()
    print((folder / "report.md").read_text())
    print(f"grid folder: {folder}")
    return 0
