"""``bench grid``: experiment files and flags, training first, reuse, resume, report folder."""

import re
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from bench.cli import main
from bench.config import ConfigError
from bench.executor import LocalExecutor
from bench.grid import grid_tables, load_spec, run_grid
from tests.test_run import write_routes

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def routes_spec(tmp_path):
    return write_routes(tmp_path / "data")


class TestSpec:
    def test_file_entries_and_flag_overrides(self, tmp_path):
        f = tmp_path / "exp.toml"
        f.write_text(textwrap.dedent("""
            datasets = ["synth-tiny"]
            seeds = [0, 1]
            limit = 5
            matchers = ["orb", {name = "sift", conf = {max_features = 300}, label = "sift-300"}]
            transforms = ["gray", {name = "sumlog", weights = "w.pt"}]
        """))
        spec = load_spec(f)
        assert [m.label or m.name for m in spec.matchers] == ["orb", "sift-300"]
        assert spec.matchers[1].conf_dict == {"max_features": 300} and spec.transforms[1].weights == "w.pt"
        assert spec.limit == 5 and spec.seeds == [0, 1]
        assert len(spec.cells()) == 2 * 2 * 2
        flags = load_spec(f, {"matchers": ["akaze"], "seeds": [], "limit": None})
        assert [m.name for m in flags.matchers] == ["akaze"] and flags.seeds == [0, 1]  # empty flag keeps the file's
        assert flags.grid_hash != spec.grid_hash

    def test_hash_ignores_order_of_options_and_where_results_go(self, tmp_path):
        a = load_spec(None, {"matchers": [{"name": "orb", "conf": {"a": 1, "b": 2}}], "transforms": ["gray"]})
        b = load_spec(None, {"matchers": [{"name": "orb", "conf": {"b": 2, "a": 1}}], "transforms": ["gray"],
                             "out": str(tmp_path), "data_root": "/elsewhere"})
        assert a.grid_hash == b.grid_hash and b.folder == tmp_path / f"grid-{a.grid_hash}"

    def test_written_experiment_reloads_to_the_same_grid(self, tmp_path):
        spec = load_spec(None, {"matchers": ["orb", {"name": "sift", "conf": {"max_features": 300}}],
                                "transforms": ["gray", {"name": "mlp-e", "weights": "x.pt", "label": "mine"},
                                               {"name": "sumlog-fixed", "conf": {"weights": [2.0, -1.0, -1.0]}}],
                                "seeds": [3], "limit": 4})
        f = tmp_path / "grid.toml"
        f.write_text(spec.to_toml())
        again = load_spec(f)
        assert again.grid_hash == spec.grid_hash and again.cells() == spec.cells()

    def test_a_transform_entry_carries_its_training_recipe(self, tmp_path):
        """A learned column written as docs/results.toml writes it: parsed by the recipe
        parser, its transform_opt the transform's options; it changes the grid's hash, a
        plain entry's identity has no recipe (so existing grid folders keep theirs), and
        grid.toml writes it back."""
        entry = {"name": "sumlog-e", "objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu",
                 "teacher_opt": {"max_features": 1000}, "transform_opt": {"local_contrast": True}, "label": "lc"}
        spec = load_spec(None, {"matchers": ["orb"], "transforms": ["gray", "sumlog-e", entry]})
        plain, learned = spec.transforms[1], spec.transforms[2]
        assert plain.recipe is None and "recipe" not in plain.ident()
        assert learned.label == "lc" and learned.conf_dict == {"local_contrast": True}
        r = learned.recipe
        assert (r.objective, r.teacher, r.preset, r.teacher_opt) == ("direct", "kornia-dense-sift", "cpu",
                                                                      {"max_features": 1000})
        assert learned.ident()["recipe"] == {"objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu",
                                             "teacher_opt": {"max_features": 1000}}
        other = load_spec(None, {"matchers": ["orb"], "transforms": ["gray", "sumlog-e", {**entry, "preset": "quick"}]})
        assert other.grid_hash != spec.grid_hash
        f = tmp_path / "grid.toml"
        f.write_text(spec.to_toml())
        again = load_spec(f)
        assert again.grid_hash == spec.grid_hash and again.transforms[2].recipe == r

    @pytest.mark.parametrize("entry, match", [
        ({"name": "sumlog", "objective": "nope"}, r"transforms\[0\]: field 'objective' is 'nope'"),
        ({"name": "sumlog", "preset": "cpu", "weights": "x.pt"}, r"transforms\[0\]: a training recipe.*weights"),
        ({"name": "sumlog", "preset": "cpu", "conf": {"lr_scale": 2}}, r"transforms\[0\].*transform_opt"),
        ({"name": "gray", "preset": "cpu"}, r"transforms\[0\]: field 'name'"),
    ])
    def test_a_bad_recipe_names_its_entry_and_field(self, entry, match):
        with pytest.raises(ConfigError, match=match):
            load_spec(None, {"matchers": ["orb"], "transforms": [entry]})

    def test_a_results_page_is_refused_with_the_command_that_builds_it(self):
        page = ROOT / "docs" / "results.toml"
        with pytest.raises(ConfigError, match=r"results.toml is a results page: each of its \[\[table\]\] sections "
                                              r"is a grid .* `python -m bench results --config .*results.toml`"):
            load_spec(page)

    def test_documented_example_parses(self):
        spec = load_spec(ROOT / "docs" / "grid-example.toml")
        assert {m.name for m in spec.matchers} >= {"orb", "viso2"} and any(t.name == "mlp-e" for t in spec.transforms)

    @pytest.mark.parametrize("text, match", [
        ("matchers = ['orb']\ntransforms = ['gray']\nsplits = 1", "unknown key.*splits"),
        ("matchers = ['orb']", "at least one matcher and one transform"),
        ("matchers = ['orb', 'orb']\ntransforms = ['gray']", "listed twice"),
        ("matchers = [{conf = {a = 1}}]\ntransforms = ['gray']", "matchers\\[0\\].*'name'"),
        ("matchers = ['orb']\ntransforms = [{name = 'gray', weigths = 'x'}]", "unknown key.*weigths"),
    ])
    def test_bad_files_name_the_problem(self, tmp_path, text, match):
        f = tmp_path / "bad.toml"
        f.write_text(text)
        with pytest.raises(ConfigError, match=match) as exc:
            load_spec(f)
        assert str(f) in str(exc.value)


