"""``bench perf --gpu-check``: its CPU half end to end, its refusal without CUDA, and
the comparison that decides its exit status."""

from __future__ import annotations

import re

import pytest

torch = pytest.importorskip("torch")

from bench import cli
from bench import perf_gpu as G


def test_cuda_absent_stops_at_once_with_what_to_do():
    if torch.cuda.is_available():
        pytest.skip("CUDA is present here")
    with pytest.raises(SystemExit) as exc:
        G.check_device("cuda")
    message = str(exc.value)
    assert "sees no CUDA device" in message and "--device cpu" in message and torch.__version__ in message


def test_device_that_is_not_cuda_refused():
    with pytest.raises(SystemExit, match="neither"):
        G.check_device("meta")


@pytest.mark.parametrize(("cpu", "device", "tolerance", "passed"), [
    (100.0, 100.0, 0.0, True),
    (100.0, 95.0, 0.1, True),
    (100.0, 89.0, 0.1, False),
    (100.0, 101.0, 0.0, False),
    (0.0, 0.5, 0.5, True),  # relative to at least 1 inlier: 0 against 0.5 is no blow-up
])
def test_comparison_passes_within_the_tolerance(cpu, device, tolerance, passed):
    c = G.Comparison("front end", "x", cpu=cpu, device=device)
    assert c.passed(tolerance) is passed


def test_skipped_or_troubled_parts_do_not_pass():
    assert not G.Comparison("front end", "x", skipped="weights missing").passed(1.0)
    assert not G.Comparison("training", "x", cpu=1.0, device=1.0, problems=["cpu: not finite"]).passed(1.0)


def test_a_disagreement_fails_the_check(monkeypatch, capsys):
    monkeypatch.setattr(G, "front_end_comparisons", lambda *a: [
        G.Comparison("front end", "agrees", cpu=10.0, device=10.0),
        G.Comparison("front end", "weightless", skipped="weights missing")])
    monkeypatch.setattr(G, "training_comparisons", lambda *a: [G.Comparison("training", "drifts", cpu=10.0, device=7.0)])
    assert cli.main(["perf", "--gpu-check", "--device", "cpu"]) == 1
    out = capsys.readouterr().out
    assert "drifts" in out and "FAILED" in out and "some parts disagree" in out
    assert "weightless" in out and "skipped: weights missing" in out


@pytest.mark.slow
def test_cpu_half_runs_every_front_end_and_objective(capsys, synth_tiny):
    """What CI runs of the check: both sides on the CPU, where the same seeds must give
    the same counts for every front end with a device option and every objective."""
    assert cli.main(["perf", "--gpu-check", "--device", "cpu", "--pairs", "1"]) == 0
    out = capsys.readouterr().out
    assert "every part agrees" in out
    for name in ("kornia-sift", "kornia-dense-sift", "disk-lightglue", "aliked-lightglue", "xfeat", "xfeat-lighterglue",
                 "proxy (orb)", "direct (orb, teacher kornia-dense-sift)", "es (orb)"):
        line = next(line for line in out.splitlines() if re.match(rf"(front end|training)\s+{re.escape(name)}\s", line))
        assert line.endswith("ok"), line
        cpu, device = (float(x) for x in line.split(name)[1].split()[:2])
        assert cpu == device and cpu > 0, line
