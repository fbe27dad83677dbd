"""``bench plot``: the paper's figures from run folders (or grid folders) alone.

Each dataset gets the figures that fit what it has. Routes (many frames per sequence
and condition pair):

* ``box-<dataset>-<matcher>``: inlier distributions per test sequence and condition
  pair, one box per transform (the paper's Fig. 4);
* ``route-<dataset>-<matcher>-<sequence>``: inliers along the route, one panel per
  condition pair, with the 10/20/30 thresholds and, under the curves, the stretches
  each transform drives on dead reckoning (what Table II summarises).

Pairs (one pair per sequence and condition pair: ``robotcar-pairs``, ``hpatches-pairs``):

* ``pairs-<dataset>-<matcher>``: one bar per pair and transform (verified inliers
  hatched where the pair has ground truth), the best transform of each true pair in
  bold; distractor pairs (two different places, :data:`bench.datasets.DISTRACTOR`)
  drawn apart on grey, their best count as the chance line (without distractors the
  inlier floor of the tables, :data:`bench.report.CHANCE_INLIERS`), and left out of the
  best and of the legend's means, one per sequence (Table I row).

Every dataset:

* ``outputs-<dataset>``: RGB and every transform's output for a map and a query image
  of sample pairs (the paper's Fig. 5);
* ``proxy-<dataset>-<matcher>-<transform>[-direct]``: proxy estimate vs actual inliers, copied
  from the training folder of the run's checkpoint (drawn there by ``bench train``);
* ``summary-<dataset>`` (``--figure summary``, over many runs): per front end a group of
  bars, one per transform, its inliers over Gray's on the same pairs (the ratio of the
  means, with a paired bootstrap 95% interval over pairs), the cross-condition rows (two
  lightings by day) and the night rows (a dark side: night, dark) in their own panels
  (:func:`bench.datasets.condition_kind`); beside them the longest
  distance on dead reckoning at night per transform (Table II's, at 10/20/30 inliers).
  With ``summary-<dataset>.caption.md``: the recipe of every transform, how the ratio
  and its interval are computed, the run ids and the values drawn;
* ``matches-<dataset>-<pair>`` (``--figure matches --pair PAIR_ID``, not drawn by
  default): the two gray images the matcher saw side by side (map left, query right),
  one row per run, its inliers in green and its outliers (matched, rejected by RANSAC)
  in vermillion; where the pair has ground truth, the inliers it does not verify dashed
  yellow. The matches are computed again from each run's ``config.toml``
  (:func:`rebuild_run`, through :func:`bench.evaluate.resolve` and the workers' own
  :func:`bench.pair_worker.transform_and_match`); a count that differs from the run's
  ``pairs.csv`` is a warning. Without ``--pair``: a same-condition pair and the pair
  with the fewest inliers (:func:`default_match_pairs`).

PNG (200 dpi) and PDF in one style (:func:`figure_style`, :func:`save_figure`, also
used for the proxy scatter ``bench train`` draws); sized for a paper column (3.5 in) or
the page width (7.16 in), 8 pt text. Each transform keeps its colour in every figure
(:func:`transform_colour`); legends and rows are named as the tables name columns
(:func:`bench.report.column_labels`). ``bench plot RUN`` writes into ``RUN/figures`` (a grid
folder: ``GRID/figures``; several runs: ``results/figures/runs-<hash>``), so one
run's figures never replace another's.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import sys
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from bench.config import ConfigError
from bench.datasets import condition_kind
from bench.figstyle import COLUMN_IN, PAGE_IN, figure_style, save_figure
from bench.images import ResizePolicy
from bench.learn import objectives
from bench.metrics import DEFAULT_THRESHOLDS
from bench.report import CHANCE_INLIERS

if TYPE_CHECKING:
    from bench.datasets import Dataset, Pair
    from bench.matching import MatchResult

#: At most this many Table I rows get their own mean in a pairs figure's legend.
LEGEND_ROW_MEANS = 4

#: Fixed colours of the built-in transforms (colour-blind-safe Okabe-Ito and Tol
#: hues); other names get a stable colour from their name's hash.
TRANSFORM_COLOURS = {
    "gray": "#666666", "clahe": "#882255", "equalize": "#999933",
    "sumlog-theory": "#56B4E9", "sumlog-fixed": "#88CCEE", "sumlog": "#0072B2", "sumlog-e": "#009E73",
    "mlp": "#E69F00", "mlp-e": "#D55E00", "gray-lc": "#F0E442",
}
_FALLBACK = ["#117733", "#AA4499", "#DDCC77", "#CC6677", "#44AA99", "#332288", "#661100", "#6699CC"]


def transform_colour(name: str, objective: str | None = None) -> str:
    """The colour of transform ``name`` (its registry name) in every figure; a transform
    trained with another objective than the implied one, the paper's proxy (``direct``), has its own."""
    mention = objectives.mention(objective)
    key = f"{name}[{mention}]" if mention else name
    if key in TRANSFORM_COLOURS:
        return TRANSFORM_COLOURS[key]
    return _FALLBACK[zlib.crc32(key.encode()) % len(_FALLBACK)]


@dataclass
class RunInfo:
    """One run folder, as the figures need it."""

    run_dir: Path
    config: dict
    pairs: pd.DataFrame
    label: str  # column name: bench.report.column_labels among the runs of its figure
    name: str | None = None  # a grid's label of the transform (cells.csv), else None: its registry name

    @property
    def dataset(self) -> str:
        return self.config["dataset"]["name"]

    @property
    def matcher(self) -> str:
        return self.config["matcher"]["name"]

    @property
    def transform(self) -> str:
        return self.config["transform"]["name"]

    @property
    def colour(self) -> str:
        """:func:`transform_colour` of this run's transform and training objective (the
        same for every front end it was trained for or is evaluated with, and every seed)."""
        weights = self.config["transform"].get("weights")
        return transform_colour(self.transform, weights.get("objective") if isinstance(weights, dict) else None)

    @property
    def checkpoint(self) -> Path | None:
        w = self.config["transform"].get("weights")
        return Path(w["path"]) if isinstance(w, dict) and w.get("path") else None


def load_runs(paths: list[str | Path]) -> list[RunInfo]:
    """Run folders from run folders and grid folders (``cells.csv``), in the order given.
    Labels are :func:`bench.report.column_labels` of the runs of each figure (one dataset
    and front end), with a grid's own transform labels."""
    from bench.report import column_labels, load_grid, load_run

    dirs: list[tuple[Path, str | None]] = []
    for p in map(Path, paths):
        if (p / "cells.csv").is_file():
            cells = load_grid(p)
            dirs += [(Path(d), str(t)) for d, t in zip(cells["run_dir"], cells["transform"])]
        else:
            dirs.append((p, None))
    runs, names = [], []
    for d, name in dirs:
        label, config, pairs = load_run(d)
        runs.append(RunInfo(d, config, pairs, label, name))
        names.append(name)
    figures: dict[tuple[str, str], list[int]] = {}
    for i, r in enumerate(runs):
        figures.setdefault((r.dataset, r.matcher), []).append(i)
    for idx in figures.values():
        for i, label in zip(idx, column_labels([runs[i].config for i in idx], [names[i] for i in idx])):
            runs[i].label = label
    return runs


def _groups(runs: list[RunInfo]) -> dict[tuple[str, str], list[RunInfo]]:
    out: dict[tuple[str, str], list[RunInfo]] = {}
    for r in runs:
        out.setdefault((r.dataset, r.matcher), []).append(r)
    return out


def is_route_run(run: RunInfo) -> bool:
    """Whether a run's dataset is routes (frames along a traversal: box and route
    plots) rather than pairs (a bar per pair): its kind's class, through the registry,
    or where that kind's plugin is not loaded here, whether any sequence and condition
    pair has more than one pair."""
    from bench import registry
    from bench.datasets import RoutesDataset

    kind = str(run.config["dataset"].get("kind", ""))
    cls = registry.try_get("dataset", kind)[0] if kind in registry.names("dataset") else None
    if isinstance(cls, type):
        return issubclass(cls, RoutesDataset)
    return bool(len(run.pairs) and run.pairs.groupby(["sequence", "conditions"]).size().max() > 1)


