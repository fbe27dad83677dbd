"""Splits are part of the Dataset contract: every kind declares them, unknown ones fail."""

import textwrap

import pytest

from bench.cli import main
from bench.config import ConfigError
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR
from tests.test_adapters_vkitti import N, write_vkitti1
from tests.test_run import write_routes


def write_pairs_spec(tmp_path, body: str, splits: str = ""):
    spec = tmp_path / "p.toml"
    spec.write_text(textwrap.dedent(f"""
        name = "p"
        kind = "pairs"
        root = "."
        {splits}
    """) + textwrap.dedent(body))
    return spec


PAIRS = """
[[pairs]]
sequence = "a"
conditions = "day-night"
image1 = "a1.png"
image2 = "a2.png"

[[pairs]]
sequence = "b"
conditions = "day-dusk"
image1 = "b1.png"
image2 = "b2.png"

[[pairs]]
sequence = "c"
conditions = "day-night"
image1 = "c1.png"
image2 = "c2.png"
split = "train"

[[pairs]]
sequence = "c"
conditions = "day-night"
image1 = "c3.png"
image2 = "c4.png"
split = ["val", "test"]
"""


class TestPairsSplits:
    @pytest.mark.parametrize("name", ["hpatches-pairs", "robotcar-pairs"])
    def test_shipped_pairs_have_no_train_split(self, name):
        ds = load_dataset(name)
        assert ds.split_names() == ["test", "all"]
        assert len(ds.pairs("test")) == len(ds.pairs("all")) > 0
        assert ds.train_split("test") is None
        with pytest.raises(ConfigError, match=r"no split 'train'.*splits are test, all.*train the transform on another"):
            ds.training_pairs("train")

    def test_unknown_split_lists_the_valid_ones(self):
        ds = load_dataset("hpatches-pairs")
        with pytest.raises(ConfigError, match=r"no split 'nonsense'; its splits are test, all"):
            ds.pairs("nonsense")

    def test_split_per_pair_and_per_sequence(self, tmp_path):
        ds = load_dataset(write_pairs_spec(tmp_path, PAIRS, "[splits]\ntrain = ['b']"))
        assert ds.split_names() == ["test", "train", "val", "all"]
        ids = lambda split: [p.pair_id for p in ds.pairs(split)]
        # a: nothing assigns it -> test only; b: listed under [splits] train; c: per pair.
        assert ids("test") == ["a/a1-a2", "c/c3-c4"]
        assert ids("train") == ["b/b1-b2", "c/c1-c2"]
        assert ids("val") == ["c/c3-c4"]
        assert len(ids("all")) == 4
        assert ds.train_split("test") == "train" and ds.train_split("train") is None
        assert [p.pair_id for p in ds.training_pairs("train")] == ids("train")

    def test_condition_filter(self, tmp_path):
        ds = load_dataset(write_pairs_spec(tmp_path, PAIRS))
        assert [p.pair_id for p in ds.pairs("all", [("day", "night")])] == ["a/a1-a2", "c/c1-c2", "c/c3-c4"]
        with pytest.raises(ConfigError, match=r"no pair has conditions day-rain; .* day-dusk, day-night"):
            ds.pairs("test", [("day", "rain")])
        with pytest.raises(ConfigError, match="query offset applies to routes datasets only"):
            ds.pairs("test", query_offset=1)

    @pytest.mark.parametrize("bad,match", [
        ("split = 3", r"pairs\[0\]\.split must be a split name"),
        ("split = 'all'", r"'all' is every pair"),
    ])
    def test_bad_split_field(self, tmp_path, bad, match):
        body = "[[pairs]]\nimage1 = 'a.png'\nimage2 = 'b.png'\n" + bad + "\n"
        with pytest.raises(ConfigError, match=match):
            load_dataset(write_pairs_spec(tmp_path, body))

    def test_cli_split_nonsense_is_an_error(self, tmp_path, capsys):
        rc = main(["run", "--dataset", "hpatches-pairs", "--split", "nonsense", "--out", str(tmp_path), "--quiet"])
        assert rc == 2
        assert "no split 'nonsense'" in capsys.readouterr().err
        assert not any(tmp_path.iterdir())


class TestRoutesSplits:
    def test_declared_splits_all_and_unknown(self, tmp_path):
        ds = load_dataset(write_routes(tmp_path))
        assert ds.split_names() == ["test", "train", "all"]
        assert {p.sequence for p in ds.pairs("test")} == {"r1"}
        assert {p.sequence for p in ds.pairs("all")} == {"r0", "r1"}
        assert {p.sequence for p in ds.training_pairs("train", window=1)} == {"r0"}
        assert ds.train_split("test") == "train"
        with pytest.raises(ConfigError, match=r"no split 'tset' \(did you mean 'test'\?\); its splits are test, train, all"):
            ds.pairs("tset")

    def test_vkitti_leave_one_world_out_has_no_plain_train(self, tmp_path):
        write_vkitti1(tmp_path, frames=N)
        ds = load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path)
        names = ds.split_names()
        assert "train" not in names and {"test", "test-0006", "train-0006", "all"} <= set(names)
        assert ds.train_split("test-0006") == "train-0006"
        # `test` is every world: no single training split is disjoint from it.
        assert ds.train_split("test") is None
        for w in ["0001", "0002", "0006", "0018", "0020"]:
            train = {p.sequence for p in ds.training_pairs(f"train-{w}", 0, [("sunset", "morning")])}
            assert w not in train and train | {w} == set(ds.route_names)
        with pytest.raises(ConfigError, match=r"no split 'train'"):
            ds.training_pairs("train")
