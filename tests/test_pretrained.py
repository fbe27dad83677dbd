"""The default recipes and the checkpoints shipped with them (issue 36).

A learned transform given no recipe trains the pair's default recipe
(``bench/learn/recipes.py``); where matchbench ships that training's checkpoint
(``bench/pretrained/``), a run loads it instead of training, bit for bit the weights the
results page was made with.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bench.checkpoints import (
    SHIPPED_DIR,
    checkpoint_digest,
    load_checkpoint,
    load_trained_transform,
    shipped_checkpoint,
)
from bench.config import ConfigError
from bench.learn.checkpoint import save_checkpoint
from bench.learn.recipes import DEFAULT_RECIPES, TEACHER_ROUTE, default_recipe
from bench.learn.ship import ship
from bench.plugins import build_transform
from tests import _learned_fixtures  # noqa: F401  (registers test-orb-tiny)

SHIPPED = sorted(SHIPPED_DIR.glob("*.json"))


def _finished(folder: Path, transform, meta: dict) -> Path:
    best = folder / "best.pt"
    save_checkpoint(best, transform, meta)
    save_checkpoint(folder / "latest.pt", transform, meta, state={"finished": True})
    return best


def _images() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)


class TestDefaultRecipes:
    def test_every_entry_parses_and_names_its_transform(self):
        for (transform, matcher) in DEFAULT_RECIPES:
            assert default_recipe(transform, matcher).name == transform

    def test_known_answers(self):
        assert default_recipe("mlp", "viso2").teacher == TEACHER_ROUTE["teacher"]
        orb = default_recipe("sumlog", "orb")
        assert orb.objective == "direct" and orb.preset == "cpu" and orb.select == "cross-condition"
        assert orb.transform_opt == {"local_contrast": True, "init_weights": [-0.4, 0.2, 0.4]}
        assert default_recipe("mlp-e", "orb").lr == 1e-2 and default_recipe("mlp-e", "sift").lr is None

    def test_a_pair_without_an_entry_keeps_bench_train_defaults(self):
        r = default_recipe("mlp", "akaze")
        assert (r.objective, r.preset, r.teacher, r.select, r.transform_opt) == ("proxy", "quick", None, "all", {})

    def _args(self, *argv: str) -> argparse.Namespace:
        from bench.learn.cli import configure_parser

        return configure_parser(argparse.ArgumentParser()).parse_args(["--matcher", "orb", "--transform", "mlp-e", *argv])

    def test_bench_train_without_recipe_options_trains_the_default(self):
        from bench.learn.cli import recipe_of

        assert recipe_of(self._args()) == default_recipe("mlp-e", "orb")

    def test_a_recipe_option_replaces_its_field_only(self):
        from bench.learn.cli import recipe_of

        r = recipe_of(self._args("--preset", "quick", "--lr", "0.003"))
        assert (r.objective, r.teacher, r.preset, r.lr, r.select) == ("direct", "kornia-dense-sift", "quick", 0.003,
                                                                     "cross-condition")

    def test_another_objective_sets_the_recipe_aside(self):
        from bench.learn.cli import recipe_of

        r = recipe_of(self._args("--objective", "proxy"))
        assert (r.objective, r.teacher, r.preset, r.transform_opt, r.lr) == ("proxy", None, "quick", {}, None)


class TestShippedFiles:
    @pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
    def test_loads_and_is_what_its_default_recipe_trains(self, path):
        from bench.learn.find import expected_checkpoint, training_dataset

        doc = json.loads(path.read_text())
        transform, matcher = doc["transform"], doc["meta"]["matcher"]
        assert path.stem == f"{transform}-{matcher}"
        t = load_trained_transform(path, expected=transform)
        g1, g2 = t.apply_uint8(*_images())
        assert g1.shape == g2.shape == (48, 64) and g1.dtype == np.uint8 and g1.std() > 0
        train_ds, _, _ = training_dataset("synth", None, "test", lambda m: None)
        expected = expected_checkpoint(transform, matcher, {}, train_ds)
        assert shipped_checkpoint(expected) == path  # the default recipe's training, on today's synth data

    def test_the_six_default_recipes_of_sumlog_and_mlp_ship(self):
        assert {p.stem for p in SHIPPED} == {f"{t}-{m}" for t in ("sumlog", "mlp") for m in ("viso2", "orb", "sift")}


class TestShipping:
    def test_round_trip_gives_the_same_transform(self, tmp_path):
        src = build_transform("mlp", {"local_contrast": True})
        with torch.no_grad():
            for p in src.parameters():
                p.add_(0.01 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
        best = _finished(tmp_path / "models" / "synth-abc123" / "orb-12345678" / "mlp-run", src,
                         {"matcher": "orb", "dataset": {"name": "synth"}, "epoch": 2, "git": {"commit": "f" * 40}})
        shipped = ship(best, tmp_path / "out")
        assert shipped.name == "mlp-orb.json" and shipped.with_suffix(".npz").is_file()
        a, b = load_trained_transform(best, expected="mlp"), load_trained_transform(shipped, expected="mlp")
        x = _images()
        assert all(torch.equal(u, v) for u, v in zip(a.apply_float(*x), b.apply_float(*x)))
        doc = json.loads(shipped.read_text())
        assert doc["training"] == "synth-abc123/orb-12345678/mlp-run"
        assert doc["provenance"]["from_checkpoint_sha1"] == checkpoint_digest(best)
        assert doc["provenance"]["best_epoch"] == 2
        with np.load(shipped.with_suffix(".npz"), allow_pickle=False) as arrays:
            assert set(arrays.files) == set(load_checkpoint(best)["transform_state"])

    def test_an_unfinished_training_is_refused(self, tmp_path):
        best = tmp_path / "best.pt"
        save_checkpoint(best, build_transform("sumlog"), {"matcher": "orb"})
        with pytest.raises(ConfigError, match="not the best.pt of a finished training"):
            ship(best, tmp_path / "out")

    def test_edited_weights_are_refused_by_name(self, tmp_path):
        best = _finished(tmp_path / "a" / "b" / "c", build_transform("sumlog"), {"matcher": "orb"})
        shipped = ship(best, tmp_path / "out")
        npz = shipped.with_suffix(".npz")
        with np.load(npz) as arrays:
            state = {k: arrays[k] for k in arrays.files}
        state["raw_weights"] = state["raw_weights"] + 1
        np.savez(npz, **state)
        with pytest.raises(ConfigError, match=r"sumlog-orb.npz: SHA-256 .* differs"):
            load_checkpoint(shipped)
        npz.unlink()
        with pytest.raises(ConfigError, match="weights file sumlog-orb.npz is missing"):
            load_checkpoint(shipped)


class TestFindOrTrain:
    """``bench run``'s choice: the model cache, then the shipped checkpoint, then training."""

    @pytest.fixture
    def shipped_here(self, tmp_path, monkeypatch):
        """A shipped folder holding the checkpoint of (sumlog, test-orb-tiny)'s training on a tiny dataset."""
        import bench
        from bench import checkpoints
        from bench.learn.find import expected_checkpoint
        from tests.test_learn_protocol import write_routes

        spec = write_routes(tmp_path / "d")
        train_ds = bench.dataset(str(spec))
        expected = expected_checkpoint("sumlog", "test-orb-tiny", {}, train_ds)
        source = _finished(tmp_path / "elsewhere" / Path(*expected.parent.parts[-3:]),
                           build_transform("sumlog", {"init_weights": [0.2, 0.5, 0.3]}),
                           {"matcher": "test-orb-tiny", "dataset": {"name": train_ds.name}})
        monkeypatch.setattr(checkpoints, "SHIPPED_DIR", tmp_path / "shipped")
        return ship(source, tmp_path / "shipped"), train_ds, expected

    def test_the_shipped_checkpoint_is_used_instead_of_training(self, shipped_here):
        from bench.learn import find

        shipped, train_ds, expected = shipped_here
        said: list[str] = []
        found = find.find_or_train("sumlog", "test-orb-tiny", {}, train_ds, train_dataset=train_ds, no_train=True,
                                   log=said.append)
        assert found == shipped and not expected.exists()
        assert any("shipped with matchbench" in s and "--no-pretrained" in s for s in said)

    def test_no_pretrained_sets_it_aside(self, shipped_here):
        from bench.learn import find

        _, train_ds, _ = shipped_here
        with pytest.raises(ConfigError, match="no trained 'sumlog' checkpoint"):
            find.find_or_train("sumlog", "test-orb-tiny", {}, train_ds, train_dataset=train_ds, no_train=True,
                               pretrained=False)

    def test_a_finished_checkpoint_in_the_cache_comes_first(self, shipped_here):
        from bench.learn import find

        _, train_ds, expected = shipped_here
        _finished(expected.parent, build_transform("sumlog"), {"matcher": "test-orb-tiny"})
        assert find.find_or_train("sumlog", "test-orb-tiny", {}, train_ds, train_dataset=train_ds,
                                  no_train=True) == expected


def test_a_bare_learned_name_on_a_results_page_is_the_default_recipe():
    from bench.results_page import _column

    assert _column("mlp-e", "here", "orb") == default_recipe("mlp-e", "orb")
    assert _column("clahe", "here", "orb") == "clahe"


def test_bench_list_says_which_front_ends_a_transform_ships_for(capsys):
    from bench.cli import main

    assert main(["list", "sumlog*"]) == 0
    lines = capsys.readouterr().out.splitlines()
    flags = lines[lines.index(next(ln for ln in lines if ln.split()[:1] == ["sumlog"])) + 1]
    assert "trained checkpoints shipped for orb, sift, viso2" in flags
    # sumlog-e, sumlog-fixed, sumlog-theory: none ship
    assert sum("trained checkpoints shipped" in ln for ln in lines) == 1
