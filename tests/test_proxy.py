import math

import torch

from bench.learn.proxy import MatcherProxy, triplet_batch
from bench.nn import PixelMLP, ResidualBlock, SiameseNet, conv_block, siamese_output_size


class TestPixelMLP:
    """The blocked matrix-product forward pass is the 1x1-convolution stack it stores."""

    def _reference(self, m, x, ctx=None):
        if ctx is not None:
            x = torch.cat([x, ctx.view(*ctx.shape, 1, 1).expand(-1, -1, *x.shape[-2:])], 1)
        return m.net(x)

    def test_equals_the_convolutions_across_blocks(self):
        torch.manual_seed(0)
        m = PixelMLP(6, 1, 8, 3)
        for a in (mm for mm in m.modules() if isinstance(mm, torch.nn.PReLU)):
            a.weight.data.fill_(0.1)  # negative inputs must take the slope, not be dropped
        m.block = 7  # blocks that straddle rows and leave a remainder
        x, ctx = torch.rand(3, 3, 5, 6) * 2 - 1, torch.randn(3, 3)
        got = m(x, ctx)
        assert got.shape == (3, 1, 5, 6) and got.is_contiguous()
        torch.testing.assert_close(got, self._reference(m, x, ctx), rtol=1e-5, atol=1e-6)
        plain = PixelMLP(3, 2, 4, 2)
        torch.testing.assert_close(plain(x), self._reference(plain, x), rtol=1e-5, atol=1e-6)

    def test_gradcheck_through_input_context_and_weights(self):
        torch.manual_seed(0)
        m = PixelMLP(4, 1, 3, 2).double()
        m.block = 5
        x = torch.rand(2, 2, 3, 4, dtype=torch.float64, requires_grad=True)
        ctx = torch.randn(2, 2, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(lambda a, c: m(a, c), (x, ctx))
        m(x, ctx).sum().backward()
        assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in m.parameters())

    def test_empty_and_wrong_channels(self):
        m = PixelMLP(6, 1, 4, 2)
        assert m(torch.rand(0, 3, 4, 4), torch.rand(0, 3)).shape == (0, 1, 4, 4)
        import pytest

        with pytest.raises(ValueError, match="3 image channels \\+ 0 context values, expected 6"):
            m(torch.rand(1, 3, 4, 4))


