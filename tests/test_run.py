"""End to end: specs -> pairs -> run -> run store -> tables, plugins, resume, bad input."""

import io
import json
import os
import re
import signal
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

import bench
from bench.cli import main
from bench.config import ConfigError
from bench.images import ImageError
from bench.store import PairFailures
from tests.conftest import COUNT_BRIGHT_PLUGIN as PLUGIN
from tests.conftest import textured_rgb

FRAMES = 6


def write_routes(root: Path, conditions=("day", "dusk"), frames=FRAMES, same_content: bool = False,
                 splits=("r0", "r1"), train_window: int = 3) -> Path:
    """A tiny routes dataset: per route one big texture (the same for both routes with
    ``same_content``), each frame a crop 4 px further along x; ``splits``: the routes
    of train and test."""
    for ri, route in enumerate(("r0", "r1")):
        # Each route its own scene: a copy of the training route would be refused as a test route.
        big = textured_rgb(96, 128 + 4 * frames, seed=3 if same_content else 3 + ri)
        for ci, cond in enumerate(conditions):
            d = root / route / cond
            d.mkdir(parents=True)
            for k in range(frames):
                crop = big[:, 4 * k: 4 * k + 128].astype(np.float32) * (1.0 - 0.25 * ci)
                cv2.imwrite(str(d / f"{k:03d}.png"), cv2.cvtColor(crop.astype(np.uint8), cv2.COLOR_RGB2BGR))
        np.savetxt(root / route / "xyz.txt", np.c_[np.arange(frames) * 2.0, np.zeros(frames), np.zeros(frames)])
    spec = root / "tiny.toml"
    spec.write_text(textwrap.dedent(f"""
        name = "tiny"
        kind = "routes"
        description = "test fixture"
        root = "."
        routes = ["r0", "r1"]
        conditions = {list(conditions)!r}
        [layout]
        image = "{{route}}/{{condition}}/{{frame:03d}}.png"
        poses = "{{route}}/xyz.txt"
        poses_format = "xyz"
        [splits]
        train = ["{splits[0]}"]
        test = ["{splits[1]}"]
        [protocol]
        condition_pairs = [["day", "day"], ["day", "dusk"]]
        query_offset = 1
        train_window = {train_window}
    """).replace("'", '"'))
    return spec


@pytest.fixture
def routes_spec(tmp_path):
    return write_routes(tmp_path / "data")


def test_pairs_follow_protocol(routes_spec):

    ds = bench.dataset(str(routes_spec))
    pairs = ds.pairs()
    assert len(pairs) == 2 * (FRAMES - 1)  # two condition pairs, offset 1
    p = pairs[0]
    assert (p.map_index, p.query_index, p.conditions) == (0, 1, "day-day")
    assert p.image1.endswith("r1/day/000.png") and p.image2.endswith("r1/day/001.png")
    assert p.query_position == (2.0, 0.0, 0.0)
    train = ds.training_pairs(window=1, condition_pairs=[("day", "dusk")])
    # each query frame with map frames within +/-1: 2 + 3*(FRAMES-2) + 2
    assert len(train) == 2 + 3 * (FRAMES - 2) + 2
    assert all(p.sequence == "r0" for p in train)


def test_run_writes_store_and_resumes(routes_spec, tmp_path, capsys):
    out = tmp_path / "results"
    df = bench.run("orb", "gray", str(routes_spec), workers=0, out=out, progress=False)
    run_dir = Path(df.attrs["run_dir"])
    assert run_dir.name.startswith("tiny-orb-gray-")
    assert {"config.toml", "provenance.json", "pairs.csv", "summary.csv", "summary.md", "summary.tex"} <= {
        p.name for p in run_dir.iterdir()}
    assert len(df) == 2 * (FRAMES - 1) and (df.loc[df["conditions"] == "day-day", "inliers"] > 20).all()
    prov = json.loads((run_dir / "provenance.json").read_text())
    assert prov["seed"] == 0 and prov["versions"]["numpy"] and "commit" in prov["git"]
    assert "Table I" in capsys.readouterr().out
    # same config: every pair reused, same numbers
    again = bench.run("orb", "gray", str(routes_spec), workers=0, out=out, progress=False)
    assert json.loads((run_dir / "provenance.json").read_text())["pairs_reused"] == len(df)
    pd.testing.assert_frame_equal(df.drop(columns="seconds"), again.drop(columns="seconds"))
    # changed config: another run folder, not stale results
    other = bench.run("orb", "gray", str(routes_spec), workers=0, out=out, progress=False,
                      matcher_conf={"max_features": 100})
    assert other.attrs["run_dir"] != df.attrs["run_dir"]



