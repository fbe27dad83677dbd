"""UTIAS In The Dark and UTIAS Multiseason (Paton et al.) in either published layout.

The official layout (the VT&R dataset tools, ``transforms_layout = "vtr"``)::

    run_000000/transforms_temporal.txt     # the teach (map) run: rows (0, k, 0, k+1, T)
    run_000000/timestamps_images.txt       # vertex, timestamp (nanoseconds)
    run_000006/transforms_spatial.txt      # a repeat run: rows (6, v, 0, teach vertex, T)
    run_000006/timestamps_images.txt
    run_000006/images/left/000123.png      # one image per vertex (layout.image)

The layout the paper's code reads (``transforms_layout = "robochunk"``)::

    run_000006/transforms/transforms_temporal.txt  # rows within the run, any order
    run_000006/transforms/transforms_spatial.txt   # rows (0, map vertex, 6, v, T)
    run_000006/images/timestamps.txt               # vertex, timestamp (seconds)
    run_000006/images/left/000123.png

``"auto"`` (the default) takes ``vtr`` when the map run has ``transforms_temporal.txt``
directly in its folder, else ``robochunk``. Rows are comma-separated: four integer ids
``(run, vertex, run, vertex)``, then a row-major 4x4 ``T``. In both layouts ``T`` maps
points from the frame of the first-listed vertex into the frame of the second-listed one
(``T_second_first``); which of the two ids is the repeat vertex is told by the run ids,
not by the column, so both orders of a spatial row are read.

A route is one repeat run (``"0006"`` is ``run_000006``); its two conditions are
``map`` (the map run's linked vertex) and ``repeat`` (the run's own vertex). The test
pairs are the spatial links. Positions in metres (dead reckoning): the map run's vertices
chained from its first vertex through the temporal rows (consecutive vertices are linked
whichever way a row lists them); a repeat vertex is placed through its spatial link into
the map run's frame (``vtr``: repeat runs have no temporal file), or chained through its
own temporal file where it has one (``robochunk``). Each pair records its ground truth,
the relative pose ``T_map_query`` and the query-to-map offset in metres, in ``pairs.csv``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

from bench.adapters import AdapterRoutes, require_dir, require_file
from bench.config import ConfigError

# The paper's Table I test runs; the map is the teach run of 08:54.
TEST_RUNS = ["0006", "0027", "0041", "0058", "0071", "0083", "0089"]

LAYOUTS = {
    "vtr": {"temporal": "run_{run:06d}/transforms_temporal.txt", "spatial": "run_{run:06d}/transforms_spatial.txt",
            "timestamps": "run_{run:06d}/timestamps_images.txt"},
    "robochunk": {"temporal": "run_{run:06d}/transforms/transforms_temporal.txt",
                  "spatial": "run_{run:06d}/transforms/transforms_spatial.txt",
                  "timestamps": "run_{run:06d}/images/timestamps.txt"},
}
TIMESTAMP_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def read_links(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(ids (N, 4) int, T (N, 4, 4))`` from a comma-separated transforms file."""
    require_file(path, "comma-separated rows: run id, vertex id, run id, vertex id, then a row-major 4x4 transform")
    ids, mats = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != 20:
            raise ConfigError(f"{path}:{lineno}: expected 20 comma-separated fields (4 ids + 16 numbers of a 4x4), "
                              f"got {len(fields)}")
        try:
            ids.append([int(f) for f in fields[:4]])
            mats.append(np.array([float(f) for f in fields[4:]]).reshape(4, 4))
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected 4 integer ids then 16 numbers, got {line.strip()!r}") from None
    if not ids:
        raise ConfigError(f"{path}: no transform rows; expected one row per vertex link")
    return np.array(ids, int), np.stack(mats)


