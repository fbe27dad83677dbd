"""Metrics of the paper: inlier statistics (Table I) and maximum distance on dead
reckoning (Table II), plus ground-truth checks for pairs that have ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from bench.config import ConfigError

DEFAULT_THRESHOLDS = (10, 20, 30)


def max_dead_reckoning(inliers: np.ndarray, positions: np.ndarray, threshold: int) -> float:
    """Longest distance (metres) driven on dead reckoning along a traversal.

    A frame localizes when ``inliers >= threshold``. For every run of consecutive
    failing frames, the distance is measured along the path from the last frame that
    localized before the run to the last frame of the run; a run at the start is
    measured from the first frame. The result is the maximum over runs, 0 when every
    frame localizes.

    Args:
        inliers: ``(N,)`` inlier counts in traversal order.
        positions: ``(N, D)`` positions in metres, same order.
        threshold: minimum inliers for a frame to localize.
    """
    inliers = np.asarray(inliers)
    if len(inliers) == 0:
        return 0.0
    positions = np.asarray(positions, float).reshape(len(inliers), -1)
    step = np.linalg.norm(np.diff(positions, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(step)])  # arc length at each frame
    ok = inliers >= threshold
    best = 0.0
    last_ok = 0  # index the current run is measured from
    for i in range(len(ok)):
        if ok[i]:
            last_ok = i
        else:
            best = max(best, along[i] - along[last_ok])
    return float(best)


def summarize(pairs: pd.DataFrame) -> pd.DataFrame:
    """Inlier statistics per (sequence, conditions): mean, std, median, quartiles, n."""
    groups = pairs.groupby(["sequence", "conditions"], sort=False)
    out = groups["inliers"].agg(
        n="count", mean="mean", std=lambda x: float(np.std(x, ddof=0)), median="median",
        q25=lambda x: float(np.percentile(x, 25)), q75=lambda x: float(np.percentile(x, 75)),
        min="min", max="max",
    ).reset_index()
    out["mean_matches"] = groups["matches"].mean().values
    if "gt_consistent" in pairs:
        # Pooled over the group's inliers (a pair with 0 inliers has no fraction):
        # the share of all inliers that agree with the ground truth.
        out["gt_consistent"] = groups.apply(lambda g: _pooled(g, "gt_consistent"), include_groups=False).values
        if "gt_error_px" in pairs:
            out["gt_error_px"] = groups.apply(lambda g: _pooled(g, "gt_error_px"), include_groups=False).values
    return out


def _pooled(group: pd.DataFrame, column: str) -> float:
    """Inlier-weighted mean of a per-pair ground-truth column; NaN without inliers."""
    ok = group[column].notna() & (group["inliers"] > 0)
    w = group.loc[ok, "inliers"].to_numpy(float)
    return float(np.dot(group.loc[ok, column].to_numpy(float), w) / w.sum()) if w.sum() > 0 else float("nan")


def dead_reckoning_table(pairs: pd.DataFrame, thresholds=DEFAULT_THRESHOLDS) -> pd.DataFrame:
    """Maximum distance on dead reckoning per (sequence, conditions) and threshold.

    Needs the columns ``query_index`` and ``qx, qy, qz`` (query positions, metres);
    groups without positions are left out.
    """
    rows = []
    have = pairs.dropna(subset=["qx"]) if "qx" in pairs else pairs.iloc[0:0]
    for (seq, cond), grp in have.groupby(["sequence", "conditions"], sort=False):
        grp = grp.sort_values("query_index")
        pos = grp[["qx", "qy", "qz"]].to_numpy(float)
        row = {"sequence": seq, "conditions": cond, "length_m": max_dead_reckoning(np.zeros(len(grp)), pos, 1)}
        for t in thresholds:
            row[f"max_dr_{t}"] = max_dead_reckoning(grp["inliers"].to_numpy(), pos, t)
        rows.append(row)
    return pd.DataFrame(rows)


def scaled_homography(H: np.ndarray, native1: tuple[int, int], used1: tuple[int, int],
                      native2: tuple[int, int], used2: tuple[int, int]) -> np.ndarray:
    """``H`` (native image-1 pixels -> native image-2 pixels) for resized images.

    Sizes are ``(H, W)``; ``H' = S2 H S1^-1`` with ``S = diag(W'/W, H'/H, 1)``.
    """
    s1 = np.diag([used1[1] / native1[1], used1[0] / native1[0], 1.0])
    s2 = np.diag([used2[1] / native2[1], used2[0] / native2[0], 1.0])
    return s2 @ H @ np.linalg.inv(s1)


def homography_errors(H: np.ndarray, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` pixel distance between ``H pts1`` and ``pts2``."""
    if len(pts1) == 0:
        return np.zeros(0)
    p = np.c_[pts1, np.ones(len(pts1))] @ H.T
    return np.linalg.norm(p[:, :2] / p[:, 2:3] - pts2, axis=1)


