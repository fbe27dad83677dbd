"""Virtual KITTI 1.3.1 and 2 adapters on fixtures written in the published layouts."""

from pathlib import Path

import numpy as np
import pytest

from bench.config import ConfigError
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR, run, summary_row, write_level

WORLDS = ["0001", "0002", "0006", "0018", "0020"]
SCENES = ["Scene01", "Scene02", "Scene06", "Scene18", "Scene20"]
CONDITIONS = ["sunset", "morning", "overcast", "clone"]
N = 5
# Query gray levels = inliers reported by the fixture matcher. 0020 morning fails at
# frames 1-2 (< 10); 0001 clone fails frame 3 at >= 20 and every frame at >= 30.
LEVELS = {("0020", "morning"): [40, 5, 5, 40, 40], ("0001", "clone"): [25, 25, 25, 15, 25]}


def centre(k: int) -> np.ndarray:
    """Camera centre of frame k, metres: 2 m along x and 0.5 m along z per frame."""
    return np.array([2.0 * k, 0.0, 0.5 * k])


def world_to_camera(k: int) -> np.ndarray:
    # A yaw that changes per frame, so reading t as the position would give other distances.
    a = 0.3 * k
    R = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ centre(k)
    return T


def write_vkitti1(root: Path, frames: int = N) -> None:
    header = "frame " + " ".join(f"r{i},{j}" if j < 4 else f"t{i}" for i in (1, 2, 3) for j in (1, 2, 3, 4)) + " 0 0 0 1"
    for w in WORLDS:
        for c in CONDITIONS:
            levels = LEVELS.get((w, c), [40] * frames)
            for k in range(frames):
                write_level(root / "vkitti_1.3.1_rgb" / w / c / f"{k:05d}.png", levels[k])
            rows = [header] + [f"{k} " + " ".join(f"{v:.9f}" for v in world_to_camera(k).ravel()) for k in range(frames)]
            p = root / "vkitti_1.3.1_extrinsicsgt" / f"{w}_{c}.txt"
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("\n".join(rows) + "\n")


def write_vkitti2(root: Path, frames: int = N) -> None:
    header = "frame cameraID " + " ".join(f"r{i},{j}" if j < 4 else f"t{i}" for i in (1, 2, 3) for j in (1, 2, 3, 4)) + " 0 0 0 1"
    for s, w in zip(SCENES, WORLDS):
        for c in CONDITIONS:
            levels = LEVELS.get((w, c), [40] * frames)
            rows = [header]
            for k in range(frames):
                for cam in (0, 1):
                    write_level(root / s / c / "frames" / "rgb" / f"Camera_{cam}" / f"rgb_{k:05d}.jpg", levels[k] if cam == 0 else 90)
                    T = world_to_camera(k)
                    T[0, 3] -= 0.532 * cam  # right camera: a baseline away, must be ignored
                    rows.append(f"{k} {cam} " + " ".join(f"{v:.9f}" for v in T.ravel()))
            (root / s / c / "extrinsic.txt").write_text("\n".join(rows) + "\n")


STEP = float(np.linalg.norm(centre(1) - centre(0)))  # sqrt(4.25) m


@pytest.mark.parametrize("kind,writer,seq_0020,seq_0001", [
    ("vkitti", write_vkitti1, "0020", "0001"),
    ("vkitti2", write_vkitti2, "Scene20", "Scene01"),
])
def test_template_pairs_positions_dead_reckoning(tmp_path, kind, writer, seq_0020, seq_0001):
    writer(tmp_path / "data")
    ds = load_dataset(SPEC_DIR / f"{kind}.toml", data_root=tmp_path / "data")
    df, summary = run(ds, tmp_path)
    assert len(df) == 5 * 2 * N  # worlds x (Sunset-Morning, Overcast-Clone) x frames
    assert set(df["conditions"]) == {"sunset-morning", "overcast-clone"}
    assert (df["map_index"] == df["query_index"]).all()  # the paper's identical-index test
    one = df[(df["sequence"].astype(str) == seq_0020) & (df["conditions"] == "sunset-morning")].sort_values("query_index")
    np.testing.assert_allclose(one[["qx", "qy", "qz"]].to_numpy(), [centre(k) for k in range(N)], atol=1e-6)
    assert one["inliers"].tolist() == LEVELS[("0020", "morning")]
    # 0020 morning: frames 1-2 fail at every threshold -> frame 0 to frame 2 = 2 steps.
    row = summary_row(summary, seq_0020, "sunset-morning")
    assert row["max_dr_10"] == pytest.approx(2 * STEP) and row["max_dr_30"] == pytest.approx(2 * STEP)
    assert row["length_m"] == pytest.approx(4 * STEP)
    # 0001 clone: frame 3 (15) fails at 20 -> one step; every frame fails at 30 -> whole route.
    row = summary_row(summary, seq_0001, "overcast-clone")
    assert row["max_dr_10"] == 0 and row["max_dr_20"] == pytest.approx(STEP) and row["max_dr_30"] == pytest.approx(4 * STEP)
    assert ds.unmatched_frames == 0


