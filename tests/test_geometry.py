"""Ground-truth geometry of route pairs: verified inliers, relative pose errors, pose AUC,
and the pose convention each routes dataset hands over (camera-to-world)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.geometry import (
    LOCALISED_DEG,
    estimate_relative_pose,
    geometry_from_poses,
    pose_auc,
    pose_errors,
    pose_ground_truth,
    pose_metrics,
    relative_pose,
    sampson_errors,
    scaled_intrinsics,
)
from bench.metrics import dead_reckoning_table, pose_summary

K = np.array([[320.0, 0, 319.5], [0, 320.0, 95.5], [0, 0, 1]])
HW = (192, 640)


def pose(yaw_deg: float, centre) -> np.ndarray:
    """Camera-to-world pose: a yaw about the camera's y axis (down), centre in metres."""
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    T[:3, 3] = centre
    return T


def project(T_wc: np.ndarray, X_world: np.ndarray, K_: np.ndarray = K) -> np.ndarray:
    X_cam = (np.linalg.inv(T_wc) @ np.c_[X_world, np.ones(len(X_world))].T)[:3].T
    x = X_cam @ K_.T
    return x[:, :2] / x[:, 2:3]


def scene(n: int = 200, seed: int = 0) -> np.ndarray:
    """World points 4-40 m in front of a camera at the origin looking along +z."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(4, 40, n)
    return np.c_[rng.uniform(-0.5, 0.5, n) * z, rng.uniform(-0.15, 0.15, n) * z, z]


T1 = pose(0.0, [0.0, 0.0, 0.0])
T2 = pose(4.0, [0.3, 0.0, 1.5])  # a turn and a step forward, as on a route


def matches(T_a=T1, T_b=T2, n=200, seed=0):
    X = scene(n, seed)
    return project(T_a, X), project(T_b, X)


class TestKnownAnswer:
    def test_exact_correspondences_have_zero_error_and_full_auc(self):
        p1, p2 = matches()
        gt = pose_ground_truth(T1, T2, K, HW, K, HW)
        m = pose_metrics(gt, p1, p2, HW, HW)
        assert m["verified_inliers"] == 200 and m["gt_consistent"] == 1.0
        assert m["gt_median_error_px"] < 1e-6
        assert m["rot_error_deg"] < 0.05 and m["trans_error_deg"] < 0.05 and not m["pose_failed"]
        assert pose_auc([m["pose_error_deg"]] * 10) == pytest.approx([1.0, 1.0, 1.0], abs=0.01)

    def test_relative_pose_maps_camera_one_into_camera_two(self):
        R, t = relative_pose(T1, T2)
        X1 = np.array([1.0, 2.0, 10.0])  # a point in camera 1
        X_world = (T1 @ np.r_[X1, 1])[:3]
        X2 = (np.linalg.inv(T2) @ np.r_[X_world, 1])[:3]
        np.testing.assert_allclose(R @ X1 + t, X2, atol=1e-12)

    def test_sampson_error_of_a_shifted_point(self):
        # Pure sideways motion: epipolar lines are the image rows, so a point moved 2 px
        # off its row is 2 px from its line in image 2 and 0 px in image 1: Sampson sqrt(2).
        geo = geometry_from_poses(pose(0, [0, 0, 0]), pose(0, [1.0, 0, 0]), K)
        p1, p2 = np.array([[100.0, 50.0]]), np.array([[60.0, 52.0]])
        assert sampson_errors(geo.matrix, p1, p2)[0] == pytest.approx(np.sqrt(2.0), rel=1e-9)

    def test_pose_errors_in_degrees(self):
        R_true, t_true = relative_pose(T1, T2)
        r_err, t_err = pose_errors(R_true @ pose(3.0, [0, 0, 0])[:3, :3], -t_true, R_true, t_true)
        assert r_err == pytest.approx(3.0, abs=1e-9)
        assert t_err == pytest.approx(0.0, abs=1e-6)  # a reversed direction is folded (LightGlue convention)

    def test_pose_auc_by_hand(self):
        # Curve through (0, 0), (0, 1/2), (10, 1): area up to 5 is 2.5 (AUC 0.5); up to 20 it
        # is 7.5 + 10 (AUC 0.875).
        assert pose_auc([0.0, 10.0]) == pytest.approx([0.5, 0.5, 0.875])
        assert pose_auc([np.inf, np.nan]) == [0.0, 0.0, 0.0]
        assert all(np.isnan(pose_auc([])))

    def test_scaled_intrinsics_keep_pixel_centres(self):
        X = scene(20)
        small = (96, 320)
        K_small = scaled_intrinsics(K, HW, small)
        full = project(T1, X)
        np.testing.assert_allclose(project(T1, X, K_small), (full + 0.5) * 0.5 - 0.5, atol=1e-9)


class TestWrongAnswersAreCaught:
    def test_inverted_poses_fail(self):
        # The world-to-camera matrices handed over as camera-to-world: the convention bug the
        # adapters must not have. The true matches then disagree with the "ground truth".
        Ta, Tb = pose(30.0, [5.0, 0.0, 2.0]), pose(36.0, [5.9, 0.05, 3.3])
        X = (Ta @ np.c_[scene(200), np.ones(200)].T)[:3].T
        p1, p2 = project(Ta, X), project(Tb, X)
        right = pose_metrics(pose_ground_truth(Ta, Tb, K, HW, K, HW), p1, p2, HW, HW)
        wrong = pose_metrics(pose_ground_truth(np.linalg.inv(Ta), np.linalg.inv(Tb), K, HW, K, HW), p1, p2, HW, HW)
        assert right["gt_consistent"] == 1.0 and right["pose_error_deg"] < 0.01
        assert wrong["gt_consistent"] < 0.5
        assert wrong["rot_error_deg"] == pytest.approx(12.0, abs=0.01)  # R^T instead of R: twice the 6-degree turn

    def test_outliers_are_flagged(self):
        p1, p2 = matches(n=150)
        rng = np.random.default_rng(1)
        q1 = rng.uniform([0, 0], [640, 192], (50, 2))
        q2 = rng.uniform([0, 0], [640, 192], (50, 2))
        m = pose_metrics(pose_ground_truth(T1, T2, K, HW, K, HW), np.r_[p1, q1], np.r_[p2, q2], HW, HW)
        # A random point lands within 3 px of its epipolar line now and then: a few of the 50.
        assert 150 <= m["verified_inliers"] <= 150 + 8
        assert m["gt_consistent"] == pytest.approx(m["verified_inliers"] / 200)
        assert m["rot_error_deg"] < 0.5  # RANSAC in the pose fit sees through a quarter of outliers

    def test_too_few_inliers_fail_the_pose(self):
        p1, p2 = matches(n=4)
        m = pose_metrics(pose_ground_truth(T1, T2, K, HW, K, HW), p1, p2, HW, HW)
        assert m["pose_failed"] and np.isnan(m["pose_error_deg"]) and m["verified_inliers"] == 4
        assert estimate_relative_pose(p1, p2, K, K) is None

    def test_degenerate_matches_fail_the_pose_not_the_pair(self):
        # Zero flow (each point matched to itself) makes OpenCV's five-point solver raise;
        # on night pairs with a handful of inliers that ended a pair with an error.
        pts = np.random.default_rng(0).uniform([0, 0], [640, 192], (10, 2))
        m = pose_metrics(pose_ground_truth(T1, T2, K, HW, K, HW), pts, pts.copy(), HW, HW)
        assert m["pose_failed"] and np.isnan(m["rot_error_deg"])

    def test_no_baseline_scores_the_rotation_homography_and_no_pose(self):
        T_b = pose(2.0, [0, 0, 0])
        p1, p2 = matches(T1, T_b)
        m = pose_metrics(pose_ground_truth(T1, T_b, K, HW, K, HW), p1, p2, HW, HW)
        assert m["verified_inliers"] == 200 and m["gt_median_error_px"] < 1e-6
        assert "pose_failed" not in m

    def test_a_pair_gives_the_same_pose_every_time(self):
        p1, p2 = matches(n=60)
        noisy = p2 + np.random.default_rng(2).normal(0, 0.7, p2.shape)
        gt = pose_ground_truth(T1, T2, K, HW, K, HW)
        a, b = pose_metrics(gt, p1, noisy, HW, HW), pose_metrics(gt, p1, noisy, HW, HW)
        assert a == b


class TestSummaries:
    def frame(self):
        rows = []
        for q, (inl, ver, err, failed) in enumerate([(50, 50, 1.0, False), (40, 5, 30.0, False), (45, 44, 2.0, False),
                                                     (3, 3, np.nan, True)]):
            rows.append({"sequence": "r", "conditions": "a-b", "query_index": q, "qx": float(q), "qy": 0.0, "qz": 0.0,
                         "inliers": inl, "matches": inl, "verified_inliers": ver, "pose_error_deg": err,
                         "rot_error_deg": err, "trans_error_deg": err, "pose_failed": failed})
        return pd.DataFrame(rows)

    def test_verified_dead_reckoning_sees_what_the_count_hides(self):
        df = self.frame()
        by_count = dead_reckoning_table(df, (10,))
        by_verified = dead_reckoning_table(df, (10,), count="verified_inliers")
        assert by_count["max_dr_10"].iloc[0] == 1.0  # frame 3 only: 1 m after frame 2
        assert by_verified["max_dr_10"].iloc[0] == 1.0 and by_verified["length_m"].iloc[0] == 3.0
        df.loc[2, "verified_inliers"] = 2  # frames 1-3 fail on verified inliers: 3 m from frame 0
        assert dead_reckoning_table(df, (10,), count="verified_inliers")["max_dr_10"].iloc[0] == 3.0

    def test_pose_summary_counts_failures_as_infinite_error(self):
        s = pose_summary(self.frame()).iloc[0]
        assert s["pose_failures"] == 1
        assert s["localised"] == pytest.approx(2 / 4)  # 1 and 2 degrees are within LOCALISED_DEG
        assert LOCALISED_DEG < 30
        assert s["pose_auc_5"] == pytest.approx(pose_auc([1.0, 30.0, 2.0, np.inf])[0])
        assert s["median_rot_error_deg"] == 2.0



# ----------------------------------------------------------------------------- datasets


class TestRouteDatasets:
    """Each routes dataset hands over camera-to-world poses; a run on one with poses and
    intrinsics records verified inliers and pose errors per pair."""

    @pytest.mark.usefixtures("synth_tiny")
    def test_synth_pairs_carry_pose_ground_truth(self):
        import bench

        ds = bench.dataset("synth-tiny")
        pairs = ds.pairs("test")
        assert pairs and all(p.gt and p.gt["type"] == "pose" for p in pairs)
        K_file, hw = ds.intrinsics("route1", "clone")
        assert hw == (192, 640) and np.allclose(pairs[0].gt["K1"], K_file)
        p = pairs[0]
        np.testing.assert_allclose(p.gt["T_wc2"], ds.poses(p.sequence, p.query_condition)[p.query_index])
        assert "verified inliers" in ds.ground_truth_note()

    @pytest.mark.usefixtures("synth_tiny")
    def test_rendered_synth_frames_agree_with_their_poses(self, tmp_path, monkeypatch):
        """ORB on rendered clone-clone frames: the matches lie on the epipolar lines of the
        poses as read (camera-to-world), and not on those of displaced poses."""
        import bench
        from bench.datasets import RoutesDataset

        kw = {"workers": 0, "progress": False, "verbose": False, "map_condition": "clone", "query_condition": "clone"}
        df = bench.run("orb", "gray", "synth-tiny", out=tmp_path / "right", **kw)
        assert (df["gt_consistent"] > 0.9).all() and (df["gt_median_error_px"] < 1.0).all()
        assert (df["verified_inliers"] >= 0.9 * df["inliers"]).all()
        assert (df["rot_error_deg"] < 1.0).all() and not df["pose_failed"].any()

        # Along a straight drive the epipolar lines radiate from the point ahead, so the wrong
        # poses roll every other camera 5 degrees about its optical axis: every point of a
        # pair moves across its line. An inverted pose would go unseen here (it keeps the epipole ahead);
        # TestWrongAnswersAreCaught catches that on a turning camera.
        truth = RoutesDataset.camera_poses
        a = np.radians(5.0)
        roll = np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

        def rolled(self, route, condition):
            T = truth(self, route, condition).copy()
            T[1::2] = T[1::2] @ roll
            return T

        monkeypatch.setattr(RoutesDataset, "camera_poses", rolled)
        wrong = bench.run("orb", "gray", "synth-tiny", out=tmp_path / "wrong", **kw)
        assert (wrong["gt_consistent"] < 0.5).all() and (wrong["rot_error_deg"] > 4).all()

    def test_a_spec_without_intrinsics_gets_counts_only(self, tmp_path):
        import bench
        from tests.test_run import write_routes

        ds = bench.dataset(str(write_routes(tmp_path)))
        assert all(p.gt is None for p in ds.pairs("test"))
        assert "positions" in ds.ground_truth_note()
        df = bench.run("orb", "gray", ds, workers=0, out=tmp_path / "res", progress=False, verbose=False)
        assert "verified_inliers" not in df and "pose_error_deg" not in df

    def test_vkitti_poses_are_camera_to_world_with_the_documented_camera(self, tmp_path):
        from bench.adapters.vkitti import VKITTI1_INTRINSICS
        from bench.datasets import load_dataset
        from tests.test_adapters_common import SPEC_DIR
        from tests.test_adapters_vkitti import world_to_camera, write_vkitti1

        write_vkitti1(tmp_path / "data")
        ds = load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path / "data")
        T = ds.camera_poses("0001", "clone")
        for k in range(len(T)):
            np.testing.assert_allclose(T[k] @ world_to_camera(k), np.eye(4), atol=1e-9)
        K_, hw = ds.intrinsics("0001", "clone")
        assert hw == (375, 1242) and (K_[0, 0], K_[1, 1], K_[0, 2], K_[1, 2]) == VKITTI1_INTRINSICS[:4]
        (p, *_) = ds.pairs("test-0001")
        assert p.gt["type"] == "pose" and np.allclose(p.gt["T_wc1"], T[p.map_index])

    def test_vkitti2_reads_intrinsic_txt_of_its_camera(self, tmp_path):
        from bench.datasets import load_dataset
        from tests.test_adapters_common import SPEC_DIR
        from tests.test_adapters_vkitti import write_vkitti2

        write_vkitti2(tmp_path / "data")
        ds = load_dataset(SPEC_DIR / "vkitti2.toml", data_root=tmp_path / "data")
        assert ds.intrinsics("Scene01", "clone") is None  # no intrinsic.txt: no ground-truth geometry
        assert ds.pairs("test-Scene01")[0].gt is None
        (tmp_path / "data" / "Scene01" / "clone" / "intrinsic.txt").write_text(
            "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n0 0 725.0087 725.0087 620.5 187\n0 1 700 700 600 180\n")
        K_, hw = ds.intrinsics("Scene01", "clone")
        assert hw == (375, 1242) and K_[0, 0] == pytest.approx(725.0087) and K_[1, 2] == 187

    def test_position_only_adapters_have_no_ground_truth_geometry(self, tmp_path):
        from bench.datasets import load_dataset
        from tests.test_adapters_folders import FOLDERS
        from tests.test_adapters_folders import write_routes as write_folders

        write_folders(tmp_path / "data")
        ds = load_dataset(FOLDERS, data_root=tmp_path / "data")
        route, cond = ds.route_names[0], ds.condition_names[0]
        assert ds.camera_poses(route, cond) is None
        assert all(p.gt is None for p in ds.pairs("test"))
        assert "positions" in ds.ground_truth_note()


class TestTables:
    @pytest.mark.usefixtures("synth_tiny")
    def test_table_metrics_on_a_route_run_and_a_pairs_run(self, tmp_path, capsys):
        import bench
        from bench.cli import main

        kw = {"workers": 0, "progress": False, "verbose": False, "limit": 4}
        route = bench.run("orb", "gray", "synth-tiny", out=tmp_path, **kw).attrs["run_dir"]
        pairs = bench.run("orb", "gray", "hpatches-pairs", out=tmp_path, **kw).attrs["run_dir"]
        capsys.readouterr()  # the runs' own summaries
        assert main(["table", route, "--metrics", "verified,pose"]) == 0
        out = capsys.readouterr().out
        assert "Table I (verified)" in out and "AUC of the pose error" in out and "localised" in out
        assert "Table I: inlier" not in out  # only what was asked for
        assert main(["table", pairs, "--metrics", "pose"]) == 0
        assert "No relative pose errors in these runs" in capsys.readouterr().out
        assert main(["table", route, "--metrics", "inliers,posee"]) == 2
        assert "posee" in capsys.readouterr().err
        summary = (Path(route) / "summary.md").read_text()
        assert "Table I (verified)" in summary and "up to 5 / 10 / 20 degrees" in summary
        csv = pd.read_csv(Path(route) / "summary.csv")
        assert {"mean_verified", "pose_auc_5", "pose_auc_10", "pose_auc_20", "localised"} <= set(csv.columns)
