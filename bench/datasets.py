"""Datasets built from declarative TOML specs (schema: ``datasets_spec/README.md``).

Two built-in kinds: :class:`RoutesDataset` (traversals of one place under several
conditions, frame-indexed, with poses) and :class:`PairsDataset` (explicit pairs with
optional ground truth). Adapters for published layouts subclass these and are
registered as further kinds in the ``bench.datasets`` entry-point group.
"""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar, NoReturn

import numpy as np

from bench.config import ConfigError, load_toml, stable_hash
from bench.images import ResizePolicy, read_rgb, resize_rgb

SPEC_DIR = Path(__file__).resolve().parent.parent / "datasets_spec"


def cache_dir() -> Path:
    """``$BENCH_CACHE`` or ``~/.cache/matchbench``: rendered data, labels, checkpoints."""
    return Path(os.environ.get("BENCH_CACHE") or Path.home() / ".cache" / "matchbench")


DIGEST_CACHE = "file-digests.json"
_digests: dict[str, list] | None = None  # this process's copy of the digest cache


def file_digests(paths: Iterable[str | os.PathLike]) -> dict[str, str]:
    """SHA-1 of each file's content, by path: what identifies a dataset's images.

    Reading every image on every run would cost more than some runs, so a digest is
    cached (``$BENCH_CACHE/file-digests.json``) under the file's path, size,
    modification time, inode and status-change time, and recomputed when any of them
    differs. The status-change time (``st_ctime``) moves on every write and no tool
    can set it back, so a file rewritten with the same size and a restored mtime is
    hashed again. A missing file raises :class:`FileNotFoundError`.
    """
    global _digests
    if _digests is None:
        _digests = _read_digest_cache()
    out, changed = {}, False
    for path in paths:
        key = str(Path(path).resolve())
        st = os.stat(key)
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns]
        cached = _digests.get(key)
        if cached is None or cached[:4] != stamp:
            import hashlib

            digest = hashlib.sha1()
            with open(key, "rb") as fh:
                for block in iter(lambda: fh.read(1 << 20), b""):
                    digest.update(block)
            _digests[key] = cached = [*stamp, digest.hexdigest()]
            changed = True
        out[str(path)] = cached[4]
    if changed:
        _write_digest_cache(_digests)
    return out


def _read_digest_cache() -> dict[str, list]:
    import json

    try:
        data = json.loads((cache_dir() / DIGEST_CACHE).read_text())
    except (OSError, ValueError):  # none yet, or torn: it is only a cache
        return {}
    return {k: v for k, v in data.items() if isinstance(v, list) and len(v) == 5} if isinstance(data, dict) else {}


def _write_digest_cache(digests: dict[str, list]) -> None:
    import json

    from bench.store import atomic_write

    try:
        atomic_write(cache_dir() / DIGEST_CACHE, json.dumps(digests, separators=(",", ":")))
    except OSError:  # a read-only cache folder: digests are recomputed next time
        pass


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
        trace: what a person needs to check the pair by hand, copied into its row of
            ``pairs.csv``: ``image1``/``image2`` relative to the dataset root, and
            ``map_frame``/``query_frame``, the dataset's own frame ids (file numbers,
            vertex ids, timestamps), plus kind-specific ground truth (see docs/datasets.md).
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
    trace: dict = field(default_factory=dict, compare=False, hash=False)


#: ``(map poses (N, 4, 4), (K, (H, W)), query poses (M, 4, 4), (K, (H, W)))`` of a traversal pair.
TraversalGeometry = tuple[np.ndarray, tuple[np.ndarray, tuple[int, int]], np.ndarray, tuple[np.ndarray, tuple[int, int]]]

GEOMETRY_NOTE = ("verified inliers (Sampson distance to the true fundamental matrix) and relative pose errors, "
                 "from the camera poses and intrinsics")