class TestTables:
    def _runs(self):
        def pairs(rows):
            return pd.DataFrame([{"sequence": s, "conditions": c, "inliers": v, "matches": v, "query_index": i}
                                 for i, (s, c, v) in enumerate(rows)])
        a = pairs([("r", "day-day", 100), ("r", "day-day", 110), ("r", "day-day", 120),
                   ("r", "day-night", 2), ("r", "day-night", 3), ("r", "dusk-dusk", 40)])
        b = pairs([("r", "day-day", 50), ("r", "day-day", 60), ("r", "day-day", 70),
                   ("r", "day-night", 5), ("r", "day-night", 4), ("r", "dusk-dusk", 40)])
        return [("gray", a), ("clahe", b)]

    def test_pairs_std_and_bold_rules(self):
        md = grid_tables(self._runs(), "md")
        rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in md.splitlines()
                if line.startswith("| r /")}
        assert rows["r / day-day"] == ["3", "**110 (8)**", "60 (8)"]  # population std of 100, 110, 120 is 8.2
        assert rows["r / day-night"] == ["2", "2 (0)†", "4 (0)†"]  # below the floor everywhere: chance, no bold
        assert rows["r / dusk-dusk"] == ["1", "40 (0)", "40 (0)"]  # a tie: nothing to mark

    def test_one_column_has_nothing_to_compare(self):
        md = grid_tables(self._runs()[:1], "md")
        assert "**" not in md

    def test_tex(self):
        tex = grid_tables(self._runs(), "tex")
        assert "\\textbf{110 (8)}" in tex and "pairs" in tex and "\\toprule" in tex
        assert "Table I" not in tex and "Table II" not in tex  # LaTeX numbers its captions itself
        assert "r / day-night & 2 & 2 (0)$\\dag$ & 4 (0)$\\dag$" in tex

    def test_tex_escapes_labels(self):
        (_, a), (_, b) = self._runs()
        tex = grid_tables([("sumlog_e#1", a), ("50%", b)], "tex")
        assert "sumlog\\_e\\#1" in tex and "50\\%" in tex and "sumlog_e#1" not in tex