def _require_file(path: Path, expected: str) -> None:
    if not Path(path).is_file():
        raise ConfigError(f"{path}: file not found; expected {expected}")


def read_homography(path: Path) -> np.ndarray:
    """``(3, 3)`` from a whitespace-separated text file of 9 numbers (HPatches ``H_1_k``)."""
    _require_file(path, "a 3x3 homography: 9 whitespace-separated numbers, row-major (x2 ~ H x1)")
    try:
        values = np.array(path.read_text().split(), float)
    except ValueError:
        raise ConfigError(f"{path}: cannot parse as numbers; expected a 3x3 homography (9 numbers, row-major)") from None
    if values.size != 9:
        raise ConfigError(f"{path}: {values.size} numbers; expected 9 (a 3x3 homography, row-major). "
                          "Is the file cut short?")
    return values.reshape(3, 3)


def read_correspondences(path: Path) -> np.ndarray:
    """``(K, 4)`` ``x1 y1 x2 y2`` rows (WxBS ``corrs.txt``); extra columns are ignored."""
    _require_file(path, "point correspondences, one 'x1 y1 x2 y2' line per point (native pixels)")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        tokens = line.replace(",", " ").split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected numbers 'x1 y1 x2 y2', got {line.strip()!r}") from None
        if len(values) < 4:
            raise ConfigError(f"{path}:{lineno}: {len(values)} numbers; expected 4 (x1 y1 x2 y2)")
        rows.append(values[:4])
    if not rows:
        raise ConfigError(f"{path}: no correspondences; expected one 'x1 y1 x2 y2' line per point")
    return np.array(rows)


def ground_truth_metrics(gt: dict | None, pts1: np.ndarray, pts2: np.ndarray, native1, used1, native2, used2,
                         threshold_px: float = 3.0) -> dict:
    """Fraction of inliers within ``threshold_px`` of the ground truth, and the mean and
    median ground-truth error of all inliers (pixels).

    ``gt["type"]``: ``identity`` or ``homography`` (``gt["file"]`` a 3x3 text matrix);
    ``correspondences`` (lines ``x1 y1 x2 y2``): an inlier is consistent when some
    ground-truth correspondence lies within ``threshold_px`` in both images.
    """
    if not gt:
        return {}
    kind = gt["type"]
    if kind in ("identity", "homography"):
        H = np.eye(3) if kind == "identity" else read_homography(Path(gt["file"]))
        err = homography_errors(scaled_homography(H, native1, used1, native2, used2), pts1, pts2)
    elif kind == "correspondences":
        c = read_correspondences(Path(gt["file"]))
        s1 = np.array([used1[1] / native1[1], used1[0] / native1[0]])
        s2 = np.array([used2[1] / native2[1], used2[0] / native2[0]])
        g1, g2 = c[:, :2] * s1, c[:, 2:4] * s2
        if len(pts1) and len(g1):
            d = np.maximum(np.linalg.norm(pts1[:, None] - g1[None], axis=2), np.linalg.norm(pts2[:, None] - g2[None], axis=2))
            err = d.min(axis=1)
        else:
            err = np.zeros(0)
    else:
        raise ValueError(f"unknown ground-truth type {kind!r}")
    ok = err <= threshold_px
    nan = float("nan")
    return {
        "gt_consistent": float(ok.mean()) if len(err) else nan,
        "gt_error_px": float(err.mean()) if len(err) else nan,
        "gt_median_error_px": float(np.median(err)) if len(err) else nan,
    }

