"""Oxford RobotCar adapter on a fixture in the SDK layout (Bayer PNGs, ins.csv)."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from bench.adapters.robotcar import PAPER_TRAVERSALS
from bench.config import ConfigError
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR, run, summary_row

SPEC = SPEC_DIR / "robotcar.toml"
T0 = 1418131262000000  # microseconds
N = 10
HEADER = ("timestamp,ins_status,latitude,longitude,altitude,northing,easting,down,utm_zone,"
          "velocity_north,velocity_east,velocity_down,roll,pitch,yaw")


def write_bayer(path: Path, level: int) -> None:
    """A 1-channel GBRG mosaic (G B / R G) of a flat colour whose gray is ``level``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    m = np.full((24, 32), level, np.uint8)
    assert cv2.imwrite(str(path), m)


def write_traversal(root: Path, date: str, north_offset: float, levels, extra=(), down: float = -110.0) -> None:
    """Images at T0 + (k + 0.5) s; INS at whole seconds, northing 2 m/s (+ offset), so image k
    lies at northing 2k + 1 + offset. ``extra``: (seconds, easting offset, level) frames.
    ``stereo.timestamps`` lists every frame: the first half in chunk 1, the rest in chunk 2."""
    d = root / date
    rows = [HEADER]
    for j in range(N + 4):
        rows.append(f"{T0 + j * 1_000_000},INS_SOLUTION_GOOD,51.76,-1.26,110.0,{5735000.0 + 2.0 * j + north_offset},"
                    f"{620000.0},{down},30U,2,0,0,0,0,0")
    for j, (sec, de, _) in enumerate(extra):
        if sec >= 0:  # a detour off the route: the INS follows it
            rows.append(f"{T0 + int(sec * 1e6)},INS_SOLUTION_GOOD,51.76,-1.26,110.0,{5735000.0 + 2.0 * sec + north_offset},"
                        f"{620000.0 + de},{down},30U,2,0,0,0,0,0")
    stamps = sorted([T0 + k * 1_000_000 + 500_000 for k in range(N)] + [T0 + int(sec * 1e6) for sec, _, _ in extra])
    d.mkdir(parents=True, exist_ok=True)
    (d / "stereo.timestamps").write_text("".join(f"{t} {1 if i < len(stamps) // 2 else 2}\n" for i, t in enumerate(stamps)))
    hdr, body = rows[0], sorted(rows[1:], key=lambda r: int(r.split(",")[0]))
    (d / "gps").mkdir(parents=True, exist_ok=True)
    (d / "gps" / "ins.csv").write_text("\n".join([hdr] + body) + "\n")
    for k in range(N):
        write_bayer(d / "stereo" / "centre" / f"{T0 + k * 1_000_000 + 500_000}.png", levels[k])
    for sec, _, level in extra:
        write_bayer(d / "stereo" / "centre" / f"{T0 + int(sec * 1e6)}.png", level)


NIGHT = [40] * 7 + [40, 5, 5]


def write_fixture(root: Path) -> None:
    write_traversal(root, PAPER_TRAVERSALS["overcast"], 0.0, [40] * N)
    # Night: 0.6 m further along; one frame before the INS starts; one 50 m off the route
    # (its INS rows make the detour).
    write_traversal(root, PAPER_TRAVERSALS["night"], 0.6, NIGHT, extra=[(-1.0, 0, 40), (12.5, 50.0, 40)])
    write_traversal(root, PAPER_TRAVERSALS["sunny"], 0.3, [40] * N)


def test_template_split_nearest_and_dead_reckoning(tmp_path, capsys):
    write_fixture(tmp_path)
    ds = load_dataset(SPEC, data_root=tmp_path)
    df, summary = run(ds, tmp_path)
    # Map frames at northing 1, 3, ..., 19: the route is 18 m long; 70% = 12.6 m keeps
    # frames 0-6 for training, so the test segment holds frames 7-9 of each condition.
    assert len(df) == 6
    night = df[df["conditions"] == "overcast-night"].sort_values("query_index")
    assert night["map_index"].tolist() == [0, 1, 2]  # map frames 7, 8, 9 of the test segment
    assert [Path(p).stem for p in night["pair_id"]] == ["000000", "000001", "000002"]
    np.testing.assert_allclose(night["qy"] - 5735000.0, [15.6, 17.6, 19.6])
    np.testing.assert_allclose(night["qx"], 620000.0)
    assert night["inliers"].tolist() == [40, 5, 5]  # the Bayer PNGs were demosaiced and read
    # Frames 8, 9 fail at >= 10: from frame 7 to frame 9, 4 m.
    assert summary_row(summary, "test", "overcast-night")["max_dr_10"] == pytest.approx(4.0)
    assert summary_row(summary, "test", "overcast-sunny")["max_dr_30"] == 0
    # The detour frame (nearest map frame 9, 50 m away) and the pre-INS frame are counted.
    assert ds.unmatched == {"2014-12-10-18-10-50/outside-ins": 1, "test/overcast-night": 1, "test/overcast-sunny": 0}
    err = capsys.readouterr().err
    assert "1 of 12 images lie outside the INS record" in err and "no map frame within 5.0 m" in err


