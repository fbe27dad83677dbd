"""Tables in the paper's layouts, from run folders alone.

Table I: inlier mean (std) per test sequence and condition pair, one column per
transform (best bold). A mean below the inlier floor (default
:data:`CHANCE_INLIERS`, ``--inlier-floor``) is at chance level: fundamental-matrix
RANSAC finds 7-10 "inliers" among random matches of unrelated images, so such a
cell is marked with a dagger and never bolded; a row where every cell is below the
floor has no bold cell (nothing localised there). Table II: maximum distance on dead reckoning at >= 10, 20, 30
inliers, one column per transform per threshold (best = smallest, bold).
Rendered as markdown, CSV or booktabs LaTeX.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from bench.config import ConfigError, load_toml
from bench.geometry import LOCALISED_DEG, POSE_AUC_THRESHOLDS, SAMPSON_THRESHOLD_PX
from bench.metrics import DEFAULT_THRESHOLDS, dead_reckoning_table, pose_summary, summarize

KEYS = ["sequence", "conditions"]
CHANCE_INLIERS = 15  # mean inliers below this are what F-RANSAC finds on unrelated images


def load_run(run_dir: str | Path) -> tuple[str, dict, pd.DataFrame]:
    """``(column label, config, pairs)`` of a finished run folder."""
    run_dir = Path(run_dir)
    pairs_csv = run_dir / "pairs.csv"
    if not pairs_csv.is_file():
        raise FileNotFoundError(f"{run_dir}: no pairs.csv; is this a finished run folder (results/<run-id>/)?")
    config = load_toml(run_dir / "config.toml")
    from bench.datasets import PAIR_TEXT_COLUMNS

    text = {c: str for c in PAIR_TEXT_COLUMNS}
    pairs = pd.read_csv(pairs_csv, keep_default_na=False, na_values=[""], dtype=text)
    return run_label(config), config, check_pairs_table(pairs_csv, pairs, config)


#: Columns of pairs.csv every table is computed from, with what they hold.
REQUIRED_COLUMNS = {"pair_id": "the pair's id", "sequence": "its Table I row", "conditions": "its condition pair",
                    "inliers": "its inlier count"}
NUMERIC_COLUMNS = ("inliers", "matches", "qx", "qy", "qz", "gt_consistent", "gt_error_px")


def check_pairs_table(pairs_csv: Path, pairs: pd.DataFrame, config: dict) -> pd.DataFrame:
    """``pairs`` with its numeric columns as numbers, if it is the whole table of its run;
    else a :class:`ConfigError` naming the file, the row and the column. A file cut short
    (a full disk, a copy interrupted) or edited by hand would otherwise give a garbage
    row, or a traceback from inside pandas."""
    redo = "rerun the same `python -m bench run` command to rewrite it"
    for column, what in REQUIRED_COLUMNS.items():
        if column not in pairs:
            raise ConfigError(f"{pairs_csv}: no column {column!r} ({what}); {redo}")
    expected = (config.get("protocol") or {}).get("num_pairs")
    if isinstance(expected, int) and len(pairs) != expected:
        raise ConfigError(f"{pairs_csv}: {len(pairs)} row(s), but the run evaluated {expected} pairs (config.toml): "
                          f"the file is incomplete; {redo}")
    ok = pairs["error"].isna() if "error" in pairs else pd.Series(True, index=pairs.index)
    for column in (c for c in NUMERIC_COLUMNS if c in pairs):
        values = pd.to_numeric(pairs[column], errors="coerce")
        bad = values.isna() & pairs[column].notna() | (column == "inliers") & values.isna() & ok
        if bad.any():
            i = int(bad.to_numpy().nonzero()[0][0])
            raise ConfigError(f"{pairs_csv}: row {i + 2} (pair {pairs['pair_id'].iloc[i]}), column {column!r}: "
                              f"{pairs[column].iloc[i]!r} is not a number; {redo}")
        pairs[column] = values
    return pairs


def different_pairs_warnings(loaded: list[tuple[str, dict, pd.DataFrame]], dirs: list[str]) -> list[str]:
    """A line for each dataset whose runs evaluated different pairs (a ``--limit``, a
    spec edited between runs): their cells side by side average different pairs."""
    by_dataset: dict[str, list[int]] = {}
    for i, (_, config, _) in enumerate(loaded):
        by_dataset.setdefault(str(config.get("dataset", {}).get("name")), []).append(i)
    lines = []
    for name, idx in by_dataset.items():
        digests = {i: (loaded[i][1].get("protocol") or {}).get("pairs_digest") for i in idx}
        if len(set(digests.values())) > 1:
            runs = ", ".join(_pairs_note(dirs[i], loaded[i][1], loaded[i][2]) for i in idx)
            lines.append(f"runs on dataset {name!r} evaluated different pairs: {runs}; their cells average different "
                         "pairs, so they are not comparable")
    return lines


def _pairs_note(run_dir: str, config: dict, pairs: pd.DataFrame) -> str:
    limit = (config.get("protocol") or {}).get("limit")  # missing when not limited (TOML has no None)
    return f"{run_dir} ({len(pairs)} pairs" + (f", --limit {limit}" if isinstance(limit, int) else "") + ")"


def run_label(config: dict) -> str:
    """The transform's name, and what trained it where that is not the obvious:
    ``name[direct]`` when it was trained through the front end's surrogate rather than
    the paper's proxy, ``name@matcher`` when its weights were trained for another front
    end than the one this run evaluates, ``name@matcher/dataset`` when trained on another
    dataset than the one evaluated (a transfer result, not the usual one)."""
    name = config["transform"]["name"]
    weights = config["transform"].get("weights")
    if not isinstance(weights, dict):  # missing: no weights (TOML has no None)
        return name
    if weights.get("objective") not in (None, "", "proxy"):
        name += f"[{weights['objective']}]"
    trained_for, trained_on = weights.get("trained_for"), weights.get("trained_on")
    other_data = bool(trained_on) and trained_on != config.get("dataset", {}).get("name")
    if trained_for and (other_data or trained_for != config["matcher"]["name"]):
        name += f"@{trained_for}"
    if other_data:
        name += f"/{trained_on}"
    return name


def _labels(configs: list[dict]) -> list[str]:
    """Transform names, prefixed by the matcher when runs mix matchers."""
    matchers = {c["matcher"]["name"] for c in configs}
    out = [run_label(c) if len(matchers) == 1 else f"{c['matcher']['name']}/{run_label(c)}" for c in configs]
    seen: dict[str, int] = {}
    for i, lab in enumerate(out):  # same label twice (e.g. two confs): number them
        seen[lab] = seen.get(lab, 0) + 1
        if seen[lab] > 1:
            out[i] = f"{lab} ({seen[lab]})"
    return out


def table_one(runs: list[tuple[str, pd.DataFrame]], count: str = "inliers") -> tuple[pd.DataFrame, pd.DataFrame]:
    """``(means, stds)`` of ``count`` indexed by (sequence, conditions), one column per run
    label (runs without the ``count`` column are left out)."""
    means, stds = {}, {}
    for label, pairs in runs:
        if count not in pairs:
            continue
        s = summarize(pairs, count).set_index(KEYS)
        means[label], stds[label] = s["mean"], s["std"]
    return pd.DataFrame(means), pd.DataFrame(stds)


def table_two(runs: list[tuple[str, pd.DataFrame]], thresholds=DEFAULT_THRESHOLDS, count: str = "inliers") -> pd.DataFrame:
    """Columns ``(threshold, label)`` of maximum dead-reckoning distance (m) at ``count``."""
    cols = {}
    for label, pairs in runs:
        dr = dead_reckoning_table(pairs, thresholds, count)
        if dr.empty:
            continue
        dr = dr.set_index(KEYS)
        for t in thresholds:
            cols[(t, label)] = dr[f"max_dr_{t}"]
    if not cols:
        return pd.DataFrame()
    df = pd.DataFrame(cols)
    df.columns = pd.MultiIndex.from_tuples(df.columns, names=["threshold", "transform"])
    return df.sort_index(axis=1, level=0, sort_remaining=False)


def _best(values: pd.DataFrame, larger_is_better: bool) -> pd.DataFrame:
    best = values.max(axis=1) if larger_is_better else values.min(axis=1)
    return values.eq(best, axis=0) & values.notna()


def _cells_one(means: pd.DataFrame, stds: pd.DataFrame, floor: float = 0, mark: str = "†") -> pd.DataFrame:
    text = means.round(0).astype("Int64").astype(str) + " (" + stds.round(0).astype("Int64").astype(str) + ")"
    text = text.where(~(means < floor), text + mark)
    return text.where(means.notna(), "-")


def render(cells: pd.DataFrame, bold: pd.DataFrame, fmt: str, caption: str) -> str:
    """Render a table of strings with a parallel bold mask as md, csv or tex."""
    if fmt == "csv":
        return cells.to_csv()
    wrap = (lambda s: f"**{s}**") if fmt == "md" else (lambda s: f"\\textbf{{{s}}}")
    shown = cells.copy()
    for c in shown.columns:
        shown[c] = [wrap(v) if b else v for v, b in zip(cells[c], bold[c])]
    flat_cols = [" ".join(str(x) for x in c) if isinstance(c, tuple) else str(c) for c in shown.columns]
    rows = [(" / ".join(str(i) for i in (idx if isinstance(idx, tuple) else (idx,))), list(r)) for idx, r in zip(shown.index, shown.values)]
    if fmt == "md":
        head = "| Test sequence | " + " | ".join(flat_cols) + " |"
        sep = "|---|" + "---|" * len(flat_cols)
        body = [f"| {name} | " + " | ".join(vals) + " |" for name, vals in rows]
        return f"{caption}\n\n" + "\n".join([head, sep, *body]) + "\n"
    if fmt == "tex":
        esc = lambda s: str(s).replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")
        lines = [r"\begin{table}[t]", r"\centering", f"\\caption{{{esc(caption)}}}",
                 r"\begin{tabular}{@{}l" + "c" * len(flat_cols) + "@{}}", r"\toprule",
                 "Test sequence & " + " & ".join(esc(c) for c in flat_cols) + r" \\", r"\midrule"]
        lines += [esc(name) + " & " + " & ".join(v if v.startswith("\\textbf") else esc(v) for v in vals) + r" \\" for name, vals in rows]
        lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
        return "\n".join(lines) + "\n"
    raise ValueError(f"unknown table format {fmt!r}; use md, csv or tex")


#: What ``bench table --metrics`` can show: ``inliers`` (Tables I and II as in the paper, and
#: the ground-truth-consistent fraction where pairs have ground truth), ``verified`` (Tables I
#: and II on the inliers consistent with the true geometry), ``pose`` (relative pose AUC and
#: the share of pairs localised).
METRICS = ("inliers", "verified", "pose")


def tables(runs: list[tuple[str, pd.DataFrame]], fmt: str = "md", thresholds=DEFAULT_THRESHOLDS,
           inlier_floor: float = CHANCE_INLIERS, metrics=("inliers",)) -> str:
    """The tables of ``metrics`` (see :data:`METRICS`) for ``runs`` as one text.

    Table I cells whose mean is below ``inlier_floor`` are marked and not bolded (0: off).
    A metric no run has (no ground-truth geometry in its dataset) is said in one line
    instead of an empty table.
    """
    unknown = [m for m in metrics if m not in METRICS]
    if unknown:
        raise ConfigError(f"--metrics {','.join(unknown)}: unknown; choose from {', '.join(METRICS)}")
    out = []
    if "inliers" in metrics:
        out += _count_tables(runs, fmt, thresholds, inlier_floor, "inliers")
        note = _failed_note(runs)
        if note and fmt != "csv":
            out.insert(1, note if fmt != "tex" else "% " + note.replace("\n", "\n% ") + "\n")
        gt = pd.DataFrame({label: summarize(pairs).set_index(KEYS)["gt_consistent"]
                           for label, pairs in runs if "gt_consistent" in pairs})
        if not gt.empty and gt.notna().any().any():
            cells = gt.map(lambda v: "-" if pd.isna(v) else f"{v:.2f}")
            out.append(render(cells, _best(gt.round(2), True), fmt,
                              "Inliers consistent with the ground truth (fraction of all inliers of the sequence)"))
    if "verified" in metrics:
        out += _count_tables(runs, fmt, thresholds, inlier_floor, "verified_inliers") or [_absent("verified inliers", fmt)]
    if "pose" in metrics:
        pose = pose_table(runs)
        if pose.empty:
            out.append(_absent("relative pose errors", fmt))
        else:
            cells = pose.map(lambda v: "-" if pd.isna(v) else f"{v:.2f}")
            out.append(render(cells, _best_per_threshold(pose, decimals=2, larger_is_better=True), fmt, POSE_CAPTION))
    return "\n".join(out)


VERIFIED_CAPTION = (f"inliers consistent with the true geometry (Sampson distance at most {SAMPSON_THRESHOLD_PX:g} px), "
                    "mean (std)")
POSE_CAPTION = (f"Relative pose from the inliers: AUC of the pose error (max of rotation and translation-direction "
                f"error) up to {', '.join(f'{t:g}' for t in POSE_AUC_THRESHOLDS)} degrees, and the share of pairs "
                f"localised (pose error at most {LOCALISED_DEG:g} degrees; a failed pose counts as not localised)")


def _count_tables(runs, fmt: str, thresholds, inlier_floor: float, count: str) -> list[str]:
    """Table I and (when positions exist) Table II of ``count``; empty when no run has it."""
    means, stds = table_one(runs, count)
    if means.empty:
        return []
    verified = count == "verified_inliers"
    mark = "\\dag" if fmt == "tex" else "†"
    caption = f"Table I{' (verified)' if verified else ''}: " + (VERIFIED_CAPTION if verified else
                                                                  "inlier feature matches, mean (std)")
    if inlier_floor > 0 and fmt != "csv":
        caption += f"; {'$' + mark + '$' if fmt == 'tex' else mark} below {inlier_floor:g} inliers, chance level (not localised)"
    best = _best(means.where(means >= inlier_floor), True)
    out = [render(_cells_one(means, stds, inlier_floor if fmt != "csv" else 0, f"${mark}$" if fmt == "tex" else mark),
                  best, fmt, caption)]
    dr = table_two(runs, thresholds, count)
    if not dr.empty:
        cells = dr.map(lambda v: "-" if pd.isna(v) else f"{v:.1f}")
        caption = ("Table II (verified): maximum distance on dead reckoning (m) at N or more verified inliers"
                   if verified else "Table II: maximum distance on dead reckoning (m) at >= N inliers")
        out.append(render(cells, _best_per_threshold(dr), fmt, caption))
    return out


def pose_table(runs: list[tuple[str, pd.DataFrame]]) -> pd.DataFrame:
    """Columns ``(figure, label)``: ``AUC@5``, ``AUC@10``, ``AUC@20`` and ``localised`` per
    (sequence, conditions); runs without pose errors are left out."""
    summaries = {label: pose_summary(pairs).set_index(KEYS) for label, pairs in runs if "pose_error_deg" in pairs}
    if not summaries:
        return pd.DataFrame()
    figures = {**{f"AUC@{t:g}": f"pose_auc_{t:g}" for t in POSE_AUC_THRESHOLDS}, "localised": "localised"}
    df = pd.DataFrame({(fig, label): ps[col] for fig, col in figures.items() for label, ps in summaries.items()})
    df.columns = pd.MultiIndex.from_tuples(df.columns, names=["figure", "transform"])
    return df


def _absent(what: str, fmt: str) -> str:
    text = (f"No {what} in these runs: their datasets give no ground-truth geometry (camera poses and intrinsics; "
            "docs/datasets.md says which do).\n")
    return "% " + text if fmt == "tex" else text


def _failed_note(runs: list[tuple[str, pd.DataFrame]]) -> str:
    """A line per run with failed pairs: they are left out of every number above and below."""
    lines = []
    for label, pairs in runs:
        s = summarize(pairs)
        if "failed" in s and s["failed"].sum():
            where = ", ".join(f"{r.sequence} / {r.conditions}: {r.failed}" for r in s.itertuples() if r.failed)
            lines.append(f"{label}: {int(s['failed'].sum())} failed pair(s) left out of these numbers ({where}); "
                         "see errors.txt in the run folder")
    return ("Failed pairs. " + "\n".join(lines) + "\n") if lines else ""


def _best_per_threshold(dr: pd.DataFrame, decimals: int = 1, larger_is_better: bool = False) -> pd.DataFrame:
    mask = pd.DataFrame(False, index=dr.index, columns=dr.columns)
    for t in dr.columns.get_level_values(0).unique():
        sub = dr[t]
        best = _best(sub.round(decimals), larger_is_better=larger_is_better)
        for c in sub.columns:
            mask[(t, c)] = best[c].values
    return mask


def available_metrics(pairs: pd.DataFrame) -> tuple[str, ...]:
    """The :data:`METRICS` a run's pairs have columns for."""
    return ("inliers", *(["verified"] if "verified_inliers" in pairs else []),
            *(["pose"] if "pose_error_deg" in pairs else []))


