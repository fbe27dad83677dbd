"""Every pair in pairs.csv can be checked by hand: image paths relative to the dataset
root, the dataset's own frame ids, sequences kept as text."""

import textwrap
from pathlib import Path

import pandas as pd

from bench.cli import main
from bench.datasets import load_dataset
from tests.test_adapters_common import SPEC_DIR, run, write_level
from tests.test_adapters_vkitti import write_vkitti1


def test_vkitti_pairs_csv_names_files_and_frame_numbers(tmp_path):
    write_vkitti1(tmp_path / "data", frames=3)
    ds = load_dataset(SPEC_DIR / "vkitti.toml", data_root=tmp_path / "data")
    df, _ = run(ds, tmp_path, split="test-0006", query_offset=1)
    on_disk = pd.read_csv(Path(df.attrs["run_dir"]) / "pairs.csv", dtype=str)
    row = on_disk[(on_disk["conditions"] == "sunset-morning") & (on_disk["query_index"] == "2")].iloc[0]
    assert row["sequence"] == "0006"
    assert row["image1"] == "vkitti_1.3.1_rgb/0006/sunset/00001.png"  # map frame k - 1
    assert row["image2"] == "vkitti_1.3.1_rgb/0006/morning/00002.png"
    assert (row["map_frame"], row["query_frame"]) == ("1", "2")
    assert (tmp_path / "data" / row["image1"]).is_file()


def test_bench_table_keeps_sequence_names_as_text(tmp_path, capsys):
    for name in ("a.png", "b.png"):
        write_level(tmp_path / "data" / name, 30)
    spec = tmp_path / "p.toml"
    spec.write_text(textwrap.dedent("""
        name = "p"
        kind = "pairs"
        root = "data"
        [[pairs]]
        sequence = "0001"
        conditions = "day-night"
        image1 = "a.png"
        image2 = "b.png"
    """))
    df, _ = run(load_dataset(spec), tmp_path)
    on_disk = pd.read_csv(Path(df.attrs["run_dir"]) / "pairs.csv", dtype=str)
    assert on_disk[["image1", "image2"]].values.tolist() == [["a.png", "b.png"]]
    capsys.readouterr()
    assert main(["table", df.attrs["run_dir"]]) == 0
    out = capsys.readouterr().out
    assert "| 0001 / day-night | 30 (0) |" in out and "over 1 pair per row" in out and "| 1 / day-night" not in out  # row name, then its pairs
