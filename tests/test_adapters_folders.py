"""Generic folders, folder pairs (WxBS layout) and HPatches adapters, on fixtures written in
those layouts and on the shipped HPatches sample."""

import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from bench.config import ConfigError
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR, run, summary_row, write_level

ROOT = SPEC_DIR.parent
FOLDERS = SPEC_DIR / "folders-example.toml"
WXBS = SPEC_DIR / "wxbs.toml"
HPATCHES = SPEC_DIR / "hpatches.toml"
SAMPLE = SPEC_DIR / "data" / "hpatches"


def respec(spec: Path, tmp_path: Path, old: str, new: str) -> Path:
    """A copy of a template with one line changed (the rest stays the template's)."""
    text = spec.read_text()
    assert old in text, old
    out = tmp_path / f"variant-{spec.name}"
    out.write_text(text.replace(old, new))
    return out


# --------------------------------------------------------------------------- folders

DIRECTION = np.array([0.6, 0.8])  # unit vector: frames 2 m apart along it
DAY = [2.0 * k * DIRECTION for k in range(8)]
NIGHT = [p + np.array([0.4, -0.3]) for p in DAY]  # 0.5 m to the side of the day frames
# Night query levels = inliers of the fixture matcher. >= 10 and >= 20: frames 2-3 fail
# (frame 1 to 3: 4 m); >= 30: frames 5-7 fail too (frame 4 to 7: 6 m). Frame 8 is a
# detour 80 m away from every day frame.
NIGHT_LEVELS = [40, 40, 5, 5, 40, 25, 25, 25]
DETOUR = np.array([60.0, -50.0])


def write_routes(root: Path) -> None:
    """``day/*.png`` + ``day.csv`` (x,y) and ``night/*.png`` + ``night.csv`` naming its images."""
    for k, (x, y) in enumerate(DAY):
        write_level(root / "day" / f"{k:06d}.png", 40)
    (root / "day.csv").write_text("x,y\n" + "".join(f"{x:.6f},{y:.6f}\n" for x, y in DAY))
    rows = ["image,timestamp,x,y,z"]
    for k, ((x, y), level) in enumerate(zip(NIGHT, NIGHT_LEVELS)):
        write_level(root / "night" / f"{k:06d}.png", level)
        rows.append(f"{k:06d}.png,{1000 + k},{x:.6f},{y:.6f},0.0")
    write_level(root / "night" / "detour.png", 40)
    rows.append(f"detour.png,1008,{DETOUR[0]},{DETOUR[1]},0.0")
    (root / "night.csv").write_text("\n".join(rows) + "\n")


def test_folders_template_nearest_gate_and_dead_reckoning(tmp_path, capsys):
    write_routes(tmp_path / "data")
    ds = load_dataset(FOLDERS, data_root=tmp_path / "data")
    df, summary = run(ds, tmp_path)
    assert len(df) == 8 and set(df["conditions"]) == {"day-night"}
    df = df.sort_values("query_index")
    assert df["query_index"].tolist() == list(range(8))
    assert df["map_index"].tolist() == list(range(8))  # nearest day frame, 0.5 m away
    np.testing.assert_allclose(df[["qx", "qy"]].to_numpy(), NIGHT, atol=1e-6)
    assert df["inliers"].tolist() == NIGHT_LEVELS
    row = summary_row(summary, "route", "day-night")
    assert row["max_dr_10"] == pytest.approx(4.0) and row["max_dr_20"] == pytest.approx(4.0)
    assert row["max_dr_30"] == pytest.approx(6.0) and row["length_m"] == pytest.approx(14.0)
    # The detour frame is counted and reported, not dropped silently.
    assert ds.unmatched == {"route/day-night": 1} and ds.unmatched_frames == 1
    assert "route/day-night: 1 of 9 query frames have no correspondence (no map frame within 5.0 m)" in capsys.readouterr().err
    assert "unmatched_frames = 1" in (Path(df.attrs["run_dir"]) / "config.toml").read_text()