def _safe(s: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in str(s))


def _legend(fig, runs: list[RunInfo], title: str, ncol: int | None = None) -> None:
    """One legend above the panels (the figure uses constrained layout)."""
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=r.colour, edgecolor="black", linewidth=0.5, label=r.label) for r in runs]
    fig.legend(handles=handles, loc="outside upper center", ncol=ncol or min(len(runs), 5), frameon=False,
               handlelength=1.2, columnspacing=1.0, title=title, title_fontsize=7)


# ----------------------------------------------------------------------------- a run rebuilt from its folder


def rebuild_run(run: RunInfo, pair_ids: Sequence[str] = ()) -> tuple[Dataset, list[Pair], dict, list[str]]:
    """``(dataset, pairs, worker job, notes)`` of a run folder, from its ``config.toml``
    through :func:`bench.evaluate.resolve`, the call ``bench run`` makes: the same
    matcher and options, transform and options or checkpoint, dataset spec and split,
    resize policy, plugins and seed, never training. The images are read from the
    dataset root the run recorded where it still exists (``$BENCH_CACHE`` may point
    elsewhere now). A run of one condition pair outside the spec's protocol
    (``--map-condition``) is listed with it when ``pair_ids`` are not among the
    protocol's pairs. ``notes``: a line for each plugin whose code is not the run's
    (:func:`bench.identity.code_identity`): its counts may then differ."""
    from bench.datasets import load_dataset
    from bench.evaluate import resolve

    cfg = run.config
    resize = ResizePolicy.from_record(cfg["dataset"]["resize"])
    spec = cfg["dataset"]["spec"]
    if not Path(str(spec)).is_file() and cfg["dataset"].get("name"):
        # made in another checkout (run folders move between them): the spec of that name
        # here; a pair it no longer lists is an error below, a count it changed a warning
        spec = cfg["dataset"]["name"]
    ds = load_dataset(spec, resize=resize)
    recorded = Path(str(cfg["dataset"].get("root", "")))
    if cfg["dataset"].get("root") and recorded.is_dir() and recorded.resolve() != ds.root.resolve():
        ds.root = recorded  # the data the run read (root is a cached property of the spec's text)
    protocol = cfg.get("protocol") or {}
    weights = run.checkpoint
    kwargs: dict[str, Any] = {
        "split": str(cfg.get("split", "test")), "query_offset": protocol.get("query_offset"),
        "matcher_conf": dict(cfg["matcher"].get("conf") or {}), "transform_conf": dict(cfg["transform"].get("conf") or {}),
        "weights": str(weights) if weights else None, "seed": int(cfg.get("seed", 0)), "resize": resize,
        "plugins": tuple(cfg.get("plugins", [])), "no_train": True}
    config, ds, pairs, job = resolve(run.matcher, run.transform, ds, **kwargs)
    listed = {p.pair_id for p in pairs}
    one = protocol.get("condition_pairs") or []
    if any(p not in listed for p in pair_ids) and len(one) == 1 and str(one[0]).count("-") == 1:
        map_condition, query_condition = str(one[0]).split("-")
        config, ds, pairs, job = resolve(run.matcher, run.transform, ds, map_condition=map_condition,
                                         query_condition=query_condition, **kwargs)
    notes = []
    for kind in ("matcher", "transform"):
        was, now = cfg[kind].get("code"), config[kind].get("code")
        if was and now and was != now:
            notes.append(f"the {kind} {cfg[kind]['name']!r} runs other code than the run did "
                         f"({was.get('code_sha1', was)} then, {now.get('code_sha1', now)} now)")
    return ds, pairs, job, notes


# ----------------------------------------------------------------------------- match pictures

#: Colours of a match picture (Okabe-Ito): inliers green, inliers the ground truth does
#: not confirm yellow (dashed), outliers (matched, rejected by RANSAC) vermillion.
MATCH_COLOURS = {"inlier": "#009E73", "unverified": "#F0E442", "outlier": "#D55E00"}


@dataclass
class PairMatches:
    """One pair of a run matched again from its config (:func:`recompute_matches`)."""

    run: RunInfo
    pair: Pair
    gray1: np.ndarray  # (H, W) uint8: the map image as the matcher saw it
    gray2: np.ndarray  # the query image
    result: MatchResult
    verified: np.ndarray | None  # (inliers,) bool in inlier order: within the ground truth's threshold
    gt_threshold: float | None  # pixels, where the pair has ground truth
    recorded: dict[str, float]  # the run's pairs.csv counts of the pair: inliers, verified_inliers

    @property
    def inliers(self) -> int:
        return self.result.num_inliers

    @property
    def num_verified(self) -> int | None:
        return None if self.verified is None else int(self.verified.sum())

    def disagreements(self) -> list[str]:
        """A line for each count that differs from the run's ``pairs.csv``."""
        out = []
        for what, now in (("inliers", self.inliers), ("verified_inliers", self.num_verified)):
            was = self.recorded.get(what)
            if now is not None and was is not None and now != was:
                out.append(f"{what}: {now} recomputed, {was:g} in the run's pairs.csv")
        return out


def recompute_matches(run: RunInfo, pair_ids: Sequence[str], log: Callable[[str], None] | None = None,
                      ) -> list[PairMatches]:
    """The pairs ``pair_ids`` of ``run`` matched again as the run matched them
    (:func:`rebuild_run`, then :func:`bench.pair_worker.transform_and_match`, the code of
    ``bench run``'s workers), their inliers checked against the ground truth
    (:func:`bench.metrics.ground_truth_errors`, which the run's ``verified_inliers``
    counts). A count that differs from the run's ``pairs.csv`` is a warning through
    ``log`` (default: standard error), with the reason when a plugin's code changed."""
    from bench.metrics import ground_truth_errors
    from bench.pair_worker import init_worker, load_image, transform_and_match

    say = log or (lambda line: print(line, file=sys.stderr))
    ds, pairs, job, notes = rebuild_run(run, pair_ids)
    listed = {p.pair_id: p for p in pairs}
    missing = [p for p in pair_ids if p not in listed]
    if missing:
        raise ConfigError(f"{run.run_dir}: pair(s) {', '.join(missing)} are not among the {len(pairs)} pairs its "
                          "config.toml lists now (the dataset's spec changed since the run?)")
    chosen = [listed[p] for p in pair_ids]
    ds.prepare(chosen)
    init_worker(job)
    table = run.pairs.assign(pair_id=run.pairs["pair_id"].astype(str)).drop_duplicates("pair_id").set_index("pair_id")
    out = []
    for pair in chosen:
        img1, native1 = load_image(pair.image1)
        img2, native2 = load_image(pair.image2)
        gray1, gray2, result = transform_and_match(img1, img2)
        verified = threshold = None
        if pair.gt:
            pts1, pts2 = result.inlier_points()
            err, threshold = ground_truth_errors(pair.gt, pts1, pts2, native1, img1.shape[:2], native2, img2.shape[:2])
            verified = err <= threshold
        row = table.loc[pair.pair_id] if pair.pair_id in table.index else pd.Series(dtype=float)
        recorded = {k: float(row[k]) for k in ("inliers", "verified_inliers") if k in row and pd.notna(row[k])}
        m = PairMatches(run, pair, gray1, gray2, result, verified, threshold, recorded)
        differs = m.disagreements()
        if differs:
            say(f"[plot] warning: {run.run_dir.name}, pair {pair.pair_id}: " + "; ".join(differs)
                + (f" ({'; '.join(notes)})" if notes else
                   " (the same code and config: the matcher is not deterministic here, or the data changed)"))
        out.append(m)
    return out


