"""Runs survive faulty plugins, bad input and concurrent use, and never report a wrong
number silently (issue 12): per-pair failures, MatchResult checks at the harness
boundary, dead workers, run identity of plugin code, the run folder's lock and tail."""

import json
import os
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

import bench
from bench.cli import main
from bench.config import ConfigError
from bench.evaluate import MatchResultError, check_match_result
from bench.matching import MatchResult
from bench.store import PairFailures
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
        return good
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
    return bench.run("faulty", "gray", str(spec), workers=kw.pop("workers", 1), out=out, progress=False,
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

    def test_dead_worker_is_replaced(self, faulty, tmp_path):
        plugin, spec = faulty
        with pytest.raises(PairFailures, match="WorkerDied: the worker process died \\(signal SIGKILL\\)") as err:
            _run(plugin, spec, tmp_path / "out", matcher_conf={"fault": "kill"}, workers=2)
        df = err.value.table.set_index("pair_id")
        assert df["error"].notna().tolist() == [False, False, True, False]
        assert (df.drop(index="p2")["inliers"] == 32).all()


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
        assert len(prov["plugins"]["matcher"]["file_sha1"]) == 12
        assert "third_party_packages" in prov["plugins"]

    def test_installed_package_is_identified_by_name_and_version(self, monkeypatch):
        import bench.evaluate as ev

        monkeypatch.setattr(ev, "_distributions", lambda: {"matchers": ["matchbench", "numpy"]})
        ident = ev.code_identity("matcher", "orb")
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
        assert "night,a-b,8 (0),10 (0)" in tables(self.runs(), "csv")  # no marks in CSV cells

    def test_cli_option(self, tmp_path, capsys):
        from bench.report import configure_parser, main as table_main
        import argparse

        p = argparse.ArgumentParser()
        configure_parser(p)
        with pytest.raises(ConfigError, match="--inlier-floor -1"):
            table_main(p.parse_args(["x", "--inlier-floor", "-1"]))
