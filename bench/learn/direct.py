"""Training through a differentiable front end: a smooth surrogate of its inlier count.

The real count of a front end is ``#{RANSAC inliers among ratio-test matches}``: a
step function of the image. The surrogate keeps its three parts and makes each smooth:

* **matching**: soft mutual nearest neighbours, the dual softmax
  ``P = softmax_rows(S / tau) * softmax_cols(S / tau)`` of descriptor similarities
  ``S = d1 d2^T`` (unit-norm descriptors). ``P_ij`` is near 1 only when ``j`` is ``i``'s
  clear nearest neighbour and the other way round (a mutual, ratio-passing match);
  rows and columns sum to at most 1, so the count cannot exceed ``min(N1, N2)``.
* **detection**: each match is weighted by ``w1_i w2_j`` with ``w = s / (s + s_half)``
  of the detection response ``s``: a keypoint near the detector's noise floor counts
  less, as it would be the first to disappear from the real front end. A response grows
  with the image's contrast, so this weight also rewards a plain gain;
  ``score_relative=true`` divides each image's responses by their mean first.
* **verification**: instead of a RANSAC estimate, the ground-truth geometry scores
  each candidate with ``exp(-e_ij^2 / (2 sigma^2))``, ``e_ij`` the Sampson distance of
  ``(x1_i, x2_j)`` to the true fundamental matrix (pixels), or the transfer error under
  the true homography when the two views share their centre (a self pair, an identity
  ground truth).

``count = sum_ij P_ij w1_i w2_j g_ij``. Keypoint positions come from a non-maximum
suppression and carry no gradient; descriptors and responses do, and through them
the transform's parameters. Datasets with exact poses and intrinsics (the synthetic
routes) or homographies give the geometry; others cannot be trained this way.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.checkpoints import load_checkpoint
from bench.config import ConfigError
from bench.geometry import Geometry, geometry_from_poses
from bench.learn.checkpoint import same_start, save_checkpoint, start_fingerprint
from bench.learn.config import TrainConfig, scheduled
from bench.learn.loop import TrainingJob, TransformTrainer, batches, check_finite_loss
from bench.learn.objectives.direct import SURROGATE_CONF, Direct
from bench.matching import DifferentiableMatcher
from bench.plugins import build_matcher, differentiable_matcher_class

if TYPE_CHECKING:
    import torch

    from bench.datasets import Dataset, Pair
    from bench.learn.loop import Optimizers
    from bench.learn.pairsets import PairSet
    from bench.matching import DifferentiableFeatures, Matcher
    from bench.transform_base import LearnedTransform, Transform

    #: one image's features per item of a batch (:meth:`DifferentiableMatcher.features`)
    Features = Sequence[DifferentiableFeatures]


def pairwise_errors(xy1: torch.Tensor, xy2: torch.Tensor, geometry: Geometry) -> torch.Tensor:
    """``(N1, N2)`` pixel errors of every candidate match ``(xy1_i, xy2_j)``.

    Args:
        xy1: ``(N1, 2)``, xy2: ``(N2, 2)`` pixel coordinates (tensors).
        geometry: Sampson distance for a fundamental matrix, transfer error ``|H x1 - x2|``
            for a homography.
    """
    import torch

    M = torch.as_tensor(geometry.matrix, dtype=xy1.dtype, device=xy1.device)
    h1 = torch.cat([xy1, torch.ones_like(xy1[:, :1])], 1)  # (N1, 3)
    h2 = torch.cat([xy2, torch.ones_like(xy2[:, :1])], 1)  # (N2, 3)
    if geometry.kind == "homography":
        p = h1 @ M.T
        p = p[:, :2] / p[:, 2:3].clamp_min(1e-12)
        return torch.cdist(p, xy2)
    Fx1 = h1 @ M.T  # (N1, 3): epipolar lines in image 2
    Ftx2 = h2 @ M  # (N2, 3): epipolar lines in image 1
    algebraic = Fx1 @ h2.T  # (N1, N2): x2^T F x1
    denom = (Fx1[:, 0:1] ** 2 + Fx1[:, 1:2] ** 2) + (Ftx2[:, 0] ** 2 + Ftx2[:, 1] ** 2)[None, :]
    return algebraic.abs() / denom.clamp_min(1e-12).sqrt()


def soft_inlier_count(xy1: torch.Tensor, scores1: torch.Tensor, desc1: torch.Tensor, xy2: torch.Tensor,
                      scores2: torch.Tensor, desc2: torch.Tensor, geometry: Geometry,
                      conf: dict[str, Any] | None = None) -> torch.Tensor:
    """Smooth surrogate of a front end's inlier count for one pair (see the module docstring).

    Args:
        xy1, xy2: ``(N1, 2)``, ``(N2, 2)`` keypoint pixels (no gradient needed).
        scores1, scores2: ``(N1,)``, ``(N2,)`` detection responses (>= 0).
        desc1, desc2: ``(N1, D)``, ``(N2, D)`` descriptors (normalised here).
        geometry: the pair's ground truth.
        conf: :data:`SURROGATE_CONF` overrides.

    Returns:
        A 0-d tensor in ``[0, min(N1, N2)]``; 0 (still part of the graph) when either
        image has no keypoint.
    """
    import torch
    import torch.nn.functional as F

    c = {**SURROGATE_CONF, **(conf or {})}
    if len(xy1) == 0 or len(xy2) == 0:
        return (desc1.sum() + desc2.sum() + scores1.sum() + scores2.sum()) * 0.0
    sim = F.normalize(desc1, dim=1) @ F.normalize(desc2, dim=1).T
    logits = sim / float(c["temperature"])
    P = torch.softmax(logits, dim=1) * torch.softmax(logits, dim=0)
    w1, w2 = (detection_weights(s, float(c["score_half"]), bool(c["score_relative"])) for s in (scores1, scores2))
    err = pairwise_errors(xy1.detach().to(sim.dtype), xy2.detach().to(sim.dtype), geometry)
    g = torch.exp(-0.5 * (err / float(c["sigma_px"])) ** 2)
    return (P * g * w1[:, None] * w2[None, :]).sum()


def detection_weights(scores: torch.Tensor, score_half: float, relative: bool = False) -> torch.Tensor:
    """``(N,)`` weights ``s / (s + s_half)`` in [0, 1) of one image's detection responses.

    Args:
        scores: ``(N,)`` responses (their sign is ignored).
        score_half: the response at which a keypoint counts half; with ``relative``, a
            fraction of the image's mean response, which the weights are then
            differentiated through too, so scaling every response (a global contrast
            gain of the transform) leaves them unchanged.
    """
    s = scores.abs()
    if relative:
        s = s / s.mean().clamp_min(1e-12)
    return s / (s + score_half)


def soft_counts(matcher: Matcher, gray1: torch.Tensor, gray2: torch.Tensor, geometries: Sequence[Geometry],
                conf: dict[str, Any] | None = None) -> torch.Tensor:
    """``(B,)`` surrogate counts of a differentiable ``matcher`` on gray batches.

    Args:
        matcher: a :class:`~bench.matching.DifferentiableMatcher`: ``features(gray (B, 1,
            H, W))`` returns one object per image with ``xy``, ``scores`` and
            ``descriptors`` tensors; gradients flow from the counts to ``gray1``, ``gray2``.
        gray1, gray2: ``(B, 1, H, W)`` in [0, 1].
        geometries: one :class:`Geometry` per pair (image 1 -> image 2).
    """
    import torch

    if not isinstance(matcher, DifferentiableMatcher):
        raise ConfigError(f"matcher {matcher.name!r} has no differentiable features(); "
                          "--objective direct needs a differentiable front end (bench list shows which)")
    feats = matcher.features(torch.cat([gray1, gray2]))
    n = gray1.shape[0]
    return feature_soft_counts(feats[:n], feats[n:], geometries, conf)


def feature_soft_counts(feats1: Features, feats2: Features, geometries: Sequence[Geometry],
                        conf: dict[str, Any] | None = None) -> torch.Tensor:
    """``(B,)`` :func:`soft_inlier_count` of already extracted features, pair by pair."""
    import torch

    return torch.stack([
        soft_inlier_count(f1.xy, f1.scores, f1.descriptors, f2.xy, f2.scores, f2.descriptors, geo, conf)
        for f1, f2, geo in zip(feats1, feats2, geometries)
    ])


# ----------------------------------------------------------------------------- ground truth of pairs


def direct_step(transform: Transform, optimizer: torch.optim.Optimizer, front_end: Matcher,
                rgb: tuple[torch.Tensor, torch.Tensor], geometries: Sequence[Geometry],
                conf: dict[str, Any] | None = None, chunk: int | None = None) -> torch.Tensor:
    """One step of the direct objective: the transform's outputs of the ``(rgb1, rgb2)``
    batch (each ``(B, 3, H, W)``) through ``front_end``'s soft inlier count, whose batch
    mean the optimizer raises. Returns the ``(B,)`` soft counts, detached.

    ``chunk`` (< B) bounds memory: the transform runs on the whole batch (its BatchNorm
    sees the same statistics), the front end's counts and their backward pass to the
    outputs run ``chunk`` pairs at a time, and the outputs' summed gradient then goes back
    through the transform once. The front end's activations, which take the memory (about
    2 GiB per pair through kornia-sift at 192x640), are held for one chunk at a time. The
    gradient is the same, summed in another order."""
    import torch

    from bench.processes import release_freed_memory

    transform.train()
    o1, o2 = transform(*rgb)
    batch = o1.shape[0]
    optimizer.zero_grad()
    if chunk is None or chunk >= batch:
        counts = soft_counts(front_end, o1, o2, geometries, conf)
        (-counts.mean()).backward()  # Adam's steps do not depend on the loss scale
    else:
        d1, d2 = o1.detach().requires_grad_(), o2.detach().requires_grad_()
        parts = []
        for start in range(0, batch, chunk):
            part = soft_counts(front_end, d1[start:start + chunk], d2[start:start + chunk],
                               geometries[start:start + chunk], conf)
            (-part.sum() / batch).backward()  # into d1.grad, d2.grad; this chunk's graph is freed
            parts.append(part.detach())
            del part
            release_freed_memory()
        torch.autograd.backward([o1, o2], [d1.grad, d2.grad])
        counts = torch.cat(parts)
    optimizer.step()
    return counts.detach()


#: What one measured pair's memory is scaled by for the others (their keypoints differ).
PAIR_MEMORY_MARGIN = 1.15


def pairs_within(limit: float, before: float, per_pair: float, batch: int) -> int:
    """How many of a step's ``batch`` pairs one backward pass may take so that the
    process stays under ``limit`` bytes, holding ``before`` plus ``per_pair`` for each:
    ``batch`` when all fit, 0 when not even one does."""
    if before + batch * per_pair <= limit:
        return batch
    if per_pair <= 0:
        return 0
    return max(0, min(batch, int((limit - before) // per_pair)))


def pair_geometry(ds: Dataset, pair: Pair, used_hw: tuple[int, int]) -> Geometry:
    """Ground truth of a :class:`~bench.datasets.Pair` in the pixels of images resized to ``used_hw``.

    Routes datasets: from the two frames' camera poses and intrinsics
    (:meth:`~bench.datasets.RoutesDataset.pose_ground_truth`). Pairs datasets: an
    ``identity`` or ``homography`` ground truth. Anything else is refused, naming what the
    dataset lacks.
    """
    from bench.datasets import RoutesDataset
    from bench.geometry import scaled_intrinsics
    from bench.metrics import read_homography, scaled_homography

    gt = pair.gt or {}
    if pair.map_condition and gt.get("type") != "pose":
        assert isinstance(ds, RoutesDataset), ds  # only a routes dataset's pairs name their two conditions
        gt = ds.pose_ground_truth(pair) or {}
    if gt.get("type") == "pose":
        K1 = scaled_intrinsics(np.array(gt["K1"]), tuple(gt["size1"]), used_hw)
        K2 = scaled_intrinsics(np.array(gt["K2"]), tuple(gt["size2"]), used_hw)
        return geometry_from_poses(np.array(gt["T_wc1"]), np.array(gt["T_wc2"]), K1, K2)
    if gt.get("type") == "identity":
        return Geometry.identity()
    if gt.get("type") == "homography":
        from bench.images import read_rgb

        # ground truth is in native pixels; the images are used at used_hw
        n1, n2 = read_rgb(pair.image1).shape[:2], read_rgb(pair.image2).shape[:2]
        return Geometry("homography", scaled_homography(read_homography(Path(gt["file"])), n1, used_hw, n2, used_hw))
    raise ConfigError(
        f"dataset {ds.name!r}, pair {pair.pair_id}: no ground-truth geometry for the direct objective "
        "(needs camera poses and intrinsics of a routes dataset, or an identity/homography gt); "
        "train with --objective proxy instead")


# ----------------------------------------------------------------------------- training (bench train --objective direct)


class _Geometries:
    """Ground truth of a pair set's pairs, and of its self pairs (identity)."""

    def __init__(self, ds: Dataset, ps: PairSet) -> None:
        if len(ps) and len(ps.pairs) != len(ps):
            raise ConfigError("--objective direct needs the dataset pairs behind a pair set (PairSet.pairs)")
        self.pairs = [pair_geometry(ds, p, ps.image_size) for p in ps.pairs]

    def __getitem__(self, idx: Sequence[int] | np.ndarray) -> list[Geometry]:
        return [self.pairs[i] for i in idx]


