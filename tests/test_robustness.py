"""Runs survive faulty plugins, bad input and concurrent use, and never report a wrong
number silently (issue 12): per-pair failures, MatchResult checks at the harness
boundary, dead workers, run identity of plugin code, the run folder's lock and tail."""

import io
import json
import os
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

import bench
from bench.cli import main
from bench.config import ConfigError
from bench.matching import MatchResult
from bench.store import PairFailures
from bench.validation import MatchResultError, check_match_result
from tests.conftest import textured_rgb

FAULTY = '''
import os
import numpy as np
from bench.matching import Matcher, MatchResult
from bench.registry import register

@register("matcher", "faulty")
class Faulty(Matcher):
    """Counts a fixed grid of points as matches; misbehaves on images marked white at (0, 0)."""
    description = "test plugin that fails on purpose"
    default_conf = {"fault": "raise", "marker": ""}

    def _match(self, img1, img2):
        pts = np.stack(np.meshgrid(np.arange(8.0, 40.0, 4), np.arange(8.0, 40.0, 4)), -1).reshape(-1, 2)
        good = MatchResult.from_point_matches(pts, pts, np.arange(len(pts)) % 2 == 0)
        marked = img2[0, 0] == 255 and (not self.conf["marker"] or os.path.exists(self.conf["marker"]))
        if not marked:
            return good
        fault = self.conf["fault"]
        if fault == "raise":
            raise RuntimeError("plugin bug on this pair")
        if fault == "keyerror":
            return {}["missing"]
        if fault == "kill":
            os.kill(os.getpid(), 9)
        if fault == "none":
            return None
        if fault == "tuple":
            return good.keypoints1, good.keypoints2
        if fault == "nan":
            good.keypoints1[3] = np.nan
        if fault == "intmask":
            good.inlier_mask = good.inlier_mask.astype(np.int64) * 7
        if fault == "shortmask":
            good.inlier_mask = good.inlier_mask[:-1]
        if fault == "outside":
            good.keypoints2[0] = (500.0, 10.0)
        if fault == "badindex":
            good.matches[0, 1] = len(good.keypoints2)
        if fault == "exit":
            raise SystemExit(3)
        if fault == "interrupt":
            raise KeyboardInterrupt("plugin's own")
        if fault == "hang":  # a plugin that never returns
            import time
            time.sleep(1000)
        if fault == "sigint":  # a real Ctrl-C reaching the process that runs the pair
            import signal, time
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(5)
        return good


import torch
from bench.transform_base import Transform


@register("transform", "faulty-t")
class FaultyTransform(Transform):
    """Luma; on a marked pair (second image white at (0, 0)) the output ``fault`` names."""
    description = "test transform that misbehaves on purpose"
    default_conf = {"fault": "nan"}

    def forward(self, rgb1, rgb2):
        if self.conf["fault"] == "everywhere":
            raise RuntimeError("transform bug on every pair")
        g1, g2 = (x.mean(dim=1, keepdim=True) for x in (rgb1, rgb2))
        if not bool((rgb2[0, :, 0, 0] == 1).all()):
            return g1, g2
        fault = self.conf["fault"]
        if fault == "nan":
            g2 = g2.clone()
            g2[..., 5, 5] = float("nan")
        if fault == "range":
            g2 = g2 * 300  # forgot to rescale: would be clipped to mostly white
        if fault == "rgb":
            g2 = rgb2  # three channels: the red one would be used
        if fault == "constant":
            g2 = torch.full_like(g2, 0.5)
        if fault == "single":
            return g2
        return g1, g2


@register("transform", "faulty-u8")
class FaultyUint8(Transform):
    """An apply_uint8 override that returns the wrong dtype or size on a marked pair."""
    description = "test transform, integer path"
    default_conf = {"fault": "int64"}

    def apply_uint8(self, img1, img2):
        g1, g2 = img1.mean(axis=2).astype(np.uint8), img2.mean(axis=2).astype(np.uint8)
        if img2[0, 0, 0] != 255:
            return g1, g2
        if self.conf["fault"] == "int64":
            return g1, g2.astype(np.int64)
        if self.conf["fault"] == "small":
            return g1, g2[:-1]
        return g1, g2
'''

PAIRS = 4
BAD = 2  # index of the pair whose second image is marked


def write_pairs(root: Path, n: int = PAIRS, bad: int = BAD) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    lines = ['name = "fx"', 'kind = "pairs"', 'root = "."']
    for i in range(n):
        a, b = textured_rgb(48, 48, seed=2 * i), textured_rgb(48, 48, seed=2 * i + 1)
        a[0, 0] = 0
        b[0, 0] = 255 if i == bad else 0
        cv2.imwrite(str(root / f"a{i}.png"), a)
        cv2.imwrite(str(root / f"b{i}.png"), b)
        lines += ["[[pairs]]", f'id = "p{i}"', f'sequence = "s{i % 2}"', f'image1 = "a{i}.png"', f'image2 = "b{i}.png"']
    spec = root / "fx.toml"
    spec.write_text("\n".join(lines) + "\n")
    return spec


@pytest.fixture
def faulty(tmp_path):
    plugin = tmp_path / "faulty.py"
    plugin.write_text(FAULTY)
    return plugin, write_pairs(tmp_path / "data")


def _run(plugin, spec, out, **kw):
    return bench.run("faulty", "gray", str(spec), workers=kw.pop("workers", 0), out=out, progress=False,
                     verbose=False, plugins=(str(plugin),), **kw)