def default_match_pairs(runs: list[RunInfo]) -> list[str]:
    """The pairs a match picture shows without ``--pair``: a same-condition pair that is
    not night (``day-day``, ``clone-clone``) of median inliers, and the true pair with
    the fewest inliers; counts are means over ``runs``, on the pairs every run has, ties
    go to the first in ``pairs.csv``. Without a same-condition pair, the true pair with
    the most inliers stands in for it. Distractors never."""
    from bench.datasets import is_distractor

    tables = [r.pairs.assign(pair_id=r.pairs["pair_id"].astype(str)) for r in runs]
    both = pd.concat([t[["pair_id", "conditions", "inliers"]] for t in tables])
    stats = both.groupby("pair_id", sort=False).agg(conditions=("conditions", "first"), inliers=("inliers", "mean"),
                                                     runs=("inliers", "count"))
    stats = stats[(stats["runs"] == len(runs)) & ~stats["conditions"].map(is_distractor).astype(bool)]
    if stats.empty:
        return []
    stats = stats.assign(order=np.arange(len(stats)))
    ranked = stats.sort_values(["inliers", "order"], kind="stable")
    same = ranked[ranked["conditions"].map(lambda c: condition_kind(c) == "same" and "-" in str(c)
                                              and "night" not in str(c).lower())]
    if len(same):
        easy = str(same.index[(len(same) - 1) // 2])
    else:
        easy = str(stats.sort_values(["inliers", "order"], ascending=[False, True], kind="stable").index[0])
    hard = next((str(p) for p in ranked.index if str(p) != easy), None)
    return [easy] + ([hard] if hard else [])


def _gt_text(pair: Pair, threshold: float) -> str:
    """What verified an inlier of ``pair`` (:func:`bench.metrics.ground_truth_errors`), for a legend."""
    kind = (pair.gt or {}).get("type")
    how = {"pose": "Sampson distance to the true geometry", "homography": "transfer error under the true homography",
           "identity": "transfer error", "correspondences": "epipolar distance (clicked points)"}.get(str(kind), "error")
    return f"{how} <= {threshold:g} px"


def _draw_matches(ax, m: PairMatches) -> None:
    from matplotlib.collections import LineCollection

    r = m.result
    w1 = m.gray1.shape[1]
    ax.imshow(np.hstack([m.gray1, m.gray2]), cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    ax.axvline(w1 - 0.5, color="white", linewidth=0.8)
    segments = np.stack([r.keypoints1[r.matches[:, 0]], r.keypoints2[r.matches[:, 1]] + [w1, 0]], axis=1) \
        if len(r.matches) else np.zeros((0, 2, 2))
    inl = np.asarray(r.inlier_mask, bool)
    # (name, which matches, line style, width, opacity), drawn in this order: outliers under
    # the inliers (each kind as much of the picture as it has matches), the unverified on top.
    if m.verified is None:
        kinds = [("outlier", ~inl, "solid", 0.3, 0.8), ("inlier", inl, "solid", 0.3, 0.7)]
    else:
        verified = np.zeros(len(inl), bool)
        verified[np.flatnonzero(inl)[m.verified]] = True
        kinds = [("outlier", ~inl, "solid", 0.3, 0.8), ("inlier", verified, "solid", 0.3, 0.7),
                 ("unverified", inl & ~verified, (0, (2, 1.5)), 0.6, 1.0)]
    for name, mask, style, width, alpha in kinds:
        if mask.any():
            ax.add_collection(LineCollection(segments[mask], colors=MATCH_COLOURS[name], linestyles=style,
                                             linewidths=width, alpha=alpha))
    ax.set_xlim(-0.5, m.gray1.shape[1] + m.gray2.shape[1] - 0.5)
    ax.set_ylim(m.gray1.shape[0] - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    for s in ax.spines.values():
        s.set_visible(False)
    text = f"{m.run.label} ({m.run.matcher}): {m.inliers} inliers of {r.num_matches} matches"
    if m.num_verified is not None:
        text += f", {m.num_verified} verified"
    if m.disagreements():
        text += f" (run: {m.recorded.get('inliers', float('nan')):g} inliers)"
    ax.set_title(text, fontsize=7, pad=2, loc="left")


def match_figure(dataset: str, rows: list[PairMatches]):
    """The picture of one pair: a row per run, the map image (left) beside the query
    image (right) as its matcher saw them, with its matches drawn across."""
    from matplotlib.lines import Line2D

    plt = figure_style()
    pair = rows[0].pair
    width = PAGE_IN
    heights = [width * m.gray1.shape[0] / (m.gray1.shape[1] + m.gray2.shape[1]) for m in rows]
    title_in, legend_in = 0.17, 0.42
    fig_h = legend_in + sum(h + title_in for h in heights)
    fig = plt.figure(figsize=(width, fig_h))
    y = fig_h - legend_in
    for m, h in zip(rows, heights):
        y -= title_in + h
        _draw_matches(fig.add_axes((0.0, y / fig_h, 1.0, h / fig_h)), m)
    with_gt = [m for m in rows if m.verified is not None]
    inlier = "inlier (kept by RANSAC)"
    if with_gt:
        inlier = f"inlier, verified: {_gt_text(pair, with_gt[0].gt_threshold or 0)}"
    handles = [Line2D([], [], color=MATCH_COLOURS["inlier"], linewidth=1.0, label=inlier)]
    if with_gt:
        handles.append(Line2D([], [], color=MATCH_COLOURS["unverified"], linewidth=1.0, linestyle=(0, (2, 1.5)),
                              label="inlier, not verified"))
    handles.append(Line2D([], [], color=MATCH_COLOURS["outlier"], linewidth=1.0, label="outlier (rejected by RANSAC)"))
    if pair.map_condition and pair.query_condition:
        sides = f"map: {pair.map_condition} (left), query: {pair.query_condition} (right)"
    else:
        sides = f"{pair.conditions}: map (left), query (right)"
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 1.0), ncol=len(handles), frameon=False,
               handlelength=1.6, columnspacing=1.2, title=f"pair {pair.pair_id} ({dataset}); {sides}", title_fontsize=7)
    return fig


def match_pictures(runs: list[RunInfo], out: Path, pairs: Sequence[str] | None = None) -> list[Path]:
    """``matches-<dataset>-<pair>``: each chosen pair matched again from each run's config
    (:func:`recompute_matches`), a row per run (:func:`match_figure`). ``pairs``: pair
    ids (``--pair``); default :func:`default_match_pairs` of each dataset's runs."""
    plt = figure_style()
    asked = [str(p) for p in pairs or []]
    known = {str(p) for r in runs for p in r.pairs["pair_id"]}
    unknown = [p for p in asked if p not in known]
    if unknown:
        sample = ", ".join(sorted(known)[:3])
        raise ConfigError(f"--pair {', '.join(unknown)}: no such pair in the runs given; their pairs.csv list "
                          f"pair_id values such as {sample}")
    by_dataset: dict[str, list[RunInfo]] = {}
    for r in runs:
        by_dataset.setdefault(r.dataset, []).append(r)
    written = []
    for dataset, group in by_dataset.items():
        wanted = [p for p in asked if any(p in set(r.pairs["pair_id"].astype(str)) for r in group)] if asked \
            else default_match_pairs(group)
        drawn: dict[str, list[PairMatches]] = {p: [] for p in wanted}
        for r in group:
            own = set(r.pairs["pair_id"].astype(str))
            ids = [p for p in wanted if p in own]
            if not ids:
                continue
            try:
                for m in recompute_matches(r, ids):
                    drawn[m.pair.pair_id].append(m)
            except (ConfigError, OSError, ImportError, RuntimeError, ValueError) as exc:
                print(f"[plot] matches-{dataset}: {r.run_dir.name} left out, its pairs cannot be matched again "
                      f"here ({exc})", file=sys.stderr)
        for pid, rows in drawn.items():
            if rows:
                fig = match_figure(dataset, rows)
                written += save_figure(fig, out, f"matches-{_safe(dataset)}-{_safe(pid)}")
                plt.close(fig)
    return written


# ----------------------------------------------------------------------------- box plots


def box_plots(runs: list[RunInfo], out: Path) -> list[Path]:
    """Inlier distributions per sequence (rows) and condition pair (x), a box per
    transform; routes only (a pairs dataset has one pair per box: :func:`pair_bars`)."""
    plt = figure_style()
    written = []
    for (dataset, matcher), group in _groups([r for r in runs if is_route_run(r)]).items():
        seqs = list(dict.fromkeys(s for r in group for s in r.pairs["sequence"].astype(str)))
        conds = list(dict.fromkeys(c for r in group for c in r.pairs["conditions"].astype(str)))
        width = COLUMN_IN if len(conds) * len(group) <= 12 else PAGE_IN
        fig, axes = plt.subplots(len(seqs), 1, figsize=(width, 0.6 + 1.5 * len(seqs)), squeeze=False, sharex=True,
                                 layout="constrained")
        step = 0.8 / len(group)
        for ax, seq in zip(axes[:, 0], seqs):
            for k, r in enumerate(group):
                sub = r.pairs[r.pairs["sequence"].astype(str) == seq]
                data = [sub.loc[sub["conditions"].astype(str) == c, "inliers"].to_numpy(float) for c in conds]
                pos = np.arange(len(conds)) - 0.4 + step * (k + 0.5)
                keep = [i for i, d in enumerate(data) if len(d)]
                if not keep:
                    continue
                bp = ax.boxplot([data[i] for i in keep], positions=pos[keep], widths=step * 0.85, patch_artist=True,
                                showfliers=True, flierprops={"markersize": 1.5, "alpha": 0.5},
                                medianprops={"color": "black", "linewidth": 0.8},
                                boxprops={"linewidth": 0.5}, whiskerprops={"linewidth": 0.5}, capprops={"linewidth": 0.5})
                for patch in bp["boxes"]:
                    patch.set_facecolor(r.colour)
            ax.set_title(f"{seq}", loc="left", pad=2)
            ax.set_ylabel("inliers")
            ax.set_ylim(bottom=0)
            ax.grid(axis="y", linewidth=0.3, alpha=0.6)
        axes[-1, 0].set_xticks(np.arange(len(conds)))
        axes[-1, 0].set_xticklabels([c.replace("-", "\n") if len(conds) > 3 else c for c in conds])
        axes[-1, 0].set_xlabel("map / query condition")
        _legend(fig, group, f"inliers per condition pair: {dataset}, {matcher}")
        written += save_figure(fig, out, f"box-{_safe(dataset)}-{_safe(matcher)}")
        plt.close(fig)
    return written


# ----------------------------------------------------------------------------- pairs


def pair_bars(runs: list[RunInfo], out: Path, floor: float = CHANCE_INLIERS) -> list[Path]:
    """Inliers of every pair, a bar per transform: pairs datasets only.

    True pairs on top, the best transform of each in bold; distractors (two different
    places) below on grey, never bold, their best count drawn across the true pairs as
    the chance line (without distractors: the ``floor`` of Table I,
    :data:`bench.report.CHANCE_INLIERS`). Verified inliers (ground truth) are the hatched
    part of a bar. The legend gives each transform's mean per Table I row (sequence and
    condition pair: HPatches' lit-dark and viewpoint sequences apart) over its true
    pairs, where a row has more than one pair and there are at most
    :data:`LEGEND_ROW_MEANS` rows; else no mean (a one-pair row's mean is its bar).
    """
    from matplotlib.patches import Patch

    from bench.datasets import is_distractor

    plt = figure_style()
    written = []
    for (dataset, matcher), group in _groups([r for r in runs if not is_route_run(r)]).items():
        ids = list(dict.fromkeys(str(p) for r in group for p in r.pairs["pair_id"]))
        conditions = {str(p): str(c) for r in group for p, c in zip(r.pairs["pair_id"], r.pairs["conditions"])}
        true = [i for i in ids if not is_distractor(conditions[i])]
        wrong = [i for i in ids if is_distractor(conditions[i])]
        values = {r.label: r.pairs.assign(pair_id=r.pairs["pair_id"].astype(str)).set_index("pair_id") for r in group}
        n = len(group)
        slot = 0.16 * n + 0.12  # inches per pair
        gap = 0.8 if wrong else 0.0  # between the true pairs and the distractors, in slots
        fig, ax = plt.subplots(figsize=(COLUMN_IN, 0.9 + slot * (len(ids) + gap)), layout="constrained")
        y_of = {p: k for k, p in enumerate(true)} | {p: len(true) + gap + k for k, p in enumerate(wrong)}
        bar = 0.8 / n
        top = 1.0
        for k, r in enumerate(group):
            table = values[r.label]
            colour = r.colour
            for pid in ids:
                if pid not in table.index:
                    continue
                row = table.loc[pid]
                y = y_of[pid] - 0.4 + bar * (k + 0.5)
                inl = float(row["inliers"]) if pd.notna(row["inliers"]) else 0.0
                top = max(top, inl)
                ax.barh(y, inl, height=bar * 0.9, color=colour, edgecolor="black", linewidth=0.4,
                        alpha=0.55 if pid in wrong else 1.0)
                if "verified_inliers" in table and pd.notna(row.get("verified_inliers")):
                    ax.barh(y, float(row["verified_inliers"]), height=bar * 0.9, color="none", edgecolor="black",
                            linewidth=0, hatch="/////")
                best = pid in true and inl > 0 and inl >= max(
                    float(values[o.label].loc[pid, "inliers"]) for o in group if pid in values[o.label].index)
                ax.text(inl, y, f" {inl:g}", va="center", ha="left", fontsize=6, fontweight="bold" if best else "normal")
        chance_counts = [float(values[r.label].loc[p, "inliers"]) for r in group for p in wrong
                         if p in values[r.label].index and pd.notna(values[r.label].loc[p, "inliers"])]
        chance, chance_label = (max(chance_counts), "best distractor") if chance_counts else (floor, "inlier floor")
        if true:
            ax.plot([chance, chance], [-0.5, len(true) - 0.5], color="0.3", linestyle=(0, (2, 2)), linewidth=0.7)
            ax.text(chance, -0.55, f"{chance_label}: {chance:g}", fontsize=6, ha="center", va="bottom", color="0.3")
        if wrong:
            ax.axhspan(len(true) + gap - 0.5, len(ids) + gap - 0.5, color="0.92", zorder=0, linewidth=0)
            ax.text(0, len(true) - 0.5 + gap / 2, " distractors below: a wrong place (chance level)", fontsize=6,
                    ha="left", va="center", color="0.3", style="italic")
        show_cond = len({conditions[p] for p in true}) > 1
        ax.set_yticks([y_of[p] for p in ids])
        ax.set_yticklabels([f"{p} ({conditions[p]})" if show_cond and p in true else p for p in ids])
        ax.set_ylim(len(ids) + gap - 0.5, -0.9)
        ax.set_xlim(0, top * 1.2)
        ax.set_xlabel("inliers" + (" (hatched: verified by ground truth)" if any(
            "verified_inliers" in t for t in values.values()) else ""))
        ax.grid(axis="x", linewidth=0.3, alpha=0.5)
        sequences = {str(p): str(q) for r in group for p, q in zip(r.pairs["pair_id"], r.pairs["sequence"])}
        rows: dict[tuple[str, str], list[str]] = {}
        for p in true:
            rows.setdefault((sequences[p], conditions[p]), []).append(p)
        by_row = max((len(v) for v in rows.values()), default=0) > 1 and len(rows) <= LEGEND_ROW_MEANS
        shared = len({seq for seq, _ in rows}) < len(rows)  # a sequence in two rows: name its condition pair too
        handles = []
        for r in group:
            own = values[r.label]
            text = r.label
            if by_row:
                means = [own.loc[[p for p in members if p in own.index], "inliers"].astype(float).mean()
                         for members in rows.values()]
                text += ": mean " + ", ".join(f"{seq}{'/' + cond if shared else ''} {m:.1f}"
                                             for (seq, cond), m in zip(rows, means))
            handles.append(Patch(facecolor=r.colour, edgecolor="black", linewidth=0.5, label=text))
        conds = sorted({conditions[p] for p in true})
        title = f"inliers per pair: {dataset}, {matcher}"
        if by_row:
            title += f"; mean per sequence over its true pairs ({len(true)} in all)"
        fig.legend(handles=handles, loc="outside upper center", ncol=1 if by_row else min(n, 3), frameon=False,
                   handlelength=1.2, title=title + (f" ({', '.join(conds)})" if len(conds) == 1 else ""),
                   title_fontsize=7)
        written += save_figure(fig, out, f"pairs-{_safe(dataset)}-{_safe(matcher)}")
        plt.close(fig)
    return written


# ----------------------------------------------------------------------------- routes


def _along(sub: pd.DataFrame) -> tuple[np.ndarray, str]:
    """Distance along the route (m) of each query frame, or the frame index without positions."""
    if "qx" in sub and sub["qx"].notna().all():
        pos = sub[["qx", "qy", "qz"]].to_numpy(float)
        return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))]), "distance along route (m)"
    return sub["query_index"].to_numpy(float), "query frame"


