import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Each test session renders and caches under a temporary BENCH_CACHE, never ~/.cache."""
    if "BENCH_CACHE" not in os.environ or not os.environ["BENCH_CACHE"].startswith(str(tmp_path_factory.getbasetemp())):
        monkeypatch.setenv("BENCH_CACHE", str(tmp_path_factory.getbasetemp() / "bench-cache"))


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