# Columns of pairs.csv that are text even when they look like numbers ("0001", "000123").
#: The condition-pair label of a pair of two different places (a pairs spec's
#: ``conditions = "distractor"``): it shows the inlier count a wrong match reaches by
#: chance, so figures draw it apart from the true pairs and leave it out of their best
#: and mean.
DISTRACTOR = "distractor"


def is_distractor(conditions: Any) -> bool:
    """Whether a pair's ``conditions`` label marks it as a distractor (:data:`DISTRACTOR`)."""
    return str(conditions).strip().lower() == DISTRACTOR


PAIR_TEXT_COLUMNS = ("pair_id", "sequence", "conditions", "image1", "image2", "map_frame", "query_frame")


class Dataset:
    """Base of every dataset kind: spec, root, resize policy, image loading."""

    kind: ClassVar[str] = ""
    description: ClassVar[str] = ""
    overrides: dict = {}  # --set fields applied by load_dataset (recorded in describe())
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

    # -- splits: every kind declares its splits and how pairs are assigned to them -------
    ALL_SPLIT: ClassVar[str] = "all"

    def split_rules(self) -> dict[str, str]:
        """``{split name: how its pairs are chosen}``, ``test`` first. Every kind has ``test``
        (what ``bench run`` evaluates by default) and ``all`` (every pair of the dataset)."""
        return {"test": "every pair", self.ALL_SPLIT: "every pair"}

    def split_names(self) -> list[str]:
        """The splits :meth:`pairs` accepts."""
        return list(self.split_rules())

    def check_split(self, split: str) -> str:
        """``split`` if this dataset defines it, else a ConfigError listing the valid ones."""
        names = self.split_names()
        if split in names:
            return split
        import difflib

        close = difflib.get_close_matches(str(split), names, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        extra = ""
        if split == "train" or str(split).startswith("train"):
            extra = (" This dataset has no such training split: train the transform on another dataset "
                     "and evaluate it here, or declare a train split in the spec (docs/datasets.md, Splits).")
        raise ConfigError(f"dataset {self.name!r} ({self.spec_path}): no split {split!r}{hint}; "
                          f"its splits are {', '.join(names)}.{extra}")

    def train_split(self, split: str = "test") -> str | None:
        """The split that trains a model evaluated on ``split``, or None when this dataset
        has none (a transform evaluated here is trained on another dataset)."""
        self.check_split(split)
        names = self.split_names()
        if split.startswith("test-") and "train-" + split[5:] in names:
            return "train-" + split[5:]
        return "train" if "train" in names and split not in ("train", self.ALL_SPLIT) else None

    def pairs(self, split: str = "test", condition_pairs: Any = None, query_offset: int | None = None) -> list[Pair]:
        """The evaluation pairs of ``split``: the public way to list a dataset's pairs.

        Args:
            split: one of :meth:`split_names`; an unknown one is a ConfigError listing them.
            condition_pairs: ``[(map, query), ...]`` condition names to keep instead of the
                spec's protocol (routes), or ``"map-query"`` labels to keep (pairs).
            query_offset: routes only: query frame = map frame + offset.
        """
        raise NotImplementedError(f"dataset kind {self.kind!r} does not list pairs")

    def training_pairs(self, split: str = "train", window: int | None = None, condition_pairs: Any = None) -> list[Pair]:
        """Pairs a learned transform trains on; the pairs of ``split`` unless the kind
        pairs frames more densely for training (routes: every map frame within a window)."""
        return self.pairs(split, condition_pairs)

    def relative(self, path: str | os.PathLike) -> str:
        """``path`` relative to the dataset root (POSIX), or as given when outside it."""
        try:
            return Path(path).relative_to(self.root).as_posix()
        except ValueError:
            return str(path)

    def portable_path(self, path: str | os.PathLike) -> str:
        """``path`` as it reads wherever the dataset lies: relative to the dataset root,
        else to the spec's folder, else the file name alone (its content is hashed
        beside it wherever a run's identity uses it)."""
        for base in (self.root, self.spec_path.parent):
            try:
                return Path(path).resolve().relative_to(Path(base).resolve()).as_posix()
            except ValueError:
                continue
        return Path(path).name

    def identity(self) -> dict:
        """What of :meth:`describe` decides a run's numbers, without where the spec and
        the data lie (``spec``, ``root``): the same spec and images in two checkouts or
        on two machines give the same run id and the same checkpoint folder. The spec's
        content (its ``root`` and ``description`` left out) stands for its path."""
        out = {k: v for k, v in self.describe().items() if k not in ("spec", "root")}
        out["spec_sha1"] = stable_hash({k: v for k, v in self.spec.items() if k not in ("root", "description")}, 12)
        return out

    def load_image(self, path: str | os.PathLike) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB, resized by the dataset's policy."""
        return resize_rgb(read_rgb(Path(path), self.bayer), self.resize)

    def prepare(self, pairs: list[Pair]) -> None:
        """Make sure every file the pairs need exists (generators render here)."""

    def fingerprint_files(self, pairs: list[Pair]) -> list[Path]:
        return sorted({Path(p.image1) for p in pairs} | {Path(p.image2) for p in pairs})

    def describe(self) -> dict:
        out = {"name": self.name, "kind": self.kind, "spec": str(self.spec_path), "root": str(self.root),
               "resize": self.resize.as_dict(), "licence": self.licence}
        if self.overrides:
            # Spec fields replaced from the command line: part of the run's identity.
            out["overrides"] = {k: str(v) for k, v in sorted(self.overrides.items())}
        return out


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["routes=0001,0002", ...]`` -> ``{"routes": ["0001", "0002"], ...}``: ``--set`` in the
    command line's one grammar (:func:`bench.config.parse_key_values`)."""
    from bench.config import parse_key_values

    return parse_key_values(items, "--set", "routes=0001,0002")


def apply_overrides(spec: dict, overrides: dict[str, Any], cls: type[Dataset], path: Path) -> dict:
    """``spec`` with overrides applied (``{"routes": [...], "protocol.max_distance_m": 10}``).
    A dotted key sets a field of a table; a single value given for a field that holds a
    list (in the spec or the kind's defaults) becomes a one-element list."""
    import copy

    out = copy.deepcopy(spec)
    defaults = getattr(cls, "defaults", {})
    for key, value in overrides.items():
        parts = key.split(".")
        if parts[0] not in cls.allowed_fields:
            import difflib

            close = difflib.get_close_matches(parts[0], cls.allowed_fields, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(f"--set {key}: {path} (kind {cls.kind!r}) has no field '{parts[0]}'{hint}; fields: "
                              f"{', '.join(sorted(cls.allowed_fields))}")
        table, current = out, defaults
        for part in parts[:-1]:
            if not isinstance(table.get(part, {}), dict):
                raise ConfigError(f"--set {key}: field '{part}' of {path} is not a table")
            table = table.setdefault(part, {})
            current = current.get(part, {}) if isinstance(current, dict) else {}
        old = table.get(parts[-1], current.get(parts[-1]) if isinstance(current, dict) else None)
        if isinstance(old, list) and not isinstance(value, list):
            value = [value]
        table[parts[-1]] = value
    return out


def load_dataset(name_or_path: str | os.PathLike, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None, overrides: dict[str, Any] | list[str] | None = None) -> Dataset:
    """Build the dataset a spec describes (``bench.dataset`` is this).

    ``overrides`` replace spec fields without copying the spec (the CLI's ``--set``):
    ``{"routes": ["0001", "0002"]}`` or ``["routes=0001,0002", "protocol.max_distance_m=10"]``.
    """
    from bench import registry

    path = resolve_spec(name_or_path)
    spec = load_toml(path)
    kind = SpecReader(spec, path).get("kind", str)
    try:
        cls = registry.get("dataset", kind)
    except registry.UnknownNameError as exc:
        raise ConfigError(f"{path}: field 'kind': {exc}") from None
    if not overrides:
        dataset: Dataset = cls(spec, path, data_root=data_root, resize=resize)
        return dataset
    parsed = parse_overrides(list(overrides)) if isinstance(overrides, (list, tuple)) else dict(overrides)
    ds: Dataset = cls(apply_overrides(spec, parsed, cls, path), path, data_root=data_root, resize=resize)
    ds.overrides = parsed
    return ds


# --------------------------------------------------------------------------- routes


def _xyz(row: np.ndarray) -> tuple[float, float, float]:
    """A position row as the ``(x, y, z)`` tuple a :class:`Pair` holds."""
    return float(row[0]), float(row[1]), float(row[2])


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
    # Kinds that accept a list of image patterns (tried in order per traversal).
    image_pattern_fallbacks: ClassVar[bool] = False
    protocol_defaults: ClassVar[dict[str, Any]] = {
        "condition_pairs": None, "correspondence": "index", "query_offset": 1, "train_window": 3, "frame_step": 1,
    }

    def __init__(self, spec: dict, spec_path: Path, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> None:
        super().__init__(spec, spec_path, data_root, resize)
        r = self.reader
        r.check_known({"image", "poses", "poses_format", "intrinsics"}, r.get("layout", dict), "layout.")
        image = r.get("layout.image", (str, list))
        self.image_patterns = [image] if isinstance(image, str) else [str(x) for x in image]
        if not self.image_patterns or (len(self.image_patterns) > 1 and not self.image_pattern_fallbacks):
            raise ConfigError(f"{self.spec_path}: field 'layout.image' must be one path pattern for kind {self.kind!r}, "
                              f"got {image!r}")
        self.image_pattern: str = self.image_patterns[0]
        poses = r.get("layout.poses", (str, list))
        self.pose_patterns = [poses] if isinstance(poses, str) else list(poses)
        self.poses_format = r.get("layout.poses_format", str, "kitti")
        self.intrinsics_pattern = r.get("layout.intrinsics", str, None)
        self.route_names = [str(x) for x in r.get("routes", list)]
        self.condition_names = [str(x) for x in r.get("conditions", list)]
        for field_name, listed in (("routes", self.route_names), ("conditions", self.condition_names)):
            if not listed:
                raise ConfigError(f"{self.spec_path}: field '{field_name}' is empty; list at least one")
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

    # -- ground-truth geometry ----------------------------------------------------------
    def camera_poses(self, route: str, condition: str) -> np.ndarray | None:
        """``(N, 4, 4)`` camera-to-world poses in OpenCV camera axes (x right, y down, z
        forward), or None when the dataset's poses are not the camera's (positions only,
        a vehicle frame). The spec's ``kitti`` poses are taken as ``T_world_camera``."""
        return self.poses(route, condition) if self.poses_format == "kitti" else None

    def intrinsics(self, route: str, condition: str) -> tuple[np.ndarray, tuple[int, int]] | None:
        """``(K (3, 3), (height, width) it is given for)`` of the camera of a traversal, or
        None when the dataset has none (spec ``layout.intrinsics``, a file
        ``fx fy cx cy width height`` per route; ``{route}`` and ``{condition}`` expand)."""
        if not self.intrinsics_pattern:
            return None
        from bench.geometry import read_intrinsics

        return read_intrinsics(self.root / self.intrinsics_pattern.format(route=route, condition=condition))

    def ground_truth_note(self) -> str:
        """Which ground-truth metrics this dataset's pairs get, and why not where they cannot."""
        if self.poses_format != "kitti":
            return ("inlier counts and dead reckoning only: the poses are positions (poses_format = 'xyz'), "
                    "with no camera orientation to derive the true geometry from")
        if not self.intrinsics_pattern:
            return ("inlier counts and dead reckoning only: the spec gives no camera intrinsics (layout.intrinsics) "
                    "to derive the true geometry from")
        return GEOMETRY_NOTE

    def traversal_geometry(self, route: str, map_condition: str, query_condition: str) -> TraversalGeometry | None:
        """``(map poses, map K, query poses, query K)`` of a traversal pair, or None when the
        dataset lacks camera poses or intrinsics for it."""
        map_poses, query_poses = (self.camera_poses(route, c) for c in (map_condition, query_condition))
        if map_poses is None or query_poses is None:
            return None
        map_k, query_k = (self.intrinsics(route, c) for c in (map_condition, query_condition))
        if map_k is None or query_k is None:
            return None
        return map_poses, map_k, query_poses, query_k

    def pose_ground_truth(self, pair: Pair, geometry: TraversalGeometry | None = None) -> dict | None:
        """The ``gt`` of a pair of this dataset (:func:`bench.geometry.pose_ground_truth`), or
        None without camera poses and intrinsics. ``geometry``: the traversal's
        :meth:`traversal_geometry`, when the caller has it already."""
        from bench.geometry import pose_ground_truth

        geo = geometry or self.traversal_geometry(pair.sequence, pair.map_condition, pair.query_condition)
        if geo is None:
            return None
        map_poses, (K1, hw1), query_poses, (K2, hw2) = geo
        return pose_ground_truth(map_poses[pair.map_index], query_poses[pair.query_index], K1, hw1, K2, hw2)

    def num_frames(self, route: str, condition: str) -> int:
        if self.frames is not None:
            return self.frames
        return len(self.poses(route, condition))

    def split_rules(self) -> dict[str, str]:
        """Each split is a list of routes (spec ``[splits]``; without one, ``test`` is every
        route); ``all`` is every route unless the spec defines it."""
        rules = {name: f"routes {', '.join(routes)}" for name, routes in self.splits.items()}
        rules.setdefault(self.ALL_SPLIT, f"every route ({', '.join(self.route_names)})")
        return dict(sorted(rules.items(), key=lambda kv: kv[0] != "test"))

    def routes(self, split: str) -> list[str]:
        """Routes of ``split``; an unknown split is a ConfigError listing the valid ones."""
        if split in self.splits:
            return self.splits[split]
        if split == self.ALL_SPLIT:
            return list(self.route_names)
        self.check_split(split)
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

    def checked_condition_pairs(self, condition_pairs: Any = None) -> list[tuple[str, str]]:
        """``condition_pairs`` (default: the protocol's), each condition checked against the spec."""
        if condition_pairs is None:
            return self.condition_pairs()
        out = []
        for mc, qc in condition_pairs:
            for c in (mc, qc):
                if c not in self.condition_names:
                    raise ConfigError(f"{self.spec_path}: unknown condition {c!r}; conditions are {self.condition_names} "
                                      "(pass two of them to --map-condition/--query-condition, or list yours with "
                                      "--set conditions=a,b,...)")
            out.append((mc, qc))
        return out

    def iter_traversals(self, split: str, condition_pairs: list[tuple[str, str]]) -> Iterator[tuple]:
        """Yield ``(route, map condition, query condition, map_xyz, query_xyz)`` of ``split``."""
        routes = self.routes(split)
        self.ensure_metadata(routes, sorted({c for cp in condition_pairs for c in cp}))
        for route in routes:
            for mc, qc in condition_pairs:
                try:
                    item = route, mc, qc, self.positions(route, mc), self.positions(route, qc)
                except ConfigError as exc:
                    raise self.with_hint(exc, route) from None
                yield item

    def traversal_hint(self, route: str) -> str:
        """What to pass on the command line to evaluate without a traversal that fails."""
        parts = []
        others = [r for r in self.route_names if r != route]
        if others:
            parts.append(f"to leave route {route!r} out, pass --set routes=<the routes you have, e.g. "
                         f"{','.join(others)}>")
        single = [s for s in self.split_names() if s not in ("test", "train", self.ALL_SPLIT)]
        if single:
            parts.append(f"or pick a split with --split ({', '.join(single[:8])}{', ...' if len(single) > 8 else ''})")
        if len(self.condition_names) > 2:
            parts.append("to pair other conditions, pass --map-condition M --query-condition Q (conditions: "
                         f"{', '.join(self.condition_names)})")
        return "; ".join(parts)

    def with_hint(self, exc: ConfigError, route: str) -> ConfigError:
        hint = self.traversal_hint(route)
        return ConfigError(f"{exc}. To go on without it: {hint}") if hint else exc

    def correspondences(self, route: str, map_condition: str, query_condition: str, query_offset: int,
                        step: int) -> tuple[np.ndarray, np.ndarray]:
        """``(q_idx, m_idx)``: ``(K,)`` int query and map frame indices of the test pairs.

        ``index``: map frame ``q - query_offset`` (frames the offset pushes off either end
        are left out); ``nearest``: the map frame closest in position. Adapters whose data
        names its own correspondences (spatial links, a distance gate) override this.
        """
        map_xyz = self.positions(route, map_condition)
        query_xyz = self.positions(route, query_condition)
        if self.protocol["correspondence"] == "nearest":
            from scipy.spatial import cKDTree

            q_idx = np.arange(0, len(query_xyz), step)
            return q_idx, cKDTree(map_xyz).query(query_xyz[q_idx])[1]
        q_idx = np.arange(max(0, query_offset), min(len(query_xyz), len(map_xyz) + query_offset), step)
        m_idx = q_idx - query_offset
        keep = (m_idx >= 0) & (m_idx < len(map_xyz))
        return q_idx[keep], m_idx[keep]

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The dataset's own id of traversal index ``frame`` (default: the index itself)."""
        return str(frame)

    def pair_ground_truth(self, route: str, map_condition: str, query_condition: str, q: int, m: int) -> dict:
        """Extra per-pair ground truth for ``pairs.csv`` (kinds that have it: offsets, poses)."""
        return {}

    def make_pair(self, pair_id: str, route: str, mc: str, qc: str, q: int, m: int, query_xyz: np.ndarray,
                  with_ground_truth: bool = True) -> Pair:
        image1, image2 = self.image_path(route, mc, m), self.image_path(route, qc, q)
        trace = {"image1": self.relative(image1), "image2": self.relative(image2),
                 "map_frame": self.frame_id(route, mc, m), "query_frame": self.frame_id(route, qc, q)}
        if with_ground_truth:
            trace.update(self.pair_ground_truth(route, mc, qc, q, m))
        return Pair(pair_id, route, f"{mc}-{qc}", str(image1), str(image2), q, m,
                    _xyz(query_xyz[q]), map_condition=mc, query_condition=qc, trace=trace)

    def pairs(self, split: str = "test", condition_pairs: Any = None, query_offset: int | None = None) -> list[Pair]:
        """Test pairs of ``split``: per route and ``(map, query)`` condition pair, the query
        frames with the map frame the protocol assigns (frame index minus ``query_offset``,
        or nearest position). See :meth:`Dataset.pairs`."""
        offset = self.protocol["query_offset"] if query_offset is None else int(query_offset)
        step = max(1, int(self.protocol["frame_step"]))
        out: list[Pair] = []
        for route, mc, qc, _, query_xyz in self.iter_traversals(split, self.checked_condition_pairs(condition_pairs)):
            try:
                q_idx, m_idx = (np.asarray(a, int) for a in self.correspondences(route, mc, qc, offset, step))
            except ConfigError as exc:
                raise self.with_hint(exc, route) from None
            geometry = self.traversal_geometry(route, mc, qc)
            for q, m in zip(q_idx.tolist(), m_idx.tolist()):
                pair = self.make_pair(f"{route}/{mc}-{qc}/{q:06d}", route, mc, qc, q, m, query_xyz)
                if geometry is not None:
                    pair = dataclasses.replace(pair, gt=self.pose_ground_truth(pair, geometry))
                out.append(pair)
        return out

    def training_pairs(self, split: str = "train", window: int | None = None, condition_pairs: Any = None) -> list[Pair]:
        """Every query frame of ``split`` with each map frame within ``+/- window`` frames
        (default ``protocol.train_window``), as the paper's ``max_interval`` does for VKITTI,
        so a proxy learns viewpoint change as well as appearance change.

        ``condition_pairs`` defaults to every unordered pair of conditions, same-condition
        included, so the proxy sees the whole range of counts.
        """
        w = self.protocol["train_window"] if window is None else int(window)
        if condition_pairs is None:
            condition_pairs = list(itertools.combinations_with_replacement(self.condition_names, 2))
        out: list[Pair] = []
        for route, mc, qc, map_xyz, query_xyz in self.iter_traversals(split, self.checked_condition_pairs(condition_pairs)):
            for q in range(len(query_xyz)):
                for m in range(max(0, q - w), min(len(map_xyz), q + w + 1)):
                    out.append(self.make_pair(f"{route}/{mc}-{qc}/{q:06d}/{m:06d}", route, mc, qc, q, m, query_xyz,
                                              with_ground_truth=False))
        return out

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
    """Explicit pairs with optional ground truth (identity, homography, correspondences).

    Splits: a pair's ``split`` field (a name or a list of names), else the ``[splits]``
    tables that list its sequence (``train = ["seq-a", ...]``), else ``test`` only. So a
    spec without either has no training split, and a transform evaluated on it is trained
    elsewhere.
    """

    kind = "pairs"
    description = "explicit image pairs, optional ground truth (identity, homography, point correspondences)"
    allowed_fields = Dataset.allowed_fields | {"pairs", "splits"}
    pair_fields = {"sequence", "conditions", "image1", "image2", "gt", "gt_file", "id", "split"}
    gt_types = ("none", "identity", "homography", "correspondences")

    def __init__(self, spec: dict, spec_path: Path, data_root: str | os.PathLike | None = None,
                 resize: ResizePolicy | None = None) -> None:
        super().__init__(spec, spec_path, data_root, resize)
        self.sequence_splits = self._read_sequence_splits()
        self.entries = self.reader.get("pairs", list)
        if not self.entries:
            raise ConfigError(f"{self.spec_path}: field 'pairs' is empty; add [[pairs]] tables")
        for i, e in enumerate(self.entries):
            if not isinstance(e, dict):
                raise ConfigError(f"{self.spec_path}: pairs[{i}] must be a table")
            self.reader.check_known(self.pair_fields, e, f"pairs[{i}].")
            for f in ("image1", "image2"):
                self.reader.get(f, str, table=e) if f in e else self._missing(i, f)
            for f in ("sequence", "conditions", "id"):  # labels of table rows and of resumed records
                if f in e and (isinstance(e[f], bool) or not isinstance(e[f], (str, int))):
                    raise ConfigError(f"{self.spec_path}: pairs[{i}].{f} must be a string, got "
                                      f"{type(e[f]).__name__} {e[f]!r}")
            gt = e.get("gt", "none")
            if gt not in self.gt_types:
                raise ConfigError(f"{self.spec_path}: pairs[{i}].gt must be one of {self.gt_types}, got {gt!r}")
            if gt in ("homography", "correspondences") and "gt_file" not in e:
                raise ConfigError(f"{self.spec_path}: pairs[{i}] has gt = {gt!r} but no gt_file")
            self._entry_splits(i, e)

    def _read_sequence_splits(self) -> dict[str, list[str]]:
        raw = self.reader.get("splits", dict, {})
        out = {}
        for name, seqs in raw.items():
            if name == self.ALL_SPLIT:
                raise ConfigError(f"{self.spec_path}: splits.{name}: '{name}' is every pair and cannot be declared")
            if not isinstance(seqs, list) or not all(isinstance(x, str) for x in seqs):
                raise ConfigError(f"{self.spec_path}: splits.{name} must be a list of sequence names, got {seqs!r}")
            out[str(name)] = list(seqs)
        return out

    def _missing(self, i: int, f: str) -> NoReturn:
        raise ConfigError(f"{self.spec_path}: pairs[{i}] is missing field '{f}' (expected a string path)")

    def _entry_splits(self, i: int, e: dict) -> list[str]:
        """The splits pair ``i`` belongs to (see the class docstring)."""
        if "split" in e:
            raw = e["split"]
            names = [raw] if isinstance(raw, str) else raw
            if not isinstance(names, list) or not names or not all(isinstance(x, str) and x for x in names):
                raise ConfigError(f"{self.spec_path}: pairs[{i}].split must be a split name or a list of names, "
                                  f"got {raw!r}")
            if self.ALL_SPLIT in names:
                raise ConfigError(f"{self.spec_path}: pairs[{i}].split: '{self.ALL_SPLIT}' is every pair; "
                                  "name a split such as 'train' or 'test'")
            return list(names)
        seq = str(e.get("sequence", self.name))
        return [name for name, seqs in self.sequence_splits.items() if seq in seqs] or ["test"]

    def split_rules(self) -> dict[str, str]:
        """``test``: pairs with no ``split`` whose sequence no ``[splits]`` table lists, plus
        those assigned to it; other names as the spec assigns them; ``all``: every pair."""
        rules = {"test": "pairs with no split field and no [splits] entry, plus those assigned to 'test'"}
        for name in self.sequence_splits:
            rules.setdefault(name, f"sequences {', '.join(self.sequence_splits[name])} (spec [splits])")
        for i, e in enumerate(self.entries):
            for name in self._entry_splits(i, e) if "split" in e else []:
                rules.setdefault(name, "pairs whose split field names it")
        rules[self.ALL_SPLIT] = "every pair"
        return rules

    def pairs(self, split: str = "test", condition_pairs: Any = None, query_offset: int | None = None) -> list[Pair]:
        """Pairs of ``split`` (see :meth:`Dataset.pairs`); ``condition_pairs`` keeps the pairs
        whose ``conditions`` label is ``"map-query"`` of one of them."""
        self.check_split(split)
        if query_offset is not None:
            raise ConfigError(f"dataset {self.name!r} lists explicit pairs: a query offset applies to routes "
                              "datasets only; leave --query-offset out")
        out = []
        for i, e in enumerate(self.entries):
            if split != self.ALL_SPLIT and split not in self._entry_splits(i, e):
                continue
            seq = str(e.get("sequence", self.name))
            cond = str(e.get("conditions", "-"))
            pid = str(e.get("id", f"{seq}/{Path(e['image1']).stem}-{Path(e['image2']).stem}"))
            gt = None if e.get("gt", "none") == "none" else {"type": e["gt"], "file": str(self.root / e["gt_file"]) if "gt_file" in e else None}
            image1, image2 = self.root / e["image1"], self.root / e["image2"]
            trace = {"image1": self.relative(image1), "image2": self.relative(image2)}
            out.append(Pair(pid, seq, cond, str(image1), str(image2), i, 0, None, gt, trace=trace))
        ids = [p.pair_id for p in out]
        if len(set(ids)) != len(ids):
            dup = sorted({x for x in ids if ids.count(x) > 1})
            raise ConfigError(f"{self.spec_path}: duplicate pair ids {dup}; give each [[pairs]] an 'id'")
        if condition_pairs is not None:
            wanted = {f"{m}-{q}" for m, q in condition_pairs}
            labels = sorted({p.conditions for p in out})
            out = [p for p in out if p.conditions in wanted]
            if not out:
                raise ConfigError(f"dataset {self.name!r} split {split!r}: no pair has conditions "
                                  f"{' or '.join(sorted(wanted))}; its pairs' conditions are {', '.join(labels)} "
                                  "(pass --map-condition/--query-condition as the two halves of one of them)")
        return out