def _stretches(ok: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` index ranges of consecutive False values."""
    out, start = [], None
    for i, v in enumerate(ok):
        if not v and start is None:
            start = i
        if v and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(ok)))
    return out


def route_plots(runs: list[RunInfo], out: Path, thresholds=DEFAULT_THRESHOLDS) -> list[Path]:
    """Inliers along each test route, a panel per condition pair, dead-reckoning
    stretches below; routes only (pairs have no route to drive along)."""
    plt = figure_style()
    written = []
    shades = np.linspace(0.25, 0.9, len(thresholds))  # darker bar: failing a lower threshold
    for (dataset, matcher), group in _groups([r for r in runs if is_route_run(r)]).items():
        have = [r for r in group if (r.pairs["query_index"] >= 0).any()]
        if not have:
            continue
        seqs = list(dict.fromkeys(s for r in have for s in r.pairs["sequence"].astype(str)))
        for seq in seqs:
            conds = list(dict.fromkeys(c for r in have for c in r.pairs.loc[r.pairs["sequence"].astype(str) == seq, "conditions"].astype(str)))
            ncol = 1 if len(conds) == 1 else 2
            nrow = -(-len(conds) // ncol)
            fig, axes = plt.subplots(nrow, ncol, figsize=(COLUMN_IN if ncol == 1 else PAGE_IN, 0.7 + 1.4 * nrow),
                                     squeeze=False, sharey=True, layout="constrained")
            ymax = max(1.0, max(float(r.pairs["inliers"].max()) for r in have))
            # Linear up to the highest threshold, logarithmic above: the thresholds stay
            # apart however many inliers the easy pairs have. Bars share the band below 0.
            lin = float(max(thresholds))
            bar_h = 0.6 * lin / (len(have) + 0.5) / 1.3
            for ax, cond in zip(axes.ravel(), conds):
                for k, r in enumerate(have):
                    sub = r.pairs[(r.pairs["sequence"].astype(str) == seq) & (r.pairs["conditions"].astype(str) == cond)]
                    sub = sub.sort_values("query_index")
                    if sub.empty:
                        continue
                    x, xlabel = _along(sub)
                    y = sub["inliers"].to_numpy(float)
                    colour = r.colour
                    ax.plot(x, y, color=colour, linewidth=0.9, marker="." if len(x) < 40 else None, markersize=3)
                    y0 = -(k + 1) * bar_h * 1.3
                    # one bar per transform under the axis: where it is on dead reckoning
                    for t, alpha in zip(sorted(thresholds, reverse=True), shades):
                        for a, b in _stretches(y >= t):
                            left = x[a - 1] if a > 0 else x[a]  # measured from the last frame that localised
                            right = x[b - 1] if b - 1 > a - 1 else x[a]
                            ax.add_patch(plt.Rectangle((left, y0), max(right - left, 0.004 * (x.max() - x.min() + 1)),
                                                       bar_h, facecolor=colour, alpha=float(alpha), linewidth=0))
                for t in thresholds:
                    ax.axhline(t, color="0.4", linestyle=(0, (3, 2)), linewidth=0.5)
                ax.set_yscale("symlog", linthresh=lin, linscale=1.5)
                ax.set_ylim(-(len(have) + 0.5) * bar_h * 1.3, max(ymax * 1.3, lin * 1.5))
                ax.set_yticks([t for t in (0, *thresholds, 100, 300, 1000, 3000, 10000) if t <= ymax * 1.3 or t <= lin])
                ax.set_yticklabels([str(t) for t in ax.get_yticks().astype(int)])
                ax.yaxis.set_minor_locator(plt.NullLocator())
                ax.set_title(cond, loc="left", pad=2)
                ax.set_xlabel(xlabel)
                ax.grid(axis="y", linewidth=0.3, alpha=0.4)
            for ax in axes[:, 0]:
                ax.set_ylabel("inliers")
            for ax in axes.ravel()[len(conds):]:
                ax.set_visible(False)
            _legend(fig, have,
                    f"inliers along {seq} ({dataset}, {matcher}); dashed: {'/'.join(map(str, thresholds))} inliers; "
                    "bars: dead reckoning below them (darker = lower)")
            written += save_figure(fig, out, f"route-{_safe(dataset)}-{_safe(matcher)}-{_safe(seq)}")
            plt.close(fig)
    return written


# ----------------------------------------------------------------------------- outputs


def _sample_pairs(runs: list[RunInfo], n: int) -> list[str]:
    """Pair ids to show: the first pair of the ``n`` condition pairs with the fewest
    inliers on average over the runs (appearance change is what the figure is about).
    Distractors are left out: two different places show no appearance change."""
    from bench.datasets import is_distractor

    both = pd.concat([r.pairs[["pair_id", "conditions", "inliers"]] for r in runs])
    true = both[~both["conditions"].map(is_distractor)]
    both = true if len(true) else both
    order = both.groupby("conditions", sort=False)["inliers"].mean().sort_values().index[:n]
    first = runs[0].pairs
    return [str(first.loc[first["conditions"] == c, "pair_id"].iloc[len(first.loc[first["conditions"] == c]) // 2]) for c in order]


def output_grid(runs: list[RunInfo], out: Path, n_pairs: int = 2) -> list[Path]:
    """RGB and each transform's output (rows) for map and query images of sample pairs."""
    from bench.checkpoints import load_transform
    from bench.datasets import load_dataset
    from bench.images import read_rgb, resize_rgb
    from bench.report import run_label, unique_labels

    plt = figure_style()
    written = []
    by_ds: dict[str, list[RunInfo]] = {}
    for r in runs:
        by_ds.setdefault(r.dataset, []).append(r)
    for dataset, group in by_ds.items():
        cfg = group[0].config
        try:
            ds = load_dataset(cfg["dataset"]["spec"], resize=ResizePolicy.from_record(cfg["dataset"]["resize"]))
            wanted = _sample_pairs(group, n_pairs)
            pairs = {p.pair_id: p for p in ds.pairs(cfg.get("split", "test"))}
            chosen = [pairs[w] for w in wanted if w in pairs]
        except Exception as exc:  # noqa: BLE001 - the data may not be on this machine: the other figures still come
            print(f"[plot] outputs-{dataset}: skipped, cannot load the dataset's images ({exc})", file=sys.stderr)
            continue
        if not chosen:
            continue
        distinct: dict[tuple, RunInfo] = {}
        for r in group:  # one row per distinct transform; a checkpoint trained per matcher is its own row
            distinct.setdefault((r.transform, repr(r.config["transform"].get("conf")), str(r.checkpoint)), r)
        # A row is a transform's output, whatever front end or seed scored it: its run_label.
        labels = unique_labels([run_label(r.config, r.name) for r in distinct.values()])
        transforms = dict(zip(labels, distinct.values()))
        models = {}
        for name, r in transforms.items():
            try:
                models[name] = load_transform(r.transform, r.config["transform"].get("conf") or {},
                                              str(r.checkpoint) if r.checkpoint else None)
            except (OSError, ValueError, KeyError, RuntimeError) as exc:  # e.g. a checkpoint moved or of a newer format
                print(f"[plot] outputs-{dataset}: row {name!r} left out, its transform does not load ({exc})", file=sys.stderr)
        rows = ["RGB"] + list(models)
        imgs = {p.pair_id: [resize_rgb(read_rgb(p.image1, ds.bayer), ds.resize), resize_rgb(read_rgb(p.image2, ds.bayer), ds.resize)]
                for p in chosen}
        h, w = next(iter(imgs.values()))[0].shape[:2]
        ncol = 2 * len(chosen)
        fig_w = PAGE_IN if ncol > 2 else COLUMN_IN
        left, right, top, bottom, wspace, hspace = 0.07, 0.995, 0.0, 0.005, 0.03, 0.06
        img_w = fig_w * (right - left) / (ncol + wspace * (ncol - 1))
        title_in = 0.16
        fig_h = (len(rows) * img_w * h / w * (1 + hspace)) / (1 - bottom) + title_in
        top = 1 - title_in / fig_h
        fig, axes = plt.subplots(len(rows), ncol, figsize=(fig_w, fig_h), squeeze=False)
        for row, name in enumerate(rows):
            t = models.get(name)
            for j, p in enumerate(chosen):
                a, b = imgs[p.pair_id]
                shown = (a, b) if t is None else t.apply_uint8(a, b)
                for k, img in enumerate(shown):
                    ax = axes[row, 2 * j + k]
                    ax.imshow(img, cmap=None if img.ndim == 3 else "gray", vmin=0, vmax=255, interpolation="nearest")
                    ax.set_xticks([])
                    ax.set_yticks([])
                    for s in ax.spines.values():
                        s.set_visible(name != "RGB")
                        s.set_color(transforms[name].colour if name in transforms else "black")
                        s.set_linewidth(1.5)
                    if row == 0:
                        ax.set_title(f"{p.conditions.split('-')[k] if '-' in p.conditions else ''} "
                                     f"({'map' if k == 0 else 'query'})", fontsize=7, pad=2)
                    if 2 * j + k == 0:
                        ax.set_ylabel(name.replace("-", "-\n", 1) if len(name) > 9 else name, fontsize=7)
        fig.subplots_adjust(wspace=wspace, hspace=hspace, left=left, right=right, top=top, bottom=bottom)
        written += save_figure(fig, out, f"outputs-{_safe(dataset)}")
        plt.close(fig)
    return written


# ----------------------------------------------------------------------------- proxy


def proxy_figures(runs: list[RunInfo], out: Path) -> list[Path]:
    """The training folder's proxy scatters of each run with a checkpoint, copied."""
    written = []
    seen = set()
    stems: dict[str, int] = {}
    for r in runs:
        ckpt = r.checkpoint
        if ckpt is None or ckpt in seen:
            continue
        seen.add(ckpt)
        # named by the transform (and a non-proxy objective), not by its long label;
        # a second checkpoint of the same is numbered
        weights = r.config["transform"].get("weights") or {}
        objective = objectives.mention(weights.get("objective") if isinstance(weights, dict) else None)
        stem = f"proxy-{_safe(r.dataset)}-{_safe(r.matcher)}-{_safe(r.name or r.transform)}" + (
            f"-{_safe(objective)}" if objective else "")
        stems[stem] = stems.get(stem, 0) + 1
        if stems[stem] > 1:
            stem += f"-{stems[stem]}"
        src = ckpt.parent / "fidelity.png"
        if not src.is_file():
            print(f"[plot] {stem}: no {src} (trained elsewhere?); skipped", file=sys.stderr)
            continue
        out.mkdir(parents=True, exist_ok=True)
        for ext in ("png", "pdf"):  # the PDF where the training folder has one (drawn by this version)
            if src.with_suffix(f".{ext}").is_file():
                shutil.copyfile(src.with_suffix(f".{ext}"), out / f"{stem}.{ext}")
                written.append(out / f"{stem}.{ext}")
    return written


# ----------------------------------------------------------------------------- summary

#: The row kinds of the summary figure (:func:`bench.datasets.condition_kind`), each its own panel.
SUMMARY_ROWS = ("cross", "night")
#: Resamples of the summary's bootstrap interval (paired, over pairs), and its seed.
N_BOOTSTRAP = 2000
BOOTSTRAP_SEED = 0
SUMMARY_COLUMNS = ["dataset", "matcher", "transform", "label", "rows", "conditions", "ratio", "low", "high", "pairs",
                   "mean", "gray_mean", "run", "gray_run"]


def ratio_of_means(values, reference, n_boot: int = N_BOOTSTRAP, seed: int = BOOTSTRAP_SEED,
                   ) -> tuple[float, float, float]:
    """``(ratio, low, high)`` of paired per-pair counts: ``sum(values) / sum(reference)``
    (the ratio of their means) and its 95% percentile bootstrap interval, the pairs
    resampled with replacement ``n_boot`` times, the same pairs for both (a resample
    whose reference sums to 0 is left out). All NaN without pairs or when the
    reference sums to 0."""
    x, g = np.asarray(values, float), np.asarray(reference, float)
    nan = float("nan")
    if len(x) == 0 or g.sum() <= 0:
        return nan, nan, nan
    rng = np.random.default_rng(seed)
    draws = []
    for start in range(0, n_boot, 256):  # in blocks: 2000 x 10,000 pairs would be 160 MB at once
        idx = rng.integers(0, len(x), (min(256, n_boot - start), len(x)))
        xs, gs = x[idx].sum(axis=1), g[idx].sum(axis=1)
        draws.append(np.where(gs > 0, xs / np.where(gs > 0, gs, 1.0), np.nan))
    ratios = np.concatenate(draws) if draws else np.zeros(0)
    if not np.isfinite(ratios).any():
        return float(x.sum() / g.sum()), nan, nan
    low, high = np.nanpercentile(ratios, [2.5, 97.5])
    return float(x.sum() / g.sum()), float(low), float(high)


def _is_gray(run: RunInfo) -> bool:
    return run.transform == "gray" and not (run.config["transform"].get("conf") or {}).get("local_contrast")


def _bar_key(run: RunInfo) -> str:
    """A transform's bar in the summary: its column label without the front end and
    dataset it was trained for (``@disk-lightglue/synth``), so one recipe is one bar
    across front ends."""
    import re

    return re.sub(r"@\S+", "", run.label)


def _gray_of(run: RunInfo, grays: list[RunInfo]) -> RunInfo:
    """The Gray run ``run`` is compared with: the one of the same seed, else the first."""
    return next((g for g in grays if g.config.get("seed", 0) == run.config.get("seed", 0)), grays[0])


def summary_values(runs: list[RunInfo], n_boot: int = N_BOOTSTRAP, seed: int = BOOTSTRAP_SEED) -> pd.DataFrame:
    """The bars of the summary figure's ratio panels, a row per (dataset, front end,
    transform, row kind): each run's inliers over its Gray run's (same dataset and
    front end, same seed where there is one) on the pairs both evaluated, pooled over
    the rows of a kind (:data:`SUMMARY_ROWS`, :func:`bench.datasets.condition_kind`), by
    :func:`ratio_of_means`. Columns: :data:`SUMMARY_COLUMNS`."""
    rows = []
    for (dataset, matcher), group in _groups(runs).items():
        grays = [r for r in group if _is_gray(r)]
        if not grays:
            continue
        for r in group:
            if _is_gray(r):
                continue
            gray = _gray_of(r, grays)
            own = r.pairs.assign(pair_id=r.pairs["pair_id"].astype(str))[["pair_id", "conditions", "inliers"]]
            ref = gray.pairs.assign(pair_id=gray.pairs["pair_id"].astype(str))[["pair_id", "inliers"]]
            joined = own.merge(ref.rename(columns={"inliers": "gray"}), on="pair_id").dropna(subset=["inliers", "gray"])
            kinds = joined["conditions"].map(condition_kind)
            for kind in SUMMARY_ROWS:
                sub = joined[kinds == kind]
                if sub.empty:
                    continue
                ratio, low, high = ratio_of_means(sub["inliers"], sub["gray"], n_boot, seed)
                rows.append({"dataset": dataset, "matcher": matcher, "transform": _bar_key(r), "label": r.label,
                             "rows": kind, "conditions": ", ".join(dict.fromkeys(sub["conditions"].astype(str))),
                             "ratio": ratio, "low": low, "high": high, "pairs": len(sub),
                             "mean": float(sub["inliers"].mean()), "gray_mean": float(sub["gray"].mean()),
                             "run": r.run_dir.name, "gray_run": gray.run_dir.name})
    return pd.DataFrame(rows, columns=SUMMARY_COLUMNS)


def night_dead_reckoning(runs: list[RunInfo], thresholds=DEFAULT_THRESHOLDS) -> pd.DataFrame:
    """The summary figure's dead-reckoning panel: per run and Table II threshold the
    maximum distance on dead reckoning (m, :func:`bench.metrics.dead_reckoning_table`)
    of its night rows (:func:`bench.datasets.condition_kind`), the largest over them; runs without positions
    or night rows have none. Columns: dataset, matcher, transform, label, threshold,
    max_dr_m, length_m (of the row it is on), where (that row), run."""
    from bench.metrics import dead_reckoning_table

    rows = []
    for r in runs:
        dr = dead_reckoning_table(r.pairs, thresholds)
        if dr.empty:
            continue
        night = dr[dr["conditions"].map(condition_kind) == "night"].reset_index(drop=True)
        for t in thresholds if len(night) else ():
            i = int(night[f"max_dr_{t}"].to_numpy(float).argmax())
            rows.append({"dataset": r.dataset, "matcher": r.matcher, "transform": _bar_key(r), "label": r.label,
                         "threshold": t, "max_dr_m": float(night.loc[i, f"max_dr_{t}"]),
                         "length_m": float(night.loc[i, "length_m"]),
                         "where": f"{night.loc[i, 'sequence']} / {night.loc[i, 'conditions']}", "run": r.run_dir.name})
    return pd.DataFrame(rows, columns=["dataset", "matcher", "transform", "label", "threshold", "max_dr_m", "length_m",
                                       "where", "run"])


def _bar_layout(keys_by_group: list[list[str]]) -> tuple[float, dict[tuple[int, str], float]]:
    """Bar width and x of each (group, key): the bars of a group side by side around its x."""
    most = max((len(k) for k in keys_by_group), default=1) or 1
    width = 0.8 / most
    return width, {(g, k): g + width * (j - (len(keys) - 1) / 2) for g, keys in enumerate(keys_by_group)
                   for j, k in enumerate(keys)}


def _recipe(run: RunInfo) -> str:
    """A transform's recipe for a caption: its registry name and options, and the checkpoint it ran with."""
    conf = run.config["transform"].get("conf") or {}
    text = run.transform + (f" ({', '.join(f'{k}={v}' for k, v in conf.items())})" if conf else " (no options)")
    w = run.config["transform"].get("weights")
    if isinstance(w, dict):
        parts = [f"{k} {w[k]}" for k in ("objective", "teacher", "preset", "epoch", "trained_for", "trained_on") if w.get(k)]
        text += f"; weights `{w.get('path', '?')}` (sha1 {w.get('sha1', '?')}; {', '.join(parts)})"
    return text


def _summary_caption(dataset: str, group: list[RunInfo], values: pd.DataFrame, dr: pd.DataFrame, stem: str) -> str:
    kinds = [k for k in SUMMARY_ROWS if (values["rows"] == k).any()]
    lines = [f"# {stem}", "",
             f"Inliers of each transform relative to Gray's on the same pairs, per front end, dataset `{dataset}`"
             + "".join(f"; {k} rows" for k in kinds)
             + ("; and the longest distance driven on dead reckoning at night" if not dr.empty else "") + ".", ""]
    for kind in kinds:
        conds = ", ".join(dict.fromkeys(c for cs in values.loc[values["rows"] == kind, "conditions"]
                                        for c in cs.split(", ")))
        what = ("two lightings by day: map condition differs from query condition, neither dark" if kind == "cross"
                else "a dark side: a condition name containing night or dark")
        lines.append(f"- **{kind} rows** ({what}): {conds}.")
    lines += [
        ("- **Ratio**: the ratio of means, the sum of the transform's inliers over the sum of Gray's on the same "
         "pairs (the pairs both runs evaluated, failed pairs left out), pooled over every row of the kind; the dashed "
         "line at 1 is Gray. Not a mean of pair-by-pair ratios: Gray may have 0 inliers on a pair (at night, often)."),
        (f"- **Error bars**: 95% percentile interval of a paired bootstrap over pairs ({N_BOOTSTRAP} resamples, seed "
         f"{BOOTSTRAP_SEED}): pairs drawn with replacement, the same pairs for the transform and Gray. Pairs along a "
         "route are consecutive frames and not independent, so the interval is narrower than one over independent "
         "places would be."),
        "- Same-condition rows (no appearance change) and distractors (two different places) are left out.",
    ]
    if not dr.empty:
        lines.append("- **Dead reckoning at night**: Table II's maximum distance (m) driven on dead reckoning along a "
                     f"night row, query frames below {' / '.join(map(str, DEFAULT_THRESHOLDS))} inliers (bars overlaid, "
                     "darker = lower threshold), the largest over the night rows; smaller is better.")
    lines += ["", "## Transforms", "", "| bar | front end | column label | recipe |", "|---|---|---|---|"]
    lines += [f"| {_bar_key(r)} | {r.matcher} | {r.label} | {_recipe(r)} |" for r in group]
    lines += ["", "## Runs", "", "| run id | front end | transform | pairs |", "|---|---|---|---|"]
    lines += [f"| `{r.run_dir.name}` | {r.matcher} | {r.label} | {len(r.pairs)} |" for r in group]
    if not values.empty:
        lines += ["", "## Values", "", "| front end | transform | rows | ratio to Gray | 95% interval | pairs | mean | Gray's mean |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {v.matcher} | {v.transform} | {v.rows} | {v.ratio:.3f} | {v.low:.3f}-{v.high:.3f} | {v.pairs} | "
                  f"{v.mean:.1f} | {v.gray_mean:.1f} |" for v in values.itertuples()]
    if not dr.empty:
        heads = " / ".join(f">={t}" for t in DEFAULT_THRESHOLDS)
        lines += ["", f"| front end | transform | night max dead reckoning (m) at {heads} inliers | row | length (m) |",
                  "|---|---|---|---|---|"]
        for (matcher, key), d in dr.groupby(["matcher", "transform"], sort=False):
            d = d.set_index("threshold")
            distances = " / ".join(f"{d.loc[t, 'max_dr_m']:.1f}" for t in DEFAULT_THRESHOLDS)
            lines.append(f"| {matcher} | {key} | {distances} | {d['where'].iloc[0]} | {d['length_m'].iloc[0]:.1f} |")
    return "\n".join(lines) + "\n"


def summary_figures(runs: list[RunInfo], out: Path) -> list[Path]:
    """``summary-<dataset>``: per front end a group of bars, one per transform: its
    inliers over Gray's (:func:`summary_values`) on the cross-condition rows and on the
    night rows, each its own panel, with bootstrap intervals; and, where the runs have
    positions, the longest distance on dead reckoning at night per transform
    (:func:`night_dead_reckoning`). PNG, PDF and ``summary-<dataset>.caption.md`` (the
    recipe of every transform, how the ratio and its interval are computed, the run ids
    and the values drawn)."""
    from matplotlib.patches import Patch

    from bench.store import atomic_write

    plt = figure_style()
    values, dr = summary_values(runs), night_dead_reckoning(runs)
    written = []
    for dataset in dict.fromkeys(r.dataset for r in runs):
        v, d = values[values["dataset"] == dataset], dr[dr["dataset"] == dataset]
        if v.empty:
            print(f"[plot] summary-{_safe(dataset)}: skipped, no run of a front end has both Gray and another transform "
                  "(its ratios are to Gray)", file=sys.stderr)
            continue
        group = [r for r in runs if r.dataset == dataset and r.matcher in set(v["matcher"])]
        matchers = list(dict.fromkeys(r.matcher for r in group))
        keys = list(dict.fromkeys(_bar_key(r) for r in group))
        colour = {}
        for r in group:
            colour.setdefault(_bar_key(r), r.colour)
        seen: dict[str, int] = {}
        hatch = {}
        for k in keys:  # two bars of one colour (another preset of one transform): the second hatched
            seen[colour[k]] = seen.get(colour[k], 0) + 1
            hatch[k] = ["", "////", "....", "xxxx"][min(seen[colour[k]] - 1, 3)]
        panels = [k for k in SUMMARY_ROWS if (v["rows"] == k).any()] + (["dead reckoning"] if not d.empty else [])
        fig, axes = plt.subplots(1, len(panels), figsize=(PAGE_IN if len(panels) > 1 else COLUMN_IN, 2.2),
                                 squeeze=False, layout="constrained")
        for ax, panel in zip(axes[0], panels):
            table = d if panel == "dead reckoning" else v[v["rows"] == panel]
            per_group = [[k for k in keys if ((table["matcher"] == m) & (table["transform"] == k)).any()] for m in matchers]
            width, x_of = _bar_layout(per_group)
            label_bars = sum(map(len, per_group)) <= 10
            for (g, key), x in x_of.items():
                sub = table[(table["matcher"] == matchers[g]) & (table["transform"] == key)]
                if panel == "dead reckoning":
                    shades = np.linspace(0.25, 0.9, len(DEFAULT_THRESHOLDS))  # as the route figure: darker = lower
                    for t, alpha in zip(sorted(DEFAULT_THRESHOLDS, reverse=True), shades):
                        height = float(sub.loc[sub["threshold"] == t, "max_dr_m"].iloc[0])
                        ax.bar(x, height, width * 0.9, color=colour[key], alpha=float(alpha), hatch=hatch[key],
                               edgecolor="black", linewidth=0.4)
                    if not sub["max_dr_m"].any():  # never on dead reckoning: no bar to see
                        ax.text(x, 0, "0", ha="center", va="bottom", fontsize=5.5)
                    continue
                row = sub.iloc[0]
                if not np.isfinite(row["ratio"]):
                    ax.text(x, 0, "n/a", ha="center", va="bottom", fontsize=5.5, rotation=90)
                    continue
                err = np.array([[row["ratio"] - row["low"]], [row["high"] - row["ratio"]]])
                ax.bar(x, row["ratio"], width * 0.9, color=colour[key], hatch=hatch[key], edgecolor="black",
                       linewidth=0.4, yerr=np.nan_to_num(err), error_kw={"elinewidth": 0.6, "capsize": 1.5})
                if label_bars:
                    ax.text(x, row["high"] if np.isfinite(row["high"]) else row["ratio"], f"{row['ratio']:.2f}",
                            ha="center", va="bottom", fontsize=5.5)
            if panel == "dead reckoning":
                ax.set_title("night: max dead reckoning", loc="left", pad=2)
                ax.set_ylabel("distance (m)")
                ax.legend(handles=[Patch(facecolor="0.2", alpha=float(a), label=f">={t}") for t, a in
                                   zip(sorted(DEFAULT_THRESHOLDS, reverse=True), np.linspace(0.25, 0.9, len(DEFAULT_THRESHOLDS)))],
                          title="below N inliers", fontsize=5.5, title_fontsize=5.5, frameon=False, loc="upper right")
            else:
                ax.axhline(1.0, color="0.3", linestyle=(0, (3, 2)), linewidth=0.7)
                ax.set_title(f"{'cross-condition' if panel == 'cross' else panel} rows: inliers / Gray's", loc="left", pad=2)
                ax.set_ylabel("ratio to Gray (95% CI)")
            ax.set_xticks(range(len(matchers)))
            pairs_n = [int(table.loc[table["matcher"] == m, "pairs"].max()) if "pairs" in table and
                       (table["matcher"] == m).any() else None for m in matchers]
            ax.set_xticklabels([m if n is None else f"{m}\n({n} pairs)" for m, n in zip(matchers, pairs_n)])
            ax.set_xlim(-0.6, len(matchers) - 0.4)
            ax.set_ylim(bottom=0)
            ax.grid(axis="y", linewidth=0.3, alpha=0.5)
        handles = [Patch(facecolor=colour[k], hatch=hatch[k], edgecolor="black", linewidth=0.5, label=k) for k in keys]
        fig.legend(handles=handles, loc="outside upper center", ncol=min(len(keys), 4), frameon=False, handlelength=1.2,
                   title=f"{dataset}: ratio to Gray on the same pairs (ratio of means, bootstrap 95% interval)",
                   title_fontsize=7)
        stem = f"summary-{_safe(dataset)}"
        written += save_figure(fig, out, stem)
        plt.close(fig)
        caption = out / f"{stem}.caption.md"
        atomic_write(caption, _summary_caption(dataset, [r for r in runs if r.dataset == dataset], v, d, stem))
        written.append(caption)
    return written


# ----------------------------------------------------------------------------- entry points

FIGURES: dict[str, Callable[[list[RunInfo], Path], list[Path]]] = {
    "box": box_plots, "route": route_plots, "pairs": pair_bars, "outputs": output_grid, "proxy": proxy_figures,
    "summary": summary_figures, "matches": match_pictures,
}
#: What ``bench plot`` draws without ``--figure`` (and a grid's report): every kind but
#: ``matches``, which matches its pairs again (seconds a pair, the data and the front
#: end's weights at hand).
DEFAULT_FIGURES = tuple(k for k in FIGURES if k != "matches")


def draw(paths: list[str | Path], out: Path, kinds=DEFAULT_FIGURES, progress: bool = False,
         pairs: Sequence[str] | None = None) -> list[Path]:
    """Every figure of ``kinds`` for run or grid folders ``paths`` into ``out``;
    ``pairs``: the pair ids of the match pictures (default: :func:`default_match_pairs`)."""
    from tqdm import tqdm

    runs = load_runs(paths)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    bar = tqdm(kinds, desc="figures", unit="kind", disable=not progress, file=sys.stderr)
    for kind in bar:
        bar.set_postfix_str(kind)
        figure = functools.partial(match_pictures, pairs=pairs) if kind == "matches" else FIGURES[kind]
        written += figure(runs, out)
    return written


def default_out(paths: list[str | Path]) -> Path:
    """Where ``bench plot`` writes without ``--out``: a grid's or a run's own
    ``figures/`` for one folder, else ``results/figures/runs-<hash of the folders' names>``:
    one run's figures never replace another's."""
    from bench.config import stable_hash

    if len(paths) == 1:
        return Path(paths[0]) / "figures"
    return Path("results") / "figures" / f"runs-{stable_hash(sorted(Path(p).resolve().name for p in paths))}"


def grid_figures(folder: Path, log=print) -> list[Path]:
    written = draw([folder], folder / "figures")
    log(f"{len(written)} figure files in {folder / 'figures'}")
    return written


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="run folders (results/<run-id>) and/or grid folders (results/grid-<hash>)")
    p.add_argument("--out", help="figures folder (default: RUN/figures or GRID/figures for one folder, else "
                                 "results/figures/runs-<hash> of the folders given)")
    p.add_argument("--figure", action="append", choices=sorted(FIGURES), default=[],
                   help="which figures (repeatable; default all that fit each dataset but matches: box and route for "
                        "routes, pairs for pairs datasets, outputs, proxy and summary for both). summary: per front end "
                        "the ratio of each transform's inliers to Gray's on the cross-condition and the night rows, "
                        "with bootstrap intervals, and the dead-reckoning distance at night, with a caption file; "
                        "matches: the matches of chosen pairs (--pair), matched again from each run's config")
    p.add_argument("--pair", action="append", default=[], metavar="PAIR_ID",
                   help="a pair for --figure matches, by its pair_id in pairs.csv (repeatable; alone it implies "
                        "--figure matches; default: a same-condition pair of median inliers and the pair with the "
                        "fewest)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    kinds = tuple(args.figure) or (("matches",) if args.pair else DEFAULT_FIGURES)
    if args.pair and "matches" not in kinds:
        raise ConfigError(f"--pair is for the match picture; add --figure matches (asked for: {', '.join(kinds)})")
    out = Path(args.out) if args.out else default_out(args.runs)
    written = draw(args.runs, out, kinds, progress=not args.quiet, pairs=args.pair or None)
    for path in written:
        print(path)
    print(f"[plot] {len(written)} figure files in {out}", file=sys.stderr)  # stdout: the files, one a line
    return 0