def test_folders_index_correspondence_counts_frames_past_the_map(tmp_path):
    write_routes(tmp_path / "data")
    spec = respec(FOLDERS, tmp_path, 'correspondence = "nearest"', 'correspondence = "index"\nquery_offset = 0')
    ds = load_dataset(spec, data_root=tmp_path / "data")
    df, _ = run(ds, tmp_path)
    assert (df["map_index"] == df["query_index"]).all() and sorted(df["query_index"]) == list(range(8))
    assert ds.unmatched == {"route/day-night": 1}  # night frame 8: the day traversal has 8 frames
    # Offset 1: night frame k with day frame k-1; frame 0 is the protocol's, not missing.
    spec = respec(FOLDERS, tmp_path, 'correspondence = "nearest"', 'correspondence = "index"\nquery_offset = 1')
    ds = load_dataset(spec, data_root=tmp_path / "data")
    df, _ = run(ds, tmp_path)
    assert sorted(df["query_index"]) == list(range(1, 9)) and (df["map_index"] == df["query_index"] - 1).all()
    assert ds.unmatched_frames == 0


def _meridian_metres_per_degree(lat_deg: float) -> float:
    # WGS84 meridian radius of curvature M = a (1 - e^2) / (1 - e^2 sin^2 lat)^1.5.
    a, f = 6378137.0, 1 / 298.257223563
    e2 = f * (2 - f)
    return a * (1 - e2) / (1 - e2 * math.sin(math.radians(lat_deg)) ** 2) ** 1.5 * math.pi / 180


def test_folders_gps_positions_in_metres(tmp_path):
    # Both traversals drive north from 51.75 N; night 0.5 m behind each day frame.
    lat0, lon0 = 51.75, -1.25
    per_deg = _meridian_metres_per_degree(lat0)
    root = tmp_path / "data"
    for cond, offset, levels in (("day", 0.0, [40] * 8), ("night", 0.5, [40, 40, 5, 5, 40, 40, 40, 40])):
        rows = ["latitude,longitude,altitude"]
        for k, level in enumerate(levels):
            write_level(root / cond / f"{k:06d}.png", level)
            rows.append(f"{lat0 + (2.0 * k + offset) / per_deg:.10f},{lon0:.10f},60.0")
        (root / f"{cond}.csv").write_text("\n".join(rows) + "\n")
    ds = load_dataset(FOLDERS, data_root=root)
    df, summary = run(ds, tmp_path)
    df = df.sort_values("query_index")
    assert df["map_index"].tolist() == list(range(8))
    # Origin: the first day fix. North = metres along the meridian, east and up ~ 0.
    np.testing.assert_allclose(df["qy"], [2.0 * k + 0.5 for k in range(8)], atol=1e-3)
    np.testing.assert_allclose(df[["qx", "qz"]].to_numpy(), 0.0, atol=1e-3)
    assert summary_row(summary, "route", "day-night")["max_dr_10"] == pytest.approx(4.0, abs=1e-3)


def test_folders_missing_folder_and_csv(tmp_path):
    with pytest.raises(ConfigError, match=r"nowhere: folder not found; expected the folder holding your traversals"):
        run(load_dataset(FOLDERS, data_root=tmp_path / "nowhere"), tmp_path)
    write_routes(tmp_path / "data")
    shutil.rmtree(tmp_path / "data" / "night")
    with pytest.raises(ConfigError, match=r"data/night: folder not found; expected the images of traversal 'night'"):
        run(load_dataset(FOLDERS, data_root=tmp_path / "data"), tmp_path)
    (tmp_path / "data" / "day.csv").unlink()
    with pytest.raises(ConfigError, match=r"no positions CSV for traversal 'day' .*day\.csv, .*day/positions\.csv; expected a CSV"):
        run(load_dataset(FOLDERS, data_root=tmp_path / "data"), tmp_path)


