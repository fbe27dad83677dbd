"""``docs/results.md`` from run folders: ``make results`` / ``python -m bench.results_page``.

The page is generated, never edited by hand. ``docs/results.toml`` lists its tables, each
a grid section (``datasets``, ``matchers``, ``transforms`` as ``bench grid`` reads them:
one dataset, one front end) with a heading and the paper's figures they are compared
with; for each table this module runs the missing cells as ``bench grid`` does
(:func:`bench.grid.train_cell`, :func:`bench.grid.run_cell`; finished
run folders are reused by the run store), merges them with :func:`bench.report.tables`
(the Tables I and II of ``bench table``), adds each transform's mean inliers as a ratio
to Gray's (a table of the same module), and writes the page with the
commit, the commands and the machine that produced every table, and how long it took.

A learned column is a :class:`Recipe` (the ``bench train`` options that make its
checkpoint): it is trained by :func:`bench.learn.runner.train` on the training split
``bench run`` would choose (:func:`bench.learn.find.training_dataset`), which returns
at once when that checkpoint is finished, then evaluated with those weights; the page
says what trained it (:func:`training_record`) under its column's label
(:func:`bench.report.column_labels`, the one label scheme of every table).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import platform
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from bench.config import ConfigError, load_toml
from bench.learn import objectives
from bench.learn.config import TrainConfig
from bench.learn.recipes import (
    Recipe,
    command_options,
    default_recipe,
    options_text,
    train_command,
    train_config,
)
from bench.store import atomic_write, git_state

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "docs" / "results.toml"
DEFAULT_OUTPUT = ROOT / "docs" / "results.md"
#: ``metrics``: which of :data:`bench.report.METRICS` the table shows (default: inliers only)
#: ``label``: the table's name in the summary matrix (default ``matcher · dataset``)
#: A section's grid (:func:`bench.grid.spec_from_dict`): one dataset, one front end, its columns
SECTION_GRID_KEYS = ("datasets", "matchers", "transforms")
TABLE_FIELDS = {"heading", *SECTION_GRID_KEYS, "text", "paper", "metrics", "label"}
#: Top-level fields of a page's config: ``readme_block`` names the generated block of
#: README.md (``<!-- generated:NAME ... -->`` to ``<!-- /generated:NAME -->``) that gets
#: the page's summary matrix.
PAGE_FIELDS = {"title", "intro", "outro", "table", "readme_block"}


def _column(name: str, where: str, matcher: str) -> str | Recipe:
    """A column given by name: a fixed transform's name, else the recipe ``bench run``
    trains for ``matcher`` (:func:`bench.learn.recipes.default_recipe`)."""
    from bench.plugins import transform_class

    try:
        trainable = transform_class(name).trainable
    except (ConfigError, KeyError, LookupError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return default_recipe(name, matcher) if trainable else name


def _section_spec(t: dict, where: str):
    """A ``[[table]]`` section's grid (:func:`bench.grid.spec_from_dict`): one dataset, one
    front end by its name, and the columns."""
    from bench.grid import GRID_KEYS, spec_from_dict

    unknown = set(t) - TABLE_FIELDS
    if unknown & GRID_KEYS:
        raise ConfigError(f"{where} sets {sorted(unknown & GRID_KEYS)}: a page's section evaluates every test pair "
                          "once, at seed 0, so its tables compare; run a `bench grid` for other settings")
    if unknown & {"dataset", "matcher"}:
        raise ConfigError(f"{where} has {' and '.join(sorted(unknown & {'dataset', 'matcher'}))}: a section is a grid "
                          "of one dataset and one front end, written datasets = [\"...\"] and matchers = [\"...\"]")
    if unknown:
        raise ConfigError(f"{where} has unknown fields {sorted(unknown)}; allowed: {sorted(TABLE_FIELDS)}")
    for key in ("heading", *SECTION_GRID_KEYS):
        if key not in t:
            raise ConfigError(f"{where} is missing '{key}'")
    if not isinstance(t["transforms"], list) or not t["transforms"]:
        raise ConfigError(f"{where} field 'transforms': expected a list of transform names or recipes")
    spec = spec_from_dict({k: t[k] for k in SECTION_GRID_KEYS}, where, distinct_names=False)
    if len(spec.datasets) != 1 or len(spec.matchers) != 1:
        raise ConfigError(f"{where}: a section is one dataset and one front end, got datasets = {spec.datasets} and "
                          f"{len(spec.matchers)} matchers; give each pair its own [[table]]")
    if spec.matchers[0].conf or spec.matchers[0].label:
        raise ConfigError(f"{where} matchers[0]: a section's front end is a registry name (its default_conf); "
                          f"got {t['matchers'][0]!r}")
    for j, c in enumerate(spec.transforms):
        if c.weights or c.label or (c.conf and c.recipe is None):
            raise ConfigError(f"{where} transforms[{j}]: a column is a transform's name or a learned transform's "
                              f"training recipe (its columns are labelled by what ran); got {t['transforms'][j]!r}")
    return spec


def _tables(config: dict, path: Path) -> list[dict[str, Any]]:
    """The ``[[table]]`` sections, each with its ``dataset`` and ``matcher`` and its
    ``columns``: its ``transforms``: a :class:`Recipe` per learned column (:func:`_column`)."""
    from bench.report import METRICS

    tables = config.get("table")
    if not isinstance(tables, list) or not tables:
        raise ConfigError(f"{path}: no [[table]] entries; each needs heading, {', '.join(SECTION_GRID_KEYS)}")
    out = []
    for i, t in enumerate(tables):
        where = f"{path}: table[{i}]"
        spec = _section_spec(t, where)
        metrics = t.get("metrics", ["inliers"])
        if (not isinstance(metrics, list) or not metrics or "inliers" not in metrics
                or any(m not in METRICS for m in metrics)):
            raise ConfigError(f"{where} field 'metrics': expected a list holding 'inliers' and any of "
                              f"{', '.join(repr(m) for m in METRICS if m != 'inliers')}, got {metrics!r}")
        matcher = spec.matchers[0].name
        columns = [c.recipe or _column(c.name, f"{where} transforms[{j}]", matcher)
                   for j, c in enumerate(spec.transforms)]
        if "gray" not in columns:
            raise ConfigError(f"{where} must include 'gray' (the ratios are to Gray)")
        twice = sorted({c.name if isinstance(c, Recipe) else c for c in columns if columns.count(c) > 1})
        if twice:
            raise ConfigError(f"{where} lists {', '.join(twice)} more than once; each column once")
        out.append({**t, "dataset": spec.datasets[0], "matcher": matcher, "columns": columns,
                    "metrics": tuple(metrics)})
    return out


def run_command(table: dict, transform: str, transform_opt: dict[str, Any] | None = None,
                weights: Path | None = None) -> str:
    """The ``bench run`` command line that produces one column of ``table``."""
    cmd = (f"python -m bench run --dataset {shlex.quote(table['dataset'])} --matcher {shlex.quote(table['matcher'])} "
           f"--transform {shlex.quote(transform)}" + command_options("--transform-opt", transform_opt or {}))
    return cmd + (f" --weights {_shell_path(weights)}" if weights is not None else "")


def _shell_path(path: Path) -> str:
    """``path`` for a command line: under the cache as ``"${BENCH_CACHE:-$HOME/.cache/matchbench}/..."``
    (where ``bench train`` puts it on any machine), else quoted as it is."""
    from bench.datasets import cache_dir

    try:
        rel = Path(path).resolve().relative_to(cache_dir().resolve())
    except ValueError:
        return shlex.quote(str(path))
    return f'"${{BENCH_CACHE:-$HOME/.cache/matchbench}}/{rel.as_posix()}"'


@dataclass
class Trained:
    """A learned column's checkpoint and how it was trained, for the page."""

    recipe: Recipe
    best: Path
    train_dataset: str  # as `bench train --dataset` takes it
    train_split: str
    seconds_now: float  # spent training it during this build (0 when reused)
    reused: bool

    def history(self) -> list[dict]:
        """The rows of its ``history.json`` (epoch 0 is the start), ``[]`` without one."""
        path = self.best.parent / "history.json"
        return json.loads(path.read_text()) if path.is_file() else []