def chain_poses(path: Path, run: int) -> tuple[np.ndarray, np.ndarray]:
    """``(vertex_ids (N,), T_first_vertex (N, 4, 4))`` of ``run``'s vertices, in the frame of
    its first (lowest-numbered) vertex, chaining the temporal rows of ``path``.

    A row ``(run, a, run, b, T)`` holds ``T_b_a``; it links ``a`` and ``b`` whichever of
    the two comes first in the run.
    """
    ids, T = read_links(path)
    mine = (ids[:, 0] == run) & (ids[:, 2] == run)
    if not mine.any():
        raise ConfigError(f"{path}: no temporal rows within run {run}; expected rows '{run}, a, {run}, b, T' "
                          "linking consecutive vertices")
    neighbours: dict[int, list[tuple[int, np.ndarray]]] = {}
    for (_, a, _, b), T_b_a in zip(ids[mine].tolist(), T[mine]):
        # T_first_b = T_first_a @ T_a_b, and the other way round.
        neighbours.setdefault(a, []).append((b, np.linalg.inv(T_b_a)))
        neighbours.setdefault(b, []).append((a, T_b_a))
    vertices = sorted(neighbours)
    pose = {vertices[0]: np.eye(4)}
    todo = [vertices[0]]
    while todo:
        v = todo.pop()
        for u, T_v_u in neighbours[v]:
            if u not in pose:
                pose[u] = pose[v] @ T_v_u
                todo.append(u)
    cut = [v for v in vertices if v not in pose]
    if cut:
        raise ConfigError(f"{path}: run {run} vertices {cut[0]}..{cut[-1]} ({len(cut)}) are not linked to vertex "
                          f"{vertices[0]} by any chain of temporal rows; expected rows linking every pair of "
                          "consecutive vertices (are rows missing?)")
    return np.array(vertices), np.stack([pose[v] for v in vertices])


def read_timestamps(path: Path, unit: str = "auto") -> dict[int, float]:
    """``{vertex: seconds}`` from ``vertex, timestamp`` rows (comma or space separated).

    ``unit`` ``"auto"`` tells seconds, milliseconds, microseconds and nanoseconds since
    1970 apart by magnitude (they differ by factors of 1000 for any date after 1971).
    """
    out: dict[int, float] = {}
    raw: dict[int, float] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        fields = [f for f in re.split(r"[,\s]+", line.strip()) if f]
        if not fields:
            continue
        try:
            raw[int(fields[0])] = float(fields[1])
        except (ValueError, IndexError):
            raise ConfigError(f"{path}:{lineno}: expected 'vertex, timestamp', got {line.strip()!r}") from None
    if unit == "auto":
        big = max((abs(v) for v in raw.values()), default=0.0)
        unit = "ns" if big > 1e16 else "us" if big > 1e13 else "ms" if big > 1e10 else "s"
    for v, t in raw.items():
        out[v] = t * TIMESTAMP_UNITS[unit]
    return out


