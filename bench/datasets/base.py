"""The dataset contract: the :class:`Pair` record every kind lists, the distractor rule,
the text columns of ``pairs.csv``, and the :class:`Dataset` base class (spec, root,
resize policy, splits, image loading, identity)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from bench.config import ConfigError, stable_hash
from bench.datasets.specs import SpecReader, expand_env
from bench.images import ResizePolicy, read_rgb, resize_rgb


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



#: The condition-pair label of a pair of two different places (a pairs spec's
#: ``conditions = "distractor"``): it shows the inlier count a wrong match reaches by
#: chance, so figures draw it apart from the true pairs and leave it out of their best
#: and mean.
DISTRACTOR = "distractor"


def is_distractor(conditions: Any) -> bool:
    """Whether a pair's ``conditions`` label marks it as a distractor (:data:`DISTRACTOR`)."""
    return str(conditions).strip().lower() == DISTRACTOR


#: Condition names that mean darkness (a query at night, an HPatches image taken in the dark).
DARK_CONDITIONS = ("night", "dark")


def condition_kind(conditions: Any) -> str:
    """What a pair's ``conditions`` label (``"map-query"``) compares, for the summaries that
    average over rows: ``"distractor"`` (two places, :data:`DISTRACTOR`), ``"same"`` (one
    condition twice, also for names with hyphens, ``a-b-a-b``; or a label that names no
    condition pair, e.g. HPatches' ``viewpoint``), ``"night"`` (a dark side,
    :data:`DARK_CONDITIONS`: ``clone-night``, ``day-night``, ``lit-dark``), else ``"cross"``
    (two lightings by day)."""
    if is_distractor(conditions):
        return "distractor"
    label = str(conditions).strip().lower()
    same = any(label[:i] == label[i + 1:] for i, ch in enumerate(label) if ch == "-")
    if "-" not in label or same:
        return "same"
    if any(dark in label for dark in DARK_CONDITIONS):
        return "night"
    return "cross"



#: Columns of pairs.csv that are text even when they look like numbers ("0001", "000123").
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
