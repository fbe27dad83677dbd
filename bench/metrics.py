"""Metrics of the paper: inlier statistics (Table I) and maximum distance on dead
reckoning (Table II), plus ground-truth checks for pairs that have ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from bench.config import ConfigError
from bench.geometry import (
    LOCALISED_DEG,
    POSE_AUC_THRESHOLDS,
    SAMPSON_THRESHOLD_PX,
    pose_auc,
    pose_match_errors,
    pose_metrics,
    transfer_errors,
)

if TYPE_CHECKING:
    from bench.datasets import Pair

DEFAULT_THRESHOLDS = (10, 20, 30)
#: An inlier of a pairs dataset agrees with its ground truth when its error (transfer distance
#: under the homography, or distance to the epipolar lines of the clicked correspondences) is
#: at most this many pixels, as in the HPatches evaluations. Route pairs use the Sampson
#: threshold of :data:`bench.geometry.SAMPSON_THRESHOLD_PX`.
GT_THRESHOLD_PX = 3.0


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


def failed_mask(pairs: pd.DataFrame) -> pd.Series:
    """True for rows of pairs that failed (a non-empty ``error``): they have no counts."""
    if "error" not in pairs:
        return pd.Series(False, index=pairs.index)
    return pairs["error"].fillna("").astype(str).str.len() > 0


def summarize(pairs: pd.DataFrame, count: str = "inliers") -> pd.DataFrame:
    """Statistics of ``count`` per (sequence, conditions): mean, std, median, quartiles, n.

    ``count``: ``inliers`` (Table I) or ``verified_inliers`` (the inliers consistent with
    the true geometry, where the dataset has it). Failed pairs (rows with an ``error``)
    are left out of the statistics and counted in the column ``failed`` (present when
    any pair failed); ``n`` counts evaluated pairs. Ground-truth and pose columns are
    added where the pairs have them (see :func:`pose_summary`).
    """
    failed = failed_mask(pairs)
    out = _summarize_ok(pairs[~failed], count)
    if failed.any():
        counts = pairs[failed].groupby(["sequence", "conditions"], sort=False).size().rename("failed").reset_index()
        out = out.merge(counts, on=["sequence", "conditions"], how="outer", sort=False)
        out["failed"] = out["failed"].fillna(0).astype(int)
        out["n"] = out["n"].fillna(0).astype(int)
    return out


def _summarize_ok(pairs: pd.DataFrame, count: str = "inliers") -> pd.DataFrame:
    groups = pairs.groupby(["sequence", "conditions"], sort=False)
    out = groups[count].agg(
        n="count", mean="mean", std=lambda x: float(np.std(x, ddof=0)), median="median",
        q25=lambda x: float(np.percentile(x, 25)), q75=lambda x: float(np.percentile(x, 75)),
        min="min", max="max",
    ).reset_index()
    out["mean_matches"] = groups["matches"].mean().values
    if "verified_inliers" in pairs and count != "verified_inliers":
        out["mean_verified"] = groups["verified_inliers"].mean().values
    if "gt_consistent" in pairs:
        # Pooled over the group's inliers (a pair with 0 inliers has no fraction):
        # the share of all inliers that agree with the ground truth.
        out["gt_consistent"] = groups.apply(lambda g: _pooled(g, "gt_consistent"), include_groups=False).values
        if "gt_error_px" in pairs:
            out["gt_error_px"] = groups.apply(lambda g: _pooled(g, "gt_error_px"), include_groups=False).values
    if "pose_error_deg" in pairs:
        out = out.merge(pose_summary(pairs), on=["sequence", "conditions"], how="left", sort=False)
    return out


def pose_summary(pairs: pd.DataFrame, thresholds=POSE_AUC_THRESHOLDS) -> pd.DataFrame:
    """Relative-pose figures per (sequence, conditions) from the per-pair ``pose_error_deg``
    and ``pose_failed`` columns: ``pose_auc_<t>`` (:func:`bench.geometry.pose_auc`, a failed
    pose counting as an infinite error), ``localised`` (share of pairs whose pose error is
    within :data:`bench.geometry.LOCALISED_DEG`), the median rotation and translation-
    direction errors of the poses found, and ``pose_failures``."""
    rows = []
    # A pair with no pose_failed entry had no pose to score (no baseline), so is left out.
    scored = pairs[~failed_mask(pairs) & pairs["pose_failed"].notna()]
    for (seq, cond), g in scored.groupby(["sequence", "conditions"], sort=False):
        err = g["pose_error_deg"].to_numpy(float)
        failed = g["pose_failed"].astype(str).str.lower().isin(["true", "1"]).to_numpy() | np.isnan(err)
        err = np.where(failed, np.inf, err)
        row = {"sequence": seq, "conditions": cond}
        row.update({f"pose_auc_{t:g}": a for t, a in zip(thresholds, pose_auc(err, thresholds))})
        row["localised"] = float(np.mean(err <= LOCALISED_DEG)) if len(err) else float("nan")
        row["median_rot_error_deg"] = float(g["rot_error_deg"][~failed].median()) if (~failed).any() else float("nan")
        row["median_trans_error_deg"] = float(g["trans_error_deg"][~failed].median()) if (~failed).any() else float("nan")
        row["pose_failures"] = int(failed.sum())
        rows.append(row)
    return pd.DataFrame(rows, columns=["sequence", "conditions", *(f"pose_auc_{t:g}" for t in thresholds), "localised",
                                       "median_rot_error_deg", "median_trans_error_deg", "pose_failures"])


def _pooled(group: pd.DataFrame, column: str) -> float:
    """Inlier-weighted mean of a per-pair ground-truth column; NaN without inliers."""
    ok = group[column].notna() & (group["inliers"] > 0)
    w = group.loc[ok, "inliers"].to_numpy(float)
    return float(np.dot(group.loc[ok, column].to_numpy(float), w) / w.sum()) if w.sum() > 0 else float("nan")


def dead_reckoning_table(pairs: pd.DataFrame, thresholds=DEFAULT_THRESHOLDS, count: str = "inliers") -> pd.DataFrame:
    """Maximum distance on dead reckoning per (sequence, conditions) and threshold.

    A frame localizes when its ``count`` (``inliers``, or ``verified_inliers``: only the
    inliers consistent with the true geometry) reaches the threshold. Needs the columns
    ``query_index`` and ``qx, qy, qz`` (query positions, metres); groups without
    positions are left out.
    """
    rows = []
    pairs = pairs[~failed_mask(pairs)]  # a failed pair has no count: not a frame that failed to localize
    have = pairs.dropna(subset=["qx"]) if "qx" in pairs and count in pairs else pairs.iloc[0:0]
    for (seq, cond), grp in have.groupby(["sequence", "conditions"], sort=False):
        grp = grp.sort_values("query_index")
        pos = grp[["qx", "qy", "qz"]].to_numpy(float)
        row = {"sequence": seq, "conditions": cond, "length_m": max_dead_reckoning(np.zeros(len(grp)), pos, 1)}
        for t in thresholds:
            row[f"max_dr_{t}"] = max_dead_reckoning(grp[count].to_numpy(), pos, t)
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


def _require_file(path: Path, expected: str) -> None:
    if not Path(path).is_file():
        raise ConfigError(f"{path}: file not found; expected {expected}")


def _number_lines(path: Path) -> list[tuple[int, str, list[float]]]:
    """``(line number, text, numbers)`` of each non-blank, non-comment line (commas or
    whitespace between numbers); a token that is not a number, NaN or infinity is an
    error naming the file and line."""
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read as text ({exc}); expected numbers, one row per line") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        tokens = line.replace(",", " ").split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected numbers, got {line.strip()!r}") from None
        if not all(np.isfinite(values)):
            raise ConfigError(f"{path}:{lineno}: {line.strip()!r} holds NaN or infinity; every value must be a finite number")
        rows.append((lineno, line, values))
    return rows


def read_homography(path: Path) -> np.ndarray:
    """``(3, 3)`` from a text file of 9 numbers, row-major (HPatches ``H_1_k``, ``x2 ~ H x1``).

    NaN, infinity and a singular matrix (all zeros, a rank-deficient row) are errors
    naming the file (and the line, for a bad value): such a matrix maps no point, and
    every inlier would silently score as wrong."""
    path = Path(path)
    _require_file(path, "a 3x3 homography: 9 whitespace-separated numbers, row-major (x2 ~ H x1)")
    try:
        rows = _number_lines(path)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; expected a 3x3 homography (9 numbers, row-major)") from None
    values = np.array([v for _, _, vals in rows for v in vals], float)
    if values.size != 9:
        raise ConfigError(f"{path}: {values.size} numbers; expected 9 (a 3x3 homography, row-major). "
                          "Is the file cut short?")
    H = values.reshape(3, 3)
    if np.linalg.matrix_rank(H) < 3:
        raise ConfigError(f"{path}: the homography is singular ({'all zeros' if not H.any() else 'rank < 3'}); "
                          "expected an invertible 3x3 matrix mapping image-1 pixels to image-2 pixels")
    return H


def read_correspondences(path: Path) -> np.ndarray:
    """``(K, 4)`` ``x1 y1 x2 y2`` rows (WxBS ``corrs.txt``), native pixels.

    Exactly four finite numbers a line: a fifth column (an id in front, a score
    behind) cannot be told apart, so it is an error naming the file and line rather
    than a silent shift. ``#`` lines and blank lines are skipped."""
    path = Path(path)
    _require_file(path, "point correspondences, one 'x1 y1 x2 y2' line per point (native pixels)")
    try:
        lines = _number_lines(path)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; expected 'x1 y1 x2 y2' per line") from None
    for lineno, line, values in lines:
        if len(values) != 4:
            extra = " (an id column or a score? remove it)" if len(values) > 4 else ""
            raise ConfigError(f"{path}:{lineno}: {len(values)} numbers{extra}; expected 4 (x1 y1 x2 y2), got "
                              f"{line.strip()!r}")
    if not lines:
        raise ConfigError(f"{path}: no correspondences; expected one 'x1 y1 x2 y2' line per point")
    return np.array([values for _, _, values in lines], float)


