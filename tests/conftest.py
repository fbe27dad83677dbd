import os
import shutil
import subprocess
import sys
import tempfile
import time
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


#: The routes and conditions of the ``synth-tiny`` spec (datasets_spec/synth-tiny.toml).
SYNTH_TINY_ROUTES = ["route0", "route1"]
SYNTH_TINY_CONDITIONS = ["clone", "morning", "sunset", "overcast", "night"]

#: The folder the background warm-ups of an xdist session share with its test processes.
SHARED_ENV = "MATCHBENCH_TEST_SHARED"
_WARMERS = pytest.StashKey[list]()


def pytest_configure(config):
    """Under pytest-xdist, the controlling process starts ``tests/_warm.py`` twice in the
    background (the ``synth-tiny`` render; viso2's numba compile) while the test
    processes start and collect, so neither is done once per test process."""
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return
    shared = Path(tempfile.mkdtemp(prefix="matchbench-tests-"))
    os.environ[SHARED_ENV] = str(shared)  # the test processes inherit it
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    config.stash[_WARMERS] = [
        subprocess.Popen([sys.executable, "-m", "tests._warm", what, str(shared)], cwd=ROOT, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for what in ("synth", "viso2")]


def pytest_unconfigure(config):
    for proc in config.stash.get(_WARMERS, []):
        proc.kill()
        proc.wait()
    shared = os.environ.pop(SHARED_ENV, None)
    if shared and not hasattr(config, "workerinput"):
        shutil.rmtree(shared, ignore_errors=True)


def _shared_synth_tiny(wait: bool) -> Path | None:
    """The background render of ``synth-tiny`` (:func:`pytest_configure`) when finished
    (waiting up to 5 minutes for it with ``wait``), else None (not under xdist, not yet,
    or it failed): then a test renders it itself, as without xdist."""
    shared = os.environ.get(SHARED_ENV)
    if not shared:
        return None
    done = Path(shared) / "synth.done"
    deadline = time.monotonic() + 300
    while wait and not done.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    try:
        return Path(shared) / "synth-tiny" if done.read_text() == "ok" else None
    except OSError:
        return None


def _adopt_synth_tiny(cache: Path, wait: bool = False) -> None:
    """Copies the session's shared ``synth-tiny`` render to where the spec renders it in
    ``cache``, once per test process: tests that use it ask for the ``synth_tiny``
    fixture, which waits for it (a fresh clone compiles the renderer's kernels first);
    any other test takes it when it is there."""
    root = cache / "synth" / "tiny"
    if root.exists():
        return
    rendered = _shared_synth_tiny(wait)
    if rendered is not None:
        partial = root.with_name("tiny.copying")
        shutil.copytree(rendered, partial, dirs_exist_ok=True)
        partial.rename(root)


@pytest.fixture(scope="session")
def bench_cache(tmp_path_factory) -> Path:
    """The session's BENCH_CACHE: a temporary folder, never ~/.cache."""
    return tmp_path_factory.getbasetemp() / "bench-cache"


@pytest.fixture(autouse=True)
def _isolated_cache(bench_cache, tmp_path_factory, monkeypatch):
    """Each test session renders and caches under a temporary BENCH_CACHE, never ~/.cache."""
    if "BENCH_CACHE" not in os.environ or not os.environ["BENCH_CACHE"].startswith(str(tmp_path_factory.getbasetemp())):
        monkeypatch.setenv("BENCH_CACHE", str(bench_cache))
    _adopt_synth_tiny(bench_cache)


@pytest.fixture(scope="session")
def synth_tiny(bench_cache) -> Path:
    """The ``synth-tiny`` dataset folder, every route, condition and frame rendered once per
    session, where ``bench.dataset("synth-tiny")`` renders it: tests that read its files and
    tests that run on it share one render (a render costs seconds). A test that uses
    ``synth-tiny`` asks for it (``@pytest.mark.usefixtures("synth_tiny")`` where it needs
    only the data in place)."""
    from bench.synth import ensure

    _adopt_synth_tiny(bench_cache, wait=True)
    root = bench_cache / "synth" / "tiny"
    ensure(root, SYNTH_TINY_ROUTES, SYNTH_TINY_CONDITIONS, None, preset="tiny")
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


@pytest.fixture
def drawn(monkeypatch):
    """The figures bench.plot draws, by file stem, kept instead of written (captions are still written)."""
    from bench import plot

    figs = {}

    def keep(fig, out, stem):
        figs[stem] = fig
        return [Path(out) / f"{stem}.png"]

    monkeypatch.setattr(plot, "save_figure", keep)
    monkeypatch.setattr(plot.figure_style(), "close", lambda fig: None)
    return figs