def _checkpoint(tmp_path):
    """A SumLog checkpoint (constant weights, not trained) with the fidelity plot a
    training folder holds, in the layout ``bench train`` writes."""
    import bench

    folder = tmp_path / "models" / "sumlog-x"
    folder.mkdir(parents=True)
    t = bench.transform("sumlog", init_weights=[1.0, 0.6, 0.4])
    from bench.learn.checkpoint import save_checkpoint

    save_checkpoint(folder / "best.pt", t, {"matcher": "orb", "dataset": {"name": "tiny"}, "preset": "quick"})
    (folder / "fidelity.png").write_bytes(_png())
    return folder / "best.pt"


def _png() -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (8, 8), (200, 10, 10)).save(buf, format="PNG")
    return buf.getvalue()


class TestRunGrid:
    @pytest.mark.slow
    def test_trains_first_reuses_resumes_and_reports(self, routes_spec, tmp_path, monkeypatch, capsys):
        import bench.learn.find as T

        ckpt = _checkpoint(tmp_path)
        calls = []

        def find_or_train(transform, matcher, matcher_conf, ds, transform_conf=None, **kw):
            # training happens before any cell is evaluated
            calls.append((transform, matcher, kw.get("seed"), sorted(p.name for p in out.glob("tiny-*")),
                          kw.get("executor") is local))
            return ckpt

        monkeypatch.setattr(T, "find_or_train", find_or_train)
        out = tmp_path / "results"
        # In this process (workers 0): no pool to start per cell; a grid on worker pools is
        # test_ray_executor's local grid.
        spec = load_spec(None, {"matchers": ["orb"], "transforms": ["gray", "clahe", "sumlog"],
                                "datasets": [str(routes_spec)], "out": str(out), "workers": 0})
        local = LocalExecutor(0)
        folder = run_grid(spec, progress=False, log=lambda m: None, executor=local)
        assert folder == out / f"grid-{spec.grid_hash}"
        # trained before any run folder existed, its labels counted on the grid's executor
        assert calls[0] == ("sumlog", "orb", 0, [], True)
        cells = pd.read_csv(folder / "cells.csv")
        assert list(cells["transform"]) == ["gray", "clahe", "sumlog"]
        assert (cells["pairs"] == 10).all() and (cells["pairs_evaluated"] == 10).all()
        assert cells.loc[2, "checkpoint"] == str(ckpt) and pd.isna(cells.loc[0, "checkpoint"])
        assert cells.loc[2, "train_seconds"] > 0 and cells.loc[0, "train_seconds"] == 0
        for d in cells["run_dir"]:
            assert (Path(d) / "summary.csv").is_file()
        md = (folder / "report.md").read_text()
        # the learned column says what trained it, as bench table's does
        assert "| Test sequence | gray | clahe | sumlog |" in md and "over 5 pairs per row" in md
        assert "The learned columns were trained as `[proxy,quick]@orb/tiny`" in md
        gray = pd.read_csv(Path(cells.loc[0, "run_dir"]) / "pairs.csv")
        dd = gray.loc[gray["conditions"] == "day-day", "inliers"]
        assert f"{dd.mean():.0f} ({dd.std(ddof=0):.0f})" in md
        assert "\\begin{tabular}" in (folder / "report.tex").read_text()
        figs = {p.name for p in (folder / "figures").iterdir()}
        assert {"box-tiny-orb.png", "box-tiny-orb.pdf", "route-tiny-orb-r1.png", "outputs-tiny.png",
                "proxy-tiny-orb-sumlog.png"} <= figs
        assert (folder / "grid.toml").is_file()

        # a second call reuses every finished run and pair
        again = run_grid(spec, progress=False, figures=False, log=lambda m: None)
        cells2 = pd.read_csv(again / "cells.csv")
        assert (cells2["pairs_evaluated"] == 0).all() and (cells2["pairs_reused"] == 10).all()
        pd.testing.assert_series_equal(cells["mean_inliers"], cells2["mean_inliers"])

        # interrupted inside a cell: only its missing pairs are evaluated again
        clahe_dir = Path(cells.loc[1, "run_dir"])
        lines = (clahe_dir / "pairs.jsonl").read_text().splitlines()
        (clahe_dir / "pairs.jsonl").write_text("\n".join(lines[:4]) + "\n" + lines[4][:10])  # cut mid-line
        run_grid(spec, progress=False, figures=False, log=lambda m: None)
        cells3 = pd.read_csv(folder / "cells.csv")
        assert cells3["pairs_evaluated"].tolist() == [0, 6, 0]

    def test_a_recipe_cell_trains_its_recipe_and_evaluates_that_checkpoint(self, routes_spec, tmp_path,
                                                                             monkeypatch):
        """The grid trains through the training runner's find-or-train with the cell's
        recipe (a plain learned entry: None, its front end's default), with the cell's
        evaluation pairs for the leakage check, and evaluates the checkpoint it returned."""
        import bench.learn.find as T

        ckpt = _checkpoint(tmp_path)
        calls = []

        def find_or_train(transform, matcher, matcher_conf, ds, transform_conf=None, **kw):
            if kw.get("weights"):  # the evaluation loading what training gave
                return Path(kw["weights"])
            calls.append((transform, transform_conf, kw["recipe"], len(kw["eval_pairs"])))
            return ckpt

        monkeypatch.setattr(T, "find_or_train", find_or_train)
        entry = {"name": "sumlog", "objective": "direct", "teacher": "kornia-dense-sift", "epochs": 0,
                 "transform_opt": {"local_contrast": True}, "label": "sumlog+lc"}
        spec = load_spec(None, {"matchers": ["orb"], "transforms": ["sumlog", entry], "limit": 2,
                                "datasets": [str(routes_spec)], "out": str(tmp_path / "results"), "workers": 0})
        folder = run_grid(spec, progress=False, figures=False, log=lambda m: None)
        assert [c[:2] for c in calls] == [("sumlog", {}), ("sumlog", {"local_contrast": True})]
        assert calls[0][2] is None and calls[1][2] == spec.transforms[1].recipe and calls[1][3] == 2
        cells = pd.read_csv(folder / "cells.csv")
        assert list(cells["transform"]) == ["sumlog", "sumlog+lc"] and (cells["checkpoint"] == str(ckpt)).all()

    def test_each_cell_is_announced_as_k_of_n(self, routes_spec, tmp_path):
        spec = load_spec(None, {"matchers": ["orb"], "transforms": ["gray", "clahe", "equalize"], "limit": 2,
                                "datasets": [str(routes_spec)], "out": str(tmp_path), "workers": 0})
        lines = []
        run_grid(spec, progress=False, figures=False, log=lines.append)
        announced = [m for m in lines if m.startswith("cell ")]
        # the first has no cell computed before it, so no ETA; the later ones have one
        assert announced[0] == "cell 1 of 3: matcher=orb transform=gray"
        assert re.fullmatch(r"cell 2 of 3: matcher=orb transform=clahe \(ETA \d+\.\d s\)", announced[1]), announced
        assert re.fullmatch(r"cell 3 of 3: matcher=orb transform=equalize \(ETA \d+\.\d s\)", announced[2]), announced
        assert len(announced) == 3 and lines[-1].startswith("report: ")
        assert re.fullmatch(r"3 cells \(0 reused\) evaluated in \d+\.\d s", lines[-2]), lines
        # again: every cell reused, none computed, so nothing to take a mean of
        lines.clear()
        run_grid(spec, progress=False, figures=False, log=lines.append)
        assert [m for m in lines if m.startswith("cell ")] == [
            "cell 1 of 3: matcher=orb transform=gray", "cell 2 of 3: matcher=orb transform=clahe",
            "cell 3 of 3: matcher=orb transform=equalize"]
        assert re.fullmatch(r"3 cells \(3 reused\) evaluated in \d+\.\d s", lines[-2]), lines

    def test_eta_is_the_mean_of_the_computed_cells_times_the_cells_left(self, monkeypatch):
        import bench.grid as G

        # cell seconds by transform; "b" is reused (no pair evaluated), so it is left out of the mean
        took = {"a": (60.0, 10), "b": (1.0, 0), "c": (120.0, 10), "d": (30.0, 10)}
        monkeypatch.setattr(G, "run_cell", lambda spec, cell, progress, workers=None, executor=None, weights=None: {
            "cell_seconds": took[cell.transform.name][0], "pairs_evaluated": took[cell.transform.name][1]})
        spec = load_spec(None, {"matchers": ["orb"], "transforms": list(took), "datasets": ["x", "y"], "seeds": [0, 1]})
        lines = []
        G._evaluate(spec, spec.cells(), False, lines.append)
        assert len(lines) == 16 and all(m.startswith(f"cell {k} of 16: ") for k, m in enumerate(lines, 1))
        # the first cell of each dataset runs first (the others share its data); the grid has several
        # datasets and seeds, so the lines name them
        assert lines[:4] == ["cell 1 of 16: dataset=y matcher=orb transform=a seed=0",
                             "cell 2 of 16: dataset=x matcher=orb transform=a seed=0 (ETA 15 min 0 s)",
                             "cell 3 of 16: dataset=x matcher=orb transform=b seed=0 (ETA 14 min 0 s)",
                             "cell 4 of 16: dataset=x matcher=orb transform=c seed=0 (ETA 13 min 0 s)"]
        # computed before it: a, a (60 s each), c (120 s), b reused: mean 80 s, this and 11 more cells left
        assert lines[4] == "cell 5 of 16: dataset=x matcher=orb transform=d seed=0 (ETA 16 min 0 s)"
        # before the last: 11 cells computed (4 x 60, 4 x 120, 3 x 30 s; the 4 b cells reused), mean 73.6 s
        assert lines[-1] == "cell 16 of 16: dataset=y matcher=orb transform=d seed=1 (ETA 1 min 14 s)"

    def test_missing_checkpoint_with_no_train_fails_before_evaluating(self, routes_spec, tmp_path):
        import cv2

        for png in (routes_spec.parent / "r0").rglob("*.png"):  # training images unlike the test route's
            cv2.imwrite(str(png), cv2.imread(str(png))[:, ::-1])
        out = tmp_path / "results"
        spec = load_spec(None, {"matchers": ["orb"], "transforms": ["gray", "mlp"], "datasets": [str(routes_spec)],
                                "out": str(out), "no_train": True, "workers": 0})
        with pytest.raises(ConfigError, match="no trained 'mlp' checkpoint"):
            run_grid(spec, progress=False, log=lambda m: None)
        assert not list(out.glob("tiny-*"))

    def test_cli_flags(self, routes_spec, tmp_path, capsys):
        rc = main(["grid", "--matcher", "orb", "--transform", "gray", "--transform", "equalize", "--dataset",
                   str(routes_spec), "--limit", "4", "--workers", "0", "--out", str(tmp_path / "r"), "--quiet",
                   "--no-figures"])
        assert rc == 0
        text = capsys.readouterr().out
        assert "## tiny, orb" in text and "| Test sequence | gray | equalize |" in text
        (folder,) = (tmp_path / "r").glob("grid-*")
        assert len(pd.read_csv(folder / "cells.csv")) == 2 and not (folder / "figures").exists()

    def test_list_valued_options(self, routes_spec, tmp_path):
        spec = load_spec(None, {"matchers": ["orb"], "datasets": [str(routes_spec)], "out": str(tmp_path), "limit": 2,
                                "workers": 0,
                                "transforms": [{"name": "sumlog-fixed", "conf": {"weights": [2.0, -1.0, -1.0]}}]})
        folder = run_grid(spec, progress=False, figures=False, log=lambda m: None)
        (run_dir,) = pd.read_csv(folder / "cells.csv")["run_dir"]
        from bench.config import load_toml

        assert load_toml(Path(run_dir) / "config.toml")["transform"]["conf"]["weights"] == [2.0, -1.0, -1.0]

    def test_unknown_matcher_fails_before_work(self, routes_spec, tmp_path, capsys):
        rc = main(["grid", "--matcher", "orbb", "--transform", "gray", "--dataset", str(routes_spec),
                   "--out", str(tmp_path / "r")])
        assert rc == 2 and "orb" in capsys.readouterr().err
        assert not (tmp_path / "r").exists()


