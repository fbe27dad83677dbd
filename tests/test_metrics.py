import numpy as np
import pandas as pd
import pytest

from bench.metrics import dead_reckoning_table, max_dead_reckoning, summarize

# Frames 1 m apart along a straight line: distances are differences of indices.
LINE = np.c_[np.arange(8.0), np.zeros(8), np.zeros(8)]


class TestMaxDeadReckoning:
    def test_all_localize_is_zero(self):
        assert max_dead_reckoning(np.full(8, 50), LINE, 10) == 0.0

    def test_run_in_the_middle_measured_from_last_success(self):
        inl = np.array([50, 50, 5, 5, 5, 50, 50, 50])  # frames 2-4 fail; last success at 1
        assert max_dead_reckoning(inl, LINE, 10) == pytest.approx(3.0)

    def test_run_at_start_measured_from_first_frame(self):
        inl = np.array([5, 5, 5, 50, 50, 50, 50, 50])  # frames 0-2 fail
        assert max_dead_reckoning(inl, LINE, 10) == pytest.approx(2.0)

    def test_run_at_end(self):
        inl = np.array([50, 50, 50, 50, 50, 5, 5, 5])  # last success at 4, run ends at 7
        assert max_dead_reckoning(inl, LINE, 10) == pytest.approx(3.0)

    def test_all_failing_is_route_length(self):
        assert max_dead_reckoning(np.zeros(8), LINE, 10) == pytest.approx(7.0)

    def test_exactly_at_threshold_localizes(self):
        inl = np.array([50, 10, 10, 9, 50, 50, 50, 50])
        assert max_dead_reckoning(inl, LINE, 10) == pytest.approx(1.0)  # only frame 3 fails

    def test_maximum_over_runs_along_curved_path(self):
        pos = np.array([[0, 0], [3, 4], [3, 4], [6, 8], [6, 8], [6, 9]], float)  # steps 5, 0, 5, 0, 1
        inl = np.array([50, 0, 50, 0, 0, 0])
        # run 1: frame 1 from frame 0 -> 5 m; run 2: frames 3-5 from frame 2 -> 5 + 0 + 1 = 6 m
        assert max_dead_reckoning(inl, pos, 10) == pytest.approx(6.0)

    def test_empty(self):
        assert max_dead_reckoning(np.zeros(0), np.zeros((0, 3)), 10) == 0.0


def test_summary_and_table_two_group_by_sequence_and_conditions():
    df = pd.DataFrame({
        "sequence": ["r"] * 8 + ["s"] * 2, "conditions": ["a-b"] * 8 + ["a-a"] * 2,
        "inliers": [50, 50, 5, 5, 5, 50, 50, 50, 4, 8], "matches": [60] * 10,
        "query_index": list(range(8)) + [1, 0],
        "qx": list(range(8)) + [0.0, 2.0], "qy": [0.0] * 10, "qz": [0.0] * 10,
    })
    s = summarize(df).set_index(["sequence", "conditions"])
    assert s.loc[("r", "a-b"), "mean"] == pytest.approx(np.mean([50, 50, 5, 5, 5, 50, 50, 50]))
    assert s.loc[("s", "a-a"), "std"] == pytest.approx(2.0)
    dr = dead_reckoning_table(df, (10, 20)).set_index(["sequence", "conditions"])
    assert dr.loc[("r", "a-b"), "max_dr_10"] == pytest.approx(3.0)
    # group s is sorted by query_index: frame 0 at x=2, frame 1 at x=0, both fail -> 2 m
    assert dr.loc[("s", "a-a"), "max_dr_10"] == pytest.approx(2.0)


def test_summary_pools_ground_truth_fraction_over_inliers():
    """gt_consistent of a sequence = consistent inliers / all inliers; 0-inlier pairs don't count."""
    import pandas as pd

    from bench.metrics import summarize

    pairs = pd.DataFrame({
        "sequence": ["s"] * 3, "conditions": ["a-b"] * 3,
        "inliers": [10, 30, 0], "matches": [20, 40, 5],
        "gt_consistent": [1.0, 0.5, float("nan")], "gt_error_px": [1.0, 3.0, float("nan")],
    })
    row = summarize(pairs).iloc[0]
    assert row["gt_consistent"] == pytest.approx((10 * 1.0 + 30 * 0.5) / 40)  # 0.625, not the plain mean 0.75
    assert row["gt_error_px"] == pytest.approx((10 * 1.0 + 30 * 3.0) / 40)


def test_ground_truth_files_read_as_the_adapters_validate_them(tmp_path):
    """A comments-and-commas corrs.txt that passes the adapters' check also scores (one reader)."""
    import numpy as np

    from bench.metrics import ground_truth_metrics

    plain, fancy = tmp_path / "plain.txt", tmp_path / "fancy.txt"
    plain.write_text("10 10 12 10\n50 50 52 50\n")
    fancy.write_text("# x1 y1 x2 y2\n10, 10, 12, 10\n50,50,52,50, 0.9\n")
    pts1, pts2 = np.array([[10.0, 10.0], [30.0, 30.0]]), np.array([[12.0, 10.0], [40.0, 30.0]])
    size = (100, 100)
    a = ground_truth_metrics({"type": "correspondences", "file": str(plain)}, pts1, pts2, size, size, size, size)
    b = ground_truth_metrics({"type": "correspondences", "file": str(fancy)}, pts1, pts2, size, size, size, size)
    assert a == b and a["gt_consistent"] == 0.5
    short = tmp_path / "H"
    short.write_text("1 0 0 0 1 0 0 0")
    with pytest.raises(Exception, match="expected 9"):
        ground_truth_metrics({"type": "homography", "file": str(short)}, pts1, pts2, size, size, size, size)
