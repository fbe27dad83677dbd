"""The ``pairs`` kind: explicit image pairs with optional ground truth (identity,
homography, point correspondences), and their splits."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NoReturn

from bench.config import ConfigError
from bench.datasets.base import Dataset, Pair
from bench.images import ResizePolicy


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