class TestOneBadPair:
    def test_other_pairs_evaluated_and_failure_recorded(self, faulty, tmp_path):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match=r"1 of 4 pairs failed.*pair p2 \(faulty x gray\): RuntimeError: plugin bug") as err:
            _run(plugin, spec, tmp_path / "out")
        table = err.value.table
        run_dir = Path(table.attrs["run_dir"])
        df = pd.read_csv(run_dir / "pairs.csv", keep_default_na=False, na_values=[""])
        assert list(df["pair_id"]) == ["p0", "p1", "p2", "p3"]
        ok = df[df["pair_id"] != "p2"]
        assert (ok["inliers"] == 32).all() and ok["error"].isna().all()
        assert df.loc[df["pair_id"] == "p2", "error"].item() == "RuntimeError: plugin bug on this pair"
        assert np.isnan(df.loc[df["pair_id"] == "p2", "inliers"].item())
        errors = (run_dir / "errors.txt").read_text()
        assert "pair p2" in errors and "matcher faulty, transform gray" in errors and "b2.png" in errors
        assert "Traceback" in errors and 'raise RuntimeError("plugin bug on this pair")' in errors
        recs = [json.loads(line) for line in (run_dir / "pairs.jsonl").read_text().splitlines()]
        bad = [r for r in recs if r.get("error")]
        assert len(bad) == 1 and bad[0]["pair_id"] == "p2" and "Traceback" in bad[0]["traceback"]
        summary = pd.read_csv(run_dir / "summary.csv").set_index("sequence")
        # p2 is in sequence s0 with p0: one evaluated, one failed; s1 has no failure
        assert (summary.loc["s0", "n"], summary.loc["s0", "failed"]) == (1, 1)
        assert (summary.loc["s1", "n"], summary.loc["s1", "failed"]) == (2, 0)
        assert "1 failed pair(s) left out" in (run_dir / "summary.md").read_text()
        assert json.loads((run_dir / "provenance.json").read_text())["pairs_failed"] == 1

    def test_rerun_retries_only_the_failed_pairs(self, faulty, tmp_path):
        plugin, spec = faulty
        marker = tmp_path / "still-broken"
        marker.touch()
        with pytest.raises(PairFailures):
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "raise", "marker": str(marker)})
        marker.unlink()  # the cause goes away (a file fixed, a disk remounted): same config
        df = _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "raise", "marker": str(marker)})
        run_dir = Path(df.attrs["run_dir"])
        prov = json.loads((run_dir / "provenance.json").read_text())
        assert (prov["pairs_evaluated"], prov["pairs_reused"], prov["pairs_failed"]) == (1, 3, 0)
        assert (df["inliers"] == 32).all() and "error" not in df
        assert not (run_dir / "errors.txt").exists()

    def test_cli_exits_non_zero_and_fail_fast_stops(self, faulty, tmp_path, capsys):
        plugin, spec = faulty
        base = ["run", "--plugin", str(plugin), "--matcher", "faulty", "--dataset", str(spec), "--workers", "0",
                "--quiet"]
        assert main(base + ["--out", str(tmp_path / "a")]) == 1
        err = capsys.readouterr().err
        assert "1 of 4 pairs failed" in err and "errors.txt" in err
        assert main(base + ["--out", str(tmp_path / "b"), "--fail-fast"]) == 1
        assert "stopped at the first failed pair (--fail-fast)" in capsys.readouterr().err
        (run_dir,) = (tmp_path / "b").iterdir()
        recs = (run_dir / "pairs.jsonl").read_text().splitlines()
        assert len(recs) == 3 and json.loads(recs[-1])["pair_id"] == "p2"  # p3 never started
        assert not (run_dir / "summary.md").exists()

    @pytest.mark.parametrize("fault, message", [
        ("keyerror", "KeyError: 'missing'"),
        ("none", "MatchResultError: matcher 'faulty' returned NoneType"),
        ("tuple", "MatchResultError: matcher 'faulty' returned tuple"),
        ("nan", r"1 non-finite keypoints1 \(first: row 3"),
        ("intmask", "inlier_mask of dtype int64"),
        ("shortmask", r"inlier_mask .* shape \(63,\); expected a boolean array of shape \(64,\)"),
        ("outside", "1 keypoints2 outside the 48x48 image"),
        ("badindex", "match 0 index 64 out of range for 64 keypoints2"),
    ])
    def test_bad_results_fail_their_pair_with_the_reason(self, faulty, tmp_path, fault, message):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="pair p2") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": fault})
        (rec,) = err.value.failed
        assert rec["pair_id"] == "p2"
        assert __import__("re").search(message, rec["error"]), rec["error"]
        assert (err.value.table["error"].notna()).sum() == 1

    @pytest.mark.slow
    def test_a_pair_that_never_returns_times_out(self, faulty, tmp_path):
        import time

        plugin, spec = faulty
        t0 = time.monotonic()
        with pytest.raises(PairFailures, match="1 of 4 pairs failed") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "hang"}, workers=2, pair_timeout=2)
        assert time.monotonic() - t0 < 120
        (rec,) = err.value.failed
        assert rec["pair_id"] == "p2" and rec["error"] == ("PairTimeout: still running after 2 s; its worker process "
                                                           "was stopped and replaced")
        df = err.value.table.set_index("pair_id")
        assert (df.drop(index="p2")["inliers"] == 32).all()  # p3, after it in the same unit, too

    @pytest.mark.slow
    def test_dead_worker_among_several_units_blames_only_its_pair(self, tmp_path):
        plugin = tmp_path / "faulty.py"
        plugin.write_text(FAULTY)
        spec = write_pairs(tmp_path / "data", n=20, bad=10)  # units of 8 on 2 workers: two in flight at once
        with pytest.raises(PairFailures, match="1 of 20 pairs failed") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "kill"}, workers=2)
        df = err.value.table.set_index("pair_id")
        assert df["error"].notna().sum() == 1 and df.loc["p10", "error"].startswith("WorkerDied: the worker process "
                                                                                     "died (signal SIGKILL)")
        assert (df.drop(index="p10")["inliers"] == 32).all()

    def test_bad_pair_timeout_is_an_argument_error(self, faulty, tmp_path, capsys):
        _, spec = faulty
        assert main(["run", "--dataset", str(spec), "--pair-timeout", "-1", "--out", str(tmp_path / "o")]) == 2
        assert capsys.readouterr().err == "error: --pair-timeout -1.0: expected seconds > 0, or 0 for no limit\n"

    @pytest.mark.parametrize("value", ["-1", "nan"])
    @pytest.mark.parametrize("held", [False, True])
    def test_bad_lock_timeout_is_an_argument_error_as_the_pair_timeout_is(self, faulty, tmp_path, capsys, value,
                                                                          held):
        """Issue 39: --lock-timeout -1 meant "no limit" while printing "(at most -1 s)"; nan
        was accepted when the folder was free and failed without naming the option when held."""
        import contextlib

        from bench.store import RunStore

        _, spec = faulty
        out = tmp_path / "o"
        args = ["run", "--dataset", str(spec), "--workers", "0", "--quiet", "--out", str(out)]
        holding = contextlib.nullcontext()
        if held:  # the run folder held by another run of the same config
            assert main(args) == 0
            (run_dir,) = out.iterdir()
            holding = RunStore(out, run_dir.name, {}, "").lock(wait=False)
            capsys.readouterr()
        with holding:
            assert main([*args, "--lock-timeout", value]) == 2
        assert capsys.readouterr().err == f"error: --lock-timeout {float(value)}: expected seconds > 0, or 0 for no limit\n"
        assert held or not out.exists()

    def test_one_worker_is_a_worker_process(self, faulty, tmp_path):
        # --workers 1 once ran in the main process, so a plugin's segfault or os._exit ended
        # the whole run silently; 0 is the in-process (debugger) mode.
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="1 of 4 pairs failed") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "kill"}, workers=1)
        df = err.value.table.set_index("pair_id")
        assert df.loc["p2", "error"].startswith("WorkerDied: the worker process died (signal SIGKILL)")
        assert (df.drop(index="p2")["inliers"] == 32).all()

    def test_dead_worker_is_replaced(self, faulty, tmp_path):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="WorkerDied: the worker process died \\(signal SIGKILL\\)") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "kill"}, workers=2)
        df = err.value.table.set_index("pair_id")
        assert df["error"].notna().tolist() == [False, False, True, False]
        assert (df.drop(index="p2")["inliers"] == 32).all()


class TestPluginExitsAndInterrupts:
    """A plugin's sys.exit() or KeyboardInterrupt fails its pair; a real Ctrl-C stops the run."""

    # 0: in this process; 1: in a worker process
    @pytest.mark.parametrize("workers", [0, 1])
    @pytest.mark.parametrize("fault, message", [("exit", "SystemExit: 3"),
                                                ("interrupt", "KeyboardInterrupt: plugin's own")])
    def test_recorded_as_a_failed_pair(self, faulty, tmp_path, fault, message, workers):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="1 of 4 pairs failed") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": fault}, workers=workers)
        (rec,) = err.value.failed
        assert rec["pair_id"] == "p2" and rec["error"] == message
        df = err.value.table.set_index("pair_id")
        assert (df.drop(index="p2")["inliers"] == 32).all()

    def test_a_real_ctrl_c_still_stops_the_run(self, faulty, tmp_path):
        plugin, spec = faulty
        with pytest.raises(KeyboardInterrupt):
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "sigint"}, workers=0)
        (run_dir,) = (tmp_path / "out").iterdir()
        kept = [json.loads(line)["pair_id"] for line in (run_dir / "pairs.jsonl").read_text().splitlines()]
        assert kept == ["p0", "p1"]  # the pairs before the interrupted one, and no error record for it


class _Flattening:
    """A transform whose integer path turns every image black."""

    def apply_uint8(self, img1, img2):
        return np.zeros(img1.shape[:2], np.uint8), np.zeros(img2.shape[:2], np.uint8)


class TestTransformOutput:
    """Transform output is checked where it enters the harness, as a MatchResult is."""

    @pytest.mark.parametrize("transform, fault, message", [
        ("faulty-t", "nan", r"transform 'faulty-t' returned 1 non-finite value\(s\) \(NaN or inf\) of 2304 in gray2"),
        ("faulty-t", "range", r"returned gray2 with values in \[\d.*\]; expected \[0, 1\]"),
        ("faulty-t", "rgb", r"returned gray2 of shape \(1, 3, 48, 48\) for a 48x48 image; expected \(1, 1, 48, 48\)"),
        ("faulty-t", "single", "returned Tensor; a transform returns a pair \\(gray1, gray2\\)"),
        ("faulty-u8", "int64", r"gray2 of shape \(48, 48\) dtype int64 from apply_uint8 .* expected \(48, 48\) uint8"),
        ("faulty-u8", "small", r"gray2 of shape \(47, 48\) dtype uint8 from apply_uint8 for a 48x48 image"),
    ])
    def test_bad_output_fails_its_pair_with_the_reason(self, faulty, tmp_path, transform, fault, message):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="1 of 4 pairs failed") as err:
            bench.run("faulty", transform, str(spec), workers=0, out=tmp_path / "out", progress=False, verbose=False,
                      plugins=(str(plugin),), transform_conf={"fault": fault}, matcher_conf={"fault": "none"})
        (rec,) = err.value.failed
        assert rec["pair_id"] == "p2" and rec["error"].startswith("TransformOutputError: ")
        assert __import__("re").search(message, rec["error"]), rec["error"]

    def test_constant_output_of_a_textured_image_is_a_warning(self, faulty, tmp_path):
        plugin, spec = faulty
        df = bench.run("faulty", "faulty-t", str(spec), workers=0, out=tmp_path / "out", progress=False,
                       verbose=False, plugins=(str(plugin),), transform_conf={"fault": "constant"},
                       matcher_conf={"fault": "none"} | {"marker": str(tmp_path / "absent")})
        warn = df.set_index("pair_id")["warning"].fillna("")
        assert warn["p2"] == ("transform 'faulty-t' turned image 2 into a constant gray 128: no feature can be found "
                              "in it (a degenerate transform or checkpoint?)")
        assert (warn.drop(index="p2") == "").all()

    @pytest.mark.parametrize("transform", ["gray", "sumlog-fixed", "clahe"])
    def test_a_flat_coloured_image_is_no_transforms_fault(self, transform):
        """Issue 39: a flat-coloured input (one colour, its channels unequal) got the
        warning that blames the transform; docs/cli.md says it is for textured images."""
        import warnings

        from bench.pair_worker import apply_transform

        flat = np.empty((32, 40, 3), np.uint8)
        flat[:] = (200, 30, 90)
        textured = textured_rgb(32, 40, seed=1)
        t = bench.transform(transform)
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any warning fails the test
            g1, g2 = apply_transform(t, textured, flat, transform)
        assert g2.min() == g2.max() and g1.min() != g1.max()  # the flat image's gray is flat, as it should be
        # a textured image turned flat still warns (test_constant_output_of_a_textured_image_is_a_warning end to end)
        with pytest.warns(UserWarning, match=r"turned image 1 into a constant gray 0: no feature can be found in it \(a "
                                             r"degenerate transform or checkpoint\?\)"):
            apply_transform(_Flattening(), textured, flat, "flattening")

    def test_valid_outputs_pass_unchanged(self):
        import torch

        from bench.validation import TransformOutputError, check_transform_output

        rgb = np.zeros((4, 5, 3), np.uint8)
        pair = (torch.rand(1, 1, 4, 5), torch.ones(1, 1, 4, 5) + 5e-5)  # float32 rounding above 1 is tolerated
        assert check_transform_output(pair, rgb, rgb, "t") == pair
        with pytest.raises(TransformOutputError, match=r"gray2 with values in \[1\.001, 1\.001\]; expected \[0, 1\]"):
            check_transform_output((pair[0], torch.ones(1, 1, 4, 5) + 1e-3), rgb, rgb, "t")
        grays = (np.zeros((4, 5), np.uint8), np.zeros((4, 5), np.uint8))
        assert check_transform_output(grays, rgb, rgb, "t") == grays
        with pytest.raises(TransformOutputError, match="gray1 as list; expected a float tensor"):
            check_transform_output(([0], grays[1]), rgb, rgb, "t")


