"""The presentation of bench.report: short column heads and their notes, Table II packed
per column, and the verified caption that names the test each ground truth allows."""

import pandas as pd

from bench.report import short_labels, tables


def _config(transform: str, weights: dict | None = None, conf: dict | None = None, matcher: str = "orb") -> dict:
    cfg = {"matcher": {"name": matcher}, "transform": {"name": transform, "conf": conf or {}}, "seed": 0}
    if weights:
        cfg["transform"]["weights"] = weights
    return cfg


TEACHER = {"objective": "direct", "teacher": "kornia-dense-sift", "preset": "cpu", "trained_for": "orb",
           "trained_on": "synth"}


class TestShortLabels:
    def test_the_common_recipe_is_said_once_and_departures_are_marked(self):
        lc = {"local_contrast": True}
        configs = [_config("gray"), _config("clahe"),
                   _config("sumlog", TEACHER, lc), _config("mlp-e", TEACHER, lc),
                   _config("mlp-e", {**TEACHER, "departures": {"lr": 0.01}}, lc),
                   _config("sumlog", TEACHER, {**lc, "init_weights": [-0.4, 0.2, 0.4]})]
        heads, notes = short_labels(configs)
        assert heads == ["gray", "clahe", "sumlog+lc", "mlp-e+lc", "mlp-e+lc (a)", "sumlog+lc (b)"]
        assert notes[0].startswith("The learned columns were trained as `[kornia-dense-sift teacher,cpu]@orb/synth`")
        assert notes[1] == "(a) `mlp-e+lc[kornia-dense-sift teacher,cpu:lr=0.01]@orb/synth`"
        assert notes[2] == ("(b) `sumlog+lc[kornia-dense-sift teacher,cpu]@orb/synth`, "
                            "transform options init_weights=-0.4x0.2x0.4")
        assert max(map(len, heads)) <= 24

    def test_untrained_columns_need_no_note(self):
        heads, notes = short_labels([_config("gray"), _config("gray-lc")])
        assert heads == ["gray", "gray-lc"] and notes == []

    def test_mixed_matchers_are_prefixed(self):
        heads, _ = short_labels([_config("gray", matcher="orb"), _config("gray", matcher="sift")])
        assert heads == ["orb/gray", "sift/gray"]


def _route_pairs(inliers: list[int], conditions: str) -> pd.DataFrame:
    n = len(inliers)
    return pd.DataFrame({"sequence": ["r"] * n, "conditions": [conditions] * n, "inliers": inliers, "matches": [99] * n,
                         "query_index": range(n), "qx": [2.0 * i for i in range(n)], "qy": [0.0] * n, "qz": [0.0] * n})


class TestTableTwo:
    def test_thresholds_share_a_cell_and_all_zero_rows_go_to_the_caption(self):
        day = {"gray": [40] * 5, "clahe": [40] * 5}
        night = {"gray": [40, 12, 12, 40, 40], "clahe": [40, 40, 25, 40, 40]}
        runs = [(t, pd.concat([_route_pairs(day[t], "a-a"), _route_pairs(night[t], "a-n")])) for t in ("gray", "clahe")]
        md = tables(runs, "md")
        two = md[md.index("Table II"):]
        caption = two.splitlines()[0]
        assert "at >= 10 / 20 / 30 inliers" in caption and "r / a-a: 0.0 m at every threshold in every column" in caption
        # gray: frames 1-2 below 20 and 30 (4 m after frame 0); clahe: frame 2 below 30 only (from frame 1, 2 m)
        # one row left and two columns: a row per column reads narrower
        assert "| Column | r / a-n |" in two and "| gray | 0.0 / 4.0 / 4.0 |" in two
        assert "| clahe | 0.0 / **0.0** / **2.0** |" in two and "r / a-a |" not in two


def test_the_verified_caption_names_the_test_of_its_ground_truth():
    homography = pd.DataFrame({"sequence": ["s"], "conditions": ["lit-dark"], "inliers": [30], "matches": [40],
                               "verified_inliers": [20]})
    route = homography.assign(pose_error_deg=[1.0], pose_failed=[False], rot_error_deg=[1.0], trans_error_deg=[1.0])
    pairs_only = tables([("gray", homography)], "md", metrics=("inliers", "verified"))
    assert "within 3 px of the ground-truth homography" in pairs_only and "Sampson" not in pairs_only
    routes_only = tables([("gray", route)], "md", metrics=("inliers", "verified"))
    assert "Sampson distance to the true fundamental matrix at most 1 px" in routes_only and "3 px" not in routes_only


def test_condition_kinds_of_the_rows_summaries_average():
    from bench.datasets import condition_kind

    kinds = {c: condition_kind(c) for c in ("clone-clone", "morning-sunset", "clone-night", "day-night", "lit-dark",
                                            "viewpoint", "distractor", "a-b-a-b", "sun-set-overcast")}
    assert kinds == {"clone-clone": "same", "morning-sunset": "cross", "clone-night": "night", "day-night": "night",
                     "lit-dark": "night", "viewpoint": "same", "distractor": "distractor", "a-b-a-b": "same",
                     "sun-set-overcast": "cross"}