@pytest.mark.usefixtures("synth_tiny")
def test_grid_report_shows_verified_and_pose_tables_where_the_dataset_has_geometry(tmp_path, routes_spec, capsys):
    out = tmp_path / "r"
    assert main(["grid", "--matcher", "orb", "--transform", "gray", "--transform", "clahe", "--dataset", "synth-tiny",
                 "--dataset", str(routes_spec), "--limit", "3", "--workers", "0", "--out", str(out), "--quiet",
                 "--no-figures"]) == 0
    (folder,) = out.glob("grid-*")
    report = (folder / "report.md").read_text()
    synth, tiny = report.split("## tiny, orb")
    assert "Table I (verified)" in synth and "up to 5 / 10 / 20 degrees" in synth
    pose = synth[synth.index("Relative pose"):]
    assert pose.splitlines()[2] == "| Test sequence | gray | clahe |"  # one cell per column, the figures packed
    assert re.fullmatch(r"\| .+ \| (\**[\d.]+\** / ){2}\**[\d.]+\** \(\**[\d.]+\**\) \| .+ \|", pose.splitlines()[4])
    assert "verified" not in tiny and "AUC" not in tiny  # positions only: counts alone
    assert "Relative pose" in (folder / "report.tex").read_text()



def test_cells_mean_inliers_leaves_distractors_out(tmp_path):
    """robotcar-pairs holds true day-night pairs and wrong-place distractors: the cell's
    mean is over the true pairs, the distractors' chance-level mean is its own column."""
    out = tmp_path / "r"
    assert main(["grid", "--matcher", "orb", "--transform", "gray", "--dataset", "robotcar-pairs", "--workers", "0",
                 "--out", str(out), "--quiet", "--no-figures"]) == 0
    (folder,) = out.glob("grid-*")
    (cell,) = pd.read_csv(folder / "cells.csv").to_dict("records")
    (run_dir,) = (tmp_path / "r").glob("robotcar-pairs-orb-gray-*")
    pairs = pd.read_csv(run_dir / "pairs.csv")
    wrong = pairs["conditions"] == "distractor"
    assert wrong.any() and (~wrong).any()
    assert cell["mean_inliers"] == pytest.approx(pairs.loc[~wrong, "inliers"].mean(), abs=1e-3)
    assert cell["distractor_mean_inliers"] == pytest.approx(pairs.loc[wrong, "inliers"].mean(), abs=1e-3)
    assert cell["mean_inliers"] != pytest.approx(pairs["inliers"].mean(), abs=1e-3)

