"""What identifies a run: the code of its plugins (:func:`code_identity`,
:func:`plugin_provenance`), the content of its images (:func:`data_fingerprint`), the
pairs and their ground truth (:func:`pairs_digest`), and the config without where
things lie on this machine (:func:`run_identity`). The same spec, images and code give
the same run id in any checkout or on any machine."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bench import registry
from bench.config import stable_hash
from bench.datasets import Dataset, Pair, file_digests
from bench.images import ImageError


@functools.lru_cache(maxsize=1)
def _distributions() -> Mapping[str, list[str]]:
    from importlib.metadata import packages_distributions

    return packages_distributions()


def plugin_provenance(matcher: str, transform: str) -> dict:
    """The code behind this run's matcher and transform (see :func:`code_identity`) and
    every third-party package that registers bench plugins, with its version."""
    from importlib.metadata import entry_points

    packages = {}
    for group in ("bench.matchers", "bench.transforms", "bench.datasets"):
        for ep in entry_points(group=group):
            dist = ep.dist
            if dist is not None and dist.metadata["Name"] != "matchbench":
                packages[dist.metadata["Name"]] = dist.version
    return {"matcher": code_identity("matcher", matcher), "transform": code_identity("transform", transform),
            "third_party_packages": dict(sorted(packages.items()))}


def code_identity(kind: str, name: str) -> dict:
    """What identifies a plugin's code: its module, and the SHA-1 of the code it runs
    (:func:`plugin_code_files`), or for a class from an installed third-party package
    that package's name and version. Part of the run identity, so that editing a
    ``--plugin`` file or a helper it uses (``matchers/_opencv.py``, the viso2 kernels)
    gives a new run instead of reusing records computed by the old code."""
    from importlib.metadata import version

    cls = registry.get(kind, name)
    module = cls.__module__
    top = module.split(".")[0]
    dists = [d for d in _distributions().get(top, []) if d != "matchbench"]
    if dists:
        return {"module": module, "package": dists[0], "version": version(dists[0])}
    files = plugin_code_files(cls)
    if not files:
        return {"module": module}
    base = files[0].parent if len(files) == 1 else Path(os.path.commonpath(files))
    digests = file_digests(files)
    return {"module": module, "code_sha1": stable_hash(sorted((f.relative_to(base).as_posix(), digests[str(f)])
                                                               for f in files), 12), "code_files": len(files)}


def plugin_code_files(cls: type) -> list[Path]:
    """The source files behind a plugin class. For a class in a package (``matchers/``,
    ``transforms/``, an installed plugin package): its module and every module of that
    package it imports, directly or through another, at module level or inside a function,
    with the ``__init__.py`` of each package on the way (:func:`package_import_closure`);
    so editing ``matchers/viso2/`` leaves ``orb``'s runs valid, while editing
    ``matchers/_opencv.py``, which ``orb`` imports, gives it new ones. For a module outside any package (a ``--plugin``
    file): that file and the modules it imported from its own folder."""
    import inspect

    try:
        own = Path(inspect.getfile(cls)).resolve()
    except (TypeError, OSError):
        return []
    top = cls.__module__.split(".")[0]
    package = sys.modules.get(top)
    folders = [Path(p).resolve() for p in getattr(package, "__path__", [])]
    if folders:
        return package_import_closure(own, cls.__module__, top, folders)
    # Thousands of modules are loaded (torch alone brings over a thousand): each of their
    # folders is compared with the plugin's by identity (one stat) instead of resolving
    # every file's path; a file is resolved only in the plugin's folder or where it is a link.
    own_folder = os.stat(own.parent)
    same_folder: dict[str, bool] = {}
    near = set()
    for m in list(sys.modules.values()):
        file = getattr(m, "__file__", None)
        if not isinstance(file, str):
            continue
        folder = os.path.dirname(file) or "."
        if folder not in same_folder:
            try:
                same_folder[folder] = os.path.samestat(os.stat(folder), own_folder)
            except OSError:
                same_folder[folder] = False
        if same_folder[folder] or os.path.islink(file):
            path = Path(file).resolve()
            if path.parent == own.parent:
                near.add(path)
    return sorted({f for f in near if f.suffix == ".py" and f.is_file()} | {own})


def package_import_closure(start: Path, module: str, top: str, folders: list[Path]) -> list[Path]:
    """``start`` (the file of ``module``) and the files of package ``top`` (found in
    ``folders``) that it imports, transitively, read from the source (every ``import``
    statement, wherever it stands), plus each package's ``__init__.py`` above them. A
    module that imports by computed name (``importlib``, ``__import__``) cannot be traced:
    then the whole package counts, as it did before this was narrowed."""
    import ast

    def file_of(name: str) -> Path | None:
        parts = name.split(".")
        if parts[0] != top:
            return None
        for folder in folders:
            base = folder.joinpath(*parts[1:])
            for candidate in (base.with_suffix(".py"), base / "__init__.py"):
                if candidate.is_file():
                    return candidate.resolve()
        return None

    def whole_package() -> list[Path]:
        return sorted({f.resolve() for d in folders for f in d.rglob("*.py")} | {start})

    seen: dict[Path, str] = {}
    todo = [(start, module)]
    while todo:
        path, name = todo.pop()
        if path in seen:
            continue
        seen[path] = name
        is_package = path.name == "__init__.py"
        parents = name.split(".")
        for i in range(1, len(parents)):  # the packages above run first
            init = file_of(".".join(parents[:i]))
            if init is not None:
                todo.append((init, ".".join(parents[:i])))
        try:
            tree = ast.parse(path.read_bytes(), filename=str(path))
        except (OSError, SyntaxError, ValueError):
            return whole_package()
        here = name if is_package else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
                if "importlib" in targets:
                    return whole_package()
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                if base == "importlib" or base.startswith("importlib."):
                    return whole_package()
                targets = [base] + [f"{base}.{a.name}" for a in node.names]  # a submodule or a name in base
            elif isinstance(node, ast.Name) and node.id == "__import__":
                return whole_package()
            for target in targets:
                found = file_of(target)
                if found is not None:
                    todo.append((found, target))
    return sorted(seen)


def data_fingerprint(ds: Dataset, pairs: list[Pair]) -> str:
    """The content of the images used (:func:`bench.datasets.file_digests`): regenerated
    or edited data gives a new run id, whatever its size and modification time."""
    files = ds.fingerprint_files(pairs)
    try:
        digests = file_digests(files)
    except FileNotFoundError as exc:
        raise ImageError(f"{exc.filename}: image file not found (dataset {ds.name!r}, spec {ds.spec_path})") from None
    return stable_hash(sorted((ds.portable_path(f), digests[str(f)]) for f in files), 12)


def pairs_digest(ds: Dataset, pairs: list[Pair]) -> str:
    """Which images pair up and their ground truth, as part of a run's identity: a spec
    edit that re-pairs frames or changes ground truth must not reuse old records."""
    return stable_hash([(p.pair_id, ds.portable_path(p.image1), ds.portable_path(p.image2), _portable_gt(ds, p.gt))
                        for p in pairs], 12)


def run_identity(config: dict, ds: Dataset) -> dict:
    """What a run's id hashes: ``config`` without where things lie on this machine (the
    spec and data folders, the checkpoint's path, ``--plugin`` file paths), which
    ``config.toml`` keeps for the reader. What decides the numbers stays: the options,
    the images' and checkpoint's content, the pairs, the plugins' code
    (:func:`code_identity`), so results can be moved and compared between checkouts."""
    ident = {**config, "dataset": {**ds.identity(), "fingerprint": config["dataset"]["fingerprint"]}}
    weights = config["transform"].get("weights")
    if weights:
        # departures (from the preset) are read from the checkpoint, whose digest is hashed
        ident["transform"] = {**config["transform"],
                              "weights": {k: v for k, v in weights.items() if k not in ("path", "departures")}}
    ident["plugins"] = [Path(p).name if p.endswith(".py") or os.sep in p else p for p in config.get("plugins", [])]
    return ident


def _portable_gt(ds: Dataset, gt: dict | None) -> Any:
    """A pair's ground truth for hashing, its file named as :meth:`Dataset.portable_path` does."""
    if not gt:
        return _plain(gt)
    return _plain({k: ds.portable_path(v) if k == "file" and v else v for k, v in gt.items()})


def _plain(obj: Any) -> Any:
    """``obj`` with arrays as lists, for hashing (``str`` of a big array elides values)."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj.tolist() if isinstance(obj, np.ndarray) else obj