def learned_column(recipe: Recipe, table: dict, ds, workers: int | None, run_missing: bool,
                   grid_cell: tuple) -> Trained:
    """Train ``recipe`` for the table's matcher on the training split that ``bench run``
    would choose for ``ds``'s test split (:func:`bench.learn.find.training_dataset`), as
    ``bench grid`` trains a cell (:func:`bench.grid.train_cell`): a finished checkpoint in
    the model cache is reused, else the one shipped with matchbench for exactly that
    training, else it is trained now. Without ``run_missing`` nothing is trained: a
    finished or shipped checkpoint is required. ``grid_cell``: ``(spec, cell)`` of the
    column in its table's grid (:func:`table_grid`)."""
    from bench.checkpoints import is_finished, shipped_checkpoint
    from bench.grid import train_cell
    from bench.learn.find import training_dataset
    from bench.learn.paths import best_checkpoint, dataset_id

    def log(message: str) -> None:
        print(message, file=sys.stderr)

    # with run_missing, train_cell's find-or-train step says which training split it takes
    train_ds, train_split, test_split = training_dataset(ds, None, "test", (lambda _: None) if run_missing else log)
    dataset_arg = table["dataset"] if train_ds is ds else train_ds.name  # as `bench train --dataset` takes it
    cfg = train_config(recipe, table["matcher"], train_ds, train_split, test_split, workers)
    expected = best_checkpoint(cfg, dataset_id(train_ds))
    reused = is_finished(expected)
    best = expected if reused else shipped_checkpoint(expected)
    found_before = best is not None  # finished in the cache, or shipped
    seconds = 0.0
    if best is None and not run_missing:
        raise ConfigError(f"no finished checkpoint for the {recipe.name} column ({expected}); train it with "
                          f"`{train_command(recipe, table['matcher'], dataset_arg)}`, or run without --no-run")
    if run_missing:
        spec, cell = grid_cell
        t0 = time.monotonic()
        trained = Path(train_cell(spec, cell))
        seconds = 0.0 if found_before else time.monotonic() - t0
        if trained.resolve() != (best or expected).resolve():
            raise RuntimeError(f"training returned {trained}, not {best or expected} (bench.learn.paths.best_checkpoint)")
        best = trained
    return Trained(recipe, Path(best or expected), dataset_arg, train_split, seconds, found_before)


