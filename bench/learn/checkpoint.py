"""Checkpoint files of trained transforms and pre-trained proxies.

A transform checkpoint holds the transform's registry name, conf and state, the
proxy it was trained against, and ``meta``: the training config, seed, dataset and
matcher, metrics and fidelity. A checkpoint is authoritative: loading it for
another transform than the one it holds is an error, and runs record its digest.
Files are written to a temporary name and renamed.
"""

from __future__ import annotations

import hashlib
import io
from pathlib import Path
from typing import Any

from bench.config import ConfigError
from bench.store import atomic_write

# /2: transforms gained the rescale and log_floor options (a /1 checkpoint was trained
# with Eq. 6 and the 1e-3 clamp, and would load with the new defaults): retrain.
CHECKPOINT_FORMAT = "matchbench-transform/2"
PROXY_FORMAT = "matchbench-proxy/1"


def torch_save_atomic(obj: Any, path: Path) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(Path(path), buf.getvalue())


def save_checkpoint(path, transform, meta: dict[str, Any] | None = None, proxy=None, state: dict | None = None) -> Path:
    """Save a trained transform (and optionally its proxy and optimiser state).

    ``meta`` should carry the config, seed, dataset and matcher; it is stored as is.
    """
    path = Path(path)
    obj = {
        "format": CHECKPOINT_FORMAT,
        "transform": transform.name,
        "transform_conf": dict(transform.conf),
        "transform_state": transform.state_dict(),
        "meta": dict(meta or {}),
    }
    if proxy is not None:
        obj["proxy_config"] = proxy.config()
        obj["proxy_state"] = proxy.state_dict()
    if state:
        obj["state"] = state
    torch_save_atomic(obj, path)
    return path


def load_checkpoint(path) -> dict:
    """The raw checkpoint dict; errors say what the file is and what to do."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; train one with `python -m bench train`")
    obj = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        found = obj.get("format") if isinstance(obj, dict) else type(obj).__name__
        raise ConfigError(f"{path}: not a matchbench transform checkpoint (format {found}, expected {CHECKPOINT_FORMAT})")
    return obj


def checkpoint_meta(path) -> dict[str, Any]:
    """The ``meta`` dict of a checkpoint (matcher, dataset, seed, config, metrics)."""
    return load_checkpoint(path)["meta"]


def checkpoint_transform(path) -> str:
    """Registry name of the transform a checkpoint holds."""
    return str(load_checkpoint(path)["transform"])


def checkpoint_digest(path) -> str:
    """Content digest of a checkpoint file (part of a run's identity)."""
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]


def load_trained_transform(path, device: str = "cpu", expected: str | None = None):
    """Rebuild the transform stored in a checkpoint, in eval mode.

    ``expected``: the transform name the caller asked for; a checkpoint of another
    transform is refused. The returned module has ``checkpoint_meta`` and
    ``checkpoint_path`` set, so a run can say what trained it.
    """
    from bench import registry

    obj = load_checkpoint(path)
    if expected is not None and obj["transform"] != expected:
        raise ConfigError(
            f"{path}: holds a trained {obj['transform']!r}, not {expected!r}; pass --transform {obj['transform']} "
            f"to run it, or the checkpoint of a {expected!r}")
    cls = registry.get("transform", obj["transform"])
    t = cls(**obj["transform_conf"])
    t.load_state_dict(obj["transform_state"])
    t.checkpoint_meta = obj["meta"]
    t.checkpoint_path = str(path)
    return t.to(device).eval()


def load_proxy(path, device: str = "cpu"):
    """The proxy stored in a transform checkpoint or a stage-1 proxy file, eval mode."""
    import torch

    from bench.learn.proxy import MatcherProxy

    obj = torch.load(Path(path), map_location="cpu", weights_only=False)
    if not isinstance(obj, dict) or "proxy_config" not in obj:
        raise ConfigError(f"{path}: holds no proxy (expected a {PROXY_FORMAT} file or a transform checkpoint with one)")
    proxy = MatcherProxy.from_config(obj["proxy_config"])
    proxy.load_state_dict(obj["proxy_state"])
    return proxy.to(device).eval()