class TestFinishedLine:
    """``bench run`` ends, after its progress bar, with its pairs, the reused ones and its time."""

    LINE = (r"\[bench\] run (tiny-orb-gray-\w+): 10 pairs \((\d+) reused\) in (\d+\.\d|\d+) s"
            r"(?: \(([\d.e-]+) s per computed pair\))?")

    def _last_line(self, args, capsys):
        assert main(args) == 0
        last = capsys.readouterr().err.splitlines()[-1]
        found = re.fullmatch(self.LINE, last)
        assert found, last
        return found

    def test_counts_and_time_per_computed_pair(self, routes_spec, tmp_path, capsys):
        out = tmp_path / "results"
        args = ["run", "--matcher", "orb", "--transform", "gray", "--dataset", str(routes_spec), "--workers", "0",
                "--out", str(out), "--quiet"]
        first = self._last_line(args, capsys)
        run_dir = out / first[1]
        assert first[2] == "0" and first[4]
        # interrupted after 4 pairs: the rerun reuses those and computes the other 6
        records = run_dir / "pairs.jsonl"
        records.write_text("".join(records.read_text().splitlines(keepends=True)[:4]))
        resumed = self._last_line(args, capsys)
        assert resumed[1] == first[1] and resumed[2] == "4"
        prov = json.loads((run_dir / "provenance.json").read_text())
        assert prov["pairs_evaluated"] == 6  # the figure is per computed pair, not per pair of the run
        assert float(resumed[4]) == pytest.approx(prov["wall_seconds"] / 6, rel=5e-3)
        # nothing computed: no time per pair
        again = self._last_line(args, capsys)
        assert again[2] == "10" and again[4] is None

    def test_failed_pairs_are_counted_before_the_error(self, routes_spec, tmp_path, capsys):
        # day frame 3 of the test route is in day-day 2-3 and 3-4 and in day-dusk 3-4
        (routes_spec.parent / "r1" / "day" / "003.png").write_bytes(b"not a png")
        rc = main(["run", "--matcher", "orb", "--transform", "gray", "--dataset", str(routes_spec), "--workers", "0",
                   "--out", str(tmp_path), "--quiet"])
        assert rc == 1
        err = capsys.readouterr().err.splitlines()
        assert re.fullmatch(r"\[bench\] run tiny-orb-gray-\w+: 10 pairs \(0 reused, 3 failed\) in .* s "
                            r"\([\d.e-]+ s per computed pair\)", err[-2]), err[-2]
        assert err[-1].startswith("error: ") and "3 of 10 pairs failed" in err[-1]


@pytest.mark.parametrize(("seconds", "text"), [
    (0.042, "0.0 s"), (0.42, "0.4 s"), (9.9, "9.9 s"), (42.4, "42 s"), (59.6, "1 min 0 s"), (192, "3 min 12 s"),
    (3599.4, "59 min 59 s"), (3600, "1 h 00 min"), (7530, "2 h 06 min"), (float("nan"), "? s"),
])
def test_durations_read_as_a_person_says_them(seconds, text):
    from bench.executor import duration

    assert duration(seconds) == text


def test_results_do_not_depend_on_worker_count(routes_spec, tmp_path):
    one = bench.run("orb", "gray", str(routes_spec), workers=1, out=tmp_path / "a", progress=False)
    two = bench.run("orb", "gray", str(routes_spec), workers=2, out=tmp_path / "b", progress=False)
    assert one["inliers"].tolist() == two["inliers"].tolist()