def table_grid(table: dict, columns: list[str | Recipe], workers: int | None, results: Path | None = None):
    """``(spec, cells)``: the table's ``columns`` as a ``bench grid`` of one dataset and one
    front end (:class:`bench.grid.GridSpec`), so a page's columns are trained and evaluated
    as a grid's cells are."""
    from bench.grid import Component, GridSpec

    transforms = [Component(c.name, tuple(sorted(c.transform_opt.items())), recipe=c) if isinstance(c, Recipe)
                  else Component(c) for c in columns]
    spec = GridSpec(matchers=[Component(table["matcher"])], transforms=transforms, datasets=[table["dataset"]],
                    out=str(results or ROOT / "results"), workers=workers)
    return spec, spec.cells()


def training_record(trained: Trained, matcher: str, label: str) -> str:
    """One line of the page on how the learned column ``label`` (its table column) was made."""
    from bench.checkpoints import checkpoint_meta

    r = trained.recipe
    meta = checkpoint_meta(trained.best)
    git = meta.get("git") or {}
    commit = (f"`{git['commit'][:12]}`{' (uncommitted changes)' if git.get('dirty') else ''}"
              if git.get("commit") else "not recorded (the checkpoint predates meta.git)")
    rows = trained.history()
    epochs = [row for row in rows if "seconds" in row]
    took = (f"{sum(row['seconds'] for row in epochs) / 60:.1f} min over {len(epochs)} epochs (history.json)"
            if epochs else "no time: no epoch was trained (the warm start, validated)" if r.epochs == 0
            else "not recorded (no history.json epochs)")
    objective = objectives.get(r.objective)
    if objective.shared_stage:
        took += f", besides {objective.shared_stage}"
    reused = sorted(row["epoch"] for row in epochs if row.get("teacher_weights") == "reused")
    if reused:
        took += (f"; the weights of epochs {', '.join(map(str, reused))} are the teacher's trajectory, trained for "
                 "another target (through a teacher the weights do not depend on the target): here they were "
                 "only validated")
    from bench.learn.config import PRESETS

    options = objective.options(TrainConfig(r.name, matcher, surrogate_conf=r.surrogate_opt, es_conf=r.es_opt))
    how = f"objective {r.objective}" + objective.recipe_note(matcher, options_text(options), r.lr)
    pairs = "cross-condition validation pairs" if r.select == "cross-condition" else "validation pairs"
    if r.teacher:
        how += (f" through teacher {r.teacher}" + (f" ({options_text(r.teacher_opt)})" if r.teacher_opt else "")
                + f", best epoch on {matcher}'s real inliers of the {pairs}")
    elif r.select == "cross-condition":
        how += f", best epoch on the real inliers of the {pairs}"
    if r.surrogate_opt:
        how += f", surrogate {options_text(r.surrogate_opt)}"
    if r.lr is not None and objective.default_lr is None:  # an objective with its own step describes it itself
        how += f", learning rate {r.lr:g} (the preset's is {PRESETS[r.preset]['lr']:g})"
    if r.epochs is not None:
        how += f", {r.epochs} epochs (the preset's are {PRESETS[r.preset]['epochs']})"
    opts = f", transform options {options_text(r.transform_opt)}" if r.transform_opt else ""
    epoch = meta.get("epoch")
    chosen = ("the warm start alone, epoch 0" if r.epochs == 0
              else "best epoch 0: the warm start, no epoch beat it on validation" if epoch == 0
              else f"best epoch {epoch if epoch is not None else 'not recorded'}")
    when = "reused: trained before this build" if trained.reused else f"trained in this build ({trained.seconds_now / 60:.1f} min)"
    return (f"- `{label}`: {r.name}{opts}, {how}, preset {r.preset}, seed {meta.get('seed', '?')}; trained on "
            f"`{trained.train_dataset}` split `{trained.train_split}` ({chosen}) at commit "
            f"{commit}; training took {took}; {when}.")