def test_folders_short_or_bad_csv(tmp_path):
    write_routes(tmp_path)
    p = tmp_path / "day.csv"
    good = p.read_text().splitlines()
    p.write_text("\n".join(good[:7]) + "\n")  # header + 6 of 8 rows
    with pytest.raises(ConfigError, match=r"day\.csv: 6 position rows but .*day has 8 images matching \*\.png; expected one row per image"):
        run(load_dataset(FOLDERS, data_root=tmp_path), tmp_path)
    p.write_text("\n".join(good[:3] + ["abc,1.0"] + good[4:]) + "\n")
    with pytest.raises(ConfigError, match=r"day\.csv: line 4 \(frame 2\), column 'x' is 'abc'; expected a number"):
        run(load_dataset(FOLDERS, data_root=tmp_path), tmp_path)
    p.write_text("t,east,north\n" + "\n".join(f"{k},0,0" for k in range(8)) + "\n")
    with pytest.raises(ConfigError, match=r"day\.csv: columns \['t', 'east', 'north'\]; expected a header with x,y\[,z\]"):
        run(load_dataset(FOLDERS, data_root=tmp_path), tmp_path)


def test_folders_frame_without_image(tmp_path):
    write_routes(tmp_path)
    (tmp_path / "night" / "000003.png").unlink()  # night.csv names it in row 5
    with pytest.raises(ConfigError, match=r"night/000003\.png: image file not found; expected the image of row 5 of .*night\.csv"):
        run(load_dataset(FOLDERS, data_root=tmp_path), tmp_path)
    (tmp_path / "day" / "000004.png").unlink()  # day.csv has no image column
    with pytest.raises(ConfigError, match=r"day: 7 images matching \*\.png but .*day\.csv has 8 position rows; expected an image for every row"):
        run(load_dataset(FOLDERS, data_root=tmp_path), tmp_path)


# --------------------------------------------------------------------------- folder pairs (WxBS)


def write_level_sized(path: Path, level: int, hw) -> None:
    write_level(path, level, size=hw)


# Ten hand-clicked-like points of image 1 (native pixels) and a disparity each: varied
# depths, so the points determine a fundamental matrix.
CLICKS = [(5, 7, 3), (30, 80, -6), (61, 22, 9), (90, 55, -2), (118, 12, 5), (14, 60, -9), (47, 40, 7),
          (75, 88, 1), (102, 33, -4), (66, 70, 8)]


def corrs(map_point) -> str:
    """``corrs.txt`` text: each click ``(x1, y1, d)`` mapped to image 2 by ``map_point``."""
    return "".join("{:.6f} {:.6f} {:.6f} {:.6f}\n".format(x, y, *map_point(x, y, d)) for x, y, d in CLICKS)


def write_wxbs(root: Path) -> None:
    """WxBS v1.1 layout: <category>/<pair>/01.png 02.png corrs.txt (+ crossval_errors.txt).

    The fixture matcher's inliers sit at y = 96 of the 192x256 images in both images, at the
    same x. Ground truth decides whether that is correct: kremlin and petrzin are rectified
    (epipolar lines are rows: y2 = y1 in the images as matched), kyiv's rows are 5 native
    (10 matched) pixels apart."""
    k = root / "WGABS" / "kremlin"
    write_level_sized(k / "01.png", 40, (96, 128))
    write_level_sized(k / "02.png", 5, (96, 128))
    (k / "corrs.txt").write_text(corrs(lambda x, y, d: (x + d, y)))
    (k / "crossval_errors.txt").write_text("0.1\n0.2\n0.3\n")
    p = root / "WGABS" / "petrzin"
    # The two images differ in size: 01 is resized by 1.6, 02 by 2; rectified once resized.
    write_level_sized(p / "01.png", 40, (120, 160))
    write_level_sized(p / "02.png", 3, (96, 128))
    (p / "corrs.txt").write_text(corrs(lambda x, y, d: ((1.6 * x + d) / 2, 0.8 * y)))
    y = root / "WGALBS" / "kyiv"
    write_level_sized(y / "01.png", 40, (96, 128))
    write_level_sized(y / "02.png", 12, (96, 128))
    (y / "corrs.txt").write_text(corrs(lambda x, y, d: (x + d, y + 5)))


