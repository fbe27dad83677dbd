"""``bench perf``: side-by-side timing against another checkout, honest labels."""

from __future__ import annotations

import dataclasses

import pytest
from conftest import ROOT


def _doc(sections):
    from bench.perf_probe import PROBE_FORMAT, PROBE_VERSION

    return {"format": PROBE_FORMAT, "version": PROBE_VERSION, "bench_version": "x", "code": [], "sections": sections}


def _section(figures, checks=None, notes=(), key="matcher:m"):
    return {"key": key, "kind": "matcher", "title": "m", "checks": checks or {}, "notes": list(notes), "params": {},
            "figures": [{"key": k, "label": k, "value": v, "unit": u} for k, v, u in figures]}


def _fake_checkout(root, main_body: str):
    """A folder that imports as a checkout whose ``python -m bench`` runs ``main_body``."""
    (root / "bench").mkdir(parents=True)
    (root / "bench" / "__init__.py").write_text("")
    (root / "bench" / "__main__.py").write_text(main_body)
    return root


class TestProbe:
    def test_this_checkout_answers_the_probe(self):
        """The interface both sides have: ``bench perf --json`` prints one checked document."""
        from bench.perf_probe import PROBE_VERSION, run_probe

        doc = run_probe(ROOT, ["--json"])
        assert doc["version"] == PROBE_VERSION and doc["sections"] == []
        assert doc["code"] == [str(ROOT / "bench" / "__init__.py")]

    def test_a_checkout_without_the_probe_is_refused_with_the_reason(self, tmp_path):
        from bench.perf_probe import run_probe

        old = _fake_checkout(tmp_path / "old", "import argparse\np = argparse.ArgumentParser()\n"
                                               "p.add_subparsers().add_parser('perf')\np.parse_args()\n")
        with pytest.raises(SystemExit, match=r"has no --json probe; the baseline must be a checkout whose .* CHANGELOG"):
            run_probe(old, ["--json"])

    def test_another_document_version_is_refused(self, tmp_path):
        import json

        from bench.perf_probe import PROBE_FORMAT, run_probe

        other = _fake_checkout(tmp_path / "new", f"print({json.dumps(json.dumps({'format': PROBE_FORMAT, 'version': 99}))})\n")
        with pytest.raises(SystemExit, match=f"printed {PROBE_FORMAT} version 99; the baseline must"):
            run_probe(other, ["--json"])

    def test_not_a_checkout_is_a_clear_error(self, tmp_path):
        from bench.perf_probe import checkout_root

        with pytest.raises(SystemExit, match="no bench/__init__.py"):
            checkout_root(str(tmp_path))


class TestSideBySide:
    def test_medians_speed_ups_and_checks(self):
        from bench.perf import DERIVED
        from bench.perf_probe import report_lines

        this = [_doc([_section([("suite:a", t, "ms"), ("rate", r, "pairs/s")], {"counts": [5, 9]})])
                for t, r in ((10.0, 4.0), (12.0, 6.0), (11.0, 5.0))]
        base = [_doc([_section([("suite:a", t, "ms"), ("rate", r, "pairs/s"), ("gone", 1.0, "s")], {"counts": [5, 8]})])
                for t, r in ((22.0, 2.0), (20.0, 2.5), (24.0, 3.0))]
        lines = report_lines({"this": this, "baseline": base}, DERIVED)
        row = {ln.split()[0]: ln.split() for ln in lines if ln.startswith("  ") and len(ln.split()) == 5}
        # ms: speed-up = baseline / this (22 / 11); pairs/s: this / baseline (5 / 2.5)
        assert row["suite:a"] == ["suite:a", "ms", "11.00", "22.00", "2.00x"]
        assert row["rate"] == ["rate", "pairs/s", "5.00", "2.50", "2.00x"]
        assert "  counts of both checkouts: DIFFER" in lines
        assert "median of 3 runs per side, alternating" in lines[0]

    def test_a_figure_one_side_lacks_is_shown_as_missing(self):
        from bench.perf_probe import report_lines

        this = [_doc([_section([("new", 3.0, "ms")]), _section([("x", 1.0, "s")], key="matcher:only-here")])]
        base = [_doc([_section([("old", 3.0, "ms")])])]
        lines = report_lines({"this": this, "baseline": base}, {})
        assert any(ln.split() == ["new", "ms", "3.00", "-"] for ln in lines)
        assert any(ln.split() == ["x", "s", "1.00", "-"] for ln in lines)


def test_reference_times_are_not_ratios(monkeypatch):
    """Times measured on another machine are labelled, never divided into ours."""
    from bench import perf
    from bench.perf_probe import Section, report_lines
    from matchers.viso2 import Viso2

    one_pair = Viso2.perf_suite()[-1:]
    monkeypatch.setattr(Viso2, "perf_suite", classmethod(lambda cls: one_pair))
    section = Section("matcher:viso2", "matcher", "viso2")
    perf.suite_figures(section, "viso2", Viso2, repeat=1, warmups=1)
    assert section.figures[0].key == "suite:256x192 rot3"
    assert any(f.key.startswith("stage:256x192 rot3:") for f in section.figures)
    doc = _doc([dataclasses.asdict(section)])
    lines = report_lines({"this": [doc], "baseline": [doc]}, perf.DERIVED)
    note = [ln for ln in lines if "measured elsewhere, not comparable" in ln]
    assert len(note) == 1 and "x" not in note[0].split("comparable")[1].replace("x192", "")


class TestTrainingEstimate:
    """``bench perf --training``: the whole-training estimate from measured rates."""

    def test_known_answer(self):
        from bench.learn.config import PRESETS
        from bench.perf_train import estimate_seconds

        fig = {"labels": 10.0, "labels_outputs": 5.0, "net1": 20.0, "net2": 2.0, "step2": 1.0}
        sizes = {"train": 100, "val": 10, "held": 20}
        est = estimate_seconds(fig, sizes, "quick")
        p = PRESETS["quick"]  # 6 proxy epochs, 3 transform epochs
        assert est["stage1"] == pytest.approx(110 / 10 + p["proxy_epochs"] * 100 / 20)  # 11 + 30
        assert est["stage2"] == pytest.approx(p["epochs"] * (100 / 1 + 10 / 5) + 10 / 5 + 2 * 20 / 5)  # 306 + 2 + 8
        assert est["total"] == pytest.approx(est["stage1"] + est["stage2"])
        slower = estimate_seconds({**fig, "step2": 0.5}, sizes, "quick")
        assert slower["stage2"] - est["stage2"] == pytest.approx(p["epochs"] * 100)

    def test_split_sizes_follow_the_preset_caps(self):
        import bench
        from bench.perf_train import split_sizes

        ds = bench.dataset("synth-tiny")
        full = split_sizes(ds, "paper")
        quick = split_sizes(ds, "quick")
        assert quick["train"] == min(full["train"], 192) and quick["val"] == min(full["val"], 32)
        assert full["train"] > 0 and full["held"] == len(ds.pairs("test"))
