"""The perf hooks that ``python -m bench perf --matcher viso2`` calls."""

from __future__ import annotations

import numpy as np


def test_perf_hooks():
    from matchers.viso2 import Viso2

    assert Viso2.warmup() >= 0.0
    suite = Viso2.perf_suite()
    shapes = {a.shape for _, a, _ in suite}
    assert {(192, 636), (192, 256)} <= shapes
    for label, a, b in suite:
        assert isinstance(label, str) and a.dtype == np.uint8 and a.shape == b.shape
    _, a, b = suite[-1]
    stages = Viso2().profile_stages(a, b)
    for key in ("sobel", "nms", "sparse_pass", "dense_pass", "refinement", "outliers", "ransac", "total"):
        assert stages[key] >= 0.0
    # Medians per stage: their sum can exceed the median total a little on a busy machine.
    assert sum(v for k, v in stages.items() if k != "total") <= stages["total"] * 1.25


def test_standalone_perf_script(capsys):
    from matchers.viso2 import perf

    perf.main(["--repeat", "1"])
    out = capsys.readouterr().out
    assert "first call" in out and "median" in out and "stages ms" in out


def test_compile_announced_once_and_only_when_not_cached(monkeypatch, capsys):
    from matchers import viso2
    from matchers.viso2 import pipeline

    viso2.Viso2.warmup()
    assert pipeline.kernels_cached() in (True, None)  # just compiled or loaded: in the cache
    for cached, says in ((True, False), (None, False), (False, True)):
        monkeypatch.setattr(viso2, "_compile_announced", False)
        monkeypatch.setattr(pipeline, "kernels_cached", lambda cached=cached: cached)
        viso2.Viso2.warmup()
        viso2.Viso2.warmup()
        err = capsys.readouterr().err
        assert err.count("compiling viso2 kernels, about") == int(says), (cached, err)
