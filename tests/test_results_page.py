"""docs/results.md is generated from run folders: the page, its provenance and its ratios."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
from pathlib import Path

import pandas as pd
import pytest

from bench import results_page

CONFIG = """
intro = "Intro text."

[[table]]
heading = "Shipped RobotCar pairs, ORB"
dataset = "robotcar-pairs"
matcher = "orb"
transforms = ["gray", "clahe"]
text = "Table text."
paper = "| paper | 1 |"
"""


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    root = tmp_path_factory.mktemp("page")
    (root / "results.toml").write_text(CONFIG)
    args = ["--config", str(root / "results.toml"), "--output", str(root / "results.md"),
            "--results", str(root / "results"), "--workers", "0"]
    assert results_page.main(args) == 0
    return root, (root / "results.md").read_text(), args


class TestResultsPage:
    def test_records_commit_and_commands(self, page):
        _, text, _ = page
        assert "Do not edit by hand" in text
        assert re.search(r"at commit `([0-9a-f]{12}|unknown)`", text)
        for t in ("gray", "clahe"):
            assert f"python -m bench run --dataset robotcar-pairs --matcher orb --transform {t}" in text
        assert re.search(r"python -m bench table results/robotcar-pairs-orb-gray-\w+ results/robotcar-pairs-orb-clahe-\w+",
                         text)
        assert re.search(r"runs at commit [0-9a-f]{12}|runs at commit unknown", text)
        assert "Intro text." in text and "Table text." in text and "| paper | 1 |" in text

    def test_table_and_ratio_match_the_run_folders(self, page):
        root, text, _ = page
        means = {}
        for t in ("gray", "clahe"):
            (run_dir,) = (root / "results").glob(f"robotcar-pairs-orb-{t}-*")
            means[t] = pd.read_csv(run_dir / "pairs.csv").groupby("sequence")["inliers"].mean()
        assert "Table I: inlier feature matches" in text
        seq = means["gray"].index[0]
        line = next(ln for ln in text.splitlines() if ln.startswith(f"| {seq} / ") and ln.endswith("x |"))
        want = means["clahe"][seq] / means["gray"][seq]
        assert line.split("|")[2].strip() == f"{want:.2f}x", (line, want)

    def test_no_run_reads_existing_folders_and_regenerates_the_same_tables(self, page):
        root, text, args = page
        out = root / "again.md"
        assert results_page.main([*args[:2], "--output", str(out), *args[4:], "--no-run"]) == 0
        strip = lambda s: re.sub(r"This page took .*", "", re.sub(r"Generated .* by `make results`.", "", s))
        assert strip(out.read_text()) == strip(text)

    def test_missing_runs_and_bad_config_are_errors(self, tmp_path, capsys):
        (tmp_path / "c.toml").write_text(CONFIG)
        base = ["--config", str(tmp_path / "c.toml"), "--output", str(tmp_path / "p.md"), "--results", str(tmp_path)]
        assert results_page.main([*base, "--no-run"]) == 2
        assert "no run folder for python -m bench run --dataset robotcar-pairs" in capsys.readouterr().err
        (tmp_path / "c.toml").write_text(CONFIG.replace('["gray", "clahe"]', '["clahe"]'))
        assert results_page.main(base) == 2
        assert "must include 'gray'" in capsys.readouterr().err
        assert not (tmp_path / "p.md").exists()


# -- learned columns: a recipe trained (or reused), then evaluated with its weights ---------------------------------

SYNTH_TINY_SPEC = Path(__file__).resolve().parents[1] / "datasets_spec" / "synth-tiny.toml"
RECIPE = ('{ name = "sumlog-e", objective = "direct", teacher = "kornia-dense-sift", '
          'teacher_opt = { max_features = 300 }, preset = "cpu", transform_opt = { local_contrast = true } }')
LABEL = "sumlog-e+lc[kornia-dense-sift teacher,cpu]@orb/synth-tiny"  # bench.report.run_label


def tiny_spec(folder: Path, size: str = "96x320") -> Path:
    """synth-tiny at ``size``: the same renders, small enough to train and match in seconds."""
    spec = folder / "synth-tiny-small.toml"
    spec.write_text(SYNTH_TINY_SPEC.read_text().replace('resize = "192x640"', f'resize = "{size}"'))
    return spec


def learned_config(spec: Path, column: str = RECIPE, matcher: str = "orb") -> str:
    return f"""
