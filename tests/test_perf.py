"""``bench perf``: side-by-side timing against another checkout, honest labels."""

from __future__ import annotations

import argparse

import cv2
import numpy as np
import pytest
from conftest import ROOT, textured_rgb


def _orb_suite():
    gray = cv2.cvtColor(textured_rgb(), cv2.COLOR_RGB2GRAY)
    return [("shift", gray, np.roll(gray, (3, 5), axis=(0, 1))), ("self", gray, gray.copy())]


class TestBaseline:
    def test_baseline_process_matches_like_this_one(self):
        """A baseline checkout (here: this one) answers timed calls with the same counts."""
        import bench
        from bench.perf import BaselineMatcher, _alternate

        suite = _orb_suite()
        m = bench.matcher("orb")
        with BaselineMatcher(str(ROOT), "orb", suite) as base:
            assert "commit" in base.describe()
            for i, (_, a, b) in enumerate(suite):
                seconds, inliers, matches = base.match(i)
                res = m.match(a, b)
                assert seconds > 0 and (inliers, matches) == (res.num_inliers, res.num_matches)
            t_new, t_base, same = _alternate(lambda: m.match(*suite[0][1:]), lambda: base.match(0), 3, 1)
        assert t_new > 0 and t_base > 0 and same.startswith("same counts")

    def test_count_difference_is_reported(self):
        from bench.matching import MatchResult
        from bench.perf import _alternate

        res = MatchResult.from_point_matches(np.zeros((3, 2)), np.zeros((3, 2)), [True, True, False])
        _, _, same = _alternate(lambda: res, lambda: (0.001, 1, 3), 2, 0)
        assert same == "COUNTS DIFFER: base 1/3, new 2/3"

    def test_not_a_checkout_is_a_clear_error(self, tmp_path):
        from bench.perf import BaselineMatcher

        with pytest.raises(SystemExit, match="no bench/__init__.py"):
            BaselineMatcher(str(tmp_path), "orb", [])


def test_reference_times_are_not_ratios(monkeypatch):
    """Times measured on another machine are labelled, never divided into ours."""
    from bench import perf
    from matchers.viso2 import Viso2

    one_pair = Viso2.perf_suite()[-1:]
    monkeypatch.setattr(Viso2, "perf_suite", classmethod(lambda cls: one_pair))
    lines = perf._suite_lines("viso2", Viso2, argparse.Namespace(baseline=None, repeat=1, warmups=1))
    text = "\n".join(lines)
    assert "measured elsewhere, not comparable" in text and "ratio" not in text
    assert "256x192 rot3: median" in text and "stages:" in text


class TestTrainingEstimate:
    """``bench perf --training``: the whole-training estimate from measured rates."""

    def test_known_answer(self):
        from bench.learn.config import PRESETS
        from bench.perf_train import estimate_seconds

        fig = {"labels": 10.0, "labels_outputs": 5.0, "net1": 20.0, "net2": 2.0, "step2": 1.0}
        sizes = {"train": 100, "val": 10, "held": 20}
        est = estimate_seconds(fig, sizes, "quick")
        p = PRESETS["quick"]  # 6 proxy epochs, 3 transform epochs
        assert est["stage1"] == pytest.approx(110 / 10 + p["proxy_epochs"] * 100 / 20)  # 11 + 30
        assert est["stage2"] == pytest.approx(p["epochs"] * (100 / 1 + 10 / 5) + 10 / 5 + 2 * 20 / 5)  # 306 + 2 + 8
        assert est["total"] == pytest.approx(est["stage1"] + est["stage2"])
        slower = estimate_seconds({**fig, "step2": 0.5}, sizes, "quick")
        assert slower["stage2"] - est["stage2"] == pytest.approx(p["epochs"] * 100)

    def test_split_sizes_follow_the_preset_caps(self):
        import bench
        from bench.perf_train import split_sizes

        ds = bench.dataset("synth-tiny")
        full = split_sizes(ds, "paper")
        quick = split_sizes(ds, "quick")
        assert quick["train"] == min(full["train"], 192) and quick["val"] == min(full["val"], 32)
        assert full["train"] > 0 and full["held"] == len(ds.pairs("test"))
