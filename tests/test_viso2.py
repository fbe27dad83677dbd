"""The viso2 port against the reference figures in tests/data/viso2-reference
(or the folder ``$BENCH_VISO2_REFERENCE`` names)."""

from __future__ import annotations

import contextlib
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.config import ConfigError
from bench.matching import InputError


@pytest.fixture(scope="module")
def ref() -> Path:
    from matchers.viso2 import reference_dir

    found = reference_dir()
    assert found is not None, (
        "viso2 reference figures missing: tests/data/viso2-reference is part of the repository, "
        "or $BENCH_VISO2_REFERENCE names a folder without pairs.csv"
    )
    return found


def _load(ref: Path, rel: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(ref / rel).convert("L"), np.uint8)


def _rows(ref: Path, name: str) -> list[dict[str, str]]:
    with open(ref / name, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def conf():
    from matchers.viso2 import Viso2

    return Viso2().conf


@pytest.mark.slow
def test_every_reference_pair_exact(ref):
    """Inlier and match counts of all pairs in pairs.csv equal the reference's."""
    from matchers.viso2 import Viso2

    matcher = Viso2()
    wrong = {}
    for row in _rows(ref, "pairs.csv"):
        with pytest.warns(UserWarning) if int(row["width"]) < 62 or int(row["height"]) < 62 else contextlib.nullcontext():
            res = matcher.match(_load(ref, row["image1"]), _load(ref, row["image2"]))
        got = (res.num_inliers, res.num_matches)
        want = (int(row["inliers"]), int(row["matches"]))
        if got != want:
            wrong[row["pair_id"]] = (got, want)
    assert not wrong, f"(inliers, matches) got vs reference: {wrong}"


def test_stage_counts(ref, conf):
    """Every per-stage count of stages.csv, for every pair (tiny images included)."""
    from matchers.viso2.pipeline import run_pair

    pairs = {r["pair_id"]: r for r in _rows(ref, "pairs.csv")}
    wrong = []
    for row in _rows(ref, "stages.csv"):
        pid = row["pair_id"]
        p = pairs[pid]
        counts = run_pair(_load(ref, p["image1"]), _load(ref, p["image2"]), conf).counts
        for key, value in row.items():
            if key in ("pair_id", "padding_sensitive"):
                continue
            if counts[key] != int(value):
                wrong.append((pid, key, counts[key], int(value)))
    assert not wrong, f"(pair, stage, got, reference): {wrong}"


def _dumps(ref: Path) -> list[Path]:
    return sorted((ref / "stages").glob("*.npz"))


def _pair_images(ref, stem):
    row = {r["pair_id"]: r for r in _rows(ref, "pairs.csv")}[stem]
    return _load(ref, row["image1"]), _load(ref, row["image2"])


def test_stage_dumps_images(ref):
    """Half image, Sobel (half and full), blob and corner filters."""
    from matchers.viso2.filters import blob_checker, half_resolution, sobel5

    for path in _dumps(ref):
        d = np.load(path)
        for name, img in zip(("prev", "cur"), _pair_images(ref, path.stem)):
            half = half_resolution(img)
            np.testing.assert_array_equal(half, d[f"{name}_half"], err_msg=f"{path.stem} {name} half")
            for suffix, src in (("half", half), ("full", img)):
                du, dv = sobel5(src)
                for key, got in ((f"{name}_du_{suffix}", du), (f"{name}_dv_{suffix}", dv)):
                    # The first and last two samples of the flat buffer are never produced.
                    g, w = got.ravel()[2:-2], d[key].ravel()[2:-2]
                    np.testing.assert_array_equal(g, w, err_msg=f"{path.stem} {key}")
            f1, f2 = blob_checker(half)
            h2, w2 = half.shape
            win = (slice(6, h2 - 6), slice(6, w2 - 6))  # the only region ever read
            np.testing.assert_array_equal(f1[win], d[f"{name}_blob"][win], err_msg=f"{path.stem} blob")
            np.testing.assert_array_equal(f2[win], d[f"{name}_checker"][win], err_msg=f"{path.stem} checker")


def test_stage_dumps_features(ref, conf):
    """NMS positions and classes, and 32-byte descriptors, sparse and dense."""
    from matchers.viso2.pipeline import extract_features

    for path in _dumps(ref):
        d = np.load(path)
        for name, img in zip(("prev", "cur"), _pair_images(ref, path.stem)):
            feats = extract_features(img, conf)
            for kind in ("sparse", "dense"):
                pos, desc = getattr(feats, kind)
                np.testing.assert_array_equal(pos, d[f"{name}_{kind}_pos"], err_msg=f"{path.stem} {name} {kind}")
                np.testing.assert_array_equal(desc, d[f"{name}_{kind}_desc"], err_msg=f"{path.stem} {name} {kind}")


def test_stage_dumps_matching(ref, conf):
    """Match lists after each step, prior ranges, and the final inlier set."""
    from matchers.viso2.pipeline import run_pair

    for path in _dumps(ref):
        d = np.load(path)
        res = run_pair(*_pair_images(ref, path.stem), conf)
        for key in [f"matches_stage{i}" for i in range(5)] + ["prior_ranges"]:
            np.testing.assert_array_equal(res.stages[key].astype(np.float32), d[key], err_msg=f"{path.stem} {key}")
        np.testing.assert_array_equal(np.flatnonzero(res.inliers), d["final_inliers"], err_msg=path.stem)


def test_stage_functions_from_dump_inputs(ref):
    """Matching stages fed with the dump's own inputs reproduce the dump's outputs."""
    from matchers.viso2.flow import match_pass, refine_integer, search_prior
    from matchers.viso2.outliers import remove_outliers

    for path in _dumps(ref):
        d = np.load(path)
        img1, _img2 = _pair_images(ref, path.stem)
        h, w = img1.shape
        feats = {(n, k): (d[f"{n}_{k}_pos"].astype(np.int32), d[f"{n}_{k}_desc"])
                 for n in ("prev", "cur") for k in ("sparse", "dense")}
        m = lambda key, d=d: d[key].astype(np.int32)
        np.testing.assert_array_equal(match_pass(feats["prev", "sparse"], feats["cur", "sparse"], w, h, 50, 100),
                                      m("matches_stage0"), err_msg=path.stem)
        prior, _ = search_prior(m("matches_stage1"), w, h, 50, 100)
        np.testing.assert_array_equal(prior, m("prior_ranges"), err_msg=path.stem)
        np.testing.assert_array_equal(match_pass(feats["prev", "dense"], feats["cur", "dense"], w, h, 50, 100,
                                                 m("prior_ranges")), m("matches_stage2"), err_msg=path.stem)
        sob = lambda n, d=d: (d[f"{n}_du_full"], d[f"{n}_dv_full"])
        refined, _ = refine_integer(m("matches_stage2"), sob("prev"), sob("cur"))
        np.testing.assert_array_equal(refined, m("matches_stage3"), err_msg=path.stem)
        np.testing.assert_array_equal(remove_outliers(m("matches_stage0")), m("matches_stage1"), err_msg=path.stem)
        np.testing.assert_array_equal(remove_outliers(m("matches_stage3")), m("matches_stage4"), err_msg=path.stem)


def test_ransac_from_dump_matches(ref):
    """RANSAC on the dump's final match list gives the dump's inlier set."""
    from matchers.viso2.ransac import ransac_inliers

    for path in _dumps(ref):
        d = np.load(path)
        m = d["matches_stage4"]
        mask, _ = ransac_inliers(m[:, 0:2], m[:, 3:5], 400, 1e-5)
        np.testing.assert_array_equal(np.flatnonzero(mask), d["final_inliers"], err_msg=path.stem)
        assert mask.sum() == int(d["inliers"])


def test_delaunay_general_position_equals_qhull():
    from scipy.spatial import Delaunay

    from matchers.viso2.delaunay import triangulate

    rng = np.random.default_rng(1)
    pts = np.unique(rng.integers(0, 100000, (400, 2)), axis=0)
    canon = lambda t: sorted(map(tuple, np.sort(t, axis=1).tolist()))
    assert canon(triangulate(pts)) == canon(Delaunay(pts.astype(float)).simplices)
    assert len(triangulate(np.array([[0, 0], [2, 2], [4, 4], [6, 6]]))) == 0  # collinear


def test_delaunay_cocircular_grid_is_delaunay():
    """On even-grid points (many co-circular sets) the output is a valid Delaunay triangulation."""
    from scipy.spatial import ConvexHull

    from matchers.viso2.delaunay import triangulate

    rng = np.random.default_rng(2)
    for n, g in ((60, 6), (300, 20), (1500, 60)):
        pts = np.unique(rng.integers(0, g, (n, 2)) * 2, axis=0)
        tri = triangulate(pts)
        a, b, c = (pts[tri[:, k]] for k in range(3))
        cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        assert (cross > 0).all()
        # Euler: T = 2n - 2 - h, h = points on the hull boundary (collinear ones included).
        hull = pts[ConvexHull(pts).vertices]
        d = np.roll(hull, -1, axis=0) - hull
        on_hull = 0
        for p in pts:
            e = p - hull
            on_edge = (d[:, 0] * e[:, 1] - d[:, 1] * e[:, 0] == 0) & ((e * (e - d)).sum(axis=1) <= 0)
            on_hull += bool(on_edge.any())
        assert len(tri) == 2 * len(pts) - 2 - on_hull
        # Empty circumcircles over the shared edges (exact integer in-circle test).
        opp = {}
        for t in tri.tolist():
            for k in range(3):
                opp[t[k], t[(k + 1) % 3]] = t[(k + 2) % 3]
        for (u, v), w in opp.items():
            x = opp.get((v, u))
            if x is None:
                continue
            rows = [(p[0] - pts[x][0], p[1] - pts[x][1]) for p in (pts[u], pts[v], pts[w])]
            m = np.array([[dx, dy, dx * dx + dy * dy] for dx, dy in rows], dtype=object)
            assert m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]) - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0]) \
                + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]) <= 0


