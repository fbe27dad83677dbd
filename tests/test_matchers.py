
import cv2
import numpy as np
import pytest

import bench
from bench.config import ConfigError
from bench.matching import InputError
from bench.registry import UnknownNameError
from tests.conftest import textured_rgb

OPENCV = ["orb", "sift", "akaze", "brisk"]


def gray_pair(shift=(5, 3), seed=0):
    img = cv2.cvtColor(textured_rgb(192, 256, seed), cv2.COLOR_RGB2GRAY)
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    return img, cv2.warpAffine(img, M, (256, 192), borderMode=cv2.BORDER_REFLECT)


@pytest.mark.parametrize("name", OPENCV)
class TestOpenCVMatchers:
    def test_shifted_texture_matches_and_random_pair_does_not(self, name):
        m = bench.matcher(name)
        a, b = gray_pair()
        good = m.match(a, b)
        assert good.num_inliers >= 40, good.num_inliers
        # inliers really follow the applied shift (up to the RANSAC threshold)
        p1, p2 = good.inlier_points()
        assert np.median(np.abs(p2 - p1 - np.array([5, 3]))) < 1.0
        other = cv2.cvtColor(textured_rgb(192, 256, seed=7), cv2.COLOR_RGB2GRAY)
        bad = m.match(a, other)
        assert bad.num_inliers < good.num_inliers / 3

    def test_result_contract(self, name):
        r = bench.matcher(name).match(*gray_pair())
        assert r.keypoints1.shape[1] == 2 and r.matches.shape[1] == 2
        assert r.inlier_mask.dtype == bool and len(r.inlier_mask) == r.num_matches
        assert r.model is not None and r.model.shape == (3, 3)

    def test_all_black_gives_zero(self, name):
        z = np.zeros((192, 256), np.uint8)
        assert bench.matcher(name).match(z, z).num_inliers == 0

    def test_too_small_gives_zero_with_warning(self, name):
        tiny = np.full((8, 8), 128, np.uint8)
        with pytest.warns(UserWarning, match="smaller than the minimum"):
            assert bench.matcher(name).match(tiny, tiny).num_inliers == 0


def test_deterministic_for_a_seed():
    a, b = gray_pair((2.5, 1.5))
    r1 = bench.matcher("orb", seed=3).match(a, b)
    r2 = bench.matcher("orb", seed=3).match(a, b)
    np.testing.assert_array_equal(r1.inlier_mask, r2.inlier_mask)


def test_ransac_method_selectable():
    a, b = gray_pair()
    assert bench.matcher("orb", ransac_method="USAC_MAGSAC").match(a, b).num_inliers >= 40
    with pytest.raises(ValueError, match="USAC_MAGSAC"):
        bench.matcher("orb", ransac_method="NOPE").match(a, b)


def test_input_validation():
    m = bench.matcher("orb")
    a, _ = gray_pair()
    with pytest.raises(InputError, match="differ in size"):
        m.match(a, a[:100])
    with pytest.raises(InputError, match="2-D uint8"):
        m.match(np.dstack([a] * 3), np.dstack([a] * 3))
    with pytest.raises(InputError, match="2-D uint8"):
        m.match(a.astype(np.float32), a.astype(np.float32))


def test_invalid_option_lists_valid_keys():
    with pytest.raises(ConfigError, match=r"unknown option 'max_feature'.*max_features \(default 2000\)"):
        bench.matcher("orb", max_feature=10)
    with pytest.raises(ConfigError, match="expected int"):
        bench.matcher("orb", max_features="many")


def test_unknown_matcher_suggests_close_names():
    with pytest.raises(UnknownNameError, match="Did you mean: orb"):
        bench.matcher("orbb")


def test_surf_reports_why_unavailable():
    from matchers.surf import SURF

    reason = SURF.availability()
    if reason is None:
        pytest.skip("this OpenCV build has SURF")
    assert "nonfree" in reason and "OPENCV_ENABLE_NONFREE" in reason
    with pytest.raises(RuntimeError, match="not available here"):
        bench.matcher("surf")
