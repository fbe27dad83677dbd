"""UTIAS In The Dark (Paton et al. 2016) in the layout the paper's code reads::

    run_000000/images/left/000000.png              # the map (teach) run
    run_000006/images/left/000123.png              # a repeat run, one image per vertex
    run_000006/images/timestamps.txt               # vertex_id, timestamp
    run_000006/transforms/transforms_temporal.txt  # run, vertex, run, prev vertex, 16 numbers
    run_000006/transforms/transforms_spatial.txt   # map run, map vertex, run, vertex, 16 numbers

Transform rows are comma-separated: four integer ids, then a row-major 4x4. Temporal rows
link consecutive vertices of one run (the visual-odometry edge ``T_curr_prev``); spatial
rows link a repeat vertex to the map-run vertex the multi-experience localizer matched it
to. Those spatial links are the test pairs.

A route is one repeat run (``"0006"`` is ``run_000006``); its two conditions are
``map`` (the map run's linked vertex) and ``repeat`` (the run's own vertex). Positions
for dead reckoning chain the run's temporal transforms from its first vertex: the
distance between consecutive vertices is ``|t|`` of their edge, whichever direction the
edge is expressed in, so the metric does not depend on that convention.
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


def read_links(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(ids (N, 4) int, T (N, 4, 4))`` from a comma-separated transforms file."""
    require_file(path, "comma-separated rows: run id, vertex id, run id, vertex id, then a row-major 4x4 transform")
    ids, mats = [], []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        fields = [f for f in line.split(",")]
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


def chain_positions(path: Path, run: int) -> tuple[np.ndarray, np.ndarray]:
    """``(vertex_ids (N,), positions (N, 3) metres)`` of ``run``'s vertices in the frame of its
    first vertex, chaining the temporal transforms in ``path``."""
    ids, T = read_links(path)
    mine = (ids[:, 0] == run) & (ids[:, 2] == run)
    if not mine.any():
        raise ConfigError(f"{path}: no temporal rows within run {run}; expected rows '{run}, v, {run}, v-1, ...'")
    prev_of = {}
    for (_, cur, _, prev), t in zip(ids[mine], T[mine]):
        prev_of.setdefault(int(cur), (int(prev), t))
    vertices = sorted(set(prev_of) | {p for p, _ in prev_of.values()})
    pose = {vertices[0]: np.eye(4)}  # T_first_vertex
    for v in vertices[1:]:
        if v not in prev_of or prev_of[v][0] not in pose:
            raise ConfigError(f"{path}: run {run} vertex {v} has no temporal link to an earlier vertex; expected an "
                              "unbroken chain of rows (is the file cut short or are rows missing?)")
        p, t = prev_of[v]
        pose[v] = pose[p] @ np.linalg.inv(t)
    return np.array(vertices), np.stack([pose[v][:3, 3] for v in vertices])