class TestSiameseNet:
    def test_final_kernel_from_image_size(self):
        # 6 halvings of 192x640: 96x320, 48x160, 24x80, 12x40, 6x20, 3x10.
        assert siamese_output_size((192, 640), 6) == (3, 10)
        assert siamese_output_size((375, 1242), 6) == (6, 20)
        net = SiameseNet(1, 1, (96, 128))
        assert net.final_kernel == (2, 2)
        assert net.project.kernel_size == (2, 2)

    def test_shape(self):
        net = SiameseNet(3, 3, (40, 56), init_channels=4, max_channels=16).eval()
        x = torch.rand(2, 3, 40, 56)
        assert net(x, x).shape == (2, 3)

    def test_other_input_size_is_pooled(self):
        net = SiameseNet(1, 1, (32, 32), init_channels=4, max_channels=8).eval()
        assert net(torch.rand(2, 1, 64, 80), torch.rand(2, 1, 64, 80)).shape == (2, 1)

    def test_channel_cap(self):
        net = SiameseNet(1, 1, (64, 64), init_channels=8, max_channels=16)
        chans = [m.out_channels for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
        assert max(chans) == 16

    def test_blocks_shapes(self):
        x = torch.rand(2, 4, 9, 7)
        assert conv_block(4, 6, 3, stride=2)(x).shape == (2, 6, 5, 4)
        assert ResidualBlock(4)(x).shape == x.shape

    def test_empty_batch(self):
        net = SiameseNet(1, 1, (16, 16), init_channels=2, max_channels=4).eval()
        assert net(torch.rand(0, 1, 16, 16), torch.rand(0, 1, 16, 16)).shape == (0, 1)

    def test_gradcheck_residual(self):
        block = ResidualBlock(2).double().eval()
        x = torch.rand(1, 2, 4, 4, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(block, (x,), eps=1e-6, atol=1e-4)


class TestMatcherProxy:
    def test_shape_and_scale(self):
        p = MatcherProxy((48, 64), count_scale=50.0).eval()
        g = torch.rand(3, 1, 48, 64)
        out = p(g, g)
        assert out.shape == (3,)
        assert torch.allclose(out, p.forward_scaled(g, g) * 50.0)

    def test_defaults_as_paper(self):
        p = MatcherProxy((192, 640))
        assert p.conf == {"init_channels": 8, "feature_blocks": 3, "concat_blocks": 3, "max_channels": 64}
        assert p.net.final_kernel == (3, 10)

    def test_loss_known_answer(self):
        p = MatcherProxy((16, 16), count_scale=10.0).eval()
        g = torch.rand(2, 1, 16, 16)
        with torch.no_grad():
            pred = p(g, g)
            counts = pred + torch.tensor([10.0, -20.0])
            # ((10/10)^2 + (20/10)^2) / 2 = 2.5
            assert math.isclose(float(p.loss(g, g, counts)), 2.5, rel_tol=1e-4)

    def test_config_round_trip(self):
        p = MatcherProxy((24, 40), 33.0, init_channels=4)
        q = MatcherProxy.from_config(p.config())
        q.load_state_dict(p.state_dict())
        g = torch.rand(2, 1, 24, 40)
        assert torch.equal(p.eval()(g, g), q.eval()(g, g))

    def test_triplets(self):
        g1, g2 = torch.zeros(2, 1, 4, 4), torch.ones(2, 1, 4, 4)
        c = [torch.tensor([1.0, 2.0]), torch.tensor([3.0, 4.0]), torch.tensor([5.0, 6.0])]
        a, b, y = triplet_batch(g1, g2, *c)
        assert a.shape == b.shape == (6, 1, 4, 4)
        assert y.tolist() == [1, 2, 3, 4, 5, 6]
        # (I1, I1), (I1, I2), (I2, I2)
        assert a[:4].sum() == 0 and a[4:].mean() == 1
        assert b[:2].sum() == 0 and b[2:].mean() == 1

    def test_triplets_equal_the_three_pairs_in_eval_mode(self):
        torch.manual_seed(0)
        p = MatcherProxy((24, 40), count_scale=30.0, init_channels=4, max_channels=8)
        g1, g2 = torch.rand(3, 1, 48, 80), torch.rand(3, 1, 48, 80)  # resized to 24x40 inside
        p.train()
        for _ in range(3):  # move the BatchNorm running statistics off their start
            p.triplets(g1, g2)
        p.eval()
        got = p.triplets(g1, g2)
        assert got.shape == (3, 3)
        want = torch.stack([p(g1, g1), p(g1, g2), p(g2, g2)], 1)
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-4)
        counts = torch.tensor([[30.0, 10.0, 28.0], [25.0, 5.0, 20.0], [40.0, 0.0, 35.0]])
        w = torch.tensor([1.0, 1, 1, 3, 3, 3, 1, 1, 1])
        a, b, y = triplet_batch(g1, g2, counts[:, 0], counts[:, 1], counts[:, 2])
        torch.testing.assert_close(p.triplet_loss(g1, g2, counts, w), p.loss(a, b, y, w), rtol=1e-5, atol=1e-6)

    def test_triplet_loss_trains_every_parameter(self):
        p = MatcherProxy((16, 16), count_scale=20.0, init_channels=4, max_channels=8).train()
        g1, g2 = torch.rand(2, 1, 16, 16), torch.rand(2, 1, 16, 16)
        p.triplet_loss(g1, g2, torch.tensor([[20.0, 3.0, 18.0], [15.0, 1.0, 22.0]])).backward()
        assert all(q.grad is not None and q.grad.abs().sum() > 0 for q in p.parameters())

    def test_fits_labels(self):
        # The proxy can fit a simple count function of its inputs (sanity of the training signal).
        torch.manual_seed(0)
        p = MatcherProxy((16, 16), count_scale=50.0, init_channels=4, max_channels=8)
        opt = torch.optim.Adam(p.parameters(), lr=3e-3)
        g = torch.rand(16, 1, 16, 16) * torch.linspace(0.2, 1.0, 16).view(-1, 1, 1, 1)
        y = 100.0 * torch.linspace(0.2, 1.0, 16)
        first = float(p.loss(g, g, y).detach())
        for _ in range(60):
            loss = p.loss(g, g, y)
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert float(loss.detach()) < 0.2 * first
