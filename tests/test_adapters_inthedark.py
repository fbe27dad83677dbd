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
    # T_curr_prev, the edge from each vertex back to the one before it.
    rows = [row((run, v, run, v - 1), np.linalg.inv(pose(run, v)) @ pose(run, v - 1)) for v in range(1, V)]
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
    with pytest.raises(ConfigError, match=r"run_000058: folder not found; expected run 58: images/left/ and transforms/"):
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