class TestTableInput:
    """`bench table` reads only whole, numeric pairs tables, and says when runs differ in their pairs."""

    @pytest.fixture
    def run_dir(self, faulty, tmp_path):
        plugin, spec = faulty
        return Path(_run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "none", "marker": "absent"},
                         workers=0).attrs["run_dir"])

    def test_a_whole_run_gives_a_table(self, run_dir, capsys):
        assert main(["table", str(run_dir)]) == 0
        # one run: the row's 2 pairs, and nothing to compare, so nothing bold
        out = capsys.readouterr().out
        assert "over 2 pairs per row" in out and "| s0 / - | 32 (0) |" in out

    @pytest.mark.parametrize("value", ["", " ", ",", " , "])
    def test_an_empty_metrics_selection_is_refused(self, run_dir, capsys, value):
        """Issue 39: ``--metrics ''`` exited 0 and printed nothing."""
        assert main(["table", str(run_dir), "--metrics", value]) == 2
        out, err = capsys.readouterr()
        assert out == "" and err == (f"error: --metrics {value!r}: no table chosen; choose one or more of inliers, "
                                     "verified, pose (comma-separated), or all\n")
        assert main(["table", "no-such-run", "--metrics", ""]) == 2  # checked before any folder is read
        assert "no table chosen" in capsys.readouterr().err
        from bench.report import tables

        with pytest.raises(ConfigError, match="--metrics: no table chosen"):
            tables([], metrics=())

    def test_pairs_csv_cut_in_half_is_refused(self, run_dir, capsys):
        csv = run_dir / "pairs.csv"
        data = csv.read_bytes()
        csv.write_bytes(data[: len(data) // 2])
        assert main(["table", str(run_dir)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {csv}: ") and "but the run evaluated 4 pairs (config.toml): the file is " \
            "incomplete; rerun the same `python -m bench run` command to rewrite it" in err, err

    def test_a_non_numeric_cell_names_row_and_column(self, run_dir, capsys):
        csv = run_dir / "pairs.csv"
        df = pd.read_csv(csv, dtype=str, keep_default_na=False)
        df.loc[2, "inliers"] = "32x"
        df.to_csv(csv, index=False)
        assert main(["table", str(run_dir)]) == 2
        err = capsys.readouterr().err
        assert err.strip() == (f"error: {csv}: row 4 (pair p2), column 'inliers': '32x' is not a number; rerun the "
                               "same `python -m bench run` command to rewrite it")

    def test_runs_of_different_pairs_are_named(self, faulty, run_dir, tmp_path, capsys):
        plugin, spec = faulty
        short = Path(_run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "none", "marker": "absent"},
                          workers=0, limit=3).attrs["run_dir"])
        capsys.readouterr()
        assert main(["table", str(run_dir), str(short)]) == 0
        err = capsys.readouterr().err
        assert err.strip() == (f"warning: runs on dataset 'fx' evaluated different pairs: {run_dir} (4 pairs), {short} "
                               "(3 pairs, --limit 3); their cells average different pairs, so they are not comparable")
        assert main(["table", str(run_dir), str(run_dir)]) == 0
        assert capsys.readouterr().err == ""


def _with_ground_truth(spec: Path, gt: str, text: str, pair: int = 1) -> Path:
    """The spec with pair ``pair`` given ground truth ``gt`` read from a file holding ``text``."""
    (spec.parent / "gt.txt").write_text(text)
    body = spec.read_text().replace(f'id = "p{pair}"', f'id = "p{pair}"\ngt = "{gt}"\ngt_file = "gt.txt"')
    spec.write_text(body)
    return spec


class TestGroundTruthUpFront:
    """Ground-truth files are read before any matching, and their points must lie in the images."""

    def test_malformed_file_fails_before_matching(self, faulty, tmp_path, capsys):
        plugin, spec = faulty
        _with_ground_truth(spec, "homography", "1 0 0\n0 1 0\n")
        assert main(["run", "--plugin", str(plugin), "--matcher", "faulty", "--dataset", str(spec), "--quiet",
                     "--workers", "0", "--out", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert err.strip().endswith("gt.txt: 6 numbers; expected 9 (a 3x3 homography, row-major). Is the file cut "
                                    "short?") and err.startswith("error: "), err
        assert not list((tmp_path / "out").glob("*/pairs.jsonl"))  # no pair was evaluated

    def test_points_outside_the_image_are_refused(self, faulty, tmp_path):
        plugin, spec = faulty
        # Ten clicks of the 48x48 images written at twice the scale.
        clicks = [(3, 5, 1), (40, 9, -2), (22, 31, 3), (9, 44, 0), (35, 38, -1), (17, 12, 2), (44, 27, -3),
                  (28, 20, 1), (6, 25, 4), (38, 3, -2)]  # (x, y, disparity): varied depths determine F
        text = "".join(f"{2 * x} {2 * y} {2 * x + 2 * d} {2 * y}\n" for x, y, d in clicks)
        _with_ground_truth(spec, "correspondences", text)
        with pytest.raises(ConfigError, match=r"gt\.txt: 8 of 10 points of image 1 lie outside it \(.*a1\.png is 48x48; "
                                              r"first: row 2, \(80, 18\)\); correspondences are pixels of the images "
                                              r"as stored: is the file for another scale\?"):
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "none"})
        text = "".join(f"{x} {y} {x + d} {y}\n" for x, y, d in clicks)  # the right scale: accepted
        df = _run(plugin, _with_ground_truth(write_pairs(tmp_path / "data2", bad=-1), "correspondences", text),
                  tmp_path / "out2")
        assert df.set_index("pair_id")["gt_consistent"].notna().tolist() == [False, True, False, False]


class TestEveryPairFailed:
    def test_pairs_csv_and_summary_are_written_and_readable(self, faulty, tmp_path, capsys):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="4 of 4 pairs failed"):
            bench.run("faulty", "faulty-t", str(spec), workers=0, out=tmp_path / "out", progress=False, verbose=False,
                      plugins=(str(plugin),), transform_conf={"fault": "everywhere"})
        (run_dir,) = (tmp_path / "out").iterdir()
        df = pd.read_csv(run_dir / "pairs.csv")
        assert df["pair_id"].tolist() == ["p0", "p1", "p2", "p3"] and df["error"].notna().all()
        summary = pd.read_csv(run_dir / "summary.csv").set_index("sequence")
        assert summary["failed"].to_dict() == {"s0": 2, "s1": 2} and summary["n"].to_dict() == {"s0": 0, "s1": 0}
        capsys.readouterr()
        assert main(["table", str(run_dir)]) == 0
        out = capsys.readouterr().out
        assert "over 0 pairs per row" in out and "| s0 / - | - |" in out and "faulty-t: 4 failed pair(s) left out of these numbers" in out


class TestCheckMatchResult:
    def test_a_valid_result_passes(self):
        r = MatchResult.from_point_matches(np.array([[0.0, 0.0], [31.5, 15.0]]), np.array([[1.0, 1.0], [2.0, 2.0]]),
                                           np.array([True, False]))
        assert check_match_result(r, (16, 32), (16, 32), "m") is r
        assert check_match_result(MatchResult.empty(), (16, 32), (16, 32), "m").num_inliers == 0

    def test_integer_mask_would_have_miscounted(self):
        r = MatchResult.from_point_matches(np.zeros((3, 2)), np.zeros((3, 2)), np.ones(3, bool))
        r.inlier_mask = np.array([0, 2, 0])  # np.count_nonzero says 1; as indices it selects rows 0, 2, 0
        with pytest.raises(MatchResultError, match="inlier_mask of dtype int64"):
            check_match_result(r, (8, 8), (8, 8), "m")

    def test_float_matches_are_refused(self):
        r = MatchResult.from_point_matches(np.zeros((2, 2)), np.zeros((2, 2)), np.ones(2, bool))
        r.matches = r.matches.astype(float)
        with pytest.raises(MatchResultError, match="integer array"):
            check_match_result(r, (8, 8), (8, 8), "m")


class TestRunIdentity:
    def test_editing_a_plugin_file_gives_a_new_run(self, faulty, tmp_path):
        plugin, spec = faulty
        first = _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "none", "marker": "/nonexistent"})
        plugin.write_text(FAULTY.replace("np.arange(len(pts)) % 2 == 0", "np.arange(len(pts)) % 4 == 0"))
        second = _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "none", "marker": "/nonexistent"})
        assert second.attrs["run_id"] != first.attrs["run_id"]
        assert (first["inliers"] == 32).all() and (second["inliers"] == 16).all()  # not the stale records
        prov = json.loads((Path(second.attrs["run_dir"]) / "provenance.json").read_text())
        assert prov["plugins"]["matcher"]["module"] == "bench_plugin_faulty"
        assert len(prov["plugins"]["matcher"]["code_sha1"]) == 12
        assert "third_party_packages" in prov["plugins"]

    def test_editing_a_helper_of_a_plugin_file_gives_a_new_run(self, tmp_path, monkeypatch):
        folder = tmp_path / "plugins"
        folder.mkdir()
        (folder / "grid_helper.py").write_text("STEP = 4\n")
        (folder / "helped.py").write_text(FAULTY.replace('"faulty"', '"helped"').replace(
            "import os\n", "import os\nimport grid_helper\n", 1))
        monkeypatch.syspath_prepend(str(folder))
        spec = write_pairs(tmp_path / "data")
        run = lambda: bench.run("helped", "gray", str(spec), workers=0, out=tmp_path / "out", progress=False,
                                verbose=False, plugins=(str(folder / "helped.py"),),
                                matcher_conf={"fault": "none", "marker": "/nonexistent"}).attrs["run_id"]
        first = run()
        (folder / "grid_helper.py").write_text("STEP = 8\n")
        assert run() != first

    def test_editing_a_module_a_package_plugin_imports_gives_a_new_run(self, tmp_path, monkeypatch):
        from bench.identity import code_identity

        pkg = tmp_path / "pkgroot" / "mymatchers"
        (pkg / "sub").mkdir(parents=True)
        (pkg / "__init__.py").write_text("")
        (pkg / "sub" / "__init__.py").write_text("")
        (pkg / "_glue.py").write_text("RATIO = 0.8\n")
        (pkg / "sub" / "deep.py").write_text("STEP = 1\n")
        (pkg / "_unused.py").write_text("X = 1\n")
        # _glue at module level, sub.deep inside a function through a relative import
        (pkg / "m.py").write_text(FAULTY.replace('"faulty"', '"pkg-faulty"').replace(
            "import os\n", "import os\nfrom mymatchers._glue import RATIO\n\n\ndef _late():\n    from .sub import deep\n", 1))
        monkeypatch.syspath_prepend(str(tmp_path / "pkgroot"))
        bench.registry.load_plugin("mymatchers.m")
        ident = lambda: code_identity("matcher", "pkg-faulty")
        before = ident()
        assert before["module"] == "mymatchers.m" and before["code_files"] == 5  # __init__, sub/__init__, m, _glue, deep
        (pkg / "_unused.py").write_text("X = 2\n")  # not imported: the plugin's code is unchanged
        assert ident() == before
        (pkg / "_glue.py").write_text("RATIO = 0.7\n")
        after_glue = ident()
        assert after_glue["code_sha1"] != before["code_sha1"]
        (pkg / "sub" / "deep.py").write_text("STEP = 2\n")
        assert ident()["code_sha1"] != after_glue["code_sha1"]

    def test_a_package_that_imports_by_computed_name_counts_whole(self, tmp_path, monkeypatch):
        from bench.identity import code_identity

        pkg = tmp_path / "pkgroot" / "dynmatchers"
        pkg.mkdir(parents=True)
        (pkg / "__init__.py").write_text("")
        (pkg / "_other.py").write_text("X = 1\n")
        (pkg / "m.py").write_text(FAULTY.replace('"faulty"', '"dyn-faulty"').replace(
            "import os\n", "import importlib\nimport os\n", 1))
        monkeypatch.syspath_prepend(str(tmp_path / "pkgroot"))
        bench.registry.load_plugin("dynmatchers.m")
        before = code_identity("matcher", "dyn-faulty")
        assert before["code_files"] == 3
        (pkg / "_other.py").write_text("X = 2\n")
        assert code_identity("matcher", "dyn-faulty")["code_sha1"] != before["code_sha1"]

    def test_built_in_identity_covers_what_the_plugin_imports_and_no_more(self):
        from bench.identity import plugin_code_files
        from bench.registry import get

        root = Path(__file__).resolve().parents[1]
        names = lambda kind, name: {f.relative_to(root).as_posix() for f in plugin_code_files(get(kind, name))}
        assert names("matcher", "orb") == {"matchers/__init__.py", "matchers/orb.py", "matchers/_opencv.py"}
        viso2 = names("matcher", "viso2")
        assert {"matchers/viso2/__init__.py", "matchers/viso2/pipeline.py", "matchers/viso2/ransac.py",
                "matchers/viso2/delaunay.py"} <= viso2
        assert not any(n.startswith("matchers/viso2/") for n in names("matcher", "sift"))
        assert "transforms/gray.py" in names("transform", "clahe") and "transforms/mlp.py" not in names("transform", "clahe")


