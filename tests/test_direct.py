"""The direct objective: ground-truth geometry of pairs and the smooth inlier surrogate."""

import re

import cv2
import numpy as np
import pytest
import torch

import bench
from bench.learn.direct import Geometry, geometry_from_poses, pairwise_errors, soft_counts, soft_inlier_count
from tests.conftest import textured_rgb

K = np.array([[200.0, 0, 80], [0, 200.0, 60], [0, 0, 1]])


def pose(yaw: float, t) -> np.ndarray:
    """Camera-to-world pose: OpenCV camera axes, rotated by ``yaw`` about the camera's y axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = t
    return T


def project(T_wc: np.ndarray, X: np.ndarray) -> np.ndarray:
    Xc = (np.linalg.inv(T_wc) @ np.c_[X, np.ones(len(X))].T)[:3].T
    x = Xc @ K.T
    return x[:, :2] / x[:, 2:]


class TestGeometry:
    def test_projected_points_have_zero_sampson_error(self):
        rng = np.random.default_rng(0)
        X = rng.uniform([-3, -2, 4], [3, 2, 12], (30, 3))
        T1, T2 = pose(0.0, [0, 0, 0]), pose(0.1, [0.4, 0.05, 1.0])
        geo = geometry_from_poses(T1, T2, K)
        assert geo.kind == "fundamental"
        x1, x2 = (torch.tensor(project(T, X)) for T in (T1, T2))
        err = pairwise_errors(x1, x2, geo)
        assert err.shape == (30, 30)
        assert err.diagonal().max() < 1e-6
        # a wrong partner is off its epipolar line by pixels, not by rounding
        assert torch.median(err[~torch.eye(30, dtype=bool)]) > 1.0
        # the swapped geometry scores the pair in the other order
        np.testing.assert_allclose(pairwise_errors(x2, x1, geo.swapped()).diagonal(), 0, atol=1e-6)

    def test_no_baseline_gives_the_rotation_homography(self):
        rng = np.random.default_rng(1)
        X = rng.uniform([-3, -2, 4], [3, 2, 12], (10, 3))
        T1, T2 = pose(0.0, [1, 2, 3]), pose(0.05, [1, 2, 3])
        geo = geometry_from_poses(T1, T2, K)
        assert geo.kind == "homography"
        x1, x2 = (torch.tensor(project(T, X)) for T in (T1, T2))
        assert pairwise_errors(x1, x2, geo).diagonal().max() < 1e-6


def tiny_features(n=6, d=8, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g, dtype=dtype) * 40
    desc = torch.rand(n, d, generator=g, dtype=dtype)
    scores = torch.rand(n, generator=g, dtype=dtype) * 0.05 + 0.01
    return xy, scores, desc


class TestSoftInlierCount:
    def test_known_answer_identical_features(self):
        xy, scores, desc = tiny_features(n=20, d=16)
        strong = torch.full_like(scores, 10.0)  # weights ~1
        count = soft_inlier_count(xy, strong, desc, xy, strong, desc, Geometry.identity(), {"temperature": 0.001})
        assert count.ndim == 0
        assert 19.0 < float(count) <= 20.0
        # the same matches against the wrong geometry (points moved 10 px) count nothing
        moved = Geometry("homography", np.array([[1, 0, 10.0], [0, 1, 0], [0, 0, 1]]))
        assert float(soft_inlier_count(xy, strong, desc, xy, strong, desc, moved, {"temperature": 0.001})) < 1e-3
        # weak detections count less: responses of 0.001 in image 1 weigh 0.001 / (0.001 + 0.005)
        weak = soft_inlier_count(xy, torch.full_like(scores, 0.001), desc, xy, strong, desc, Geometry.identity(),
                                 {"temperature": 0.001, "score_half": 0.005})
        assert float(weak) == pytest.approx(float(count) / 6, rel=1e-3)

    def test_relative_scores_ignore_a_global_gain_absolute_ones_do_not(self):
        xy, scores, desc = tiny_features(n=20, d=16)
        conf = {"temperature": 0.001, "score_half": 0.005}
        rel = {**conf, "score_half": 0.5, "score_relative": True}
        counts = {k: [float(soft_inlier_count(xy, scores * gain, desc, xy, scores * gain, desc, Geometry.identity(), c))
                      for gain in (1.0, 10.0)] for k, c in (("absolute", conf), ("relative", rel))}
        assert counts["absolute"][1] > 1.3 * counts["absolute"][0]  # a brighter image "gains" matches
        assert counts["relative"][1] == pytest.approx(counts["relative"][0], rel=1e-6)
        # known answer: responses equal to their image's mean weigh 1 / (1 + 0.5) each
        flat = torch.full_like(scores, 0.02)
        both = soft_inlier_count(xy, flat, desc, xy, flat, desc, Geometry.identity(), rel)
        ones = soft_inlier_count(xy, flat * 1e6, desc, xy, flat * 1e6, desc, Geometry.identity(), conf)
        assert float(both) == pytest.approx(float(ones) / 1.5**2, rel=1e-3)

    def test_gradcheck_relative_scores(self):
        xy1, s1, d1 = tiny_features(5, 8, seed=0)
        xy2, s2, d2 = tiny_features(6, 8, seed=1)
        xy2[:4] = xy1[:4] + 0.3
        conf = {"temperature": 0.1, "sigma_px": 1.0, "score_half": 0.7, "score_relative": True}
        inputs = tuple(t.clone().requires_grad_() for t in (s1, d1, s2, d2))
        fn = lambda a, b, c, d: soft_inlier_count(xy1, a, b, xy2, c, d, Geometry("homography", np.eye(3)), conf)
        assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5)

    def test_empty_input_is_zero_and_differentiable(self):
        xy, scores, desc = tiny_features()
        desc = desc.requires_grad_()
        empty = soft_inlier_count(xy[:0], scores[:0], desc[:0], xy, scores, desc, Geometry.identity())
        assert float(empty.detach()) == 0.0
        empty.backward()
        assert desc.grad is not None and float(desc.grad.abs().sum()) == 0.0

    def test_gradcheck_double(self):
        xy1, s1, d1 = tiny_features(5, 8, seed=0)
        xy2, s2, d2 = tiny_features(6, 8, seed=1)
        xy2[:4] = xy1[:4] + 0.3  # some candidates lie near the ground truth
        geo = Geometry("homography", np.eye(3))
        conf = {"temperature": 0.1, "sigma_px": 1.0, "score_half": 0.02}
        inputs = tuple(t.clone().requires_grad_() for t in (s1, d1, s2, d2))
        fn = lambda a, b, c, d: soft_inlier_count(xy1, a, b, xy2, c, d, geo, conf)
        assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5)

    def test_gradcheck_double_fundamental(self):
        xy1, s1, d1 = tiny_features(4, 8, seed=2)
        xy2, s2, d2 = tiny_features(4, 8, seed=3)
        geo = geometry_from_poses(pose(0, [0, 0, 0]), pose(0.02, [0.5, 0, 0.2]), K)
        inputs = tuple(t.clone().requires_grad_() for t in (d1, s2))
        fn = lambda b, c: soft_inlier_count(xy1, s1, b, xy2, c, d2, geo, {"temperature": 0.1, "sigma_px": 20.0})
        assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-5)


SHIFT = (4, 2)


def rgb_pair(h=64, w=96):
    a = textured_rgb(h, w, seed=2)
    M = np.float32([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]]])
    b = cv2.warpAffine(a, M, (w, h), borderMode=cv2.BORDER_REFLECT)
    to = lambda x: torch.from_numpy(x).permute(2, 0, 1)[None].float() / 255
    return to(a), to(b)


SHIFTED = Geometry("homography", np.array([[1, 0, SHIFT[0]], [0, 1, SHIFT[1]], [0, 0, 1.0]]))


@pytest.fixture(scope="module")
def kornia_sift():
    return bench.matcher("kornia-sift", max_features=300, device="cpu")


class TestThroughTheFrontEnd:
    @pytest.mark.parametrize("transform", ["sumlog-e", "mlp-e", "sumlog"])
    def test_gradient_reaches_every_transform_parameter(self, transform, kornia_sift):
        torch.manual_seed(0)
        t = bench.transform(transform, image_size=[64, 96])
        rgb1, rgb2 = rgb_pair()
        g1, g2 = t(rgb1, rgb2)
        count = soft_counts(kornia_sift, g1, g2, [SHIFTED])
        assert count.shape == (1,) and float(count.detach()) > 5
        count.sum().backward()
        missing = [n for n, p in t.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()
                   or float(p.grad.abs().sum()) == 0.0]
        assert not missing, f"no gradient reached {missing}"

    def test_true_geometry_scores_higher_than_a_wrong_one_and_is_deterministic(self, kornia_sift):
        rgb1, rgb2 = rgb_pair()
        gray = bench.transform("gray")
        g1, g2 = gray(rgb1, rgb2)
        with torch.no_grad():
            right = soft_counts(kornia_sift, g1, g2, [SHIFTED])
            again = soft_counts(kornia_sift, g1, g2, [SHIFTED])
            wrong = soft_counts(kornia_sift, g1, g2, [Geometry.identity()])
        assert float(right) == float(again)
        assert float(right) > 5 * float(wrong)

    def test_non_differentiable_matcher_is_refused(self):
        g = torch.zeros(1, 1, 32, 32)
        with pytest.raises(Exception, match="differentiable front end"):
            soft_counts(bench.matcher("orb"), g, g, [Geometry.identity()])


class TestMemoryBound:
    """A step's backward pass in chunks of pairs: what bounds direct training's memory."""

    @pytest.mark.parametrize(("limit", "before", "per_pair", "batch", "pairs"), [
        (20.0, 0.5, 2.0, 8, 8),   # the whole batch fits
        (4.0, 0.5, 2.0, 8, 1),    # 0.5 + 1 x 2 fits, 0.5 + 2 x 2 does not
        (9.0, 0.5, 2.0, 8, 4),
        (2.0, 0.5, 2.0, 8, 0),    # not even one pair
        (1.0, 0.5, 0.0, 8, 8),    # nothing measured per pair
        (0.4, 0.5, 0.0, 8, 0),
    ])
    def test_pairs_within_the_limit(self, limit, before, per_pair, batch, pairs):
        from bench.learn.direct import pairs_within

        assert pairs_within(limit, before, per_pair, batch) == pairs

    def test_chunked_step_moves_the_weights_as_the_whole_batch(self, kornia_sift):
        """Counts and backward pass one pair at a time give the step of the whole batch
        (the transform, BatchNorm included, still sees both pairs at once)."""
        from bench.learn.direct import direct_step

        a1, a2 = rgb_pair()
        b1, b2 = (torch.flip(x, dims=[3]) for x in (a1, a2))
        rgb = (torch.cat([a1, b1]), torch.cat([a2, b2]))
        flipped = Geometry("homography", np.array([[1, 0, -SHIFT[0]], [0, 1, SHIFT[1]], [0, 0, 1.0]]))
        after = []
        for chunk in (None, 1):
            torch.manual_seed(0)
            t = bench.transform("sumlog-e", image_size=[64, 96])
            # plain SGD: Adam's first step is the gradient's sign, which rounding flips where it is near 0
            opt = torch.optim.SGD(t.parameters(), lr=1e-3)
            counts = direct_step(t, opt, kornia_sift, rgb, [SHIFTED, flipped], chunk=chunk)
            after.append((counts, [p.grad.clone() for p in t.parameters()]))
        (whole, g_whole), (chunked, g_chunked) = after
        assert whole.shape == chunked.shape == (2,) and float(whole.min()) > 5
        assert torch.allclose(whole, chunked, rtol=1e-5)
        largest = max(float(g.abs().max()) for g in g_whole)
        assert largest > 0
        # to rounding: a bias before BatchNorm has a true gradient of 0 and gets noise of ~1e-7 either way
        for g, h in zip(g_whole, g_chunked):
            assert torch.allclose(g, h, rtol=1e-3, atol=1e-5 * largest), (g, h)


#: kornia-dense-sift small enough for 48x160 images (its descriptor border is 3 cells): the
#: fast differentiable front end, so training end to end costs seconds, not half a minute
#: as through kornia-sift (whose features()/verify() the tests above go through).
DENSE_SIFT_SMALL = {"max_features": 150, "cell_size": 3.0, "device": "cpu"}


class TestDirectTraining:
    """``bench train --objective direct`` end to end on the tiny synthetic routes at 48x160."""

    def _cfg(self, tmp_path, **kw):
        from bench.learn.config import TrainConfig

        base = {"transform": "sumlog", "matcher": "kornia-dense-sift", "matcher_conf": DENSE_SIFT_SMALL,
                "dataset": "synth-tiny", "objective": "direct", "epochs": 1, "batch_size": 2, "lr": 1e-2,
                "max_train_pairs": 2, "max_val_pairs": 2, "max_fidelity_pairs": 2, "workers": 0,
                "out": str(tmp_path / "models")}
        return TrainConfig(**{**base, **kw})

    @pytest.mark.usefixtures("synth_tiny")
    @pytest.mark.slow
    def test_end_to_end(self, tmp_path):
        import json

        from bench.checkpoints import checkpoint_meta, load_trained_transform
        from bench.datasets import cache_dir
        from bench.learn.runner import train

        def label_files():  # the cache is the session's: other tests may have labelled before
            return sorted((p, p.stat().st_mtime_ns) for p in (cache_dir() / "labels").rglob("*") if p.is_file())

        ds = bench.dataset("synth-tiny", resize="48x160")
        logs = []
        labels_before = label_files()
        path = train(self._cfg(tmp_path), dataset=ds, log=logs.append)
        folder = path.parent
        assert "direct" in folder.name
        for f in ("best.pt", "latest.pt", "history.json", "fidelity.json", "fidelity.png", "fidelity_gray.json",
                  "fidelity_gray.png"):
            assert (folder / f).is_file(), f
        meta = checkpoint_meta(path)
        assert meta["objective"] == "direct" and meta["matcher"] == "kornia-dense-sift"
        for key in ("fidelity", "fidelity_gray"):
            fid = meta[key]
            assert fid["n"] == 6 and set(fid["by_kind"]) <= {"self", "same-condition", "cross-condition"}
            assert "pearson_r" in fid and json.loads((folder / f"{key}.json").read_text())["n"] == 6
        hist = json.loads((folder / "history.json").read_text())
        assert [r["epoch"] for r in hist] == [0, 1] and np.isfinite(hist[1]["train_soft_mean"])  # the start is a candidate
        assert any(m.startswith("direct epoch 1: val cross-pair inliers") for m in logs)  # the shared loop's line
        # the front end counts its own real inliers: no label pool, nothing added to the label cache
        assert label_files() == labels_before
        t = load_trained_transform(path)
        assert t.name == "sumlog"
        # finished: the same config returns at once
        logs.clear()
        assert train(self._cfg(tmp_path), dataset=ds, log=logs.append) == path
        assert any("already trained" in m for m in logs)

    @pytest.mark.usefixtures("synth_tiny")
    @pytest.mark.slow
    def test_memory_limit_below_one_pair_is_refused_before_training(self, tmp_path):
        from bench.config import ConfigError
        from bench.learn.runner import train

        ds = bench.dataset("synth-tiny", resize="48x160")
        logs = []
        with pytest.raises(ConfigError, match=r"one training pair needs about .* over the limit of 0\.0 GiB "
                                              r"\(--memory-limit\)"):
            train(self._cfg(tmp_path, memory_limit=0.001), dataset=ds, log=logs.append)
        assert not list((tmp_path / "models").rglob("*.pt"))
        logs.clear()
        assert train(self._cfg(tmp_path), dataset=ds, log=logs.append).is_file()  # the default limit: it fits
        said = [m for m in logs if m.startswith("memory:")]
        assert len(said) == 1 and "at the peak of a step of 2 pairs" in said[0] and "per pair through" in said[0]
        # and the time the steps should take, from the same measured pair (no earlier training to go by)
        timed = [m for m in logs if m.startswith("time: about")]
        assert len(timed) == 1 and re.search(r"\(1 epoch\(s\) of 2 pairs, from one pair's step measured now: "
                                             r"\d+\.\d\d s\)", timed[0]), timed

    @pytest.mark.usefixtures("synth_tiny")
    @pytest.mark.slow
    def test_zero_epochs_is_the_warm_start_alone_and_finished(self, tmp_path):
        import json

        import torch

        from bench.checkpoints import checkpoint_meta, load_checkpoint, load_trained_transform
        from bench.learn.loop import new_transform
        from bench.learn.runner import train

        ds = bench.dataset("synth-tiny", resize="48x160")
        cfg = self._cfg(tmp_path, epochs=0)
        path = train(cfg, dataset=ds, log=lambda _: None)
        folder = path.parent
        assert checkpoint_meta(path)["epoch"] == 0 and load_checkpoint(folder / "latest.pt")["state"]["finished"]
        assert [r["epoch"] for r in json.loads((folder / "history.json").read_text())] == [0]
        assert (folder / "fidelity.json").is_file()
        start, _ = new_transform(cfg.resolved(), (48, 160))
        trained = load_trained_transform(path)
        for name, value in start.state_dict().items():  # the weights are the warm start's, untouched
            assert torch.equal(value, trained.state_dict()[name]), name
        assert path.parent != train(self._cfg(tmp_path), dataset=ds, log=lambda _: None).parent  # its own folder

    @pytest.mark.usefixtures("synth_tiny")
    @pytest.mark.slow
    @pytest.mark.parametrize("objective", ["direct", "es"])
    def test_an_encoders_random_start_is_drawn_from_the_seed_alone(self, tmp_path, objective):
        """An encoder starts from random weights: they must come from ``cfg.seed``
        alone, not from whatever drew from torch's generator before the transform was
        built. A draw added on the way (a plugin built to read its options, once) moves
        every trajectory, and a cached one then no longer matches a retrain."""
        import torch

        from bench.checkpoints import load_trained_transform
        from bench.learn.loop import new_transform
        from bench.learn.runner import train

        ds = bench.dataset("synth-tiny", resize="48x160")
        # es perturbs a pixel network, so MLP-E (whose encoder es leaves at its start)
        trained_by = ({"objective": "es", "transform": "mlp-e", "matcher": "orb", "matcher_conf": {}}
                      if objective == "es" else {"transform": "sumlog-e"})
        cfg = self._cfg(tmp_path, epochs=0, seed=3, **trained_by)
        path = train(cfg, dataset=ds, log=lambda _: None)
        torch.manual_seed(3)
        start, _ = new_transform(cfg.resolved(), (48, 160))
        trained = load_trained_transform(path).state_dict()
        encoder = [name for name in trained if name.startswith("encoder.") and trained[name].is_floating_point()]
        assert encoder and all(torch.equal(start.state_dict()[name], trained[name]) for name in encoder)

    @pytest.mark.usefixtures("synth_tiny")
    @pytest.mark.slow
    def test_surrogate_grid_scores_the_validation_pairs(self, tmp_path):
        from bench.learn.direct import tune_surrogate

        ds = bench.dataset("synth-tiny", resize="48x160")
        rows = tune_surrogate(self._cfg(tmp_path), [{"temperature": 0.01}, {"temperature": 1.0}], dataset=ds,
                              log=lambda m: None)
        assert [r["options"] for r in rows] == [{"temperature": 0.01}, {"temperature": 1.0}]
        sharp, flat = (r["fidelity"] for r in rows)
        assert sharp["n"] == flat["n"] == 6  # 2 validation pairs x 3
        assert sharp["mean_actual"] == flat["mean_actual"] > 0  # real counts computed once
        # a near-uniform dual softmax spreads each match over every candidate: far lower counts
        assert flat["mean_pred"] < 0.5 * sharp["mean_pred"]

    def test_non_differentiable_front_end_refused(self, tmp_path):
        from bench.config import ConfigError
        from bench.learn.runner import train

        with pytest.raises(ConfigError, match=r"matcher 'orb' is not differentiable; use --objective proxy.*kornia-sift"):
            train(self._cfg(tmp_path, matcher="orb", matcher_conf={}), log=lambda m: None)

    def test_cli_options(self):
        import argparse

        from bench.config import ConfigError
        from bench.learn.cli import _objective_conf, configure_parser

        args = configure_parser(argparse.ArgumentParser()).parse_args(
            ["--matcher", "kornia-sift", "--transform", "sumlog", "--objective", "direct", "--surrogate-opt",
             "temperature=0.02"])
        conf = _objective_conf(args.surrogate_opt, "direct")
        assert args.objective == "direct" and conf == {"temperature": 0.02}
        with pytest.raises(ConfigError, match="unknown option 'temp'"):
            _objective_conf(["temp=1"], "direct")
        es = configure_parser(argparse.ArgumentParser()).parse_args(
            ["--matcher", "orb", "--transform", "mlp", "--objective", "es", "--es-opt", "directions=3"])
        assert _objective_conf(es.es_opt, "es") == {"directions": 3}  # typed as the default
        with pytest.raises(ConfigError, match="--es-opt.*unknown option 'width'"):
            _objective_conf(["width=2"], "es")
