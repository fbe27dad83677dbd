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


class _RandomStart(Matcher):
    """Builds a network with random weights, as DISK and LightGlue do before loading theirs."""

    name = "test-random-start-matcher"

    def __init__(self, seed: int = 0, **conf) -> None:
        super().__init__(seed=seed, **conf)
        self.net = torch.nn.Linear(16, 16)

    def _match(self, img1: np.ndarray, img2: np.ndarray) -> MatchResult:
        return MatchResult.empty()


@pytest.fixture
def registered():
    registry.register("transform")(_Refused)
    registry.register("matcher")(_Counting)
    registry.register("matcher")(_RandomStart)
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


def test_building_a_matcher_leaves_torchs_generator_where_it_was(registered):
    """A learned transform built after a front end starts where the seed says, whatever
    that front end draws while it is built (a teacher trajectory is shared by all its targets)."""
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    plugins.build_matcher("test-random-start-matcher", 0)
    assert torch.equal(torch.rand(3), expected)
    torch.manual_seed(5)
    _RandomStart()  # built directly, it does move the caller's generator
    assert not torch.equal(torch.rand(3), expected)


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


def test_optional_hooks_are_declared_with_defaults(registered):
    """What the harness may call is declared on Matcher; provides() says what a plugin
    implements, so bench perf and the warm-up ask instead of probing with hasattr."""
    from matchers.orb import ORB
    from matchers.viso2 import Viso2

    plain = registry.get("matcher", "test-counting-matcher")
    assert not any(plain.provides(h) for h in Matcher.OPTIONAL_HOOKS)
    assert plain.warmup() == 0.0 and plain.perf_suite() == [] and plain.perf_reference_ms() == {}
    assert {h for h in Matcher.OPTIONAL_HOOKS if Viso2.provides(h)} == {"warmup", "perf_suite", "perf_reference_ms",
                                                                          "profile_stages"}
    assert {h for h in Matcher.OPTIONAL_HOOKS if ORB.provides(h)} == {"bare_match"}
    assert plugins.matcher_class("kornia-sift").provides("match_batch")
    with pytest.raises(ValueError, match="not an optional matcher hook"):
        ORB.provides("features")
    orb = plugins.build_matcher("orb")
    rng = np.random.default_rng(0)
    a = (rng.random((96, 128)) * 255).astype(np.uint8)
    b = np.roll(a, 3, axis=1)
    batch = orb.match_batch([(a, b), (b, a)])  # the default: one match per pair, in order
    assert [r.num_inliers for r in batch] == [orb.match(a, b).num_inliers, orb.match(b, a).num_inliers]
    assert plain(seed=0).profile_stages(a, b) == {}
    with pytest.raises(NotImplementedError, match="no bare_match"):
        plain(seed=0).bare_match(a, b)
