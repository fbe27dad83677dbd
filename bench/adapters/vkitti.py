"""Virtual KITTI 1.3.1 and Virtual KITTI 2 in their published layouts.

VKITTI 1.3.1 (root holds the unpacked archives)::

    vkitti_1.3.1_rgb/<world>/<condition>/00000.png
    vkitti_1.3.1_extrinsicsgt/<world>_<condition>.txt   # header row, then per frame:
                                                        # frame r11 r12 r13 t1 ... 0 0 0 1

VKITTI 2 (root holds the scenes; the rgb and textgt archives unpacked into one tree, or
kept one folder per archive: ``vkitti_2.0.3_rgb/Scene01/...``, ``vkitti_2.0.3_textgt/Scene01/...``)::

    Scene01/<condition>/frames/rgb/Camera_0/rgb_00000.jpg
    Scene01/<condition>/extrinsic.txt                   # header row, then per frame and camera:
                                                        # frame cameraID r11 ... 0 0 0 1

Both give a row-major 4x4 world-to-camera matrix per frame; positions for dead reckoning
are the camera centres ``-R^T t`` in metres. The paper's protocol: leave-one-world-out
(splits ``test-<world>`` / ``train-<world>`` are generated; ``test`` is every world, and
there is no plain ``train``: a learned transform is trained per world on ``train-<world>``),
test pairs Sunset-Morning and Overcast-Clone at identical frame indices, training pairs
within +/- 3 frames.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from bench.adapters import AdapterRoutes, camera_centres, require_dir, require_file, require_image
from bench.config import ConfigError
from bench.datasets import GEOMETRY_NOTE
from bench.geometry import intrinsics_matrix, rotation_problem

#: VKITTI 1.3.1's camera (fx fy cx cy width height), the same for every world and condition
#: (the dataset's documentation); images are 1242x375.
VKITTI1_INTRINSICS = (725.0, 725.0, 620.5, 187.0, 1242, 375)
#: VKITTI 2 images are 1242x375 (its intrinsic.txt gives the matrix, not the size).
VKITTI2_IMAGE_HW = (375, 1242)

CONDITIONS = ["clone", "morning", "sunset", "overcast", "fog", "rain",
              "15-deg-left", "15-deg-right", "30-deg-left", "30-deg-right"]


def read_extrinsics(path: Path, with_camera: bool, camera: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(frame_ids (N,), T_camera_world (N, 4, 4))`` from a VKITTI extrinsics file.

    ``with_camera``: VKITTI 2 rows carry a camera id after the frame number; only the
    rows of ``camera`` are kept.
    """
    require_file(path, "a VKITTI extrinsics file (header row, then one row per frame)")
    want = 18 if with_camera else 17
    layout = "frame cameraID + 16 numbers" if with_camera else "frame + 16 numbers"
    frames, mats = [], []
    lines = path.read_text().splitlines()
    for lineno, line in enumerate(lines, 1):
        tokens = line.split()
        if not tokens:
            continue
        if lineno == 1 and not re.fullmatch(r"[-+0-9.eE]+", tokens[0]):
            continue  # the header row
        if len(tokens) != want:
            raise ConfigError(f"{path}:{lineno}: expected {want} numbers ({layout}, world-to-camera), got {len(tokens)}")
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected numbers ({layout}), got {line.strip()!r}") from None
        if with_camera and int(values[1]) != camera:
            continue
        T = np.array(values[want - 16:]).reshape(4, 4)
        if not np.isfinite(T).all():
            raise ConfigError(f"{path}:{lineno}: the pose holds NaN or infinity; expected finite numbers ({layout})")
        problem = rotation_problem(T[:3, :3])
        if problem or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
            raise ConfigError(f"{path}:{lineno}: {problem or f'its last row is {T[3].tolist()}, not 0 0 0 1'}; "
                              f"expected a world-to-camera [R | t; 0 0 0 1] with R a rotation ({layout})")
        frames.append(int(values[0]))
        mats.append(T)
    if not frames:
        raise ConfigError(f"{path}: no pose rows{f' for camera {camera}' if with_camera else ''}; expected {layout} per frame")
    ids = np.array(frames)
    if np.any(np.diff(ids) <= 0):
        raise ConfigError(f"{path}: frame numbers are not increasing; expected one row per frame in order")
    return ids, np.stack(mats)