def test_interrupted_run_resumes_and_leaves_no_summary(routes_spec, tmp_path, monkeypatch):
    import bench.pair_worker as worker

    calls = {"n": 0}
    real = worker.evaluate_pair

    def flaky(pair):
        calls["n"] += 1
        if calls["n"] == 4:  # a real Ctrl-C (a plugin's own KeyboardInterrupt only fails its pair)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        return real(pair)

    monkeypatch.setattr(worker, "evaluate_pair", flaky)
    with pytest.raises(KeyboardInterrupt):
        bench.run("orb", "gray", str(routes_spec), workers=0, out=tmp_path, progress=False)
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir() and p.name.startswith("tiny")]
    assert not any((run_dir / f).exists() for f in ("summary.csv", "summary.md", "summary.tex", "pairs.csv"))
    monkeypatch.setattr(worker, "evaluate_pair", real)
    bench.run("orb", "gray", str(routes_spec), workers=0, out=tmp_path, progress=False)
    prov = json.loads((run_dir / "provenance.json").read_text())
    assert prov["pairs_reused"] == 3 and prov["pairs_evaluated"] == 2 * (FRAMES - 1) - 3


def test_table_command_merges_runs(routes_spec, tmp_path, capsys):
    dirs = [bench.run("orb", t, str(routes_spec), workers=0, out=tmp_path, progress=False, verbose=False).attrs["run_dir"]
            for t in ("gray", "clahe")]
    capsys.readouterr()
    assert main(["table", *dirs, "--format", "md"]) == 0
    md = capsys.readouterr().out
    # the constant pair count goes into the caption; Table II packs the thresholds into one cell
    assert "| Test sequence | gray | clahe |" in md and "over 5 pairs per row" in md and "**" in md
    assert "Table II: maximum distance on dead reckoning (m) at >= 10 / 20 / 30 inliers" in md
    assert main(["table", *dirs, "--format", "tex"]) == 0
    tex = capsys.readouterr().out
    assert "\\toprule" in tex and "\\textbf{" in tex
    assert main(["table", *dirs, "--format", "csv"]) == 0
    csv = pd.read_csv(io.StringIO(capsys.readouterr().out), dtype={"sequence": str})
    assert list(csv.columns) == ["table", "sequence", "conditions", "column", "figure", "value", "best", "below_floor"]
    assert set(csv["column"]) == {"gray", "clahe"} and {"I", "II"} <= set(csv["table"])
    two = csv[csv["table"] == "II"].set_index(["sequence", "conditions", "column", "figure"])["value"]
    plain = md.replace("**", "")
    for (sequence, conditions), rows in two.groupby(level=[0, 1]):
        if (rows == 0).all():
            assert f"{sequence} / {conditions}" in plain.split("Table II")[1].splitlines()[0]  # named in the caption
            continue
        cells = [" / ".join(f"{two[(sequence, conditions, col, f'>={t}')]:.1f}" for t in (10, 20, 30))
                 for col in ("gray", "clahe")]
        assert f"| {sequence} / {conditions} | {cells[0]} | {cells[1]} |" in plain


def test_table_two_from_a_run(routes_spec, tmp_path):
    from bench.report import table_two

    df = bench.run("orb", "gray", str(routes_spec), workers=0, out=tmp_path, progress=False, verbose=False)
    df.loc[df["query_index"] <= 2, "inliers"] = 0  # frames 1, 2 fail: from frame 1 (x=2) to frame 2 (x=4)
    dr = table_two([("gray", df)], (10,))
    assert dr.loc[("r1", "day-day"), (10, "gray")] == pytest.approx(2.0)




def test_plugin_file_runs_through_bench_run(routes_spec, tmp_path, capsys):
    plugin = tmp_path / "plugins" / "my_matcher.py"
    plugin.parent.mkdir()
    plugin.write_text(PLUGIN)
    rc = main(["run", "--plugin", str(plugin), "--matcher", "count-bright", "--matcher-opt", "threshold=170",
               "--dataset", str(routes_spec), "--workers", "2", "--out", str(tmp_path / "res"), "--quiet"])
    assert rc == 0
    (run_dir,) = (tmp_path / "res").iterdir()
    df = pd.read_csv(run_dir / "pairs.csv")
    from PIL import Image

    bright = [int((np.asarray(Image.open(routes_spec.parent / f"r1/day/00{k}.png").convert("L")) > 170).sum()) for k in (0, 1)]
    assert df["inliers"].iloc[0] == min(bright) > 0
    assert main(["list", "--plugin", str(plugin), "count-*"]) == 0
    assert "toy plugin" in capsys.readouterr().out


# ----------------------------------------------------------------------------- bad input


