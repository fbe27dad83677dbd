"""The one TOML writer and the one ``KEY=VALUE`` grammar of the command line."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from bench.config import ConfigError, dump_toml, loads_toml, parse_key_values, parse_options
from bench.datasets import parse_overrides


class TestTomlWriter:
    def test_round_trip_of_what_the_harness_writes(self):
        data = {"config_hash": "ab12", "seed": np.int64(3), "score": np.float32(0.5), "size": (192, 640),
                "weights": np.array([0.5, -0.25, -0.25]), "flag": True, "name": 'quote " and \\ and é 𝄞',
                "dataset": {"resize": {"height": 384, "width_multiple": 1}, "routes": ["0001", "0002"]},
                "matchers": [{"name": "orb", "conf": {"max_features": 500}}, {"name": "sift"}]}
        back = loads_toml(dump_toml(data))
        assert back == {**data, "seed": 3, "score": 0.5, "size": [192, 640], "weights": [0.5, -0.25, -0.25]}
        assert type(back["seed"]) is int

    def test_none_is_left_out_not_written_as_text(self):
        text = dump_toml({"limit": None, "protocol": {"limit": None, "split": "test"}, "weights": None})
        assert "none" not in text.lower()
        assert loads_toml(text) == {"protocol": {"split": "test"}}

    def test_none_inside_an_array_names_the_field(self):
        with pytest.raises(ValueError, match=r"protocol\.sizes: a TOML array cannot hold None"):
            dump_toml({"protocol": {"sizes": [1, None]}})

    def test_the_file_is_replaced_whole(self, tmp_path, monkeypatch):
        """A writer that fails half-way leaves the old file and no temporary file behind."""
        import tomli_w

        from bench.store import write_toml

        path = tmp_path / "config.toml"
        write_toml(path, {"a": 1}, comment="first")
        assert path.read_text().startswith("# first\n") and loads_toml(path.read_text()) == {"a": 1}

        def broken(*_a, **_k):
            raise RuntimeError("disk full")

        monkeypatch.setattr(tomli_w, "dumps", broken)
        with pytest.raises(RuntimeError):
            write_toml(path, {"a": 2})
        assert loads_toml(path.read_text()) == {"a": 1}
        assert [p.name for p in tmp_path.iterdir()] == ["config.toml"]


class TestKeyValueGrammar:
    """``--matcher-opt``, ``--set`` and ``--surrogate-grid`` read ``KEY=VALUE`` alike."""

    @pytest.mark.parametrize("raw,value", [
        ("500", 500), ("0.5", 0.5), ("true", True), ("USAC_MAGSAC", "USAC_MAGSAC"), ('"a=b"', "a=b"),
        ("[1, 0, 0]", [1, 0, 0]), ("1,0,0", ["1", "0", "0"]), ("0001,0002", ["0001", "0002"]),
        ("2014-12-10-18-10-50", "2014-12-10-18-10-50"),
    ])
    def test_values(self, raw, value):
        assert parse_key_values([f"k={raw}"], "--x", "k=1") == {"k": value}

    @pytest.mark.parametrize("flag,parse", [
        ("--matcher-opt", lambda items: parse_options(items, "--matcher-opt")),
        ("--set", parse_overrides),
    ])
    @pytest.mark.parametrize("token", ["max_features", "=500", " =1"])
    def test_a_bad_token_is_named_with_its_flag(self, flag, parse, token):
        with pytest.raises(ConfigError) as err:
            parse([token])
        assert str(err.value).startswith(f"{flag} {token!r}: expected KEY=VALUE, e.g. {flag} ")

    def test_a_list_option_from_text_takes_its_items_type(self):
        import bench

        t = bench.transform("sumlog-fixed", **parse_options(["weights=2,-1,-1"], "--transform-opt"))
        assert t.conf["weights"] == [2.0, -1.0, -1.0] and all(type(w) is float for w in t.conf["weights"])
        with pytest.raises(ConfigError, match=r"option 'weights' item 1: expected float, got 'x'"):
            bench.transform("sumlog-fixed", weights=["1", "x", "0"])

    def test_surrogate_grid_shares_the_grammar(self):
        from bench.learn import cli

        args = cli.configure_parser(argparse.ArgumentParser()).parse_args(
            ["--matcher", "kornia-sift", "--transform", "mlp", "--objective", "direct",
             "--surrogate-grid", "temperature"])
        with pytest.raises(ConfigError, match=r"^--surrogate-grid 'temperature': expected KEY=VALUE, e\.g\. "
                                              r"--surrogate-grid temperature=0\.005,0\.01,0\.02$"):
            cli.main(args)
        args.surrogate_grid = ["nope=1,2"]
        with pytest.raises(ConfigError, match="--surrogate-grid: unknown option 'nope'"):
            cli.main(args)
