"""Generic folders: your own routes and pairs, and HPatches' sequence layout, read as they are.

Routes (kind ``folders``)::

    <root>/<traversal>/*.png          # frames in name order (any glob in layout.image)
    <root>/<traversal>.csv            # or <traversal>/positions.csv: one row per frame

The CSV has a header naming either ``x, y[, z]`` (metres) or ``lat, lon[, alt]``
(``latitude``/``longitude``/``altitude`` also accepted: degrees, converted to metres in
the local tangent plane at ``gps_origin`` or at the first fix of the route's first
traversal, so every traversal of a route shares one metric frame). An optional
``image`` column names each row's file (relative to the traversal's folder); without
it row k is the k-th image in name order. Other columns (timestamps, ...) are ignored.

Pairs (kind ``folder-pairs``): one folder per pair (``layout.pairs`` globs them, e.g.
``"*/*"`` for WxBS' ``<category>/<pair>/``), two images inside, and optionally a
ground-truth file: a 3x3 homography (``x2 ~ H x1``) or point correspondences
``x1 y1 x2 y2`` per line, as WxBS ships them in ``corrs.txt``.

Static camera (kind ``static-camera``): one folder of frames per fixed camera (a webcam
time-lapse), every frame paired with a reference frame of the same folder, ground truth
identity (the camera does not move, so a pixel is the same point in every frame).

HPatches (kind ``hpatches``): ``<root>/i_*/`` and ``<root>/v_*/`` with images ``1..6``
(``.ppm`` as released, or ``.png``) and ``H_1_2 .. H_1_6``; pairs 1-k.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.adapters import AdapterRoutes, geodetic_to_enu, image_files, require_dir, require_file, require_image
from bench.config import ConfigError
from bench.datasets import Dataset, Pair, PairsDataset
from bench.metrics import correspondence_fundamental, read_homography

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff")
_XYZ = (("x",), ("y",), ("z",))
_GEO = (("lat", "latitude"), ("lon", "lng", "long", "longitude"), ("alt", "altitude", "height"))
_NAME = ("image", "file", "filename", "name")


def _column(columns: dict[str, str], names: tuple[str, ...]) -> str | None:
    return next((columns[n] for n in names if n in columns), None)


def check_gt_file(gt_type: str, path: Path) -> None:
    """Fail before any matching when a ground-truth file is missing or malformed."""
    if gt_type == "homography":
        read_homography(path)
    elif gt_type == "correspondences":
        correspondence_fundamental(path)  # scoring fits F to them: too few points fail here


# --------------------------------------------------------------------------- routes


class FolderRoutes(AdapterRoutes):
    """Traversals as image folders plus a positions CSV each (metres or GPS)."""

    kind = "folders"
    description = "your routes: <traversal>/*.png + a CSV of x,y[,z] metres or lat,lon[,alt]; index or nearest pairs"
    allowed_fields = AdapterRoutes.allowed_fields | {"gps_origin"}
    defaults = {
        "routes": ["route"],
        "layout": {"image": "{condition}/*.png", "poses": ["{condition}.csv", "{condition}/positions.csv"]},
        "protocol": {"correspondence": "index"},
    }

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        super().__init__(spec, spec_path, data_root, resize)
        origin = self.reader.get("gps_origin", list, None)
        if origin is not None and (len(origin) not in (2, 3) or not all(isinstance(v, (int, float)) for v in origin)):
            raise ConfigError(f"{self.spec_path}: field 'gps_origin' must be [lat, lon] or [lat, lon, alt] "
                              f"(degrees, metres), got {origin!r}")
        self.gps_origin = None if origin is None else (float(origin[0]), float(origin[1]),
                                                       float(origin[2]) if len(origin) == 3 else 0.0)
        self._cache: dict[tuple[str, str], tuple[list[Path], np.ndarray]] = {}

    def pose_path(self, route: str, condition: str) -> Path:
        require_dir(self.root, f"the folder holding your traversals (set root in {self.spec_path} or --data-root)")
        candidates = [self.root / p.format(route=route, condition=condition) for p in self.pose_patterns]
        for c in candidates:
            if c.is_file():
                return c
        raise ConfigError(f"no positions CSV for traversal {condition!r} (route {route!r}); looked for "
                          + ", ".join(str(c) for c in candidates)
                          + "; expected a CSV with a header x,y[,z] (metres) or lat,lon[,alt] (degrees), one row per frame")

    @staticmethod
    def _read_csv(path: Path):
        import pandas as pd

        try:
            df = pd.read_csv(path, skipinitialspace=True)
        except (ValueError, OSError) as exc:  # pandas' parser errors are ValueErrors
            raise ConfigError(f"{path}: cannot read as CSV ({exc}); expected a header row, then one row per frame") from None
        cols = {str(c).strip().lower(): c for c in df.columns}
        return df, cols

    @staticmethod
    def _numbers(df, names: list[str | None], path: Path) -> np.ndarray:
        """``(N, len(names))`` floats; a missing column (None) is zeros; a bad cell names its row."""
        import pandas as pd

        out = np.zeros((len(df), len(names)))
        for j, name in enumerate(names):
            if name is None:
                continue
            col = pd.to_numeric(df[name], errors="coerce").to_numpy(float)
            bad = np.flatnonzero(~np.isfinite(col))
            if len(bad):
                raise ConfigError(f"{path}: line {bad[0] + 2} (frame {bad[0]}), column {name!r} is "
                                  f"{df[name].iloc[bad[0]]!r}; expected a number in every row")
            out[:, j] = col
        return out

    def _geo_origin(self, route: str) -> tuple[float, float, float]:
        if self.gps_origin is not None:
            return self.gps_origin
        first = self.pose_path(route, self.condition_names[0])
        df, cols = self._read_csv(first)
        lat, lon, alt = (_column(cols, n) for n in _GEO)
        if lat is None or lon is None or not len(df):
            raise ConfigError(f"{first}: no lat/lon fix to take the GPS origin of route {route!r} from; "
                              "give every traversal of a route the same kind of positions, or set gps_origin = [lat, lon]")
        return tuple(float(v) for v in self._numbers(df.iloc[:1], [lat, lon, alt], first)[0])

    def _traversal(self, route: str, condition: str) -> tuple[list[Path], np.ndarray]:
        key = (route, condition)
        if key in self._cache:
            return self._cache[key]
        path = self.pose_path(route, condition)
        df, cols = self._read_csv(path)
        if not len(df):
            raise ConfigError(f"{path}: header only; expected one position row per frame")
        x, y, z = (_column(cols, n) for n in _XYZ)
        lat, lon, alt = (_column(cols, n) for n in _GEO)
        if x is not None and y is not None:
            xyz = self._numbers(df, [x, y, z], path)
        elif lat is not None and lon is not None:
            geo = self._numbers(df, [lat, lon, alt], path)
            xyz = geodetic_to_enu(geo[:, 0], geo[:, 1], geo[:, 2], self._geo_origin(route))
        else:
            raise ConfigError(f"{path}: columns {list(df.columns)}; expected a header with x,y[,z] (metres) or "
                              "lat,lon[,alt] (degrees)")
        pattern = self.image_pattern.format(route=route, condition=condition)
        folder = require_dir((self.root / pattern).parent, f"the images of traversal {condition!r} ({pattern})")
        name_col = _column(cols, _NAME)
        if name_col is not None:
            files = [folder / str(n).strip() for n in df[name_col]]
            for i, f in enumerate(files):
                require_image(f, f"row {i + 2} of {path} (column {name_col!r})")
        else:
            files = image_files(folder.glob(Path(pattern).name), IMAGE_EXTS)
            if len(files) > len(xyz):
                raise ConfigError(f"{path}: {len(xyz)} position rows but {folder} has {len(files)} images matching "
                                  f"{Path(pattern).name}; expected one row per image (is the CSV cut short?)")
            if len(files) < len(xyz):
                raise ConfigError(f"{folder}: {len(files)} images matching {Path(pattern).name} but {path} has "
                                  f"{len(xyz)} position rows; expected an image for every row. Which frame lacks one "
                                  f"cannot be told without names: add an 'image' column to {path.name}")
        if self.frames is not None:
            if len(files) < self.frames:
                raise ConfigError(f"{path}: {len(files)} frames, but the spec says frames = {self.frames}")
            files, xyz = files[: self.frames], xyz[: self.frames]
        self._cache[key] = (files, xyz)
        return self._cache[key]

    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` metres: x, y, z as given, or east, north, up from GPS."""
        return self._traversal(route, condition)[1]

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        return self._traversal(route, condition)[0][frame]

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The image's file name without extension (the frame's name in the traversal folder)."""
        return self.image_path(route, condition, frame).stem

    def fingerprint_files(self, pairs: list[Pair]) -> list[Path]:
        """Images and the positions CSVs: edited positions give a new run id."""
        csvs = {self.pose_path(p.sequence, c) for p in pairs for c in (p.map_condition, p.query_condition) if c}
        return sorted(set(super().fingerprint_files(pairs)) | csvs)

    def correspondences(self, route, map_condition, query_condition, query_offset, step):
        """As :meth:`AdapterRoutes.correspondences`; with ``index``, query frames past the end
        of a shorter map traversal have no map frame and are counted."""
        q_idx, m_idx = super().correspondences(route, map_condition, query_condition, query_offset, step)
        if self.protocol["correspondence"] == "index":
            n_map = len(self.positions(route, map_condition))
            stepped = np.arange(0, self.num_frames(route, query_condition), step)
            beyond = stepped[stepped - query_offset >= n_map]
            self.note_unmatched(route, map_condition, query_condition, len(beyond), len(stepped),
                                f"the map traversal has only {n_map} frames")
        return q_idx, m_idx


# --------------------------------------------------------------------------- pairs


class FolderPairs(PairsDataset):
    """One folder per pair: two images and an optional ground-truth file."""

    kind = "folder-pairs"
    description = "your pairs (WxBS layout): a folder per pair, two images, optional identity/homography/x1 y1 x2 y2 GT"
    allowed_fields = Dataset.allowed_fields | {"layout", "gt", "conditions", "splits"}
    layout_fields = {"pairs", "image1", "image2", "gt_file"}

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        # The pair list comes from the folders, not from [[pairs]] tables.
        Dataset.__init__(self, spec, spec_path, data_root, resize)
        self.sequence_splits = self._read_sequence_splits()
        r = self.reader
        layout = r.get("layout", dict, {})
        r.check_known(self.layout_fields, layout, "layout.")
        self.pairs_glob = r.get("layout.pairs", str, "*")
        self.image1 = r.get("layout.image1", str, None)
        self.image2 = r.get("layout.image2", str, None)
        if (self.image1 is None) != (self.image2 is None):
            raise ConfigError(f"{self.spec_path}: give both layout.image1 and layout.image2 (file names inside each "
                              "pair folder), or neither (then each folder must hold exactly 2 images)")
        self.gt_type = r.get("gt", str, "none")
        self.gt_file = r.get("layout.gt_file", str, None)
        self.conditions = r.get("conditions", str, "-")
        if self.gt_type not in self.gt_types:
            raise ConfigError(f"{self.spec_path}: field 'gt' must be one of {self.gt_types}, got {self.gt_type!r}")
        if self.gt_type in ("homography", "correspondences") and not self.gt_file:
            raise ConfigError(f"{self.spec_path}: gt = {self.gt_type!r} needs layout.gt_file (a file name inside each pair folder)")
        self.entries: list[dict] = []

    def _images(self, folder: Path) -> tuple[Path, Path]:
        if self.image1 and self.image2:
            return (require_image(folder / self.image1, f"pair {folder.name} (layout.image1)"),
                    require_image(folder / self.image2, f"pair {folder.name} (layout.image2)"))
        found = image_files(folder.iterdir(), IMAGE_EXTS)
        if len(found) != 2:
            raise ConfigError(f"{folder}: {len(found)} images ({', '.join(p.name for p in found) or 'none'}); expected "
                              "exactly 2, the pair in name order (or set layout.image1 and layout.image2)")
        return found[0], found[1]

    def discover(self) -> list[dict]:
        """``[[pairs]]``-style entries (paths relative to root) for every pair folder."""
        require_dir(self.root, f"the folder holding your pair folders (set root in {self.spec_path} or --data-root)")
        folders = sorted(p for p in self.root.glob(self.pairs_glob) if p.is_dir())
        if not folders:
            raise ConfigError(f"{self.root}: no folders match layout.pairs = {self.pairs_glob!r}; expected one folder per pair")
        entries = []
        for f in folders:
            im1, im2 = self._images(f)
            rel = f.relative_to(self.root)
            # WxBS' <category>/<pair>/: the category is the Table I row group.
            e = {"sequence": rel.parts[0] if len(rel.parts) > 1 else rel.name, "conditions": self.conditions,
                 "id": rel.as_posix(), "image1": (rel / im1.name).as_posix(), "image2": (rel / im2.name).as_posix(),
                 "gt": self.gt_type}
            if self.gt_file and self.gt_type != "none":
                gt = f / self.gt_file
                require_file(gt, f"the ground truth of pair {rel.as_posix()} ({self.gt_type}, layout.gt_file)")
                check_gt_file(self.gt_type, gt)
                e["gt_file"] = (rel / self.gt_file).as_posix()
            entries.append(e)
        return entries

    def pairs(self, split: str = "test", condition_pairs=None, query_offset: int | None = None) -> list[Pair]:
        """Pairs of the folders on disk; splits per sequence (``[splits]``), else ``test``."""
        self.check_split(split)
        self.entries = self.discover()
        return super().pairs(split, condition_pairs, query_offset)

    def fingerprint_files(self, pairs: list[Pair]) -> list[Path]:
        """Images and ground-truth files: an edited ``corrs.txt`` gives a new run id."""
        gt = {Path(p.gt["file"]) for p in pairs if p.gt and p.gt.get("file")}
        return sorted(set(super().fingerprint_files(pairs)) | gt)

    def describe(self) -> dict:
        """Also what decides the pairs and their ground truth, so that changing ``gt`` or the
        layout gives a new run id instead of reusing records scored against the old one."""
        out = super().describe()
        out["gt"] = self.gt_type
        out["layout"] = {k: v for k, v in (("pairs", self.pairs_glob), ("image1", self.image1),
                                           ("image2", self.image2), ("gt_file", self.gt_file)) if v is not None}
        out["pair_folders"] = len(self.entries)
        return out


class HPatches(FolderPairs):
    """HPatches sequences (``i_*`` illumination, ``v_*`` viewpoint): pairs 1-k with ``H_1_k``."""

    kind = "hpatches"
    description = "HPatches sequence folders i_*/v_* (.ppm or .png), pairs 1-2..1-6 with H_1_k homographies"
    allowed_fields = Dataset.allowed_fields | {"sequences", "images_per_sequence", "splits"}
    image_exts = (".ppm", ".png")

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        Dataset.__init__(self, spec, spec_path, data_root, resize)
        self.sequence_splits = self._read_sequence_splits()
        seqs = self.reader.get("sequences", list, None)
        if seqs is not None and (not seqs or not all(isinstance(s, str) for s in seqs)):
            raise ConfigError(f"{self.spec_path}: field 'sequences' must be a non-empty list of folder names "
                              f"such as 'i_pool', got {seqs!r}")
        self.sequences = seqs
        self.count = self.reader.get("images_per_sequence", int, 6)
        if self.count < 2:
            raise ConfigError(f"{self.spec_path}: field 'images_per_sequence' must be >= 2, got {self.count}")
        self.entries = []

    def _image(self, folder: Path, k: int) -> Path:
        for ext in self.image_exts:
            if (folder / f"{k}{ext}").is_file():
                return folder / f"{k}{ext}"
        raise ConfigError(f"{folder / f'{k}.ppm'}: image file not found; expected image {k} of sequence {folder.name} "
                          f"as {k}.ppm or {k}.png (HPatches holds 1..{self.count})")

    def discover(self) -> list[dict]:
        require_dir(self.root, f"the HPatches folder holding i_*/v_* sequences (set root in {self.spec_path} or --data-root)")
        if self.sequences is not None:
            folders = [require_dir(self.root / s, f"an HPatches sequence (1.ppm .. {self.count}.ppm, H_1_2 .. H_1_{self.count})")
                       for s in self.sequences]
        else:
            folders = sorted(p for p in self.root.iterdir() if p.is_dir() and p.name[:2] in ("i_", "v_"))
            if not folders:
                raise ConfigError(f"{self.root}: no i_*/v_* sequence folders; expected HPatches' layout "
                                  "(hpatches-sequences-release/i_ajuntament/1.ppm, ...)")
        entries = []
        for f in folders:
            cond = "illumination" if f.name.startswith("i_") else "viewpoint" if f.name.startswith("v_") else "-"
            one = self._image(f, 1)
            for k in range(2, self.count + 1):
                img = self._image(f, k)
                H = f / f"H_1_{k}"
                read_homography(H)
                entries.append({"sequence": f.name, "conditions": cond, "id": f"{f.name}/1-{k}",
                                "image1": f"{f.name}/{one.name}", "image2": f"{f.name}/{img.name}",
                                "gt": "homography", "gt_file": f"{f.name}/{H.name}"})
        return entries

    def describe(self) -> dict:
        out = Dataset.describe(self)
        out["images_per_sequence"] = self.count
        out["sequences"] = sorted({e["sequence"] for e in self.entries})
        return out


class StaticCamera(FolderPairs):
    """Every frame of a fixed camera's folder against a reference frame, identity ground truth."""

    kind = "static-camera"
    description = "fixed cameras (webcam time-lapses): every frame of a folder vs a reference frame, identity GT"
    allowed_fields = Dataset.allowed_fields | {"layout", "reference", "frame_step", "conditions", "gt", "splits"}
    layout_fields = {"cameras", "frames"}

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        Dataset.__init__(self, spec, spec_path, data_root, resize)
        self.sequence_splits = self._read_sequence_splits()
        r = self.reader
        r.check_known(self.layout_fields, r.get("layout", dict, {}), "layout.")
        self.cameras_glob = r.get("layout.cameras", str, ".")
        self.frames_glob = r.get("layout.frames", str, "*")
        self.reference = r.get("reference", (str, int), "first")
        self.frame_step = r.get("frame_step", int, 1)
        if self.frame_step < 1:
            raise ConfigError(f"{self.spec_path}: field 'frame_step' must be >= 1, got {self.frame_step}")
        self.conditions = r.get("conditions", str, "reference-frame")
        self.gt_type = r.get("gt", str, "identity")
        if self.gt_type not in ("identity", "none"):
            raise ConfigError(f"{self.spec_path}: field 'gt' must be 'identity' (a fixed camera) or 'none', "
                              f"got {self.gt_type!r}")
        self.entries = []

    def _reference(self, folder: Path, frames: list[Path]) -> Path:
        ref = self.reference
        if ref == "first":
            return frames[0]
        if ref == "last":
            return frames[-1]
        if isinstance(ref, int):
            if not 0 <= ref < len(frames):
                raise ConfigError(f"{folder}: reference = {ref} but the folder has {len(frames)} frames "
                                  f"(0..{len(frames) - 1} in name order)")
            return frames[ref]
        named = [f for f in frames if f.name == ref or f.stem == ref]
        if not named:
            raise ConfigError(f"{folder / ref}: image file not found; expected the reference frame "
                              f"(field 'reference') in every camera folder, or 'first', 'last' or an index")
        return named[0]

    def discover(self) -> list[dict]:
        """One entry per non-reference frame of each camera folder (paths relative to root)."""
        require_dir(self.root, f"the folder holding your camera folders (set root in {self.spec_path} or --data-root)")
        folders = sorted(p for p in self.root.glob(self.cameras_glob) if p.is_dir())
        if not folders:
            raise ConfigError(f"{self.root}: no folders match layout.cameras = {self.cameras_glob!r}; expected one "
                              "folder of frames per fixed camera")
        entries = []
        for folder in folders:
            frames = image_files(folder.glob(self.frames_glob), IMAGE_EXTS)
            if len(frames) < 2:
                raise ConfigError(f"{folder}: {len(frames)} images matching {self.frames_glob!r}; expected a reference "
                                  "frame and at least one other")
            ref = self._reference(folder, frames)
            rel = folder.relative_to(self.root)
            seq = rel.as_posix() if rel.parts else self.name
            queries = [f for f in frames if f != ref][:: self.frame_step]
            for f in queries:
                entries.append({"sequence": seq, "conditions": self.conditions, "id": f"{seq}/{f.stem}",
                                "image1": (rel / ref.name).as_posix(), "image2": (rel / f.name).as_posix(),
                                "gt": self.gt_type})
        return entries

    def describe(self) -> dict:
        out = Dataset.describe(self)
        out["layout"] = {"cameras": self.cameras_glob, "frames": self.frames_glob}
        out.update(reference=self.reference, frame_step=self.frame_step, gt=self.gt_type)
        return out
