"""``bench perf --differentiable``: stage timing by forward hooks, and the report's figures."""

from __future__ import annotations

import argparse
import re
import time

import pytest
import torch

import matchers.kornia_dense_sift  # noqa: F401  (registers it where the installed entry points predate it)


class _Sleeper(torch.nn.Module):
    def __init__(self, seconds: float) -> None:
        super().__init__()
        self.seconds = seconds

    def forward(self, x):
        time.sleep(self.seconds)
        return x


class _TwoStages(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.slow = _Sleeper(0.05)
        self.fast = _Sleeper(0.0)

    def forward(self, x):
        return self.fast(self.slow(x))


def test_stage_seconds_attributes_time_to_each_module_and_the_rest():
    from bench.perf_differentiable import stage_seconds

    module = _TwoStages()

    def run():
        module(torch.zeros(1))
        time.sleep(0.03)

    stages = stage_seconds(module, run)
    assert set(stages) == {"slow", "fast", "outside modules"}
    assert 0.05 <= stages["slow"] < 0.5 and stages["fast"] < 0.02
    assert 0.03 <= stages["outside modules"] < 0.5
    # the hooks are removed afterwards
    assert not module.slow._forward_hooks and not module.slow._forward_pre_hooks


@pytest.mark.usefixtures("synth_tiny")
@pytest.mark.slow  # renders the tiny synthetic routes first
def test_report_on_the_tiny_routes():
    from bench.perf_differentiable import differentiable_lines

    args = argparse.Namespace(matcher=["kornia-dense-sift"], matcher_opt=["max_features=500"], dataset="synth-tiny",
                              pairs=2, repeat=1, threads=1, train_transform="sumlog")
    text = "\n".join(differentiable_lines(args))
    assert ("== kornia-dense-sift, max_features=500 (differentiable), 2 training pairs of synth-tiny at 192x640, "
            "1 torch threads") in text
    fwd = float(re.search(r"forward \(features \+ matching \+ F-RANSAC\): +([\d.]+) s per pair", text).group(1))
    both = float(re.search(r"forward \+ backward \(direct surrogate\): +([\d.]+) s per pair", text).group(1))
    assert 0 < fwd < both
    stages = re.search(r"forward stages, s per pair: (.*)", text).group(1)
    for name in ("image_gradient", "detect", "histograms", "sample", "outside modules"):
        assert name in stages
    assert re.search(r"direct step \(sumlog, batch 2, 2 pairs\): +[\d.]+ pairs/s", text)