def test_missing_image_names_the_file(routes_spec, tmp_path):
    (routes_spec.parent / "r1/dusk/003.png").unlink()
    with pytest.raises(ImageError, match=r"r1/dusk/003.png: image file not found"):
        bench.run("orb", "gray", str(routes_spec), workers=0, out=tmp_path / "o", progress=False)
    assert not list((tmp_path / "o").glob("*/summary.*")) if (tmp_path / "o").exists() else True


def _pairs_spec(root: Path, img1: str, img2: str, extra: str = "") -> Path:
    spec = root / "p.toml"
    spec.write_text(f'name = "p"\nkind = "pairs"\nroot = "."\n{extra}\n[[pairs]]\nimage1 = "{img1}"\nimage2 = "{img2}"\n')
    return spec


def test_corrupt_16bit_and_gray_images(tmp_path):
    good = textured_rgb(64, 64)
    cv2.imwrite(str(tmp_path / "good.png"), good)
    (tmp_path / "bad.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    cv2.imwrite(str(tmp_path / "deep.png"), (good.astype(np.uint16) * 257))
    cv2.imwrite(str(tmp_path / "gray.png"), good[..., 0])
    for name, msg in (("bad.jpg", "cannot decode"), ("deep.png", "uint16 image"), ("gray.png", "single-channel")):
        # A pair whose image cannot be used fails alone, with the image error and the file named.
        with pytest.raises(PairFailures, match=f"ImageError: .*{name}: .*{msg}"):
            bench.run("orb", "gray", str(_pairs_spec(tmp_path, "good.png", name)), workers=0, out=tmp_path / "o",
                      progress=False)
    # Every pair failed: the run still writes its tables, which say so (bench table reads them).
    summaries = list((tmp_path / "o").glob("*/summary.md"))
    assert len(summaries) == 3 and all("1 failed pair(s) left out" in f.read_text() for f in summaries)


class TestExifOrientation:
    """A photo stored sideways with an EXIF orientation tag is read as a viewer shows it."""

    @pytest.mark.parametrize("orientation", range(1, 9))
    def test_same_pixels_as_pillows_exif_transpose(self, tmp_path, orientation):
        from PIL import Image, ImageOps

        from bench.images import read_rgb

        stored = textured_rgb(12, 20, seed=orientation)
        im = Image.fromarray(stored)
        exif = im.getexif()
        exif[0x0112] = orientation
        path = tmp_path / "photo.png"  # lossless, so the reference is byte-exact
        im.save(path, exif=exif)
        expected = np.asarray(ImageOps.exif_transpose(Image.open(path)).convert("RGB"))
        got = read_rgb(path)
        assert got.shape == ((12, 20, 3) if orientation < 5 else (20, 12, 3))
        np.testing.assert_array_equal(got, expected)
        assert orientation == 1 or not np.array_equal(got[: min(got.shape[0], 12), : min(got.shape[1], 12)],
                                                      stored[: min(got.shape[0], 12), : min(got.shape[1], 12)])

    def test_jpeg_rotated_90(self, tmp_path):
        from PIL import Image

        from bench.images import read_rgb

        im = Image.fromarray(textured_rgb(16, 24))
        exif = im.getexif()
        exif[0x0112] = 6  # rotate 90 degrees clockwise to display
        im.save(tmp_path / "p.jpg", exif=exif, quality=95)
        assert read_rgb(tmp_path / "p.jpg").shape == (24, 16, 3)


def test_different_sizes_need_a_resize_policy(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), textured_rgb(64, 64))
    cv2.imwrite(str(tmp_path / "b.png"), textured_rgb(64, 80))
    with pytest.raises(PairFailures, match="ImageError: .*differ in size.*resize"):
        bench.run("orb", "gray", str(_pairs_spec(tmp_path, "a.png", "b.png")), workers=0, out=tmp_path, progress=False)
    df = bench.run("orb", "gray", str(_pairs_spec(tmp_path, "a.png", "b.png", '[images]\nresize = "64x64"')),
                   workers=0, out=tmp_path, progress=False, verbose=False)
    assert (df["width"] == 64).all()


