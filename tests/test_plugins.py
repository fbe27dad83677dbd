"""The plugin factory (bench.plugins): every site builds matchers and transforms through it,
with one availability check, one seed rule and one device rule."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import pytest
import torch

import bench
from bench import plugins, registry
from bench.config import ConfigError
from bench.matching import DifferentiableMatcher, Matcher, MatchResult
from bench.transform_base import Transform


class _Refused(Transform):
    name = "test-refused-transform"

    @classmethod
    def availability(cls) -> str | None:
        return "needs a thing this machine lacks"


class _Counting(Matcher):
    name = "test-counting-matcher"
    default_conf: ClassVar[dict] = {"device": "cpu", "k": 1}

    def _match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        return MatchResult.empty()


@pytest.fixture
def registered():
    registry.register("transform")(_Refused)
    registry.register("matcher")(_Counting)
    yield


def test_unavailable_transform_is_refused_by_name_and_reason(registered):
    # Before the factory only matchers were checked; a transform's availability() was never read.
    with pytest.raises(plugins.PluginUnavailable, match="transform 'test-refused-transform' is not available here: "
                                                        "needs a thing"):
        plugins.build_transform("test-refused-transform")
    with pytest.raises(RuntimeError, match="not available here"):  # the API goes through the same check
        bench.transform("test-refused-transform")


def test_matcher_seed_and_device_rules(registered):
    m = plugins.build_matcher("test-counting-matcher", 7, {"k": 3}, device="cpu")
    assert (m.seed, m.conf["k"], m.conf["device"]) == (7, 3, "cpu")
    for bad in (-1, 1.5, True, 2**31):
        with pytest.raises(ConfigError, match="expected an integer from 0"):
            plugins.build_matcher("test-counting-matcher", bad)
    # A matcher without a device option runs where it runs; the device is not forced on it.
    assert "device" not in plugins.build_matcher("orb", 0, device="cpu").conf


def test_transform_modes_and_device():
    t = plugins.build_transform("mlp", {"channels": 4})
    assert not t.training and next(t.parameters()).device.type == "cpu"
    assert plugins.build_transform("mlp", {"channels": 4}, training=True).training
    state = {k: torch.full_like(v, 0.5) for k, v in t.state_dict().items()}
    loaded = plugins.build_transform("mlp", {"channels": 4}, state)
    assert all(torch.equal(v, state[k]) for k, v in loaded.state_dict().items())


def test_device_rule():
    assert plugins.resolve_device("cpu") == torch.device("cpu")
    assert plugins.resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ConfigError, match="expected auto, cpu, cuda"):
        plugins.resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="no CUDA device is visible"):
            plugins.resolve_device("cuda")


def test_learned_and_differentiable_classes():
    from transforms.sumlog_learned import SumLog

    assert plugins.learned_transform_class("sumlog") is SumLog
    with pytest.raises(ConfigError, match="'gray' has nothing to train; trainable ones: .*sumlog"):
        plugins.learned_transform_class("gray")
    assert issubclass(plugins.differentiable_matcher_class("kornia-sift"), DifferentiableMatcher)
    with pytest.raises(ConfigError, match="matcher 'orb' is not differentiable.*kornia-sift"):
        plugins.differentiable_matcher_class("orb")