class TestDataIdentity:
    """Images are identified by content; digests are cached by path, size, mtime, inode and ctime."""

    def test_same_size_same_mtime_new_content_gives_a_new_run(self, faulty, tmp_path):
        plugin, spec = faulty
        kw = {"matcher_conf": {"fault": "none", "marker": "/nonexistent"}}
        image = spec.parent / "a1.png"
        uncompressed = [cv2.IMWRITE_PNG_COMPRESSION, 0]  # a PNG's size then depends on its shape only
        cv2.imwrite(str(image), cv2.imread(str(image)), uncompressed)
        first = _run(plugin, spec, tmp_path / "out", **kw)
        st = image.stat()
        cv2.imwrite(str(image), 255 - cv2.imread(str(image)), uncompressed)
        os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns))  # and the old modification time
        assert (image.stat().st_size, image.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
        second = _run(plugin, spec, tmp_path / "out", **kw)
        assert second.attrs["run_id"] != first.attrs["run_id"]

    def test_digest_cache_is_used_until_the_file_changes(self, tmp_path):
        import hashlib

        from bench.datasets import cache

        f = tmp_path / "img.bin"
        f.write_bytes(b"abc")
        assert cache.file_digests([f]) == {str(f): hashlib.sha1(b"abc").hexdigest()}
        stored = json.loads((cache.cache_dir() / cache.DIGEST_CACHE).read_text())
        assert stored[str(f.resolve())][:2] == [3, f.stat().st_mtime_ns]
        cache._digests[str(f.resolve())][4] = "cached"  # unchanged file: the cache answers
        assert cache.file_digests([f]) == {str(f): "cached"}
        st = f.stat()
        f.write_bytes(b"xyz")
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size and mtime; ctime moved
        assert cache.file_digests([f]) == {str(f): hashlib.sha1(b"xyz").hexdigest()}

    def test_installed_package_is_identified_by_name_and_version(self, monkeypatch):
        from bench import identity

        monkeypatch.setattr(identity, "_distributions", lambda: {"matchers": ["matchbench", "numpy"]})
        ident = identity.code_identity("matcher", "orb")
        assert ident == {"module": "matchers.orb", "package": "numpy", "version": np.__version__}

    @pytest.mark.parametrize("name", ["../../escape", "/abs/path", "a/../../b", ".hidden"])
    def test_dataset_name_cannot_leave_out(self, tmp_path, name):
        spec = write_pairs(tmp_path / "data", n=1, bad=-1)
        spec.write_text(spec.read_text().replace('name = "fx"', f'name = "{name}"'))
        out = tmp_path / "deep" / "out"
        df = bench.run("orb", "gray", str(spec), workers=0, out=out, progress=False, verbose=False)
        run_dir = Path(df.attrs["run_dir"]).resolve()
        assert run_dir.parent == out.resolve() and (run_dir / "pairs.csv").is_file()
        assert not run_dir.name.startswith(".")
        assert [p.name for p in (tmp_path / "deep").iterdir()] == ["out"]


class TestChanceLevel:
    @staticmethod
    def runs():
        def pairs(chance, good):
            return pd.DataFrame({"sequence": ["night", "night", "day", "day"], "conditions": ["a-b"] * 4,
                                 "inliers": [chance, chance, good, good], "matches": [50] * 4})
        return [("gray", pairs(8, 40)), ("clahe", pairs(10, 30))]

    def test_no_bold_where_nothing_localised(self):
        from bench.report import tables

        md = tables(self.runs(), "md")
        assert "| night / a-b | 8 (0)† | 10 (0)† |" in md  # both at chance level: marked, none bold
        assert "| day / a-b | **40 (0)** | 30 (0) |" in md
        assert "† below 15 inliers, chance level" in md
        tex = tables(self.runs(), "tex")
        assert r"night / a-b & 8 (0)$\dag$ & 10 (0)$\dag$ \\" in tex
        off = tables(self.runs(), "md", inlier_floor=0)
        assert "| night / a-b | 8 (0) | **10 (0)** |" in off
        csv = pd.read_csv(io.StringIO(tables(self.runs(), "csv")))  # numbers, the mark a column of its own
        night = csv[(csv["sequence"] == "night") & (csv["figure"] == "mean")].set_index("column")
        assert night["value"].to_dict() == {"gray": 8.0, "clahe": 10.0}
        assert night["below_floor"].all() and not night["best"].any()

    def test_cli_option(self, tmp_path, capsys):
        import argparse

        from bench.report import configure_parser
        from bench.report import main as table_main

        p = argparse.ArgumentParser()
        configure_parser(p)
        with pytest.raises(ConfigError, match="--inlier-floor -1"):
            table_main(p.parse_args(["x", "--inlier-floor", "-1"]))


# ----------------------------------------------------------------------------- arguments and resources


@pytest.mark.parametrize("args, message", [
    (["--limit", "-5"], "--limit -5: expected a positive number of pairs"),
    (["--limit", "0"], "--limit 0: expected a positive number of pairs"),
    (["--workers", "-1"], "--workers -1: expected 0 \\(run in this process\\), a positive count"),
    (["--resize", "0x0"], "height and width must be positive, got '0x0'"),
    (["--matcher-opt", "max_features=-10"], "matcher 'orb' option 'max_features': -10 is out of range; expected >= 1"),
    (["--matcher-opt", "ratio=5"], "option 'ratio': 5.0 is out of range; expected >= 0 and < 1 \\(0 disables"),
    (["--matcher-opt", "confidence=1"], "option 'confidence': 1.0 is out of range; expected > 0 and < 1"),
    (["--transform-opt", "clip=2"], "transform 'gray': unknown option 'clip'; it takes no options"),
    (["--transform", "clahe", "--transform-opt", "tile_grid=0"], "option 'tile_grid': 0 is out of range"),
    (["--split", "foo"], "no split 'foo'; its splits are test, all"),
    (["--query-offset", "5"], "lists explicit pairs: a query offset applies to routes datasets only"),
    (["--map-condition", "a", "--query-condition", "b"], "no pair has conditions a-b; its pairs' conditions are"),
    (["--seed", str(2**70)], r"--seed 1180591620717411303424: expected an integer from 0 to 2147483647"),
    (["--seed", "-1"], r"--seed -1: expected an integer from 0 to 2147483647"),
    (["--matcher-opt", "ransac_method=FOO"], "matcher 'orb' option 'ransac_method': 'FOO' is not one of LMEDS, RANSAC, "),
    (["--transform", "sumlog-fixed", "--transform-opt", "rescale=eq7"],
     "transform 'sumlog-fixed' option 'rescale': 'eq7' is not one of stretch, eq6"),
])
def test_bad_arguments_get_one_clear_line(tmp_path, capsys, args, message):
    spec = write_pairs(tmp_path / "data", n=1, bad=-1)
    assert main(["run", "--dataset", str(spec), "--out", str(tmp_path / "out"), "--quiet", *args]) == 2
    err = capsys.readouterr().err
    assert __import__("re").search(message, err), err
    assert err.startswith("error: ") and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize("value", ["[1]", "{a = 1}", "1.5", "true"])
def test_a_pair_label_must_be_a_string(tmp_path, capsys, value):
    spec = write_pairs(tmp_path / "data", n=1, bad=-1)
    spec.write_text(spec.read_text().replace('sequence = "s0"', f"sequence = {value}"))
    assert main(["run", "--dataset", str(spec), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {spec}: pairs[0].sequence must be a string, got "), err


def test_unavailable_subcommand_with_arguments_says_why(monkeypatch, tmp_path, capsys):
    from bench import cli

    (tmp_path / "needs_extra.py").write_text("import some_optional_extra_pkg\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.SUBCOMMANDS, "perf", ("needs_extra", "x"))
    assert cli.main(["perf", "--matcher", "orb", "extra"]) == 2
    assert capsys.readouterr().err == ("error: 'perf' is not available in this build: it needs the package "
                                       "'some_optional_extra_pkg' (pip install some_optional_extra_pkg)\n")
    with pytest.raises(SystemExit) as exit_:  # an available one still refuses what it does not know
        cli.main(["list", "--no-such-flag"])
    assert exit_.value.code == 2 and "unrecognized arguments: --no-such-flag" in capsys.readouterr().err


@pytest.mark.parametrize("address, message", [
    ("127.0.0.1:1", "--ray-address 127.0.0.1:1: nothing answers there (Connection refused); start a cluster"),
    ("ray://127.0.0.1:1", "--ray-address ray://127.0.0.1:1: nothing answers there"),
    ("nonsense", "--ray-address nonsense: expected auto, HOST:PORT or ray://HOST:PORT"),
])
def test_unreachable_ray_address_fails_fast(tmp_path, capsys, address, message):
    import time

    pytest.importorskip("ray")
    spec = write_pairs(tmp_path / "data", n=2, bad=-1)
    t0 = time.monotonic()
    code = main(["run", "--executor", "ray", "--ray-address", address, "--dataset", str(spec), "--quiet",
                 "--out", str(tmp_path / "o")])
    assert code == 2 and time.monotonic() - t0 < 30
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}"), err


def test_bad_out_folder_is_one_line(tmp_path, capsys):
    spec = write_pairs(tmp_path / "data", n=1, bad=-1)
    (tmp_path / "file").write_text("x")
    for out, message in ((tmp_path / "file", "exists and is not a folder"),
                         (tmp_path / "file" / "sub", "cannot create the results folder \\(Not a directory\\)")):
        assert main(["run", "--dataset", str(spec), "--out", str(out), "--quiet", "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert __import__("re").search(f"error: --out {out}: {message}", err), err


def test_broken_entry_point_is_one_line(tmp_path, capsys, monkeypatch):
    from bench import registry

    entry = registry._Entry("broken", "matcher", "entry point no_such_pkg.mod:Broken",
                            loader=lambda: __import__("no_such_pkg.mod"))
    registry._REGISTRY.scan_entry_points()
    monkeypatch.setitem(registry._REGISTRY.entries["matcher"], "broken", entry)
    spec = write_pairs(tmp_path / "data", n=1, bad=-1)
    assert main(["run", "--matcher", "broken", "--dataset", str(spec), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("error: matcher 'broken' (entry point no_such_pkg.mod:Broken) cannot be loaded: "
                           "ModuleNotFoundError: No module named 'no_such_pkg'")
    assert main(["list", "broken"]) == 0
    assert "unavailable: ModuleNotFoundError: No module named 'no_such_pkg'" in capsys.readouterr().out


class TestBrokenPlugins:
    """A --plugin that cannot be imported is one `error:` line naming it, where and why (exit 2)."""

    @pytest.mark.parametrize("source, message", [
        ("def broken(:\n", r"SyntaxError: .* \(.*bad\.py, line 1\)"),
        ("import no_such_dependency_xyz\n", (r"ModuleNotFoundError: No module named 'no_such_dependency_xyz' "
                                             r"\(.*bad\.py, line 1\)")),
        ("import os\nos.no_such_function()\n", r"AttributeError: .*no_such_function.* \(.*bad\.py, line 2\)"),
        # issue 39: SystemExit(7) at import exited 7 with no message
        ("import sys\nsys.exit(7)\n", (r"SystemExit: 7: it exits while being imported \(sys\.exit\(\) or exit\(\) at "
                                        r"module level\?\) \(.*bad\.py, line 2\)")),
        ("raise SystemExit\n", r"SystemExit: None: it exits while being imported"),
        (("from bench.registry import register\nfrom bench.matching import Matcher\n"
         "@register('matcher', 'orb')\nclass Mine(Matcher):\n    description = 'x'\n"),
         (r"registers matcher 'orb', a name already taken by entry point matchers\.orb:ORB; give the plugin another "
         r"name \(e\.g\. 'orb-mine'\)")),
    ])
    def test_plugin_file(self, tmp_path, capsys, source, message):
        plugin = tmp_path / "bad.py"
        plugin.write_text(source)
        for args in (["list", "--plugin", str(plugin)],
                     ["run", "--plugin", str(plugin), "--dataset", str(write_pairs(tmp_path / "d", 1, -1)),
                      "--out", str(tmp_path / "o"), "--quiet"]):
            assert main(args) == 2
            err = capsys.readouterr().err
            assert err.startswith(f"error: plugin file {str(plugin)!r} cannot be loaded: "), err
            assert __import__("re").search(message, err) and len(err.strip().splitlines()) == 1, err
        from bench import registry

        assert registry.get("matcher", "orb").__module__ == "matchers.orb"  # the built-in was not replaced

    def test_unimportable_module_path(self, capsys):
        assert main(["list", "--plugin", "no_such_pkg_xyz.matchers"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: plugin module 'no_such_pkg_xyz.matchers' cannot be imported (No module named "
                              "'no_such_pkg_xyz'); is it on PYTHONPATH or installed?"), err

    def test_module_with_a_failing_import(self, tmp_path, capsys, monkeypatch):
        (tmp_path / "half_plugin.py").write_text("import no_such_dependency_xyz\n")
        monkeypatch.syspath_prepend(str(tmp_path))
        assert main(["list", "--plugin", "half_plugin"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: plugin module 'half_plugin' cannot be loaded: ModuleNotFoundError: No module "
                              "named 'no_such_dependency_xyz'"), err

    def test_module_that_exits_at_import(self, tmp_path, capsys, monkeypatch):
        (tmp_path / "exiting_plugin.py").write_text("raise SystemExit(7)\n")
        monkeypatch.syspath_prepend(str(tmp_path))
        assert main(["list", "--plugin", "exiting_plugin"]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: plugin module 'exiting_plugin' cannot be loaded: SystemExit: 7: it exits while "
                              "being imported"), err
        assert len(err.strip().splitlines()) == 1

    def test_builtin_module_imported_directly_keeps_its_name(self):
        from bench import registry
        from matchers.orb import ORB

        assert registry.get("matcher", "orb") is ORB


def test_cli_shows_real_import_errors(monkeypatch, tmp_path):
    import sys

    from bench import cli

    # A missing optional third-party package: that subcommand says so, the others work.
    (tmp_path / "needs_extra.py").write_text("import some_optional_extra_pkg\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(cli.SUBCOMMANDS, "perf", ("needs_extra", "x"))
    assert cli.main(["perf"]) == 2
    # A bug in bench's own code is not "not available in this build".
    (tmp_path / "buggy_sub.py").write_text("from bench.config import no_such_name\n")
    monkeypatch.setitem(cli.SUBCOMMANDS, "perf", ("buggy_sub", "x"))
    sys.modules.pop("buggy_sub", None)
    with pytest.raises(ImportError, match="no_such_name"):
        cli.build_parser()
    monkeypatch.setitem(cli.SUBCOMMANDS, "perf", ("bench.no_such_module", "x"))
    with pytest.raises(ModuleNotFoundError, match="bench.no_such_module"):
        cli.build_parser()


def test_toml_is_imported_in_one_place():
    root = Path(__file__).resolve().parents[1]
    users = [p.relative_to(root).as_posix() for d in ("bench", "matchers", "transforms") for p in (root / d).rglob("*.py")
             if "import tomllib" in p.read_text() or "import tomli" in p.read_text()]
    assert users == ["bench/config.py"]


def test_tests_import_tomllib_only_where_python_has_it():
    """Issue 39: ``make test`` failed on Python 3.10 (which the README supports): a test
    imported ``tomllib`` (3.11+) unconditionally. Tests read TOML with
    ``bench.config.loads_toml`` / ``load_toml``, or import tomllib under a version check or
    a try."""
    import ast

    root = Path(__file__).resolve().parent
    bare = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        guarded: set[int] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.If, ast.Try)):
                guarded.update(id(n) for n in ast.walk(node) if n is not node)
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) else [])
            if "tomllib" in names and id(node) not in guarded:
                bare.append(f"{path.relative_to(root.parent).as_posix()}:{node.lineno}")
    assert bare == []


class TestWorkers:
    def test_plan(self, monkeypatch):
        import bench.executor.sizing as ex

        monkeypatch.setattr(ex, "default_workers", lambda: 16)
        assert ex.plan_workers(0, 10) == (0, [])  # 0: in this process, recorded as 0
        assert ex.plan_workers(None, 10) == (10, [])  # one per core, never more than items
        assert ex.plan_workers(1000, 5000) == (16, ["--workers 1000 is more than the 16 cores here; using 16"])
        gib = 2**30
        n, notes = ex.plan_workers(4, 10, 3 * gib, available=8 * gib, advice="Use --resize.")
        assert n == 2 and notes == [("memory: about 3.0 GiB per worker, 8.0 GiB available; using 2 worker(s) "
                                    "instead of 4. Use --resize.")]
        n, notes = ex.plan_workers(1, 10, 30 * gib, available=8 * gib, advice="Use --resize.")
        assert n == 1 and notes == [("memory: about 30.0 GiB per worker, 8.0 GiB available; even one worker may "
                                    "not fit. Use --resize.")]

    def test_estimate_grows_with_the_images_and_the_front_end(self, tmp_path):
        from bench.datasets import load_dataset
        from bench.evaluate import WORKER_BASE_BYTES, estimate_worker_memory
        from bench.images import ResizePolicy

        spec = write_pairs(tmp_path / "data", n=1, bad=-1)
        ds = load_dataset(str(spec))
        pairs = ds.pairs()
        orb = estimate_worker_memory(ds, pairs, "orb", "gray")
        sift = estimate_worker_memory(ds, pairs, "sift", "gray")
        assert orb == pytest.approx(WORKER_BASE_BYTES + 48 * 48 * (2 * 3 * 2 + 16 + 32))
        assert sift - WORKER_BASE_BYTES == pytest.approx(48 * 48 * (12 + 240 + 32))
        big = load_dataset(str(spec), resize=ResizePolicy.parse("480x480"))
        assert estimate_worker_memory(big, pairs, "sift", "gray") - WORKER_BASE_BYTES > 90 * (sift - WORKER_BASE_BYTES)

    def test_run_caps_workers_to_fit_memory(self, faulty, tmp_path, monkeypatch, capsys):
        import bench.executor.sizing as ex
        from bench.evaluate import WORKER_BASE_BYTES

        _plugin, spec = faulty
        monkeypatch.setattr(ex, "available_memory", lambda: int(1.5 * WORKER_BASE_BYTES / 0.9))
        monkeypatch.setattr(ex, "default_workers", lambda: 4)
        df = bench.run("orb", "gray", str(spec), workers=2, out=tmp_path / "o", progress=False, verbose=True)
        err = capsys.readouterr().err
        assert "memory: about 0.4 GiB per worker" in err and "using 1 worker(s) instead of 2" in err
        assert "--resize HxW or --height H" in err
        assert json.loads((Path(df.attrs["run_dir"]) / "provenance.json").read_text())["workers"] == 1


def worker_view(_):
    return os.environ.get("BENCH_TEST_MARK"), os.getcwd()


class TestWorkerStart:
    """Workers fork from one long-lived forkserver, yet each pool's workers see the parent
    as it is when that pool starts, as spawned processes would."""

    def test_environment_and_directory_are_the_parents_at_each_pool_start(self, tmp_path, monkeypatch):
        from bench.executor import parallel_imap

        monkeypatch.setenv("BENCH_TEST_MARK", "first")
        start_dir = os.getcwd()
        first = set(parallel_imap(worker_view, range(2), workers=2, progress=False))
        monkeypatch.setenv("BENCH_TEST_MARK", "second")  # the forkserver started before: without either
        monkeypatch.chdir(tmp_path)
        second = set(parallel_imap(worker_view, range(2), workers=2, progress=False))
        assert first == {("first", start_dir)}
        assert second == {("second", str(tmp_path))}

    def test_a_removed_variable_is_gone_in_the_next_pool(self, monkeypatch):
        from bench.executor import parallel_imap

        monkeypatch.setenv("BENCH_TEST_MARK", "set")
        assert {v[0] for v in parallel_imap(worker_view, range(2), workers=1, progress=False)} == {"set"}
        monkeypatch.delenv("BENCH_TEST_MARK")
        assert {v[0] for v in parallel_imap(worker_view, range(2), workers=1, progress=False)} == {None}


WATCHED = '''
import os, sys, time
sys.path.insert(0, {root!r})
from bench.executor import parallel_imap
from tests.test_robustness import slow_pid

if __name__ == "__main__":
    for pid in parallel_imap(slow_pid, range(40), workers=2, progress=False, ordered=False):
        print(pid, flush=True)
'''


def slow_pid(_):
    import time

    time.sleep(0.2)
    return os.getpid()


@pytest.mark.slow
def test_workers_exit_when_the_parent_is_killed(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "parent.py"
    script.write_text(WATCHED.format(root=str(Path(__file__).resolve().parents[1])))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    pids = set()
    deadline = time.time() + 120
    while len(pids) < 2 and time.time() < deadline:
        pids.add(int(proc.stdout.readline()))
    assert len(pids) == 2
    proc.send_signal(signal.SIGKILL)
    proc.wait()

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        try:  # a zombie waiting for its (dead) parent's reaper counts as gone
            return Path(f"/proc/{pid}/stat").read_text().split(")")[1].split()[0] != "Z"
        except OSError:
            return False

    deadline = time.time() + 15
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in pids)


def test_sigterm_stops_like_ctrl_c(monkeypatch, capsys):
    import signal
    import time

    from bench import cli

    def handler(args):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        return 0

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setitem(cli.LOCAL, "list", (cli.configure_list, handler))
    assert cli.main(["list"]) == 130
    assert "interrupted: finished pairs are kept" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == before


class TestRunFolder:
    def test_torn_last_record_is_repaired_before_appending(self, faulty, tmp_path, capsys):
        plugin, spec = faulty
        kw = {'matcher_conf': {"fault": "raise", "marker": "/nonexistent"}}
        df = _run(plugin, spec, tmp_path / "o", **kw)
        records = Path(df.attrs["run_dir"]) / "pairs.jsonl"
        lines = records.read_text().splitlines(True)
        records.write_text("".join(lines[:2]) + lines[2][:25])  # killed while writing the third record
        capsys.readouterr()
        again = _run(plugin, spec, tmp_path / "o", **kw)
        assert "removed a torn last record (25 bytes" in capsys.readouterr().err
        text = records.read_text()
        assert text.endswith("\n") and all(json.loads(line) for line in text.splitlines())
        assert len(text.splitlines()) == 4
        prov = json.loads((Path(again.attrs["run_dir"]) / "provenance.json").read_text())
        assert (prov["pairs_reused"], prov["pairs_evaluated"]) == (2, 2)
        # and a third run reuses everything: nothing silently recomputed forever
        _run(plugin, spec, tmp_path / "o", **kw)
        assert json.loads((Path(again.attrs["run_dir"]) / "provenance.json").read_text())["pairs_reused"] == 4

    def test_second_run_waits_for_the_first_then_reuses(self, faulty, tmp_path, capsys, monkeypatch):
        import threading
        import time

        from filelock import FileLock

        from bench.store import RunStore

        plugin, spec = faulty
        kw = {'matcher_conf': {"fault": "raise", "marker": "/nonexistent"}}
        df = _run(plugin, spec, tmp_path / "o", **kw)
        run_dir = Path(df.attrs["run_dir"])
        store = RunStore(run_dir.parent, run_dir.name, {}, "")
        with store.lock(), pytest.raises(ConfigError, match="another run of this config is writing here \\(pid "), \
                RunStore(run_dir.parent, run_dir.name, {}, "").lock(wait=False):
            pass
        held, waiting = threading.Event(), threading.Event()
        real_acquire = FileLock.acquire

        def acquire(self, *args, **kwargs):
            if kwargs.get("blocking", True) and threading.current_thread() is threading.main_thread():
                waiting.set()  # the second run found the lock held and now waits for it
            return real_acquire(self, *args, **kwargs)

        monkeypatch.setattr(FileLock, "acquire", acquire)

        def hold():
            # Held until the second run waits for it (however long that run takes to get
            # there on a loaded machine), then 0.5 s more.
            with store.lock():
                held.set()
                waiting.wait(120)
                time.sleep(0.5)

        t = threading.Thread(target=hold)
        t.start()
        held.wait()
        capsys.readouterr()
        t0 = time.perf_counter()
        _run(plugin, spec, tmp_path / "o", **kw)
        t.join()
        assert time.perf_counter() - t0 >= 0.5
        assert "waiting for it to finish, then reusing its records" in capsys.readouterr().err
        assert len((run_dir / "pairs.jsonl").read_text().splitlines()) == 4  # not computed twice


# ----------------------------------------------------------------------------- issue 39


class TestBooleansAreNotNumbers:
    """``KEY=VALUE`` options: true/false is refused for a numeric option and a number for
    a boolean one (``True == 1`` ran ``ratio=true`` as ratio 1.0, outside its range), and
    every numeric value is checked, ranged or not."""

    @pytest.mark.parametrize("opt, message", [
        ("ratio=true", "matcher 'orb' option 'ratio': expected float, got true; true/false is not a number"),
        ("max_features=true", "matcher 'orb' option 'max_features': expected int, got true"),
        ("max_features=false", "matcher 'orb' option 'max_features': expected int, got false"),
        ("cross_check=1", "matcher 'orb' option 'cross_check': expected true or false, got 1; a number is not a bool"),
        ("cross_check=0.0", "matcher 'orb' option 'cross_check': expected true or false, got 0.0"),
        ("ransac_method=true", "matcher 'orb' option 'ransac_method': expected a string, got true"),
        ("ratio=nan", "matcher 'orb' option 'ratio': expected a finite number, got nan"),
        ("max_features=inf", "matcher 'orb' option 'max_features': expected int, got inf"),
    ])
    def test_run_refuses_each_kind(self, tmp_path, capsys, opt, message):
        spec = write_pairs(tmp_path / "data", n=1, bad=-1)
        assert main(["run", "--dataset", str(spec), "--out", str(tmp_path / "out"), "--quiet",
                     "--matcher-opt", opt]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {message}"), err
        assert len(err.strip().splitlines()) == 1 and not (tmp_path / "out").exists()

    def test_python_api_and_toml_values_alike(self):
        with pytest.raises(ConfigError, match="option 'ratio': expected float, got true"):
            bench.matcher("orb", ratio=True)
        with pytest.raises(ConfigError, match="option 'ratio': expected float, got true"):
            bench.matcher("orb", ratio=np.bool_(True))
        with pytest.raises(ConfigError, match="option 'cross_check': expected true or false, got '1'"):
            bench.matcher("orb", cross_check="1")
        with pytest.raises(ConfigError, match=r"option 'ratio': expected a finite number, got -inf"):
            bench.matcher("kornia-sift", ratio=float("-inf"))  # no range declared: finite all the same
        # what stays accepted
        conf = bench.matcher("orb", ratio="0.5", cross_check="yes", max_features=500.0).conf
        assert (conf["ratio"], conf["cross_check"], conf["max_features"]) == (0.5, True, 500)
        assert type(conf["max_features"]) is int

    def test_ranges_check_every_value(self):
        from bench.config import Range, merge_conf

        ranges = {"ratio": Range(0, 1, high_open=True), "unset": Range(0)}
        with pytest.raises(ConfigError, match="option 'ratio': true is not a number; expected a number >= 0 and < 1"):
            merge_conf({"ratio": None}, {"ratio": True}, "m", ranges)  # no default to coerce to
        with pytest.raises(ConfigError, match="option 'ratio': 'x' is not a number"):
            merge_conf({"ratio": None}, {"ratio": "x"}, "m", ranges)
        assert merge_conf({"ratio": 0.8, "unset": None}, {}, "m", ranges) == {"ratio": 0.8, "unset": None}

    @pytest.mark.parametrize("kind", ["matcher", "transform"])
    def test_every_built_in_option(self, kind):
        """Property over every built-in plugin's ``default_conf``: a boolean never passes
        for a number nor a number for a boolean, NaN never for a number, and each default
        passes its own checks."""
        from bench import registry
        from bench.config import merge_conf

        checked = 0
        for name in registry.names(kind):
            cls = registry.get(kind, name)
            if not cls.__module__.startswith(("matchers.", "transforms.")):
                continue
            ranges, choices = getattr(cls, "conf_ranges", {}), getattr(cls, "conf_choices", {})
            assert merge_conf(cls.default_conf, dict(cls.default_conf), name, ranges, choices) == cls.default_conf
            for key, default in cls.default_conf.items():
                if isinstance(default, bool):
                    bad = [1, 0, 1.0, "1"]
                elif isinstance(default, (int, float)):
                    bad = [True, False, float("nan"), float("inf")]
                elif isinstance(default, str):
                    bad = [True, 1]
                else:
                    continue
                for value in bad:
                    with pytest.raises(ConfigError, match=f"{name}.* option '{key}': "):
                        merge_conf(cls.default_conf, {key: value}, f"{kind} {name!r}", ranges, choices)
                    checked += 1
        assert checked > (100 if kind == "matcher" else 40)


def _pose_routes(root: Path, rows: list[str]) -> tuple[Path, Path]:
    """A routes spec of one route, one condition and three frames with KITTI poses
    (``rows``: the pose file's lines) and intrinsics; returns (spec, pose file)."""
    d = root / "r" / "c"
    d.mkdir(parents=True)
    big = textured_rgb(64, 96, seed=5)
    for k in range(3):
        cv2.imwrite(str(d / f"{k:03d}.png"), big[:, 4 * k: 4 * k + 80])
    (root / "r" / "intrinsics.txt").write_text("60 60 40 32 80 64\n")
    poses = root / "r" / "poses.txt"
    poses.write_text("\n".join(rows) + "\n")
    spec = root / "p.toml"
    spec.write_text('name = "p"\nkind = "routes"\nroot = "."\nroutes = ["r"]\nconditions = ["c"]\n[layout]\n'
                    'image = "{route}/{condition}/{frame:03d}.png"\nposes = "{route}/poses.txt"\n'
                    'poses_format = "kitti"\nintrinsics = "{route}/intrinsics.txt"\n[splits]\ntest = ["r"]\n'
                    '[protocol]\ncondition_pairs = [["c", "c"]]\nquery_offset = 1\n')
    return spec, poses


def _kitti_row(R, t) -> str:
    return " ".join(f"{v:.9g}" for v in np.c_[np.asarray(R, float), np.asarray(t, float)].ravel())


class TestPoseGroundTruth:
    """Issue 39: pose files were never checked. A NaN dropped a row's mean verified inliers
    from 220.0 to 70.3; a rotation part that is not a rotation gave 79 and 86 instead of
    211 and 215, and corrupted the pose AUC, with rc 0."""

    GOOD = [_kitti_row(np.eye(3), [x, 0, 0]) for x in (0.0, 1.0, 2.0)]

    def test_a_proper_file_gives_pose_ground_truth(self, tmp_path):
        c, s = np.cos(0.1), np.sin(0.1)
        yaw = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        rows = ["# frame poses", "", self.GOOD[0], _kitti_row(yaw, [1, 0, 0]), self.GOOD[2]]
        spec, _ = _pose_routes(tmp_path / "d", rows)
        pairs = bench.dataset(str(spec)).pairs()
        assert len(pairs) == 2 and pairs[0].gt["type"] == "pose"
        assert np.allclose(pairs[0].gt["T_wc2"], np.r_[np.c_[yaw, [1, 0, 0]], [[0, 0, 0, 1]]], atol=1e-8)

    @pytest.mark.parametrize("line, row, message", [
        (2, "1 0 0 0 0 1 0 0 0 0 1 nan",
         "the pose holds NaN or infinity; expected finite numbers (12 numbers per row, a row-major 3x4"),
        (3, _kitti_row(2 * np.eye(3), [1, 0, 0]),
         "its rotation part is not orthonormal (R^T R differs from the identity by up to 3; at most 0.001)"),
        (3, _kitti_row([[1, 0.2, 0], [0, 1, 0], [0, 0, 1]], [1, 0, 0]), "its rotation part is not orthonormal"),
        (2, _kitti_row(np.diag([1.0, 1.0, -1.0]), [1, 0, 0]),
         "its rotation part has determinant -1, a reflection; a rotation has determinant 1"),
        (3, "1 0 0 0 0 1 0 0 0 0 1", "expected 12 numbers per row (kitti poses), got 11"),
        (2, "1 0 0 0 0 1 0 x 0 0 1 0", "cannot parse poses: expected numbers, one frame per row"),
    ])
    def test_a_bad_row_fails_the_run_naming_file_and_line(self, tmp_path, capsys, line, row, message):
        rows = ["# comment first: line numbers are the file's", *self.GOOD]
        rows[line - 1] = row
        spec, poses = _pose_routes(tmp_path / "d", rows)
        assert main(["run", "--dataset", str(spec), "--out", str(tmp_path / "out"), "--quiet", "--workers", "0"]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"error: {poses}:{line}: {message}"), err
        assert len(err.strip().splitlines()) == 1 and not (tmp_path / "out").exists()

    def test_rounded_rotations_pass(self):
        from bench.geometry import rotation_problem

        c, s = np.cos(0.3), np.sin(0.3)
        R = np.round([[c, -s, 0], [s, c, 0], [0, 0, 1]], 6)  # six decimals, as files are written
        assert rotation_problem(R) is None
        assert "not orthonormal" in rotation_problem(R * 1.01)

    def test_vkitti_extrinsics_are_checked_too(self, tmp_path):
        from bench.adapters.vkitti import read_extrinsics

        path = tmp_path / "e.txt"
        good = " ".join(map(str, np.eye(4).ravel()))
        path.write_text(f"frame r1,1 r1,2\n0 {good}\n1 {' '.join(map(str, (np.eye(4) * 3).ravel()))}\n")
        with pytest.raises(ConfigError, match=rf"{path}:3: its rotation part is not orthonormal"):
            read_extrinsics(path, with_camera=False)
        path.write_text(f"frame r1,1 r1,2\n0 {good}\n1 {good.replace('1.0', 'nan', 1)}\n")
        with pytest.raises(ConfigError, match=rf"{path}:3: the pose holds NaN or infinity"):
            read_extrinsics(path, with_camera=False)


def test_bench_run_takes_the_short_option_flags_bench_train_takes(tmp_path, capsys):
    """Issue 39: ``bench train -T KEY=VALUE`` worked, ``bench run -T`` was refused (rc 2, usage)."""
    spec = write_pairs(tmp_path / "data", n=1, bad=-1)
    base = ["run", "--dataset", str(spec), "--out", str(tmp_path / "out"), "--quiet", "--workers", "0"]
    assert main([*base, "--transform", "clahe", "-T", "tile_grid=0"]) == 2  # parsed as --transform-opt: its check
    assert "error: transform 'clahe' option 'tile_grid': 0 is out of range" in capsys.readouterr().err
    assert main([*base, "-M", "ratio=5"]) == 2
    assert "error: matcher 'orb' option 'ratio': 5.0 is out of range" in capsys.readouterr().err
    assert main([*base, "--transform", "clahe", "-T", "tile_grid=4", "-M", "max_features=300"]) == 0
    (run_dir,) = (tmp_path / "out").iterdir()
    config = (run_dir / "config.toml").read_text()
    assert "tile_grid = 4" in config and "max_features = 300" in config


def test_every_command_gives_an_option_flag_its_one_short_form():
    """Wherever a command takes --matcher-opt or --transform-opt, it takes -M or -T for it,
    and -M / -T never mean anything else."""
    from bench.cli import _every_parser, build_parser

    short = {"--matcher-opt": "-M", "--transform-opt": "-T"}
    seen = 0
    for parser in _every_parser(build_parser()):
        for action in parser._actions:
            for long, flag in short.items():
                if long in action.option_strings:
                    seen += 1
                    assert flag in action.option_strings, f"{parser.prog} {long} has no {flag}"
                elif flag in action.option_strings:
                    raise AssertionError(f"{parser.prog} {flag} means {action.option_strings}, not {long}")
    assert seen >= 5  # run (2), train (2), headroom (2), perf --differentiable's -M


class TestMainReimport:
    """Which main modules worker processes can start from (issue 39: a script on stdin)."""

    @pytest.mark.parametrize("attrs, problem", [
        ({"__file__": "<stdin>"}, "and <stdin> is not a file they can read (a script on stdin?)"),
        ({}, None),  # python -c, an interactive session, a notebook kernel
        ({"__file__": "guarded.py"}, None),  # a script file with a main guard
        ({"__file__": "unguarded.py"}, "has no `if __name__ == \"__main__\":` guard, so each would run it again"),
        ({"__file__": "<stdin>", "__spec__": object()}, None),  # python -m: re-imported by name
    ])
    def test_problem(self, monkeypatch, tmp_path, attrs, problem):
        import types

        from bench.executor import main_reimport_problem, plan_workers

        (tmp_path / "guarded.py").write_text('import bench\nif __name__ == "__main__":\n    bench.run()\n')
        (tmp_path / "unguarded.py").write_text("import bench\nbench.run()\n")
        main_ = types.ModuleType("__main__")
        main_.__spec__ = None
        for k, v in attrs.items():
            setattr(main_, k, str(tmp_path / v) if k == "__file__" and v.endswith(".py") else v)
        monkeypatch.setitem(__import__("sys").modules, "__main__", main_)
        found = main_reimport_problem()
        assert found is None if problem is None else found.endswith(problem)
        workers, notes = plan_workers(2, 10)
        if problem is None:
            assert workers >= 1 and all("cores" in n for n in notes)
        else:
            assert workers == 0 and notes[-1].endswith("running in this process, as --workers 0 (workers=0) would")
