import os
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]

# One torch thread in the test process, as in bench's worker processes: the tests share the
# machine's cores with the workers they start, and torch's threads spin when the cores are
# oversubscribed (a SumLog transform of a 192x640 pair took 0.98 s with 2 threads on a busy
# 2-core machine, 0.11 s with 1).
torch.set_num_threads(1)


#: The conditions of the ``synth-tiny`` spec (datasets_spec/synth-tiny.toml).
SYNTH_TINY_CONDITIONS = ["clone", "morning", "sunset", "overcast", "night"]


@pytest.fixture(scope="session")
def bench_cache(tmp_path_factory) -> Path:
    """The session's BENCH_CACHE: a temporary folder, never ~/.cache."""
    return tmp_path_factory.getbasetemp() / "bench-cache"


@pytest.fixture(autouse=True)
def _isolated_cache(bench_cache, tmp_path_factory, monkeypatch):
    """Each test session renders and caches under a temporary BENCH_CACHE, never ~/.cache."""
    if "BENCH_CACHE" not in os.environ or not os.environ["BENCH_CACHE"].startswith(str(tmp_path_factory.getbasetemp())):
        monkeypatch.setenv("BENCH_CACHE", str(bench_cache))


@pytest.fixture(scope="session")
def synth_tiny(bench_cache) -> Path:
    """The ``synth-tiny`` dataset folder, every route, condition and frame rendered once per
    session, where ``bench.dataset("synth-tiny")`` renders it: tests that read its files and
    tests that run on it share one render (a render costs seconds)."""
    from bench.synth import ensure

    root = bench_cache / "synth" / "tiny"
    ensure(root, ["route0", "route1"], SYNTH_TINY_CONDITIONS, None, preset="tiny")
    return root


def textured_rgb(h: int = 192, w: int = 256, seed: int = 0) -> np.ndarray:
    """``(h, w, 3)`` uint8 multi-scale noise: plenty of corners for any detector."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.zeros((h, w), np.float32)
    for scale in (4, 8, 16, 32):
        small = rng.random((h // scale + 2, w // scale + 2)).astype(np.float32)
        img += cv2.resize(small, (w + 2 * scale, h + 2 * scale), interpolation=cv2.INTER_CUBIC)[scale:scale + h, scale:scale + w]
    img = (img - img.min()) / (np.ptp(img) + 1e-9)
    tint = np.array([1.0, 0.8, 0.6], np.float32)
    return (np.clip(img[..., None] * tint, 0, 1) * 255).astype(np.uint8)


#: A ``--plugin`` file for tests of plugins outside the package: a toy matcher whose
#: 'inliers' are the pixels brighter than ``threshold`` in both images.
COUNT_BRIGHT_PLUGIN = '''
import numpy as np
from bench.matching import Matcher, MatchResult
from bench.registry import register

@register("matcher", "count-bright")
class CountBright(Matcher):
    """Counts pixels brighter than a threshold in both images as 'inliers'."""
    description = "toy plugin"
    default_conf = {"threshold": 128}

    def _match(self, img1, img2):
        n = int(min((img1 > self.conf["threshold"]).sum(), (img2 > self.conf["threshold"]).sum()))
        pts = np.zeros((n, 2), np.float32)
        return MatchResult.from_point_matches(pts, pts, np.ones(n, bool))
'''