MIN_CORRESPONDENCES = 8


def correspondence_fundamental(path: Path) -> np.ndarray:
    """``(3, 3)`` fundamental matrix (native pixels, ``x2^T F x1 = 0``) fitted by the
    normalised 8-point algorithm to every correspondence of ``path``.

    Needs at least 8 correspondences not all on one line or plane in a degenerate way;
    fewer, or a fit that fails, is an error naming the file."""
    c = read_correspondences(Path(path))
    if len(c) < MIN_CORRESPONDENCES:
        raise ConfigError(f"{path}: {len(c)} correspondences; scoring by epipolar distance needs at least "
                          f"{MIN_CORRESPONDENCES} to fit a fundamental matrix (or declare gt = 'homography')")
    return _fit_fundamental(c, str(path))


def _fit_fundamental(c: np.ndarray, where: str) -> np.ndarray:
    import cv2

    F, _ = cv2.findFundamentalMat(c[:, :2].astype(np.float64), c[:, 2:4].astype(np.float64), cv2.FM_8POINT)
    if F is None or F.shape != (3, 3) or not np.isfinite(F).all():
        raise ConfigError(f"{where}: the correspondences do not determine a fundamental matrix (degenerate: "
                          "collinear or repeated points?); check the file or declare gt = 'homography'")
    return F