def test_wxbs_template_pairs_and_correspondence_ground_truth(tmp_path):
    write_wxbs(tmp_path / "data")
    ds = load_dataset(WXBS, data_root=tmp_path / "data")
    df, summary = run(ds, tmp_path)
    assert len(df) == 3
    df = df.set_index("pair_id")
    assert df.loc["WGABS/kremlin", "sequence"] == "WGABS" and df.loc["WGALBS/kyiv", "sequence"] == "WGALBS"
    assert (df["height"] == 192).all() and (df["width"] == 256).all()
    assert df["inliers"].to_dict() == {"WGABS/kremlin": 5, "WGABS/petrzin": 3, "WGALBS/kyiv": 12}
    # Scored by the epipolar line of F fitted to the clicks: every inlier on its row is
    # correct although most lie far from any clicked point.
    assert df.loc["WGABS/kremlin", "gt_consistent"] == 1.0
    assert df.loc["WGABS/kremlin", "gt_error_px"] == pytest.approx(0.0, abs=1e-3)
    # petrzin: only right when each image's own scale is applied to F.
    assert df.loc["WGABS/petrzin", "gt_consistent"] == 1.0
    assert df.loc["WGABS/petrzin", "gt_median_error_px"] == pytest.approx(0.0, abs=1e-3)
    # kyiv: the rows are 10 px apart once resized, so every inlier is 10 px off its line.
    assert df.loc["WGALBS/kyiv", "gt_consistent"] == 0.0
    assert df.loc["WGALBS/kyiv", "gt_error_px"] == pytest.approx(10.0, abs=1e-3)
    assert summary_row(summary, "WGABS", "wxbs")["mean"] == pytest.approx(4.0)
    assert ds.describe()["pair_folders"] == 3


def test_folder_pairs_homography_and_identity(tmp_path):
    # Your own pairs, one folder each directly under root, with a homography file.
    root = tmp_path / "mine"
    for name, level in (("a", 6), ("b", 9)):
        write_level_sized(root / name / "left.png", 40, (96, 128))
        write_level_sized(root / name / "right.png", level, (96, 128))
        (root / name / "H.txt").write_text("1 0 0.75\n0 1 0\n0 0 1\n")  # 0.75 px native = 1.5 px used
    spec = respec(WXBS, tmp_path, 'pairs = "*/*"\ngt_file = "corrs.txt"',
                  'pairs = "*"\ngt_file = "H.txt"\nimage1 = "left.png"\nimage2 = "right.png"')
    spec.write_text(spec.read_text().replace('gt = "correspondences"', 'gt = "homography"'))
    df, _ = run(load_dataset(spec, data_root=root), tmp_path)
    assert df["pair_id"].tolist() == ["a", "b"] and df["inliers"].tolist() == [6, 9]
    np.testing.assert_allclose(df["gt_error_px"], 1.5, atol=1e-4)
    np.testing.assert_allclose(df["gt_consistent"], 1.0)
    spec.write_text(spec.read_text().replace('gt = "homography"', 'gt = "identity"'))
    df, _ = run(load_dataset(spec, data_root=root), tmp_path)
    np.testing.assert_allclose(df["gt_error_px"], 0.0, atol=1e-4)


def test_wxbs_bad_input(tmp_path):
    with pytest.raises(ConfigError, match=r"nowhere: folder not found; expected the folder holding your pair folders"):
        run(load_dataset(WXBS, data_root=tmp_path / "nowhere"), tmp_path)
    write_wxbs(tmp_path)
    gt = tmp_path / "WGABS" / "kremlin" / "corrs.txt"
    good = gt.read_text()
    gt.write_text("0.5 48 0.5 48\n33.125 48 33.125\n")
    with pytest.raises(ConfigError, match=r"kremlin/corrs\.txt:2: 3 numbers; expected 4 \(x1 y1 x2 y2\)"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)
    gt.write_text("".join(f"{i} {line}\n" for i, line in enumerate(good.splitlines())))  # an id column
    with pytest.raises(ConfigError, match=r"kremlin/corrs\.txt:1: 5 numbers \(an id column or a score"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)
    gt.write_text(good.replace("30.000000 80.000000", "nan 80", 1))
    with pytest.raises(ConfigError, match=r"kremlin/corrs\.txt:2: 'nan 80 .*' holds NaN or infinity"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)
    gt.write_text("".join(good.splitlines(True)[:5]))
    with pytest.raises(ConfigError, match=r"kremlin/corrs\.txt: 5 correspondences; .* needs at least 8"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)
    gt.unlink()
    with pytest.raises(ConfigError, match=r"kremlin/corrs\.txt: file not found; expected the ground truth of pair WGABS/kremlin"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)
    gt.write_text(good)
    (tmp_path / "WGALBS" / "kyiv" / "02.png").unlink()  # a pair without its second image
    with pytest.raises(ConfigError, match=r"WGALBS/kyiv: 1 images \(01\.png\); expected exactly 2"):
        run(load_dataset(WXBS, data_root=tmp_path), tmp_path)