class InTheDark(AdapterRoutes):
    """UTIAS In The Dark: repeat runs against the map run through the spatial transforms."""

    kind = "inthedark"
    description = "UTIAS In The Dark: 7 held-out repeat runs vs the map run (spatial links), left camera"
    allowed_fields = AdapterRoutes.allowed_fields | {"map_run", "camera", "missing_images"}
    defaults = {
        "routes": TEST_RUNS,
        "conditions": ["map", "repeat"],
        "splits": {"test": TEST_RUNS},
        "layout": {"image": "run_{run:06d}/images/{camera}/{vertex:06d}.png",
                   "poses": "run_{run:06d}/transforms/transforms_temporal.txt"},
        "protocol": {"condition_pairs": [["map", "repeat"]]},
    }

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        super().__init__(spec, spec_path, data_root, resize)
        self.map_run = self.reader.get("map_run", int, 0)
        self.camera = self.reader.get("camera", str, "left")
        self.missing_images = self.reader.get("missing_images", str, "error")
        if self.missing_images not in ("error", "skip"):
            raise ConfigError(f"{self.spec_path}: field 'missing_images' must be 'error' or 'skip'")
        if self.condition_names != ["map", "repeat"]:
            raise ConfigError(f"{self.spec_path}: field 'conditions' must be ['map', 'repeat'] for kind inthedark")
        self._chains: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    # -- runs on disk -------------------------------------------------------------------
    @staticmethod
    def run_id(route: str) -> int:
        m = re.fullmatch(r"(?:run_)?0*(\d+)", str(route))
        if not m:
            raise ConfigError(f"In The Dark route {route!r}: expected a run number such as '0006' or 'run_000006'")
        return int(m.group(1))

    def run_dir(self, run: int) -> Path:
        require_dir(self.root, f"the In The Dark root holding run_XXXXXX folders (set root in {self.spec_path} or --data-root)")
        return require_dir(self.root / f"run_{run:06d}", f"run {run}: images/{self.camera}/ and transforms/")

    def routes(self, split: str) -> list[str]:
        """``train`` (unless the spec lists it): every run on disk except the map run and the test runs."""
        if split == "train" and "train" not in self.splits:
            held = {self.run_id(r) for r in self.splits.get("test", [])} | {self.map_run}
            found = sorted(int(p.name[4:]) for p in self.root.glob("run_[0-9]*") if p.is_dir())
            return [f"{r:04d}" for r in found if r not in held]
        return super().routes(split)

    def image_file(self, run: int, vertex: int) -> Path:
        return self.root / self.image_pattern.format(run=run, vertex=vertex, camera=self.camera)

    def _chain(self, run: int) -> tuple[np.ndarray, np.ndarray]:
        """Vertices with an image, in traversal order, and their chained positions."""
        if run not in self._chains:
            self.run_dir(run)
            temporal = self.root / self.pose_patterns[0].format(run=run)
            vertices, xyz = chain_positions(temporal, run)
            images = require_dir(self.image_file(run, 0).parent, f"one PNG per vertex of run {run}")
            n_images = len(list(images.glob("*.png")))
            if n_images > len(vertices):
                raise ConfigError(f"{temporal}: temporal links cover {len(vertices)} vertices but {images} holds "
                                  f"{n_images} images; expected a link for every vertex (is the file cut short?)")
            has = np.array([self.image_file(run, int(v)).is_file() for v in vertices])
            if not has.all():
                missing = self.image_file(run, int(vertices[~has][0]))
                if self.missing_images == "error":
                    raise ConfigError(f"{missing}: image file not found; expected the image of vertex "
                                      f"{int(vertices[~has][0])} of run {run} (a row of {temporal}); "
                                      f"{int((~has).sum())} vertices lack one. Set missing_images = 'skip' to leave them out")
                print(f"[bench] {self.name}: run {run}: {int((~has).sum())} of {len(vertices)} vertices have no image "
                      f"(first: {missing}); left out of the traversal", file=sys.stderr)
                vertices, xyz = vertices[has], xyz[has]
            self._chains[run] = (vertices, xyz)
        return self._chains[run]

    def _run_for(self, route: str, condition: str) -> int:
        if condition == "map":
            return self.map_run
        if condition == "repeat":
            return self.run_id(route)
        raise ConfigError(f"{self.spec_path}: In The Dark conditions are 'map' and 'repeat', not {condition!r}")

    # -- RoutesDataset interface -------------------------------------------------------
    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` metres: the run's vertices chained from its first vertex."""
        return self._chain(self._run_for(route, condition))[1]

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        run = self._run_for(route, condition)
        return self.image_file(run, int(self._chain(run)[0][frame]))

    def pose_path(self, route: str, condition: str) -> Path:
        run = self._run_for(route, condition)
        self.run_dir(run)
        return self.root / self.pose_patterns[0].format(run=run)

    def correspondences(self, route, map_condition, query_condition, query_offset, step):
        """``(q_idx, m_idx)`` from the run's spatial links; ``query_offset`` does not apply."""
        if (map_condition, query_condition) != ("map", "repeat"):
            raise ConfigError(f"{self.spec_path}: In The Dark pairs are [map, repeat], not [{map_condition}, {query_condition}]")
        run = self.run_id(route)
        spatial = self.run_dir(run) / "transforms" / "transforms_spatial.txt"
        ids, _ = read_links(spatial)
        q_vertices, _ = self._chain(run)
        m_vertices, _ = self._chain(self.map_run)
        m_index = {int(v): i for i, v in enumerate(m_vertices)}
        link: dict[int, int] = {}
        other_runs: set[int] = set()
        for run_map, v_map, run_q, v_q in ids.tolist():
            if run_q != run:
                continue
            if run_map != self.map_run:
                other_runs.add(run_map)
                continue
            if v_map in m_index:
                link.setdefault(v_q, m_index[v_map])
        q_idx = np.arange(0, len(q_vertices), step)
        m_idx = np.array([link.get(int(q_vertices[q]), -1) for q in q_idx], int)
        keep = m_idx >= 0
        why = f"no spatial link to a map-run ({self.map_run}) vertex with an image in {spatial}"
        if other_runs:
            why += f"; rows link to runs {sorted(other_runs)}: is map_run right?"
        self.note_unmatched(route, map_condition, query_condition, int((~keep).sum()), len(q_idx), why)
        return q_idx[keep], m_idx[keep]