def _few(values: Sequence[float]) -> str:
    """The first weights of a :func:`start_fingerprint`, for a message."""
    return ", ".join(f"{v:.4g}" for v in values[:3]) + ", ..."


class DirectTrainer(TransformTrainer):
    """Trains a learned transform by gradient ascent on :func:`soft_counts` of a
    differentiable front end, with no proxy and no label pool. The loop is the proxy
    objective's (:meth:`TransformTrainer.fit`); the best epoch is chosen on real
    validation inliers.

    Without a teacher the front end is ``cfg.matcher`` itself and its real counts come
    from its own ``verify``. With ``cfg.teacher`` (the teacher route) the surrogate is the
    teacher's, while every real count, the best-epoch choice and the fidelity are the
    *target* ``cfg.matcher``'s, run on the 8-bit outputs as an evaluation would: so the
    reported fidelity says how well the teacher's surrogate ranks the target's inliers.
    """

    stage = "direct"

    def __init__(self, cfg: TrainConfig, ds: Dataset, train: PairSet, val: PairSet, heldout: PairSet,
                 dataset_info: dict[str, Any], folder: Path, log: Callable[[str], object] = print,
                 trajectory: Path | None = None) -> None:
        super().__init__(cfg, train, val, heldout, dataset_info, folder, log)
        #: ``epoch-<k>.pt`` of a teacher's trajectory, shared by every target (bench.learn.paths.trajectory_dir)
        self.trajectory = Path(trajectory) if trajectory is not None else None
        teacher = cfg.teacher or cfg.matcher
        differentiable_matcher_class(teacher)
        self.front_end: DifferentiableMatcher = build_matcher(  # type: ignore[assignment]  # checked just above
            teacher, cfg.seed, cfg.teacher_conf if cfg.teacher else cfg.matcher_conf, device=str(self.device))
        self.target = build_matcher(cfg.matcher, cfg.seed, cfg.matcher_conf) if cfg.teacher else None
        self.surrogate_of = f"{teacher} surrogate" + (f", {cfg.matcher} inliers" if cfg.teacher else "")
        #: pairs per backward pass of a step (None: the whole batch), from :meth:`plan_memory`
        self.chunk: int | None = None
        #: seconds of one training pair's counts and backward pass, measured by :meth:`plan_memory`
        self.pair_step_seconds: float | None = None
        #: :func:`start_fingerprint` of the transform this run starts from (set by :meth:`run`)
        self.start: list[float] | None = None
        self.geo = {name: _Geometries(ds, ps) for name, ps in (("train", train), ("val", val), ("held", heldout))}

    # -- real counts and surrogate counts ----------------------------------------------------

    def _features(self, g1: torch.Tensor, g2: torch.Tensor) -> tuple[Features, Features]:
        """Features of 8-bit-valued gray batches ``(B, 1, H, W)`` x 2, no gradient: the
        front end's own (``match`` on the uint8 images extracts the same)."""
        import torch

        with torch.no_grad():
            feats = self.front_end.features(torch.cat([g1, g2]))
        return feats[: len(g1)], feats[len(g1):]

    def _real(self, f1: Features, f2: Features, g1: torch.Tensor, g2: torch.Tensor) -> np.ndarray:
        """``(B,)`` real inlier counts of the gray batches ``g1``, ``g2`` (8-bit valued,
        ``(B, 1, H, W)``) whose features are ``f1``, ``f2``: the target matcher's on the
        uint8 images when there is a teacher, else the front end's verification."""
        if self.target is not None:
            from bench.transform_base import to_uint8

            return np.array([self.target.match(a, b).num_inliers for a, b in zip(to_uint8(g1), to_uint8(g2))])
        return np.array([self.front_end.verify(a, b).num_inliers for a, b in zip(f1, f2)])

    def _counts(self, f1: Features, f2: Features, g1: torch.Tensor, g2: torch.Tensor,
                geometries: Sequence[Geometry]) -> tuple[np.ndarray, np.ndarray]:
        """``(B,)`` real inlier counts (:meth:`_real`) and ``(B,)`` surrogate counts."""
        import torch

        real = self._real(f1, f2, g1, g2)
        with torch.no_grad():
            soft = feature_soft_counts(f1, f2, geometries, self.cfg.surrogate_conf).cpu().numpy()
        return real, soft

    def _val_counts(self, idx: np.ndarray, g1: torch.Tensor, g2: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`validate`'s count: real and surrogate counts of validation pairs ``idx``
        (the surrogate scored on the 8-bit outputs the front end sees)."""
        return self._counts(*self._features(g1, g2), g1, g2, self.geo["val"][idx])

    def validation_counts(self, transform: Transform | None) -> dict[str, float]:
        """Mean real and surrogate cross-pair counts on the validation pairs
        (``transform`` ``None``: Gray), as each epoch and the start are chosen by."""
        return self.validate(transform, self._val_counts)

    def fidelity(self, transform: Transform | None, stem: str, title: str) -> dict[str, Any]:
        """Surrogate vs real counts on held-out (I1, I1), (I1, I2), (I2, I2) triplets:
        ``<stem>.json`` and ``<stem>.png`` in the run folder, like the proxy's."""
        from bench.learn.fidelity import describe, save_fidelity, triplet_kinds

        ps, geo = (self.held_set, self.geo["held"]) if len(self.held_set) else (self.val_set, self.geo["val"])
        pred, actual = [], []
        for idx in self.chunks(len(ps)):
            g1, g2 = self.outputs(transform, ps, idx)
            f1, f2 = self._features(g1, g2)
            same = [Geometry.identity()] * len(idx)
            cols = [self._counts(f1, f1, g1, g1, same), self._counts(f1, f2, g1, g2, geo[idx]),
                    self._counts(f2, f2, g2, g2, same)]
            actual.append(np.stack([c[0] for c in cols], 1))
            pred.append(np.stack([c[1] for c in cols], 1))
        stats = save_fidelity(self.folder, np.concatenate(pred), np.concatenate(actual).astype(float),
                              triplet_kinds(ps.cross), title, stem=stem)
        self.log(f"surrogate fidelity ({title}, {len(ps)} pairs): {describe(stats)} -> {self.folder / (stem + '.png')}")
        return stats

    def surrogate_grid(self, grid: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Surrogate fidelity on the *validation* pairs' Gray triplets for each surrogate
        conf in ``grid`` (over this run's ``surrogate_conf``); features and real counts
        are computed once. Tuning here never looks at the held-out (test) pairs."""
        import torch

        from bench.learn.fidelity import fidelity_report, triplet_kinds

        ps, geo = self.val_set, self.geo["val"]
        feats, real = [], []
        for idx in self.chunks(len(ps)):
            g1, g2 = self.outputs(None, ps, idx)
            f1, f2 = self._features(g1, g2)
            same = [Geometry.identity()] * len(idx)
            feats.append((f1, f2, same, geo[idx]))
            real.append(np.stack([self._real(f1, f1, g1, g1), self._real(f1, f2, g1, g2), self._real(f2, f2, g2, g2)], 1))
        actual = np.concatenate(real).astype(float)
        kinds = triplet_kinds(ps.cross)
        rows = []
        for options in grid:
            conf = {**self.cfg.surrogate_conf, **options}
            pred = []
            for f1, f2, same, g in feats:
                with torch.no_grad():
                    cols = [feature_soft_counts(a, b, gs, conf).cpu().numpy()
                            for a, b, gs in ((f1, f1, same), (f1, f2, g), (f2, f2, same))]
                pred.append(np.stack(cols, 1))
            rows.append({"options": options, "fidelity": fidelity_report(np.concatenate(pred), actual, kinds)})
        return rows

    # -- the training loop -----------------------------------------------------------------

    def run(self) -> Path:
        """Train (or resume); returns the path of ``best.pt``."""
        import torch

        transform = self.make_transform().to(self.device)
        #: where this run starts, before a resume loads its own state: a teacher's shared
        #: epochs are reused only when they were trained from the same start
        self.start = start_fingerprint(transform)
        opt = torch.optim.Adam(transform.param_groups(scheduled(self.cfg.lr, "lr")))
        return self.fit(transform, {"t_opt": opt})

    def begin(self, transform: LearnedTransform, start_epoch: int, history: list[dict[str, Any]], best: float) -> float:
        epochs = range(start_epoch, scheduled(self.cfg.epochs, "epochs"))
        if any(self._epoch_reused(e) for e in epochs):
            self.check_trajectory_start()
        trained = [e for e in epochs if not self._epoch_reused(e)]
        if trained:
            self.chunk = self.plan_memory(transform)
            if self.pair_step_seconds is not None:
                from bench.executor import duration

                steps = self.pair_step_seconds * len(self.train_set) * len(trained)
                self.log(f"time: about {duration(steps)} of training steps ({len(trained)} epoch(s) of "
                         f"{len(self.train_set)} pairs, from one pair's step measured now: "
                         f"{self.pair_step_seconds:.2f} s); each epoch's validation comes on top")
        self.gray = self.validation_counts(None)
        self.log(f"direct: Gray on validation: real cross-pair inliers {self.gray['actual']:.1f} ({self.cfg.matcher}), "
                 f"surrogate {self.gray['pred']:.1f} ({self.surrogate_of})")
        if start_epoch:
            return best
        row = self.validation_row(transform, 0, self._val_counts, "val_cross_soft")
        self.log(f"direct start: val cross-pair inliers {row['val_cross_inliers']:.1f} "
                 f"(cross-condition {row['val_cross_condition_inliers']:.1f}), surrogate {row['val_cross_soft']:.1f}")
        return self.start_candidate(transform, row, history)

    def check_trajectory_start(self) -> None:
        """Refuse a teacher's trajectory trained from another start than this run's.

        Its epochs are keyed by the recipe, not by the code or the random stream that made
        the start: a trajectory first trained where something had moved torch's generator
        (by earlier code) starts elsewhere than this run, and reusing it would
        give weights this recipe does not train. A trajectory written before starts were
        recorded is reused as before, with a note."""
        assert self.trajectory is not None
        first = self.trajectory / "epoch-1.pt"
        if self.start is None or not first.is_file():
            return
        recorded = load_checkpoint(first)["meta"].get("start")
        if recorded is None:
            self.log(f"direct: {self.trajectory} records no start (trained before starts were recorded); "
                     "reused unchecked")
            return
        if not same_start(recorded, self.start):
            raise ConfigError(
                f"{self.trajectory}: this teacher's trajectory was trained from another start than this run's (its "
                f"first weights {_few(recorded)}, this run's {_few(self.start)}): other code or another seed made "
                "it. Train it anew with --no-resume, or remove the folder (the targets already trained from it keep "
                "their best.pt)")

    def _epoch_reused(self, epoch: int) -> bool:
        """Whether epoch ``epoch`` (0-based) takes a teacher's shared weights instead of steps."""
        shared = self.trajectory / f"epoch-{epoch + 1}.pt" if self.trajectory is not None else None
        return shared is not None and self.cfg.resume and shared.is_file()

    def plan_memory(self, transform: LearnedTransform) -> int | None:
        """Pairs per backward pass that keep a step under the memory limit: None (the
        whole batch) when the batch fits. Measured before training: this process's peak
        resident memory over the front end's counts and backward pass on one training
        pair, which grow in proportion to the pairs (measured through kornia-sift: 2.01 GiB
        per pair at batches of 1 and 2, 1.87 at 4). Said in the log either way; a limit
        that one pair exceeds is refused with the figures. CPU memory only: on a GPU the
        batch runs whole."""
        import torch

        from bench.config import ConfigError
        from bench.executor import available_memory
        from bench.processes import peak_resident_bytes, release_freed_memory, reset_peak_resident, resident_bytes

        cfg, batch = self.cfg, scheduled(self.cfg.batch_size, "batch_size")
        if self.device.type != "cpu":
            return None
        before = resident_bytes()
        if before is None or not reset_peak_resident():
            self.log("memory: not measured here (it needs Linux's /proc); each step runs its whole batch")
            return None
        rng_state, was_training = torch.random.get_rng_state(), transform.training
        transform.eval()  # one pair: BatchNorm's batch statistics need two
        idx = np.arange(1)
        started = time.perf_counter()
        o1, o2 = transform(*self.train_set.rgb_batch(idx, self.device))
        soft_counts(self.front_end, o1, o2, self.geo["train"][idx], cfg.surrogate_conf).sum().backward()
        self.pair_step_seconds = time.perf_counter() - started
        del o1, o2
        transform.zero_grad(set_to_none=True)
        for p in getattr(self.front_end, "module", torch.nn.Module()).parameters():
            p.grad = None
        torch.random.set_rng_state(rng_state)
        transform.train(was_training)
        # pairs differ by their keypoints: 1.82-2.07 GiB over 8 synth-tiny pairs through kornia-sift
        per_pair = PAIR_MEMORY_MARGIN * max(0, (peak_resident_bytes() or before) - before)
        release_freed_memory()
        if cfg.memory_limit is not None:
            limit, source = cfg.memory_limit * 2**30, "--memory-limit"
        else:
            free = available_memory()
            if free is None:
                return None
            limit, source = before + free - 2**30, "the memory available at the start, less 1 GiB"
        need = before + batch * per_pair
        chunk = pairs_within(limit, before, per_pair, batch)

        def gib(b: float) -> str:
            return f"{b / 2**30:.1f} GiB"

        measured = (f"{gib(per_pair)} per pair through {cfg.teacher or cfg.matcher}, measured on one plus "
                    f"{PAIR_MEMORY_MARGIN - 1:.0%}; {gib(before)} before")
        if chunk == batch:
            self.log(f"memory: about {gib(need)} at the peak of a step of {batch} pairs ({measured}), within "
                     f"{gib(limit)} ({source})")
            return None
        if chunk < 1:
            raise ConfigError(
                f"--objective direct through {cfg.teacher or cfg.matcher}: one training pair needs about "
                f"{gib(before + per_pair)} ({measured}), over the limit of {gib(limit)} ({source}). Free memory, "
                "raise --memory-limit, or train through a lighter front end (--teacher kornia-dense-sift)")
        self.log(f"memory: a step of {batch} pairs would need about {gib(need)} ({measured}), over {gib(limit)} "
                 f"({source}): each step's backward pass runs {chunk} pair(s) at a time instead (about "
                 f"{gib(before + chunk * per_pair)}); the gradient is the same, summed in another order")
        return chunk

    def train_epoch(self, transform: LearnedTransform, optimizers: Optimizers, rng: np.random.Generator,
                    epoch: int) -> dict[str, Any]:
        import math

        from tqdm.auto import tqdm

        cfg, opt = self.cfg, optimizers["t_opt"]
        # drawn even when reused: later epochs see the same rng
        order = batches(len(self.train_set), scheduled(cfg.batch_size, "batch_size"), rng)
        shared = self.trajectory / f"epoch-{epoch + 1}.pt" if self.trajectory is not None else None
        reused = self._epoch_reused(epoch)
        if reused:
            assert shared is not None  # reused: a file of the trajectory
            obj = load_checkpoint(shared)
            transform.load_state_dict(obj["transform_state"])
            opt.load_state_dict(obj["state"]["t_opt"])
            self.log(f"direct epoch {epoch + 1}: the teacher's weights reused from {shared} (trained for "
                     f"{obj['meta'].get('trained_for', '?')}; the weights through a teacher do not depend on the target)")
            train_soft = float(obj["state"]["train_soft_mean"])
        else:
            gains: list[float] = []
            bar = tqdm(order, desc=f"{cfg.transform} direct epoch {epoch + 1}/{cfg.epochs}", leave=False)
            for idx in bar:
                gains.append(float(self.step(transform, opt, idx).mean()))
                check_finite_loss(gains[-1], cfg, "the surrogate's soft inlier count", epoch)
                bar.set_postfix(soft=f"{np.mean(gains[-10:]):.0f}")
            train_soft = float(np.mean(gains)) if gains else math.nan
            if shared is not None:
                self._check_finite(transform, None, epoch)  # a diverged epoch is no teacher's trajectory
                save_checkpoint(shared, transform, {"epoch": epoch + 1, "trained_for": cfg.matcher, "git": self.git,
                                                    "start": self.start, **self.checkpoint_meta()},
                                state={"t_opt": opt.state_dict(), "train_soft_mean": train_soft})
        row: dict[str, Any] = {**self.validation_row(transform, epoch + 1, self._val_counts, "val_cross_soft"),
               "train_soft_mean": train_soft}
        if shared is not None:
            row["teacher_weights"] = "reused" if reused else "trained"
        return row

    def step(self, transform: LearnedTransform, opt: torch.optim.Optimizer, idx: np.ndarray) -> torch.Tensor:
        """One step of gradient ascent on the training pairs ``idx``: the surrogate counts
        ``(B,)`` before the step (:func:`direct_step`)."""
        return direct_step(transform, opt, self.front_end, self.train_set.rgb_batch(idx, self.device),
                           self.geo["train"][idx], self.cfg.surrogate_conf, self.chunk)

    def epoch_message(self, row: dict[str, Any]) -> str:
        stage = f", local contrast {row['local_contrast']}" if row.get("local_contrast") else ""
        return (f"epoch {row['epoch']}: val cross-pair inliers {row['val_cross_inliers']:.1f} "
                f"(Gray {row['val_gray_cross_inliers']:.1f}; cross-condition {row['val_cross_condition_inliers']:.1f}), "
                f"surrogate {row['val_cross_soft']:.1f}{stage}")

    def checkpoint_meta(self) -> dict[str, Any]:
        return {"objective": "direct", "surrogate_conf": dict(self.cfg.surrogate_conf),
                "teacher": self.cfg.teacher, "teacher_conf": dict(self.cfg.teacher_conf),
                **({"step_chunk": self.chunk} if self.chunk else {})}

    def final_fidelity(self, best_path: Path) -> tuple[dict[str, Any], dict[str, Any]]:
        from bench.checkpoints import load_trained_transform

        cfg = self.cfg
        best_t = load_trained_transform(best_path, str(self.device))
        fid_gray = self.fidelity(None, "fidelity_gray", f"direct ({self.surrogate_of}) on Gray pairs (held-out)")
        fid = self.fidelity(best_t, "fidelity", f"direct ({self.surrogate_of}) on {cfg.transform} outputs (held-out)")
        return fid, fid_gray


def tune_surrogate(cfg: TrainConfig, grid: list[dict[str, Any]], dataset: Dataset | None = None,
                   log: Callable[[str], object] = print) -> list[dict[str, Any]]:
    """:meth:`DirectTrainer.surrogate_grid` for ``cfg`` (its dataset's validation pairs);
    ``bench train --objective direct --surrogate-grid KEY=V1,V2,...``."""
    from bench.learn.pairsets import load_pairsets
    from bench.learn.paths import resolved_training_config

    if cfg.objective != Direct.name:
        raise ConfigError("--surrogate-grid tunes the direct objective's surrogate: add --objective direct")
    differentiable_matcher_class(cfg.teacher or cfg.matcher)
    cfg = resolved_training_config(cfg)
    ds, tr, va, he = load_pairsets(cfg, dataset)
    trainer = DirectTrainer(cfg, ds, tr, va, he, {"name": ds.name, "id": "tuning"}, Path("."), log)
    try:
        return trainer.surrogate_grid(grid)
    finally:
        trainer.close()


def train_direct(cfg: TrainConfig, job: TrainingJob) -> Path:
    """The direct objective's trainer (:class:`bench.learn.objectives.direct.Direct`): run
    (or resume) direct training; returns the path of ``best.pt``. ``job.trajectory``: the
    teacher's shared epoch weights (:func:`bench.learn.paths.trajectory_dir`)."""
    import time

    if job.dataset is None:
        raise ConfigError("--objective direct needs a dataset with ground-truth geometry, not in-memory pair sets")
    tr, va, he, log = job.train, job.val, job.heldout, job.log
    t0 = time.time()
    trainer = DirectTrainer(cfg, job.dataset, tr, va, he, job.dataset_info, job.folder, log, job.trajectory)
    try:
        path = trainer.run()
    finally:
        trainer.close()
    log(f"direct training done in {time.time() - t0:.0f} s; best checkpoint {path}")
    return path
