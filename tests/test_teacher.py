"""The teacher route (``bench train --objective direct --teacher``) and the learned
transforms' local-contrast stage (``-T local_contrast=true``)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

import bench
from bench.plugins import build_transform
from bench.transform_base import LocalContrast, local_mean, rescale_pair


class TestLocalContrast:
    def test_shape_and_range(self):
        y = torch.rand(3, 1, 40, 56)
        out = LocalContrast()(y)
        out = out.detach()
        assert out.shape == y.shape and float(out.min()) > 0 and float(out.max()) < 1

    def test_flat_image_maps_to_half(self):
        # no local structure: z = 0 everywhere, sigmoid(0)
        out = LocalContrast()(torch.full((1, 1, 24, 40), 0.3))
        assert torch.allclose(out, torch.full_like(out, 0.5), atol=1e-4)

    @torch.no_grad()
    def test_known_answer_is_invariant_to_global_gain_and_offset(self):
        # standardised against its neighbourhood: a*y + b gives the same output (up to eps)
        y = torch.rand(1, 1, 32, 48, generator=torch.Generator().manual_seed(0))
        stage = LocalContrast(eps=1e-6)
        assert torch.allclose(stage(y), stage(0.25 * y + 0.5), atol=1e-3)
        # a darker copy of a scene (night) comes out as contrasted as the day: what CLAHE does
        day, night = stage(y), stage(0.05 * y)
        assert float((night - day).abs().max()) < 2e-3

    def test_eps_caps_the_gain_on_faint_noise(self):
        noise = 0.5 + 1e-3 * torch.randn(1, 1, 32, 48, generator=torch.Generator().manual_seed(1))
        strong = LocalContrast(eps=1e-6)(noise)
        capped = LocalContrast(eps=0.05)(noise)
        assert float(strong.std()) > 0.15 and float(capped.std()) < 0.01

    def test_local_mean_of_a_constant_and_of_a_ramp(self):
        assert torch.allclose(local_mean(torch.full((2, 2, 20, 30), 0.7), 8), torch.full((2, 2, 20, 30), 0.7))
        ramp = torch.linspace(0, 1, 64).view(1, 1, 1, 64).expand(1, 1, 16, 64)
        # away from the borders a linear ramp's local mean is the ramp itself
        assert torch.allclose(local_mean(ramp, 8)[..., 16:-16], ramp[..., 16:-16], atol=0.02)

    def test_empty_and_one_pixel_inputs(self):
        assert LocalContrast()(torch.rand(0, 1, 8, 8)).shape == (0, 1, 8, 8)
        assert LocalContrast()(torch.rand(1, 1, 1, 1)).shape == (1, 1, 1, 1)

    def test_gradcheck_double(self):
        stage = LocalContrast(cells=(2, 4)).double()
        y = torch.rand(1, 1, 6, 7, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(stage, (y,), eps=1e-6, atol=1e-4)


def rgb_pair(h=48, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(2, 3, h, w, generator=g), torch.rand(2, 3, h, w, generator=g) * 0.2


class TestLearnedTransformsWithTheStage:
    @pytest.mark.parametrize("name", ["sumlog", "sumlog-e", "mlp", "mlp-e"])
    def test_off_by_default_and_trained_with_the_transform_when_on(self, name):
        conf = {"image_size": [48, 64]} if name != "sumlog" else {}
        plain = build_transform(name, conf, training=True)
        assert plain.local_stage is None
        torch.manual_seed(0)
        with_stage = build_transform(name, {**conf, "local_contrast": True}, training=True)
        assert isinstance(with_stage.local_stage, LocalContrast)
        rgb1, rgb2 = rgb_pair()
        o1, o2 = with_stage(rgb1, rgb2)
        assert o1.shape == (2, 1, 48, 64) and float(o1.min()) >= 0 and float(o2.max()) <= 1
        (o1.mean() + o2.std()).backward()
        stage_grads = [p.grad for p in with_stage.local_stage.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in stage_grads)
        assert any(float(g.abs().sum()) > 0 for g in stage_grads)
        assert "local_contrast" in (with_stage.summary() or {})

    def test_the_stage_trains_only_when_given_a_rate(self):
        frozen = build_transform("mlp", {"local_contrast": True}, training=True)
        (own,) = frozen.param_groups(1e-3)  # default: the stage stays at its start
        assert own["lr"] == pytest.approx(1e-3 * frozen.lr_scale)
        assert len(own["params"]) == len(list(frozen.parameters())) - 3
        t = build_transform("mlp", {"local_contrast": True, "local_contrast_lr": 20.0}, training=True)
        own, stage = t.param_groups(1e-3)
        assert stage["lr"] == pytest.approx(1e-3 * 20.0)
        assert {id(p) for p in stage["params"]} == {id(p) for p in t.local_stage.parameters()}
        assert len(own["params"]) + len(stage["params"]) == len(list(t.parameters()))
        # whether and how fast the stage trains is part of what identifies a checkpoint
        assert t.training_key({"local_contrast": True}) == {"local_contrast": True, "local_contrast_lr": 0.0}
        assert t.training_key({"channels": 8}) == {"channels": 8}

    def test_command_line_text_and_toml_values_key_one_checkpoint(self):
        from bench.config import parse_value
        from bench.plugins import learned_transform_class

        cls = learned_transform_class("sumlog")
        typed = cls.training_key({"local_contrast": True, "init_weights": [-0.4, 0.2, 0.4]})
        assert cls.training_key({"local_contrast": parse_value("true"),
                                 "init_weights": parse_value("-0.4,0.2,0.4")}) == typed
        assert typed["init_weights"] == [-0.4, 0.2, 0.4]

    def test_the_stage_follows_the_pair_rescaling(self):
        t = build_transform("sumlog", {"local_contrast": True})
        rgb1, rgb2 = rgb_pair()
        from transforms.sumlog import log_options, sumlog_response

        w = t.weights(2)
        y1, y2 = (sumlog_response(x, w, **log_options(t.conf)) for x in (rgb1, rgb2))
        r1, r2 = rescale_pair(y1, y2, t.conf["rescale"])
        with torch.no_grad():
            o1, o2 = t(rgb1, rgb2)
            assert torch.allclose(o1, t.local_stage(r1)) and torch.allclose(o2, t.local_stage(r2))


class TestTeacherRoute:
    def test_a_teacher_needs_the_direct_objective(self):
        from bench.learn.config import TrainConfig

        with pytest.raises(ValueError, match="--teacher kornia-dense-sift .*--objective direct"):
            TrainConfig(transform="sumlog", matcher="orb", teacher="kornia-dense-sift").resolved()

    @pytest.mark.usefixtures("synth_tiny")
    def test_a_non_differentiable_teacher_is_refused(self, tmp_path):
        from bench.config import ConfigError
        from bench.learn.config import TrainConfig
        from bench.learn.runner import train

        cfg = TrainConfig(transform="sumlog", matcher="viso2", teacher="orb", objective="direct", dataset="synth-tiny",
                          out=str(tmp_path))
        with pytest.raises(ConfigError, match="'orb' is not differentiable"):
            train(cfg, log=lambda m: None)

    def test_cli_passes_the_teacher(self):
        import argparse

        from bench.learn.cli import configure_parser

        args = configure_parser(argparse.ArgumentParser()).parse_args(
            ["--matcher", "viso2", "--transform", "sumlog-e", "--objective", "direct", "--teacher",
             "kornia-dense-sift", "--teacher-opt", "max_features=300", "--preset", "cpu"])
        assert (args.teacher, args.teacher_opt, args.preset) == ("kornia-dense-sift", ["max_features=300"], "cpu")

    @pytest.mark.slow
    @pytest.mark.usefixtures("synth_tiny")
    def test_end_to_end_the_target_chooses_the_epoch(self, tmp_path):
        from bench.checkpoints import checkpoint_meta, load_trained_transform
        from bench.learn.config import TrainConfig
        from bench.learn.pairsets import load_pairsets
        from bench.learn.runner import train
        from bench.transform_base import to_uint8

        cfg = TrainConfig(transform="sumlog", matcher="orb", teacher="kornia-dense-sift",
                          teacher_conf={"max_features": 150, "device": "cpu"}, objective="direct",
                          dataset="synth-tiny", epochs=1, batch_size=2, lr=1e-2, max_train_pairs=2, max_val_pairs=3,
                          max_fidelity_pairs=2, workers=0, out=str(tmp_path / "models"),
                          transform_conf={"local_contrast": True})
        ds = bench.dataset("synth-tiny", resize="48x160")
        logs: list[str] = []
        path = train(cfg, dataset=ds, log=logs.append)
        assert "direct-kornia-dense-sift" in path.parent.name
        meta = checkpoint_meta(path)
        assert meta["matcher"] == "orb" and meta["teacher"] == "kornia-dense-sift" and meta["objective"] == "direct"
        hist = json.loads((path.parent / "history.json").read_text())
        assert [r["epoch"] for r in hist] == [0, 1]  # the start is a candidate
        assert any("teacher; best epoch on orb's real inliers" in m for m in logs)
        # best.pt's validation count is ORB's real count of its 8-bit outputs, recomputed here
        _, _, val, _ = load_pairsets(cfg.resolved(), ds)
        t = load_trained_transform(path)
        orb = bench.matcher("orb", seed=0)
        with torch.no_grad():
            o1, o2 = t(*val.rgb_batch(np.arange(len(val)), "cpu"))
        counts = [orb.match(a, b).num_inliers for a, b in zip(to_uint8(o1), to_uint8(o2))]
        best_row = max(hist, key=lambda r: r["val_cross_inliers"])
        assert best_row["epoch"] == meta["epoch"]
        assert best_row["val_cross_inliers"] == pytest.approx(np.mean(counts))
        assert meta["fidelity"]["n"] == 6 and meta["fidelity_gray"]["n"] == 6


    @pytest.mark.slow
    @pytest.mark.usefixtures("synth_tiny")
    def test_every_target_reuses_the_teachers_weights_and_chooses_its_own_epoch(self, tmp_path):
        """Through a teacher the weights do not depend on the target: a second target
        reuses each epoch's weights (the same as training them afresh gives) and chooses
        its best epoch on its own real inliers."""
        from bench.checkpoints import checkpoint_meta, load_checkpoint, load_trained_transform
        from bench.learn.config import TrainConfig
        from bench.learn.pairsets import load_pairsets
        from bench.learn.paths import dataset_id, resolved_training_config, trajectory_dir
        from bench.learn.runner import train
        from bench.transform_base import to_uint8

        ds = bench.dataset("synth-tiny", resize="48x160")

        def cfg(matcher, out, **kw):
            return TrainConfig(transform="sumlog", matcher=matcher, teacher="kornia-dense-sift",
                               teacher_conf={"max_features": 150, "device": "cpu"}, objective="direct",
                               dataset="synth-tiny", epochs=2, batch_size=2, lr=1e-2, max_train_pairs=4,
                               max_val_pairs=3, max_fidelity_pairs=2, workers=0, out=str(tmp_path / out),
                               transform_conf={"local_contrast": True}, **kw)

        orb_logs: list[str] = []
        orb_path = train(cfg("orb", "models"), dataset=ds, log=orb_logs.append)
        shared = trajectory_dir(resolved_training_config(cfg("orb", "models")), dataset_id(ds))
        assert sorted(p.name for p in shared.glob("epoch-*.pt")) == ["epoch-1.pt", "epoch-2.pt"]
        assert not any("reused from" in m for m in orb_logs)

        sift_logs: list[str] = []
        sift_path = train(cfg("sift", "models"), dataset=ds, log=sift_logs.append)
        assert sift_path.parent.parent.name.startswith("sift-")  # the target's own folder
        assert sum("the teacher's weights reused from" in m for m in sift_logs) == 2
        hist = json.loads((sift_path.parent / "history.json").read_text())
        assert [r.get("teacher_weights") for r in hist] == [None, "reused", "reused"]

        fresh_path = train(cfg("sift", "fresh", resume=False), dataset=ds, log=lambda m: None)
        final = {name: load_checkpoint(p.parent / "latest.pt")["transform_state"]
                 for name, p in (("orb", orb_path), ("sift", sift_path), ("fresh", fresh_path))}
        for key, value in final["fresh"].items():
            torch.testing.assert_close(final["sift"][key], value)
            torch.testing.assert_close(final["orb"][key], value)

        # the epoch the SIFT run chose is SIFT's: its validation count is SIFT's real count
        meta = checkpoint_meta(sift_path)
        best_row = max(hist, key=lambda r: r["val_cross_inliers"])
        assert best_row["epoch"] == meta["epoch"]
        _, _, val, _ = load_pairsets(cfg("sift", "models").resolved(), ds)
        t = load_trained_transform(sift_path)
        sift = bench.matcher("sift", seed=0)
        with torch.no_grad():
            o1, o2 = t(*val.rgb_batch(np.arange(len(val)), "cpu"))
        counts = [sift.match(a, b).num_inliers for a, b in zip(to_uint8(o1), to_uint8(o2))]
        assert best_row["val_cross_inliers"] == pytest.approx(np.mean(counts))

        # --select cross-condition: its own folder, the same trajectory (only the choice
        # differs), and the epoch chosen on ORB's real counts of the cross-condition pairs
        assert val.cross.any() and not val.cross.all()  # the mean differs from all pairs'
        sel_cfg = cfg("orb", "models", select="cross-condition")
        assert trajectory_dir(resolved_training_config(sel_cfg), dataset_id(ds)) == shared
        sel_logs: list[str] = []
        sel_path = train(sel_cfg, dataset=ds, log=sel_logs.append)
        assert sel_path.parent != orb_path.parent
        assert sum("the teacher's weights reused from" in m for m in sel_logs) == 2
        hist = json.loads((sel_path.parent / "history.json").read_text())
        meta = checkpoint_meta(sel_path)
        best_row = max(hist, key=lambda r: r["val_cross_condition_inliers"])
        assert best_row["epoch"] == meta["epoch"]
        t = load_trained_transform(sel_path)
        with torch.no_grad():
            o1, o2 = t(*val.rgb_batch(np.arange(len(val)), "cpu"))
        counts = np.array([bench.matcher("orb", seed=0).match(a, b).num_inliers
                           for a, b in zip(to_uint8(o1), to_uint8(o2))])
        assert best_row["val_cross_condition_inliers"] == pytest.approx(counts[val.cross].mean())
        assert best_row["val_cross_inliers"] == pytest.approx(counts.mean())

    @pytest.mark.slow
    @pytest.mark.usefixtures("synth_tiny")
    def test_a_trajectory_from_another_start_is_refused_not_reused(self, tmp_path):
        """A trajectory is keyed by its recipe, not by where its start came from: one
        trained from another start (other code, a moved generator) must not be passed
        off as this recipe's weights. Same start: reused; another: refused, naming the
        folder and the way out; --no-resume trains it anew; no record: reused, said so."""
        from bench.checkpoints import load_checkpoint
        from bench.config import ConfigError
        from bench.learn.checkpoint import start_fingerprint, torch_save_atomic
        from bench.learn.config import TrainConfig
        from bench.learn.loop import new_transform
        from bench.learn.paths import dataset_id, resolved_training_config, trajectory_dir
        from bench.learn.runner import train

        ds = bench.dataset("synth-tiny", resize="48x160")

        def cfg(matcher, **kw):
            return TrainConfig(transform="sumlog", matcher=matcher, teacher="kornia-dense-sift",
                               teacher_conf={"max_features": 150, "device": "cpu"}, objective="direct",
                               dataset="synth-tiny", epochs=1, batch_size=2, lr=1e-2, max_train_pairs=4,
                               max_val_pairs=3, max_fidelity_pairs=2, workers=0, out=str(tmp_path / "models"),
                               transform_conf={"local_contrast": True}, **kw)

        train(cfg("orb"), dataset=ds, log=lambda m: None)
        epoch1 = trajectory_dir(resolved_training_config(cfg("orb")), dataset_id(ds)) / "epoch-1.pt"
        obj = load_checkpoint(epoch1)
        start = start_fingerprint(new_transform(cfg("orb").resolved(), (48, 160))[0])
        assert obj["meta"]["start"] == pytest.approx(start)

        obj["meta"]["start"] = [v + 0.5 for v in start]  # as if another draw had made the start
        torch_save_atomic(obj, epoch1)
        with pytest.raises(ConfigError, match=r"trained from another start.*--no-resume"):
            train(cfg("sift"), dataset=ds, log=lambda m: None)
        logs: list[str] = []
        train(cfg("sift", resume=False), dataset=ds, log=logs.append)
        assert not any("reused from" in m for m in logs)
        assert load_checkpoint(epoch1)["meta"]["start"] == pytest.approx(start)  # written anew from this start

        del obj["meta"]["start"]
        torch_save_atomic(obj, epoch1)
        logs = []
        train(cfg("orb", select="cross-condition"), dataset=ds, log=logs.append)  # its own folder, the same trajectory
        assert any("records no start" in m for m in logs) and any("reused from" in m for m in logs)

    def test_select_is_checked_and_needs_cross_condition_validation_pairs(self, tmp_path):
        from bench.learn.config import TrainConfig
        from bench.learn.loop import TransformTrainer
        from bench.learn.pairsets import PairSet

        with pytest.raises(ValueError, match="unknown --select 'best'"):
            TrainConfig(transform="sumlog", matcher="orb", select="best").resolved()
        rgb = [(np.zeros((8, 8, 3), np.uint8), np.zeros((8, 8, 3), np.uint8))] * 2
        same = PairSet(rgb, cross=[False, False])
        cfg = TrainConfig(transform="sumlog", matcher="orb", select="cross-condition").resolved()
        with pytest.raises(Exception, match="none of the 2 validation pairs is cross-condition"):
            TransformTrainer(cfg, same, same, same, {}, tmp_path)
        TransformTrainer(dataclasses.replace(cfg, select="all"), same, same, same, {}, tmp_path)  # all: accepted

    def test_no_trajectory_is_shared_without_a_teacher(self):
        from bench.learn.config import TrainConfig
        from bench.learn.paths import trajectory_dir

        own = TrainConfig(transform="sumlog", matcher="kornia-dense-sift", objective="direct").resolved()
        assert trajectory_dir(own, "synth-abc") is None
        proxy = TrainConfig(transform="sumlog", matcher="orb").resolved()
        assert trajectory_dir(proxy, "synth-abc") is None
        taught = TrainConfig(transform="sumlog", matcher="orb", teacher="kornia-dense-sift", objective="direct",
                             out="/m").resolved()
        assert trajectory_dir(taught, "synth-abc").parent == Path("/m/synth-abc/teacher-trajectories")


def test_the_column_label_names_the_teacher_and_the_stage():
    from bench.report import run_label

    config = {"matcher": {"name": "viso2"}, "seed": 0, "dataset": {"name": "synth"},
              "transform": {"name": "sumlog-e", "conf": {"local_contrast": True},
                            "weights": {"trained_for": "viso2", "trained_on": "synth", "preset": "cpu",
                                        "objective": "direct", "teacher": "kornia-dense-sift", "epoch": 3}}}
    assert run_label(config) == "sumlog-e+lc[kornia-dense-sift teacher,cpu]@viso2/synth"
    config["transform"]["conf"]["local_contrast"] = False
    del config["transform"]["weights"]["teacher"]
    assert run_label(config) == "sumlog-e[direct,cpu]@viso2/synth"
    assert run_label(config, "mine") == "mine[direct,cpu]@viso2/synth"  # a grid's label stands as written