def ratios(runs: list[tuple[str, pd.DataFrame]], reference: dict[str, str], title: str) -> str:
    """Markdown table: the mean inliers of each column ``c`` of ``reference`` over those of
    ``reference[c]``, per (sequence, conditions), from the means of Table I
    (:func:`bench.report.table_one`)."""
    from bench.report import render, table_one

    means = table_one(runs)[0]
    ratio = pd.DataFrame({c: means[c] / means[ref].where(means[ref] > 0) for c, ref in reference.items()})
    cells = ratio.map(lambda v: "-" if pd.isna(v) else f"{v:.2f}x")
    return render(cells, cells.map(lambda _: False), "md", title)


def ratios_to_gray(runs: list[tuple[str, pd.DataFrame]]) -> str:
    """Each transform's mean inliers / Gray's (:func:`ratios`)."""
    return ratios(runs, {label: "gray" for label, _ in runs if label != "gray"},
                  "Mean inliers relative to Gray (same pairs, same matcher)")


#: The untrained pipelines a learned column must beat to earn its place: per row, the
#: better of these (those the table has) is the reference of "learned / best untrained".
UNTRAINED_BASELINES = ("clahe", "gray-lc")


def ratios_to_best_untrained(runs: list[tuple[str, pd.DataFrame]], learned: list[str]) -> str:
    """Markdown table: each ``learned`` column's mean inliers over the best of the
    :data:`UNTRAINED_BASELINES` on the same row (empty text when the table has none)."""
    from bench.report import render, table_one

    means = table_one(runs)[0]
    baselines = [b for b in UNTRAINED_BASELINES if b in means.columns]
    if not baselines or not learned:
        return ""
    best = means[baselines].max(axis=1)
    ratio = pd.DataFrame({c: means[c] / best.where(best > 0) for c in learned})
    cells = ratio.map(lambda v: "-" if pd.isna(v) else f"{v:.2f}x")
    reference = f"the better of {' and '.join(baselines)}" if len(baselines) > 1 else baselines[0]
    return render(cells, cells.map(lambda _: False), "md",
                  f"Learned / best untrained: each learned column's mean inliers over {reference} on the same row "
                  "(what learning adds to the best pipeline without it)")


#: The kinds of rows the summary matrix averages over (:func:`bench.datasets.condition_kind`).
SUMMARY_KINDS = ("cross", "night")


def summary_values(rows: pd.DataFrame) -> pd.DataFrame:
    """The summary matrix's numbers from the Table I rows of every section (``rows``:
    section, column, sequence, conditions, mean, pairs): per section, column and kind of
    row (:data:`SUMMARY_KINDS`), the ratio of the column's inliers to Gray's summed over the
    pairs of those rows (a ratio of means, so one row where Gray has 0 does not divide by
    zero; where Gray has none on all of them, ``inf`` if the column has some, else NaN).
    Columns: section, column, kind, ratio."""
    from bench.datasets import condition_kind

    rows = rows.assign(kind=rows["conditions"].map(condition_kind), total=rows["mean"] * rows["pairs"])
    rows = rows[rows["kind"].isin(SUMMARY_KINDS)]
    gray = rows[rows["column"] == "gray"].set_index(["section", "sequence", "conditions"])["total"]
    out = []
    for (section, column, kind), sub in rows.groupby(["section", "column", "kind"], sort=False):
        ref = gray.reindex(pd.MultiIndex.from_frame(sub[["section", "sequence", "conditions"]])).to_numpy()
        total = sub["total"].sum()
        ratio = total / ref.sum() if ref.sum() > 0 else float("inf") if total > 0 else float("nan")
        out.append({"section": section, "column": column, "kind": kind, "ratio": ratio})
    return pd.DataFrame(out, columns=["section", "column", "kind", "ratio"])


