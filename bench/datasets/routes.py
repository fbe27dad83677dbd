"""The ``routes`` kind: traversals of routes under several conditions, frame-indexed,
with poses in metres; its splits, protocol (which frames pair up) and ground-truth geometry."""

from __future__ import annotations

import dataclasses
import importlib
import itertools
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from bench.config import ConfigError
from bench.datasets.base import Dataset, Pair
from bench.images import ResizePolicy

#: ``(map poses (N, 4, 4), (K, (H, W)), query poses (M, 4, 4), (K, (H, W)))`` of a traversal pair.
TraversalGeometry = tuple[np.ndarray, tuple[np.ndarray, tuple[int, int]], np.ndarray, tuple[np.ndarray, tuple[int, int]]]

GEOMETRY_NOTE = ("verified inliers (Sampson distance to the true fundamental matrix) and relative pose errors, "
                 "from the camera poses and intrinsics")



def _xyz(row: np.ndarray) -> tuple[float, float, float]:
    """A position row as the ``(x, y, z)`` tuple a :class:`Pair` holds."""
    return float(row[0]), float(row[1]), float(row[2])


def read_poses(path: Path, fmt: str) -> np.ndarray:
    """``(N, 4, 4)`` T_world_camera from a KITTI-layout file (12 numbers a row) or ``(N, 3)``
    positions padded into translation-only poses for ``fmt == "xyz"``.

    Every value must be a finite number and every ``kitti`` rotation part a proper
    rotation (:func:`bench.geometry.rotation_problem`): a NaN or a matrix that is not a
    rotation gives wrong verified inliers and pose AUC, not an error, so it is refused
    here, naming the file and line. Blank lines and ``#`` comments are skipped."""
    from bench.geometry import rotation_problem

    want = {"kitti": 12, "xyz": 3}
    if fmt not in want:
        raise ConfigError(f"poses_format {fmt!r} unknown; expected one of {sorted(want)}")
    layout = ("12 numbers per row, a row-major 3x4 camera-to-world [R | t]" if fmt == "kitti"
              else "3 numbers per row, a position x y z")
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read poses ({exc}); expected {layout}") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), 1):
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: cannot parse poses: expected numbers, one frame per row "
                              f"({layout}), got {line.strip()!r}") from None
        if len(values) != want[fmt]:
            raise ConfigError(f"{path}:{lineno}: expected {want[fmt]} numbers per row ({fmt} poses), got {len(values)}")
        if not np.isfinite(values).all():
            raise ConfigError(f"{path}:{lineno}: the pose holds NaN or infinity; expected finite numbers ({layout})")
        if fmt == "kitti":
            problem = rotation_problem(np.reshape(values, (3, 4))[:, :3])
            if problem:
                raise ConfigError(f"{path}:{lineno}: {problem}; expected {layout} with R a rotation")
        rows.append(values)
    if not rows:
        raise ConfigError(f"{path}: no pose rows; expected {layout}, one frame per row")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    if fmt == "kitti":
        poses[:, :3, :] = np.reshape(rows, (-1, 3, 4))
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
