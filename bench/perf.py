"""``python -m bench perf``: speed figures measured side by side in one process.

* ``--matcher M`` (repeatable): median seconds per pair of ``bench run`` (one worker,
  fresh run folder, so loading, transform, matching and the run store all count) and of
  the bare calls on the same pairs (``cv2.imread`` + resize + gray + detect/describe +
  match + ``cv2.findFundamentalMat`` for the OpenCV front ends; ``cv2.imread`` + resize +
  the transform's uint8 path + the matcher call for others), and their ratio: the
  harness overhead. Matchers may offer ``warmup()`` (compile seconds), ``perf_suite()``
  (labelled image pairs) and ``profile_stages(img1, img2)`` (seconds per stage); they
  are reported too.
* ``--baseline DIR`` (a checkout of another commit, e.g. ``git worktree add --detach ../base main``):
  the perf suite is also timed by that checkout's code in a second process on the same
  decoded images, calls alternating between the two (3 warm-ups each, then the median
  of ``--repeat`` calls per pair, at least 5), and the ratio this/baseline is printed
  with a check that both give the same counts. This is the only comparison that holds
  on a shared machine: both sides see the same load.
* ``--full-run`` (with ``--baseline``): whole ``bench run`` invocations of the test split
  (``--dataset``, default synth; all cores), this checkout and the baseline in turn,
  ``--repeat`` each in fresh run folders: wall time, pairs per second, detections per
  pair (the ``extractions`` column; a checkout without it detects both images of every
  pair) and whether every pair's inliers and matches are the same.
* Times a matcher publishes for another machine (viso2's ``timing.csv`` of the C++
  reference) are printed as such, never as a ratio.
* ``--differentiable``: seconds per pair of each differentiable front end, forward and
  forward + backward through the direct objective, its forward stages, and the direct
  training step's pairs per second (:mod:`bench.perf_differentiable`).
* ``--synth``: the synthetic renderer's own report.
* ``--executors``: pairs per second of ``bench run`` of the first ``--matcher`` (default
  orb) on every test pair, local process pool vs a local Ray instance, side by side
  (:func:`bench.ray_executor.compare_executors`).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--matcher", action="append", default=[], help="matcher to time (repeatable)")
    p.add_argument("--transform", default="gray", help="transform applied before matching")
    p.add_argument("--dataset", default=None, help="default: synth when it renders here, else robotcar-pairs")
    p.add_argument("--pairs", type=int, default=None,
                   help="number of pairs to time (default 20; --training: 32 training pairs)")
    p.add_argument("--repeat", type=int, default=3, help="timing repeats (median taken)")
    p.add_argument("--synth", action="store_true", help="time the synthetic renderer")
    p.add_argument("--baseline", default=None, metavar="DIR",
                   help="checkout of another commit: time its code side by side on the perf suite")
    p.add_argument("--warmups", type=int, default=3, help="untimed calls per pair and side before timing")
    p.add_argument("--full-run", action="store_true",
                   help="with --baseline: time whole bench run invocations of the test split, both checkouts in turn")
    p.add_argument("--executors", action="store_true", help="pairs/s: local pool vs Ray (needs matchbench[ray])")
    p.add_argument("--workers", type=int, default=None, help="--executors: processes / Ray CPUs (default: all cores)")
    from bench.perf_differentiable import configure_parser as differentiable_options
    from bench.perf_train import configure_parser as training_options

    training_options(p)
    differentiable_options(p)


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _bare_read(path: str, resize, code=None):
    """cv2.imread + cv2.resize: the decoding a harness-free script does (RGB, or ``code``)."""
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    th, tw = resize.target(h, w)
    if (th, tw) != (h, w):
        img = cv2.resize(img, (tw, th), interpolation=cv2.INTER_AREA if th < h else cv2.INTER_LINEAR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB if code is None else code)


def bare_opencv(matcher, path1: str, path2: str, resize) -> int:
    """The same work as a bench run of an OpenCV matcher, with no harness around it:
    OpenCV's own decoding and gray conversion, then the plugin's ``bare_match`` perf hook
    (bare OpenCV calls, no MatchResult)."""
    import cv2

    grays = [_bare_read(path, resize, cv2.COLOR_BGR2GRAY) for path in (path1, path2)]
    return int(matcher.bare_match(grays[0], grays[1]))


def _default_dataset() -> str:
    try:
        import bench.synth  # noqa: F401

        return "synth"
    except ImportError:
        return "robotcar-pairs"


def perf_matcher(name: str, args: argparse.Namespace) -> list[str]:
    import bench
    from bench.evaluate import resolve
    from bench.executor import single_thread
    from bench.plugins import matcher_class

    single_thread()
    lines = [f"== {name}"]
    cls = matcher_class(name)
    if cls.provides("warmup"):
        lines.append(f"first-call compile/load: {cls.warmup():.2f} s")
    if cls.provides("perf_suite"):
        lines += _suite_lines(name, cls, args)
    dataset = args.dataset or _default_dataset()
    _config, ds, pairs, _job = resolve(name, args.transform, dataset)
    pairs = pairs[: args.pairs or 20]
    ds.prepare(pairs)
    matcher = bench.matcher(name)
    if matcher.provides("bare_match") and args.transform == "gray":
        def bare():
            for p in pairs:
                bare_opencv(matcher, p.image1, p.image2, ds.resize)
        bare_label = "bare OpenCV calls"
    else:
        transform = bench.transform(args.transform).eval()

        def bare():
            for p in pairs:
                matcher.match(*transform.apply_uint8(_bare_read(p.image1, ds.resize), _bare_read(p.image2, ds.resize)))
        bare_label = "bare calls"

    def full():
        with tempfile.TemporaryDirectory() as out:
            _run_quiet(name, args.transform, ds, out, len(pairs))

    bare()  # warm caches (files, OpenCV, torch)
    full()
    t_bare = _median_time(bare, args.repeat) / len(pairs)
    t_full = _median_time(full, args.repeat) / len(pairs)
    lines.append(f"dataset {ds.name}, {len(pairs)} pairs, resize {ds.resize.describe()}, one core")
    lines.append(f"bench run:      {t_full * 1e3:8.2f} ms per pair")
    lines.append(f"{bare_label + ':':16s}{t_bare * 1e3:8.2f} ms per pair")
    lines.append(f"overhead:       {100 * (t_full / t_bare - 1):+.1f} % (ratio {t_full / t_bare:.3f})")
    if matcher.provides("match_batch"):
        lines += _perf_batched(matcher, args.transform, pairs, ds.resize, args.repeat)
    if matcher.splits():
        lines.append("  (bench run detects each image once per run; the bare calls detect both images of every pair)")
    return lines


def _suite_lines(name: str, cls, args: argparse.Namespace) -> list[str]:
    import bench

    suite = cls.perf_suite()
    m = bench.matcher(name)
    repeat = max(5, args.repeat)
    lines = []
    if args.baseline:
        with BaselineMatcher(args.baseline, name, suite) as base:
            lines.append(f"side by side with {base.describe()}: calls alternate, {args.warmups} warm-ups, "
                         f"median of {repeat}")
            lines.append(f"  first-call compile/load of the baseline: {base.warmup_s:.2f} s")
            for i, (label, a, b) in enumerate(suite):
                t_new, t_base, same = _alternate(lambda a=a, b=b: m.match(a, b), lambda i=i: base.match(i), repeat,
                                                 args.warmups)
                lines.append(f"{label}: {t_new * 1e3:.1f} ms per pair vs baseline {t_base * 1e3:.1f} ms, "
                             f"ratio {t_new / t_base:.2f} ({same})")
                lines += _stage_lines(m, a, b)
    else:
        for label, a, b in suite:
            m.match(a, b)
            t = _median_time(lambda a=a, b=b: m.match(a, b), repeat)
            lines.append(f"{label}: median {t * 1e3:.1f} ms per pair")
            lines += _stage_lines(m, a, b)
    reference = cls.perf_reference_ms()
    if reference:
        lines.append("reference implementation, measured elsewhere, not comparable: "
                     + ", ".join(f"{label} {ms:.1f} ms" for label, ms in reference.items()))
    return lines


def _stage_lines(m, a, b) -> list[str]:
    stages = m.profile_stages(a, b)
    if not stages:
        return []
    return ["  stages: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in stages.items())]


def _alternate(new, base, repeat: int, warmups: int) -> tuple[float, float, str]:
    """Median seconds of ``new()`` and ``base()`` called in turn (who goes first alternates).

    ``base()`` returns ``(seconds, inliers, matches)`` timed on its side; the last
    string says whether the two gave the same counts.
    """
    for _ in range(warmups):
        new()
        base()
    t_new, t_base = [], []
    counts = set()
    for r in range(repeat):
        for side in ((0, 1) if r % 2 == 0 else (1, 0)):
            if side == 0:
                t0 = time.perf_counter()
                res = new()
                t_new.append(time.perf_counter() - t0)
                counts.add(("new", res.num_inliers, res.num_matches))
            else:
                seconds, inl, mat = base()
                t_base.append(seconds)
                counts.add(("base", inl, mat))
    got = {side: (i, m) for side, i, m in counts}
    if len(counts) == 2 and got["new"] == got["base"]:
        same = f"same counts {got['new'][0]}/{got['new'][1]}"
    else:
        same = "COUNTS DIFFER: " + ", ".join(f"{s} {i}/{m}" for s, i, m in sorted(counts))
    return statistics.median(t_new), statistics.median(t_base), same


# The baseline side: runs with the other checkout first on sys.path and answers pickled
# requests on its stdin/stdout; whatever the code under test prints goes to stderr.
_BASELINE_SERVER = r"""
import os, pickle, sys, time
sys.path.insert(0, os.getcwd())
reply = os.fdopen(os.dup(1), "wb")
os.dup2(2, 1)
requests = sys.stdin.buffer
import bench
from bench.executor import single_thread
single_thread()
name, suite = pickle.load(requests)
matcher = bench.matcher(name)
cls = type(matcher)
t0 = time.perf_counter()
if hasattr(cls, "warmup"):
    cls.warmup()
