"""Oxford RobotCar (Maddern et al. 2017) in the SDK's download layout::

    <date>/stereo/centre/<timestamp>.png   # raw Bayer GBRG mosaics, timestamps in microseconds
    <date>/gps/ins.csv                     # timestamp, ..., northing, easting, down, ... (INS, metres)

One traversal per condition (``traversals`` maps a condition name to its date folder).
Image positions are the INS northing/easting/down interpolated at each image timestamp,
as ``(easting, northing, -down)`` metres. The route is split along the map traversal:
map frames within the first ``train_fraction`` of its length form route ``train``, the
rest route ``test``; a query frame belongs to the segment of its nearest map frame. Test
pairs: each query frame with the nearest map frame of its segment, kept within
``protocol.max_distance_m``; frames beyond it, or outside the INS record, are counted.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bench.adapters import AdapterRoutes, require_dir, require_file
from bench.config import ConfigError

PAPER_TRAVERSALS = {"overcast": "2014-12-09-13-21-02", "night": "2014-12-10-18-10-50", "sunny": "2014-12-16-09-14-09"}


def read_ins(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps (N,) int microseconds, xyz (N, 3) metres = easting, northing, -down)``."""
    import pandas as pd

    require_file(path, "the traversal's INS log (columns timestamp, northing, easting, down)")
    try:
        df = pd.read_csv(path)
    except Exception as exc:  # pandas raises several types for a damaged CSV
        raise ConfigError(f"{path}: cannot read as CSV ({exc})") from None
    need = ["timestamp", "northing", "easting", "down"]
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise ConfigError(f"{path}: missing columns {missing}; expected the SDK's header with {need}")
    df = df[need].dropna()
    if len(df) < 2:
        raise ConfigError(f"{path}: {len(df)} INS rows; expected at least 2 to interpolate image positions")
    t = df["timestamp"].to_numpy(np.int64)
    order = np.argsort(t, kind="stable")
    xyz = np.stack([df["easting"], df["northing"], -df["down"]], 1).astype(float)
    return t[order], xyz[order]


class RobotCar(AdapterRoutes):
    """Oxford RobotCar traversals of one route, split 70/30 along the map traversal."""

    kind = "robotcar"
    description = "Oxford RobotCar: overcast map vs night and sunny, nearest INS position, last 30% of the route"
    allowed_fields = AdapterRoutes.allowed_fields | {"traversals", "map_condition", "train_fraction",
                                                     "max_uncovered_fraction"}
    defaults = {
        "bayer": "GBRG",
        "routes": ["train", "test"],
        "conditions": list(PAPER_TRAVERSALS),
        "splits": {"train": ["train"], "test": ["test"]},
        "layout": {"image": "{date}/stereo/centre/{timestamp}.png", "poses": ["{date}/gps/ins.csv", "{date}/gps/gps.csv"]},
        "protocol": {"condition_pairs": [["overcast", "night"], ["overcast", "sunny"]], "correspondence": "nearest",
                     "max_distance_m": 5.0},
    }

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        super().__init__(spec, spec_path, data_root, resize)
        r = self.reader
        trav = r.get("traversals", dict, dict(PAPER_TRAVERSALS))
        self.traversals = {str(k): str(v) for k, v in trav.items()}
        for c in self.condition_names:
            if c not in self.traversals:
                raise ConfigError(f"{self.spec_path}: condition {c!r} has no date folder in 'traversals'")
        self.map_condition = r.get("map_condition", str, self.condition_pairs()[0][0])
        self.train_fraction = float(r.get("train_fraction", (int, float), 0.7))
        self.max_uncovered = float(r.get("max_uncovered_fraction", (int, float), 0.1))
        if set(self.route_names) != {"train", "test"}:
            raise ConfigError(f"{self.spec_path}: field 'routes' must be ['train', 'test'] (the two route segments)")
        self._trav: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._segments: dict[str, dict[str, np.ndarray]] = {}

    def _traversal(self, condition: str) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps (N,), xyz (N, 3) metres)`` of the condition's images with INS coverage."""
        if condition not in self._trav:
            date = self.traversals[condition]
            require_dir(self.root, f"the RobotCar root holding the date folders (set root in {self.spec_path} or --data-root)")
            folder = require_dir(self.root / self.image_pattern.format(date=date, timestamp=0).rsplit("/", 1)[0],
                                 f"the {condition} traversal's Bayer images <timestamp>.png")
            stamps = np.array(sorted(int(p.stem) for p in folder.glob("*.png") if p.stem.isdigit()), np.int64)
            if not len(stamps):
                raise ConfigError(f"{folder}: no <timestamp>.png images; expected the SDK's stereo/centre images")
            ins = self.pose_path_for(date)
            t, xyz = read_ins(ins)
            covered = (stamps >= t[0]) & (stamps <= t[-1])
            n_out = int((~covered).sum())
            if n_out > self.max_uncovered * len(stamps):
                raise ConfigError(
                    f"{ins}: INS covers {t[0]}..{t[-1]} but {n_out} of {len(stamps)} images of {folder} fall outside; "
                    "expected INS over the whole traversal (is the file cut short?)")
            if n_out:
                self.unmatched[f"{date}/outside-ins"] = n_out
                print(f"[bench] {self.name}: {condition} ({date}): {n_out} of {len(stamps)} images lie outside the INS "
                      f"record of {ins}; left out of the traversal", file=sys.stderr)
            stamps = stamps[covered]
            pos = np.stack([np.interp(stamps, t, xyz[:, i]) for i in range(3)], 1)
            self._trav[condition] = (stamps, pos)
        return self._trav[condition]

    def pose_path_for(self, date: str) -> Path:
        candidates = [self.root / p.format(date=date) for p in self.pose_patterns]
        for c in candidates:
            if c.is_file():
                return c
        return candidates[0]

    def pose_path(self, route: str, condition: str) -> Path:
        return self.pose_path_for(self.traversals[condition])

    def _segment(self, route: str, condition: str) -> np.ndarray:
        """``(K,)`` indices into the condition's traversal of the frames in route segment ``route``."""
        if condition not in self._segments:
            from scipy.spatial import cKDTree

            _, map_xyz = self._traversal(self.map_condition)
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(map_xyz, axis=0), axis=1))])
            is_train = along <= self.train_fraction * along[-1]
            _, xyz = self._traversal(condition)
            # A query frame takes the segment of the map frame it is closest to, so both
            # segments cover the same stretch of road.
            nearest = cKDTree(map_xyz).query(xyz)[1]
            self._segments[condition] = {"train": np.flatnonzero(is_train[nearest]),
                                         "test": np.flatnonzero(~is_train[nearest])}
        return self._segments[condition][route]

    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(K, 3)`` metres (easting, northing, up) of the segment's frames, in time order."""
        return self._traversal(condition)[1][self._segment(route, condition)]

    def num_frames(self, route: str, condition: str) -> int:
        return len(self._segment(route, condition))

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        stamp = self._traversal(condition)[0][self._segment(route, condition)[frame]]
        return self.root / self.image_pattern.format(date=self.traversals[condition], timestamp=int(stamp))

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The image's timestamp (microseconds, its file name)."""
        return str(int(self._traversal(condition)[0][self._segment(route, condition)[frame]]))
