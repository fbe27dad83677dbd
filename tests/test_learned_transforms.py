import pytest
import torch

import bench
from bench.learn.proxy import MatcherProxy
from bench.nn import l1_normalize
from bench.transform_base import noise_floor_log, pair_rescale, pair_stretch, rescale_pair
from transforms.mlp import MLP, MLPE
from transforms.sumlog_e import SumLogE
from transforms.sumlog_learned import SumLog

SMALL_ENC = {"image_size": [24, 32], "encoder_init_channels": 4, "encoder_max_channels": 16}
CASES = [
    (SumLog, {}),
    (SumLogE, SMALL_ENC),
    (MLP, {}),
    (MLPE, SMALL_ENC),
]
IDS = ["sumlog", "sumlog-e", "mlp", "mlp-e"]


def _rgb(b=3, h=24, w=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 3, h, w, generator=g), torch.rand(b, 3, h, w, generator=g)


@pytest.mark.parametrize("cls,conf", CASES, ids=IDS)
class TestLearnedTransforms:
    def test_shape_and_range(self, cls, conf):
        t = cls(**conf).eval()
        a, b = t(*_rgb())
        assert a.shape == b.shape == (3, 1, 24, 32)
        assert float(a.detach().min()) >= 0 and float(a.detach().max()) <= 1

    def test_flags(self, cls, conf):
        assert cls.trainable and cls.differentiable
        assert cls.pairwise == cls.__name__.endswith("E")

    def test_output_is_pair_stretched_by_default(self, cls, conf):
        # The default rescaling maps the pair's joint 0.5 % / 99.5 % quantiles to 0 / 1:
        # the whole output range is used, and only the tails clamp.
        t = cls(**conf).eval()
        a, b = t(*_rgb(2))
        both = torch.cat([a.flatten(1), b.flatten(1)], 1)
        assert torch.allclose(both.min(1).values, torch.zeros(2)) and torch.allclose(both.max(1).values, torch.ones(2))
        assert ((both > 0) & (both < 1)).float().mean() > 0.97

    def test_eq6_option_centres_the_pair(self, cls, conf):
        # Eq. 6: the joint mean of the pair's outputs sits at 0.5 unless clamping bites,
        # and jointly the pair spans at most 6 sigma, i.e. values stay within [0, 1].
        t = cls(**conf, rescale="eq6").eval()
        a, b = t(*_rgb(2))
        both = torch.cat([a.flatten(1), b.flatten(1)], 1)
        assert ((both > 0) & (both < 1)).float().mean() > 0.9
        assert torch.allclose(both.mean(1), torch.full((2,), 0.5), atol=0.05)

    def test_other_input_size(self, cls, conf):
        t = cls(**conf).eval()
        a, _b = t(*_rgb(2, 40, 56))
        assert a.shape == (2, 1, 40, 56)

    def test_rejects_gray(self, cls, conf):
        t = cls(**conf)
        with pytest.raises(ValueError, match="RGB"):
            t(torch.rand(1, 1, 8, 8), torch.rand(1, 1, 8, 8))

    def test_gradient_reaches_every_parameter_through_proxy(self, cls, conf):
        torch.manual_seed(0)
        t = cls(**conf).train()
        proxy = MatcherProxy((24, 32), 50.0, init_channels=4, max_channels=8).eval()
        loss = -proxy(*t(*_rgb(3))).mean()
        loss.backward()
        # The output layer's bias shifts both images of the pair alike, which the
        # affine-invariant pair rescaling undoes: it is the one parameter with no effect.
        absorbed = {f"mlp.net.{len(t.mlp.net) - 1}.bias"} if hasattr(t, "mlp") else set()
        for name, p in t.named_parameters():
            assert p.grad is not None, name
            assert torch.isfinite(p.grad).all(), name
            if name in absorbed:
                assert float(p.grad.abs().sum()) < 1e-3, name  # float32 rounding only (measured 1.5e-5)
            else:
                assert p.grad.abs().sum() > 0, name


