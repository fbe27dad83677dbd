"""UTIAS In The Dark adapter on a fixture in the layout the paper's code reads."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from bench.adapters.inthedark import TEST_RUNS
from bench.config import ConfigError
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR, run, summary_row, write_level

V = 6  # vertices per run
SPEC = SPEC_DIR / "inthedark.toml"


def pose(run: int, v: int) -> np.ndarray:
    """T_first_vertex_v: repeat runs step (1.5, 0.2, 0) m per vertex, the map run 1 m, with a yaw."""
    a = 0.1 * v
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = (v, 0, 0) if run == 0 else (1.5 * v, 0.2 * v, 0)
    return T


def row(ids, T) -> str:
    return ",".join(str(i) for i in ids) + "," + ",".join(f"{x:.12g}" for x in T.ravel())


def write_run(root: Path, run: int, levels, links=None) -> None:
    d = root / f"run_{run:06d}"
    for v in range(V):
        write_level(d / "images" / "left" / f"{v:06d}.png", levels[v])
    (d / "images" / "timestamps.txt").write_text("".join(f"{v},{1435000000.0 + v * 0.5}\n" for v in range(V)))
    (d / "transforms").mkdir(parents=True, exist_ok=True)
    # Rows (v, v-1) hold T_second_first = T_{v-1}_v, the robochunk order of the ids.
    rows = [row((run, v, run, v - 1), np.linalg.inv(pose(run, v - 1)) @ pose(run, v)) for v in range(1, V)]
    (d / "transforms" / "transforms_temporal.txt").write_text("\n".join(rows) + "\n")
    if links is not None:
        (d / "transforms" / "transforms_spatial.txt").write_text(
            "\n".join(row((mr, mv, run, v), np.eye(4)) for v, (mr, mv) in links.items()) + "\n")


def full_links():
    return {v: (0, min(v + 1, V - 1)) for v in range(V)}  # repeat vertex v -> map vertex v+1


# Run 41 (night): vertex 2 has no spatial link and vertex 4 links to run 27, not the map.
LEVELS_41 = [30, 8, 30, 8, 30, 30]


def write_fixture(root: Path) -> None:
    write_run(root, 0, [40] * V)
    for r in TEST_RUNS:
        rid = int(r)
        if rid == 41:
            links = {v: m for v, m in full_links().items() if v != 2}
            links[4] = (27, 4)
            write_run(root, rid, LEVELS_41, links)
        else:
            write_run(root, rid, [40] * V, full_links())


STEP = float(np.hypot(1.5, 0.2))


def test_template_pairs_and_dead_reckoning(tmp_path, capsys):
    write_fixture(tmp_path)
    ds = load_dataset(SPEC, data_root=tmp_path)
    df, summary = run(ds, tmp_path)
    assert len(df) == 6 * V + 4
    assert ds.unmatched_frames == 2 and ds.unmatched == {**{f"{r}/map-repeat": 0 for r in TEST_RUNS if r != "0041"}, "0041/map-repeat": 2}
    assert "0041/map-repeat: 2 of 6 query frames have no correspondence" in capsys.readouterr().err
    night = df[df["sequence"].astype(str) == "0041"].sort_values("query_index")
    assert night["query_index"].tolist() == [0, 1, 3, 5]
    assert night["map_index"].tolist() == [1, 2, 4, 5]  # the spatial links, not the indices
    assert Path(night.iloc[2]["pair_id"]).name == "000003"
    np.testing.assert_allclose(night[["qx", "qy"]].to_numpy(), [[1.5 * v, 0.2 * v] for v in (0, 1, 3, 5)], atol=1e-9)
    # >= 10: vertices 1 and 3 fail (2 and 4 are not evaluated) -> vertex 0 to vertex 3.
    r41 = summary_row(summary, "0041", "map-repeat")
    assert r41["max_dr_10"] == pytest.approx(3 * STEP) and r41["length_m"] == pytest.approx(5 * STEP)
    assert summary_row(summary, "0006", "map-repeat")["max_dr_30"] == 0
    pairs_dir = Path(df.attrs["run_dir"])
    assert "unmatched_frames = 2" in (pairs_dir / "config.toml").read_text()


def test_train_split_is_the_other_runs(tmp_path):
    write_fixture(tmp_path)
    write_run(tmp_path, 3, [40] * V, full_links())
    ds = load_dataset(SPEC, data_root=tmp_path)
    assert ds.routes("train") == ["0003"]


def test_missing_run_folder(tmp_path):
    write_fixture(tmp_path)
    shutil.rmtree(tmp_path / "run_000058")
    with pytest.raises(ConfigError, match=r"run_000058: folder not found; expected run 58: images/left/ and its transforms \(transforms_spatial.txt\)"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)


def test_short_temporal_file(tmp_path):
    write_fixture(tmp_path)
    p = tmp_path / "run_000071" / "transforms" / "transforms_temporal.txt"
    p.write_text("\n".join(p.read_text().splitlines()[:-1]) + "\n")
    with pytest.raises(ConfigError, match=r"run_000071/transforms/transforms_temporal\.txt: temporal links cover 5 vertices but .* holds 6 images"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)
    p.write_text(p.read_text() + "71,5,71,4,1,0,0\n")
    with pytest.raises(ConfigError, match=r"transforms_temporal\.txt:5: expected 20 comma-separated fields"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)


def test_vertex_without_image(tmp_path, capsys):
    write_fixture(tmp_path)
    (tmp_path / "run_000083" / "images" / "left" / "000004.png").unlink()
    with pytest.raises(ConfigError, match=r"run_000083/images/left/000004\.png: image file not found; expected the image of vertex 4 of run 83"):
        run(load_dataset(SPEC, data_root=tmp_path), tmp_path)
    # Opting in to skipping: the vertex leaves the traversal and is reported.
    spec = tmp_path / "skip.toml"
    spec.write_text(SPEC.read_text().replace('missing_images = "error"', 'missing_images = "skip"'))
    df, _ = run(load_dataset(spec, data_root=tmp_path), tmp_path)
    assert len(df) == 6 * V + 4 - 1
    assert "run 83: 1 of 6 vertices have no image" in capsys.readouterr().err


# ----------------------------------------------------------------- official VT&R layout

OFFSET = np.eye(4)
OFFSET[:3, 3] = (0.0, 0.5, 0.0)  # T_map_repeat: the repeat camera 0.5 m along the map vertex's y
T0_NS = 1_435_000_000_000_000_000


def write_vtr(root: Path, runs=(6, 41)) -> None:
    """Teach run 0 and repeat ``runs`` in the official layout; some rows list their ids
    the other way round (temporal k+1 before k, spatial teach before repeat)."""
    d = root / "run_000000"
    for v in range(V):
        write_level(d / "images" / "left" / f"{v:06d}.png", 40)
    rows = [row((0, k, 0, k + 1), np.linalg.inv(pose(0, k + 1)) @ pose(0, k)) for k in range(V - 1)]
    rows[2] = row((0, 3, 0, 2), np.linalg.inv(pose(0, 2)) @ pose(0, 3))  # same edge, ids the other way
    (d / "transforms_temporal.txt").write_text("\n".join(rows) + "\n")
    (d / "timestamps_images.txt").write_text("".join(f"{v},{T0_NS + v * 500_000_000}\n" for v in range(V)))
    for r in runs:
        d = root / f"run_{r:06d}"
        for v in range(V):
            write_level(d / "images" / "left" / f"{v:06d}.png", 30)
        rows = [row((r, v, 0, v), OFFSET) if v % 2 == 0 else row((0, v, r, v), np.linalg.inv(OFFSET)) for v in range(V)]
        (d / "transforms_spatial.txt").write_text("\n".join(rows) + "\n")
        (d / "timestamps_images.txt").write_text("".join(f"{v},{T0_NS + (r * 1000 + v) * 10**9}\n" for v in range(V)))


def vtr_spec(tmp_path: Path, layout: str = "auto") -> Path:
    spec = tmp_path / "itd.toml"
    text = SPEC.read_text().replace('routes = ["0006", "0027", "0041", "0058", "0071", "0083", "0089"]',
                                    'routes = ["0006", "0041"]')
    spec.write_text(text.replace('transforms_layout = "auto"', f'transforms_layout = "{layout}"'))
    return spec


class TestOfficialLayout:
    def test_positions_pairs_and_ground_truth(self, tmp_path):
        write_vtr(tmp_path / "data")
        ds = load_dataset(vtr_spec(tmp_path), data_root=tmp_path / "data")
        assert ds.transforms_layout == "vtr"
        # The teach run goes along +x (a mirrored chain would put it along -x).
        np.testing.assert_allclose(ds.positions("0006", "map"), [pose(0, v)[:3, 3] for v in range(V)], atol=1e-9)
        # A repeat vertex sits 0.5 m along its map vertex's y axis (yawed 0.1 rad a vertex).
        want = [(v - 0.5 * np.sin(0.1 * v), 0.5 * np.cos(0.1 * v), 0.0) for v in range(V)]
        np.testing.assert_allclose(ds.positions("0041", "repeat"), want, atol=1e-9)
        df, summary = run(ds, tmp_path)
        assert len(df) == 2 * V and ds.unmatched_frames == 0
        night = df[df["sequence"] == "0041"].sort_values("query_index")
        assert night["map_index"].tolist() == list(range(V))
        np.testing.assert_allclose(night["gt_offset_m"], 0.5)
        T = np.array([float(x) for x in night.iloc[3]["gt_T_map_query"].split()]).reshape(4, 4)
        np.testing.assert_allclose(T, OFFSET, atol=1e-9)
        first = night.iloc[1]
        assert (first["image1"], first["image2"]) == ("run_000000/images/left/000001.png", "run_000041/images/left/000001.png")
        assert (first["map_frame"], first["query_frame"]) == ("1", "1")
        # Nanosecond stamps read as seconds.
        assert float(first["map_time_s"]) == pytest.approx(T0_NS * 1e-9 + 0.5)
        assert float(first["query_time_s"]) == pytest.approx(T0_NS * 1e-9 + 41001)
        length = np.linalg.norm(np.diff(np.array(want), axis=0), axis=1).sum()
        assert summary_row(summary, "0041", "map-repeat")["length_m"] == pytest.approx(length)

    def test_layout_choice_and_missing_files(self, tmp_path):
        write_vtr(tmp_path / "data")
        ds = load_dataset(vtr_spec(tmp_path, "robochunk"), data_root=tmp_path / "data")
        with pytest.raises(ConfigError, match=r"run_000000/transforms/transforms_temporal\.txt: file not found"):
            ds.pairs()
        (tmp_path / "data" / "run_000006" / "transforms_spatial.txt").unlink()
        with pytest.raises(ConfigError, match=r"run_000006/transforms_spatial\.txt: file not found"):
            load_dataset(vtr_spec(tmp_path), data_root=tmp_path / "data").pairs()

    def test_spatial_rows_to_another_run(self, tmp_path):
        write_vtr(tmp_path / "data", runs=(6, 41))
        p = tmp_path / "data" / "run_000041" / "transforms_spatial.txt"
        p.write_text("\n".join(row((41, v, 27, v), OFFSET) for v in range(V)) + "\n")
        with pytest.raises(ConfigError, match=r"no spatial row links run 41 to map run 0; its rows link runs \[27\]"):
            load_dataset(vtr_spec(tmp_path), data_root=tmp_path / "data").pairs()


class TestChain:
    def test_either_row_order_gives_the_same_poses(self, tmp_path):
        fwd = [row((0, k, 0, k + 1), np.linalg.inv(pose(0, k + 1)) @ pose(0, k)) for k in range(V - 1)]
        back = [row((0, k + 1, 0, k), np.linalg.inv(pose(0, k)) @ pose(0, k + 1)) for k in reversed(range(V - 1))]
        from bench.adapters.inthedark import chain_poses

        for name, rows in (("f", fwd), ("b", back)):
            (tmp_path / name).write_text("\n".join(rows) + "\n")
            ids, T = chain_poses(tmp_path / name, 0)
            assert ids.tolist() == list(range(V))
            np.testing.assert_allclose(T, [pose(0, v) for v in range(V)], atol=1e-9)

    def test_a_gap_names_the_cut_off_vertices(self, tmp_path):
        from bench.adapters.inthedark import chain_poses

        rows = [row((0, k, 0, k + 1), np.eye(4)) for k in range(V - 1) if k != 2]
        (tmp_path / "t").write_text("\n".join(rows) + "\n")
        with pytest.raises(ConfigError, match=r"run 0 vertices 3\.\.5 \(3\) are not linked to vertex 0"):
            chain_poses(tmp_path / "t", 0)
