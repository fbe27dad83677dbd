"""``bench plot``: figures from run folders alone, fixed colours per transform."""

from pathlib import Path

import numpy as np
import pandas as pd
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
def runs(tmp_path_factory, bench_cache):
    root = tmp_path_factory.mktemp("plot")
    spec = write_routes(root / "data")
    # A module fixture runs before the per-test cache isolation (conftest): without this, its
    # runs would write their image digests into ~/.cache/matchbench.
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("BENCH_CACHE", str(bench_cache))
        return [bench.run("orb", t, str(spec), workers=0, out=root / "results", progress=False,
                          verbose=False).attrs["run_dir"] for t in ("gray", "clahe")]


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


# ----------------------------------------------------------------------------- match pictures, summary, floor


def _fake_run(tmp_path, transform: str, inliers: list[float], conditions: list[str], kind: str = "routes",
              sequences: list[str] | None = None, qx: list[float] | None = None):
    """A run folder's :class:`RunInfo` made up in memory: pairs p0, p1, ... of ``conditions``."""
    from bench.plot import RunInfo

    n = len(inliers)
    pairs = pd.DataFrame({"pair_id": [f"p{i}" for i in range(n)], "sequence": sequences or ["s"] * n,
                          "conditions": conditions, "map_index": 0, "query_index": list(range(n)),
                          "qx": qx if qx is not None else [np.nan] * n, "qy": 0.0 if qx is not None else np.nan,
                          "qz": 0.0 if qx is not None else np.nan, "inliers": inliers, "matches": inliers})
    config = {"dataset": {"name": "ds", "kind": kind}, "matcher": {"name": "orb"},
              "transform": {"name": transform, "conf": {"clip_limit": 2.0} if transform == "clahe" else {}}, "seed": 0}
    return RunInfo(tmp_path / f"ds-orb-{transform}-0000", config, pairs, transform)


def _csv(run_dir) -> pd.DataFrame:
    from bench.report import read_pairs_csv

    return read_pairs_csv(Path(run_dir) / "pairs.csv")