# --------------------------------------------------------------------------- HPatches

I_LEVELS = [30, 12, 8, 20, 25]  # images 2..6 of i_fix


def write_hpatches(root: Path) -> None:
    """The release layout: <seq>/1.ppm .. 6.ppm and H_1_2 .. H_1_6, 96x128 (resized 2x to height 192)."""
    for k in range(1, 7):
        for seq, level in (("i_fix", 40 if k == 1 else I_LEVELS[k - 2]), ("v_fix", 10)):
            path = root / seq / f"{k}.ppm"
            path.parent.mkdir(parents=True, exist_ok=True)
            assert cv2.imwrite(str(path), np.full((96, 128, 3), level, np.uint8))
        if k > 1:
            (root / "i_fix" / f"H_1_{k}").write_text("1 0 0\n0 1 0\n0 0 1\n")
            # x shifted by 0.5 (k - 1) native px = k - 1 px at the used scale.
            (root / "v_fix" / f"H_1_{k}").write_text(f"1 0 {0.5 * (k - 1)}\n0 1 0\n0 0 1\n")
    (root / "i_fix" / "attribs.txt").write_text("light\n")
    (root / "not_a_sequence").mkdir()


def test_hpatches_template_pairs_and_homography_ground_truth(tmp_path):
    write_hpatches(tmp_path / "data")
    ds = load_dataset(HPATCHES, data_root=tmp_path / "data")
    df, summary = run(ds, tmp_path)
    assert len(df) == 2 * 5
    assert df["pair_id"].tolist() == [f"{s}/1-{k}" for s in ("i_fix", "v_fix") for k in range(2, 7)]
    assert set(zip(df["sequence"], df["conditions"])) == {("i_fix", "illumination"), ("v_fix", "viewpoint")}
    assert (df["height"] == 192).all() and (df["width"] == 256).all()
    i = df[df["sequence"] == "i_fix"]
    assert i["inliers"].tolist() == I_LEVELS
    np.testing.assert_allclose(i["gt_error_px"], 0.0, atol=1e-4)
    np.testing.assert_allclose(i["gt_consistent"], 1.0)
    v = df[df["sequence"] == "v_fix"]
    np.testing.assert_allclose(v["gt_error_px"], [1, 2, 3, 4, 5], atol=1e-4)
    np.testing.assert_allclose(v["gt_consistent"], [1, 1, 1, 0, 0])  # within 3 px
    assert summary_row(summary, "i_fix", "illumination")["mean"] == pytest.approx(np.mean(I_LEVELS))
    assert summary_row(summary, "v_fix", "viewpoint")["n"] == 5
    assert ds.describe()["sequences"] == ["i_fix", "v_fix"]


def test_hpatches_bad_input(tmp_path):
    with pytest.raises(ConfigError, match=r"nowhere: folder not found; expected the HPatches folder holding i_\*/v_\* sequences"):
        run(load_dataset(HPATCHES, data_root=tmp_path / "nowhere"), tmp_path)
    write_hpatches(tmp_path)
    (tmp_path / "v_fix" / "4.ppm").unlink()
    with pytest.raises(ConfigError, match=r"v_fix/4\.ppm: image file not found; expected image 4 of sequence v_fix as 4\.ppm or 4\.png"):
        run(load_dataset(HPATCHES, data_root=tmp_path), tmp_path)
    shutil.rmtree(tmp_path / "v_fix")
    (tmp_path / "i_fix" / "H_1_3").write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ConfigError, match=r"i_fix/H_1_3: 6 numbers; expected 9 \(a 3x3 homography"):
        run(load_dataset(HPATCHES, data_root=tmp_path), tmp_path)
    (tmp_path / "i_fix" / "H_1_3").unlink()
    with pytest.raises(ConfigError, match=r"i_fix/H_1_3: file not found; expected a 3x3 homography"):
        run(load_dataset(HPATCHES, data_root=tmp_path), tmp_path)
    spec = respec(HPATCHES, tmp_path, '# sequences = ["i_pool", "v_dogman"]', 'sequences = ["i_fix", "v_gone"]')
    with pytest.raises(ConfigError, match=r"v_gone: folder not found; expected an HPatches sequence"):
        run(load_dataset(spec, data_root=tmp_path), tmp_path)


