"""The learned-transform protocol end to end: checkpoints are authoritative, training
never sees an evaluation image, and a run says what trained its transform."""

from pathlib import Path

import pytest
import torch

import bench
from bench.config import ConfigError
from bench.learn import checkpoint as C
from bench.learn import config as TC
from bench.learn import find as FIND
from bench.learn import pairsets as PS
from bench.learn import trainer as TR
from bench.report import load_run
from tests import _learned_fixtures  # noqa: F401  (registers test-orb-tiny)
from tests import test_run as run_fixtures
from tests._learned_fixtures import rgb_pairs


def write_routes(root: Path, same_content: bool = False, splits=("r0", "r1")) -> Path:
    """Two routes x (day, dusk), 5 frames; each route its own texture unless ``same_content``."""
    return run_fixtures.write_routes(root, frames=5, same_content=same_content, splits=splits, train_window=2)


@pytest.fixture
def tiny_preset(monkeypatch):
    """The quick preset shrunk to seconds (what bench run trains when it must)."""
    monkeypatch.setitem(TC.PRESETS, "quick", {**TC.PRESETS["quick"], "epochs": 1, "proxy_epochs": 1, "batch_size": 4,
                                             "max_train_pairs": 12, "max_val_pairs": 4, "max_fidelity_pairs": 4,
                                             "encoder_size": [16, 24]})


def _sumlog_checkpoint(path: Path, weights=(0.299, 0.587, 0.114)) -> Path:
    t = bench.transform("sumlog", init_weights=list(weights))
    return C.save_checkpoint(path, t, {"matcher": "orb", "dataset": {"name": "elsewhere"}})


class TestCheckpointsAreAuthoritative:
    def test_weights_of_another_transform_refused(self, tmp_path):
        ckpt = _sumlog_checkpoint(tmp_path / "s.pt")
        spec = write_routes(tmp_path / "d")
        with pytest.raises(ConfigError, match="holds a trained 'sumlog', not 'mlp'"):
            bench.run("orb", "mlp", str(spec), weights=str(ckpt), out=tmp_path / "r", workers=1, progress=False)
        with pytest.raises(ConfigError, match="nothing to load"):
            bench.run("orb", "gray", str(spec), weights=str(ckpt), out=tmp_path / "r", workers=1, progress=False)
        with pytest.raises(ConfigError, match="holds a trained 'sumlog'"):
            C.load_trained_transform(ckpt, expected="mlp-e")

    def test_not_a_checkpoint(self, tmp_path):
        bad = tmp_path / "bad.pt"
        torch.save({"weights": 1}, bad)
        with pytest.raises(ConfigError, match="not a matchbench transform checkpoint"):
            C.checkpoint_meta(bad)

    def test_weights_used_as_given_and_digest_in_run_identity(self, tmp_path):
        spec = write_routes(tmp_path / "d")
        a = _sumlog_checkpoint(tmp_path / "a.pt")
        b = _sumlog_checkpoint(tmp_path / "b.pt", (-0.4, 0.2, 0.4))
        kw = {"out": tmp_path / "r", "workers": 1, "progress": False, "verbose": False}
        ra = bench.run("test-orb-tiny", "sumlog", str(spec), weights=str(a), **kw)
        rb = bench.run("test-orb-tiny", "sumlog", str(spec), weights=str(b), **kw)
        assert ra.attrs["run_dir"] != rb.attrs["run_dir"]
        label, config, _ = load_run(ra.attrs["run_dir"])
        assert config["transform"]["weights"]["sha1"] == C.checkpoint_digest(a)
        assert label == "sumlog@orb/elsewhere"  # trained elsewhere for another matcher: the label says so
        assert ra["inliers"].tolist() != rb["inliers"].tolist()

    def test_no_train_refuses_when_none_exists(self, tmp_path):
        spec = write_routes(tmp_path / "d")
        with pytest.raises(ConfigError, match="no trained 'sumlog' checkpoint.*--no-train"):
            bench.run("orb", "sumlog", str(spec), no_train=True, out=tmp_path / "r", workers=1, progress=False)

    def test_empty_validation_is_an_error(self, tmp_path):
        cfg = TC.TrainConfig(transform="sumlog", matcher="test-orb-tiny", epochs=1, proxy_epochs=1, batch_size=4,
                             workers=-1, out=str(tmp_path / "m"))
        with pytest.raises(ConfigError, match="empty validation set"):
            TR.train(cfg, pairsets=(PS.PairSet(rgb_pairs(6)), PS.PairSet([]), PS.PairSet([])), log=lambda m: None)


class TestNoLeakage:
    def test_shared_path_refused(self, tmp_path):
        ds = bench.dataset(str(write_routes(tmp_path / "d", splits=("r0", "r0"))))
        cfg = TC.TrainConfig(transform="sumlog", matcher="test-orb-tiny").resolved()
        with pytest.raises(ConfigError, match=r"training image\(s\) are also evaluation images"):
            PS.load_pairsets(cfg, ds)

    def test_copied_content_refused(self, tmp_path):
        ds = bench.dataset(str(write_routes(tmp_path / "d", same_content=True)))
        cfg = TC.TrainConfig(transform="sumlog", matcher="test-orb-tiny").resolved()
        with pytest.raises(ConfigError, match="same content as"):
            PS.load_pairsets(cfg, ds)

    def test_evaluation_pairs_of_another_dataset_checked(self, tmp_path):
        train_ds = bench.dataset(str(write_routes(tmp_path / "d")))
        from bench.pairs import test_pairs, training_pairs

        own_train = training_pairs(train_ds, "train")
        assert FIND.training_dataset("ignored", train_ds)[0] is train_ds
        assert FIND.training_dataset(train_ds)[1:] == ("train", "test")
        with pytest.raises(ConfigError, match="also evaluation images"):
            FIND.find_or_train("sumlog", "test-orb-tiny", {}, train_ds, train_dataset=train_ds, eval_pairs=own_train[:2])
        # the test split is disjoint: no complaint before training would start
        assert PS.assert_disjoint(own_train, test_pairs(train_ds, "test"), "x") is None

    def test_pair_kinds(self, tmp_path):
        from bench.pairs import training_pairs

        ds = bench.dataset(str(write_routes(tmp_path / "d")))
        kinds = {p.conditions: PS.is_cross_condition(p) for p in training_pairs(ds, "train")}
        assert kinds == {"day-day": False, "day-dusk": True, "dusk-dusk": False}


def test_headline_path_trains_then_finds(tmp_path, tiny_preset):
    """``bench run --transform sumlog`` trains a checkpoint when none exists, evaluates it,
    and the next run (even with no_train) finds it instead of training again."""
    spec = write_routes(tmp_path / "d")
    kw = {"out": tmp_path / "r", "workers": 1, "progress": False, "verbose": False}
    df = bench.run("test-orb-tiny", "sumlog", str(spec), **kw)
    label, config, _ = load_run(df.attrs["run_dir"])
    w = config["transform"]["weights"]
    assert w["trained_for"] == "test-orb-tiny" and w["trained_on"] == "tiny" and label == "sumlog"
    assert Path(w["path"]).name == "best.pt" and Path(w["path"]).is_file()
    again = bench.run("test-orb-tiny", "sumlog", str(spec), no_train=True, **kw)
    assert again.attrs["run_dir"] == df.attrs["run_dir"]
    assert again["inliers"].tolist() == df["inliers"].tolist()
