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


@pytest.mark.usefixtures("synth_tiny")
@pytest.mark.slow
def test_search_with_the_local_contrast_stage_scores_the_learned_start():
    """``--transform-opt local_contrast=true`` searches ``sumlog``'s start with the stage:
    its best weights, built as ``bench train`` would start, give the reported mean, and
    the stage changes what is found (the counts differ from sumlog-fixed's)."""
    import bench
    from bench.evaluate import resolve
    from bench.pair_worker import init_worker, load_image, worker_matcher

    ds = bench.dataset("synth-tiny", resize="96x320")
    plain = headroom.search("orb", ds, step=1.0, max_pairs=6, workers=0, progress=False)
    res = headroom.search("orb", ds, step=1.0, max_pairs=6, workers=0, progress=False,
                          transform_conf={"local_contrast": True})
    assert res["transform"] == "sumlog" and res["transform_conf"] == {"local_contrast": True}
    assert res["pairs"] == plain["pairs"] == 6 and res["gray_mean_inliers"] == plain["gray_mean_inliers"]
    assert res["mean_inliers"] != plain["mean_inliers"]
    _, _, pairs, job = resolve("orb", "gray", ds, split="train")
    cross = [p for p in pairs if p.map_condition != p.query_condition]
    sample = [cross[i] for i in sorted(np.random.default_rng(0).choice(len(cross), 6, replace=False))]
    init_worker(job)  # the images and matcher as a search worker has them
    matcher = worker_matcher()

    def mean_inliers(weights):
        start = bench.transform("sumlog", init_weights=list(weights), local_contrast=True).eval()
        return np.mean([matcher.match(*start.apply_uint8(load_image(p.image1)[0], load_image(p.image2)[0])).num_inliers
                        for p in sample])

    assert mean_inliers(res["weights"]) == pytest.approx(res["mean_inliers"])
    # the default start (luma weights) is reported beside the best, and is no better than it
    assert mean_inliers([0.299, 0.587, 0.114]) == pytest.approx(res["luma_mean_inliers"])
    assert res["luma_mean_inliers"] <= res["mean_inliers"]
    with pytest.raises(Exception, match="init_weights"):
        headroom.search("orb", ds, step=1.0, max_pairs=2, workers=0, progress=False,
                        transform_conf={"init_weights": [1, 0, 0]})
    with pytest.raises(Exception, match="local_contrats"):
        headroom.search("orb", ds, step=1.0, max_pairs=2, workers=0, progress=False,
                        transform_conf={"local_contrats": True})