def _hand_gt(ds, pair_id: str, seq: str, k: int) -> tuple[int, float, float]:
    """Match one shipped pair outside the harness's evaluation code and score the inliers
    against H_1_k rescaled by hand: (inliers, fraction within 3 px, mean error px)."""
    import bench
    from bench.transform_base import from_uint8_rgb, to_uint8

    img1 = ds.load_image(SAMPLE / seq / "1.png")
    img2 = ds.load_image(SAMPLE / seq / f"{k}.png")
    raw1 = cv2.imread(str(SAMPLE / seq / "1.png"))
    raw2 = cv2.imread(str(SAMPLE / seq / f"{k}.png"))
    g1, g2 = bench.transform("gray")(from_uint8_rgb(img1), from_uint8_rgb(img2))
    res = bench.matcher("orb", seed=0).match(to_uint8(g1)[0], to_uint8(g2)[0])
    p1, p2 = res.inlier_points()
    H = np.loadtxt(SAMPLE / seq / f"H_1_{k}")
    sx1, sy1 = img1.shape[1] / raw1.shape[1], img1.shape[0] / raw1.shape[0]
    sx2, sy2 = img2.shape[1] / raw2.shape[1], img2.shape[0] / raw2.shape[0]
    err = []
    for (x1, y1), (x2, y2) in zip(p1.tolist(), p2.tolist()):
        u, v, w = H @ [x1 / sx1, y1 / sy1, 1.0]  # back to native image-1 pixels, through H
        err.append(math.hypot(u / w * sx2 - x2, v / w * sy2 - y2))
    err = np.array(err)
    if not len(err):
        return 0, float("nan"), float("nan")
    return len(err), float((err <= 3.0).mean()), float(err.mean())


def test_hpatches_shipped_sample_cli_and_ground_truth_metrics(tmp_path):
    # The documented command, through the CLI, on the shipped sequences.
    cmd = [sys.executable, "-m", "bench", "run", "--matcher", "orb", "--transform", "gray",
           "--dataset", str(HPATCHES), "--data-root", str(SAMPLE), "--workers", "0", "--out", str(tmp_path / "cli")]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run_dir,) = (tmp_path / "cli").iterdir()
    assert run_dir.name.startswith("hpatches-orb-gray-")
    cli = pd.read_csv(run_dir / "pairs.csv")
    assert cli["pair_id"].tolist() == [f"{s}/1-{k}" for s in ("i_pool", "v_dogman") for k in range(2, 7)]
    assert "Table I" in proc.stdout and "i_pool / illumination" in proc.stdout
    # The hand-written pairs spec of the same files gives the same pairs and the same numbers.
    ref, _ = run("hpatches-pairs", tmp_path, matcher="orb")
    cols = ["inliers", "matches", "gt_consistent", "gt_error_px", "gt_median_error_px"]
    pd.testing.assert_frame_equal(cli[["pair_id"] + cols].reset_index(drop=True),
                                  ref[["pair_id"] + cols].reset_index(drop=True), check_dtype=False)
    # Ground-truth columns against an independent computation on the same images.
    ds = load_dataset(HPATCHES, data_root=SAMPLE)
    got = cli.set_index("pair_id")
    for seq in ("i_pool", "v_dogman"):
        for k in range(2, 7):
            n, frac, mean_err = _hand_gt(ds, f"{seq}/1-{k}", seq, k)
            row = got.loc[f"{seq}/1-{k}"]
            assert row["inliers"] == n
            if n:
                assert row["gt_consistent"] == pytest.approx(frac, abs=1e-9)
                assert row["gt_error_px"] == pytest.approx(mean_err, rel=1e-4, abs=1e-4)
    # Positive control: v_dogman's mild viewpoint pair is mostly consistent with its real H.
    assert got.loc["v_dogman/1-2", "gt_consistent"] > 0.5
    assert got.loc["v_dogman/1-2", "gt_median_error_px"] < 3.0