def summary_matrix(rows: pd.DataFrame, sections: list[str]) -> str:
    """The summary matrix as markdown: a row per transform column (Gray left out: 1 by
    definition), a column per section (``sections``, in order), each cell the
    :func:`summary_values` ratio on the cross-condition rows and on the night rows,
    ``cross / night`` (``-`` where a section has no such rows or no such column)."""
    values = summary_values(rows).set_index(["section", "column", "kind"])["ratio"]
    columns = [c for c in dict.fromkeys(rows["column"]) if c != "gray"]

    def cell(section: str, column: str) -> str:
        def text(v: float) -> str:
            return "-" if pd.isna(v) else "∞" if v == float("inf") else f"{v:.2f}"

        shown = [text(values[(section, column, k)]) if (section, column, k) in values.index else "-"
                 for k in SUMMARY_KINDS]
        return " / ".join(shown) if any(v != "-" for v in shown) else "-"

    lines = ["| Transform | " + " | ".join(sections) + " |", "|---|" + "---|" * len(sections)]
    lines += [f"| {column} | " + " | ".join(cell(s, column) for s in sections) + " |" for column in columns]
    return "\n".join(lines) + "\n"


SUMMARY_CAPTION = (
    "Inliers relative to Gray, by day across lightings / at night: for each front end and dataset (a "
    "column) and transform (a row), the transform's inliers over Gray's on the same pairs, summed over "
    "the cross-condition rows of its section (two lightings by day, e.g. morning-sunset) / over its night "
    "rows (a dark side: clone-night, RobotCar day-night, HPatches lit-dark); same-condition rows and "
    "distractors left out; `-`: no such rows or no such column; ∞: Gray has no inliers on those rows and the "
    "transform has some. Above 1 the transform helps. A row's name "
    "is the sections' column head: a learned row was trained for each front end as its section says.")
MARKED_CAPTION = " A marked row, (a), (b), ..., is the column its section marks so and explains."


def summary_caption(rows: pd.DataFrame) -> str:
    """:data:`SUMMARY_CAPTION`, and what a mark means where a row has one."""
    marked = rows["column"].astype(str).str.contains(r" \([a-z]\)$").any()
    return SUMMARY_CAPTION + (MARKED_CAPTION if marked else "")


def _start_key(recipe: Recipe) -> str:
    # everything but the rate and the epochs: what runs before the first step (the objective
    # and its data draw the random numbers the networks' initial weights come from)
    return repr(dataclasses.replace(recipe, lr=None, epochs=None))


def is_warm_start(column: str | Recipe) -> bool:
    """Whether a column is a recipe of ``epochs = 0``: its transform's warm start alone, untrained."""
    return isinstance(column, Recipe) and column.epochs == 0


def learned_labels(columns: list[str | Recipe], labels: list[str], learned_at: list[int]) -> list[str]:
    """The labels of the columns ``learned_at`` (those of learned transforms) that learned:
    a warm start (:func:`is_warm_start`) is left out."""
    return [labels[i] for i in learned_at if not is_warm_start(columns[i])]


def warm_starts(columns: list[str | Recipe]) -> dict[int, int]:
    """``{i: j}``: column ``j`` is the warm start of the learned column ``i``. A recipe of
    ``epochs = 0`` is its transform's warm start alone (epoch 0 of its training, validated),
    so it is the start of each trained recipe that differs from it only in ``lr`` and
    ``epochs``; :func:`check_warm_start` confirms it on their validation at epoch 0."""
    starts = {_start_key(c): j for j, c in enumerate(columns) if isinstance(c, Recipe) and is_warm_start(c)}
    return {i: starts[_start_key(c)] for i, c in enumerate(columns)
            if isinstance(c, Recipe) and not is_warm_start(c) and _start_key(c) in starts}


def check_warm_start(trained: Trained, start: Trained) -> None:
    """Refuse to divide by a warm start that is not ``trained``'s own: both runs validate
    their start as epoch 0 (``history.json``), and the same start gives the same counts."""
    def epoch0(t: Trained) -> dict:
        return next((row for row in t.history() if row.get("epoch") == 0), {})

    a, b = epoch0(trained), epoch0(start)
    if "val_cross_inliers" not in a or a.get("val_cross_inliers") != b.get("val_cross_inliers"):
        raise ConfigError(
            f"the epochs = 0 column ({start.best.parent}) is not the warm start of {trained.best.parent}: their "
            f"validation at epoch 0 differs ({b.get('val_cross_inliers')} vs {a.get('val_cross_inliers')}, "
            "history.json); give both recipes the same fields but lr and epochs, and train them with the same code")