LEVEL_MATCHER = """
import numpy as np
from bench.matching import Matcher, MatchResult
from bench.registry import register


@register("matcher", "level-count")
class LevelCount(Matcher):
    description = "test double: inliers = gray level of image 2 at (0, 0)"

    def _match(self, img1, img2):
        n = int(img2[0, 0])
        xs = np.linspace(1, img1.shape[1] - 2, max(n, 1))[:n]
        pts = np.stack([xs, np.full(n, img1.shape[0] / 2)], 1).astype(np.float32)
        return MatchResult.from_point_matches(pts, pts.copy(), np.ones(n, bool))
"""


def _level_routes(root: Path) -> Path:
    """Routes "0000" (train) and "0001" (test) of uniform frames whose gray level is the
    inlier count of ``level-count``: day frames 40-65 inliers, night frames 6-9 (below
    the chance floor of 15)."""
    import cv2
    import numpy as np

    for route in ("0000", "0001"):
        for cond, levels in (("day", [40, 45, 50, 55, 60, 65]), ("night", [6, 9, 7, 8, 6, 9])):
            d = root / route / cond
            d.mkdir(parents=True)
            for k, level in enumerate(levels):
                cv2.imwrite(str(d / f"{k:03d}.png"), np.full((32, 48, 3), level, np.uint8))
        np.savetxt(root / route / "xyz.txt", np.c_[np.arange(6) * 2.0, np.zeros(6), np.zeros(6)])
    spec = root / "digits.toml"
    spec.write_text(textwrap.dedent("""
        name = "digits"
        kind = "routes"
        root = "."
        routes = ["0000", "0001"]
        conditions = ["day", "night"]
        [layout]
        image = "{route}/{condition}/{frame:03d}.png"
        poses = "{route}/xyz.txt"
        poses_format = "xyz"
        [splits]
        train = ["0000"]
        test = ["0001"]
        [protocol]
        condition_pairs = [["day", "day"], ["day", "night"]]
        query_offset = 1
    """))
    return spec


