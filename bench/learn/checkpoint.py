"""Writing checkpoint files of trained transforms and pre-trained proxies (training's side).

What is written is plain data (:func:`plain_data`), to a temporary name and renamed.
Reading a transform checkpoint is evaluation's, :mod:`bench.checkpoints` (beside the
plugin factory, so an evaluation worker imports nothing of training); a proxy is read
here (:func:`load_proxy`), since only training and its figures use one.
"""

from __future__ import annotations

import io
from pathlib import Path, PurePath
from typing import TYPE_CHECKING, Any

from bench.checkpoints import CHECKPOINT_FORMAT, PathArg, check_fields, torch_load_safely
from bench.config import ConfigError
from bench.store import atomic_write

if TYPE_CHECKING:
    import torch

    from bench.learn.proxy import MatcherProxy
    from bench.transform_base import Transform

PROXY_FORMAT = "matchbench-proxy/1"


def plain_data(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python numbers and lists and paths as
    strings, recursing into plain dicts, lists and tuples; tensors and state dicts are
    left as they are. What is saved then loads with no allow-list at all."""
    import numpy as np

    if type(obj) is dict:
        return {k: plain_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)) and type(obj) in (list, tuple):
        return type(obj)(plain_data(v) for v in obj)
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, PurePath):
        return str(obj)
    return obj


def torch_save_atomic(obj: Any, path: Path) -> None:
    import torch

    buf = io.BytesIO()
    torch.save(plain_data(obj), buf)
    atomic_write(Path(path), buf.getvalue())


def save_checkpoint(path: PathArg, transform: Transform, meta: dict[str, Any] | None = None,
                    proxy: MatcherProxy | None = None, state: dict[str, Any] | None = None) -> Path:
    """Save a trained transform (and optionally its proxy and optimiser state).

    ``meta`` should carry the config, seed, dataset and matcher; it is stored as plain
    data (:func:`plain_data`).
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


def start_fingerprint(module: torch.nn.Module, size: int = 64) -> list[float]:
    """``size`` of a module's floating-point weights, at evenly spaced positions of its
    state in order: what a teacher's trajectory records of the start it was trained from.
    Another random draw changes nearly every value; the same start on another thread
    count changes them in the last digits (:func:`same_start` allows for it)."""
    import torch

    flat = torch.cat([t.detach().flatten().double().cpu() for t in module.state_dict().values()
                      if t.is_floating_point()] or [torch.zeros(0, dtype=torch.float64)])
    if not flat.numel():
        return []
    picks = torch.linspace(0, flat.numel() - 1, min(size, flat.numel())).round().long()
    return [float(v) for v in flat[picks]]


def same_start(recorded: list[float], current: list[float]) -> bool:
    """Whether two :func:`start_fingerprint` samples are of the same start (to float32 precision)."""
    import numpy as np

    return len(recorded) == len(current) and bool(np.allclose(recorded, current, rtol=1e-4, atol=1e-6))


def load_proxy(path: PathArg, device: str = "cpu") -> MatcherProxy:
    """The proxy stored in a transform checkpoint or a stage-1 proxy file, eval mode."""
    from bench.learn.proxy import MatcherProxy

    obj = torch_load_safely(path, "proxy or transform checkpoint")
    if not isinstance(obj, dict) or "proxy_config" not in obj:
        raise ConfigError(f"{path}: holds no proxy (expected a {PROXY_FORMAT} file or a transform checkpoint with one)")
    check_fields(path, obj, ("proxy_config", "proxy_state"))
    proxy = MatcherProxy.from_config(obj["proxy_config"])
    proxy.load_state_dict(obj["proxy_state"])
    return proxy.to(device).eval()