def test_leave_one_world_out_splits(tmp_path):
    write_vkitti1(tmp_path)
    ds = load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path)
    assert ds.routes("test-0006") == ["0006"] and ds.routes("train-0006") == ["0001", "0002", "0018", "0020"]

    assert len(ds.pairs("test-0006")) == 2 * N
    # +/- 3 frames over 5: query 0 and 4 see 4 map frames, queries 1-3 see all 5 -> 23.
    tr = ds.training_pairs("train-0006", condition_pairs=[("sunset", "morning")])
    assert len(tr) == 4 * 23 and not any(p.sequence == "0006" for p in tr)


def test_missing_folder_names_it(tmp_path):
    with pytest.raises(ConfigError, match=r"nowhere: folder not found; expected the vkitti dataset root"):
        run(load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path / "nowhere"), tmp_path)
    write_vkitti1(tmp_path)
    import shutil

    shutil.rmtree(tmp_path / "vkitti_1.3.1_rgb" / "0018" / "morning")
    with pytest.raises(ConfigError, match=r"vkitti_1\.3\.1_rgb/0018/morning: folder not found; expected the images of 0018/morning"):
        run(load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path), tmp_path)


def test_short_pose_file(tmp_path):
    write_vkitti1(tmp_path)
    p = tmp_path / "vkitti_1.3.1_extrinsicsgt" / "0002_clone.txt"
    p.write_text("\n".join(p.read_text().splitlines()[:-2]) + "\n")  # header + 3 of 5 rows
    with pytest.raises(ConfigError, match=r"0002_clone\.txt: 3 pose rows but .*0002/clone has 5 images"):
        run(load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path), tmp_path)
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:-1] + [" ".join(lines[-1].split()[:12])]) + "\n")  # a cut-off row
    with pytest.raises(ConfigError, match=r"0002_clone\.txt:4: expected 17 numbers"):
        run(load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path), tmp_path)


def test_frame_without_image(tmp_path):
    write_vkitti2(tmp_path)
    (tmp_path / "Scene06" / "overcast" / "frames" / "rgb" / "Camera_0" / "rgb_00002.jpg").unlink()
    with pytest.raises(ConfigError, match=r"Camera_0/rgb_00002\.jpg: image file not found; expected the image of frame 2 of Scene06/overcast"):
        run(load_dataset(SPEC_DIR / "vkitti2.toml", data_root=tmp_path), tmp_path)


def test_vkitti2_one_folder_per_archive(tmp_path):
    """vkitti_2.0.3_rgb/ next to vkitti_2.0.3_textgt/, as the archives unpack on their own."""
    import shutil

    write_vkitti2(tmp_path / "merged", frames=3)
    rgb, textgt = tmp_path / "split" / "vkitti_2.0.3_rgb", tmp_path / "split" / "vkitti_2.0.3_textgt"
    for scene in SCENES:
        for c in CONDITIONS:
            src = tmp_path / "merged" / scene / c
            shutil.copytree(src / "frames", rgb / scene / c / "frames")
            (textgt / scene / c).mkdir(parents=True)
            shutil.copy(src / "extrinsic.txt", textgt / scene / c / "extrinsic.txt")
    ds = load_dataset(SPEC_DIR / "vkitti2.toml", data_root=tmp_path / "split")
    pairs = ds.pairs("test-Scene06")
    assert len(pairs) == 2 * 3
    assert pairs[0].trace["image1"] == "vkitti_2.0.3_rgb/Scene06/sunset/frames/rgb/Camera_0/rgb_00000.jpg"
    np.testing.assert_allclose([p.query_position for p in pairs[:3]], [centre(k) for k in range(3)], atol=1e-6)
    shutil.rmtree(rgb / "Scene02" / "fog", ignore_errors=True)
    shutil.rmtree(rgb / "Scene02" / "morning")
    with pytest.raises(ConfigError, match=r"Scene02/morning/frames/rgb/Camera_0: folder not found; expected the images "
                                          r"of Scene02/morning there or in .*vkitti_2\.0\.3_rgb/Scene02/morning"):
        ds.pairs("test-Scene02")
