"""``bench headroom``: the grid and the search agree with ``bench run``."""

import numpy as np
import pytest

from bench import headroom


def test_grid_is_l1_normalised_without_duplicates():
    g = headroom.weight_grid(0.5)
    np.testing.assert_allclose(np.abs(g).sum(1), 1.0, atol=1e-6)
    assert len({tuple(np.round(w, 4)) for w in g}) == len(g)
    # step 1: the 26 non-zero points of {-1,0,1}^3 give 26 distinct normalised vectors
    assert len(headroom.weight_grid(1.0)) == 26
    assert any(np.allclose(w, [0.5, -0.5, 0.0]) for w in g)  # a log-chromaticity direction
    with pytest.raises(Exception, match="step"):
        headroom.weight_grid(0)


@pytest.mark.usefixtures("synth_tiny")
@pytest.mark.slow
def test_search_best_weights_reproduce_through_bench_run(tmp_path):
    import bench

    # At half the native 192x640 (a quarter of the pixels): the 26 x 15 grid is the bulk of
    # this test's time, and ORB still finds tens of inliers per pair there.
    ds = bench.dataset("synth-tiny", resize="96x320")
    res = headroom.search("orb", ds, step=1.0, max_pairs=100, workers=0, progress=False)
    assert res["grid_size"] == 26 and res["pairs"] == 15  # 5 cross-condition pairs x 3 frames
    assert ("clone", "clone") not in res["condition_pairs"]
    assert res["mean_inliers"] > res["gray_mean_inliers"] > 10  # the search found a gain over Gray
    df = bench.run(matcher="orb", transform="sumlog-fixed", dataset=ds, split="train",
                   transform_conf={"weights": res["weights"]}, workers=0, out=tmp_path, progress=False,
                   verbose=False)
    def cross_pairs(table):
        a, b = table["conditions"].str.split("-", expand=True).T.values
        return table[a != b]

    cross = cross_pairs(df)
    assert cross["inliers"].mean() == pytest.approx(res["mean_inliers"])
    gray = bench.run(matcher="orb", transform="gray", dataset=ds, split="train", workers=0, out=tmp_path,
                     progress=False, verbose=False)
    assert cross_pairs(gray)["inliers"].mean() == pytest.approx(
        res["gray_mean_inliers"])
