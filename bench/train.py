"""``bench train``: the two-stage training of the paper (Sec. IV).

Stage 1 pre-trains the matcher proxy (Eq. 3) on Gray pairs labelled by the real
matcher. Stage 2 trains a learned transform to maximise the proxy's predicted
inlier count (Eq. 7), alternating every step with a proxy update on the
transform's current outputs and their real labels, so the proxy stays accurate
on images that no longer look like Gray. The stage-1 proxy depends only on
(dataset, matcher, preset, seed) and is shared by every transform trained
for that combination.

Files (under ``${BENCH_CACHE:-~/.cache/matchbench}/models/<dataset>/<matcher>-<h>/``):

* ``proxy-<preset>-s<seed>/proxy.pt``: the pre-trained proxy, its Gray fidelity
  (``fidelity.json``, ``fidelity.png``: the paper's Fig. 3);
* ``<transform>-<h>-<preset>-s<seed>/best.pt`` and ``latest.pt``: transform, proxy,
  optimiser states, config, seed, dataset and matcher; ``fidelity.*`` for the
  proxy on the transform's outputs; ``history.json``, one row per epoch.

Every heavy import (torch, tqdm, matplotlib) happens inside functions so that
importing this module to build the CLI stays cheap.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from bench.config import parse_options, stable_hash
from bench.store import atomic_write

CHECKPOINT_FORMAT = "matchbench-transform/1"
PROXY_FORMAT = "matchbench-proxy/1"

#: ``quick`` fits about 10 minutes per transform on 2 CPU cores on the default
#: synthetic dataset (pairs subsampled, fewer epochs, higher lr); ``paper`` is the
#: paper's schedule (Adam, lr 1e-4, batch 8, 10 epochs) on every training pair.
PRESETS: dict[str, dict[str, Any]] = {
    "quick": {
        "epochs": 3, "proxy_epochs": 6, "batch_size": 8, "lr": 1e-3, "proxy_lr": 1e-3,
        "max_train_pairs": 192, "max_val_pairs": 32, "max_fidelity_pairs": 96,
        "encoder_size": [48, 160],
    },
    "paper": {
        "epochs": 10, "proxy_epochs": 10, "batch_size": 8, "lr": 1e-4, "proxy_lr": 1e-4,
        "max_train_pairs": 0, "max_val_pairs": 0, "max_fidelity_pairs": 0,
        "encoder_size": None,
    },
}


@dataclass
class TrainConfig:
    """Everything that determines a training run (stored in its checkpoints)."""

    transform: str
    matcher: str
    matcher_conf: dict[str, Any] = field(default_factory=dict)
    transform_conf: dict[str, Any] = field(default_factory=dict)
    dataset: str = "synth"
    data_root: str | None = None
    preset: str = "quick"
    seed: int = 0
    device: str = "auto"
    workers: int = 0  # 0 = one per usable core
    epochs: int | None = None
    proxy_epochs: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    proxy_lr: float | None = None
    max_train_pairs: int | None = None
    max_val_pairs: int | None = None
    max_fidelity_pairs: int | None = None
    encoder_size: list[int] | None = None
    out: str | None = None
    resume: bool = True

    def resolved(self) -> "TrainConfig":
        """A copy with every ``None`` schedule field filled from the preset."""
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {sorted(PRESETS)}")
        d = asdict(self)
        for k, v in PRESETS[self.preset].items():
            if d.get(k) is None:
                d[k] = v
        return TrainConfig(**d)


# ================================================================ data


class PairSet:
    """Image pairs held in memory as ``uint8`` RGB, with their Gray versions.

    Args:
        rgb_pairs: list of ``((H, W, 3), (H, W, 3))`` uint8 arrays, all one size.
        ids: one name per pair (for reports).
    """

    def __init__(self, rgb_pairs: Sequence[tuple[np.ndarray, np.ndarray]], ids: Sequence[str] | None = None) -> None:
        self.rgb = list(rgb_pairs)
        self.ids = list(ids) if ids is not None else [str(i) for i in range(len(self.rgb))]
        if self.rgb:
            shapes = {a.shape for p in self.rgb for a in p}
            if len(shapes) != 1:
                raise ValueError(f"all training images must have one size, got {sorted(shapes)}; set a resize policy")
        self._gray: list[tuple[np.ndarray, np.ndarray]] | None = None

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def image_size(self) -> tuple[int, int]:
        h, w = self.rgb[0][0].shape[:2]
        return int(h), int(w)

    @property
    def gray(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Gray uint8 ``(H, W)`` pairs, exactly what ``bench run`` feeds a matcher for Gray."""
        if self._gray is None:
            self._gray = []
            cache: dict[int, np.ndarray] = {}
            for a, b in self.rgb:
                self._gray.append((_gray_u8(a, cache), _gray_u8(b, cache)))
        return self._gray

    def rgb_batch(self, idx: Sequence[int], device) -> tuple["torch.Tensor", "torch.Tensor"]:  # noqa: F821
        """``(B, 3, H, W)`` float tensors in [0, 1] of the pairs ``idx``."""
        import torch

        a = np.stack([self.rgb[i][0] for i in idx])
        b = np.stack([self.rgb[i][1] for i in idx])
        to = lambda x: torch.from_numpy(x).to(device).permute(0, 3, 1, 2).float().div_(255.0)  # noqa: E731
        return to(a), to(b)

    def gray_batch(self, idx: Sequence[int], device) -> tuple["torch.Tensor", "torch.Tensor"]:  # noqa: F821
        """``(B, 1, H, W)`` float tensors in [0, 1] of the Gray pairs ``idx``."""
        import torch

        g = self.gray
        a = np.stack([g[i][0] for i in idx])[:, None]
        b = np.stack([g[i][1] for i in idx])[:, None]
        return (torch.from_numpy(a).to(device).float().div_(255.0), torch.from_numpy(b).to(device).float().div_(255.0))


