"""``bench plot``: figures from run folders alone, fixed colours per transform."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import bench
from bench.cli import main
from bench.plot import COLUMN_IN, PAGE_IN, TRANSFORM_COLOURS, _stretches, draw, transform_colour
from tests.test_run import write_routes


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[i:i + 2], 16) for i in (1, 3, 5)])


def _has_colour(png: Path, hex_colour: str, min_pixels: int = 20) -> bool:
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    return int((np.abs(img - _rgb(hex_colour)).sum(axis=2) <= 6).sum()) >= min_pixels


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("plot")
    spec = write_routes(root / "data")
    return [bench.run("orb", t, str(spec), workers=0, out=root / "results", progress=False, verbose=False).attrs["run_dir"]
            for t in ("gray", "clahe")]


class TestColours:
    def test_fixed_and_distinct(self):
        assert len(set(TRANSFORM_COLOURS.values())) == len(TRANSFORM_COLOURS)
        assert transform_colour("mlp-e") == TRANSFORM_COLOURS["mlp-e"]
        # by registry name, whatever the column label says (trainer, preset, seed, number);
        # trained through the direct objective, its own colour
        assert transform_colour("mlp-e", "proxy") == transform_colour("mlp-e") == TRANSFORM_COLOURS["mlp-e"]
        assert transform_colour("sumlog-e", "direct") == transform_colour("sumlog-e", "direct")
        assert transform_colour("sumlog-e", "direct") != TRANSFORM_COLOURS["sumlog-e"]

    def test_unknown_names_get_a_stable_colour(self):
        assert transform_colour("my-transform") == transform_colour("my-transform")
        assert transform_colour("my-transform") not in TRANSFORM_COLOURS.values()


class TestStretches:
    def test_known_answer(self):
        assert _stretches(np.array([True, False, False, True, False])) == [(1, 3), (4, 5)]

    def test_none_and_all(self):
        assert _stretches(np.ones(3, bool)) == [] and _stretches(np.zeros(3, bool)) == [(0, 3)]
        assert _stretches(np.zeros(0, bool)) == []


class TestFigures:
    def test_every_figure_from_run_folders(self, runs, tmp_path):
        written = draw(runs, tmp_path)
        names = {p.name for p in written}
        assert {"box-tiny-orb.png", "box-tiny-orb.pdf", "route-tiny-orb-r1.png", "route-tiny-orb-r1.pdf",
                "outputs-tiny.png", "outputs-tiny.pdf"} <= names
        for p in written:
            assert p.stat().st_size > 1000
        box = tmp_path / "box-tiny-orb.png"
        # 2 condition pairs x 2 transforms: one paper column wide at 200 dpi
        assert abs(Image.open(box).width - COLUMN_IN * 200) < 0.1 * COLUMN_IN * 200
        assert Image.open(tmp_path / "route-tiny-orb-r1.png").width <= PAGE_IN * 200 * 1.05
        for name in ("box-tiny-orb.png", "route-tiny-orb-r1.png"):  # both transforms in their own colours
            assert _has_colour(tmp_path / name, TRANSFORM_COLOURS["gray"]), name
            assert _has_colour(tmp_path / name, TRANSFORM_COLOURS["clahe"]), name
        # outputs: RGB row + one row per transform, map and query of two sample pairs
        out = Image.open(tmp_path / "outputs-tiny.png")
        assert out.width > out.height

    def test_cli_one_figure(self, runs, tmp_path, capsys):
        assert main(["plot", *runs, "--figure", "box", "--out", str(tmp_path / "f")]) == 0
        printed = capsys.readouterr().out.split()
        assert sorted(Path(p).name for p in printed) == ["box-tiny-orb.pdf", "box-tiny-orb.png"]

    def test_not_a_run_folder(self, tmp_path, capsys):
        assert main(["plot", str(tmp_path), "--out", str(tmp_path / "f")]) == 2
        assert "no pairs.csv" in capsys.readouterr().err