def scaled_fundamental(F: np.ndarray, native1, used1, native2, used2) -> np.ndarray:
    """``F`` (native pixels) for resized images: ``F' = S2^-T F S1^-1``; sizes ``(H, W)``."""
    s1 = np.diag([used1[1] / native1[1], used1[0] / native1[0], 1.0])
    s2 = np.diag([used2[1] / native2[1], used2[0] / native2[0], 1.0])
    return np.linalg.inv(s2).T @ F @ np.linalg.inv(s1)


def epipolar_errors(F: np.ndarray, pts1: np.ndarray, pts2: np.ndarray) -> np.ndarray:
    """``(K,)`` pixels: for each match the larger of the distance of ``pts2`` to the epipolar
    line ``F x1`` and of ``pts1`` to ``F^T x2`` (symmetric, in each image's own pixels)."""
    if len(pts1) == 0:
        return np.zeros(0)
    x1 = np.c_[pts1, np.ones(len(pts1))]
    x2 = np.c_[pts2, np.ones(len(pts2))]
    l2 = x1 @ F.T  # lines in image 2
    l1 = x2 @ F  # lines in image 1
    alg = np.abs(np.sum(x2 * l2, axis=1))
    d2 = alg / np.maximum(np.hypot(l2[:, 0], l2[:, 1]), 1e-12)
    d1 = alg / np.maximum(np.hypot(l1[:, 0], l1[:, 1]), 1e-12)
    return np.maximum(d1, d2)