class TestStaticCamera:
    """kind static-camera: every frame of a fixed camera's folder vs a reference frame."""

    @staticmethod
    def write(root, cams=(("cam1", 4), ("cam2", 3))):
        for cam, n in cams:
            for k in range(n):
                write_level(root / cam / f"{k:04d}.jpg", 20 + k)

    def spec(self, tmp_path, **fields):
        text = (SPEC_DIR / "static-camera-example.toml").read_text()
        for key, value in fields.items():
            text = re.sub(rf"^{key} = .*$", f"{key} = {value}", text, flags=re.MULTILINE)
        p = tmp_path / "s.toml"
        p.write_text(text)
        return p

    def test_every_frame_against_the_first(self, tmp_path):
        self.write(tmp_path / "data")
        ds = load_dataset(self.spec(tmp_path), data_root=tmp_path / "data")
        df, _ = run(ds, tmp_path)
        assert sorted(df["pair_id"]) == ["cam1/0001", "cam1/0002", "cam1/0003", "cam2/0001", "cam2/0002"]
        assert set(df["image1"]) == {"cam1/0000.jpg", "cam2/0000.jpg"}
        cam1 = df[df["sequence"] == "cam1"].sort_values("pair_id")
        assert cam1["inliers"].tolist() == [21, 22, 23]  # the query frames' levels
        # Identity ground truth: the fixture matcher's inliers sit at the same pixels.
        assert (df["gt_consistent"] == 1.0).all()

    def test_reference_by_name_index_and_step(self, tmp_path):
        self.write(tmp_path / "data", cams=(("cam1", 6),))
        ids = lambda **kw: [p.pair_id for p in load_dataset(self.spec(tmp_path, **kw), tmp_path / "data").pairs()]
        assert ids(reference='"0002.jpg"') == ["cam1/0000", "cam1/0001", "cam1/0003", "cam1/0004", "cam1/0005"]
        assert ids(reference="5", frame_step="2") == ["cam1/0000", "cam1/0002", "cam1/0004"]
        with pytest.raises(ConfigError, match=r"cam1/0009\.jpg: image file not found; expected the reference frame"):
            ids(reference='"0009.jpg"')
        with pytest.raises(ConfigError, match=r"reference = 7 but the folder has 6 frames"):
            ids(reference="7")

    def test_a_folder_with_one_frame(self, tmp_path):
        self.write(tmp_path / "data", cams=(("cam1", 3), ("empty", 1)))
        with pytest.raises(ConfigError, match=r"empty: 1 images matching '\*'; expected a reference frame and at least one other"):
            load_dataset(self.spec(tmp_path), tmp_path / "data").pairs()


class TestDanglingSymlinkFrames:
    """A frame that is a link to a missing file is named, not left out (which would shift the pairing)."""

    def test_static_camera_frame(self, tmp_path):
        TestStaticCamera.write(tmp_path / "data", cams=(("cam1", 4),))
        link = tmp_path / "data" / "cam1" / "0002b.jpg"
        link.symlink_to(tmp_path / "gone" / "0002b.jpg")
        spec = TestStaticCamera().spec(tmp_path)
        with pytest.raises(ConfigError, match=rf"^{re.escape(str(link))}: a symbolic link to .*gone/0002b\.jpg, which "
                                              r"does not exist; fix the link or remove it$"):
            load_dataset(spec, tmp_path / "data").pairs()

    def test_folder_pairs_image(self, tmp_path):
        write_wxbs(tmp_path / "data")
        link = tmp_path / "data" / "WGABS" / "kremlin" / "03.png"
        link.symlink_to(tmp_path / "elsewhere.png")
        with pytest.raises(ConfigError, match=r"kremlin/03\.png: a symbolic link to .*elsewhere\.png, which does not "
                                              "exist"):
            run(load_dataset(WXBS, data_root=tmp_path / "data"), tmp_path)
