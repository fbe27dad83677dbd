"""Detect once, match many: the split matcher contract, the feature cache and the scheduler."""

from __future__ import annotations

import textwrap

import cv2
import numpy as np
import pandas as pd
import pytest

import bench
from bench.matching import FeatureCache, Matcher, MatchResult
from tests.conftest import textured_rgb
from tests.test_run import write_routes


def _grays(n=4, seed=0):
    base = cv2.cvtColor(textured_rgb(192, 256 + 8 * n, seed=seed), cv2.COLOR_RGB2GRAY)
    return [np.ascontiguousarray(base[:, 8 * k: 8 * k + 256]) for k in range(n)]


def _same(a: MatchResult, b: MatchResult) -> None:
    np.testing.assert_array_equal(a.keypoints1, b.keypoints1)
    np.testing.assert_array_equal(a.keypoints2, b.keypoints2)
    np.testing.assert_array_equal(a.matches, b.matches)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)
    if a.model is None or b.model is None:
        assert a.model is None and b.model is None
    else:
        np.testing.assert_array_equal(a.model, b.model)


class TestSplitMatchers:
    @pytest.mark.parametrize("name", ["orb", "sift", "viso2"])
    def test_cached_results_equal_uncached(self, name):
        """Every pair of a star and a chain over 4 images: same result with and without the
        cache, and each distinct image detected once."""
        m = bench.matcher(name)
        assert m.splits()
        imgs = _grays()
        cache = FeatureCache(m)
        pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (2, 3), (3, 0)]
        for i, j in pairs:
            want = m.match(imgs[i], imgs[j])
            got = m.match(imgs[i].copy(), imgs[j].copy(), cache=cache)  # same bytes, other arrays
            _same(got, want)
            assert got.num_inliers > 20
        assert cache.extractions == 4 and cache.hits == 2 * len(pairs) - 4

    def test_extract_then_match_features_is_match(self):
        m = bench.matcher("viso2")
        a, b = _grays(2)
        res = m.match_features(m.extract(a), m.extract(b))
        _same(res, m.match(a, b))
        assert res.info["inliers"] == res.num_inliers

    def test_pair_checks_still_apply_with_a_cache(self):
        from bench.matching import InputError

        m = bench.matcher("orb")
        a, b = _grays(2)
        cache = FeatureCache(m)
        with pytest.raises(InputError, match="differ in size"):
            m.match(a, b[:, :200], cache=cache)
        with pytest.warns(UserWarning, match="smaller than the minimum"):
            assert m.match(a[:20, :20], b[:20, :20], cache=cache).num_inliers == 0
        with pytest.raises(InputError, match="2-D uint8"):
            m.extract(a.astype(np.float32))
        assert cache.extractions == 0


class _WholeOnly(Matcher):
    name = "whole-only"

    def _match(self, img1, img2):
        n = int(min(img1.mean(), img2.mean()))
        pts = np.zeros((n, 2), np.float32)
        return MatchResult.from_point_matches(pts, pts, np.ones(n, bool))


def test_plugin_with_only_match_ignores_the_cache():
    m = _WholeOnly()
    a, b = _grays(2)
    cache = FeatureCache(m)
    assert not m.splits()
    assert m.match(a, b, cache=cache).num_inliers == int(min(a.mean(), b.mean()))
    assert cache.extractions == 0
    with pytest.raises(NotImplementedError, match="no per-image step"):
        m.extract(a)


def test_cache_keys_on_bytes_and_drops_least_recent():
    m = bench.matcher("orb")
    imgs = _grays(3)
    cache = FeatureCache(m, size=2)
    for k in (0, 1, 0, 2):  # 2 evicts 1 (0 was used more recently)
        cache.features(imgs[k])
    assert (cache.extractions, cache.hits) == (3, 1)
    cache.features(imgs[0])
    cache.features(imgs[1])
    assert (cache.extractions, cache.hits) == (4, 2)
    changed = imgs[0].copy()
    changed[0, 0] ^= 1
    cache.features(changed)  # one changed pixel is another image
    assert cache.extractions == 5


class TestAffinityUnits:
    def test_chain_keeps_shared_images_together(self):
        from bench.schedule import affinity_units

        # Consecutive frames pair up, and every frame is also matched against 3 other conditions.
        pairs = [(f"c{i}", f"c{i + 1}") for i in range(40)] + [(f"c{i}", f"q{k}{i}") for k in range(3) for i in range(40)]
        units = affinity_units(pairs, lambda p: p, workers=2)
        flat = [i for u in units for i in u]
        assert sorted(flat) == list(range(len(pairs)))
        assert len(units) >= 8 and max(len(u) for u in units) <= 64
        # Detections if each unit has its own cache: close to the number of distinct images.
        detections = sum(len({img for i in u for img in pairs[i]}) for u in units)
        distinct = len({img for p in pairs for img in p})
        assert detections <= distinct + 2 * len(units) < 1.2 * distinct
        # In input order, the same units would have cost far more.
        naive = sum(len({img for i in range(s, min(s + len(units[0]), len(pairs))) for img in pairs[i]})
                    for s in range(0, len(pairs), len(units[0])))
        assert naive > 1.4 * distinct

    def test_unrelated_items_keep_input_order(self):
        from bench.schedule import affinity_units

        units = affinity_units(list(range(10)), lambda i: [i], workers=1, units_per_worker=3, min_unit=1)
        assert [i for u in units for i in u] == list(range(10)) and [len(u) for u in units] == [4, 4, 2]

    def test_empty(self):
        from bench.schedule import affinity_units

        assert affinity_units([], lambda p: p, workers=2) == []


ORB_WHOLE = '''
from bench.registry import register
from matchers.orb import ORB

@register("matcher", "orb-whole")
class OrbWhole(ORB):
    """ORB without the per-image step: every pair detects both images."""

    @classmethod
    def splits(cls):
        return False

    def _match(self, img1, img2):
        return self._match_features(self._extract(img1), self._extract(img2))
'''


def test_run_results_equal_without_cache(tmp_path):
    """A run with the per-image cache (2 workers, pairs grouped by image) gives the same
    per-pair records as one that detects both images of every pair, with fewer detections."""
    spec = write_routes(tmp_path / "data", conditions=("day", "dusk", "dawn"), frames=8)
    spec.write_text(spec.read_text().replace('condition_pairs = [["day", "day"], ["day", "dusk"]]',
                                             'condition_pairs = [["day", "day"], ["day", "dusk"], ["day", "dawn"]]'))
    plugin = tmp_path / "orb_whole.py"
    plugin.write_text(textwrap.dedent(ORB_WHOLE))
    kw = {"progress": False, "verbose": False, "plugins": (str(plugin),)}
    cached = bench.run("orb", "gray", str(spec), workers=2, out=tmp_path / "a", **kw).set_index("pair_id")
    whole = bench.run("orb-whole", "gray", str(spec), workers=0, out=tmp_path / "b", **kw).set_index("pair_id")
    cols = ["inliers", "matches", "keypoints1", "keypoints2"]
    assert len(cached) == 21 and cached["inliers"].sum() > 0
    pd.testing.assert_frame_equal(cached.sort_index()[cols], whole.sort_index()[cols])
    assert (whole["extractions"] == 2).all()
    # 22 distinct images in 21 pairs; units of 8 pairs each detect their own images once.
    assert cached["extractions"].sum() <= 22 + 2 * 3