class InTheDark(AdapterRoutes):
    """UTIAS In The Dark: repeat runs against the map run through the spatial transforms."""

    kind = "inthedark"
    description = "UTIAS In The Dark / Multiseason (VT&R or robochunk layout): repeat runs vs the map run"
    allowed_fields = AdapterRoutes.allowed_fields | {"map_run", "camera", "missing_images", "transforms_layout",
                                                     "timestamp_unit"}
    defaults = {
        "routes": TEST_RUNS,
        "conditions": ["map", "repeat"],
        # Not read (LAYOUTS fixes the transform files); kept so the routes schema holds.
        "layout": {"image": "run_{run:06d}/images/{camera}/{vertex:06d}.png",
                   "poses": "run_{run:06d}/transforms_temporal.txt"},
        "protocol": {"condition_pairs": [["map", "repeat"]]},
    }

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        super().__init__(spec, spec_path, data_root, resize)
        r = self.reader
        self.map_run = r.get("map_run", int, 0)
        self.camera = r.get("camera", str, "left")
        self.missing_images = r.get("missing_images", str, "error")
        if self.missing_images not in ("error", "skip"):
            raise ConfigError(f"{self.spec_path}: field 'missing_images' must be 'error' or 'skip'")
        self.layout_choice = r.get("transforms_layout", str, "auto")
        if self.layout_choice not in ("auto", *LAYOUTS):
            raise ConfigError(f"{self.spec_path}: field 'transforms_layout' must be 'auto', 'vtr' or 'robochunk', "
                              f"got {self.layout_choice!r}")
        self.timestamp_unit = r.get("timestamp_unit", str, "auto")
        if self.timestamp_unit not in ("auto", *TIMESTAMP_UNITS):
            raise ConfigError(f"{self.spec_path}: field 'timestamp_unit' must be 'auto' or one of "
                              f"{', '.join(TIMESTAMP_UNITS)}, got {self.timestamp_unit!r}")
        if self.condition_names != ["map", "repeat"]:
            raise ConfigError(f"{self.spec_path}: field 'conditions' must be ['map', 'repeat'] for kind inthedark")
        self._traversals: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._links: dict[int, dict[int, tuple[int, np.ndarray]]] = {}
        self._times: dict[int, dict[int, float]] = {}
        self._unlinked_images: dict[int, int] = {}
        self._other_runs: dict[int, set[int]] = {}

    # -- runs on disk -------------------------------------------------------------------
    @staticmethod
    def run_id(route: str) -> int:
        m = re.fullmatch(r"(?:run_)?0*(\d+)", str(route))
        if not m:
            raise ConfigError(f"In The Dark route {route!r}: expected a run number such as '0006' or 'run_000006'")
        return int(m.group(1))

    def run_dir(self, run: int) -> Path:
        require_dir(self.root, f"the In The Dark root holding run_XXXXXX folders (set root in {self.spec_path} or --data-root)")
        return require_dir(self.root / f"run_{run:06d}", f"run {run}: images/{self.camera}/ and its transforms "
                           f"({'transforms_spatial.txt' if run != self.map_run else 'transforms_temporal.txt'})")

    @property
    def transforms_layout(self) -> str:
        """``vtr`` or ``robochunk``: the spec's choice, or detected from the map run's folder."""
        if self.layout_choice != "auto":
            return self.layout_choice
        map_dir = self.run_dir(self.map_run)
        for name in LAYOUTS:
            if (self.root / LAYOUTS[name]["temporal"].format(run=self.map_run)).is_file():
                return name
        raise ConfigError(f"{map_dir}: no transforms_temporal.txt (official VT&R layout) nor "
                          "transforms/transforms_temporal.txt (robochunk layout); expected the map run's temporal "
                          "transforms in one of them (is map_run right?)")

    def layout_file(self, which: str, run: int) -> Path:
        return self.root / LAYOUTS[self.transforms_layout][which].format(run=run)

    def split_rules(self) -> dict[str, str]:
        """The spec's splits (``test``: the routes); ``train`` (unless listed) is every other
        run on disk, ``all`` every run on disk but the map run."""
        rules = {name: f"runs {', '.join(runs)} vs map run {self.map_run}" for name, runs in self.splits.items()}
        rules.setdefault("train", f"every run_XXXXXX under root except map run {self.map_run} and the test runs")
        rules.setdefault(self.ALL_SPLIT, f"every run_XXXXXX under root except map run {self.map_run}")
        return dict(sorted(rules.items(), key=lambda kv: kv[0] != "test"))

    def _runs_on_disk(self) -> list[int]:
        require_dir(self.root, f"the In The Dark root holding run_XXXXXX folders (set root in {self.spec_path} or --data-root)")
        return sorted(int(p.name[4:]) for p in self.root.glob("run_[0-9]*") if p.is_dir() and p.name[4:].isdigit())

    def routes(self, split: str) -> list[str]:
        """``train`` (unless the spec lists it): every run on disk except the map run and the
        test runs; ``all``: every run on disk except the map run."""
        if split in self.splits:
            return self.splits[split]
        if split in ("train", self.ALL_SPLIT):
            held = {self.map_run} | ({self.run_id(r) for r in self.splits.get("test", [])} if split == "train" else set())
            return [f"{r:04d}" for r in self._runs_on_disk() if r not in held]
        return super().routes(split)

    def image_file(self, run: int, vertex: int) -> Path:
        return self.root / self.image_pattern.format(run=run, vertex=vertex, camera=self.camera)

    def _image_vertices(self, run: int) -> set[int]:
        images = require_dir(self.image_file(run, 0).parent, f"one PNG per vertex of run {run}")
        return {int(p.stem) for p in images.glob("*.png") if p.stem.isdigit()}

    def _keep_with_images(self, run: int, vertices: np.ndarray, source: Path) -> np.ndarray:
        """Mask of ``vertices`` that have an image; a missing one is an error unless ``skip``."""
        has = np.array([self.image_file(run, int(v)).is_file() for v in vertices])
        if not has.all():
            first = int(vertices[~has][0])
            missing = self.image_file(run, first)
            if self.missing_images == "error":
                raise ConfigError(f"{missing}: image file not found; expected the image of vertex {first} of run {run} "
                                  f"(a row of {source}); {int((~has).sum())} vertices lack one. Set "
                                  "missing_images = 'skip' to leave them out")
            print(f"[bench] {self.name}: run {run}: {int((~has).sum())} of {len(vertices)} vertices have no image "
                  f"(first: {missing}); left out of the traversal", file=sys.stderr)
        return has

    def links(self, run: int) -> dict[int, tuple[int, np.ndarray]]:
        """``{repeat vertex: (map vertex, T_map_repeat)}`` from the run's spatial rows; a row
        of either order is read, the repeat side told by its run id."""
        if run not in self._links:
            path = self.layout_file("spatial", run)
            ids, T = read_links(path)
            link: dict[int, tuple[int, np.ndarray]] = {}
            others: set[int] = set()
            for (r1, v1, r2, v2), T_2_1 in zip(ids.tolist(), T):
                if r1 == run and r2 == self.map_run:
                    link.setdefault(v1, (v2, T_2_1))
                elif r2 == run and r1 == self.map_run:
                    link.setdefault(v2, (v1, np.linalg.inv(T_2_1)))
                else:
                    others.update({r1, r2} - {run})
            if not link:
                hint = f"; its rows link runs {sorted(others)}: is map_run right?" if others else ""
                raise ConfigError(f"{path}: no spatial row links run {run} to map run {self.map_run}{hint}")
            self._links[run] = link
            self._other_runs[run] = others
        return self._links[run]

    def _traversal(self, run: int) -> tuple[np.ndarray, np.ndarray]:
        """``(vertex ids (N,), T_world_vertex (N, 4, 4))`` of the run's vertices with an image,
        in traversal order; the world is the frame of the map run's first vertex (or, for a
        robochunk repeat run chained on its own, of that run's first vertex)."""
        if run in self._traversals:
            return self._traversals[run]
        self.run_dir(run)
        temporal = self.layout_file("temporal", run)
        if run == self.map_run or temporal.is_file():
            vertices, poses = chain_poses(temporal, run)
            n_images = len(self._image_vertices(run))
            if n_images > len(vertices):
                raise ConfigError(f"{temporal}: temporal links cover {len(vertices)} vertices but "
                                  f"{self.image_file(run, 0).parent} holds {n_images} images; expected a link for "
                                  "every vertex (is the file cut short?)")
            source = temporal
        else:
            # VT&R repeat runs: no temporal file; each vertex sits where its spatial link
            # puts it in the map run's frame (T_world_repeat = T_world_map @ T_map_repeat).
            map_vertices, map_poses = self._traversal(self.map_run)
            index = {int(v): i for i, v in enumerate(map_vertices)}
            links = {v: (m, T) for v, (m, T) in self.links(run).items() if m in index}
            vertices = np.array(sorted(links), int)
            if not len(vertices):
                raise ConfigError(f"{self.layout_file('spatial', run)}: no spatial row of run {run} links to a map-run "
                                  f"vertex with an image")
            poses = np.stack([map_poses[index[links[int(v)][0]]] @ links[int(v)][1] for v in vertices])
            self._unlinked_images[run] = len(self._image_vertices(run) - set(vertices.tolist()))
            source = self.layout_file("spatial", run)
        has = self._keep_with_images(run, vertices, source)
        self._traversals[run] = (vertices[has], poses[has])
        return self._traversals[run]

    def _run_for(self, route: str, condition: str) -> int:
        if condition == "map":
            return self.map_run
        if condition == "repeat":
            return self.run_id(route)
        raise ConfigError(f"{self.spec_path}: In The Dark conditions are 'map' and 'repeat', not {condition!r}")

    def timestamps(self, run: int) -> dict[int, float]:
        """``{vertex: seconds since 1970}``, empty when the run has no timestamps file."""
        if run not in self._times:
            path = self.layout_file("timestamps", run)
            self._times[run] = read_timestamps(path, self.timestamp_unit) if path.is_file() else {}
        return self._times[run]

    # -- RoutesDataset interface -------------------------------------------------------
    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` metres of the run's vertices (see the module docstring)."""
        return self._traversal(self._run_for(route, condition))[1][:, :3, 3]

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        run = self._run_for(route, condition)
        return self.image_file(run, int(self._traversal(run)[0][frame]))

    def pose_path(self, route: str, condition: str) -> Path:
        run = self._run_for(route, condition)
        self.run_dir(run)
        temporal = self.layout_file("temporal", run)
        return temporal if temporal.is_file() else self.layout_file("spatial", run)

    def fingerprint_files(self, pairs) -> list[Path]:
        """Images and the transform files: edited links give a new run id."""
        runs = {self.map_run} | {self.run_id(p.sequence) for p in pairs}
        files = {f for r in runs for f in (self.layout_file("temporal", r), self.layout_file("spatial", r)) if f.is_file()}
        return sorted(set(super().fingerprint_files(pairs)) | files)

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The vertex id (the image's file number)."""
        return str(int(self._traversal(self._run_for(route, condition))[0][frame]))

    def pair_ground_truth(self, route, map_condition, query_condition, q, m) -> dict:
        """The spatial link's relative pose ``T_map_query`` (16 numbers, row-major) and the
        query-to-map offset in metres, and the two images' timestamps when the run has them."""
        run = self.run_id(route)
        v_q = int(self._traversal(run)[0][q])
        v_m = int(self._traversal(self.map_run)[0][m])
        _, T_m_q = self.links(run)[v_q]
        out = {"gt_offset_m": float(np.linalg.norm(T_m_q[:3, 3])),
               "gt_T_map_query": " ".join(f"{x:.9g}" for x in T_m_q.ravel())}
        for key, r, v in (("map_time_s", self.map_run, v_m), ("query_time_s", run, v_q)):
            t = self.timestamps(r).get(v)
            if t is not None:
                out[key] = f"{t:.6f}"
        return out

    def correspondences(self, route, map_condition, query_condition, query_offset, step):
        """``(q_idx, m_idx)`` from the run's spatial links; ``query_offset`` does not apply."""
        if (map_condition, query_condition) != ("map", "repeat"):
            raise ConfigError(f"{self.spec_path}: In The Dark pairs are [map, repeat], not [{map_condition}, {query_condition}]"
                              " (leave --map-condition/--query-condition out)")
        run = self.run_id(route)
        links = self.links(run)
        q_vertices, _ = self._traversal(run)
        m_index = {int(v): i for i, v in enumerate(self._traversal(self.map_run)[0])}
        q_idx = np.arange(0, len(q_vertices), step)
        m_idx = np.array([m_index.get(links[int(q_vertices[q])][0], -1) if int(q_vertices[q]) in links else -1
                          for q in q_idx], int)
        keep = m_idx >= 0
        unlinked = int((~keep).sum()) + self._unlinked_images.get(run, 0)
        why = f"no spatial link to a map-run ({self.map_run}) vertex with an image in {self.layout_file('spatial', run)}"
        if self._other_runs.get(run):
            why += f"; rows link to runs {sorted(self._other_runs[run])}: is map_run right?"
        self.note_unmatched(route, map_condition, query_condition, unlinked, len(q_idx) + self._unlinked_images.get(run, 0), why)
        return q_idx[keep], m_idx[keep]
