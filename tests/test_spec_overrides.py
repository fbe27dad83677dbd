"""Spec fields overridden from the command line (--set) and errors that say what to pass."""

import shutil

import numpy as np
import pytest

from bench.cli import main
from bench.config import ConfigError, parse_value
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR
from tests.test_adapters_inthedark import V, write_vtr
from tests.test_adapters_vkitti import write_vkitti1


class TestParse:
    @pytest.mark.parametrize("raw,value", [
        ("0001,0002", ["0001", "0002"]),
        ("0006", "0006"),
        ("10", 10),
        ("0.5", 0.5),
        ("true", True),
        ('[["clone", "night"]]', [["clone", "night"]]),
        ("2014-12-10-18-10-50", "2014-12-10-18-10-50"),
        ("2014-12-10", "2014-12-10"),  # a date stays text
        ("night", "night"),
    ])
    def test_values(self, raw, value):
        assert parse_value(raw) == value


class TestOverrides:
    def test_routes_and_protocol(self, tmp_path):
        write_vkitti1(tmp_path, frames=3)
        ds = load_dataset(SPEC_DIR / "vkitti.toml", tmp_path,
                          overrides=["routes=0006,0018", "protocol.condition_pairs=[['clone', 'fog']]"])
        assert ds.route_names == ["0006", "0018"]
        # Leave-one-world-out follows the routes given.
        assert ds.routes("train-0006") == ["0018"] and "test-0001" not in ds.split_names()
        assert ds.protocol["query_offset"] == 0  # untouched protocol fields keep the template's
        assert ds.condition_pairs() == [("clone", "fog")]
        assert ds.describe()["overrides"] == {"protocol.condition_pairs": "[['clone', 'fog']]",
                                              "routes": "['0006', '0018']"}

    def test_a_single_value_for_a_list_field(self, tmp_path):
        write_vtr(tmp_path)
        ds = load_dataset("inthedark", tmp_path, overrides={"routes": "0041"})
        assert ds.routes("test") == ["0041"] and len(ds.pairs("test")) == V

    def test_unknown_field_suggests_the_right_one(self):
        with pytest.raises(ConfigError, match=r"--set rotues: .* has no field 'rotues' \(did you mean 'routes'\?\)"):
            load_dataset("vkitti", overrides=["rotues=0001"])
        with pytest.raises(ConfigError, match=r"--set 'routes': expected KEY=VALUE"):
            load_dataset("vkitti", overrides=["routes"])

    def test_cli_set_changes_the_evaluated_runs(self, tmp_path):
        write_vtr(tmp_path / "data")
        out = tmp_path / "results"
        rc = main(["run", "--dataset", "inthedark", "--data-root", str(tmp_path / "data"), "--set", "routes=0006",
                   "--matcher", "orb", "--out", str(out), "--quiet", "--workers", "0"])
        assert rc == 0
        (run_dir,) = out.iterdir()
        pairs = (run_dir / "pairs.csv").read_text().splitlines()
        assert len(pairs) == 1 + V and all(",0006," in line for line in pairs[1:])
        assert "overrides" in (run_dir / "config.toml").read_text()


class TestErrorsSayWhatToPass:
    def test_missing_world(self, tmp_path):
        write_vkitti1(tmp_path, frames=3)
        shutil.rmtree(tmp_path / "vkitti_1.3.1_rgb" / "0018")
        ds = load_dataset("vkitti", tmp_path)
        with pytest.raises(ConfigError, match=r"0018/sunset: folder not found.*To go on without it: to leave route "
                                              r"'0018' out, pass --set routes=.*0001,0002,0006,0020.*--split \(test-0001"):
            ds.pairs("test")
        assert len(ds.pairs("test-0006")) == 2 * 3  # what the hint offers works

    def test_missing_condition(self, tmp_path):
        write_vkitti1(tmp_path, frames=3)
        with pytest.raises(ConfigError, match=r"0001_fog\.txt.*--map-condition M --query-condition Q \(conditions: clone"):
            load_dataset("vkitti", tmp_path).pairs("test", [("clone", "fog")])
        with pytest.raises(ConfigError, match=r"unknown condition 'snow'.*--map-condition/--query-condition"):
            load_dataset("vkitti", tmp_path).pairs("test", [("clone", "snow")])

    def test_missing_run(self, tmp_path):
        write_vtr(tmp_path)
        with pytest.raises(ConfigError, match=r"run_000027: folder not found.*pass --set routes="):
            load_dataset("inthedark", tmp_path).pairs("test")
        np.testing.assert_equal(len(load_dataset("inthedark", tmp_path, overrides=["routes=0006,0041"]).pairs()), 2 * V)
