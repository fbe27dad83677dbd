"""Reading trained transform checkpoints, for evaluation: beside the plugin factory.

A checkpoint (written by :mod:`bench.learn.checkpoint` when ``bench train`` runs)
holds the transform's registry name, conf and state, the proxy it was trained against,
and ``meta``: the training config, seed, dataset and matcher, metrics and fidelity. A
checkpoint is authoritative: loading it for another transform than the one it holds is
an error, and runs record its digest. An evaluation worker rebuilds its transform here
(:func:`load_transform`, through :func:`bench.plugins.build_transform`), so it imports
nothing of the training package.

Checkpoints travel between people, so reading one never runs code from it: files are
read with ``torch.load(weights_only=True)``, which rebuilds only tensors and plain data
(dicts, lists, numbers, strings) plus the few numpy types of :func:`metadata_types`,
and refuses anything else before it is called.

The checkpoints shipped with matchbench (``bench/pretrained/``, :func:`shipped_checkpoint`)
hold no pickle at all: a JSON file (the transform, its conf, the training's ``meta`` and
where that training's own ``best.pt`` would lie) beside an ``.npz`` of its tensors, read
with ``allow_pickle=False``. :func:`load_checkpoint` reads either form.
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.config import ConfigError

if TYPE_CHECKING:
    from bench.transform_base import Transform

#: a checkpoint's path, as the callers hold it
PathArg = str | PathLike[str]

# /2: transforms gained the rescale and log_floor options (a /1 checkpoint was trained
# with Eq. 6 and the 1e-3 clamp, and would load with the new defaults): retrain.
CHECKPOINT_FORMAT = "matchbench-transform/2"
#: The shipped form of a /2 checkpoint: JSON + npz, no pickle.
SHIPPED_FORMAT = "matchbench-transform-shipped/1"
#: Where the shipped checkpoints lie (package data).
SHIPPED_DIR = Path(__file__).resolve().parent / "pretrained"


def metadata_types() -> list:
    """The classes besides tensors and plain data a checkpoint may hold: numpy scalars
    and their dtypes, which older checkpoints carry in their metrics (now saved as plain
    numbers).
    Rebuilding them calls no code of the file's choosing."""
    import numpy as np

    try:
        from numpy._core.multiarray import scalar
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import scalar  # type: ignore[no-redef]
    dtypes = [type(np.dtype(t)) for t in (np.float64, np.float32, np.float16, np.int64, np.int32, np.bool_)]
    return [scalar, np.dtype, *dtypes]


