"""What ``tests/conftest.py`` starts in the background when pytest-xdist runs the suite:
the ``synth-tiny`` render and viso2's numba compile, once for every test process.

Without it each test process renders ``synth-tiny`` into its own cache and, in a fresh
clone (an empty numba cache), compiles the synthetic renderer's and viso2's kernels
itself: about 13 s and 18 s of one core each, paid once per test process (and again by
the worker processes that start before the cache is written).

``python -m tests._warm synth|viso2 SHARED`` writes ``SHARED/<what>.done`` holding ``ok``
when done, or the error, so the test processes waiting for it never wait in vain.
"""

from __future__ import annotations

import sys
import traceback
from pathlib import Path

#: Where the shared render goes under the shared folder; conftest copies it from there.
SYNTH_TINY = "synth-tiny"


def warm(what: str, shared: Path) -> None:
    if what == "synth":
        from bench.synth import ensure
        from tests.conftest import SYNTH_TINY_CONDITIONS, SYNTH_TINY_ROUTES

        ensure(shared / SYNTH_TINY, SYNTH_TINY_ROUTES, SYNTH_TINY_CONDITIONS, None, preset="tiny")
    elif what == "viso2":
        from matchers.viso2 import Viso2

        Viso2.warmup()
    else:
        raise ValueError(f"unknown warm-up {what!r}; expected synth or viso2")


def main(argv: list[str]) -> int:
    what, shared = argv[0], Path(argv[1])
    done = shared / f"{what}.done"
    try:
        warm(what, shared)
    except Exception:  # noqa: BLE001 - reported to the waiting test processes, which then do it themselves
        (shared / f"{what}.tmp").write_text(traceback.format_exc())
        (shared / f"{what}.tmp").rename(done)
        return 1
    (shared / f"{what}.tmp").write_text("ok")
    (shared / f"{what}.tmp").rename(done)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