[[table]]
heading = "Tiny routes, {matcher}"
dataset = "{spec}"
matcher = "{matcher}"
transforms = ["gray", {column}]
"""


class FakeTrain:
    """Stands in for :func:`bench.learn.trainer.train`: records its calls and writes a finished
    checkpoint (untrained SumLog-E weights, two epochs of 30 s and 90 s) where training would."""

    def __init__(self, git: dict | None):
        self.calls: list[dict] = []
        self.git = git

    def __call__(self, cfg, dataset=None, eval_pairs=None, log=print, **kw):
        from bench.learn.checkpoint import load_checkpoint, save_checkpoint
        from bench.learn.paths import best_checkpoint, dataset_id
        from bench.plugins import build_transform

        self.calls.append({"cfg": cfg, "dataset": dataset, "eval_pairs": eval_pairs})
        best = best_checkpoint(cfg, dataset_id(dataset))
        if best.is_file() and load_checkpoint(best.parent / "latest.pt")["state"]["finished"]:
            return best  # as training does for a finished config
        best.parent.mkdir(parents=True, exist_ok=True)
        t = build_transform(cfg.transform, cfg.transform_conf)
        meta = {"matcher": cfg.matcher, "dataset": {"name": dataset.name}, "preset": cfg.preset, "epoch": 2,
                "objective": cfg.objective, "teacher": cfg.teacher, "seed": cfg.seed,
                **({"git": self.git} if self.git else {})}
        save_checkpoint(best, t, meta)
        save_checkpoint(best.parent / "latest.pt", t, meta, state={"finished": True})
        (best.parent / "history.json").write_text(json.dumps(
            [{"epoch": 0, "val_cross_inliers": 1.0}, {"epoch": 1, "val_cross_inliers": 2.0, "seconds": 30.0},
             {"epoch": 2, "val_cross_inliers": 3.0, "seconds": 90.0}]))
        return best


@pytest.fixture(scope="module")
def learned_page(tmp_path_factory, bench_cache, synth_tiny):
    import bench.evaluate
    import bench.learn.trainer

    root = tmp_path_factory.mktemp("learned")
    spec = tiny_spec(root)
    (root / "results.toml").write_text(learned_config(spec))
    args = ["--config", str(root / "results.toml"), "--results", str(root / "results"), "--workers", "0"]
    fake = FakeTrain({"commit": "0123456789abcdef0123", "dirty": False})
    runs: list[dict] = []
    real_run = bench.evaluate.run

    def spy(*a, **kw):
        runs.append({"args": a, **kw})
        return real_run(*a, **kw)

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("BENCH_CACHE", str(bench_cache))
        mp.setattr(bench.learn.trainer, "train", fake)
        mp.setattr(bench.evaluate, "run", spy)
        assert results_page.main([*args, "--output", str(root / "first.md")]) == 0
        first_runs = list(runs)
        assert results_page.main([*args, "--output", str(root / "second.md")]) == 0
    return {"root": root, "spec": spec, "args": args, "fake": fake, "runs": first_runs,
            "first": (root / "first.md").read_text(), "second": (root / "second.md").read_text()}


class TestLearnedColumns:
    def test_the_recipe_is_trained_on_the_tables_training_split(self, learned_page):
        import bench

        call = learned_page["fake"].calls[0]
        cfg = call["cfg"]
        assert (cfg.transform, cfg.matcher, cfg.objective, cfg.teacher, cfg.preset) == (
            "sumlog-e", "orb", "direct", "kornia-dense-sift", "cpu")
        assert cfg.teacher_conf == {"max_features": 300} and cfg.transform_conf == {"local_contrast": True}
        # synth-tiny has a train split: it trains there, refusing the test pairs it is evaluated on
        assert (cfg.dataset, cfg.train_split, cfg.test_split) == (str(learned_page["spec"]), "train", "test")
        test_ids = [p.pair_id for p in bench.dataset(str(learned_page["spec"])).pairs("test")]
        assert [p.pair_id for p in call["eval_pairs"]] == test_ids and len(test_ids) == 18

    def test_the_learned_run_loads_the_trained_weights_with_the_recipes_options(self, learned_page):
        from bench.learn.paths import best_checkpoint, dataset_id
        from bench.report import load_run

        call = learned_page["fake"].calls[0]
        best = best_checkpoint(call["cfg"], dataset_id(call["dataset"]))
        learned = [r for r in learned_page["runs"] if r["args"][1] == "sumlog-e"]
        assert len(learned) == 1 and len(learned_page["runs"]) == 2
        assert learned[0]["weights"] == str(best) and learned[0]["transform_conf"] == {"local_contrast": True}
        (run_dir,) = (learned_page["root"] / "results").glob("synth-tiny-orb-sumlog-e-*")
        _, config, _ = load_run(run_dir)
        assert config["transform"]["weights"]["path"] == str(best) and config["transform"]["conf"]["local_contrast"]

    def test_the_learned_columns_cells_are_its_runs_means(self, learned_page):
        means = {}
        for t in ("gray", "sumlog-e"):
            (run_dir,) = (learned_page["root"] / "results").glob(f"synth-tiny-orb-{t}-*")
            means[t] = pd.read_csv(run_dir / "pairs.csv").groupby("conditions")["inliers"].mean()
        assert means["gray"]["clone-overcast"] > 15  # numbers a wrong column would not reproduce
        text = learned_page["first"]
        row = next(ln for ln in text.splitlines() if ln.startswith("| route1 / clone-overcast | 3 |"))
        assert row.split("|")[4].strip().strip("*").split(" ")[0] == f"{means['sumlog-e']['clone-overcast']:.0f}"
        ratio = next(ln for ln in text.splitlines() if ln.startswith("| route1 / clone-overcast |") and ln.endswith("x |"))
        want = means["sumlog-e"]["clone-overcast"] / means["gray"]["clone-overcast"]
        assert ratio.split("|")[2].strip() == f"{want:.2f}x"

    def test_the_page_labels_the_column_with_what_ran_and_records_its_training(self, learned_page):
        text = learned_page["first"]
        header = next(ln for ln in text.splitlines() if ln.startswith("| Test sequence"))
        assert f"| {LABEL} |" in header and "| gray |" in header
        record = next(ln for ln in text.splitlines() if ln.startswith(f"- `{LABEL}`"))
        assert "objective direct through teacher kornia-dense-sift (max_features=300)" in record
        assert "best epoch on orb's real inliers of the validation pairs" in record and "preset cpu" in record
        assert "transform options local_contrast=true" in record
        assert f"trained on `{learned_page['spec']}` split `train`" in record
        assert "at commit `0123456789ab`" in record and "(best epoch 2)" in record
        assert "2.0 min over 2 epochs (history.json)" in record  # 30 s + 90 s; epoch 0 is the start
        assert "trained in this build" in record
        assert re.search(r"This page took \d+\.\d min to generate, of which \d+\.\d min training", text)

    def test_a_second_build_reuses_the_checkpoint_and_says_so(self, learned_page):
        record = next(ln for ln in learned_page["second"].splitlines() if ln.startswith(f"- `{LABEL}`"))
        assert "reused: trained before this build" in record and "2.0 min over 2 epochs" in record
        assert "of which 0.0 min training" in learned_page["second"]

    def test_produced_by_gives_the_train_and_run_commands(self, learned_page):
        spec = learned_page["spec"]
        block = learned_page["first"].split("```bash\n")[1].split("```")[0]
        lines = block.splitlines()
        train = (f"python -m bench train --dataset {spec} --matcher orb --transform sumlog-e --objective direct "
                 "--teacher kornia-dense-sift --teacher-opt max_features=300 --preset cpu "
                 "--transform-opt local_contrast=true")
        assert lines[0] == f"python -m bench run --dataset {spec} --matcher orb --transform gray"
        assert lines[1] == train
        m = re.fullmatch(rf"python -m bench run --dataset {re.escape(str(spec))} --matcher orb --transform sumlog-e "
                         r'--transform-opt local_contrast=true --weights "\$\{BENCH_CACHE:-\$HOME/\.cache/matchbench\}'
                         r'/(models/synth-tiny-\w+/orb-\w+/sumlog-e-direct-kornia-dense-sift-\w+-cpu-s0/best\.pt)"',
                         lines[2])
        assert m, lines[2]
        from bench.cli import build_parser
        from bench.learn.paths import best_checkpoint, dataset_id

        call = learned_page["fake"].calls[0]
        assert best_checkpoint(call["cfg"], dataset_id(call["dataset"])).as_posix().endswith(m.group(1))
        for ln in lines:  # each parses with the real parser, as tests/test_docs.py checks the page's block
            build_parser().parse_args(shlex.split(ln)[3:])

    def test_no_run_picks_the_run_of_the_columns_weights(self, learned_page, tmp_path):
        root = learned_page["root"]
        (run_dir,) = (root / "results").glob("synth-tiny-orb-sumlog-e-*")
        # a newer run of the same transform with other weights is another column's, not this one's
        other = run_dir.with_name(run_dir.name + "x")
        shutil.copytree(run_dir, other)
        cfg = other / "config.toml"
        cfg.write_text(cfg.read_text().replace("best.pt", "other.pt"))
        pairs = pd.read_csv(other / "pairs.csv")
        pairs["inliers"] = 0
        pairs.to_csv(other / "pairs.csv", index=False)
        os.utime(other)  # the newest folder of the transform
        out = tmp_path / "again.md"
        try:
            assert results_page.main([*learned_page["args"], "--output", str(out), "--no-run"]) == 0
        finally:
            shutil.rmtree(other)
        strip = lambda s: re.sub(r"This page took .*|Generated .* by `make results`.|; (reused|trained in).*", "", s)
        assert strip(out.read_text()) == strip(learned_page["second"])  # the second build reused the runs too

    def test_a_checkpoint_without_meta_git_says_not_recorded(self, learned_page):
        from bench.learn.checkpoint import load_checkpoint, torch_save_atomic
        from bench.learn.paths import best_checkpoint, dataset_id
        from bench.results_page import Recipe, Trained, training_record

        call = learned_page["fake"].calls[0]
        best = best_checkpoint(call["cfg"], dataset_id(call["dataset"]))

        copy = learned_page["root"] / "nogit" / "best.pt"
        copy.parent.mkdir()
        obj = load_checkpoint(best)
        obj["meta"].pop("git")
        obj["meta"]["epoch"] = 0
        torch_save_atomic(obj, copy)
        record = training_record(Trained(Recipe("sumlog-e"), copy, "synth", "train", 0.0, True), "orb",
                                 "sumlog-e[proxy,quick]@orb/synth")
        assert "at commit not recorded" in record and "not recorded (no history.json epochs)" in record
        assert "best epoch 0: the warm start, no epoch beat it" in record
        assert "besides the stage-1 proxy" in record  # a proxy-objective column's time leaves out stage 1

    def test_a_column_with_the_teachers_weights_says_they_were_only_validated(self, learned_page):
        from bench.learn.checkpoint import load_checkpoint, torch_save_atomic
        from bench.learn.paths import best_checkpoint, dataset_id
        from bench.results_page import Recipe, Trained, training_record

        call = learned_page["fake"].calls[0]
        copy = learned_page["root"] / "taught" / "best.pt"
        copy.parent.mkdir()
        torch_save_atomic(load_checkpoint(best_checkpoint(call["cfg"], dataset_id(call["dataset"]))), copy)
        rows = [{"epoch": 0}, {"epoch": 1, "seconds": 6.0, "teacher_weights": "reused"},
                {"epoch": 2, "seconds": 6.0, "teacher_weights": "reused"}]
        (copy.parent / "history.json").write_text(json.dumps(rows))
        recipe = Recipe("sumlog-e", objective="direct", teacher="kornia-dense-sift")
        record = training_record(Trained(recipe, copy, "synth", "train", 0.0, True), "orb", "label")
        assert "training took 0.2 min over 2 epochs" in record
        assert "the weights of epochs 1, 2 are the teacher's trajectory, trained for another target" in record
        (copy.parent / "history.json").write_text(json.dumps([{**r, "teacher_weights": "trained"} for r in rows]))
        assert "teacher's trajectory" not in training_record(Trained(recipe, copy, "synth", "train", 0.0, True),
                                                             "orb", "label")
        faster = Recipe("sumlog-e", objective="direct", teacher="kornia-dense-sift", preset="cpu", lr=0.01)
        assert ", learning rate 0.01 (the preset's is 0.001)," in training_record(
            Trained(faster, copy, "synth", "train", 0.0, True), "orb", "label")
        longer = Recipe("sumlog-e", objective="direct", teacher="kornia-dense-sift", preset="cpu", epochs=8)
        assert ", 8 epochs (the preset's are 4)," in training_record(
            Trained(longer, copy, "synth", "train", 0.0, True), "orb", "label")
        chosen = Recipe("sumlog-e", objective="direct", teacher="kornia-dense-sift", preset="cpu",
                        select="cross-condition")
        assert "best epoch on orb's real inliers of the cross-condition validation pairs" in training_record(
            Trained(chosen, copy, "synth", "train", 0.0, True), "orb", "label")


def test_no_run_without_the_recipes_checkpoint_says_how_to_train_it(tmp_path, capsys, synth_tiny):
    spec = tiny_spec(tmp_path)
    config = tmp_path / "results.toml"
    recipe = RECIPE.replace("max_features = 300", "max_features = 301")  # a checkpoint no other test makes
    config.write_text(learned_config(spec).replace(f'["gray", {RECIPE}]', f'[{recipe}, "gray"]'))
    rc = results_page.main(["--config", str(config), "--output", str(tmp_path / "p.md"), "--results", str(tmp_path),
                            "--no-run"])
    err = capsys.readouterr().err
    assert rc == 2 and "no finished checkpoint for the sumlog-e column" in err, err
    assert (f"train it with `python -m bench train --dataset {spec} --matcher orb --transform sumlog-e --objective "
            "direct --teacher kornia-dense-sift --teacher-opt max_features=301") in err
    assert not (tmp_path / "p.md").exists()


def test_a_recipes_learning_rate_trains_and_reads_as_bench_train_would():
    """``lr`` is ``bench train --lr``: both rates of the config, the command and the record."""
    from bench.results_page import _recipe, train_command, train_config

    recipe = _recipe({"name": "mlp-e", "objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu",
                      "lr": 1e-2}, "here")
    assert recipe.lr == 0.01 and _recipe({"name": "mlp-e", "lr": 1}, "here").lr == 1.0
    assert train_command(recipe, "orb", "synth").endswith(" --preset cpu --lr 0.01")

    class _Spec:
        spec_path = "synth"

    cfg = train_config(recipe, "orb", _Spec(), "train", "test", None).resolved()
    assert (cfg.lr, cfg.proxy_lr, cfg.epochs) == (0.01, 0.01, 4)  # the rest of the schedule stays the preset's
    assert train_config(_recipe({"name": "mlp-e"}, "here"), "orb", _Spec(), "train", "test", None).resolved().lr == 1e-3


def test_a_recipes_epochs_train_and_read_as_bench_train_would():
    """``epochs`` is ``bench train --epochs``: the transform's epochs only, the rates stay the preset's."""
    from bench.results_page import _recipe, train_command, train_config

    recipe = _recipe({"name": "sumlog-e", "objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu",
                      "epochs": 8}, "here")
    assert recipe.epochs == 8
    assert train_command(recipe, "orb", "synth").endswith(" --preset cpu --epochs 8")

    class _Spec:
        spec_path = "synth"

    cfg = train_config(recipe, "orb", _Spec(), "train", "test", None).resolved()
    assert (cfg.epochs, cfg.proxy_epochs, cfg.lr) == (8, 6, 1e-3)
    assert train_config(_recipe({"name": "sumlog-e", "preset": "cpu"}, "here"), "orb", _Spec(), "train", "test",
                        None).resolved().epochs == 4


def test_a_recipes_select_trains_and_reads_as_bench_train_would(tmp_path):
    """``select`` is ``bench train --select``: the config, the command, the record, its own folder."""
    from bench.learn.paths import transform_dir
    from bench.results_page import _recipe, train_command, train_config

    entry = {"name": "sumlog-e", "objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu"}
    recipe = _recipe({**entry, "select": "cross-condition"}, "here")
    assert recipe.select == "cross-condition" and _recipe(entry, "here").select == "all"
    assert train_command(recipe, "orb", "synth").endswith(" --preset cpu --select cross-condition")
    assert "--select" not in train_command(_recipe(entry, "here"), "orb", "synth")

    class _Spec:
        spec_path = "synth"

    cfg = train_config(recipe, "orb", _Spec(), "train", "test", None).resolved()
    plain = train_config(_recipe(entry, "here"), "orb", _Spec(), "train", "test", None).resolved()
    assert cfg.select == "cross-condition" and plain.select == "all"
    assert transform_dir(cfg, tmp_path) != transform_dir(plain, tmp_path)


@pytest.mark.parametrize(("column", "error"), [
    ('{ name = "sumlog-e", rounds = 1 }', "transforms[1]: unknown fields ['rounds']"),
    ('{ objective = "direct" }', "transforms[1]: field 'name' is missing"),
    ('{ name = "clahe" }', "transforms[1]: field 'name': transform 'clahe' has nothing to train"),
    ('{ name = "sumlog-e", objective = "fast" }', "transforms[1]: field 'objective' is 'fast'; expected one of"),
    ('{ name = "sumlog-e", preset = "fast" }', "transforms[1]: field 'preset' is 'fast'; expected one of"),
    ('{ name = "sumlog-e", teacher = "kornia-dense-sift" }', "options of the direct objective; add objective"),
    ('{ name = "sumlog-e", objective = "direct", teacher = "orb" }', "transforms[1]: field 'teacher': "),
    ('{ name = "sumlog-e", transform_opt = { contrast = 1 } }', "field 'transform_opt': unknown option 'contrast'"),
    ('{ name = "sumlog-e", objective = "direct", teacher = "kornia-dense-sift", teacher_opt = { max_features = "x" } }',
     "field 'teacher_opt' option 'max_features': expected int"),
    ('{ name = "sumlog-e", transform_opt = 3 }', "field 'transform_opt' is 3; expected an inline table"),
    ('{ name = "sumlog-e", lr = "fast" }', "field 'lr' is 'fast'; expected a positive number"),
    ('{ name = "sumlog-e", lr = 0 }', "field 'lr' is 0; expected a positive number"),
    ('{ name = "sumlog-e", epochs = 2.5 }', "field 'epochs' is 2.5; expected a positive whole number"),
    ('{ name = "sumlog-e", epochs = 0 }', "field 'epochs' is 0; expected a positive whole number"),
    ('{ name = "sumlog-e", epochs = true }', "field 'epochs' is True; expected a positive whole number"),
    ('{ name = "sumlog-e", select = "best" }', "field 'select' is 'best'; expected one of all, cross-condition"),
    ('"no-such-transform"', "transforms[1]: "),
    ('{ name = "sumlog-e", preset = "quick" }, "sumlog-e"', "lists sumlog-e more than once"),
])
def test_bad_recipes_are_refused_naming_the_file_table_and_field(tmp_path, capsys, column, error):
    config = tmp_path / "results.toml"
    config.write_text(learned_config(Path("synth-tiny"), column))
    rc = results_page.main(["--config", str(config), "--output", str(tmp_path / "p.md"), "--results", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{config}: table[0]" in err and error in err, err
    assert not (tmp_path / "p.md").exists()


@pytest.mark.slow
def test_a_recipe_trains_for_real_and_the_page_reports_it(tmp_path, bench_cache, synth_tiny, monkeypatch):
    """Through the real trainer, at a tiny schedule: the checkpoint lands where the page
    looks for it (best_checkpoint agrees with training), with its commit and epoch times."""
    from bench.learn import config as learn_config

    tiny = {**learn_config.PRESETS["cpu"], "epochs": 1, "batch_size": 2, "lr": 1e-2, "max_train_pairs": 2,
            "max_val_pairs": 3, "max_fidelity_pairs": 2}
    monkeypatch.setitem(learn_config.PRESETS, "cpu", tiny)
    spec = tiny_spec(tmp_path, "48x160")
    column = ('{ name = "sumlog", objective = "direct", teacher = "kornia-dense-sift", '
              'teacher_opt = { max_features = 150, device = "cpu" }, preset = "cpu" }')
    (tmp_path / "results.toml").write_text(learned_config(spec, column))
    assert results_page.main(["--config", str(tmp_path / "results.toml"), "--output", str(tmp_path / "p.md"),
                              "--results", str(tmp_path / "results"), "--workers", "0"]) == 0
    text = (tmp_path / "p.md").read_text()
    label = "sumlog[kornia-dense-sift teacher,cpu]@orb/synth-tiny"
    record = next(ln for ln in text.splitlines() if ln.startswith(f"- `{label}`"))
    assert re.search(r"at commit (`[0-9a-f]{12}`|not recorded)", record)
    assert re.search(r"training took \d+\.\d min over 1 epochs \(history.json\); trained in this build", record)
    (best,) = (bench_cache / "models").glob("synth-tiny-*/orb-*/sumlog-direct-kornia-dense-sift-*-cpu-s0/best.pt")
    assert f"/{best.relative_to(bench_cache).as_posix()}\"" in text