class TestMatchPicture:
    def test_recomputed_inliers_are_the_runs(self, runs):
        from bench.plot import load_runs, recompute_matches

        for run in load_runs(runs):
            ids = [str(p) for p in run.pairs["pair_id"].iloc[[0, -1]]]  # a day-day and a day-dusk pair
            lines: list[str] = []
            got = recompute_matches(run, ids, log=lines.append)
            table = _csv(run.run_dir).set_index("pair_id")
            assert [m.inliers for m in got] == [int(table.loc[p, "inliers"]) for p in ids], run.label
            assert [m.result.num_matches for m in got] == [int(table.loc[p, "matches"]) for p in ids]
            assert lines == []  # nothing differs, so no warning
            # the images the matcher saw: the run's resize and its transform
            assert got[0].gray1.shape == (int(table.loc[ids[0], "height"]), int(table.loc[ids[0], "width"]))

    def test_a_count_that_differs_is_a_warning(self, runs):
        from bench.plot import load_runs, recompute_matches

        run = load_runs(runs[:1])[0]
        pid = str(run.pairs["pair_id"].iloc[0])
        run.pairs.loc[0, "inliers"] = run.pairs.loc[0, "inliers"] + 7  # as if the run had counted otherwise
        lines: list[str] = []
        recompute_matches(run, [pid], log=lines.append)
        assert len(lines) == 1 and "warning" in lines[0] and pid in lines[0] and "inliers" in lines[0]

    def test_two_images_side_by_side_a_row_per_run(self, runs, tmp_path, drawn):
        from matplotlib.collections import LineCollection

        from bench.plot import draw

        pid = "r1/day-dusk/000003"
        written = draw(runs, tmp_path, kinds=("matches",), pairs=[pid])
        assert [p.name for p in written] == ["matches-tiny-r1_day-dusk_000003.png"]
        fig = drawn["matches-tiny-r1_day-dusk_000003"]
        assert len(fig.axes) == 2  # gray and clahe
        for ax, run_dir in zip(fig.axes, runs):
            row = _csv(run_dir).set_index("pair_id").loc[pid]
            h, w = int(row["height"]), int(row["width"])
            assert ax.images[0].get_array().shape == (h, 2 * w)  # map | query: the sum of the two widths
            lines = {tuple(c.get_colors()[0][:3].round(3)): len(c.get_segments()) for c in ax.collections
                     if isinstance(c, LineCollection)}
            green, red = (tuple((_rgb(plot_colour) / 255).round(3)) for plot_colour in ("#009E73", "#D55E00"))
            assert lines.get(green, 0) == row["inliers"] and lines.get(red, 0) == row["matches"] - row["inliers"]
            assert f"{int(row['inliers'])} inliers of {int(row['matches'])} matches" in ax.get_title(loc="left")

    def test_a_run_made_in_another_checkout_is_matched_with_the_spec_of_its_name(self, tmp_path):
        """A run folder whose config.toml names a spec path that is gone (made in another
        checkout, then moved): the built-in spec of the recorded dataset name is used, and
        the counts are the run's."""
        from bench.config import dump_toml, load_toml
        from bench.plot import load_runs, recompute_matches

        run_dir = Path(bench.run("orb", "gray", "hpatches-pairs", workers=0, out=tmp_path / "results", limit=2,
                                 progress=False, verbose=False).attrs["run_dir"])
        config = load_toml(run_dir / "config.toml")
        assert config["dataset"]["name"] == "hpatches-pairs"
        config["dataset"]["spec"] = str(tmp_path / "gone-checkout" / "datasets_spec" / "hpatches-pairs.toml")
        (run_dir / "config.toml").write_text(dump_toml(config))
        run = load_runs([run_dir])[0]
        pid = str(run.pairs["pair_id"].iloc[0])
        lines: list[str] = []
        (m,) = recompute_matches(run, [pid], log=lines.append)
        assert m.inliers == int(_csv(run_dir).set_index("pair_id").loc[pid, "inliers"]) > 0 and lines == []

    def test_verified_inliers_against_the_ground_truth(self, tmp_path):
        from bench.plot import load_runs, recompute_matches
        from tests.test_portable_runs import write_pairs_dataset

        spec = write_pairs_dataset(tmp_path / "data")
        # image k is the crop 8k px along of one texture: x2 = x1 - 8 from image 0 to image 1
        (spec.parent / "H.txt").write_text("1 0 -8\n0 1 0\n0 0 1\n")
        spec.write_text(spec.read_text().replace('image2 = "1.png"\n', 'image2 = "1.png"\ngt = "homography"\n'
                                                 'gt_file = "H.txt"\n', 1))
        run_dir = bench.run("orb", "gray", str(spec), workers=0, out=tmp_path / "results", progress=False,
                            verbose=False).attrs["run_dir"]
        run = load_runs([run_dir])[0]
        table = _csv(run_dir)
        (m,) = recompute_matches(run, [str(table["pair_id"].iloc[0])])
        assert m.inliers == table["inliers"].iloc[0] > 0
        assert m.num_verified == table["verified_inliers"].iloc[0] > 0 and m.gt_threshold == 3.0

    def test_default_pairs_a_same_condition_one_and_the_fewest(self, tmp_path):
        from bench.plot import default_match_pairs

        conds = ["day-day", "day-day", "day-day", "day-night", "day-night", "distractor"]
        a = _fake_run(tmp_path, "gray", [50, 10, 30, 4, 2, 0], conds)
        b = _fake_run(tmp_path, "clahe", [50, 10, 30, 2, 2, 0], conds)
        # median same-condition pair: p2 (30); fewest: p4 (2), the distractor p5 never
        assert default_match_pairs([a, b]) == ["p2", "p4"]
        no_same = _fake_run(tmp_path, "gray", [5, 9, 3], ["lit-dark", "viewpoint", "lit-dark"])
        assert default_match_pairs([no_same]) == ["p1", "p2"]  # the most inliers stands in

    def test_cli(self, runs, tmp_path, capsys):
        out = tmp_path / "f"
        assert main(["plot", runs[0], "--pair", "r1/day-day/000002", "--out", str(out), "--quiet"]) == 0
        printed = capsys.readouterr().out.split()
        assert sorted(Path(p).name for p in printed) == ["matches-tiny-r1_day-day_000002.pdf",
                                                         "matches-tiny-r1_day-day_000002.png"]
        png = Image.open(out / "matches-tiny-r1_day-day_000002.png")
        assert png.width > 2 * png.height  # two 128-px-wide images side by side, 96 px high
        assert main(["plot", runs[0], "--pair", "no/such/pair", "--out", str(out)]) == 2
        assert "no such pair" in capsys.readouterr().err
        assert main(["plot", runs[0], "--pair", "r1/day-day/000002", "--figure", "box", "--out", str(out)]) == 2
        assert "--figure matches" in capsys.readouterr().err