def torch_load_safely(path: PathArg, what: str = "checkpoint") -> Any:
    """The object in a torch file, read without running any code it may hold.

    A file that is empty, not a torch file, or holds Python objects other than tensors
    and plain data is a :class:`ConfigError` naming it; in the last case nothing of it
    has been executed.
    """
    import pickle

    import torch

    path = Path(path)
    if path.stat().st_size == 0:
        raise ConfigError(f"{path}: empty file (0 bytes); expected a {what} written by `python -m bench train`")
    try:
        with torch.serialization.safe_globals(metadata_types()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - the unpickler fails on foreign bytes in many ways
        unsafe = _unsafe_globals(path) if isinstance(exc, pickle.UnpicklingError) else []
        if unsafe:
            raise ConfigError(
                f"{path}: refused without running it: the file holds Python objects ({', '.join(unsafe)}) that a "
                f"matchbench {what} never contains (only tensors and plain data). Do not load files from a source you "
                "do not trust; retrain with `python -m bench train`") from None
        with open(path, "rb") as fh:
            archive = fh.read(4) == b"PK\x03\x04"
        # torch's own messages run to paragraphs; the first line says what went wrong.
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        reason = f"a damaged torch archive: {first}" if archive else "neither a torch archive nor a pickle"
        raise ConfigError(f"{path}: not a readable torch file ({reason}); expected a {what} "
                          "written by `python -m bench train`") from None


def _unsafe_globals(path: Path) -> list[str]:
    """The classes and functions a torch file would import, outside the allow-list."""
    import torch

    allowed = {f"{c.__module__}.{c.__qualname__}" for c in metadata_types()}
    try:
        return [g for g in torch.serialization.get_unsafe_globals_in_checkpoint(path) if g not in allowed]
    except Exception:  # noqa: BLE001 - not even a readable archive: the caller says so
        return []


def is_finished(best: Path) -> bool:
    """Whether the training whose ``best.pt`` is at ``best`` completed: its ``latest.pt``
    says so (a run stopped midway has a ``best.pt`` too). A shipped checkpoint is finished."""
    if best.suffix == ".json":
        return best.is_file()
    latest = best.parent / "latest.pt"
    return best.is_file() and latest.is_file() and bool(load_checkpoint(latest).get("state", {}).get("finished"))


def training_key(best: Path) -> str:
    """What identifies the training behind ``best`` (a path :func:`bench.learn.paths.best_checkpoint`
    gives): its folder below the models root, ``<dataset id>/<matcher>-<conf hash>/<transform folder>``."""
    return "/".join(best.parent.parts[-3:])


def _shipped() -> list[tuple[Path, dict[str, Any]]]:
    """``(path, document)`` of every shipped checkpoint's JSON; a damaged one is left out
    here (``tests/test_pretrained.py`` reports it) rather than failing every run."""
    out = []
    for path in sorted(SHIPPED_DIR.glob("*.json")):
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(doc, dict):
            out.append((path, doc))
    return out


def shipped_front_ends(transform: str) -> list[str]:
    """The front ends that matchbench ships a trained ``transform`` for (``bench list`` says them)."""
    return sorted({str((doc.get("meta") or {}).get("matcher")) for _, doc in _shipped()
                   if doc.get("transform") == transform})


def shipped_checkpoint(best: Path) -> Path | None:
    """The checkpoint shipped with matchbench for the training whose ``best.pt`` would
    be ``best`` (same training data, front end and options, recipe and seed), or None."""
    key = training_key(best)
    return next((path for path, doc in _shipped() if doc.get("training") == key), None)


def _read_shipped(path: Path) -> dict[str, Any]:
    """A shipped checkpoint as :func:`load_checkpoint` returns a ``.pt`` one."""
    import numpy as np
    import torch

    try:
        doc = json.loads(path.read_text())
    except ValueError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc}); expected a checkpoint shipped with matchbench") from None
    if not isinstance(doc, dict) or doc.get("format") != SHIPPED_FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ConfigError(f"{path}: not a shipped matchbench checkpoint (format {found}, expected {SHIPPED_FORMAT})")
    weights = path.with_suffix(".npz")
    if not weights.is_file():
        raise ConfigError(f"{path}: its weights file {weights.name} is missing beside it; reinstall matchbench")
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    if digest != doc.get("weights_sha256"):
        raise ConfigError(f"{weights}: SHA-256 {digest[:12]}... differs from the {str(doc.get('weights_sha256'))[:12]}... "
                          f"that {path.name} records (a damaged or edited file); reinstall matchbench")
    try:
        with np.load(weights, allow_pickle=False) as arrays:
            state = {k: torch.from_numpy(arrays[k].copy()) for k in arrays.files}
    except (ValueError, OSError, zipfile.BadZipFile) as exc:  # np.load's errors for a file that is no npz
        raise ConfigError(f"{weights}: not a readable weights file ({exc}); reinstall matchbench") from None
    return {"format": CHECKPOINT_FORMAT, "transform": doc.get("transform"), "transform_conf": doc.get("transform_conf"),
            "transform_state": state, "meta": doc.get("meta")}


