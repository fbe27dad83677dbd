"""kornia-dense-sift, the fast differentiable front end: shapes, known answers, empty
input, batching, gradients (gradcheck) and the direct objective through it."""

import cv2
import numpy as np
import pytest
import torch

import bench
import matchers.kornia_dense_sift  # noqa: F401  (registers it where the installed entry points predate it)
from bench.geometry import Geometry
from tests.conftest import textured_rgb

H, W = 96, 128


def gray(seed=0, h=H, w=W):
    return cv2.cvtColor(textured_rgb(h, w, seed), cv2.COLOR_RGB2GRAY)


def shifted(img, shift):
    M = np.float32([[1, 0, shift[0]], [0, 1, shift[1]]])
    return cv2.warpAffine(img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


def tensor(*imgs):
    return torch.from_numpy(np.stack(imgs)).float()[:, None] / 255


@pytest.fixture(scope="module")
def matcher():
    return bench.matcher("kornia-dense-sift", max_features=300, device="cpu")


def test_features_shapes_and_positions(matcher):
    feats = matcher.features(tensor(gray(0), gray(1)))
    assert len(feats) == 2
    border = matcher.module.border
    for f in feats:
        n = len(f)
        assert 50 <= n <= 300
        assert f.xy.shape == (n, 2) and f.scores.shape == (n,) and f.descriptors.shape == (n, 128)
        assert (f.xy[:, 0] >= border - 0.5).all() and (f.xy[:, 0] <= W - 1 - border + 0.5).all()
        assert (f.xy[:, 1] >= border - 0.5).all() and (f.xy[:, 1] <= H - 1 - border + 0.5).all()
        assert (f.scores > 0).all()
        # RootSIFT: non-negative, unit L2 norm
        assert (f.descriptors >= 0).all()
        np.testing.assert_allclose(f.descriptors.norm(dim=1).numpy(), 1.0, atol=1e-4)


@pytest.mark.parametrize("shift", [(5, 3), (2.5, -1.5)])
def test_known_shift_gives_that_displacement(matcher, shift):
    a = gray(0)
    r = matcher.match(a, shifted(a, shift))
    assert r.num_inliers >= 60, r.num_inliers
    p1, p2 = r.inlier_points()
    # sub-pixel keypoints: a half-pixel shift is recovered, not rounded
    np.testing.assert_allclose(np.median(p2 - p1, axis=0), shift, atol=0.2)
    unrelated = matcher.match(a, gray(7))
    assert unrelated.num_inliers < r.num_inliers / 4


def test_more_features_when_allowed():
    a = gray(0, 128, 192)
    few = bench.matcher("kornia-dense-sift", max_features=50, device="cpu").features(tensor(a))[0]
    many = bench.matcher("kornia-dense-sift", max_features=400, device="cpu").features(tensor(a))[0]
    assert len(few) == 50 and len(many) > 150
    # the strongest responses are kept
    assert few.scores.min() >= many.scores.sort(descending=True).values[49] - 1e-9


@pytest.mark.parametrize("value", [0, 128, 255])
def test_blank_image_gives_zero_features(matcher, value):
    flat = np.full((H, W), value, np.uint8)
    blank, textured = matcher.features(tensor(flat, gray(0)))
    assert len(blank) == 0 and len(textured) > 50
    r = matcher.match(flat, flat)
    assert len(r.keypoints1) == 0 and r.num_matches == 0 and r.num_inliers == 0
    assert matcher.match(flat, gray(0)).num_inliers == 0


def test_batch_equals_one_image_at_a_time(matcher):
    imgs = [gray(0), gray(3), np.full((H, W), 40, np.uint8)]
    batch = matcher.features(tensor(*imgs))
    for img, got in zip(imgs, batch):
        (want,) = matcher.features(tensor(img))
        np.testing.assert_allclose(got.xy.numpy(), want.xy.numpy(), atol=1e-3)
        np.testing.assert_allclose(got.descriptors.numpy(), want.descriptors.numpy(), atol=1e-4)


def test_options_are_checked():
    with pytest.raises(ValueError, match="nms_size must be odd"):
        bench.matcher("kornia-dense-sift", nms_size=4)
    with pytest.raises(ValueError, match="sigma"):
        bench.matcher("kornia-dense-sift", sigma=0.1)


def test_gradcheck_of_descriptors_and_responses():
    m = bench.matcher("kornia-dense-sift", max_features=8, device="cpu")
    module = m.module.double()
    x = tensor(gray(0, 40, 48)).double()
    xy, _ = module.detect(module.image_gradient(x))
    assert xy.shape[1] == 8
    # keypoint positions are a non-maximum suppression's: fixed, they are no input of the check
    # fast mode: one random direction instead of the full Jacobian (seconds, not minutes)
    torch.manual_seed(0)
    torch.autograd.gradcheck(lambda g: module.describe(module.image_gradient(g), xy), (x.requires_grad_(),),
                             eps=1e-6, atol=1e-4, fast_mode=True)
    torch.autograd.gradcheck(lambda g: module.detect(module.image_gradient(g))[1], (x,), eps=1e-6, atol=1e-4,
                             fast_mode=True)


def test_gradient_reaches_the_image_through_the_surrogate(matcher):
    from bench.learn.direct import soft_counts

    a = gray(0)
    b = shifted(a, (4, 2))
    g1, g2 = (tensor(a).requires_grad_(), tensor(b).requires_grad_())
    true = Geometry("homography", np.array([[1.0, 0, 4], [0, 1, 2], [0, 0, 1]]))
    count = soft_counts(matcher, g1, g2, [true])
    count.sum().backward()
    for g in (g1, g2):
        assert torch.isfinite(g.grad).all() and (g.grad != 0).float().mean() > 0.2
    with torch.no_grad():
        wrong = soft_counts(matcher, g1, g2, [Geometry.identity()])
    assert float(count.detach()) > 20 and float(count.detach()) > 5 * float(wrong)
