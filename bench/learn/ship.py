"""Ship a finished checkpoint with matchbench: ``python -m bench.learn.ship BEST_PT ...``.

Writes ``bench/pretrained/<transform>-<matcher>.json`` and ``.npz`` (the form
:func:`bench.checkpoints.shipped_checkpoint` finds and :func:`bench.checkpoints.load_checkpoint`
reads: no pickle), with the training's provenance: its recipe (the training config),
the data it was trained on, the commit and the time. A run whose training would be
exactly that one (same training data, front end, options, recipe and seed) then loads
it instead of training. For the maintainers of the default recipes' checkpoints
(``bench/pretrained/README.md``).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import sys
from pathlib import Path
from typing import Any

from bench.checkpoints import SHIPPED_DIR, SHIPPED_FORMAT, checkpoint_digest, is_finished, load_checkpoint, training_key
from bench.config import ConfigError
from bench.store import atomic_write


def ship(best: Path, out_dir: Path = SHIPPED_DIR) -> Path:
    """Write the shipped form of the finished checkpoint ``best`` into ``out_dir``; returns the JSON's path."""
    import numpy as np

    best = Path(best)
    if not is_finished(best):
        raise ConfigError(f"{best}: not the best.pt of a finished training (its latest.pt does not say finished)")
    obj = load_checkpoint(best)
    meta: dict[str, Any] = obj["meta"]
    name = f"{obj['transform']}-{meta.get('matcher')}"
    buf = io.BytesIO()
    np.savez(buf, **{k: v.detach().cpu().numpy() for k, v in sorted(obj["transform_state"].items())})
    weights = buf.getvalue()
    doc = {
        "format": SHIPPED_FORMAT,
        "transform": obj["transform"],
        "transform_conf": obj["transform_conf"],
        "training": training_key(best),
        "weights_sha256": hashlib.sha256(weights).hexdigest(),
        "provenance": {
            "from_checkpoint_sha1": checkpoint_digest(best),
            "trained_on": meta.get("dataset"),
            "commit": meta.get("git"),
            "created": meta.get("created"),
            "best_epoch": meta.get("epoch"),
            "licence": "MIT, as matchbench: trained by this project on its own synthetic routes",
        },
        "meta": meta,
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / f"{name}.json"
    atomic_write(target.with_suffix(".npz"), weights)
    atomic_write(target, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
    return target


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.learn.ship", description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="best.pt files of finished trainings")
    p.add_argument("--out", type=Path, default=SHIPPED_DIR, help=f"folder (default {SHIPPED_DIR})")
    args = p.parse_args(argv)
    try:
        for best in args.checkpoints:
            print(ship(best, args.out))
    except (ConfigError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