def test_glibc_rand_sequence():
    from matchers.viso2.ransac import glibc_rand

    assert glibc_rand(5).tolist() == [1804289383, 846930886, 1681692777, 1714636915, 1957747793]


def test_pool_sampling_without_replacement():
    from matchers.viso2.ransac import pool_positions, pool_to_indices

    idx = pool_to_indices(pool_positions(12, 50), 12)
    assert idx.shape == (50, 8)
    assert all(len(set(row)) == 8 for row in idx.tolist()) and idx.min() >= 0 and idx.max() < 12


def test_pool_sampling_equals_list_deletion():
    """Pool positions map to indices exactly as taking ``pool.pop(j)`` from a list would."""
    from matchers.viso2.ransac import pool_positions, pool_to_indices

    for n in (8, 10, 37, 1300):
        positions = pool_positions(n, 200)
        want = []
        for row in positions.tolist():
            pool = list(range(n))
            want.append([pool.pop(j) for j in row])
        np.testing.assert_array_equal(pool_to_indices(positions, n), want)


class TestRansacHypotheses:
    """The compiled RANSAC (QR null vector, Jacobi rank 2, early exit) against batched LAPACK."""

    @staticmethod
    def _sampson_all(fs, xp, xc):
        up, vp, uc, vc = (a.astype(np.float64) for a in (xp[:, 0], xp[:, 1], xc[:, 0], xc[:, 1]))
        f = fs[:, :, :, None]
        a0 = f[:, 0, 0] * up + f[:, 0, 1] * vp + f[:, 0, 2]
        a1 = f[:, 1, 0] * up + f[:, 1, 1] * vp + f[:, 1, 2]
        a2 = f[:, 2, 0] * up + f[:, 2, 1] * vp + f[:, 2, 2]
        b0 = f[:, 0, 0] * uc + f[:, 1, 0] * vc + f[:, 2, 0]
        b1 = f[:, 0, 1] * uc + f[:, 1, 1] * vc + f[:, 2, 1]
        e = uc * a0 + vc * a1 + a2
        with np.errstate(all="ignore"):
            return np.abs(e * e / (a0 * a0 + a1 * a1 + b0 * b0 + b1 * b1)) < 1e-5

    def test_every_hypothesis_counts_as_lapack(self, ref):
        """On the dump pairs and both RNGs: each of the 400 hypotheses has LAPACK's inlier count,
        F agrees to 1e-9 where the 8x9 system is well conditioned, and the mask is the one of
        the first maximum of the full counts (the early exit changes nothing)."""
        from matchers.viso2.ransac import (
            design_matrices,
            fundamental_from_samples,
            fundamental_matrices,
            normalize,
            pool_positions,
            pool_to_indices,
            ransac_inliers,
        )

        checked = well_conditioned = 0
        for path in _dumps(ref):
            m = np.load(path)["matches_stage4"]
            if len(m) < 10:
                continue
            pp, pc = m[:, 0:2].astype(np.float32), m[:, 3:5].astype(np.float32)
            (xp, _), (xc, _) = normalize(pp), normalize(pc)
            for rng in ("reference", np.random.default_rng(5)):
                samples = pool_to_indices(pool_positions(len(m), 400, rng), len(m))
                a = design_matrices(xp, xc, samples)
                lapack = fundamental_from_samples(a)
                ours = fundamental_matrices(xp, xc, samples)
                inl_lapack, inl_ours = self._sampson_all(lapack, xp, xc), self._sampson_all(ours, xp, xc)
                np.testing.assert_array_equal(inl_ours.sum(1), inl_lapack.sum(1), err_msg=path.stem)
                sv = np.linalg.svd(a, compute_uv=False)
                good = sv[:, -1] > 1e-4 * sv[:, 0]
                sign = np.sign((ours * lapack).sum(axis=(1, 2)))[:, None, None]
                # (On pure-shift and self pairs nearly every system is rank-deficient: the null space
                # has several dimensions and F is arbitrary within it, but the counts agree.)
                if good.any():
                    assert np.abs(ours * sign - lapack)[good].max() < 1e-9, path.stem
                well_conditioned += int(good.sum())
                if isinstance(rng, str):
                    mask, _ = ransac_inliers(pp, pc, 400, 1e-5)
                    np.testing.assert_array_equal(mask, inl_lapack[np.argmax(inl_lapack.sum(1))], err_msg=path.stem)
                checked += 1
        assert checked >= 8 and well_conditioned > 1000

    def test_model_is_rank_two_and_fits_inliers(self):
        from matchers.viso2.ransac import ransac_inliers

        rng = np.random.default_rng(0)
        pts = rng.uniform(20, 600, (300, 2)).astype(np.float32)
        moved = np.round(pts * 0.98 + [6.0, -3.0]).astype(np.float32)  # zoom + shift
        moved[:40] = rng.uniform(20, 600, (40, 2))  # 40 outliers
        mask, f = ransac_inliers(pts, moved, 400, 1e-5)
        assert np.linalg.matrix_rank(f, tol=1e-9 * np.abs(f).max()) == 2
        assert mask[40:].mean() > 0.5 and mask[:40].mean() < 0.2
        h = lambda p: np.c_[p, np.ones(len(p))]
        residual = np.abs(np.einsum("ij,jk,ik->i", h(moved[mask]), f, h(pts[mask])))
        assert residual.max() < 1e-3 * np.abs(f).max() * 600