def test_small_and_black_images_give_zero_not_a_crash(tmp_path):
    cv2.imwrite(str(tmp_path / "tiny.png"), textured_rgb(64, 64)[:10, :10])
    cv2.imwrite(str(tmp_path / "black.png"), np.zeros((64, 64, 3), np.uint8))
    df = bench.run("orb", "gray", str(_pairs_spec(tmp_path, "tiny.png", "tiny.png")), workers=0, out=tmp_path,
                   progress=False, verbose=False)
    assert df["inliers"].iloc[0] == 0 and "smaller than the minimum" in df["warning"].iloc[0]
    df = bench.run("orb", "gray", str(_pairs_spec(tmp_path, "black.png", "black.png")), workers=0, out=tmp_path,
                   progress=False, verbose=False)
    assert df["inliers"].iloc[0] == 0


@pytest.mark.parametrize("body, message", [
    ('name = "x"\nroot = "."\n', "missing field 'kind'"),
    ('name = "x"\nkind = "pairs"\nroot = "."\npairs = 3\n', "field 'pairs' must be a list, got int"),
    ('name = "x"\nkind = "pairs"\nroot = "."\ndescripton = "typo"\n[[pairs]]\nimage1 = "a"\nimage2 = "b"\n',
     "unknown field 'descripton' \\(did you mean 'description'\\?\\)"),
    ('name = "x"\nkind = "pairz"\nroot = "."\n', "Did you mean: pairs"),
    ('name = "x"\nkind = "pairs"\nroot = "."\n[[pairs]]\nimage1 = "a"\n', "missing field 'image2'"),
    ('name = "x"\nkind = "routes"\nroot = "."\nroutes = ["a"]\nconditions = ["c"]\n[layout]\nimage = 5\nposes = "p"\n',
     "field 'layout.image' must be a string"),
])
def test_bad_specs_name_file_and_field(tmp_path, body, message):
    spec = tmp_path / "bad.toml"
    spec.write_text(body)
    with pytest.raises(ConfigError, match=message) as err:
        bench.dataset(str(spec))
    assert str(spec) in str(err.value)


def test_cli_errors_are_clear(tmp_path, capsys):
    assert main(["run", "--matcher", "sfit", "--dataset", "robotcar-pairs", "--out", str(tmp_path)]) == 2
    assert "Did you mean: sift" in capsys.readouterr().err
    assert main(["run", "--matcher", "orb", "--matcher-opt", "nfeatures=5", "--dataset", "robotcar-pairs",
                 "--out", str(tmp_path)]) == 2
    assert "Valid options: max_features" in capsys.readouterr().err


def test_shipped_robotcar_pairs_run(tmp_path):
    df = bench.run("orb", "gray", "robotcar-pairs", workers=0, out=tmp_path, progress=False, verbose=False, limit=1)
    assert df["height"].iloc[0] == 384 and df["matches"].iloc[0] > 0


def test_shipped_hpatches_has_ground_truth_metrics(tmp_path):
    df = bench.run("sift", "gray", "hpatches-pairs", workers=0, out=tmp_path, progress=False, verbose=False)
    dog = df[df["sequence"] == "v_dogman"].set_index("pair_id")
    # the easiest viewpoint pair agrees with its real homography; a wrong H scaling would not
    assert dog.loc["v_dogman/1-2", "gt_consistent"] > 0.7
    assert dog.loc["v_dogman/1-2", "gt_median_error_px"] < 1.5


def test_readme_plugin_example_runs(tmp_path):
    """The README's plugin example is complete: extract it, load it, run it."""
    import re

    readme = Path(__file__).resolve().parents[1] / "README.md"
    code = re.search(r"```python\n(# my_kaze.py\n.*?)```", readme.read_text(), re.DOTALL).group(1)
    assert len(code.strip().splitlines()) <= 25
    plugin = tmp_path / "my_kaze.py"
    plugin.write_text(code)
    cv2.imwrite(str(tmp_path / "a.png"), textured_rgb(96, 128, 1))
    img = cv2.imread(str(tmp_path / "a.png"))
    cv2.imwrite(str(tmp_path / "b.png"), np.roll(img, 3, axis=1))
    spec = _pairs_spec(tmp_path, "a.png", "b.png")
    assert main(["run", "--plugin", str(plugin), "--matcher", "kaze", "--dataset", str(spec), "--workers", "0",
                 "--out", str(tmp_path / "res"), "--quiet"]) == 0
    (run_dir,) = (tmp_path / "res").iterdir()
    assert pd.read_csv(run_dir / "pairs.csv")["inliers"].iloc[0] > 20


