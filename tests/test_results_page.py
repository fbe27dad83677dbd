"""docs/results.md is generated from run folders: the page, its provenance and its ratios."""

from __future__ import annotations

import re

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
        strip = lambda s: re.sub(r"Generated .* by `make results`.", "", s)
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