def _gray_u8(rgb: np.ndarray, cache: dict[int, np.ndarray]) -> np.ndarray:
    """Gray of ``rgb`` once per distinct image (pairs share images)."""
    from transforms.gray import luma_uint8

    key = id(rgb)
    if key not in cache:
        cache[key] = luma_uint8(rgb)
    return cache[key]


def _subsample(items: list, n: int | None, seed: int) -> list:
    if not n or len(items) <= n:
        return items
    rng = np.random.default_rng(seed)
    keep = np.sort(rng.choice(len(items), n, replace=False))
    return [items[i] for i in keep]


def load_pairsets(cfg: TrainConfig, dataset=None) -> tuple[Any, PairSet, PairSet, PairSet]:
    """``(dataset, train, val, heldout)`` pair sets of the configured dataset.

    Validation uses a ``val`` split when the spec has one, else every tenth training
    pair by a stable hash of its id (kept out of training). ``heldout`` is the test
    split, used only to report proxy fidelity.
    """
    from bench import pairs as pairs_mod
    from bench.datasets import load_dataset

    ds = dataset if dataset is not None else load_dataset(cfg.dataset, data_root=cfg.data_root)
    train = pairs_mod.training_pairs(ds, "train")
    splits = getattr(ds, "splits", {})
    if "val" in splits:
        val = pairs_mod.training_pairs(ds, "val")
    else:
        is_val = [int(stable_hash(p.pair_id), 16) % 10 == 0 for p in train]
        val = [p for p, v in zip(train, is_val) if v]
        train = [p for p, v in zip(train, is_val) if not v]
    held = pairs_mod.test_pairs(ds, "test") if "test" in splits or not splits else []
    train = _subsample(train, cfg.max_train_pairs, cfg.seed)
    val = _subsample(val, cfg.max_val_pairs, cfg.seed + 1)
    held = _subsample(held, cfg.max_fidelity_pairs, cfg.seed + 2)
    if hasattr(ds, "prepare"):
        ds.prepare(train + val + held)
    images: dict[str, np.ndarray] = {}

    def load(path: str) -> np.ndarray:
        if path not in images:
            images[path] = ds.load_image(path)
        return images[path]

    def make(ps) -> PairSet:
        return PairSet([(load(p.image1), load(p.image2)) for p in ps], [p.pair_id for p in ps])

    if not train:
        raise ValueError(f"dataset {ds.name!r} has no training pairs (split 'train')")
    return ds, make(train), make(val), make(held)


# ================================================================ labels


class Labeller:
    """Real-matcher labels of pair sets (cached) and of transform outputs (on the fly)."""

    def __init__(self, matcher: str, matcher_conf: dict[str, Any], seed: int, workers: int, use_cache: bool = True) -> None:
        from bench.labels import LabelCache, LabelComputer

        cache = LabelCache(matcher, matcher_conf, seed) if use_cache else None
        self.computer = LabelComputer(matcher, matcher_conf, seed, workers, cache)

    def close(self) -> None:
        self.computer.close()

    def triplets_cached(self, ps: PairSet, desc: str) -> np.ndarray:
        """``(N, 3)`` counts of (I1, I1), (I1, I2), (I2, I2) on the Gray pairs of ``ps``."""
        g = ps.gray
        return _by_triplet(self.computer.count_cached(_triplet_pairs(g), progress=desc), len(g))

    def submit_outputs(self, out1, out2):
        """Start labelling transform outputs ``(B, 1, H, W)``; result ``(B, 3)`` counts."""
        from bench.transform_base import to_uint8

        pairs = list(zip(to_uint8(out1), to_uint8(out2)))
        return _Reshape(self.computer.submit(_triplet_pairs(pairs)), len(pairs))


