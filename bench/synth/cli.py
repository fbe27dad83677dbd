"""``bench data`` command: ``data synth`` renders synthetic routes, ``data show`` writes a
contact sheet (one frame under every condition, plus depth) as a PNG."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from bench.config import load_toml
from bench.datasets import cache_dir

ALL_CONDITIONS = ["clone", "morning", "sunset", "overcast", "night"]


def configure_parser(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="data_command", required=True)
    s = sub.add_parser("synth", help="render the synthetic VKITTI-like routes (resumable)")
    s.add_argument("--preset", default="default", choices=["default", "small", "tiny"])
    s.add_argument("--routes", type=int, default=None, help="number of routes (worlds)")
    s.add_argument("--frames", type=int, default=None, help="frames per route")
    s.add_argument("--conditions", nargs="+", default=None, help=f"default: {' '.join(ALL_CONDITIONS)}")
    s.add_argument("--size", default=None, help="HxW, default 192x640")
    s.add_argument("--seed", type=int, default=None)
    s.add_argument("--repeat-traversals", action="store_true",
                   help="non-clone conditions get their own nearby drive (own poses)")
    s.add_argument("--out", default=None, help="dataset folder (default: the cache folder the dataset spec uses)")
    v = sub.add_parser("show", help="contact sheet of one frame under every condition plus depth")
    v.add_argument("dataset", help="dataset name (datasets_spec/<name>.toml) or a spec path")
    v.add_argument("--route", required=True, help="route name or index")
    v.add_argument("--frame", type=int, required=True)
    v.add_argument("--out", default=None, help="PNG path (default: <dataset>_<route>_<frame>.png)")


def main(args: argparse.Namespace) -> int:
    if args.data_command == "synth":
        return _synth(args)
    return _show(args)


def _synth(args) -> int:
    from .generate import ensure, resolve_params, route_names

    custom = any(x is not None for x in (args.routes, args.frames, args.size, args.seed)) or args.repeat_traversals
    p = resolve_params(args.preset, routes=args.routes, frames=args.frames, size=args.size, seed=args.seed,
                       repeat_traversals=True if args.repeat_traversals else None)
    if args.out:
        root = Path(args.out)
    elif custom:
        tag = f"{args.preset}-r{p['routes']}-f{p['frames']}-{p['height']}x{p['width']}-s{p['seed']}" + (
            "-rep" if p["repeat_traversals"] else "")
        root = cache_dir() / "synth" / tag
    else:
        root = cache_dir() / "synth" / args.preset
    conditions = args.conditions or ALL_CONDITIONS
    overrides = {k: p[k] for k in ("height", "width", "seed", "repeat_traversals")}
    overrides.update(n_routes=p["routes"], n_frames=p["frames"])
    ensure(root, route_names(p["routes"]), conditions, None, preset=args.preset, **overrides)
    print(root)
    return 0


def _spec_path(name: str) -> Path:
    if name.endswith(".toml"):
        return Path(name)
    here = Path(__file__).resolve().parents[2] / "datasets_spec" / f"{name}.toml"
    return here


def _expand(s: str) -> str:
    import re

    def rep(m):
        var, default = m.group(1), m.group(3)
        if var == "BENCH_CACHE" and default is None:
            default = str(cache_dir())
        return os.environ.get(var) or (default or "")

    return os.path.expanduser(re.sub(r"\$\{(\w+)(:-([^}]*))?\}", rep, s))


def _show(args) -> int:
    import cv2

    spec_file = _spec_path(args.dataset)
    spec = load_toml(spec_file)
    root = Path(_expand(spec["root"]))
    if not root.is_absolute():
        root = spec_file.parent / root
    routes = spec["routes"]
    route = routes[int(args.route)] if args.route.isdigit() and args.route not in routes else args.route
    conds = spec["conditions"]
    gen = dict(spec.get("generate", {}))
    fn = gen.pop("function", None)
    if fn == "bench.synth:ensure":
        from .generate import ensure

        ensure(root, [route], conds, [args.frame], **gen)
    lay = spec["layout"]
    tiles = []
    for c in conds:
        path = root / lay["image"].format(route=route, condition=c, frame=args.frame)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise SystemExit(f"data show: cannot read {path}")
        tiles.append(_label(img, c))
    dpath = root / route / conds[0] / "depth" / f"{args.frame:06d}.png"
    d = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
    if d is not None:
        dm = d.astype(np.float64) / 1000.0
        # inverse depth reads best: near is bright, sky (0) is black
        vis = np.where(d > 0, np.clip(4.0 / np.maximum(dm, 1e-3), 0, 1), 0.0)
        col = cv2.applyColorMap(np.round(vis * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)
        col[d == 0] = 0
        tiles.append(_label(col, "depth (inverse)"))
    sheet = np.concatenate(tiles, 0)
    out = Path(args.out or f"{spec.get('name', 'dataset')}_{route}_{args.frame:06d}.png")
    out.parent.mkdir(parents=True, exist_ok=True)
    params = [cv2.IMWRITE_PNG_COMPRESSION, 9] if out.suffix.lower() == ".png" else [cv2.IMWRITE_JPEG_QUALITY, 90]
    if not cv2.imwrite(str(out), sheet, params):
        raise SystemExit(f"data show: cannot write {out}; use a .png or .jpg path")
    print(out)
    return 0


def _label(img: np.ndarray, text: str) -> np.ndarray:
    import cv2

    img = img.copy()
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m bench.synth.cli")
    configure_parser(ap)
    sys.exit(main(ap.parse_args()))
