"""The kornia front ends: contract, known answers, empty input, gradients, devices."""

import warnings

import cv2
import numpy as np
import pytest
import torch

import bench
from bench.registry import try_get
from tests.conftest import textured_rgb

KORNIA = ["kornia-sift", "kornia-hessian"]
SHIFT = (5, 3)
H, W = 128, 160


def gray_pair(shift=SHIFT, seed=0):
    img = cv2.cvtColor(textured_rgb(H, W, seed), cv2.COLOR_RGB2GRAY)
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    return img, cv2.warpAffine(img, M, (W, H), borderMode=cv2.BORDER_REFLECT)


@pytest.fixture(scope="module")
def matchers():
    return {name: bench.matcher(name, max_features=500, device="cpu") for name in KORNIA}


@pytest.fixture(scope="module")
def shifted_results(matchers):
    a, b = gray_pair()
    return {name: m.match(a, b) for name, m in matchers.items()}


@pytest.mark.parametrize("name", KORNIA)
class TestKorniaMatchers:
    def test_features_shapes(self, name, matchers):
        a, _ = gray_pair()
        x = torch.from_numpy(np.stack([a, a[::-1].copy()])).float()[:, None] / 255
        feats = matchers[name].features(x)
        assert len(feats) == 2
        for f in feats:
            n = len(f)
            assert 50 <= n <= 500
            assert f.xy.shape == (n, 2) and f.scores.shape == (n,) and f.descriptors.shape == (n, 128)
            assert (f.xy[:, 0] >= 0).all() and (f.xy[:, 0] < W).all() and (f.xy[:, 1] < H).all()

    def test_result_contract(self, name, shifted_results):
        r = shifted_results[name]
        assert r.keypoints1.shape[1] == 2 and r.keypoints1.dtype == np.float32
        assert r.matches.shape[1] == 2 and r.matches.dtype == np.int64
        assert r.inlier_mask.dtype == bool and len(r.inlier_mask) == r.num_matches
        assert r.model is not None and r.model.shape == (3, 3)
        assert r.matches[:, 0].max() < len(r.keypoints1) and r.matches[:, 1].max() < len(r.keypoints2)

    def test_shifted_copy_matches_itself(self, name, matchers, shifted_results):
        good = shifted_results[name]
        assert good.num_inliers >= 40, good.num_inliers
        p1, p2 = good.inlier_points()
        assert np.median(np.abs(p2 - p1 - np.array(SHIFT)), axis=0).max() < 1.0
        other = cv2.cvtColor(textured_rgb(H, W, seed=7), cv2.COLOR_RGB2GRAY)
        assert matchers[name].match(gray_pair()[0], other).num_inliers < good.num_inliers / 3

    def test_featureless_and_black_give_zero(self, name, matchers):
        for value in (0, 128):
            flat = np.full((H, W), value, np.uint8)
            r = matchers[name].match(flat, flat)
            assert len(r.keypoints1) == 0 and r.num_matches == 0 and r.num_inliers == 0

    def test_too_small_gives_zero_with_warning(self, name, matchers):
        tiny = np.full((8, 8), 128, np.uint8)
        with pytest.warns(UserWarning, match="smaller than the minimum"):
            assert matchers[name].match(tiny, tiny).num_inliers == 0

    def test_deterministic_for_a_seed(self, name, shifted_results):
        again = bench.matcher(name, seed=0, max_features=500, device="cpu").match(*gray_pair())
        first = shifted_results[name]
        np.testing.assert_array_equal(again.keypoints1, first.keypoints1)
        np.testing.assert_array_equal(again.matches, first.matches)
        np.testing.assert_array_equal(again.inlier_mask, first.inlier_mask)

    def test_gradient_reaches_the_image(self, name, matchers):
        a, _ = gray_pair()
        x = (torch.from_numpy(a).float()[None, None] / 255).requires_grad_()
        (f,) = matchers[name].features(x)
        (f.descriptors.sum() + f.scores.sum()).backward()
        assert torch.isfinite(x.grad).all()
        # every keypoint's neighbourhood receives gradient, not just a few pixels
        assert (x.grad != 0).float().mean() > 0.2


def test_batch_equals_one_pair_at_a_time(matchers):
    m = matchers["kornia-hessian"]
    a, b = gray_pair()
    c, d = gray_pair((2, -4), seed=3)
    small = np.full((8, 8), 9, np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        batch = m.match_batch([(a, b), (small, small), (c, d), (a[:96], b[:96])])
        single = [m.match(a, b), m.match(small, small), m.match(c, d), m.match(a[:96], b[:96])]
    for got, want in zip(batch, single):
        np.testing.assert_allclose(got.keypoints1, want.keypoints1, atol=1e-3)
        np.testing.assert_array_equal(got.matches, want.matches)
        assert got.num_inliers == want.num_inliers


def test_per_image_step_and_cache_give_the_same_result(matchers, shifted_results):
    from bench.matching import FeatureCache

    m = matchers["kornia-sift"]
    a, b = gray_pair()
    assert m.splits()
    cache = FeatureCache(m)
    for _ in range(2):
        r = m.match(a, b, cache=cache)
        np.testing.assert_array_equal(r.matches, shifted_results["kornia-sift"].matches)
        np.testing.assert_array_equal(r.inlier_mask, shifted_results["kornia-sift"].inlier_mask)
    assert cache.extractions == 2 and cache.hits == 2


def test_scale_space_detector_option():
    m = bench.matcher("kornia-sift", max_features=500, device="cpu", detector="scale-space")
    assert m.batched_extract
    assert m.match(*gray_pair()).num_inliers >= 40
    with pytest.raises(ValueError, match="detector 'nope' unknown"):
        bench.matcher("kornia-sift", detector="nope")


def test_flags_and_weight_needing_model_unavailable(tmp_path, monkeypatch):
    for name in KORNIA:
        cls, err = try_get("matcher", name)
        assert err is None and cls.differentiable and cls.availability() is None
    monkeypatch.setattr(torch.hub, "get_dir", lambda: str(tmp_path))
    cls, _ = try_get("matcher", "kornia-dog-hardnet")
    reason = cls.availability()
    assert reason and "HardNet weights" in reason and str(tmp_path) in reason and "never downloads" in reason
    with pytest.raises(RuntimeError, match="not available here: HardNet weights"):
        bench.matcher("kornia-dog-hardnet")


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="ratio must be in"):
        bench.matcher("kornia-hessian", ratio=0.0)
    with pytest.raises(ValueError, match="response 'dog' unknown"):
        bench.matcher("kornia-hessian", response="dog")


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_matches_cpu():
    a, b = gray_pair()
    cpu = bench.matcher("kornia-hessian", max_features=500, device="cpu").match(a, b)
    gpu_matcher = bench.matcher("kornia-hessian", max_features=500, device="cuda")
    assert gpu_matcher.device.type == "cuda"
    gpu = gpu_matcher.match(a, b)
    assert gpu.info["device"].startswith("cuda")
    assert abs(gpu.num_inliers - cpu.num_inliers) <= 0.1 * cpu.num_inliers