def ground_truth_metrics(gt: dict | None, pts1: np.ndarray, pts2: np.ndarray, native1, used1, native2, used2,
                         threshold_px: float | None = None) -> dict:
    """Ground-truth columns of one pair from its inliers ``pts1``, ``pts2`` ``(K, 2)`` (pixels
    of the images as matched; sizes ``(H, W)``): the fraction of inliers within
    ``threshold_px`` of the ground truth (default :data:`GT_THRESHOLD_PX`; route pairs
    :data:`bench.geometry.SAMPSON_THRESHOLD_PX`) (``gt_consistent``), their count
    (``verified_inliers``), and the mean and median error of all inliers.

    ``gt["type"]``: ``identity`` or ``homography`` (``gt["file"]`` a 3x3 text matrix): the
    error is the distance between ``H x1`` and ``x2``. ``correspondences`` (lines
    ``x1 y1 x2 y2``, e.g. WxBS' hand-clicked points): a fundamental matrix is fitted to
    all of them (normalised 8-point) and the error is the symmetric distance of the
    inlier to its epipolar lines, so a correct match anywhere in the image counts, not
    only one next to a clicked point. An epipolar check cannot see an error along the
    line: the fraction is an upper bound on correct matches, a point-wise check would be
    a (much lower) lower bound. ``pose`` (route pairs with camera poses and intrinsics):
    the Sampson distance to the true fundamental matrix, and the relative pose recovered
    from the inliers (:func:`bench.geometry.pose_metrics`).
    """
    if not gt:
        return {}
    if gt["type"] == "pose":
        return pose_metrics(gt, pts1, pts2, used1, used2, threshold_px or SAMPSON_THRESHOLD_PX)
    err, threshold_px = ground_truth_errors(gt, pts1, pts2, native1, used1, native2, used2, threshold_px)
    ok = err <= threshold_px
    nan = float("nan")
    return {
        "verified_inliers": int(ok.sum()),
        "gt_consistent": float(ok.mean()) if len(err) else nan,
        "gt_error_px": float(err.mean()) if len(err) else nan,
        "gt_median_error_px": float(np.median(err)) if len(err) else nan,
    }


def ground_truth_errors(gt: dict, pts1: np.ndarray, pts2: np.ndarray, native1, used1, native2, used2,
                        threshold_px: float | None = None) -> tuple[np.ndarray, float]:
    """``(errors, threshold)``: the ``(K,)`` pixel error of each match ``(pts1_k, pts2_k)``
    against the pair's ground truth ``gt`` (as :func:`ground_truth_metrics` measures it,
    sizes ``(H, W)``) and the error up to which a match is verified (``threshold_px``, by
    default :data:`GT_THRESHOLD_PX`, route pairs :data:`bench.geometry.SAMPSON_THRESHOLD_PX`):
    ``verified_inliers`` counts the inliers with ``errors <= threshold``."""
    kind = gt["type"]
    if kind == "pose":
        return pose_match_errors(gt, pts1, pts2, used1, used2), threshold_px or SAMPSON_THRESHOLD_PX
    if kind in ("identity", "homography"):
        H = np.eye(3) if kind == "identity" else read_homography(Path(gt["file"]))
        err = transfer_errors(scaled_homography(H, native1, used1, native2, used2), pts1, pts2)
    elif kind == "correspondences":
        F = correspondence_fundamental(Path(gt["file"]))
        err = epipolar_errors(scaled_fundamental(F, native1, used1, native2, used2), pts1, pts2)
    else:
        raise ValueError(f"unknown ground-truth type {kind!r}")
    return err, threshold_px or GT_THRESHOLD_PX


def check_ground_truth(pairs: list[Pair]) -> None:
    """Read every pair's ground-truth file before any matching, so a missing or
    malformed one fails the run once, naming it, instead of failing each pair; and check
    that correspondences lie inside the images they are for (a file written for
    another scale would otherwise score every inlier as wrong)."""
    from PIL import Image

    from bench.images import exif_orientation

    checked: set[tuple[str, str, str]] = set()
    for pair in pairs:
        gt = pair.gt or {}
        if not gt.get("file") or (gt["file"], pair.image1, pair.image2) in checked:
            continue
        checked.add((gt["file"], pair.image1, pair.image2))
        path = Path(gt["file"])
        if gt.get("type") == "homography":
            read_homography(path)
            continue
        if gt.get("type") != "correspondences":
            continue
        points = read_correspondences(path)
        for which, image, cols in ((1, pair.image1, slice(0, 2)), (2, pair.image2, slice(2, 4))):
            try:
                with Image.open(image) as im:
                    w, h = im.size  # the header only
            except Exception:  # noqa: BLE001, S112 - unreadable here: the pair's own evaluation reports it
                continue
            if exif_orientation(image) >= 5:  # stored sideways: read_rgb turns it upright
                w, h = h, w
            xy = points[:, cols]
            outside = (xy[:, 0] < -1) | (xy[:, 0] > w + 1) | (xy[:, 1] < -1) | (xy[:, 1] > h + 1)
            if outside.any():
                i = int(np.flatnonzero(outside)[0])
                raise ConfigError(
                    f"{path}: {int(outside.sum())} of {len(points)} points of image {which} lie outside it ({image} "
                    f"is {w}x{h}; first: row {i + 1}, ({xy[i, 0]:g}, {xy[i, 1]:g})); correspondences are pixels of "
                    "the images as stored: is the file for another scale?")
        correspondence_fundamental(path)