class TestSummary:
    def test_ratio_of_means_known_answer(self):
        from bench.plot import ratio_of_means

        ratio, low, high = ratio_of_means([20, 20], [10, 20])
        # (20 + 20) / (10 + 20); resamples: both pairs 0 -> 40/20, both 1 -> 40/40, one each -> 40/30
        assert ratio == pytest.approx(4 / 3) and (low, high) == (1.0, 2.0)
        assert all(np.isnan(ratio_of_means([3, 4], [0, 0])))

    def test_values_and_bars(self, tmp_path, drawn):
        from bench.plot import summary_figures, summary_values

        conds = ["day-dusk", "day-dusk", "day-night", "day-night", "day-day"]
        gray = _fake_run(tmp_path, "gray", [10, 20, 0, 5, 100], conds)
        clahe = _fake_run(tmp_path, "clahe", [20, 20, 5, 5, 1], conds)
        values = summary_values([gray, clahe]).set_index("rows")
        assert values.loc["cross", "ratio"] == pytest.approx(40 / 30)
        assert values.loc["night", "ratio"] == pytest.approx(10 / 5)
        assert values.loc["cross", "pairs"] == values.loc["night", "pairs"] == 2  # day-day left out
        written = summary_figures([gray, clahe], tmp_path)
        fig = drawn["summary-ds"]
        heights = [sorted(round(p.get_height(), 6) for p in ax.patches) for ax in fig.axes[:2]]
        assert heights == [[round(40 / 30, 6)], [2.0]]  # one clahe bar per panel; Gray is the line at 1
        assert [ax.get_title(loc="left") for ax in fig.axes] == ["cross-condition rows: inliers / Gray's",
                                                                 "night rows: inliers / Gray's"]
        caption = (tmp_path / "summary-ds.caption.md").read_text()
        assert tmp_path / "summary-ds.caption.md" in written
        for text in ("ds-orb-gray-0000", "ds-orb-clahe-0000", "clahe (clip_limit=2.0)", "ratio of means",
                     "bootstrap", "day-dusk", "day-night", "1.333"):
            assert text in caption, text

    def test_dead_reckoning_at_night(self, tmp_path, drawn):
        from bench.plot import night_dead_reckoning, summary_figures

        conds = ["day-night"] * 4
        gray = _fake_run(tmp_path, "gray", [30, 5, 5, 30], conds, qx=[0.0, 1.0, 2.0, 3.0])
        clahe = _fake_run(tmp_path, "clahe", [30, 30, 5, 30], conds, qx=[0.0, 1.0, 2.0, 3.0])
        dr = night_dead_reckoning([gray, clahe]).set_index(["transform", "threshold"])["max_dr_m"]
        assert dr[("gray", 10)] == 2.0 and dr[("clahe", 10)] == 1.0  # from the last frame that localised
        summary_figures([gray, clahe], tmp_path)
        panel = drawn["summary-ds"].axes[-1]
        assert panel.get_title(loc="left") == "night: max dead reckoning"
        assert sorted({round(p.get_height(), 6) for p in panel.patches}) == [1.0, 2.0]


class TestChanceFloor:
    def test_pair_bars_draw_the_tables_floor(self, tmp_path, drawn):
        from bench.plot import pair_bars
        from bench.report import CHANCE_INLIERS

        assert CHANCE_INLIERS == 15
        runs_ = [_fake_run(tmp_path, t, v, ["day-night"] * 2, kind="pairs", sequences=["a", "b"])
                 for t, v in (("gray", [12, 30]), ("clahe", [20, 10]))]
        pair_bars(runs_, tmp_path)
        ax = drawn["pairs-ds-orb"].axes[0]
        dashed = [ln for ln in ax.lines if ln.get_linestyle() != "-"]
        assert [list(ln.get_xdata()) for ln in dashed] == [[15, 15]]
        assert "inlier floor: 15" in [t.get_text() for t in ax.texts]

    def test_pair_bars_legend_means_per_sequence(self, tmp_path, drawn):
        from bench.plot import pair_bars

        seqs, conds = ["i_a", "i_a", "v_b", "v_b"], ["lit-dark", "lit-dark", "viewpoint", "viewpoint"]
        runs_ = [_fake_run(tmp_path, "gray", [10, 20, 30, 50], conds, kind="pairs", sequences=seqs)]
        pair_bars(runs_, tmp_path)
        legend = [t.get_text() for t in drawn["pairs-ds-orb"].legends[0].get_texts()]
        assert legend == ["gray: mean i_a 15.0, v_b 40.0"]  # not one mean of 27.5 over both kinds of pair