@dataclass
class Section:
    """One table's part of the page: its markdown, the seconds spent training for it, and
    its numbers (``numbers``: :func:`bench.report.tables_csv` with the section's label, the
    short column heads of the page and each column's full label)."""

    label: str
    text: str
    training_seconds: float
    numbers: pd.DataFrame
    run_dirs: list[Path] = field(default_factory=list)
    learned_dirs: list[Path] = field(default_factory=list)


def section_label(table: dict) -> str:
    return str(table.get("label") or f"{table['matcher']} · {table['dataset']}")


def build_table(table: dict, results: Path, workers: int | None, run_missing: bool) -> Section:
    """The page's section for one table."""
    from bench.datasets import load_dataset
    from bench.evaluate import run_id
    from bench.grid import run_cell
    from bench.report import column_labels, headed, load_run, tables, tables_csv

    ds = load_dataset(table["dataset"])
    dirs: list[Path] = []
    learned_at: list[int] = []  # the columns of the learned transforms, in ``trained``'s order
    trained: list[Trained] = []
    commands: list[str] = []
    spec, cells = table_grid(table, table["columns"], workers, results)
    for column, cell in zip(table["columns"], cells):
        learned = (learned_column(column, table, ds, workers, run_missing, (spec, cell)) if isinstance(column, Recipe)
                   else None)
        name = column.name if isinstance(column, Recipe) else column
        opts = column.transform_opt if isinstance(column, Recipe) else {}
        weights = learned.best if learned else None
        if learned:
            trained.append(learned)
            commands.append(train_command(column, table["matcher"], learned.train_dataset))
        commands.append(run_command(table, name, opts, weights))
        if run_missing:
            with contextlib.redirect_stdout(io.StringIO()):  # each run's summary; the page is the report
                row = run_cell(spec, cell, progress=False, weights=str(weights) if weights else None)
            dirs.append(Path(row["run_dir"]))
        else:
            found = results / run_id(table["matcher"], name, ds, no_train=True, weights=str(weights) if weights else None,
                                     transform_conf=dict(opts))
            if not (found / "pairs.csv").is_file():
                raise ConfigError(f"no finished run folder {found} for {run_command(table, name, opts, weights)} (with "
                                  "this code and data); run without --no-run to create it")
            dirs.append(found)
        if learned:
            learned_at.append(len(dirs) - 1)
    loaded = [load_run(d) for d in dirs]
    configs = [c for _, c, _ in loaded]
    labels, notes = headed(configs)
    full = column_labels(configs)
    runs = [(label, pairs) for label, (_, _, pairs) in zip(labels, loaded)]
    commits, reused, total = [], 0, 0
    for d in dirs:
        prov = json.loads((d / "provenance.json").read_text())
        git = prov.get("git", {})
        commits.append(f"{git.get('commit', 'unknown')[:12]}{' (dirty)' if git.get('dirty') else ''}")
        reused += int(prov.get("pairs_reused", 0))
        total += int(prov.get("pairs_reused", 0)) + int(prov.get("pairs_evaluated", 0))
    cmd_table = "python -m bench table " + " ".join(shlex.quote(str(d.relative_to(results.parent)) if d.is_relative_to(results.parent) else str(d)) for d in dirs)
    label = section_label(table)
    parts = [f"## {table['heading']}\n"]
    if table.get("text"):
        parts.append(table["text"].strip() + "\n")
    parts.append(ratios_to_gray(runs))
    parts.append(ratios_to_best_untrained(runs, learned_labels(table["columns"], labels, learned_at)))
    parts.append(tables(runs, "md", metrics=table["metrics"]))
    if notes:
        parts.append(notes)
    started = warm_starts(table["columns"])
    learned_of = {column: t for t, column in zip(trained, learned_at)}
    for i, j in started.items():
        check_warm_start(learned_of[i], learned_of[j])
    if started:
        parts.append(ratios(runs, {labels[i]: labels[j] for i, j in started.items()},
                            "Mean inliers relative to the warm start (the column of the same transform and "
                            "options at epoch 0, `epochs = 0`): what training added"))
    if table.get("paper"):
        parts.append("The paper's figures for comparison (Clement et al., RA-L 2020):\n\n" + table["paper"].strip() + "\n")
    details = []
    if trained:
        details.append("How the learned columns were trained (the evaluation pairs and protocol are the other "
                       "columns'):\n\n" + "\n".join(training_record(t, table["matcher"], full[i])
                                                     for t, i in zip(trained, learned_at)) + "\n")
    # A run folder is keyed by its config, not by the code: pairs reused from an earlier
    # run were computed by whatever commit wrote them, so say how many there are.
    reuse = f"; {reused} of {total} pairs reused from earlier runs of the same configs" if reused else ""
    details.append("Produced by (runs at commit " + ", ".join(sorted(set(commits))) + reuse + "):\n\n```bash\n"
                   + "\n".join(commands) + "\n" + cmd_table + "\n```\n")
    summary = "How the columns were made: training records and commands" if trained else "Commands"
    parts.append(f"<details><summary>{summary}</summary>\n\n" + "\n".join(details) + "\n</details>\n")
    numbers = tables_csv(runs, metrics=table["metrics"])
    numbers.insert(0, "section", label)
    numbers["label"] = numbers["column"].map(dict(zip(labels, full)))
    return Section(label, "\n".join(p for p in parts if p), sum(t.seconds_now for t in trained), numbers, dirs,
                   [dirs[i] for i in learned_at])


