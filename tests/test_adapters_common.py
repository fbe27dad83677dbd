"""Shared pieces of the adapter tests (a deterministic fake matcher, image writers) and
tests of the adapters' shared helpers."""

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from bench.adapters import camera_centres, geodetic_to_enu
from bench.matching import Matcher, MatchResult
from bench.registry import register

SPEC_DIR = Path(__file__).resolve().parents[1] / "datasets_spec"


@register("matcher", "fixture-count")
class FixtureCount(Matcher):
    """Inlier count = the query image's top-left gray level, so a fixture decides which
    frames localize. Inliers sit on a grid at the same pixels in both images (identity)."""

    description = "test double: inliers = gray level of image 2 at (0, 0)"

    def _match(self, img1, img2):
        n = int(img2[0, 0])
        h, w = img1.shape
        xs = np.linspace(1, w - 2, max(n, 1))[:n]
        pts = np.stack([xs, np.full(n, h / 2)], 1).astype(np.float32)
        return MatchResult.from_point_matches(pts, pts.copy(), np.ones(n, bool))


def write_level(path: Path, level: int, size=(24, 32), bgr=True) -> None:
    """A uniform image whose gray value is ``level`` (so FixtureCount reports ``level`` inliers)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    img = np.full((*size, 3), level, np.uint8) if bgr else np.full(size, level, np.uint8)
    assert cv2.imwrite(str(path), img), path


def run(ds, tmp_path, matcher="fixture-count", transform="gray", **kw) -> tuple[pd.DataFrame, pd.DataFrame]:
    """``bench.run`` with one worker; returns (pairs, summary)."""
    import bench

    df = bench.run(matcher, transform, ds, workers=0, out=tmp_path / "results", progress=False, verbose=False, **kw)
    summary = pd.read_csv(Path(df.attrs["run_dir"]) / "summary.csv", dtype={"sequence": str})
    return df, summary


def summary_row(summary: pd.DataFrame, sequence: str, conditions: str) -> pd.Series:
    rows = summary[(summary["sequence"].astype(str) == sequence) & (summary["conditions"] == conditions)]
    assert len(rows) == 1, summary
    return rows.iloc[0]


def test_fixture_matcher_reports_gray_level(tmp_path):
    write_level(tmp_path / "a.png", 37)
    gray = cv2.imread(str(tmp_path / "a.png"), cv2.IMREAD_GRAYSCALE)
    assert FixtureCount().match(gray, gray).num_inliers == 37


def test_camera_centres_invert_world_to_camera():
    rng = np.random.default_rng(0)
    R, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    c = np.array([4.0, -2.0, 7.5])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ c
    np.testing.assert_allclose(camera_centres(T[None]), c[None], atol=1e-12)
    np.testing.assert_allclose(np.linalg.inv(T)[:3, 3], c, atol=1e-12)


def test_enu_distances_in_metres():
    # At 51.75 N (Oxford) one arc-second of latitude is M*pi/180/3600 = 30.906 m (meridian
    # radius M) and one of longitude N*cos(lat)*pi/180/3600 = 19.183 m (normal radius N).
    lat0, lon0 = 51.75, -1.25
    enu = geodetic_to_enu([lat0, lat0 + 1 / 3600, lat0], [lon0, lon0, lon0 + 1 / 3600], None, (lat0, lon0, 0.0))
    np.testing.assert_allclose(enu[0], 0, atol=1e-9)
    assert enu[1, 1] == pytest.approx(30.906, abs=0.005) and abs(enu[1, 0]) < 1e-6
    assert enu[2, 0] == pytest.approx(19.183, abs=0.005) and abs(enu[2, 1]) < 0.01