class TestSumLog:
    def test_weights_l1_normalised(self):
        t = SumLog(init_weights=[2.0, -1.0, 1.0])
        w = t.weights(4)
        assert w.shape == (4, 3)
        assert torch.allclose(w.abs().sum(1), torch.ones(4))
        assert torch.allclose(w[0], torch.tensor([0.5, -0.25, 0.25]))

    def test_known_answer_paper_options(self):
        # Weights (1, 0, 0) with the paper's options: log(max(R, 1e-3)), then Eq. 6.
        t = SumLog(init_weights=[1.0, 0.0, 0.0], rescale="eq6", log_floor="clamp")
        rgb1, rgb2 = _rgb(1)
        a, b = t(rgb1, rgb2)
        ea, eb = pair_rescale(torch.log(rgb1[:, :1].clamp_min(1e-3)), torch.log(rgb2[:, :1].clamp_min(1e-3)))
        assert torch.allclose(a, ea, atol=1e-6) and torch.allclose(b, eb, atol=1e-6)

    def test_known_answer_default_options(self):
        # Weights (1, 0, 0) by default: log(R + 2 sigma_R), then the quantile stretch.
        t = SumLog(init_weights=[1.0, 0.0, 0.0])
        rgb1, rgb2 = _rgb(1)
        a, b = t(rgb1, rgb2)
        ea, eb = pair_stretch(noise_floor_log(rgb1)[:, :1], noise_floor_log(rgb2)[:, :1])
        assert torch.allclose(a, ea, atol=1e-6) and torch.allclose(b, eb, atol=1e-6)

    def test_scale_invariance(self):
        # Multiplying the weights changes nothing: only the mixing proportions matter.
        rgb = _rgb(2)
        a = SumLog(init_weights=[0.2, 0.5, 0.3])(*rgb)[0]
        b = SumLog(init_weights=[2.0, 5.0, 3.0])(*rgb)[0]
        assert torch.allclose(a, b, atol=1e-6)

    def test_invariant_to_illuminant_intensity_with_zero_sum_weights(self):
        # Zero-sum log weights cancel a global intensity change (Eq. 4's motivation).
        t = SumLog(init_weights=[1.0, -0.5, -0.5])
        rgb1, _ = _rgb(1)
        rgb1 = rgb1.clamp(0.05, 0.5)
        a1, a2 = t(rgb1, rgb1 * 1.8)
        assert torch.allclose(a1, a2, atol=1e-5)

    @pytest.mark.parametrize("rescale", ["stretch", "eq6"])
    def test_gradcheck(self, rescale):
        # The noise floor's sigma is a property of the data (no gradient by design), so the
        # numerical Jacobian would see it move: check the differentiable path with the clamp.
        t = SumLog(init_weights=[0.3, 0.4, 0.3], log_floor="clamp", rescale=rescale).double()
        rgb1, rgb2 = (x.double().clamp(0.05, 1) for x in _rgb(1, 4, 5))
        rgb1.requires_grad_(True)
        f = lambda x: t(x, rgb2)[0]
        assert torch.autograd.gradcheck(f, (rgb1,), eps=1e-6, atol=1e-4)