class VKITTI(AdapterRoutes):
    """Virtual KITTI 1.3.1: worlds x conditions, poses from ``vkitti_1.3.1_extrinsicsgt``."""

    kind = "vkitti"
    description = "Virtual KITTI 1.3.1 (published layout): 5 worlds x conditions, leave-one-world-out"
    allowed_fields = AdapterRoutes.allowed_fields | {"camera"}
    with_camera = False
    image_glob = "*.png"
    defaults = {
        "routes": ["0001", "0002", "0006", "0018", "0020"],
        "conditions": CONDITIONS,
        "layout": {"image": "vkitti_1.3.1_rgb/{route}/{condition}/{frame:05d}.png",
                   "poses": "vkitti_1.3.1_extrinsicsgt/{route}_{condition}.txt"},
        "protocol": {"condition_pairs": [["sunset", "morning"], ["overcast", "clone"]], "correspondence": "index",
                     "query_offset": 0, "train_window": 3},
    }

    image_pattern_fallbacks = True

    def __init__(self, spec, spec_path, data_root=None, resize=None):
        super().__init__(spec, spec_path, data_root, resize)
        self.camera = self.reader.get("camera", int, 0)
        self._patterns: dict[tuple[str, str], str] = {}
        if "splits" not in spec:
            # Leave-one-world-out: a model for world w trains on the other worlds. There is
            # no plain `train` split: every world is in `test`, so a `train` of every world
            # would train on the test images.
            self.splits = {"test": list(self.route_names)}
            for w in self.route_names:
                self.splits[f"test-{w}"] = [w]
                self.splits[f"train-{w}"] = [r for r in self.route_names if r != w]
        self._cache: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}

    def _traversal(self, route: str, condition: str) -> tuple[np.ndarray, np.ndarray]:
        key = (route, condition)
        if key not in self._cache:
            path = self.pose_path(route, condition)
            ids, T_cw = read_extrinsics(path, self.with_camera, self.camera)
            folder = self._image_folder(route, condition, int(ids[0]))
            n_images = len(list(folder.glob(self.image_glob)))
            if n_images > len(ids):
                raise ConfigError(
                    f"{path}: {len(ids)} pose rows but {folder} has {n_images} images; "
                    "expected one pose row per image (is the pose file truncated?)"
                )
            self._cache[key] = (ids, T_cw)
        return self._cache[key]

    def _image_folder(self, route: str, condition: str, first_frame: int) -> Path:
        """The traversal's image folder: the first ``layout.image`` pattern whose folder exists
        (the archives unpacked into one tree, or one folder per archive)."""
        folders = [(self.root / p.format(route=route, condition=condition, frame=first_frame, camera=self.camera)).parent
                   for p in self.image_patterns]
        for pattern, folder in zip(self.image_patterns, folders):
            if folder.is_dir():
                self._patterns[(route, condition)] = pattern
                return folder
        if len(folders) == 1:
            return require_dir(folders[0], f"the images of {route}/{condition} ({self.image_pattern})")
        raise ConfigError(f"{folders[0]}: folder not found; expected the images of {route}/{condition} there or in "
                          + ", ".join(str(f) for f in folders[1:]) + " (layout.image)")

    def pose_path(self, route: str, condition: str) -> Path:
        require_dir(self.root, f"the {self.kind} dataset root (set root in {self.spec_path} or --data-root)")
        return super().pose_path(route, condition)

    def frame_ids(self, route: str, condition: str) -> np.ndarray:
        """``(N,)`` the dataset's frame numbers (file names) in traversal order."""
        return self._traversal(route, condition)[0]

    def poses(self, route: str, condition: str) -> np.ndarray:
        """``(N, 4, 4)`` T_world_camera (metres): the inverse of the file's world-to-camera."""
        poses = np.linalg.inv(self._traversal(route, condition)[1])
        return poses[: self.frames] if self.frames is not None else poses

    def positions(self, route: str, condition: str) -> np.ndarray:
        """``(N, 3)`` camera centres in metres."""
        c = camera_centres(self._traversal(route, condition)[1])
        return c[: self.frames] if self.frames is not None else c

    def camera_poses(self, route: str, condition: str) -> np.ndarray | None:
        """The poses are the camera's (:meth:`poses`, camera-to-world)."""
        return self.poses(route, condition)

    def intrinsics(self, route: str, condition: str) -> tuple[np.ndarray, tuple[int, int]] | None:
        """VKITTI 1.3.1 has one fixed camera for every world (:data:`VKITTI1_INTRINSICS`); a spec's
        ``layout.intrinsics`` replaces it."""
        if self.intrinsics_pattern:
            return super().intrinsics(route, condition)
        fx, fy, cx, cy, w, h = VKITTI1_INTRINSICS
        return intrinsics_matrix(fx, fy, cx, cy), (h, w)

    def ground_truth_note(self) -> str:
        return GEOMETRY_NOTE

    def frame_id(self, route: str, condition: str, frame: int) -> str:
        """The frame number in the file names (``rgb_00042.jpg`` -> ``"42"``)."""
        return str(int(self.frame_ids(route, condition)[frame]))

    def image_path_unchecked(self, route: str, condition: str, frame_id: int) -> Path:
        pattern = self._patterns.get((route, condition), self.image_pattern)
        return self.root / pattern.format(route=route, condition=condition, frame=frame_id, camera=self.camera)

    def image_path(self, route: str, condition: str, frame: int) -> Path:
        """Image of traversal index ``frame`` (not the file number: a pose row maps one to the other)."""
        ids = self.frame_ids(route, condition)
        path = self.image_path_unchecked(route, condition, int(ids[frame]))
        return require_image(path, f"frame {int(ids[frame])} of {route}/{condition} (a row of {self.pose_path(route, condition)})")


