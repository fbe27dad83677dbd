"""``python -m bench perf``: speed figures measured side by side in one process.

* ``--matcher M`` (repeatable): median seconds per pair of ``bench run`` (one worker,
  fresh run folder, so loading, transform, matching and the run store all count) and of
  the bare calls on the same pairs (``cv2.imread`` + resize + gray + detect/describe +
  match + ``cv2.findFundamentalMat`` for the OpenCV front ends; ``cv2.imread`` + resize +
  the transform's uint8 path + the matcher call for others), and their ratio: the
  harness overhead. viso2 also prints the reference implementation's time on its suite.
  Matchers may offer ``warmup()`` (compile seconds), ``perf_suite()`` (labelled image
  pairs) and ``profile_stages(img1, img2)`` (seconds per stage); they are reported too.
* ``--synth``: the synthetic renderer's own report.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time


def configure_parser(p: argparse.ArgumentParser) -> None:
    p.add_argument("--matcher", action="append", default=[], help="matcher to time (repeatable)")
    p.add_argument("--transform", default="gray")
    p.add_argument("--dataset", default=None, help="default: synth when it renders here, else robotcar-pairs")
    p.add_argument("--pairs", type=int, default=20, help="number of pairs to time")
    p.add_argument("--repeat", type=int, default=3, help="timing repeats (median taken)")
    p.add_argument("--synth", action="store_true", help="time the synthetic renderer")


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
    """The same work as a bench run of an OpenCV matcher, with no harness around it."""
    import cv2
    import numpy as np

    grays = [_bare_read(path, resize, cv2.COLOR_BGR2GRAY) for path in (path1, path2)]
    f = matcher._features
    kp1, d1 = f.detectAndCompute(grays[0], None)
    kp2, d2 = f.detectAndCompute(grays[1], None)
    if d1 is None or d2 is None or len(d1) < 2 or len(d2) < 2:
        return 0
    knn = cv2.BFMatcher(matcher.norm).knnMatch(d1, d2, k=2)
    good = [m for m, n in (p for p in knn if len(p) == 2) if m.distance < matcher.conf["ratio"] * n.distance]
    if len(good) < 8:
        return 0
    p1 = np.float32([kp1[m.queryIdx].pt for m in good])
    p2 = np.float32([kp2[m.trainIdx].pt for m in good])
    cv2.setRNGSeed(0)
    _, mask = cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, matcher.conf["ransac_threshold"],
                                     matcher.conf["confidence"], matcher.conf["max_iters"])
    return int(mask.sum()) if mask is not None else 0


def _default_dataset() -> str:
    try:
        import bench.synth  # noqa: F401

        return "synth"
    except ImportError:
        return "robotcar-pairs"


def perf_matcher(name: str, args: argparse.Namespace) -> list[str]:
    import bench
    from bench import registry
    from bench.evaluate import resolve
    from bench.executor import single_thread
    from matchers._opencv import OpenCVMatcher

    single_thread()
    lines = [f"== {name}"]
    cls = registry.get("matcher", name)
    if hasattr(cls, "warmup"):
        lines.append(f"first-call compile/load: {cls.warmup():.2f} s")
    if hasattr(cls, "perf_suite"):
        m = bench.matcher(name)
        reference = cls.perf_reference_ms() if hasattr(cls, "perf_reference_ms") else {}
        for label, a, b in cls.perf_suite():
            m.match(a, b)
            t = _median_time(lambda: m.match(a, b), max(5, args.repeat))
            ref = reference.get(label)
            vs = f" (reference implementation {ref:.1f} ms: ratio {t * 1e3 / ref:.2f})" if ref else ""
            lines.append(f"{label}: median {t * 1e3:.1f} ms per pair{vs}")
            if hasattr(m, "profile_stages"):
                stages = m.profile_stages(a, b)
                lines.append("  stages: " + ", ".join(f"{k} {v * 1e3:.2f} ms" for k, v in stages.items()))
    dataset = args.dataset or _default_dataset()
    config, ds, pairs, job = resolve(name, args.transform, dataset)
    pairs = pairs[: args.pairs]
    ds.prepare(pairs)
    matcher = bench.matcher(name)
    if isinstance(matcher, OpenCVMatcher) and args.transform == "gray":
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
    if hasattr(matcher, "match_batch"):
        lines += _perf_batched(matcher, args.transform, pairs, ds.resize, args.repeat)
    return lines


def _perf_batched(matcher, transform_name: str, pairs, resize, repeat: int) -> list[str]:
    """Matching alone on decoded gray pairs: one pair per call vs ``match_batch``."""
    import bench

    transform = bench.transform(transform_name).eval()
    grays = [transform.apply_uint8(_bare_read(p.image1, resize), _bare_read(p.image2, resize)) for p in pairs]
    matcher.match_batch(grays)  # warm (kernels, allocator)
    t_one = _median_time(lambda: [matcher.match(*g) for g in grays], repeat) / len(grays)
    t_batch = _median_time(lambda: matcher.match_batch(grays), repeat) / len(grays)
    where = f"{getattr(matcher, 'device', 'cpu')}, batch_size {matcher.conf.get('batch_size', '?')}"
    return [f"matching only, one pair per call: {t_one * 1e3:8.2f} ms per pair ({where})",
            f"matching only, match_batch:       {t_batch * 1e3:8.2f} ms per pair (ratio {t_batch / t_one:.3f})"]


def _run_quiet(matcher: str, transform: str, ds, out: str, limit: int) -> None:
    import contextlib
    import io

    import bench

    with contextlib.redirect_stdout(io.StringIO()):
        bench.run(matcher, transform, ds, workers=1, out=out, progress=False, verbose=False, limit=limit)


def main(args: argparse.Namespace) -> int:
    if not args.matcher and not args.synth:
        print("error: give --matcher NAME (repeatable) and/or --synth", file=sys.stderr)
        return 2
    out: list[str] = []
    for name in args.matcher:
        out += perf_matcher(name, args)
    if args.synth:
        from bench.synth import perf_report

        out += ["== synthetic renderer", perf_report()]
    print("\n".join(out))
    return 0
