import numpy as np
import pytest
import torch
from PIL import Image

import bench
from bench.transform_base import (
    from_uint8_rgb,
    noise_floor_log,
    noise_sigma,
    pair_rescale,
    pair_stretch,
    quantize_uint8,
    rescale_pair,
    safe_log,
    to_uint8,
    uint8_levels,
)
from transforms.sumlog import sumlog_response, theory_weights


def rgb_batch(seed=0, b=2, h=8, w=10):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), torch.rand(b, 3, h, w, generator=g)


class TestGray:
    def test_shape_and_range(self):
        a, b = rgb_batch()
        g1, g2 = bench.transform("gray")(a, b)
        assert g1.shape == (2, 1, 8, 10) and g2.shape == (2, 1, 8, 10)
        assert 0 <= float(g1.min()) and float(g1.max()) <= 1

    def test_equals_pillow_byte_for_byte_on_every_colour(self):
        v = np.arange(256**3, dtype=np.uint32)
        img = np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], 1).astype(np.uint8).reshape(4096, 4096, 3)
        gray = bench.transform("gray")
        ours = to_uint8(gray(from_uint8_rgb(img), from_uint8_rgb(img))[0])[0]
        theirs = np.asarray(Image.fromarray(img).convert("L"))
        np.testing.assert_array_equal(ours, theirs)
        # the integer path bench run uses gives the same bytes
        fast, _ = gray.apply_uint8(img, img[:1, :1])
        np.testing.assert_array_equal(fast, theirs)

    @pytest.mark.parametrize("name", ["gray", "clahe", "equalize", "gray-lc", "sumlog-theory", "sumlog-fixed"])
    def test_apply_uint8_equals_forward(self, name):
        """bench run's uint8 entry gives the bytes of forward + to_uint8, fast paths included."""
        rng = np.random.default_rng(3)
        a, b = (rng.integers(0, 256, (24, 40, 3), dtype=np.uint8) for _ in range(2))
        t = bench.transform(name)
        g1, g2 = t(from_uint8_rgb(a), from_uint8_rgb(b))
        f1, f2 = t.apply_uint8(a, b)
        np.testing.assert_array_equal(f1, to_uint8(g1)[0])
        np.testing.assert_array_equal(f2, to_uint8(g2)[0])
        assert f1.dtype == np.uint8 and f1.shape == (24, 40)

    def test_gray_input_rejected_with_clear_error(self):
        with pytest.raises(ValueError, match="RGB"):
            bench.transform("gray")(torch.rand(1, 1, 4, 4), torch.rand(1, 1, 4, 4))
        with pytest.raises(ValueError, match="gray image cannot be given"):
            from_uint8_rgb(np.zeros((4, 4), np.uint8))