def _triplet_pairs(pairs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(I1, I1) for every pair, then (I1, I2), then (I2, I2): the paper's three labels."""
    return [(a, a) for a, _ in pairs] + list(pairs) + [(b, b) for _, b in pairs]


def _by_triplet(counts: np.ndarray, n: int) -> np.ndarray:
    """Counts of :func:`_triplet_pairs` as ``(n, 3)``."""
    return np.stack([counts[:n], counts[n : 2 * n], counts[2 * n :]], axis=1)


class _Reshape:
    def __init__(self, fut, n):
        self.fut, self.n = fut, n

    def result(self) -> np.ndarray:
        return _by_triplet(self.fut.result(), self.n)


# ================================================================ fidelity


def fidelity_stats(pred: np.ndarray, actual: np.ndarray) -> dict[str, float]:
    """Pearson r, Spearman rho and RMSE between predicted and actual counts."""
    from scipy import stats

    pred = np.asarray(pred, float).ravel()
    actual = np.asarray(actual, float).ravel()
    out = {"n": int(len(pred)), "rmse": float(np.sqrt(np.mean((pred - actual) ** 2))) if len(pred) else math.nan}
    if len(pred) >= 3 and np.std(pred) > 0 and np.std(actual) > 0:
        out["pearson_r"] = float(stats.pearsonr(pred, actual)[0])
        out["spearman_rho"] = float(stats.spearmanr(pred, actual)[0])
    else:
        out["pearson_r"] = out["spearman_rho"] = math.nan
    out["mean_actual"] = float(np.mean(actual)) if len(actual) else math.nan
    out["mean_pred"] = float(np.mean(pred)) if len(pred) else math.nan
    return out


def save_fidelity(folder: Path, pred: np.ndarray, actual: np.ndarray, kinds: np.ndarray, title: str, stem: str = "fidelity") -> dict:
    """Write ``<stem>.json`` (stats, overall and per pair kind) and ``<stem>.png`` (Fig. 3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    stats = fidelity_stats(pred, actual)
    stats["by_kind"] = {k: fidelity_stats(pred[kinds == k], actual[kinds == k]) for k in np.unique(kinds)}
    stats["title"] = title
    atomic_write(folder / f"{stem}.json", json.dumps(stats, indent=1))
    fig, ax = plt.subplots(figsize=(4.2, 4.0), dpi=120)
    colours = {"self": "tab:blue", "cross": "tab:orange"}
    for k in np.unique(kinds):
        m = kinds == k
        ax.scatter(actual[m], pred[m], s=8, alpha=0.6, label=f"{k} pairs", color=colours.get(str(k)))
    hi = float(max(actual.max(initial=1), pred.max(initial=1))) * 1.05
    ax.plot([0, hi], [0, hi], "r--", lw=1, label="perfect agreement")
    ax.set_xlim(0, hi)
    ax.set_ylim(min(0.0, float(pred.min(initial=0))), hi)
    ax.set_xlabel("actual inlier matches")
    ax.set_ylabel("proxy estimate")
    ax.set_title(f"{title}\nr={stats['pearson_r']:.3f}  rho={stats['spearman_rho']:.3f}  RMSE={stats['rmse']:.1f}", fontsize=8)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(folder / f"{stem}.png")
    plt.close(fig)
    return stats


# ================================================================ checkpoints


def _torch_save_atomic(obj: Any, path: Path) -> None:
    import io

    import torch

    from bench.store import atomic_write

    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(path, buf.getvalue())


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
    _torch_save_atomic(obj, path)
    return path


def _load(path) -> dict:
    import torch

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist; train one with `python -m bench train`")
    obj = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(obj, dict) or obj.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a matchbench transform checkpoint (format {obj.get('format') if isinstance(obj, dict) else type(obj).__name__})")
    return obj


def checkpoint_meta(path) -> dict[str, Any]:
    """The ``meta`` dict of a checkpoint (matcher, dataset, seed, config, metrics)."""
    return _load(path)["meta"]


def load_trained_transform(path, device: str = "cpu"):
    """Rebuild the transform stored in a checkpoint, in eval mode.

    The returned module has ``checkpoint_meta`` set, so a run can say which matcher
    and dataset trained it.
    """
    from bench import registry

    obj = _load(path)
    cls = registry.get("transform", obj["transform"])
    t = cls(**obj["transform_conf"])
    t.load_state_dict(obj["transform_state"])
    t.checkpoint_meta = obj["meta"]
    t.checkpoint_path = str(path)
    return t.to(device).eval()


def load_proxy(path, device: str = "cpu"):
    """The proxy stored in a transform checkpoint or a stage-1 proxy file, eval mode."""
    import torch

    from matchers.proxy import MatcherProxy

    obj = torch.load(Path(path), map_location="cpu", weights_only=False)
    proxy = MatcherProxy.from_config(obj["proxy_config"])
    proxy.load_state_dict(obj["proxy_state"])
    return proxy.to(device).eval()


# ================================================================ training


def _device(name: str):
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("--device cuda: no CUDA device is visible to torch here; use --device cpu or auto")
    return torch.device(name)


def resolve_matcher_conf(name: str, conf: dict[str, Any] | None, seed: int = 0) -> dict[str, Any]:
    """The matcher's full conf (defaults merged), the part of a label's identity."""
    from bench import registry

    return dict(registry.get("matcher", name)(seed=seed, **(conf or {})).conf)


def model_dir(cfg: TrainConfig, dataset_id: str) -> Path:
    from bench.datasets import cache_dir

    base = Path(cfg.out) if cfg.out else cache_dir() / "models"
    return base / dataset_id / f"{cfg.matcher}-{stable_hash(cfg.matcher_conf, 8)}"


def _dataset_id(ds) -> str:
    name = getattr(ds, "name", "dataset")
    desc = ds.describe() if hasattr(ds, "describe") else {"name": name}
    desc = {k: v for k, v in desc.items() if k != "root"}
    return f"{name}-{stable_hash(desc, 6)}"


def _proxy_dir(cfg: TrainConfig, mdir: Path) -> Path:
    return mdir / f"proxy-{cfg.preset}-s{cfg.seed}-{stable_hash(_proxy_schedule(cfg), 6)}"


def _proxy_schedule(cfg: TrainConfig) -> dict:
    return {k: getattr(cfg, k) for k in ("proxy_epochs", "batch_size", "proxy_lr", "max_train_pairs", "max_val_pairs")}


def _transform_dir(cfg: TrainConfig, mdir: Path) -> Path:
    key = {"conf": cfg.transform_conf, "epochs": cfg.epochs, "lr": cfg.lr, "bs": cfg.batch_size,
           "enc": cfg.encoder_size, "proxy": _proxy_schedule(cfg)}
    return mdir / f"{cfg.transform}-{stable_hash(key, 8)}-{cfg.preset}-s{cfg.seed}"


def _seed_all(seed: int) -> None:
    import random

    import torch

    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def _batches(n: int, batch_size: int, rng: np.random.Generator, shuffle: bool = True) -> list[np.ndarray]:
    order = rng.permutation(n) if shuffle else np.arange(n)
    # Drop a last batch of one: BatchNorm cannot train on a single pair.
    return [b for b in (order[i : i + batch_size] for i in range(0, n, batch_size)) if len(b) > 1 or not shuffle]


def _predict_triplets(proxy, g1, g2) -> np.ndarray:
    """Proxy estimates ``(B, 3)`` for (I1, I1), (I1, I2), (I2, I2), no gradient."""
    import torch

    with torch.no_grad():
        return torch.stack([proxy(g1, g1), proxy(g1, g2), proxy(g2, g2)], dim=1).cpu().numpy()


def _fidelity_arrays(pred: np.ndarray, actual: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    kinds = np.array(["self", "cross", "self"] * len(pred)).reshape(-1, 3)
    return pred.ravel(), actual.ravel().astype(float), kinds.ravel()


def transform_step(transform, proxy, opt, rgb1, rgb2):
    """One step of Eq. 7: raise the proxy's predicted count of the transform's outputs.

    The proxy is a fixed function here (eval-mode BatchNorm) and only ``opt``
    (the transform's optimiser) steps; the proxy's own gradients are cleared by
    its next update. Shapes: ``(B, 3, H, W)`` x 2 in. Returns the mean predicted
    count before the step and the detached outputs ``(B, 1, H, W)`` x 2.
    """
    transform.train()
    proxy.eval()
    o1, o2 = transform(rgb1, rgb2)
    pred = proxy(o1, o2)
    loss = -pred.mean() / proxy.count_scale  # scale only conditions the step size
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(pred.detach().mean()), o1.detach(), o2.detach()


class Trainer:
    """Runs both stages for one :class:`TrainConfig` on in-memory pair sets."""

    def __init__(self, cfg: TrainConfig, train: PairSet, val: PairSet, heldout: PairSet,
                 dataset_info: dict[str, Any], folder: Path, log=print) -> None:
        self.cfg = cfg
        self.train_set, self.val_set, self.held_set = train, val, heldout
        self.dataset_info = dataset_info
        self.folder = Path(folder)
        self.log = log
        self.device = _device(cfg.device)
        from bench.executor import default_workers

        self.workers = cfg.workers if cfg.workers > 0 else default_workers()
        self.labeller = Labeller(cfg.matcher, cfg.matcher_conf, cfg.seed, self.workers if cfg.workers >= 0 else 0)
        self.image_size = train.image_size

    def close(self) -> None:
        self.labeller.close()

    # -------------------------------------------------------------- stage 1
    def stage1(self):
        """Pre-train (or load) the proxy on Gray pairs; returns it in train mode."""
        import torch
        from tqdm.auto import tqdm

        from matchers.proxy import MatcherProxy, triplet_batch

        cfg = self.cfg
        pdir = _proxy_dir(cfg, self.folder.parent)
        pfile = pdir / "proxy.pt"
        self.train_labels = self.labeller.triplets_cached(self.train_set, "labels (train, gray)")
        self.val_labels = self.labeller.triplets_cached(self.val_set, "labels (val, gray)") if len(self.val_set) else np.zeros((0, 3), np.int64)
        self.proxy_dir = pdir
        start_epoch, state = 0, None
        if pfile.is_file():
            state = torch.load(pfile, map_location="cpu", weights_only=False)
            if state.get("finished") and cfg.resume:
                proxy = MatcherProxy.from_config(state["proxy_config"]).to(self.device)
                proxy.load_state_dict(state["proxy_state"])
                self.log(f"stage 1: reusing the pre-trained proxy {pfile}")
                return proxy
            if not cfg.resume:
                state = None
        # Predicting counts in units of the mean self-match count keeps the
        # regression target near 1 at the start.
        scale = float(max(1.0, np.mean(self.train_labels[:, [0, 2]])))
        proxy = MatcherProxy(self.image_size, scale).to(self.device)
        opt = torch.optim.Adam(proxy.parameters(), lr=cfg.proxy_lr)
        best = math.inf
        if state is not None:
            proxy.load_state_dict(state["proxy_state"])
            opt.load_state_dict(state["optim"])
            start_epoch, best = state["epoch"], state.get("best_val", math.inf)
            self.log(f"stage 1: resuming proxy pre-training at epoch {start_epoch + 1}")
        rng = np.random.default_rng(cfg.seed + 11 + start_epoch)
        lab = torch.from_numpy(self.train_labels).float().to(self.device)
        best_state = state.get("best_state") if state else None
        for epoch in range(start_epoch, cfg.proxy_epochs):
            proxy.train()
            bar = tqdm(_batches(len(self.train_set), cfg.batch_size, rng), desc=f"proxy epoch {epoch + 1}/{cfg.proxy_epochs}", leave=False)
            losses = []
            for idx in bar:
                g1, g2 = self.train_set.gray_batch(idx, self.device)
                c = lab[torch.as_tensor(idx, device=self.device)]
                x1, x2, y = triplet_batch(g1, g2, c[:, 0], c[:, 1], c[:, 2])
                loss = proxy.loss(x1, x2, y)
                opt.zero_grad()
                loss.backward()
                opt.step()
                losses.append(float(loss) * float(proxy.count_scale) ** 2)
                bar.set_postfix(rmse=f"{math.sqrt(np.mean(losses[-20:])):.1f}")
            val = self._proxy_val(proxy, self.val_set, self.val_labels, gray=True)
            self.log(f"stage 1 epoch {epoch + 1}: train RMSE {math.sqrt(np.mean(losses)):.1f}, val RMSE {val['rmse']:.1f}, val r {val['pearson_r']:.3f}")
            if val["rmse"] < best or best_state is None:
                best = val["rmse"]
                best_state = {k: v.detach().cpu().clone() for k, v in proxy.state_dict().items()}
            _torch_save_atomic({"format": PROXY_FORMAT, "proxy_config": proxy.config(), "proxy_state": proxy.state_dict(),
                                "optim": opt.state_dict(), "epoch": epoch + 1, "best_val": best, "best_state": best_state,
                                "finished": False, "schedule": _proxy_schedule(cfg)}, pfile)
        if best_state is not None:
            proxy.load_state_dict(best_state)
        held = self._held_fidelity(proxy, None, pdir, "proxy on Gray pairs (held-out)")
        _torch_save_atomic({"format": PROXY_FORMAT, "proxy_config": proxy.config(), "proxy_state": proxy.state_dict(),
                            "epoch": cfg.proxy_epochs, "best_val": best, "finished": True, "fidelity": held,
                            "schedule": _proxy_schedule(cfg)}, pfile)
        return proxy

    def _proxy_val(self, proxy, ps: PairSet, labels: np.ndarray, gray: bool) -> dict:
        proxy.eval()
        preds = []
        for idx in _batches(len(ps), max(2, self.cfg.batch_size), np.random.default_rng(0), shuffle=False):
            g1, g2 = ps.gray_batch(idx, self.device)
            preds.append(_predict_triplets(proxy, g1, g2))
        if not preds:
            return {"rmse": math.nan, "pearson_r": math.nan}
        return fidelity_stats(np.concatenate(preds).ravel(), labels.ravel())

    def _held_fidelity(self, proxy, transform, folder: Path, title: str) -> dict:
        """Proxy vs real counts on the held-out pairs (Gray, or the transform's outputs)."""
        import torch

        ps = self.held_set if len(self.held_set) else self.val_set
        if not len(ps):
            return {}
        proxy.eval()
        if transform is not None:
            transform.eval()
        preds, actual = [], []
        for idx in _batches(len(ps), max(2, self.cfg.batch_size), np.random.default_rng(0), shuffle=False):
            if transform is None:
                g1, g2 = ps.gray_batch(idx, self.device)
            else:
                with torch.no_grad():
                    g1, g2 = transform(*ps.rgb_batch(idx, self.device))
                # The matcher sees 8-bit images; so does the proxy, for a fair comparison.
                g1, g2 = (torch.floor(g.clamp(0, 1) * 255 + 0.5) / 255 for g in (g1, g2))
            preds.append(_predict_triplets(proxy, g1, g2))
            actual.append(self.labeller.submit_outputs(g1, g2).result())
        pred, act, kinds = _fidelity_arrays(np.concatenate(preds), np.concatenate(actual))
        stats = save_fidelity(folder, pred, act, kinds, title)
        self.log(f"proxy fidelity ({title}, {len(ps)} pairs): Pearson r {stats['pearson_r']:.3f}, "
                 f"Spearman rho {stats['spearman_rho']:.3f}, RMSE {stats['rmse']:.1f} -> {folder / 'fidelity.png'}")
        return stats

    # -------------------------------------------------------------- stage 2
    def _make_transform(self):
        from bench import registry

        cls = registry.get("transform", self.cfg.transform)
        if not getattr(cls, "trainable", False):
            raise ValueError(f"transform {self.cfg.transform!r} has nothing to train; trainable ones: "
                             + ", ".join(n for n in registry.names("transform") if getattr(registry.try_get("transform", n)[0], "trainable", False)))
        conf = dict(self.cfg.transform_conf)
        if "image_size" in cls.default_conf and "image_size" not in conf:
            conf["image_size"] = list(self.cfg.encoder_size or self.image_size)
        transform = cls(**conf)
        if hasattr(transform, "warm_start"):  # a resumed run overwrites this with its state
            self.log(f"stage 2: {self.cfg.transform} warm start on luma, MSE {transform.warm_start(self.cfg.seed):.2e}")
        return transform

    def stage2(self, proxy) -> Path:
        import torch
        from tqdm.auto import tqdm

        from matchers.proxy import triplet_batch

        cfg = self.cfg
        folder = self.folder
        latest, best_path = folder / "latest.pt", folder / "best.pt"
        transform = self._make_transform().to(self.device)
        t_opt = torch.optim.Adam(transform.parameters(), lr=cfg.lr * float(getattr(transform, "lr_scale", 1.0)))
        p_opt = torch.optim.Adam(proxy.parameters(), lr=cfg.proxy_lr)
        start_epoch, best, history = 0, -math.inf, []
        if cfg.resume and latest.is_file():
            obj = _load(latest)
            st = obj.get("state", {})
            if st.get("finished"):
                self.log(f"already trained: {best_path}")
                return best_path
            transform.load_state_dict(obj["transform_state"])
            proxy.load_state_dict(obj["proxy_state"])
            t_opt.load_state_dict(st["t_opt"])
            p_opt.load_state_dict(st["p_opt"])
            start_epoch, best, history = st["epoch"], st["best"], st.get("history", [])
            self.log(f"stage 2: resuming {cfg.transform} at epoch {start_epoch + 1} from {latest}")
        gray_val = float(np.mean(self.val_labels[:, 1])) if len(self.val_labels) else math.nan
        lab = torch.from_numpy(self.train_labels).float().to(self.device)
        rng = np.random.default_rng(cfg.seed + 23 + start_epoch)
        for epoch in range(start_epoch, cfg.epochs):
            t0 = time.time()
            batches = _batches(len(self.train_set), cfg.batch_size, rng)
            bar = tqdm(batches, desc=f"{cfg.transform} epoch {epoch + 1}/{cfg.epochs}", leave=False)
            pending = None  # (idx, outputs, label future) of the previous step
            gains, plosses = [], []
            for idx in bar:
                rgb1, rgb2 = self.train_set.rgb_batch(idx, self.device)
                gain, o1, o2 = transform_step(transform, proxy, t_opt, rgb1, rgb2)
                gains.append(gain)
                fut = self.labeller.submit_outputs(o1, o2)
                # The real labels of this step's outputs are counted by the worker pool
                # while the next transform step runs; the proxy update lags one step.
                if pending is not None:
                    plosses.append(self._proxy_step(proxy, p_opt, lab, *pending, triplet_batch))
                pending = (idx, o1, o2, fut)
                bar.set_postfix(pred=f"{np.mean(gains[-10:]):.0f}")
            if pending is not None:
                plosses.append(self._proxy_step(proxy, p_opt, lab, *pending, triplet_batch))
            val = self._transform_val(transform, proxy)
            row = {"epoch": epoch + 1, "train_pred_mean": float(np.mean(gains)) if gains else math.nan,
                   "proxy_rmse": float(math.sqrt(np.mean(plosses))) if plosses else math.nan,
                   "val_cross_inliers": val["actual"], "val_cross_pred": val["pred"], "val_gray_cross_inliers": gray_val,
                   "weights": val.get("weights"), "seconds": time.time() - t0}
            history.append(row)
            self.log(f"stage 2 epoch {epoch + 1}: val cross-pair inliers {val['actual']:.1f} (Gray {gray_val:.1f}), "
                     f"proxy says {val['pred']:.1f}, proxy RMSE {row['proxy_rmse']:.1f}, {row['seconds']:.0f} s"
                     + (f", weights {val['weights']}" if val.get("weights") else ""))
            finished = epoch + 1 == cfg.epochs
            meta = self._meta(epoch + 1, row)
            if val["actual"] > best or not best_path.is_file():
                best = val["actual"]
                save_checkpoint(best_path, transform, {**meta, "best": True}, proxy)
            save_checkpoint(latest, transform, meta, proxy,
                            state={"t_opt": t_opt.state_dict(), "p_opt": p_opt.state_dict(), "epoch": epoch + 1,
                                   "best": best, "history": history, "finished": False})
            atomic_write(folder / "history.json", json.dumps(history, indent=1))
            if finished:
                break
        best_t = load_trained_transform(best_path, str(self.device))
        best_proxy = load_proxy(best_path, str(self.device))
        fid = self._held_fidelity(best_proxy, best_t, folder, f"proxy on {cfg.transform} outputs (held-out)")
        gray_fid_file = self.proxy_dir / "fidelity.json"
        gray_fid = json.loads(gray_fid_file.read_text()) if gray_fid_file.is_file() else {}
        obj = _load(best_path)
        obj["meta"]["fidelity"] = fid
        obj["meta"]["fidelity_gray"] = gray_fid
        _torch_save_atomic(obj, best_path)
        obj = _load(latest)
        obj["state"]["finished"] = True
        _torch_save_atomic(obj, latest)
        return best_path

    def _proxy_step(self, proxy, p_opt, lab, idx, o1, o2, fut, triplet_batch) -> float:
        """One proxy update on Gray pairs plus the transform's outputs, real labels."""
        import torch

        c_out = torch.from_numpy(fut.result()).float().to(self.device)
        g1, g2 = self.train_set.gray_batch(idx, self.device)
        c_gray = lab[torch.as_tensor(idx, device=self.device)]
        a1, a2, ya = triplet_batch(g1, g2, c_gray[:, 0], c_gray[:, 1], c_gray[:, 2])
        b1, b2, yb = triplet_batch(o1, o2, c_out[:, 0], c_out[:, 1], c_out[:, 2])
        proxy.train()
        loss = proxy.loss(torch.cat([a1, b1]), torch.cat([a2, b2]), torch.cat([ya, yb]))
        p_opt.zero_grad()
        loss.backward()
        p_opt.step()
        return float(loss) * float(proxy.count_scale) ** 2

    def _transform_val(self, transform, proxy) -> dict:
        """Mean real (and predicted) cross-pair inliers of the transform on validation."""
        import torch

        ps = self.val_set
        transform.eval()
        proxy.eval()
        actual, pred = [], []
        for idx in _batches(len(ps), max(2, self.cfg.batch_size), np.random.default_rng(0), shuffle=False):
            with torch.no_grad():
                o1, o2 = transform(*ps.rgb_batch(idx, self.device))
                pred.append(proxy(o1, o2).cpu().numpy())
            actual.append(self.labeller.submit_outputs(o1, o2).result()[:, 1])
        out = {"actual": float(np.mean(np.concatenate(actual))) if actual else math.nan,
               "pred": float(np.mean(np.concatenate(pred))) if pred else math.nan}
        if hasattr(transform, "raw_weights"):
            out["weights"] = [round(float(x), 4) for x in transform.weights(1)[0]]
        return out

    def _meta(self, epoch: int, row: dict) -> dict:
        cfg = self.cfg
        return {"config": asdict(cfg), "seed": cfg.seed, "dataset": self.dataset_info, "matcher": cfg.matcher,
                "matcher_conf": cfg.matcher_conf, "transform": cfg.transform, "preset": cfg.preset,
                "epoch": epoch, "metrics": row, "image_size": list(self.image_size),
                "created": time.strftime("%Y-%m-%dT%H:%M:%S")}


def train(cfg: TrainConfig, dataset=None, pairsets: tuple[PairSet, PairSet, PairSet] | None = None,
          dataset_info: dict | None = None, log=print) -> Path:
    """Run (or resume) both stages; returns the path of ``best.pt``."""
    import torch

    cfg = cfg.resolved()
    cfg.matcher_conf = resolve_matcher_conf(cfg.matcher, cfg.matcher_conf, cfg.seed)
    _seed_all(cfg.seed)
    if cfg.device in ("auto", "cpu") and not torch.cuda.is_available():
        # Every core for the network: the label workers' bursts (a few hundred ms of
        # matching per step) overlap the network step and cost less than idling a core
        # through the much longer backward passes (measured: one thread left the other
        # core idle most of stage 2 with ORB labels).
        from bench.executor import default_workers

        torch.set_num_threads(default_workers())
    if pairsets is None:
        ds, tr, va, he = load_pairsets(cfg, dataset)
        dataset_info = {"name": ds.name, "spec": str(getattr(ds, "spec_path", "")), "id": _dataset_id(ds)}
    else:
        tr, va, he = pairsets
        dataset_info = dataset_info or {"name": "in-memory", "id": "in-memory"}
    folder = _transform_dir(cfg, model_dir(cfg, dataset_info["id"]))
    folder.mkdir(parents=True, exist_ok=True)
    log(f"training {cfg.transform} for matcher {cfg.matcher} on {dataset_info['name']} ({cfg.preset} preset): "
        f"{len(tr)} train / {len(va)} val / {len(he)} held-out pairs of {tr.image_size[1]}x{tr.image_size[0]}, "
        f"{cfg.proxy_epochs} proxy + {cfg.epochs} transform epochs, batch {cfg.batch_size}, device {_device(cfg.device)}")
    trainer = Trainer(cfg, tr, va, he, dataset_info, folder, log)
    try:
        t0 = time.time()
        proxy = trainer.stage1()
        log(f"stage 1 done in {time.time() - t0:.0f} s")
        t1 = time.time()
        path = trainer.stage2(proxy)
        log(f"stage 2 done in {time.time() - t1:.0f} s; best checkpoint {path}")
    finally:
        trainer.close()
    return path


# ================================================================ use in runs


def expected_checkpoint(transform_name: str, matcher_name: str, matcher_conf: dict | None, dataset,
                        transform_conf: dict | None = None, *, seed: int = 0, preset: str = "quick") -> Path:
    """Where :func:`train` puts ``best.pt`` for this combination (it may not exist)."""
    cfg = TrainConfig(transform=transform_name, matcher=matcher_name, matcher_conf=matcher_conf or {},
                      transform_conf=transform_conf or {}, preset=preset, seed=seed).resolved()
    cfg.matcher_conf = resolve_matcher_conf(matcher_name, cfg.matcher_conf, seed)
    if isinstance(dataset, str):
        from bench.datasets import load_dataset

        dataset = load_dataset(dataset)
    return _transform_dir(cfg, model_dir(cfg, _dataset_id(dataset))) / "best.pt"


def find_or_train(transform_name: str, matcher_name: str, matcher_conf: dict | None, dataset,
                  transform_conf: dict | None = None, *, weights=None, no_train: bool = False, seed: int = 0,
                  device: str = "auto", preset: str = "quick", log=print) -> Path:
    """The checkpoint ``bench run`` should load for a learned transform.

    ``weights`` wins when given. Otherwise the checkpoint trained for this
    (dataset, matcher, conf, preset, seed) is used when finished; else it is
    trained now (resuming a partial run), unless ``no_train``, which raises.
    """
    if weights:
        p = Path(weights)
        if not p.is_file():
            raise FileNotFoundError(f"--weights {p}: no such file")
        return p
    path = expected_checkpoint(transform_name, matcher_name, matcher_conf, dataset, transform_conf, seed=seed, preset=preset)
    latest = path.parent / "latest.pt"
    if path.is_file() and latest.is_file() and _load(latest).get("state", {}).get("finished"):
        return path
    if no_train:
        raise FileNotFoundError(
            f"no trained {transform_name!r} checkpoint for matcher {matcher_name!r} on this dataset ({path}); "
            f"train one with `python -m bench train --matcher {matcher_name} --transform {transform_name}` "
            "or pass --weights PATH (--no-train forbids training now)")
    minutes = "about 10 minutes on 2 CPU cores" if preset == "quick" else "hours on a CPU (10 paper epochs)"
    log(f"no trained {transform_name} for matcher {matcher_name} yet: training it now ({preset} preset, {minutes}); "
        f"it is saved to {path.parent} and reused next time")
    ds_name = dataset if isinstance(dataset, str) else str(getattr(dataset, "spec_path", None) or dataset.name)
    cfg = TrainConfig(transform=transform_name, matcher=matcher_name, matcher_conf=dict(matcher_conf or {}),
                      transform_conf=dict(transform_conf or {}), dataset=ds_name, preset=preset, seed=seed, device=device)
    return train(cfg, dataset=None if isinstance(dataset, str) else dataset, log=log)


# ================================================================ CLI


def configure_parser(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Options of ``python -m bench train``."""
    parser.add_argument("--matcher", required=True, help="front end whose inlier counts the proxy learns (e.g. orb)")
    parser.add_argument("--matcher-opt", "-M", action="append", default=[], metavar="KEY=VALUE", help="matcher option")
    parser.add_argument("--transform", required=True, help="learned transform: sumlog, sumlog-e, mlp, mlp-e")
    parser.add_argument("--transform-opt", "-T", action="append", default=[], metavar="KEY=VALUE", help="transform option")
    parser.add_argument("--dataset", default="synth", help="dataset name or spec path (default: synth)")
    parser.add_argument("--data-root", default=None, help="root for relative dataset paths")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="quick",
                        help="quick: ~10 min on 2 CPU cores; paper: Adam lr 1e-4, batch 8, 10 epochs, all pairs")
    parser.add_argument("--epochs", type=int, default=None, help="transform epochs (stage 2)")
    parser.add_argument("--proxy-epochs", type=int, default=None, help="proxy pre-training epochs (stage 1)")
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument("--lr", type=float, default=None, help="learning rate of the transform, times its lr_scale (SumLog's three weights: 20), "
                        "and of the proxy unless --proxy-lr")
    parser.add_argument("--proxy-lr", type=float, default=None)
    parser.add_argument("--max-pairs", type=int, default=None, help="subsample training pairs (0 = all)")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=0, help="label worker processes (0 = one per CPU, -1 = in process)")
    parser.add_argument("--out", default=None, help="models folder (default ${BENCH_CACHE:-~/.cache/matchbench}/models)")
    parser.add_argument("--no-resume", action="store_true", help="start over instead of resuming a partial run")
    return parser


def main(args: argparse.Namespace) -> int:
    """Entry of ``python -m bench train``; returns the exit status."""
    lr = args.lr
    cfg = TrainConfig(
        transform=args.transform, matcher=args.matcher,
        matcher_conf=parse_options(args.matcher_opt, "--matcher-opt"),
        transform_conf=parse_options(args.transform_opt, "--transform-opt"),
        dataset=args.dataset, data_root=args.data_root, preset=args.preset, seed=args.seed, device=args.device,
        workers=args.workers, epochs=args.epochs, proxy_epochs=args.proxy_epochs, batch_size=args.batch_size,
        lr=lr, proxy_lr=args.proxy_lr if args.proxy_lr is not None else lr, max_train_pairs=args.max_pairs,
        out=args.out, resume=not args.no_resume,
    )
    path = train(cfg)
    meta = checkpoint_meta(path)
    fid = meta.get("fidelity", {})
    fid_gray = meta.get("fidelity_gray", {})
    print(f"best checkpoint: {path}")
    if fid_gray:
        print(f"proxy fidelity on held-out Gray pairs: Pearson r {fid_gray.get('pearson_r', math.nan):.3f}, "
              f"Spearman rho {fid_gray.get('spearman_rho', math.nan):.3f}, RMSE {fid_gray.get('rmse', math.nan):.1f}")
    if fid:
        print(f"proxy fidelity on held-out {args.transform} outputs: Pearson r {fid.get('pearson_r', math.nan):.3f}, "
              f"Spearman rho {fid.get('spearman_rho', math.nan):.3f}, RMSE {fid.get('rmse', math.nan):.1f}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    p = configure_parser(argparse.ArgumentParser(prog="bench train", description=__doc__.split("\n")[0]))
    raise SystemExit(main(p.parse_args()))
