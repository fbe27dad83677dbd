import argparse
import json
import re
import time

import numpy as np
import pytest
import torch

from bench import checkpoints as CK
from bench.config import ConfigError
from bench.learn import checkpoint as C
from bench.learn import cli as train_cli
from bench.learn import config as TC
from bench.learn import fidelity as F
from bench.learn import find as FIND
from bench.learn import labels as labels_mod
from bench.learn import pairsets as PS
from bench.learn import paths as P
from bench.learn import runner as RUN
from bench.learn import trainer as TR
from bench.learn.proxy import MatcherProxy
from tests._learned_fixtures import H, W, rgb_pairs, scene

SMALL_ENC = {"image_size": [24, 32], "encoder_init_channels": 4, "encoder_max_channels": 16}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("BENCH_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


class TestLabelCache:
    def test_second_run_hits(self, cache):
        ps = PS.PairSet(rgb_pairs(4))
        lab1 = labels_mod.Labeller("test-orb-tiny", {"features": 150}, 0, workers=0)
        first = lab1.triplets_cached(ps, None)
        assert lab1.computer.cache.misses == 12 and lab1.computer.cache.hits == 0
        assert lab1.computer.computed == 12
        lab2 = labels_mod.Labeller("test-orb-tiny", {"features": 150}, 0, workers=0)
        second = lab2.triplets_cached(ps, None)
        assert lab2.computer.cache.hits == 12 and lab2.computer.computed == 0
        np.testing.assert_array_equal(first, second)
        assert (first[:, 0] >= first[:, 1]).all()  # a self-match beats the cross pair
        assert list((cache / "labels").iterdir())

    def test_key_includes_conf(self, cache):
        ps = PS.PairSet(rgb_pairs(2))
        labels_mod.Labeller("test-orb-tiny", {"features": 150}, 0, workers=0).triplets_cached(ps, None)
        other = labels_mod.Labeller("test-orb-tiny", {"features": 100}, 0, workers=0)
        other.triplets_cached(ps, None)
        assert other.computer.cache.hits == 0

    def test_digest_content(self):
        a = np.zeros((4, 5), np.uint8)
        b = a.copy()
        assert labels_mod.image_digest(a) == labels_mod.image_digest(b)
        b[0, 0] = 1
        assert labels_mod.image_digest(a) != labels_mod.image_digest(b)
        assert labels_mod.image_digest(a) != labels_mod.image_digest(a.reshape(5, 4))

    def test_worker_pool_counts_and_triplets_equal_in_process(self, cache):
        # One pool for both requests (starting one costs seconds): counts, then triplets.
        g = PS.PairSet(rgb_pairs(3)).gray
        with labels_mod.LabelComputer("test-orb-tiny", {"features": 150}, 0, workers=2) as pool:
            par_counts = pool.count(g)
            par = pool.submit_triplets(g).result()
        loc = labels_mod.LabelComputer("test-orb-tiny", {"features": 150}, 0, workers=0)
        np.testing.assert_array_equal(par_counts, loc.count(g))
        np.testing.assert_array_equal(par, loc.submit_triplets(g).result())
        np.testing.assert_array_equal(par[:, 1], loc.count(g))

    @pytest.mark.parametrize("workers", [0, 1])
    def test_a_label_worker_that_dies_is_named_by_its_pair(self, cache, tmp_path, workers):
        # The labels run on evaluation's crash-isolating pool: the worker that dies is
        # replaced, and the error names the pair, as a crashed evaluation pair's record does.
        from bench import registry
        from bench.executor import WorkerDied
        from tests.test_robustness import FAULTY

        plugin = tmp_path / "faulty_labels.py"
        plugin.write_text(FAULTY.replace('"faulty"', '"faulty-labels"'))
        registry.load_plugin(str(plugin))
        g = [(np.full((48, 64), 40, np.uint8), np.full((48, 64), 40, np.uint8)) for _ in range(3)]
        g[1][1][0, 0] = 255  # the faulty matcher misbehaves on a marked second image
        names = ["route0/q3", "route0/q4", "route1/q0"]
        if workers == 0:  # in this process the plugin's own error stops the count, as in a run with --workers 0
            with labels_mod.LabelComputer("faulty-labels", {"fault": "raise"}, 0, workers=0) as pool, \
                    pytest.raises(RuntimeError, match="plugin bug on this pair"):
                pool.count_triplets_cached(g, names=names)
            return
        with labels_mod.LabelComputer("faulty-labels", {"fault": "kill"}, 0, workers=workers) as pool:
            with pytest.raises(WorkerDied) as err:
                pool.count_triplets_cached(g, names=names)
            message = str(err.value)
            assert message.startswith("training labels (faulty-labels): pair route0/q4: WorkerDied: the worker "
                                      "process died (signal SIGKILL)")
            assert "route0/q3" not in message and "route1/q0" not in message
            # the pool was replaced: the next count runs on it
            np.testing.assert_array_equal(pool.count_triplets_cached([g[0], g[2]]), [[32, 32, 32]] * 2)

    def test_empty(self, cache):
        c = labels_mod.LabelComputer("test-orb-tiny", {}, 0, workers=0)
        assert c.count([]).shape == (0,)
        assert c.submit_triplets([]).result().shape == (0, 3)

    @pytest.mark.parametrize("name", ["orb", "viso2"])
    def test_triplets_detect_each_image_once_with_the_same_counts(self, name):
        import bench

        g = []
        for i in range(3):
            s = (scene(i, 128, 200) * 255).astype(np.uint8)[..., 1]
            g.append((np.ascontiguousarray(s[:, :192]), (s[:, 6:198] * 0.6).astype(np.uint8)))
        m = bench.matcher(name)
        expected = [[m.match(x, y).num_inliers for x, y in ((a, a), (a, b), (b, b))] for a, b in g]
        assert any(r[0] > r[1] for r in expected)  # self pairs beat cross pairs: the order matters
        calls = []
        real = m._extract
        m._extract = lambda img: calls.append(1) or real(img)
        assert labels_mod.count_triplets(m, g) == [tuple(r) for r in expected]
        assert len(calls) == 2 * len(g)



class TestFidelity:
    def test_stats_known_answer(self):
        s = F.fidelity_stats(np.array([1.0, 2.0, 3.0]), np.array([2.0, 4.0, 6.0]))
        assert s["pearson_r"] == pytest.approx(1.0)
        assert s["spearman_rho"] == pytest.approx(1.0)
        assert s["rmse"] == pytest.approx(np.sqrt((1 + 4 + 9) / 3))

    def test_scatter_written(self, tmp_path):
        pred, act = np.arange(6.0), np.arange(6.0) + 1
        kinds = np.array(["self", "cross-condition"] * 3)
        s = F.save_fidelity(tmp_path, pred, act, kinds, "t")
        assert (tmp_path / "fidelity.png").stat().st_size > 1000
        assert json.loads((tmp_path / "fidelity.json").read_text())["by_kind"]["cross-condition"]["n"] == 3
        assert s["pearson_r"] == pytest.approx(1.0)


@pytest.mark.parametrize("name,conf", [("sumlog", {}), ("mlp", {}), ("sumlog-e", SMALL_ENC), ("mlp-e", SMALL_ENC)])
def test_steps_raise_predicted_count(name, conf):
    from bench import registry

    torch.manual_seed(0)
    t = registry.get("transform", name)(**conf)
    proxy = MatcherProxy((H, W), 50.0, init_channels=4, max_channels=8).eval()
    pairs = PS.PairSet(rgb_pairs(4))
    rgb1, rgb2 = pairs.rgb_batch(range(4), "cpu")
    opt = torch.optim.Adam(t.parameters(), lr=3e-2 if name == "sumlog" else 1e-2)
    with torch.no_grad():
        t.eval()
        before = float(proxy(*t(rgb1, rgb2)).mean())
    for _ in range(8):
        TR.transform_step(t, proxy, opt, rgb1, rgb2)
    with torch.no_grad():
        t.eval()
        after = float(proxy(*t(rgb1, rgb2)).mean())
    assert after > before


def _tiny_cfg(tmp_path, transform="sumlog", **kw):
    return TC.TrainConfig(transform=transform, matcher="test-orb-tiny", epochs=2, proxy_epochs=2, batch_size=4,
                         lr=1e-2, proxy_lr=1e-3, workers=0, out=str(tmp_path / "models"), encoder_size=[24, 32], **kw)


def _tiny_sets():
    return PS.PairSet(rgb_pairs(8)), PS.PairSet(rgb_pairs(4, seed=50)), PS.PairSet(rgb_pairs(4, seed=80))


class TestTraining:
    @pytest.mark.slow
    def test_end_to_end_and_round_trip(self, tmp_path, cache):
        logs = []
        path = RUN.train(_tiny_cfg(tmp_path), pairsets=_tiny_sets(), log=logs.append)
        assert path.name == "best.pt" and path.is_file()
        folder = path.parent
        for f in ("latest.pt", "history.json", "fidelity.json", "fidelity.png"):
            assert (folder / f).is_file(), f
        hist = json.loads((folder / "history.json").read_text())
        assert [r["epoch"] for r in hist] == [0, 1, 2]  # the start is a candidate too
        meta = CK.checkpoint_meta(path)
        best_epoch = max(hist, key=lambda r: r["val_cross_inliers"])["epoch"]  # first of ties
        assert meta["epoch"] == best_epoch
        assert meta["matcher"] == "test-orb-tiny" and meta["seed"] == 0
        assert meta["matcher_conf"] == {"features": 150}
        assert meta["dataset"]["name"] == "in-memory"
        assert "pearson_r" in meta["fidelity"] and "pearson_r" in meta["fidelity_gray"]
        # stage-1 proxy shared, with its own Gray fidelity plot
        proxy_dirs = list(folder.parent.glob("proxy-*"))
        assert len(proxy_dirs) == 1 and (proxy_dirs[0] / "fidelity.png").is_file()

        t = CK.load_trained_transform(path)
        t2 = CK.load_trained_transform(path)
        rgb = PS.PairSet(rgb_pairs(2)).rgb_batch([0, 1], "cpu")
        with torch.no_grad():
            a, b = t(*rgb), t2(*rgb)
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
        assert t.checkpoint_meta["transform"] == "sumlog"

        # a saved copy loads back to identical outputs
        p2 = tmp_path / "copy.pt"
        C.save_checkpoint(p2, t, {"note": "copy"})
        t3 = CK.load_trained_transform(p2, expected="sumlog")
        with torch.no_grad():
            c = t3(*rgb)
        assert torch.equal(a[0], c[0])
        assert CK.checkpoint_meta(p2) == {"note": "copy"}

        # finished: a second call returns at once, reusing stage 1 and stage 2
        logs.clear()
        again = RUN.train(_tiny_cfg(tmp_path), pairsets=_tiny_sets(), log=logs.append)
        assert again == path
        assert any("reusing the pre-trained proxy" in m for m in logs)
        assert any("already trained" in m for m in logs)

    @pytest.mark.slow
    def test_resume_from_latest(self, tmp_path, cache):
        cfg = _tiny_cfg(tmp_path, transform="mlp")
        RUN.train(TC.TrainConfig(**{**cfg.__dict__, "epochs": 1}), pairsets=_tiny_sets(), log=lambda m: None)
        # pretend the 1-epoch run was interrupted: mark latest unfinished, ask for 2 epochs
        first = next((tmp_path / "models").rglob("mlp-*"))
        logs = []
        # a different epoch count is a different run folder; copy the partial state there
        path2 = P.transform_dir(cfg.resolved(), first.parent)
        path2.mkdir(parents=True, exist_ok=True)
        obj = torch.load(first / "latest.pt", weights_only=False)
        obj["state"]["finished"] = False
        torch.save(obj, path2 / "latest.pt")
        RUN.train(cfg, pairsets=_tiny_sets(), log=logs.append)
        assert any("resuming mlp at epoch 2" in m for m in logs)
        hist = json.loads((path2 / "history.json").read_text())
        assert [r["epoch"] for r in hist] == [0, 1, 2]

    def test_untrainable_transform_rejected(self, tmp_path, cache):
        with pytest.raises(ConfigError, match="nothing to train"):
            RUN.train(_tiny_cfg(tmp_path, transform="gray"), pairsets=_tiny_sets(), log=lambda m: None)


def test_parser_and_find_or_train_no_train(tmp_path, cache):
    p = train_cli.configure_parser(argparse.ArgumentParser())
    a = p.parse_args(["--matcher", "orb", "--transform", "mlp", "--preset", "paper", "-M", "nfeatures=500"])
    assert a.preset == "paper" and a.matcher_opt == ["nfeatures=500"] and a.device == "auto"
    assert TC.TrainConfig(transform="mlp", matcher="orb", preset="paper").resolved().lr == 1e-4
    assert TC.PRESETS["paper"]["batch_size"] == 8 and TC.PRESETS["paper"]["epochs"] == 10
    with pytest.raises(ConfigError, match="--weights"):
        FIND.find_or_train("mlp", "test-orb-tiny", {}, "x", weights=str(tmp_path / "nope.pt"))


def test_workers_mean_what_they_mean_for_run(tmp_path, cache):
    """--workers: left out one per core, 0 in this process, a negative count the error run gives."""
    from bench.executor import default_workers

    sets = _tiny_sets()
    info = {"name": "in-memory", "id": "in-memory"}

    def trainer(workers):
        cfg = TC.TrainConfig(**{**_tiny_cfg(tmp_path).__dict__, "workers": workers}).resolved()
        return TR.Trainer(cfg, *sets, info, tmp_path / "t", log=lambda m: None)

    assert trainer(0).labeller.computer.workers == 0
    assert trainer(None).labeller.computer.workers == min(default_workers(), sum(len(s) for s in sets))
    with pytest.raises(ConfigError, match=r"^--workers -1: expected 0 \(run in this process\), a positive count"):
        trainer(-1)
    args = train_cli.configure_parser(argparse.ArgumentParser()).parse_args(["--matcher", "orb", "--transform", "mlp"])
    assert args.workers is None
    args.workers, args.dataset = -1, str(tmp_path / "no-such-spec.toml")
    with pytest.raises(ConfigError, match=r"^--workers -1"):  # before the (missing) dataset is read
        train_cli.main(args)


def test_train_ends_with_its_time(tmp_path, cache, monkeypatch, capsys):
    import bench

    def train(cfg, executor=None):  # a checkpoint "trained" in half a second
        time.sleep(0.5)
        return C.save_checkpoint(tmp_path / "best.pt", bench.transform(cfg.transform), {"matcher": cfg.matcher})

    monkeypatch.setattr(train_cli, "train", train)
    args = train_cli.configure_parser(argparse.ArgumentParser()).parse_args(
        ["--matcher", "orb", "--transform", "sumlog", "--workers", "0"])
    assert train_cli.main(args) == 0
    captured = capsys.readouterr()
    assert f"best checkpoint: {tmp_path / 'best.pt'}" in captured.out
    last = captured.err.splitlines()[-1]
    found = re.fullmatch(r"\[bench\] train sumlog for orb \(direct, cpu preset\): done in (\d\.\d) s", last)
    assert found, last
    assert 0.5 <= float(found[1]) < 9


def test_perf_training_figures_time_the_trainers_public_steps(tmp_path, cache):
    """``bench perf --training`` (each checkout's own) times the steps the trainer runs:
    every figure of perf_train.FIGURES is measured on a tiny trainer, none is missing."""
    from bench import perf_train

    train = PS.PairSet(rgb_pairs(8))
    cfg = _tiny_cfg(tmp_path).resolved()
    trainer = TR.Trainer(cfg, train, train, PS.PairSet([]), {"name": "in-memory", "id": "in-memory"},
                         tmp_path / "t", log=lambda m: None,
                         labeller=labels_mod.Labeller(cfg.matcher, cfg.matcher_conf, cfg.seed, 0, use_cache=False))
    probe = perf_train.TrainingProbe.build(trainer, train, rounds=1)
    assert [len(b) for b in probe.batches] == [4, 4]
    rates = {key: measure(probe) for key, _label, measure in perf_train.FIGURES}
    assert set(rates) == {"labels", "labels_outputs", "net1", "net2", "step2"}
    assert all(np.isfinite(r) and r > 0 for r in rates.values()), rates
    assert not (cache / "labels").exists()  # counted every time, never read from the label cache


def test_a_direct_checkpoint_is_keyed_by_its_training_split():
    """Weights trained on one split are never reused for another (the leak a shared folder
    would be), while the folders trained on ``train`` keep the names they have."""
    cfg = TC.TrainConfig(transform="sumlog-e", matcher="orb", objective="direct", teacher="kornia-dense-sift",
                         teacher_conf={"max_features": 1000}, preset="cpu", transform_conf={"local_contrast": True})
    on_train = P.best_checkpoint(cfg, "synth-8c0ea5")
    # the folder docs/results.md names for ORB SumLog-E+lc (frozen keys: docs in bench.learn.paths)
    assert on_train.parent.name == "sumlog-e-direct-kornia-dense-sift-b2395381-cpu-s0"
    other = P.best_checkpoint(TC.TrainConfig(**{**cfg.__dict__, "train_split": "route1"}), "synth-8c0ea5")
    assert other.parent != on_train.parent and other.parent.parent == on_train.parent.parent
    resolved = P.resolved_training_config(cfg)
    moved = P.resolved_training_config(TC.TrainConfig(**{**cfg.__dict__, "train_split": "route1"}))
    assert P.trajectory_dir(resolved, "d") != P.trajectory_dir(moved, "d")


class TestTimings:
    """What a training says before it starts, and the time it leaves for the next one."""

    def _line(self, cfg, seconds, work, machine=None, **recipe):
        from bench.learn import timings

        return json.dumps({"machine": machine or timings.machine(), "recipe": {**timings.recipe(cfg, False), **recipe},
                           "work": work, "seconds": seconds, "created": "2026-12-25T00:00:00"})

    def test_estimate_scales_this_machines_times_of_the_same_recipe(self, tmp_path):
        from bench.learn import timings

        cfg = _tiny_cfg(tmp_path).resolved()  # 2 epochs
        root = P.models_root(cfg)
        root.mkdir(parents=True)
        (root / timings.RECORD).write_text("\n".join([
            self._line(cfg, 100.0, 10), self._line(cfg, 300.0, 30),
            self._line(cfg, 5.0, 10, machine="64 x another CPU"),  # another machine
            self._line(cfg, 7.0, 10, objective="es"),  # another recipe
            '{"machine": "cut short',  # a line a crash left half-written
        ]) + "\n")
        assert timings.work(cfg, 10) == 20
        assert timings.estimate(cfg, False, 10) == (200.0, 2)  # 100 s and 300 s, each scaled to 20 pair-epochs
        assert timings.estimate(cfg, True, 10) is None  # a reused teacher trajectory is another recipe
        line = timings.plan_line(cfg, tmp_path / "folder", (10, 4, 2), False)
        assert "estimated 3 min 20 s from 2 earlier training(s) of this recipe on this machine" in line
        assert ("sumlog for test-orb-tiny: objective proxy, quick preset (2 proxy + 2 transform epochs, batch 4, "
                "lr 0.01; 10 train / 4 val") in line

    @pytest.mark.slow
    def test_a_training_says_its_plan_and_leaves_its_time(self, tmp_path, cache):
        from bench.learn import timings

        cfg = _tiny_cfg(tmp_path)
        logs = []
        path = RUN.train(cfg, pairsets=_tiny_sets(), log=logs.append)
        plans = [m for m in logs if m.startswith("training sumlog for test-orb-tiny: objective")]
        assert len(plans) == 1 and f"checkpoint in {path.parent}" in plans[0]
        assert "no earlier training of this recipe on this machine" in plans[0]
        assert any(re.search(r"epoch 1: .*, about [0-9.]+ (s|min [0-9]+ s) left \(1 epoch\(s\)\)", m) for m in logs)
        (line,) = (P.models_root(cfg.resolved()) / timings.RECORD).read_text().splitlines()
        assert json.loads(line)["work"] == 8 * 2 and json.loads(line)["seconds"] > 0
        # finished: nothing to plan, nothing timed; the estimate now has one time
        logs.clear()
        assert RUN.train(cfg, pairsets=_tiny_sets(), log=logs.append) == path
        assert not any(m.startswith("training sumlog for test-orb-tiny: objective") for m in logs)
        assert len((P.models_root(cfg.resolved()) / timings.RECORD).read_text().splitlines()) == 1
        assert timings.estimate(cfg.resolved(), False, 8)[1] == 1