def read_vkitti2_intrinsics(path: Path, camera: int) -> np.ndarray:
    """``K`` of ``camera`` from a VKITTI 2 ``intrinsic.txt`` (header row, then
    ``frame cameraID fx fy cx cy`` per frame and camera; the first row of the camera)."""
    require_file(path, "a VKITTI 2 intrinsic.txt (header row, then 'frame cameraID fx fy cx cy' rows)")
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        tokens = line.split()
        if not tokens or (lineno == 1 and not re.fullmatch(r"[-+0-9.eE]+", tokens[0])):
            continue
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise ConfigError(f"{path}:{lineno}: expected numbers 'frame cameraID fx fy cx cy', got {line.strip()!r}") from None
        if len(values) != 6:
            raise ConfigError(f"{path}:{lineno}: expected 6 numbers 'frame cameraID fx fy cx cy', got {len(values)}")
        if int(values[1]) == camera:
            return intrinsics_matrix(*values[2:6])
    raise ConfigError(f"{path}: no row for camera {camera}; expected 'frame cameraID fx fy cx cy' rows")


class VKITTI2(VKITTI):
    """Virtual KITTI 2: scenes x conditions, ``Camera_<camera>`` images, poses from ``extrinsic.txt``."""

    kind = "vkitti2"
    description = "Virtual KITTI 2 (published layout): 5 scenes x conditions, leave-one-scene-out"
    with_camera = True
    image_glob = "rgb_*.jpg"
    defaults = {
        **VKITTI.defaults,
        "routes": ["Scene01", "Scene02", "Scene06", "Scene18", "Scene20"],
        "layout": {"image": ["{route}/{condition}/frames/rgb/Camera_{camera}/rgb_{frame:05d}.jpg",
                             "vkitti_2.0.3_rgb/{route}/{condition}/frames/rgb/Camera_{camera}/rgb_{frame:05d}.jpg"],
                   "poses": ["{route}/{condition}/extrinsic.txt", "vkitti_2.0.3_textgt/{route}/{condition}/extrinsic.txt"]},
    }

    def intrinsics(self, route: str, condition: str) -> tuple[np.ndarray, tuple[int, int]] | None:
        """From ``intrinsic.txt`` beside the traversal's ``extrinsic.txt`` (the textgt archive),
        or None when it is not there (those pairs get no ground-truth geometry)."""
        if self.intrinsics_pattern:
            return super().intrinsics(route, condition)
        path = self.pose_path(route, condition).parent / "intrinsic.txt"
        if not path.is_file():
            return None
        return read_vkitti2_intrinsics(path, self.camera), VKITTI2_IMAGE_HW

    def ground_truth_note(self) -> str:
        return GEOMETRY_NOTE + " (intrinsic.txt beside each extrinsic.txt; a traversal without one gets none)"
