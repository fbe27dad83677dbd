"""Oxford RobotCar (Maddern et al. 2017) in the SDK's download layout::

    <date>/stereo.timestamps               # timestamp chunk: every centre-camera frame of the traversal
    <date>/stereo/centre/<timestamp>.png   # raw Bayer GBRG mosaics, timestamps in microseconds
    <date>/gps/ins.csv                     # timestamp, ..., northing, easting, down, ... (INS, metres)

One traversal per condition (``traversals`` maps a condition name to its date folder).
The frames are the rows of ``stereo.timestamps``; frames whose image is not on disk (a
chunk not downloaded) are counted and reported, never skipped silently. Image positions
are the INS northing/easting/down interpolated at each image timestamp, as
``(easting, northing, -down)`` metres. Pairing (nearest map frame, its distance gate) and
the split along the route use the ground plane (easting, northing) only: INS altitude
differs between traversals by metres. The route is split along the map traversal: map
frames within the first ``train_fraction`` of its length form route ``train``, the rest
route ``test``, and split ``all`` is the whole traversal; a query frame belongs to the
segment of its nearest map frame. Test pairs: each query frame with the nearest map
frame of its segment, kept within ``protocol.max_distance_m``; frames beyond it, or
outside the INS record, are counted.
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
    except (ValueError, OSError) as exc:  # pandas' parser errors are ValueErrors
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


def read_stereo_timestamps(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps (N,) int microseconds, chunks (N,) int)`` from a ``stereo.timestamps``
    file (``timestamp chunk`` per row), sorted by time."""
    stamps, chunks = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = line.split()
        if not fields:
            continue
        try:
            stamps.append(int(fields[0]))
            chunks.append(int(fields[1]) if len(fields) > 1 else -1)
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected 'timestamp chunk' (integers), got {line.strip()!r}") from None
    if not stamps:
        raise ConfigError(f"{path}: no rows; expected one 'timestamp chunk' row per stereo frame")
    order = np.argsort(stamps, kind="stable")
    return np.array(stamps, np.int64)[order], np.array(chunks, int)[order]


