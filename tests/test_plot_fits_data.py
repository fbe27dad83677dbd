"""Figures fit their data: pairs datasets get a bar per pair (distractors apart, out of
the best and the mean), routes get box and route plots; one run's figures never
replace another's; the proxy scatter has the style of every figure."""

from pathlib import Path

import numpy as np
import pandas as pd
from PIL import Image

from bench import plot
from bench.cli import main
from bench.plot import RunInfo


def _run(tmp_path: Path, kind: str, transform: str, inliers: list[float], conditions: list[str],
         verified: list[float] | None = None) -> RunInfo:
    n = len(inliers)
    pairs = pd.DataFrame({"pair_id": [f"p{i}" for i in range(n)], "sequence": [f"s{i}" for i in range(n)],
                          "conditions": conditions, "map_index": 0, "query_index": list(range(n)),
                          "qx": np.nan, "qy": np.nan, "qz": np.nan, "inliers": inliers, "matches": inliers})
    if verified is not None:
        pairs["verified_inliers"] = verified
    config = {"dataset": {"name": "ds", "kind": kind}, "matcher": {"name": "orb"},
              "transform": {"name": transform}, "seed": 0}
    return RunInfo(tmp_path / f"{kind}-{transform}", config, pairs, transform)


def _texts(fig) -> list:
    return [t for ax in fig.axes for t in ax.texts]


def test_pairs_dataset_gets_bars_with_distractors_out_of_best_and_mean(tmp_path, drawn):
    conds = ["day-night", "day-night", "distractor"]
    runs = [_run(tmp_path, "pairs", "gray", [12, 30, 40], conds, verified=[5, 25, 0]),
            _run(tmp_path, "pairs", "clahe", [20, 10, 15], conds)]
    for r in runs:  # the two true pairs are one Table I row (a sequence), the distractor another
        r.pairs["sequence"] = ["s", "s", "d"]
    for kind in ("box", "route", "pairs"):
        plot.FIGURES[kind](runs, tmp_path)
    assert list(drawn) == ["pairs-ds-orb"]  # no box of one pair, no route of one dot
    fig = drawn["pairs-ds-orb"]
    bold = sorted(t.get_text().strip() for t in _texts(fig) if t.get_fontweight() == "bold")
    assert bold == ["20", "30"]  # best of each true pair; the distractor's 40 is not bold
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend == ["gray: mean s 21.0", "clahe: mean s 15.0"]  # over the two true pairs only
    texts = [t.get_text() for t in _texts(fig)]
    assert "best distractor: 40" in texts
    assert any("distractors below" in t for t in texts)
    hatched = [p for ax in fig.axes for p in ax.patches if p.get_hatch()]
    assert sorted(p.get_width() for p in hatched) == [0, 5, 25]  # verified inliers, gray only


def test_routes_get_box_and_route_plots_not_pair_bars(tmp_path, drawn):
    routes = [_run(tmp_path, "routes", "gray", [30, 31, 5, 40], ["day-night"] * 4)]
    for r in routes:
        r.pairs["sequence"] = "r1"
    for kind in ("box", "route", "pairs"):
        plot.FIGURES[kind](routes, tmp_path)
    assert sorted(drawn) == ["box-ds-orb", "route-ds-orb-r1"]


def test_unknown_kind_is_told_by_its_data(tmp_path):
    one_each = _run(tmp_path, "not-a-registered-kind", "gray", [1, 2], ["a-b", "a-c"])
    assert not plot.is_route_run(one_each)
    one_each.pairs["conditions"] = "a-b"
    one_each.pairs["sequence"] = "s"
    assert plot.is_route_run(one_each)


def test_plot_of_a_run_goes_into_its_own_folder(tmp_path):
    a, b = tmp_path / "results" / "run-a", tmp_path / "results" / "run-b"
    assert plot.default_out([a]) == a / "figures"
    both = plot.default_out([a, b])
    assert both.parent == Path("results") / "figures" and both.name.startswith("runs-")
    assert plot.default_out([b, a]) == both != plot.default_out([a, tmp_path / "results" / "run-c"])


def test_cli_plot_of_two_runs_keeps_both_figure_sets(tmp_path, monkeypatch, capsys):
    import bench
    from tests.test_portable_runs import write_pairs_dataset

    spec = write_pairs_dataset(tmp_path / "data")
    dirs = [bench.run("orb", t, str(spec), workers=0, out=tmp_path / "results", progress=False,
                      verbose=False).attrs["run_dir"] for t in ("gray", "clahe")]
    for d in dirs:
        assert main(["plot", d, "--figure", "pairs", "--quiet"]) == 0
        assert (Path(d) / "figures" / "pairs-tiny-pairs-orb.png").is_file()
    drawn = capsys.readouterr()
    assert f"figure files in {Path(dirs[1]) / 'figures'}" in drawn.err
    # Each run keeps its own figure: the second did not replace the first.
    first, second = (Image.open(Path(d) / "figures" / "pairs-tiny-pairs-orb.png") for d in dirs)
    assert np.asarray(first).shape == np.asarray(second).shape and (np.asarray(first) != np.asarray(second)).any()


def test_proxy_scatter_in_the_style_of_every_figure(tmp_path):
    from bench.learn.fidelity import save_fidelity

    rng = np.random.default_rng(0)
    actual = rng.integers(0, 100, 40).astype(float)
    save_fidelity(tmp_path, actual + rng.normal(0, 5, 40), actual, np.array(["same", "cross"] * 20), "test")
    png = Image.open(tmp_path / "fidelity.png")
    assert round(png.info["dpi"][0]) == 200
    assert abs(png.width - plot.COLUMN_IN * 200) < 0.15 * plot.COLUMN_IN * 200
    assert (tmp_path / "fidelity.pdf").read_bytes().startswith(b"%PDF")