def write_run_summaries(store, pairs: pd.DataFrame, config: dict) -> None:
    """pairs.csv, summary.csv, summary.md, summary.tex of one run; prints the markdown."""
    store.write("pairs.csv", pairs.to_csv(index=False))
    summary = summarize(pairs)
    dr = dead_reckoning_table(pairs)
    if not dr.empty:
        summary = summary.merge(dr, on=KEYS, how="left")
    store.write("summary.csv", summary.to_csv(index=False))
    label = run_label(config)
    runs = [(label, pairs)]
    head = f"Run {store.run_id}: matcher {config['matcher']['name']}, transform {label}, dataset {config['dataset']['name']}\n\n"
    metrics = available_metrics(pairs)
    md = tables(runs, "md", metrics=metrics)
    store.write("summary.md", head + md)
    store.write("summary.tex", tables(runs, "tex", metrics=metrics))
    print(head + md)


# ----------------------------------------------------------------------------- CLI


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", help="run folders (results/<run-id>)")
    p.add_argument("--format", choices=["md", "csv", "tex"], default="md")
    p.add_argument("--thresholds", type=int, nargs="+", default=list(DEFAULT_THRESHOLDS))
    p.add_argument("--output", help="write to this file instead of stdout")
    p.add_argument("--inlier-floor", type=float, default=CHANCE_INLIERS,
                   help=f"Table I: mark means below this as chance level, never bold (default {CHANCE_INLIERS}; 0: off)")
    p.add_argument("--metrics", default="inliers", metavar="M[,M...]",
                   help="tables to print, comma-separated: inliers (Tables I and II, default), verified (Tables I and "
                        "II on the inliers consistent with the true geometry), pose (relative pose AUC at 5/10/20 "
                        "degrees and pairs localised); verified and pose need a dataset with camera poses and "
                        "intrinsics; 'all' for every one")


def main(args: argparse.Namespace) -> int:
    if args.inlier_floor < 0:
        raise ConfigError(f"--inlier-floor {args.inlier_floor:g}: expected 0 (off) or a positive inlier count")
    loaded = [load_run(r) for r in args.runs]
    for line in different_pairs_warnings(loaded, args.runs):
        print(f"warning: {line}", file=sys.stderr)
    labels = _labels([cfg for _, cfg, _ in loaded])
    metrics = METRICS if args.metrics.strip() == "all" else tuple(m.strip() for m in args.metrics.split(",") if m.strip())
    text = tables([(lab, pairs) for lab, (_, _, pairs) in zip(labels, loaded)], args.format, tuple(args.thresholds),
                  args.inlier_floor, metrics)
    if args.output:
        from bench.store import atomic_write

        atomic_write(Path(args.output), text)
    else:
        sys.stdout.write(text)
    return 0
