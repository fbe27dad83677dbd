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

    rows = [(10 + 9 * i, 10 + 7 * ((3 * i) % 10), 10 + 9 * i + (i % 3), 10 + 7 * ((3 * i) % 10)) for i in range(10)]
    plain, fancy = tmp_path / "plain.txt", tmp_path / "fancy.txt"
    plain.write_text("".join("{} {} {} {}\n".format(*r) for r in rows))
    fancy.write_text("# x1 y1 x2 y2\n" + "".join("{}, {},{} , {}\n\n".format(*r) for r in rows))
    # rectified: rows are epipolar lines; the second inlier is 4 px off its row
    pts1, pts2 = np.array([[10.0, 10.0], [30.0, 30.0]]), np.array([[12.0, 10.0], [40.0, 34.0]])
    size = (100, 100)
    a = ground_truth_metrics({"type": "correspondences", "file": str(plain)}, pts1, pts2, size, size, size, size)
    b = ground_truth_metrics({"type": "correspondences", "file": str(fancy)}, pts1, pts2, size, size, size, size)
    assert a == b and a["gt_consistent"] == 0.5
    short = tmp_path / "H"
    short.write_text("1 0 0 0 1 0 0 0")
    with pytest.raises(Exception, match="expected 9"):
        ground_truth_metrics({"type": "homography", "file": str(short)}, pts1, pts2, size, size, size, size)


class TestGroundTruthReaders:
    @pytest.mark.parametrize("text, message", [
        ("1 0 0\n0 nan 0\n0 0 1\n", r"H:2: '0 nan 0' holds NaN or infinity"),
        ("1 0 0\n0 1 0\n0 0 inf\n", r"H:3: '0 0 inf' holds NaN or infinity"),
        ("0 0 0\n0 0 0\n0 0 0\n", r"H: the homography is singular \(all zeros\)"),
        ("1 2 3\n2 4 6\n0 0 1\n", r"H: the homography is singular \(rank < 3\)"),
        ("1 0 0\n0 one 0\n0 0 1\n", r"H:2: expected numbers, got '0 one 0'"),
    ])
    def test_bad_homographies_name_file_and_line(self, tmp_path, text, message):
        from bench.config import ConfigError
        from bench.metrics import read_homography

        (tmp_path / "H").write_text(text)
        with pytest.raises(ConfigError, match=message):
            read_homography(tmp_path / "H")

    @pytest.mark.parametrize("text, message", [
        ("1 2 3 4\n5 6 nan 8\n", r"c.txt:2: '5 6 nan 8' holds NaN or infinity"),
        ("0 1 2 3 4\n", r"c.txt:1: 5 numbers \(an id column or a score\? remove it\); expected 4"),
        ("# only a comment\n\n", r"c.txt: no correspondences"),
        (b"\xff\xfe\x00bin", r"c.txt: cannot read as text"),
    ])
    def test_bad_correspondences_name_file_and_line(self, tmp_path, text, message):
        from bench.config import ConfigError
        from bench.metrics import read_correspondences

        path = tmp_path / "c.txt"
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        with pytest.raises(ConfigError, match=message):
            read_correspondences(path)


class TestEpipolarGroundTruth:
    """WxBS-style sparse correspondences scored by epipolar distance, on a pair whose
    geometry is known: two pinhole cameras looking at random 3-D points."""

    @staticmethod
    def scene(n=60, seed=0):
        rng = np.random.default_rng(seed)
        K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
        X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(4, 9, n)]
        angle = np.deg2rad(8)
        R = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
        t = np.array([-0.8, 0.1, 0.2])

        def project(P):
            p = P @ K.T
            return p[:, :2] / p[:, 2:]

        return project(X), project(X @ R.T + t), K, R, t

    def test_correct_matches_far_from_the_clicks_count(self, tmp_path):
        from bench.metrics import epipolar_errors, ground_truth_metrics

        x1, x2, K, R, t = self.scene()
        clicks = tmp_path / "corrs.txt"
        clicks.write_text("".join("{:.4f} {:.4f} {:.4f} {:.4f}\n".format(*a, *b) for a, b in zip(x1[:12], x2[:12])))
        # 20 correct inliers elsewhere, 5 wrong ones: image-2 point moved 8 px across its
        # true epipolar line (F from the known K, R, t).
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F_true = np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K)
        p1, p2 = x1[12:37].copy(), x2[12:37].copy()
        lines = np.c_[p1, np.ones(len(p1))] @ F_true.T
        normal = lines[:, :2] / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
        p2[20:] += 8.0 * normal[20:]
        assert np.allclose(epipolar_errors(F_true, x1, x2), 0, atol=1e-6)
        size = (240, 320)
        m = ground_truth_metrics({"type": "correspondences", "file": str(clicks)}, p1, p2, size, size, size, size)
        assert m["gt_consistent"] == pytest.approx(20 / 25)
        err = epipolar_errors(F_true, p1, p2)
        assert np.all(err[20:] >= 8 - 1e-6)
        # clicked to 1e-4 px: the fitted F puts the correct matches on their lines
        assert m["gt_median_error_px"] < 0.05
        # the former point-to-click metric scored almost all of these correct matches wrong
        near_click = np.min(np.linalg.norm(p1[:20, None] - x1[None, :12], axis=2), axis=1) <= 3
        assert near_click.sum() < 5

    def test_resized_images_scale_the_fitted_matrix(self, tmp_path):
        from bench.metrics import ground_truth_metrics

        x1, x2, *_ = self.scene(seed=1)
        clicks = tmp_path / "corrs.txt"
        clicks.write_text("".join("{:.4f} {:.4f} {:.4f} {:.4f}\n".format(*a, *b) for a, b in zip(x1[:10], x2[:10])))
        native, used1, used2 = (240, 320), (120, 160), (180, 200)  # each image its own scale
        s1 = np.array([160 / 320, 120 / 240])
        s2 = np.array([200 / 320, 180 / 240])
        m = ground_truth_metrics({"type": "correspondences", "file": str(clicks)}, x1[10:] * s1, x2[10:] * s2,
                                 native, used1, native, used2)
        assert m["gt_consistent"] == 1.0 and m["gt_error_px"] < 0.05
