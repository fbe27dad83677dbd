"""``viso2``: clean-room port of libviso2's flow matcher with monocular 8-point RANSAC.

Written from a behavioural description of libviso2 and measured reference outputs
only (see docs/viso2.md; the reference figures are in tests/data/viso2-reference).
This module imports numpy only; the numba stages load on first use.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench.config import ConfigError
from bench.matching import Matcher, MatchResult

from .params import min_image_side

#: Reference image pairs timed by :meth:`Viso2.perf_suite` (192x636 and 192x256).
PERF_PAIRS = (
    ("636x192 rot2", "images/texA_636x192.png", "images/texA_636x192_rot2.png"),
    ("636x192 affine", "images/astronaut_636x192.png", "images/astronaut_636x192_aff.png"),
    ("256x192 ishift", "images/texC_256x192.png", "images/texC_256x192_ishift3_4.png"),
    ("256x192 rot3", "images/texC_256x192.png", "images/texC_256x192_rot3.png"),
)


#: Seconds to compile every kernel from an empty numba cache on an idle 2-core machine
#: (the issue measured 13-15 s before the RANSAC rewrite; side by side on a loaded
#: machine the kernels now compile in 0.87x the time: median 86 s vs 99 s).
COMPILE_SECONDS = 13

_compile_announced = False


def _announce_compile() -> None:
    """Say once per process, before the first pair, when the kernels are about to compile."""
    global _compile_announced
    if _compile_announced:
        return
    _compile_announced = True
    from .pipeline import kernel_cache_dir, kernels_cached

    if kernels_cached() is False:
        print(f"compiling viso2 kernels, about {COMPILE_SECONDS} s, once (cached in {kernel_cache_dir()})",
              file=sys.stderr, flush=True)


def reference_dir() -> Path | None:
    """The reference figures: ``$BENCH_VISO2_REFERENCE`` when set (a folder in the layout
    of ``tests/data/viso2-reference``), else that shipped copy; None when the chosen
    folder holds no ``pairs.csv``."""
    env = os.environ.get("BENCH_VISO2_REFERENCE")
    path = Path(env) if env else Path(__file__).resolve().parents[2] / "tests" / "data" / "viso2-reference"
    return path if (path / "pairs.csv").is_file() else None


class Viso2(Matcher):
    """libviso2 flow matching (half resolution, sparse + dense pass) and F-RANSAC inliers.

    ``rng="reference"`` restarts an emulation of glibc ``rand()`` from ``srand(0)`` for
    every pair, as a fresh libviso2 object would, so counts equal the reference's.
    ``rng="numpy"`` draws the samples from ``np.random.default_rng(seed)`` instead
    (a new generator per pair, so results do not depend on call history).
    """

    name = "viso2"
    description = "libviso2 flow matcher + normalised 8-point F-RANSAC (clean-room numba port)"
    default_conf = {
        "nms_n": 3,
        "nms_tau": 50,
        "match_binsize": 50,
        "match_radius": 200,
        "outlier_flow_tolerance": 5,
        "multi_stage": True,
        "half_resolution": True,
        "refinement": 1,
        "ransac_iters": 400,
        "inlier_threshold": 1e-5,
        "rng": "reference",
    }

    def __init__(self, seed: int = 0, **conf: Any) -> None:
        super().__init__(seed, **conf)
        c = self.conf
        if c["rng"] not in ("reference", "numpy"):
            raise ConfigError(f"matcher 'viso2' option 'rng': expected 'reference' or 'numpy', got {c['rng']!r}")
        if c["refinement"] not in (0, 1):
            raise ConfigError(
                "matcher 'viso2' option 'refinement': 0 (off) or 1 (integer relocation) are ported; "
                f"got {c['refinement']!r} (sub-pixel mode 2 is not)"
            )
        for key in ("nms_n", "match_binsize", "ransac_iters"):
            if c[key] < 1:
                raise ConfigError(f"matcher 'viso2' option {key!r} must be >= 1, got {c[key]!r}")
        side = min_image_side(c["nms_n"], c["multi_stage"], c["half_resolution"])
        self.min_size = (side, side)

    def _rng(self):
        return "reference" if self.conf["rng"] == "reference" else np.random.default_rng(self.seed)

    def _extract(self, img: np.ndarray):
        from .pipeline import extract_features

        _announce_compile()
        return extract_features(np.ascontiguousarray(img), self.conf)

    def _match_features(self, features1, features2) -> MatchResult:
        from .pipeline import match_features

        return self._result(match_features(features1, features2, self.conf, self._rng()))

    def _run(self, img1: np.ndarray, img2: np.ndarray, times: dict[str, float] | None) -> MatchResult:
        from .pipeline import run_pair

        _announce_compile()
        return self._result(run_pair(np.ascontiguousarray(img1), np.ascontiguousarray(img2), self.conf,
                                     self._rng(), times))

    @staticmethod
    def _result(res) -> MatchResult:
        info: dict[str, Any] = dict(res.counts)
        if not res.counts["matching_ran"]:
            # libviso2 would reuse the previous call's match list here (spec §13.1).
            info["warning"] = "no features in one of the images; 0 matches (libviso2 would report a stale count)"
        return MatchResult.from_point_matches(
            res.matches[:, 0:2], res.matches[:, 3:5], res.inliers, res.model, **info
        )

    # ---- performance hooks used by ``python -m bench perf`` -------------------------

    @classmethod
    def warmup(cls) -> float:
        """Compile (or load from numba's disk cache) every kernel; returns the seconds taken."""
        t0 = time.perf_counter()
        rng = np.random.default_rng(0)
        img = (rng.random((96, 128)) * 255).astype(np.uint8)
        cls().match(img, np.roll(img, 2, axis=1))
        return time.perf_counter() - t0

    @classmethod
    def perf_suite(cls) -> list[tuple[str, np.ndarray, np.ndarray]]:
        """Labelled ``(H, W)`` uint8 pairs to time: reference pairs if present, else noise."""
        ref = reference_dir()
        if ref is not None:
            from PIL import Image

            load = lambda p: np.asarray(Image.open(ref / p).convert("L"), np.uint8)
            pairs = [(label, load(a), load(b)) for label, a, b in PERF_PAIRS if (ref / a).exists() and (ref / b).exists()]
            if pairs:
                return pairs
        rng = np.random.default_rng(0)
        out = []
        for w in (636, 256):
            base = rng.normal(128, 40, (100, w // 2 + 8)).clip(0, 255).astype(np.uint8)
            big = np.kron(base, np.ones((2, 2), np.uint8))
            out.append((f"{w}x192 synthetic shift", big[:192, :w].copy(), big[2:194, 3 : w + 3].copy()))
        return out

    @classmethod
    def perf_reference_ms(cls) -> dict[str, float]:
        """The reference implementation's median ms (``timing.csv``) per perf-suite label."""
        ref = reference_dir()
        if ref is None:
            return {}
        import csv

        with open(ref / "pairs.csv") as fh:
            ids = {(r["image1"], r["image2"]): r["pair_id"] for r in csv.DictReader(fh)}
        with open(ref / "timing.csv") as fh:
            ms = {r["pair_id"]: float(r["ref_ms_median5"]) for r in csv.DictReader(fh)}
        return {label: ms[ids[(a, b)]] for label, a, b in PERF_PAIRS if ids.get((a, b)) in ms}

    def profile_stages(self, img1: np.ndarray, img2: np.ndarray, repeat: int = 5) -> dict[str, float]:
        """Seconds per stage for one pair (both images' feature stages summed), the median
        of ``repeat`` runs per stage (single runs on a shared machine are mostly noise)."""
        import statistics

        self.match(img1, img2)  # make sure nothing below includes compilation
        runs: list[dict[str, float]] = []
        for _ in range(max(1, repeat)):
            times: dict[str, float] = {}
            t0 = time.perf_counter()
            self._run(img1, img2, times)
            times["total"] = time.perf_counter() - t0
            runs.append(times)
        return {k: statistics.median(r[k] for r in runs) for k in runs[0]}