def test_train_segment(tmp_path):
    write_fixture(tmp_path)

    ds = load_dataset(SPEC, data_root=tmp_path)
    pairs = ds.pairs("train")
    assert len(pairs) == 2 * 7
    assert {p.query_index for p in pairs} == set(range(7))


def test_missing_images_folder(tmp_path):
    write_fixture(tmp_path)
    import shutil

    shutil.rmtree(tmp_path / "2014-12-16-09-14-09" / "stereo")
    with pytest.raises(ConfigError, match=r"2014-12-16-09-14-09/stereo/centre: folder not found; expected the sunny traversal's Bayer images"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)


def test_short_ins_file(tmp_path):
    write_fixture(tmp_path)
    p = tmp_path / "2014-12-09-13-21-02" / "gps" / "ins.csv"
    p.write_text("\n".join(p.read_text().splitlines()[:6]) + "\n")  # header + 5 s of INS
    with pytest.raises(ConfigError, match=r"ins\.csv: INS covers .* but 6 of 10 images .* fall outside; expected INS over the whole traversal"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)
    p.write_text("timestamp,northing\n1,2\n")
    with pytest.raises(ConfigError, match=r"ins\.csv: missing columns \['easting', 'down'\]"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)


def test_template_bayer_pattern_is_gbrg(tmp_path):
    # A flat colour mosaicked as GBRG (row 0: G B, row 1: R G) must come back as that colour.
    write_fixture(tmp_path)
    rgb = (200, 100, 30)
    m = np.empty((24, 32), np.uint8)
    m[0::2, 0::2], m[0::2, 1::2], m[1::2, 0::2], m[1::2, 1::2] = rgb[1], rgb[2], rgb[0], rgb[1]
    path = next((tmp_path / "2014-12-09-13-21-02" / "stereo" / "centre").glob("*.png"))
    assert cv2.imwrite(str(path), m)
    img = load_dataset(SPEC, data_root=tmp_path).load_image(path)
    assert img.shape[0] == 192
    np.testing.assert_allclose(img[96, 128], rgb, atol=2)


def test_stereo_timestamps_count_missing_frames(tmp_path, capsys):
    write_fixture(tmp_path)
    centre = tmp_path / PAPER_TRAVERSALS["sunny"] / "stereo" / "centre"
    for k in (8, 9):  # chunk 2 of sunny not downloaded (in part)
        (centre / f"{T0 + k * 1_000_000 + 500_000}.png").unlink()
    ds = load_dataset(SPEC, data_root=tmp_path)
    df, _ = run(ds, tmp_path)
    assert (df["conditions"] == "overcast-sunny").sum() == 1
    assert ds.unmatched["2014-12-16-09-14-09/missing-images"] == 2
    err = capsys.readouterr().err
    assert "2 of 10 frames of" in err and "(chunks 2: not downloaded?)" in err
    row = df[df["conditions"] == "overcast-sunny"].iloc[0]
    assert row["query_frame"] == str(T0 + 7 * 1_000_000 + 500_000)
    assert row["image2"] == f"2014-12-16-09-14-09/stereo/centre/{row['query_frame']}.png"


def test_pairing_uses_the_ground_plane(tmp_path):
    write_fixture(tmp_path)
    # Sunny's INS altitude 8 m off the map's: 3-D distances would exceed the 5 m gate.
    write_traversal(tmp_path, PAPER_TRAVERSALS["sunny"], 0.3, [40] * N, down=-118.0)
    ds = load_dataset(SPEC, data_root=tmp_path)
    sunny = [p for p in ds.pairs("test") if p.conditions == "overcast-sunny"]
    assert [p.map_index for p in sunny] == [0, 1, 2]
    assert ds.unmatched["test/overcast-sunny"] == 0


def test_train_fraction_bounds_and_split_all(tmp_path):
    write_fixture(tmp_path)
    spec = tmp_path / "rc.toml"
    for bad in ("-0.1", "1.5"):
        spec.write_text(SPEC.read_text().replace("train_fraction = 0.7", f"train_fraction = {bad}"))
        with pytest.raises(ConfigError, match=r"'train_fraction' must be between 0 and 1 .* use --split all"):
            load_dataset(spec, data_root=tmp_path)
    spec.write_text(SPEC.read_text().replace("train_fraction = 0.7", "train_fraction = 0"))
    ds = load_dataset(spec, data_root=tmp_path)
    assert ds.pairs("train") == []  # map frame 0 used to stay in train
    assert len(ds.pairs("test")) == len(ds.pairs("all"))
    whole = load_dataset(SPEC, data_root=tmp_path).pairs("all")
    # Every frame of both query traversals but the pre-INS and the detour frame.
    assert {p.sequence for p in whole} == {"all"} and len(whole) == 2 * N
    assert "all" in load_dataset(SPEC, data_root=tmp_path).split_names()