warm = time.perf_counter() - t0
import inspect
pickle.dump(([bench.__file__, inspect.getfile(cls)], warm), reply); reply.flush()
while True:
    i = pickle.load(requests)
    if i is None:
        break
    a, b = suite[i]
    t0 = time.perf_counter()
    res = matcher.match(a, b)
    pickle.dump((time.perf_counter() - t0, res.num_inliers, res.num_matches), reply); reply.flush()
"""


class BaselineMatcher:
    """A matcher of another checkout (``root``), in its own process, timed on request.

    Args:
        root: the other checkout's repository root (it must import as ``bench``).
        name: registry name of the matcher.
        suite: ``[(label, img1, img2)]`` sent once; :meth:`match` takes an index into it.
    """

    def __init__(self, root: str, name: str, suite) -> None:
        from pathlib import Path

        self.root = Path(root).resolve()
        if not (self.root / "bench" / "__init__.py").is_file():
            raise SystemExit(f"error: --baseline {root}: no bench/__init__.py there; give the root of a checkout "
                             "(e.g. git worktree add ../base main)")
        self.name = name
        self.suite = [(a, b) for _, a, b in suite]

    def __enter__(self) -> BaselineMatcher:  # noqa: PYI034 (typing.Self needs Python 3.11)
        import os
        import pickle
        import subprocess

        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(self.root), os.environ.get("PYTHONPATH", "")])}
        self.proc = subprocess.Popen([sys.executable, "-c", _BASELINE_SERVER], cwd=self.root, env=env,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        pickle.dump((self.name, self.suite), self.proc.stdin)
        self.proc.stdin.flush()
        try:
            files, self.warmup_s = pickle.load(self.proc.stdout)
        except EOFError:
            raise SystemExit(f"error: --baseline {self.root}: its matcher {self.name!r} failed to start "
                             "(see the messages above)") from None
        outside = [f for f in files if not str(f).startswith(str(self.root))]
        if outside:
            self.__exit__()
            raise SystemExit(f"error: --baseline {self.root}: the baseline process imported {outside[0]}, "
                             "not code of the baseline checkout")
        return self

    def match(self, i: int) -> tuple[float, int, int]:
        import pickle

        pickle.dump(i, self.proc.stdin)
        self.proc.stdin.flush()
        return pickle.load(self.proc.stdout)

    def describe(self) -> str:
        import subprocess

        commit = subprocess.run(["git", "-C", str(self.root), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, check=False).stdout.strip()
        return f"baseline {self.root} (commit {commit or 'unknown'})"

    def __exit__(self, *exc) -> None:
        import pickle

        try:
            pickle.dump(None, self.proc.stdin)
            self.proc.stdin.close()
        except (BrokenPipeError, OSError):
            pass
        self.proc.wait(timeout=30)


def full_run_lines(name: str, args: argparse.Namespace) -> list[str]:
    """``bench run`` of the whole test split, this checkout and ``args.baseline`` alternating."""
    import os
    import subprocess
    from pathlib import Path

    import pandas as pd

    from bench.report import read_pairs_csv

    here = Path(__file__).resolve().parents[1]
    sides = {"this": here, "baseline": BaselineMatcher(args.baseline, name, []).root}
    walls: dict[str, list[float]] = {side: [] for side in sides}
    tables: dict[str, pd.DataFrame] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(max(1, args.repeat)):
            for side in (("this", "baseline") if r % 2 == 0 else ("baseline", "this")):
                root = sides[side]
                out = Path(tmp) / f"{side}-{r}"
                cmd = [sys.executable, "-m", "bench", "run", "--matcher", name, "--transform", args.transform,
                       "--out", str(out), "--quiet"] + (["--dataset", args.dataset] if args.dataset else [])
                env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
                t0 = time.perf_counter()
                done = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, check=False)
                walls[side].append(time.perf_counter() - t0)
                if done.returncode != 0:
                    raise SystemExit(f"error: bench run in {root} failed (exit status {done.returncode}):\n"
                                     f"{done.stderr[-2000:]}")
                tables[side] = read_pairs_csv(next(out.glob("*/pairs.csv"))).set_index("pair_id").sort_index()
    lines = [(f"full bench run, {args.transform}, {len(tables['this'])} pairs, {args.repeat} runs per side "
             f"alternating with baseline {sides['baseline']}:")]
    for side, wall in walls.items():
        t = tables[side]
        per_pair = t["extractions"].mean() if "extractions" in t else 2.0
        note = "" if "extractions" in t else " (no per-image step: both images of every pair)"
        lines.append(f"  {side:8s} median wall {statistics.median(wall):7.1f} s "
                     f"({len(t) / statistics.median(wall):6.1f} pairs/s), detections per pair {per_pair:.2f}{note}, "
                     f"median {t['seconds'].median() * 1e3:.1f} ms per pair in its worker (the records' seconds)")
    ratio = statistics.median(walls["this"]) / statistics.median(walls["baseline"])
    cols = ["inliers", "matches"]
    same = tables["this"].index.equals(tables["baseline"].index) and tables["this"][cols].equals(tables["baseline"][cols])
    lines.append(f"  ratio this/baseline {ratio:.2f}; per-pair inliers and matches "
                 + ("identical" if same else "DIFFER"))
    return lines


def _perf_batched(matcher, transform_name: str, pairs, resize, repeat: int) -> list[str]:
    """Matching alone on decoded gray pairs: one pair per call vs ``match_batch``."""
    import bench

    transform = bench.transform(transform_name).eval()
    grays = [transform.apply_uint8(_bare_read(p.image1, resize), _bare_read(p.image2, resize)) for p in pairs]
    matcher.match_batch(grays)  # warm (kernels, allocator)
    t_one = _median_time(lambda: [matcher.match(*g) for g in grays], repeat) / len(grays)
    t_batch = _median_time(lambda: matcher.match_batch(grays), repeat) / len(grays)
    from bench.matching import DifferentiableMatcher

    device = matcher.device if isinstance(matcher, DifferentiableMatcher) else "cpu"
    where = f"{device}, batch_size {matcher.conf.get('batch_size', '?')}"
    return [f"matching only, one pair per call: {t_one * 1e3:8.2f} ms per pair ({where})",
            f"matching only, match_batch:       {t_batch * 1e3:8.2f} ms per pair (ratio {t_batch / t_one:.3f})"]


def _run_quiet(matcher: str, transform: str, ds, out: str, limit: int) -> None:
    import contextlib
    import io

    import bench

    with contextlib.redirect_stdout(io.StringIO()):
        bench.run(matcher, transform, ds, workers=1, out=out, progress=False, verbose=False, limit=limit)


def main(args: argparse.Namespace) -> int:
    if args.training:
        from bench.perf_train import training_lines

        print("\n".join(training_lines(args)))
        return 0
    if args.differentiable:
        from bench.perf_differentiable import differentiable_lines

        print("\n".join(differentiable_lines(args)))
        return 0
    if not args.matcher and not args.synth and not args.executors:
        print("error: give --matcher NAME (repeatable), --synth, --executors, --differentiable and/or --training",
              file=sys.stderr)
        return 2
    if args.full_run and not args.baseline:
        print("error: --full-run compares against a checkout: give --baseline DIR", file=sys.stderr)
        return 2
    out: list[str] = []
    if args.executors:
        from bench.ray_executor import compare_executors

        print("\n".join(compare_executors(args.matcher[0] if args.matcher else "orb", args.transform,
                                          args.dataset or _default_dataset(), args.workers, args.repeat)))
        return 0
    from tqdm import tqdm

    steps = [*args.matcher, *(["synthetic renderer"] if args.synth else [])]
    bar = tqdm(steps, desc="perf", unit="step", file=sys.stderr)
    for step in bar:
        bar.set_postfix_str(step)
        if step in args.matcher:
            out += full_run_lines(step, args) if args.full_run else perf_matcher(step, args)
        else:
            from bench.synth import perf_report

            out += ["== synthetic renderer", perf_report()]
    print("\n".join(out))
    return 0