def load_checkpoint(path: PathArg) -> dict[str, Any]:
    """The raw checkpoint dict; errors say what the file is and what to do."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; train one with `python -m bench train`")
    obj = _read_shipped(path) if path.suffix == ".json" else torch_load_safely(path)
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        found = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise ConfigError(f"{path}: not a matchbench transform checkpoint (format {found}, expected {CHECKPOINT_FORMAT})")
    check_fields(path, obj, TRANSFORM_FIELDS)
    return obj


TRANSFORM_FIELDS = ("transform", "transform_conf", "transform_state", "meta")
#: Metadata a run reads from a checkpoint (its label, its identity): the type each must have.
META_FIELDS: dict[str, type] = {"matcher": str, "dataset": dict, "config": dict, "preset": str, "epoch": int,
                                "objective": str, "teacher": str, "fidelity": dict, "fidelity_gray": dict,
                                "git": dict}


def check_fields(path: PathArg, obj: dict, required: tuple[str, ...]) -> None:
    """Each field of a checkpoint has the type the code reading it relies on, so a
    hand-edited or foreign file fails here, naming the field, not in a traceback later."""
    import torch

    expected = {"transform": (str, "a transform name"), "transform_conf": (dict, "a table of options"),
                "transform_state": (dict, "a state dict of tensors"), "meta": (dict, "a table of metadata"),
                "proxy_config": (dict, "a table"), "proxy_state": (dict, "a state dict of tensors"),
                "state": (dict, "a table")}
    for field, (kind, what) in expected.items():
        if field not in obj:
            if field in required:
                raise ConfigError(f"{path}: checkpoint field {field!r} is missing; expected {what}. Retrain with "
                                  "`python -m bench train`")
            continue
        if not isinstance(obj[field], kind):
            raise ConfigError(f"{path}: checkpoint field {field!r} is a {type(obj[field]).__name__}; expected {what}. "
                              "Retrain with `python -m bench train`")
    meta = obj.get("meta", {})
    for field, meta_kind in META_FIELDS.items():
        value = meta.get(field)
        if value is not None and (not isinstance(value, meta_kind) or isinstance(value, bool) and meta_kind is int):
            raise ConfigError(f"{path}: checkpoint field 'meta.{field}' is a {type(value).__name__}; expected a "
                              f"{meta_kind.__name__}. Retrain with `python -m bench train`")
    for field in ("transform_state", "proxy_state"):
        for key, value in obj.get(field, {}).items():
            if not isinstance(key, str) or not torch.is_tensor(value):
                raise ConfigError(f"{path}: checkpoint field {field!r} entry {key!r} is a {type(value).__name__}; "
                                  "expected a tensor. Retrain with `python -m bench train`")


def check_weights(path: PathArg, state: dict[str, Any]) -> None:
    """Refuse weights that can only give a meaningless output: a NaN or infinite value
    (a diverged training) or every floating-point weight zero (a file that was never
    trained, or was zeroed); either would give 0 inliers on every pair without a word."""
    floats = {k: v for k, v in state.items() if v.is_floating_point()}
    for key, value in floats.items():
        bad = int((~value.isfinite()).sum())
        if bad:
            raise ConfigError(f"{path}: weight {key!r} has {bad} non-finite value(s) (NaN or inf) of {value.numel()}; "
                              "the training that wrote it diverged. Retrain, or use another checkpoint")
    if floats and all(not v.any() for v in floats.values()):
        raise ConfigError(f"{path}: every weight is zero ({', '.join(floats)}); such a transform outputs a constant "
                          "image. Retrain, or use another checkpoint")


def checkpoint_meta(path: PathArg) -> dict[str, Any]:
    """The ``meta`` dict of a checkpoint (matcher, dataset, seed, config, metrics)."""
    meta: dict[str, Any] = load_checkpoint(path)["meta"]  # a dict: checked by load_checkpoint
    return meta


def checkpoint_transform(path: PathArg) -> str:
    """Registry name of the transform a checkpoint holds."""
    return str(load_checkpoint(path)["transform"])


def checkpoint_digest(path: PathArg) -> str:
    """Content digest of a checkpoint (part of a run's identity): of its file, and for a
    shipped checkpoint of its JSON and weights together."""
    path = Path(path)
    data = path.read_bytes()
    if path.suffix == ".json":
        data += path.with_suffix(".npz").read_bytes()
    return hashlib.sha1(data).hexdigest()[:12]


def load_trained_transform(path: PathArg, device: str = "cpu", expected: str | None = None) -> Transform:
    """Rebuild the transform stored in a checkpoint, in eval mode.

    ``expected``: the transform name the caller asked for; a checkpoint of another
    transform is refused. The returned module has ``checkpoint_meta`` and
    ``checkpoint_path`` set, so a run can say what trained it.
    """
    from bench.plugins import PluginUnavailable, build_transform

    obj = load_checkpoint(path)
    if expected is not None and obj["transform"] != expected:
        raise ConfigError(
            f"{path}: holds a trained {obj['transform']!r}, not {expected!r}; pass --transform {obj['transform']} "
            f"to run it, or the checkpoint of a {expected!r}")
    check_weights(path, obj["transform_state"])
    try:
        t = build_transform(obj["transform"], obj["transform_conf"], obj["transform_state"], device)
    except PluginUnavailable:
        raise
    except RuntimeError as exc:  # missing, unexpected or mis-shaped tensors
        raise ConfigError(f"{path}: its weights do not fit a {obj['transform']!r} with options "
                          f"{obj['transform_conf']}: {str(exc).splitlines()[0]} (the checkpoint is damaged or "
                          "from another version; retrain with `python -m bench train`)") from None
    t.checkpoint_meta = obj["meta"]
    t.checkpoint_path = str(path)  # type: ignore[assignment]  # a plain attribute, not a submodule
    return t


def load_transform(name: str, conf: dict[str, Any] | None = None, weights: PathArg | None = None,
                   device: str = "cpu") -> Transform:
    """A ready transform: the trained ``name`` in the checkpoint ``weights`` when given
    (its stored conf is the one used), else ``name`` built with ``conf``."""
    from bench.plugins import build_transform

    if weights:
        return load_trained_transform(weights, device, expected=name)
    return build_transform(name, conf, device=device)


