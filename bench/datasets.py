"""Datasets built from declarative TOML specs (schema: ``datasets_spec/README.md``).

Two built-in kinds: :class:`RoutesDataset` (traversals of one place under several
conditions, frame-indexed, with poses) and :class:`PairsDataset` (explicit pairs with
optional ground truth). Adapters for published layouts subclass these and are
registered as further kinds in the ``bench.datasets`` entry-point group.
"""

from __future__ import annotations

import importlib
import os
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, NoReturn

import numpy as np

from bench.config import ConfigError, load_toml
from bench.images import ResizePolicy, read_rgb, resize_rgb

SPEC_DIR = Path(__file__).resolve().parent.parent / "datasets_spec"


def cache_dir() -> Path:
    """``$BENCH_CACHE`` or ``~/.cache/matchbench``: rendered data, labels, checkpoints."""
    return Path(os.environ.get("BENCH_CACHE") or Path.home() / ".cache" / "matchbench")


def spec_paths() -> dict[str, Path]:
    """Named specs: ``datasets_spec/*.toml`` plus folders listed in ``$BENCH_SPEC_PATH``."""
    dirs = [SPEC_DIR] + [Path(p) for p in os.environ.get("BENCH_SPEC_PATH", "").split(os.pathsep) if p]
    found: dict[str, Path] = {}
    for d in dirs:
        for path in sorted(d.glob("*.toml")):
            found.setdefault(path.stem, path)
    return found


def resolve_spec(name_or_path: str | os.PathLike) -> Path:
    text = str(name_or_path)
    if text.endswith(".toml") or os.sep in text:
        path = Path(text)
        if not path.is_file():
            raise ConfigError(f"dataset spec {path} not found")
        return path
    known = spec_paths()
    if text not in known:
        import difflib

        close = difflib.get_close_matches(text, known, n=3, cutoff=0.4)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        raise ConfigError(
            f"unknown dataset {text!r}.{hint} Known: {', '.join(sorted(known))}; or pass a path to a .toml spec"
        )
    return known[text]


_ENV = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::-([^}]*))?\}")


def expand_env(text: str) -> str:
    def sub(m: re.Match) -> str:
        name, default = m.group(1), m.group(2)
        if name == "BENCH_CACHE":
            return str(cache_dir())
        value = os.environ.get(name)
        if value is None:
            if default is None:
                raise ConfigError(f"environment variable {name} is not set (used in a dataset root)")
            return str(default)
        return value

    return _ENV.sub(sub, text)


class SpecReader:
    """Typed access to a spec's fields; every error names the file and the field."""

    def __init__(self, data: dict, path: Path) -> None:
        self.data = data
        self.path = path

    def get(self, dotted: str, typ: type | tuple[type, ...], default: Any = ..., table: dict | None = None) -> Any:
        cur: Any = self.data if table is None else table
        parts = dotted.split(".")
        for i, part in enumerate(parts):
            if not isinstance(cur, dict) or part not in cur:
                if default is not ...:
                    return default
                raise ConfigError(f"{self.path}: missing field '{dotted}' (expected {_type_name(typ)})")
            cur = cur[part]
        if not isinstance(cur, typ) or (isinstance(cur, bool) and bool not in _as_tuple(typ)):
            raise ConfigError(
                f"{self.path}: field '{dotted}' must be {_type_name(typ)}, got {type(cur).__name__} {cur!r}"
            )
        return cur

    def check_known(self, allowed: set[str], table: dict | None = None, prefix: str = "") -> None:
        for key in (self.data if table is None else table):
            if key not in allowed:
                import difflib

                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
                raise ConfigError(
                    f"{self.path}: unknown field '{prefix}{key}'{hint}; allowed: {', '.join(sorted(allowed))}"
                )


def _as_tuple(t: type | tuple[type, ...]) -> tuple[type, ...]:
    return t if isinstance(t, tuple) else (t,)


