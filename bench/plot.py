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
  drawn apart on grey, their best count as the chance line, and left out of the best
  and of the mean in the legend.

Every dataset:

* ``outputs-<dataset>``: RGB and every transform's output for a map and a query image
  of sample pairs (the paper's Fig. 5);
* ``proxy-<dataset>-<matcher>-<transform>[-direct]``: proxy estimate vs actual inliers, copied
  from the training folder of the run's checkpoint (drawn there by ``bench train``).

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
import shutil
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from bench.figstyle import COLUMN_IN, PAGE_IN, figure_style, save_figure
from bench.metrics import DEFAULT_THRESHOLDS

#: Fixed colours of the built-in transforms (colour-blind-safe Okabe-Ito and Tol
#: hues); other names get a stable colour from their name's hash.
TRANSFORM_COLOURS = {
    "gray": "#666666", "clahe": "#882255", "equalize": "#999933",
    "sumlog-theory": "#56B4E9", "sumlog-fixed": "#88CCEE", "sumlog": "#0072B2", "sumlog-e": "#009E73",
    "mlp": "#E69F00", "mlp-e": "#D55E00",
}
_FALLBACK = ["#117733", "#999933", "#DDCC77", "#CC6677", "#44AA99", "#332288", "#661100", "#6699CC"]


def transform_colour(name: str, objective: str | None = None) -> str:
    """The colour of transform ``name`` (its registry name) in every figure; a transform
    trained with another objective than the paper's proxy (``direct``) has its own."""
    key = name if objective in (None, "", "proxy") else f"{name}[{objective}]"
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


def pair_bars(runs: list[RunInfo], out: Path, floor: float = DEFAULT_THRESHOLDS[0]) -> list[Path]:
    """Inliers of every pair, a bar per transform: pairs datasets only.

    True pairs on top, the best transform of each in bold; distractors (two different
    places) below on grey, never bold, their best count drawn across the true pairs as
    the chance line (without distractors: the ``floor`` of Table I). Verified inliers
    (ground truth) are the hatched part of a bar. The legend's mean is over true pairs.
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
        handles = []
        for r in group:
            own = values[r.label]
            mean = own.loc[[p for p in true if p in own.index], "inliers"].astype(float).mean()
            handles.append(Patch(facecolor=r.colour, edgecolor="black", linewidth=0.5,
                                 label=f"{r.label}: mean {mean:.1f}"))
        conds = sorted({conditions[p] for p in true})
        fig.legend(handles=handles, loc="outside upper center", ncol=min(n, 3), frameon=False, handlelength=1.2,
                   title=f"inliers per pair: {dataset}, {matcher}; mean over {len(true)} true pairs"
                         + (f" ({', '.join(conds)})" if len(conds) == 1 else ""), title_fontsize=7)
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
    from bench.datasets import load_dataset
    from bench.images import ResizePolicy, read_rgb, resize_rgb
    from bench.learn.checkpoint import load_transform
    from bench.report import run_label, unique_labels

    plt = figure_style()
    written = []
    by_ds: dict[str, list[RunInfo]] = {}
    for r in runs:
        by_ds.setdefault(r.dataset, []).append(r)
    for dataset, group in by_ds.items():
        cfg = group[0].config
        # Unset fields are missing (TOML has no None); run folders written by 0.2 store "none".
        stored = {k: v for k, v in cfg["dataset"]["resize"].items() if v != "none"}
        resize = ResizePolicy(**{k: (tuple(v) if k == "size" and v else v) for k, v in stored.items()})
        try:
            ds = load_dataset(cfg["dataset"]["spec"], resize=resize)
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
        objective = weights.get("objective") if isinstance(weights, dict) else None
        stem = f"proxy-{_safe(r.dataset)}-{_safe(r.matcher)}-{_safe(r.name or r.transform)}" + (
            f"-{_safe(objective)}" if objective not in (None, "", "proxy") else "")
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


# ----------------------------------------------------------------------------- entry points

FIGURES: dict[str, Callable[[list[RunInfo], Path], list[Path]]] = {
    "box": box_plots, "route": route_plots, "pairs": pair_bars, "outputs": output_grid, "proxy": proxy_figures,
}


def draw(paths: list[str | Path], out: Path, kinds=tuple(FIGURES), progress: bool = False) -> list[Path]:
    """Every figure of ``kinds`` for run or grid folders ``paths`` into ``out``."""
    from tqdm import tqdm

    runs = load_runs(paths)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    bar = tqdm(kinds, desc="figures", unit="kind", disable=not progress, file=sys.stderr)
    for kind in bar:
        bar.set_postfix_str(kind)
        written += FIGURES[kind](runs, out)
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
                   help="which figures (repeatable; default all that fit each dataset: box and route for routes, "
                        "pairs for pairs datasets, outputs and proxy for both)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    out = Path(args.out) if args.out else default_out(args.runs)
    written = draw(args.runs, out, tuple(args.figure) or tuple(FIGURES), progress=not args.quiet)
    for path in written:
        print(path)
    print(f"[plot] {len(written)} figure files in {out}", file=sys.stderr)  # stdout: the files, one a line
    return 0
