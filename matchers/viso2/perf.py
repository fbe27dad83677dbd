"""Stand-alone timing of the viso2 port: ``python -m matchers.viso2.perf``.

Prints the first-call compile (or cache-load) time, the median time per pair of
each perf-suite pair after warm-up and the per-stage times. The reference's
``ref_ms_median5`` (``timing.csv``) was measured on another machine: it is shown
for orientation, not as a ratio. To compare two commits, time them side by side:
``python -m bench perf --matcher viso2 --baseline DIR``.
"""

from __future__ import annotations

import argparse
import statistics
import time

from . import Viso2


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=15, help="timed calls per pair (median reported)")
    args = ap.parse_args(argv)

    compile_s = Viso2.warmup()
    print(f"first call (numba compile or cache load): {compile_s:.2f} s")
    matcher = Viso2()
    ref_ms = Viso2.perf_reference_ms()
    for label, img1, img2 in Viso2.perf_suite():
        matcher.match(img1, img2)
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            res = matcher.match(img1, img2)
            times.append(time.perf_counter() - t0)
        ms = 1e3 * statistics.median(times)
        ref = ref_ms.get(label)
        ratio = f" (reference {ref:.2f} ms, measured elsewhere, not comparable)" if ref else ""
        print(f"{label} ({img1.shape[0]}x{img1.shape[1]}): {res.num_inliers}/{res.num_matches} inliers, "
              f"median {ms:.2f} ms{ratio}")
        stages = matcher.profile_stages(img1, img2)
        print("   stages ms: " + ", ".join(f"{k} {1e3 * v:.2f}" for k, v in stages.items()))


if __name__ == "__main__":
    main()
