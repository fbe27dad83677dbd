"""Adapters that read real datasets in their published layouts, with no conversion step.

Each adapter is a registered dataset kind (``bench.datasets`` entry points) that
subclasses :class:`~bench.datasets.RoutesDataset` or :class:`~bench.datasets.PairsDataset`
and overrides discovery: where images and poses live, how positions in metres are
derived, which frames correspond, and the paper's splits. Layout: ``docs/datasets.md``.

This module holds what they share: checks whose errors name the path and what was
expected, geodetic-to-metric conversion, camera centres, and the bookkeeping of query
frames that have no correspondence (counted and reported, never dropped silently).
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from bench.config import ConfigError
from bench.datasets import RoutesDataset

# WGS84 ellipsoid.
_A = 6378137.0
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)


def require_dir(path: Path, expected: str) -> Path:
    """``path`` if it is a folder, else a ConfigError naming it and what belongs there."""
    if not path.is_dir():
        raise ConfigError(f"{path}: folder not found; expected {expected}")
    return path


def require_file(path: Path, expected: str) -> Path:
    if not path.is_file():
        raise ConfigError(f"{path}: file not found; expected {expected}")
    return path


def require_image(path: Path, what: str) -> Path:
    """An image a pose or link row refers to must exist: a missing one is named, with the row it belongs to."""
    _refuse_dangling_link(path)
    if not path.is_file():
        raise ConfigError(f"{path}: image file not found; expected the image of {what}")
    return path


def image_files(candidates: Iterable[Path], extensions: Iterable[str]) -> list[Path]:
    """The image files among ``candidates`` (by extension), sorted by name. A symbolic
    link whose target is missing is an error naming both, not a frame left out silently
    (which would shift every later frame's pairing)."""
    exts = {e.lower() for e in extensions}
    found = []
    for path in candidates:
        if path.suffix.lower() in exts:
            _refuse_dangling_link(path)
            if path.is_file():
                found.append(path)
    return sorted(found)


def _refuse_dangling_link(path: Path) -> None:
    if path.is_symlink() and not path.exists():
        raise ConfigError(f"{path}: a symbolic link to {os.readlink(path)}, which does not exist; fix the link or "
                          "remove it")


def camera_centres(T_cam_world: np.ndarray) -> np.ndarray:
    """``(N, 3)`` camera centres in the world frame (metres) from ``(N, 4, 4)`` world-to-camera
    transforms: ``c = -R^T t``."""
    R, t = T_cam_world[:, :3, :3], T_cam_world[:, :3, 3]
    return -np.einsum("nji,nj->ni", R, t)


def geodetic_to_ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, alt_m: np.ndarray) -> np.ndarray:
    """``(N, 3)`` Earth-centred Earth-fixed metres from WGS84 latitude/longitude (degrees), altitude (m)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = _A / np.sqrt(1 - _E2 * np.sin(lat) ** 2)
    return np.stack([(n + alt_m) * np.cos(lat) * np.cos(lon), (n + alt_m) * np.cos(lat) * np.sin(lon),
                     (n * (1 - _E2) + alt_m) * np.sin(lat)], axis=1)


def geodetic_to_enu(lat_deg, lon_deg, alt_m, origin: tuple[float, float, float]) -> np.ndarray:
    """``(N, 3)`` east, north, up metres in the local tangent plane at ``origin`` (lat, lon deg, alt m).

    Exact (through ECEF), so distances are right over a whole city-scale route.
    """
    lat_deg, lon_deg = np.asarray(lat_deg, float), np.asarray(lon_deg, float)
    alt_m = np.zeros_like(lat_deg) if alt_m is None else np.asarray(alt_m, float)
    o = geodetic_to_ecef(np.array([origin[0]]), np.array([origin[1]]), np.array([origin[2]]))[0]
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - o
    la, lo = np.radians(origin[0]), np.radians(origin[1])
    R = np.array([[-np.sin(lo), np.cos(lo), 0.0],
                  [-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)],
                  [np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)]])
    return d @ R.T


class AdapterRoutes(RoutesDataset):
    """A :class:`RoutesDataset` whose spec may leave out what the published layout fixes.

    Subclasses set ``defaults`` (spec fields filled in when absent; tables merge key by
    key) and may override :meth:`correspondences`. Query frames that get no map frame are
    counted in ``unmatched`` (``{"route/map-query": count}``), summed in
    ``unmatched_frames``, printed as a warning and recorded in the run's config.
    """

    defaults: ClassVar[dict[str, Any]] = {}
    protocol_defaults = {**RoutesDataset.protocol_defaults, "max_distance_m": None}
    def __init__(self, spec, spec_path, data_root=None, resize=None):
        merged = dict(spec)
        for key, value in self.defaults.items():
            if isinstance(value, dict):
                merged[key] = {**value, **spec.get(key, {})} if isinstance(spec.get(key, {}), dict) else spec[key]
            else:
                merged.setdefault(key, value)
        super().__init__(merged, spec_path, data_root, resize)
        self.unmatched: dict[str, int] = {}

    @property
    def unmatched_frames(self) -> int:
        """Query frames left without a correspondence, over every traversal listed so far."""
        return int(sum(self.unmatched.values()))

    def note_unmatched(self, route: str, map_condition: str, query_condition: str, count: int, total: int,
                       why: str) -> None:
        key = f"{route}/{map_condition}-{query_condition}"
        self.unmatched[key] = int(count)
        if count:
            print(f"[bench] {self.name}: {key}: {count} of {total} query frames have no correspondence ({why}); "
                  "they are not evaluated", file=sys.stderr)

    def correspondences(self, route: str, map_condition: str, query_condition: str, query_offset: int,
                        step: int) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`RoutesDataset.correspondences`; ``nearest`` keeps a map frame only within
        ``protocol.max_distance_m`` (when set) and counts the query frames left without one."""
        if self.protocol["correspondence"] != "nearest":
            # Frames the offset pushes off either end are a protocol choice, not missing
            # data, so they are not counted as unmatched.
            return super().correspondences(route, map_condition, query_condition, query_offset, step)
        map_xyz = self.pairing_positions(route, map_condition)
        query_xyz = self.pairing_positions(route, query_condition)
        from scipy.spatial import cKDTree

        q_idx = np.arange(0, len(query_xyz), step)
        dist, m_idx = cKDTree(map_xyz).query(query_xyz[q_idx]) if len(map_xyz) else (np.full(len(q_idx), np.inf), np.zeros(len(q_idx), int))
        gate = self.protocol.get("max_distance_m")
        keep = dist <= float(gate) if gate is not None else np.ones(len(q_idx), bool)
        self.note_unmatched(route, map_condition, query_condition, int((~keep).sum()), len(q_idx),
                            f"no map frame within {gate} m")
        return q_idx[keep], m_idx[keep]

    def pairing_positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` positions that nearest-position pairing compares (default: :meth:`positions`)."""
        return self.positions(route, condition)

    def poses(self, route: str, condition: str) -> np.ndarray:
        """``(N, 4, 4)`` translation-only poses from :meth:`positions`: these datasets give
        positions (GPS, INS, chained vertices); the metrics need only the translations."""
        xyz = self.positions(route, condition)
        out = np.tile(np.eye(4), (len(xyz), 1, 1))
        out[:, :3, 3] = xyz
        return out

    def num_frames(self, route: str, condition: str) -> int:
        return len(self.positions(route, condition))

    def camera_poses(self, route: str, condition: str) -> np.ndarray | None:
        """None: positions are not camera poses (see :meth:`poses`)."""
        return None

    def ground_truth_note(self) -> str:
        return ("inlier counts and dead reckoning only: the dataset gives positions (GPS, INS, chained vehicle "
                "frames), not calibrated camera poses, so the true geometry of a pair is not known")

    def describe(self) -> dict:
        out = super().describe()
        # The pairing rules are part of a run's identity: two protocols can use the same
        # images (nearest vs index) and must not share records.
        out["protocol"] = {k: v for k, v in self.protocol.items() if v is not None}
        if self.unmatched:
            out["unmatched_frames"] = self.unmatched_frames
            out["unmatched_by_traversal"] = dict(self.unmatched)
        return out