def test_changed_ground_truth_gets_a_new_run(tmp_path):
    """Editing a pairs spec's ground truth must not reuse the records scored against the old one."""
    import re

    import bench

    shipped = Path(__file__).resolve().parents[1] / "datasets_spec"
    src = (shipped / "hpatches-pairs.toml").read_text()
    src = re.sub(r'^root = .*$', f'root = "{(shipped / "data" / "hpatches").as_posix()}"', src, count=1, flags=re.MULTILINE)
    spec = tmp_path / "pairs.toml"

    def run_id(text):
        spec.write_text(text)
        return bench.run(matcher="orb", transform="gray", dataset=str(spec), workers=0, out=tmp_path / "r",
                         progress=False, verbose=False, limit=1).attrs["run_id"]

    first = run_id(src)
    assert run_id(src) == first
    identity = src.replace('gt = "homography"\ngt_file = "i_pool/H_1_2"\n', 'gt = "identity"\n', 1)
    assert identity != src
    assert run_id(identity) != first


def test_labels_say_what_trained_a_transform():
    from bench.report import column_labels, run_label

    def learned(matcher, name, objective="proxy", preset="quick", trained_for="orb", trained_on="synth", seed=0):
        return {"matcher": {"name": matcher}, "seed": seed, "dataset": {"name": "synth"},
                "transform": {"name": name, "weights": {"trained_for": trained_for, "trained_on": trained_on,
                                                        "preset": preset, "objective": objective, "epoch": 2}}}

    own = learned("orb", "mlp-e")
    transfer = learned("orb", "mlp-e", trained_for="viso2")
    direct = learned("sift", "sumlog-e", "direct", trained_for="kornia-sift")
    fixed = {"matcher": {"name": "sift"}, "transform": {"name": "gray"}}  # no weights: TOML has no None
    # every learned column in full, even trained for the front end and data it is scored on
    assert run_label(own) == "mlp-e[proxy,quick]@orb/synth"
    assert run_label(transfer) == "mlp-e[proxy,quick]@viso2/synth"
    assert run_label(direct) == "sumlog-e[direct,quick]@kornia-sift/synth"
    assert run_label(fixed) == "gray"
    assert run_label(own, "mine") == "mine[proxy,quick]@orb/synth"  # a grid's label for the transform
    # a training that changed the preset's schedule lists what it changed
    cut = learned("sift", "sumlog-e", "direct", trained_for="kornia-sift")
    cut["transform"]["weights"]["departures"] = {"epochs": 1, "batch_size": 4, "encoder_size": [24, 32], "lr": 0.0005}
    assert run_label(cut) == "sumlog-e[direct,quick:epochs=1,batch_size=4,encoder_size=24x32,lr=0.0005]@kornia-sift/synth"
    # weights of an older version recorded less: what is known is shown
    old = {"matcher": {"name": "orb"}, "transform": {"name": "mlp-e", "weights": {"trained_for": "viso2"}}}
    assert run_label(old) == "mlp-e@viso2"
    assert column_labels([own, transfer]) == ["mlp-e[proxy,quick]@orb/synth", "mlp-e[proxy,quick]@viso2/synth"]
    assert column_labels([transfer, fixed]) == ["orb/mlp-e[proxy,quick]@viso2/synth", "sift/gray"]
    assert column_labels([own, learned("orb", "mlp-e", seed=1)]) == ["mlp-e[proxy,quick]@orb/synth s0",
                                                                       "mlp-e[proxy,quick]@orb/synth s1"]
    assert column_labels([fixed, fixed, fixed]) == ["gray", "gray (2)", "gray (3)"]


def test_resize_policy_reads_back_as_runs_record_it():
    from bench.images import ResizePolicy

    assert ResizePolicy.from_record({"size": [192, 640], "width_multiple": 1}) == ResizePolicy((192, 640))
    assert ResizePolicy.from_record({"height": 384, "width_multiple": 8}) == ResizePolicy(None, 384, 8)
    assert ResizePolicy.from_record({"size": "none", "height": "none", "width_multiple": 1}) == ResizePolicy()  # 0.2