class RobotCar(AdapterRoutes):
    """Oxford RobotCar traversals of one route, split 70/30 along the map traversal."""

    kind = "robotcar"
    TIMESTAMPS = "{date}/stereo.timestamps"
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
        if not 0.0 <= self.train_fraction <= 1.0:
            raise ConfigError(f"{self.spec_path}: field 'train_fraction' must be between 0 and 1 (the share of the map "
                              f"traversal's length in route 'train'), got {self.train_fraction}; to evaluate the "
                              "whole traversal use --split all")
        self.max_uncovered = float(r.get("max_uncovered_fraction", (int, float), 0.1))
        if set(self.route_names) != {"train", "test"}:
            raise ConfigError(f"{self.spec_path}: field 'routes' must be ['train', 'test'] (the two route segments)")
        # Split `all` is the whole traversal, route `all`, whatever train_fraction says.
        self.splits.setdefault(self.ALL_SPLIT, [self.ALL_SPLIT])
        self._trav: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._segments: dict[str, dict[str, np.ndarray]] = {}

    def traversal_hint(self, route: str) -> str:
        return ("point a condition at another date folder with --set traversals.<condition>=<date>, or evaluate "
                "fewer conditions with --map-condition M --query-condition Q (conditions: "
                f"{', '.join(self.condition_names)}; map: {self.map_condition})")

    def split_rules(self) -> dict[str, str]:
        """Segments of the map traversal (query frames follow their nearest map frame)."""
        f = self.train_fraction
        return {"test": f"the last {1 - f:.0%} of the map traversal's length",
                "train": f"the first {f:.0%} of the map traversal's length",
                self.ALL_SPLIT: "the whole traversal"}

    def _traversal(self, condition: str) -> tuple[np.ndarray, np.ndarray]:
        """``(timestamps (N,), xyz (N, 3) metres)`` of the condition's images with INS coverage."""
        if condition not in self._trav:
            date = self.traversals[condition]
            require_dir(self.root, f"the RobotCar root holding the date folders (set root in {self.spec_path} or --data-root)")
            folder = require_dir(self.root / self.image_pattern.format(date=date, timestamp=0).rsplit("/", 1)[0],
                                 f"the {condition} traversal's Bayer images <timestamp>.png")
            stamps = self._frames(condition, date, folder)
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

    def _frames(self, condition: str, date: str, folder: Path) -> np.ndarray:
        """``(N,)`` timestamps of the traversal's frames that have an image; frames that
        ``stereo.timestamps`` lists without an image on disk are counted and reported."""
        on_disk = {int(p.stem) for p in folder.glob("*.png") if p.stem.isdigit()}
        listing = self.root / self.TIMESTAMPS.format(date=date)
        if not listing.is_file():
            print(f"[bench] {self.name}: {condition} ({date}): no {listing.name} next to stereo/; using the "
                  f"{len(on_disk)} images found, so frames missing from the download cannot be counted", file=sys.stderr)
            stamps = np.array(sorted(on_disk), np.int64)
        else:
            listed, chunks = read_stereo_timestamps(listing)
            have = np.isin(listed, np.fromiter(on_disk, np.int64, len(on_disk)))
            n_missing = int((~have).sum())
            if n_missing:
                self.unmatched[f"{date}/missing-images"] = n_missing
                missing_chunks = sorted(set(chunks[~have].tolist()))
                print(f"[bench] {self.name}: {condition} ({date}): {n_missing} of {len(listed)} frames of {listing} "
                      f"have no image in {folder} (chunks {', '.join(map(str, missing_chunks))}: not downloaded?); "
                      "they are not evaluated", file=sys.stderr)
            unlisted = len(on_disk) - int(have.sum())
            if unlisted:
                print(f"[bench] {self.name}: {condition} ({date}): {unlisted} images of {folder} are not listed in "
                      f"{listing}; ignored", file=sys.stderr)
            stamps = listed[have]
        if not len(stamps):
            raise ConfigError(f"{folder}: no <timestamp>.png images; expected the SDK's stereo/centre images")
        return stamps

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

            map_xy = self._traversal(self.map_condition)[1][:, :2]
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(map_xy, axis=0), axis=1))])
            # Strict: train_fraction = 0 leaves route `train` empty, 1 leaves `test` empty.
            is_train = along < self.train_fraction * along[-1] if self.train_fraction < 1 else np.ones(len(along), bool)
            xy = self._traversal(condition)[1][:, :2]
            # A query frame takes the segment of the map frame it is closest to, so both
            # segments cover the same stretch of road.
            nearest = cKDTree(map_xy).query(xy)[1]
            self._segments[condition] = {"train": np.flatnonzero(is_train[nearest]),
                                         "test": np.flatnonzero(~is_train[nearest]),
                                         self.ALL_SPLIT: np.arange(len(xy))}
        return self._segments[condition][route]

    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(K, 3)`` metres (easting, northing, up) of the segment's frames, in time order."""
        return self._traversal(condition)[1][self._segment(route, condition)]

    def pairing_positions(self, route: str, condition: str) -> np.ndarray:
        """Ground-plane positions (easting, northing, 0): INS altitude differs between traversals."""
        xyz = self.positions(route, condition).copy()
        xyz[:, 2] = 0.0
        return xyz

    def num_frames(self, route: str, condition: str) -> int:
        return len(self._segment(route, condition))

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        stamp = self._traversal(condition)[0][self._segment(route, condition)[frame]]
        return self.root / self.image_pattern.format(date=self.traversals[condition], timestamp=int(stamp))

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The image's timestamp (microseconds, its file name)."""
        return str(int(self._traversal(condition)[0][self._segment(route, condition)[frame]]))