def _texture(h=192, w=256, seed=0):
    rng = np.random.default_rng(seed)
    small = rng.normal(128, 45, (h // 4 + 4, w // 4 + 4)).clip(0, 255)
    return np.kron(small, np.ones((4, 4)))[:h, :w].astype(np.uint8)


def test_numpy_rng_mode_is_seeded():
    from matchers.viso2 import Viso2

    img1 = _texture()
    img2 = np.roll(_texture(), (1, 2), axis=(0, 1))
    a = Viso2(seed=3, rng="numpy").match(img1, img2)
    b = Viso2(seed=3, rng="numpy").match(img1, img2)
    assert a.num_matches > 50 and a.num_inliers > 0
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def test_self_pair_all_inliers():
    from matchers.viso2 import Viso2

    img = _texture()
    res = Viso2().match(img, img)
    assert res.num_matches > 100 and res.num_inliers == res.num_matches
    assert res.keypoints1.dtype == np.float32 and res.matches.shape == (res.num_matches, 2)


def test_input_errors():
    from matchers.viso2 import Viso2

    m = Viso2()
    img = _texture()
    with pytest.raises(InputError, match="2-D uint8"):
        m.match(img.astype(np.float32), img)
    with pytest.raises(InputError, match="2-D uint8"):
        m.match(np.stack([img] * 3, -1), img)
    with pytest.raises(InputError, match="differ in size"):
        m.match(img, img[:, :200])
    with pytest.warns(UserWarning, match="smaller than the minimum"):
        res = m.match(img[:48], img[:48])
    assert res.num_inliers == 0


def test_featureless_image_gives_zero_not_stale():
    from matchers.viso2 import Viso2

    m = Viso2()
    img = _texture()
    assert m.match(img, np.roll(img, 2, axis=1)).num_inliers > 0
    res = m.match(img, np.full_like(img, 128))  # libviso2 would reuse the previous list here
    assert res.num_inliers == 0 and res.num_matches == 0 and "warning" in res.info


def test_conf_errors():
    from matchers.viso2 import Viso2

    with pytest.raises(ConfigError):
        Viso2(rng="mt19937")
    with pytest.raises(ConfigError):
        Viso2(refinement=2)
    with pytest.raises(ConfigError, match="unknown option"):
        Viso2(bucketing=True)


def test_import_does_not_load_numba():
    code = "import sys, matchers.viso2; assert 'numba' not in sys.modules"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)
