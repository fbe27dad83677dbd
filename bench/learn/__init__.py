"""Learning matchable transforms: proxy network, labels, training, checkpoints.

One concern per module:

* :mod:`~bench.learn.config`: presets and :class:`TrainConfig`;
* :mod:`~bench.learn.pairsets`: training pairs in memory, and the check that no
  evaluation image is trained on;
* :mod:`~bench.learn.labels`: real-matcher inlier counts, cached and parallel;
* :mod:`~bench.learn.proxy`: the siamese proxy that predicts them (Eq. 3);
* :mod:`~bench.learn.fidelity`: how well it does, overall and per pair kind;
* :mod:`~bench.learn.checkpoint`: checkpoint files; :mod:`~bench.learn.paths`: where;
* :mod:`~bench.learn.trainer`: the two stages (Eq. 3, Eq. 7);
* :mod:`~bench.learn.find`: the checkpoint a run uses (given, found, or trained);
* :mod:`~bench.learn.cli`: ``python -m bench train``.

Importing this package is light; torch loads when training starts.
"""

from __future__ import annotations

from bench.learn.checkpoint import checkpoint_meta, load_proxy, load_trained_transform, save_checkpoint
from bench.learn.config import PRESETS, TrainConfig
from bench.learn.find import expected_checkpoint, find_or_train
from bench.learn.trainer import train

__all__ = [
           "PRESETS",
           "TrainConfig",
           "checkpoint_meta",
           "expected_checkpoint",
           "find_or_train",
           "load_proxy",
           "load_trained_transform",
           "save_checkpoint",
           "train",
]