class TestPairRescale:
    def test_known_answer(self):
        y1 = torch.tensor([0.0, 1.0, 2.0, 3.0]).view(1, 1, 1, 4)
        y2 = torch.tensor([4.0, 5.0, 6.0, 7.0]).view(1, 1, 1, 4)
        o1, o2 = pair_rescale(y1, y2)
        mu, sd = 3.5, float(np.std(np.arange(8.0)))
        expect = 0.5 * np.clip((np.arange(8.0) - mu) / (3 * sd), -1, 1) + 0.5
        np.testing.assert_allclose(torch.cat([o1.flatten(), o2.flatten()]).numpy(), expect, atol=1e-6)

    def test_clamps_outliers_at_three_sigma(self):
        y = torch.zeros(1, 1, 10, 10)
        y[0, 0, 0, 0] = 1000.0
        o1, _ = pair_rescale(y, torch.zeros_like(y))
        both = np.r_[y.flatten().numpy(), np.zeros(100)]
        zero_maps_to = 0.5 * (0 - both.mean()) / (3 * both.std()) + 0.5
        assert float(o1.max()) == 1.0  # 1000 is ~14 sigma out: clamped
        assert float(o1[0, 0, 5, 5]) == pytest.approx(zero_maps_to, abs=1e-6)

    def test_per_pair_statistics(self):
        y1 = torch.stack([torch.arange(4.0), 100 * torch.arange(4.0)]).view(2, 1, 1, 4)
        o1, _ = pair_rescale(y1, y1.clone())
        np.testing.assert_allclose(o1[0].numpy(), o1[1].numpy(), atol=1e-6)  # scale-free per pair

    def test_gradient_flows(self):
        y1 = torch.randn(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
        y2 = torch.randn(1, 1, 4, 4, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: pair_rescale(a, b)[0], (y1, y2), atol=1e-6)


class TestPairStretch:
    def test_known_answer(self):
        # 201 values 0..200: the 0.5 % / 99.5 % order statistics are 1 and 199.
        y = torch.arange(201.0).view(1, 1, 1, 201)
        o1, _o2 = pair_stretch(y, y.clone())
        np.testing.assert_allclose(o1.flatten().numpy(), np.clip((np.arange(201.0) - 1) / 198, 0, 1), atol=1e-6)

    def test_gray_stays_nearly_gray(self):
        # A day image spanning 0..1 passes almost unchanged (Eq. 6 would squeeze it).
        g = torch.linspace(0, 1, 1000).view(1, 1, 1, 1000)
        o, _ = pair_stretch(g, g.clone())
        assert float((o - g).abs().max()) < 0.011
        e, _ = pair_rescale(g, g.clone())
        assert float(e.max() - e.min()) < 0.6

    def test_constant_pair_and_affine_invariance(self):
        c = torch.full((1, 1, 3, 3), 7.0)
        o, _ = pair_stretch(c, c.clone())
        assert torch.equal(o, torch.zeros_like(c))
        y1, y2 = torch.randn(2, 1, 8, 8), torch.randn(2, 1, 8, 8)
        a1, _ = pair_stretch(y1, y2)
        b1, _ = pair_stretch(3 * y1 + 5, 3 * y2 + 5)
        torch.testing.assert_close(a1, b1)

    def test_gradient_flows(self):
        y1 = torch.randn(1, 1, 5, 5, dtype=torch.float64, requires_grad=True)
        y2 = torch.randn(1, 1, 5, 5, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, b: pair_stretch(a, b, 0.1, 0.9)[0], (y1, y2), atol=1e-6)

    def test_unknown_mode_names_the_valid_ones(self):
        y = torch.rand(1, 1, 4, 4)
        with pytest.raises(ValueError, match="stretch.*eq6"):
            rescale_pair(y, y, "minmax")


class TestNoiseFloorLog:
    def test_noise_sigma_known_answer(self):
        g = torch.Generator().manual_seed(0)
        base = torch.linspace(0.2, 0.6, 256).view(1, 1, 1, 256).expand(1, 3, 128, 256)
        noisy = base + 0.02 * torch.randn(1, 3, 128, 256, generator=g)
        np.testing.assert_allclose(noise_sigma(noisy).flatten().numpy(), 0.02, rtol=0.08)

    def test_dark_noise_goes_flat_lit_structure_stays(self):
        # A night frame: a dark noisy half and a lit half with an edge. The paper's
        # clamped log makes the dark noise the strongest texture; the noise floor does not.
        g = torch.Generator().manual_seed(1)
        img = torch.full((1, 1, 64, 128), 0.01)
        img[..., 64:] = 0.3
        img[..., 32:, 96:] = 0.6  # the lit edge
        img = (img + 0.006 * torch.randn(img.shape, generator=g)).clamp(0, 1).expand(1, 3, 64, 128)

        def dark_over_lit(y):
            dark_noise = y[..., :, :60].std()
            edge = (y[..., 40:, 97:].mean() - y[..., 40:, 64:95].mean()).abs()
            return float(dark_noise / edge)

        clamped, floored = dark_over_lit(safe_log(img)), dark_over_lit(noise_floor_log(img))
        assert clamped > 1.0  # the dark half's noise outweighs the lit edge
        assert floored < 0.4 * clamped  # measured 0.40 vs 1.17 (Gray itself: 0.02)


class TestSumLog:
    def test_theory_weights_satisfy_eq2(self):
        lr, lg, lb = 600.0, 540.0, 460.0
        wr, wg, wb = theory_weights((lr, lg, lb))
        alpha, beta = -wr, -wb
        assert wg == 1.0 and alpha + beta == pytest.approx(1.0)
        assert 1 / lg == pytest.approx(alpha / lr + beta / lb)

    def test_theory_invariant_to_planck_illuminant(self):
        """Narrow-band sensors under Wien-approximated black bodies: the output is the
        same whatever the illuminant's temperature and intensity."""
        lam = np.array([600e-9, 540e-9, 460e-9])
        c2 = 1.4388e-2
        rng = np.random.default_rng(0)
        refl = rng.uniform(0.05, 0.9, (1, 3, 6, 6))

        def render(temp, intensity):
            e = intensity * lam ** -5 * np.exp(-c2 / (lam * temp))
            e = e / e.max() * 0.9
            return torch.tensor(refl * e.reshape(1, 3, 1, 1), dtype=torch.float64)

        w = torch.tensor(theory_weights((600, 540, 460)), dtype=torch.float64)
        a = sumlog_response(render(6500, 1.0), w)
        b = sumlog_response(render(2500, 0.3), w)
        # constant offset only (the rescaling removes it); Gray would change a lot
        np.testing.assert_allclose((a - b).numpy(), float((a - b).mean()), atol=1e-9)

    def test_fixed_weights_are_l1_normalised_and_bad_weights_rejected(self):
        t = bench.transform("sumlog-fixed", weights=[2.0, -1.0, -1.0])
        np.testing.assert_allclose(t.weights.numpy(), [0.5, -0.25, -0.25])
        with pytest.raises(ValueError, match="weights"):
            bench.transform("sumlog-fixed", weights=[0, 0, 0])

    def test_unknown_option_lists_valid_keys(self):
        with pytest.raises(ValueError, match="peak_wavelengths"):
            bench.transform("sumlog-theory", peak=[1, 2, 3])


def test_to_uint8_rounds_and_clips():
    x = torch.tensor([-0.5, 0.0, 0.5 / 255, 0.499 / 255, 1.0, 2.0]).view(1, 1, 1, 6)
    np.testing.assert_array_equal(to_uint8(x)[0, 0], [0, 0, 1, 0, 255, 255])


def test_one_quantisation_halves_up_for_the_matcher_and_the_trainer():
    # 0.5 * 255 = 127.5 exactly: halves go up (Pillow), not to even (numpy's 128 here,
    # but 1.5 / 255 -> 2 and 2.5 / 255 -> 2 under half-to-even; 2 and 3 here).
    x = torch.tensor([0.5, 1.5 / 255, 2.5 / 255, 0.3, 254.5 / 255, 1.5, -1.0])
    levels = uint8_levels(x)
    assert levels.tolist() == [128.0, 2.0, 3.0, 77.0, 255.0, 255.0, 0.0]
    assert to_uint8(x.view(1, 7)).tolist() == [[128, 2, 3, 77, 255, 255, 0]]
    assert (quantize_uint8(x) * 255).round().tolist() == levels.tolist()
    # What the trainer scores (quantize_uint8) is exactly the matcher's bytes over 255, as
    # the proxy and the surrogate read Gray pairs (uint8 / 255); the trainer's and the
    # direct objective's own copy of the rule, floor(clamp(x) * 255 + 0.5) / 255, agreed.
    g = torch.rand(2, 1, 9, 11, generator=torch.Generator().manual_seed(3)) * 1.2 - 0.1
    as_bytes = torch.from_numpy(to_uint8(g)).float().div_(255.0)[:, None]
    assert torch.equal(quantize_uint8(g), as_bytes)
    assert torch.equal(quantize_uint8(g), torch.floor(g.clamp(0, 1) * 255 + 0.5) / 255)
    assert not quantize_uint8(g.requires_grad_()).requires_grad


@pytest.mark.parametrize("name", ["clahe", "equalize", "gray-lc"])
def test_baselines_shape_and_stretch_contrast(name):
    rng = np.random.default_rng(0)
    img = np.repeat(rng.integers(95, 106, (64, 80, 1), dtype=np.uint8), 3, axis=2)  # low contrast
    g1, _ = bench.transform(name)(from_uint8_rgb(img), from_uint8_rgb(img))
    out = to_uint8(g1)[0]
    assert out.shape == (64, 80) and out.std() > 3 * img[..., 0].std()


class TestGrayLocalContrast:
    def test_is_the_learned_stage_at_its_start_after_gray(self):
        """gray-lc is the +lc columns' stage, untouched: a learned +lc transform at its start
        with Gray before it gives the same values."""
        from bench.transform_base import LocalContrast
        from transforms.gray import luma

        a, b = rgb_batch(b=1, h=40, w=48)
        g1, g2 = bench.transform("gray-lc")(a, b)
        stage = LocalContrast()
        torch.testing.assert_close(g1, stage(luma(a)))
        torch.testing.assert_close(g2, stage(luma(b)))

    def test_flat_image_maps_to_mid_gray_and_an_edge_is_kept(self):
        flat = torch.full((1, 3, 32, 32), 0.8)
        g, _ = bench.transform("gray-lc")(flat, flat)
        torch.testing.assert_close(g, torch.full_like(g, 0.5))  # no local contrast: z = 0
        step = torch.zeros(1, 3, 32, 32)
        step[..., 16:] = 0.05  # a faint edge in the dark
        g, _ = bench.transform("gray-lc")(step, step)
        assert float(g[..., 20].mean() - g[..., 12].mean()) > 3 * 0.05  # 4 px either side: amplified over 3x (0.21)

    def test_not_trainable_and_gradients_reach_the_input(self):
        t = bench.transform("gray-lc")
        assert not t.trainable and not any(p.requires_grad for p in t.parameters())
        a, b = rgb_batch(b=1, h=16, w=16)
        a.requires_grad_()
        t(a, b)[0].sum().backward()
        assert a.grad is not None and float(a.grad.abs().sum()) > 0