def summary_rows(numbers: pd.DataFrame) -> pd.DataFrame:
    """The Table I means and pair counts of :attr:`Section.numbers` (one or many sections),
    as :func:`summary_values` takes them."""
    one = numbers[(numbers["table"] == "I") & numbers["figure"].isin(["mean", "pairs"])]
    wide = one.pivot_table(index=["section", "column", "sequence", "conditions"], columns="figure", values="value",
                           sort=False).reset_index()
    return wide.rename_axis(None, axis=1)


def readme_block(readme: str, name: str, body: str) -> str:
    """``readme`` with the generated block ``name`` replaced by ``body``."""
    import re

    pattern = re.compile(rf"(<!-- generated:{re.escape(name)}\b[^>]*-->\n)(.*?)(<!-- /generated:{re.escape(name)} -->)",
                         re.DOTALL)
    if not pattern.search(readme):
        raise ConfigError(f"README.md has no generated block {name!r}: add the lines "
                          f"`<!-- generated:{name} (bench/results_page.py; do not edit) -->` and "
                          f"`<!-- /generated:{name} -->` where it goes")
    return pattern.sub(lambda m: m.group(1) + body + m.group(3), readme, count=1)


def headline(numbers: pd.DataFrame, page: str) -> str:
    """The summary matrix for README.md from a page's numbers (its CSV, :attr:`Section.numbers`
    of every section): the matrix, its caption, and where it comes from."""
    rows = summary_rows(numbers)
    return (summary_matrix(rows, list(dict.fromkeys(numbers["section"]))) + "\n" + summary_caption(rows)
            + f" From [{page}]({page}), generated from run folders by its build; details per section there.\n")


def _shown(path: Path) -> str:
    path = Path(path).resolve()
    return path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else str(path)


def page_command(config_path: Path, output: Path) -> str:
    """The command that regenerates the page ``output`` from ``config_path``, as the page names it."""
    if Path(config_path).resolve() == DEFAULT_CONFIG and Path(output).resolve() == DEFAULT_OUTPUT:
        return "make results"
    return f"python -m bench.results_page --config {_shown(config_path)} --output {_shown(output)}"


def page_figures(sections: list[Section], folder: Path, page: Path) -> list[str]:
    """Draw the page's figures into ``folder`` (:mod:`bench.plot`): the summary figure of
    every section's runs, and the match pictures of the first section's Gray and first
    learned column on its default pairs; the markdown lines that show them on ``page``."""
    import os

    from bench.plot import draw

    written = draw([d for s in sections for d in s.run_dirs], folder, kinds=("summary",))
    first = sections[0]
    pictured = [first.run_dirs[0], *first.learned_dirs[:1]]
    written += draw(pictured, folder, kinds=("matches",))
    lines = []
    for path in written:
        if path.suffix == ".png":
            rel = Path(os.path.relpath(path, page.parent)).as_posix()
            kind = "Match picture" if path.name.startswith("matches") else "Summary figure"
            caption = path.with_suffix(".caption.md")
            more = f" ([caption]({Path(os.path.relpath(caption, page.parent)).as_posix()}))" if caption.is_file() else ""
            lines.append(f"![{kind}: {path.stem}]({rel}){more}")
    return lines