def test_bench_table_and_bench_grid_print_the_same_tables(tmp_path, capsys):
    """One Table I/II for the same runs: the grid report, ``bench table`` of its run
    folders, in md and tex; sequence "0001" stays "0001", the night row is below the floor."""
    plugin = tmp_path / "level_count.py"
    plugin.write_text(LEVEL_MATCHER)
    spec = load_spec(None, {"matchers": ["level-count"], "transforms": ["gray", "sumlog-fixed"],
                            "datasets": [str(_level_routes(tmp_path / "data"))], "out": str(tmp_path / "r"),
                            "workers": 0, "plugins": [str(plugin)]})
    folder = run_grid(spec, progress=False, figures=False, log=lambda m: None)
    run_dirs = list(pd.read_csv(folder / "cells.csv")["run_dir"])
    for fmt, report in (("md", folder / "report.md"), ("tex", folder / "report.tex")):
        capsys.readouterr()
        assert main(["table", *run_dirs, "--format", fmt]) == 0
        printed = capsys.readouterr().out
        grid = report.read_text()
        if fmt == "tex":  # the grid names the section in each caption
            grid = grid.replace("\\caption{digits, level-count: ", "\\caption{")
        assert printed.strip() and printed in grid, (printed, grid)
    tex = (folder / "report.tex").read_text()
    assert "Maximum distance on dead reckoning (m) at $\\geq$ 10 / 20 / 30 inliers" in tex and ">=" not in tex
    assert "Table I" not in tex
    md = (folder / "report.md").read_text()
    assert "| 0001 / day-day | **55 (7)** | " in md and "over 5 pairs per row" in md  # levels 45..65: mean 55, std 7.1
    night = next(line for line in md.splitlines() if line.startswith("| 0001 / day-night |"))
    assert night.startswith("| 0001 / day-night | 8 (1)†")  # 9, 7, 8, 6, 9: chance level, marked
    assert "**" not in night
    csv = tmp_path / "tables.csv"
    assert main(["table", *run_dirs, "--format", "csv", "--output", str(csv)]) == 0
    back = pd.read_csv(csv, dtype={"sequence": str})
    means = back[(back["table"] == "I") & (back["figure"] == "mean")].set_index(["conditions", "column"])
    assert set(back["sequence"]) == {"0001"}
    assert means.loc[("day-night", "gray"), "value"] == pytest.approx(7.8)
    assert means.loc[("day-night", "gray"), "below_floor"] and not means.loc[("day-night", "gray"), "best"]
    assert means.loc[("day-day", "gray"), "best"] and not means.loc[("day-day", "gray"), "below_floor"]
    assert set(back.loc[back["table"] == "II", "figure"]) == {">=10", ">=20", ">=30"}