class TestEncoderVariants:
    def test_sumlog_e_weights_l1_per_pair(self):
        t = SumLogE(**SMALL_ENC).eval()
        w = t.weights(*_rgb(3))
        assert w.shape == (3, 3)
        assert torch.allclose(w.abs().sum(1), torch.ones(3), atol=1e-6)

    def test_sumlog_e_init_weights_start_every_pair_there(self):
        """``init_weights`` (e.g. from ``bench headroom``) starts every pair within about 1 %
        of the given mixture, L1-normalised, and the encoder still trains from there; the
        default (all zero) is the encoder's random start."""
        start = torch.tensor([-0.4, 0.2, 0.4])
        torch.manual_seed(0)
        t = SumLogE(init_weights=[-0.8, 0.4, 0.8])
        pairs = _rgb(3)
        w = t.weights(*pairs)
        assert torch.allclose(w, start.expand(3, 3), atol=0.01)
        assert not torch.allclose(w[0], w[1], atol=1e-6)  # still a per-pair encoder
        w.sum().backward()
        first_conv = next(m for m in t.encoder.modules() if isinstance(m, torch.nn.Conv2d))
        assert first_conv.weight.grad.abs().sum() > 0
        torch.manual_seed(0)
        assert (SumLogE().weights(*pairs) - start).abs().max() > 0.1

    def test_sumlog_e_init_weights_checked_and_keyed_as_numbers(self):
        with pytest.raises(ValueError, match="init_weights must be 3 numbers"):
            SumLogE(**SMALL_ENC, init_weights=[1.0, 2.0])
        # command-line text items and TOML numbers key one checkpoint folder
        assert SumLogE.training_key({"init_weights": ["-0.4", "0.2", "0.4"]}) == \
            SumLogE.training_key({"init_weights": [-0.4, 0.2, 0.4]}) == {"init_weights": [-0.4, 0.2, 0.4]}

    def test_sumlog_e_paper_encoder_defaults(self):
        t = SumLogE()
        chans = [m.out_channels for m in t.encoder.net.modules() if isinstance(m, torch.nn.Conv2d)]
        assert chans[0] == 32 and max(chans) == 256 and chans[-1] == 3

    def test_mlp_architecture(self):
        t = MLP()
        convs = [m for m in t.modules() if isinstance(m, torch.nn.Conv2d)]
        prelus = [m for m in t.modules() if isinstance(m, torch.nn.PReLU)]
        assert [c.kernel_size for c in convs] == [(1, 1)] * 6
        assert [c.out_channels for c in convs] == [16] * 5 + [1]
        assert len(prelus) == 5 and convs[0].in_channels == 3
        assert MLPE(**SMALL_ENC).mlp.net[0].in_channels == 6

    def test_mlp_is_per_pixel(self):
        # Changing one pixel of image 1 changes only that pixel before rescaling.
        t = MLP().eval()
        rgb1, _ = _rgb(1)
        x2 = rgb1.clone()
        x2[..., 5, 7] = 1.0 - x2[..., 5, 7]
        y1, y2 = t._pixels(rgb1, None), t._pixels(x2, None)
        diff = (y1 - y2).abs()[0, 0]
        assert diff[5, 7] > 0 and diff.sum() == diff[5, 7]

    def test_mlp_e_context_changes_output(self):
        t = MLPE(**SMALL_ENC).eval()
        rgb1, rgb2 = _rgb(2)
        ctx = t.context(rgb1, rgb2)
        assert ctx.shape == (2, 3)
        assert torch.allclose(ctx.abs().sum(1), torch.ones(2), atol=1e-6)
        a = t._pixels(rgb1[:1], torch.tensor([[1.0, 0.0, 0.0]]))
        b = t._pixels(rgb1[:1], torch.tensor([[0.0, 0.0, 1.0]]))
        assert not torch.allclose(a, b)

    def test_l1_normalize_zero_vector(self):
        assert torch.equal(l1_normalize(torch.zeros(1, 3)), torch.zeros(1, 3))


def test_registry_names():
    from bench import registry
    for name, cls in zip(IDS, (SumLog, SumLogE, MLP, MLPE)):
        assert registry.get("transform", name) is cls


@pytest.mark.parametrize("name", ["mlp", "mlp-e"])
def test_warm_start_reproduces_pair_rescaled_gray(name):
    """After warm_start an MLP outputs what Gray + the pair rescaling gives (up to ~1 gray
    level), seeded."""
    from transforms.gray import luma

    conf = {} if name == "mlp" else {"image_size": [24, 32], "encoder_init_channels": 4, "encoder_max_channels": 16}
    torch.manual_seed(0)  # bench train seeds torch before building the transform
    t = bench.transform(name, **conf)
    before = t(*_rgb(2))[0]
    mse = t.warm_start(seed=1, steps=150)
    x1, x2 = _rgb(2)
    o1, o2 = t(x1, x2)
    r1, r2 = rescale_pair(2 * luma(x1) - 1, 2 * luma(x2) - 1, t.conf["rescale"])
    assert mse < 1e-3
    assert float((o1 - r1).abs().mean()) < 0.02 and float((o2 - r2).abs().mean()) < 0.02
    assert float((before - r1).abs().mean()) > 0.02  # a random start is not Gray
    torch.manual_seed(0)
    again = bench.transform(name, **conf)
    again.warm_start(seed=1, steps=150)
    torch.testing.assert_close(again(x1, x2)[0], o1)