def build_page(config_path: Path, results: Path, workers: int | None, run_missing: bool,
               command: str = "make results", figures: Path | None = None,
               page: Path = DEFAULT_OUTPUT) -> tuple[str, list[Section]]:
    """The page of the tables of ``config_path`` (its ``title``, default "Results"), which
    says that ``command`` (:func:`page_command`) generated it, and its sections. The page
    opens with the summary matrix (:func:`summary_matrix`) of every section, and with
    ``figures`` (a folder) the figures of :func:`page_figures` drawn there."""
    t0 = time.monotonic()
    config = load_toml(config_path)
    unknown = set(config) - PAGE_FIELDS
    if unknown:
        raise ConfigError(f"{config_path}: unknown fields {sorted(unknown)}; allowed: {sorted(PAGE_FIELDS)}")
    tables = _tables(config, config_path)
    git = git_state()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    sections = [build_table(t, results, workers, run_missing) for t in tables]
    training = sum(s.training_seconds for s in sections)
    took = time.monotonic() - t0
    source = _shown(config_path)
    generator = f"`{command}`" + (" (python -m bench.results_page)" if command == "make results" else "")
    rows = summary_rows(pd.concat([s.numbers for s in sections]))
    head = [
        f"# {config.get('title', 'Results')}",
        "",
        (f"<!-- Generated by {generator} from {source} and the run "
         f"folders it lists. Do not edit by hand: edit {source} and regenerate. -->"),
        "",
        (f"Generated {started} at commit `{git['commit'][:12]}`{' (uncommitted changes)' if git.get('dirty') else ''} "
         f"on {platform.machine()} ({platform.python_implementation()} {platform.python_version()}) by "
         f"`{command}`."),
        "",
        (f"This page took {took / 60:.1f} min to generate, of which {training / 60:.1f} min training"
         + (" (--no-run: existing run folders and checkpoints read, nothing run)." if not run_missing else
            " (finished runs and checkpoints are reused, so a rebuild takes less than a first build).")),
        "",
        "## Summary",
        "",
        summary_matrix(rows, [s.label for s in sections]),
        summary_caption(rows) + " The numbers of every table are in the CSV beside this page.",
        "",
        "Sections: " + ", ".join(f"[{s.label}](#{_anchor(t['heading'])})" for s, t in zip(sections, tables)) + ".",
        "",
    ]
    if figures is not None:
        head += ["\n\n".join(page_figures(sections, figures, page)), ""]
    if config.get("intro"):
        head += ["## About these tables", "", config["intro"].strip(), ""]
    tail = [config["outro"].strip() + "\n"] if config.get("outro") else []
    body = [s.text for s in sections]
    return "\n".join(head) + "\n" + "\n".join(body) + ("\n" + "\n".join(tail) if tail else ""), sections


def _anchor(heading: str) -> str:
    """GitHub's anchor of a markdown heading."""
    import re

    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="tables to show (default docs/results.toml)")
    p.add_argument("--output", type=Path, default=DEFAULT_OUTPUT, help="page to write (default docs/results.md)")
    p.add_argument("--results", type=Path, default=ROOT / "results", help="run folders (default results/)")
    p.add_argument("--workers", type=int, default=None, help="worker processes per run (default: sized by the cores and the memory; 0: in this process)")
    p.add_argument("--no-run", action="store_true",
                   help="only read existing run folders (newest per column) and finished checkpoints; train nothing")
    p.add_argument("--no-figures", action="store_true",
                   help="leave out the figures (drawn into figures/<page name>/ beside the page)")
    p.add_argument("--readme", type=Path, default=ROOT / "README.md",
                   help="README whose generated block the config's readme_block names (default README.md)")


def main(argv: list[str] | argparse.Namespace | None = None) -> int:
    """``bench results`` (``argv`` its parsed options) or ``python -m bench.results_page``."""
    if isinstance(argv, argparse.Namespace):
        args = argv
    else:
        p = argparse.ArgumentParser(prog="python -m bench.results_page", description=__doc__.splitlines()[0])
        configure_parser(p)
        args = p.parse_args(argv)
    try:
        text, sections = build_page(args.config, args.results.resolve(), args.workers, not args.no_run,
                                    page_command(args.config, args.output),
                                    None if args.no_figures else args.output.parent / "figures" / args.output.stem,
                                    args.output)
        block = load_toml(args.config).get("readme_block")
        numbers = pd.concat([s.numbers for s in sections])
        readme = (readme_block(args.readme.read_text(), block, headline(numbers, _shown(args.output)))
                  if block else None)
    except (ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    atomic_write(args.output, text)
    atomic_write(args.output.with_suffix(".csv"), numbers.to_csv(index=False))
    if readme is not None:
        atomic_write(args.readme, readme)
    print(f"wrote {args.output} and {args.output.with_suffix('.csv')}" + (f", {args.readme}" if readme else ""),
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