def _type_name(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", list: "a list", dict: "a table", bool: "true/false"}
    return " or ".join(names.get(x, x.__name__) for x in _as_tuple(t))


@dataclass(frozen=True)
class Pair:
    """One image pair to evaluate.

    Attributes:
        pair_id: unique and stable within the dataset (used to resume runs).
        sequence: row group of Table I (a route, an HPatches sequence, ...).
        conditions: ``"map-query"`` condition label, e.g. ``"clone-night"``.
        image1, image2: paths of the map (reference) and query images.
        query_index: position of the query frame in its traversal (-1 if none).
        map_index: index of the map frame (-1 if none).
        query_position: ``(x, y, z)`` metres of the query frame, for dead reckoning.
        gt: ground truth, e.g. ``{"type": "homography", "file": path}`` in native pixels.
        map_condition, query_condition: the two condition names (routes datasets).
    """

    pair_id: str
    sequence: str
    conditions: str
    image1: str
    image2: str
    query_index: int = -1
    map_index: int = -1
    query_position: tuple[float, float, float] | None = None
    gt: dict | None = field(default=None, compare=False, hash=False)
    map_condition: str = ""
    query_condition: str = ""


class Dataset:
    """Base of every dataset kind: spec, root, resize policy, image loading."""

    kind: ClassVar[str] = ""
    description: ClassVar[str] = ""
    allowed_fields: ClassVar[set[str]] = {"name", "kind", "description", "root", "licence", "images", "bayer"}

    def __init__(self, spec: dict, spec_path: Path, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> None:
        self.spec_path = Path(spec_path)
        self.reader = SpecReader(spec, self.spec_path)
        self.reader.check_known(self.allowed_fields)
        self.spec = spec
        self.name = self.reader.get("name", str)
        self.licence = self.reader.get("licence", str, "")
        self.bayer = self.reader.get("bayer", str, None)
        self.data_root = Path(data_root) if data_root else (Path(os.environ["BENCH_DATA_ROOT"]) if os.environ.get("BENCH_DATA_ROOT") else None)
        images = self.reader.get("images", dict, {})
        self.reader.check_known({"resize", "height", "width_multiple"}, images, "images.")
        spec_policy = ResizePolicy.parse(
            self.reader.get("images.resize", str, None), self.reader.get("images.height", int, None),
            self.reader.get("images.width_multiple", int, 1), where=f"{self.spec_path}: images",
        )
        self.resize = resize if resize is not None and resize.active else spec_policy

    @cached_property
    def root(self) -> Path:
        raw = expand_env(self.reader.get("root", str))
        path = Path(raw).expanduser()
        if not path.is_absolute():
            path = (self.data_root / path) if self.data_root else (self.spec_path.parent / path)
        return path

    def load_image(self, path: str | os.PathLike) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB, resized by the dataset's policy."""
        return resize_rgb(read_rgb(Path(path), self.bayer), self.resize)

    def prepare(self, pairs: list[Pair]) -> None:
        """Make sure every file the pairs need exists (generators render here)."""

    def fingerprint_files(self, pairs: list[Pair]) -> list[Path]:
        return sorted({Path(p.image1) for p in pairs} | {Path(p.image2) for p in pairs})

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind, "spec": str(self.spec_path), "root": str(self.root),
                "resize": self.resize.as_dict(), "licence": self.licence}


def load_dataset(name_or_path: str | os.PathLike, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> Dataset:
    """Build the dataset a spec describes (``bench.dataset`` is this)."""
    from bench import registry

    path = resolve_spec(name_or_path)
    spec = load_toml(path)
    kind = SpecReader(spec, path).get("kind", str)
    try:
        cls = registry.get("dataset", kind)
    except registry.UnknownNameError as exc:
        raise ConfigError(f"{path}: field 'kind': {exc}") from None
    dataset: Dataset = cls(spec, path, data_root=data_root, resize=resize)
    return dataset


# --------------------------------------------------------------------------- routes


def read_poses(path: Path, fmt: str) -> np.ndarray:
    """``(N, 4, 4)`` T_world_camera from a KITTI-layout file (12 numbers a row) or ``(N, 3)``
    positions padded into translation-only poses for ``fmt == "xyz"``."""
    try:
        rows = np.loadtxt(path, ndmin=2, comments="#")
    except ValueError as exc:
        raise ConfigError(f"{path}: cannot parse poses ({exc}); expected numbers, one frame per row") from None
    want = {"kitti": 12, "xyz": 3}
    if fmt not in want:
        raise ConfigError(f"poses_format {fmt!r} unknown; expected one of {sorted(want)}")
    if rows.shape[1] != want[fmt]:
        raise ConfigError(f"{path}: expected {want[fmt]} numbers per row ({fmt} poses), got {rows.shape[1]}")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if fmt == "kitti":
        poses[:, :3, :] = rows.reshape(-1, 3, 4)
    else:
        poses[:, :3, 3] = rows
    return poses


class RoutesDataset(Dataset):
    """Frame-indexed traversals: ``routes`` x ``conditions`` x frames, with poses."""

    kind = "routes"
    description = "routes under several conditions, frame-indexed, poses in metres (schema: datasets_spec/README.md)"
    allowed_fields = Dataset.allowed_fields | {"layout", "routes", "conditions", "frames", "splits", "protocol", "generate"}
    protocol_defaults: ClassVar[dict[str, Any]] = {
        "condition_pairs": None, "correspondence": "index", "query_offset": 1, "train_window": 3, "frame_step": 1,
    }

    def __init__(self, spec: dict, spec_path: Path, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> None:
        super().__init__(spec, spec_path, data_root, resize)
        r = self.reader
        r.check_known({"image", "poses", "poses_format", "intrinsics"}, r.get("layout", dict), "layout.")
        self.image_pattern: str = r.get("layout.image", str)
        poses = r.get("layout.poses", (str, list))
        self.pose_patterns = [poses] if isinstance(poses, str) else list(poses)
        self.poses_format = r.get("layout.poses_format", str, "kitti")
        self.intrinsics_pattern = r.get("layout.intrinsics", str, None)
        self.route_names = [str(x) for x in r.get("routes", list)]
        self.condition_names = [str(x) for x in r.get("conditions", list)]
        self.frames: int | None = r.get("frames", int, None)
        self.splits = {k: [str(x) for x in v] for k, v in r.get("splits", dict, {"test": self.route_names}).items()}
        for split, routes in self.splits.items():
            unknown = set(routes) - set(self.route_names)
            if unknown:
                raise ConfigError(f"{self.spec_path}: splits.{split} names routes {sorted(unknown)} not in 'routes'")
        proto = r.get("protocol", dict, {})
        r.check_known(set(self.protocol_defaults), proto, "protocol.")
        self.protocol = {**self.protocol_defaults, **proto}
        if self.protocol["correspondence"] not in ("index", "nearest"):
            raise ConfigError(f"{self.spec_path}: protocol.correspondence must be 'index' or 'nearest'")
        self.generate = r.get("generate", dict, None)

    # -- paths and poses --------------------------------------------------------------
    def image_path(self, route: str, condition: str, frame: int) -> Path:
        return self.root / self.image_pattern.format(route=route, condition=condition, frame=frame)

    def pose_path(self, route: str, condition: str) -> Path:
        candidates = [self.root / p.format(route=route, condition=condition) for p in self.pose_patterns]
        for c in candidates:
            if c.is_file():
                return c
        raise ConfigError(
            f"{self.spec_path}: no pose file for route {route!r} condition {condition!r}; looked for "
            + ", ".join(str(c) for c in candidates)
            + (". Render it with `python -m bench data synth`" if self.generate else "")
        )

    def poses(self, route: str, condition: str) -> np.ndarray:
        """``(N, 4, 4)`` T_world_camera for every frame of the traversal."""
        poses = read_poses(self.pose_path(route, condition), self.poses_format)
        if self.frames is not None and len(poses) < self.frames:
            raise ConfigError(
                f"{self.pose_path(route, condition)}: {len(poses)} pose rows, but the spec says frames = {self.frames}"
            )
        return poses[: self.frames] if self.frames is not None else poses

    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` camera centres in metres."""
        return self.poses(route, condition)[:, :3, 3]

    def num_frames(self, route: str, condition: str) -> int:
        if self.frames is not None:
            return self.frames
        return len(self.poses(route, condition))

    def routes(self, split: str) -> list[str]:
        if split not in self.splits:
            raise ConfigError(f"{self.spec_path}: no split {split!r}; splits are {sorted(self.splits)}")
        return self.splits[split]

    def condition_pairs(self) -> list[tuple[str, str]]:
        pairs = self.protocol["condition_pairs"]
        if not pairs:
            first = self.condition_names[0]
            return [(first, c) for c in self.condition_names]
        for p in pairs:
            if len(p) != 2 or any(c not in self.condition_names for c in p):
                raise ConfigError(
                    f"{self.spec_path}: protocol.condition_pairs entry {p!r} must be [map, query] of {self.condition_names}"
                )
        return [tuple(p) for p in pairs]

    def _generate(self, routes: list[str], conditions: list[str], frames: list[int] | None) -> None:
        if not self.generate:
            return
        gen = dict(self.generate)
        target = gen.pop("function", None)
        if not target or ":" not in target:
            raise ConfigError(f"{self.spec_path}: generate.function must be 'module:function'")
        module, fn = target.split(":", 1)
        getattr(importlib.import_module(module), fn)(self.root, routes, conditions, frames, **gen)

    def ensure_metadata(self, routes: list[str], conditions: list[str]) -> None:
        """With a generator: write poses and intrinsics (no frames) so pairs can be listed."""
        self._generate(routes, conditions, [])

    def prepare(self, pairs: list[Pair]) -> None:
        """With a generator: render the frames these pairs need and nothing more."""
        routes = sorted({p.sequence for p in pairs})
        conditions = sorted({c for p in pairs for c in (p.map_condition, p.query_condition)})
        frames = sorted({i for p in pairs for i in (p.query_index, p.map_index) if i >= 0})
        self._generate(routes, conditions, frames)


# --------------------------------------------------------------------------- pairs


class PairsDataset(Dataset):
    """Explicit pairs with optional ground truth (identity, homography, correspondences)."""

    kind = "pairs"
    description = "explicit image pairs, optional ground truth (identity, homography, point correspondences)"
    allowed_fields = Dataset.allowed_fields | {"pairs"}
    pair_fields = {"sequence", "conditions", "image1", "image2", "gt", "gt_file", "id"}
    gt_types = ("none", "identity", "homography", "correspondences")

    def __init__(self, spec: dict, spec_path: Path, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> None:
        super().__init__(spec, spec_path, data_root, resize)
        self.entries = self.reader.get("pairs", list)
        if not self.entries:
            raise ConfigError(f"{self.spec_path}: field 'pairs' is empty; add [[pairs]] tables")
        for i, e in enumerate(self.entries):
            if not isinstance(e, dict):
                raise ConfigError(f"{self.spec_path}: pairs[{i}] must be a table")
            self.reader.check_known(self.pair_fields, e, f"pairs[{i}].")
            for f in ("image1", "image2"):
                self.reader.get(f, str, table=e) if f in e else self._missing(i, f)
            gt = e.get("gt", "none")
            if gt not in self.gt_types:
                raise ConfigError(f"{self.spec_path}: pairs[{i}].gt must be one of {self.gt_types}, got {gt!r}")
            if gt in ("homography", "correspondences") and "gt_file" not in e:
                raise ConfigError(f"{self.spec_path}: pairs[{i}] has gt = {gt!r} but no gt_file")

    def _missing(self, i: int, f: str) -> NoReturn:
        raise ConfigError(f"{self.spec_path}: pairs[{i}] is missing field '{f}' (expected a string path)")

    def pairs(self, split: str = "test") -> list[Pair]:
        out = []
        for i, e in enumerate(self.entries):
            seq = str(e.get("sequence", self.name))
            cond = str(e.get("conditions", "-"))
            pid = str(e.get("id", f"{seq}/{Path(e['image1']).stem}-{Path(e['image2']).stem}"))
            gt = None if e.get("gt", "none") == "none" else {"type": e["gt"], "file": str(self.root / e["gt_file"]) if "gt_file" in e else None}
            out.append(Pair(pid, seq, cond, str(self.root / e["image1"]), str(self.root / e["image2"]), i, 0, None, gt))
        ids = [p.pair_id for p in out]
        if len(set(ids)) != len(ids):
            dup = sorted({x for x in ids if ids.count(x) > 1})
            raise ConfigError(f"{self.spec_path}: duplicate pair ids {dup}; give each [[pairs]] an 'id'")
        return out
