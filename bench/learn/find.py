"""Which checkpoint a run of a learned transform uses: given, found, or trained now."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bench.checkpoints import checkpoint_transform, is_finished, shipped_checkpoint
from bench.config import ConfigError
from bench.learn import runner
from bench.learn.config import TrainConfig
from bench.learn.pairsets import assert_disjoint, training_split_pairs
from bench.learn.paths import best_checkpoint, dataset_id
from bench.learn.recipes import Recipe, default_recipe, train_command, train_config

if TYPE_CHECKING:
    from bench.datasets import Dataset
    from bench.executor import Executor

#: Where progress lines go (``print``, a test's ``list.append``).
Log = Callable[[str], object]

#: Where a transform evaluated on a dataset without a ``train`` split is trained.
DEFAULT_TRAIN_DATASET = "synth"


def _dataset(ds_or_name: str | Path | Dataset, data_root: str | os.PathLike[str] | None = None) -> Dataset:
    if isinstance(ds_or_name, (str, Path)):
        from bench.datasets import load_dataset

        return load_dataset(ds_or_name, data_root=data_root)
    return ds_or_name


def training_dataset(eval_dataset: str | Path | Dataset,
                     train_dataset: str | Path | Dataset | None = None, eval_split: str = "test",
                     log: Log = print) -> tuple[Dataset, str, str]:
    """``(dataset, train split, test split)`` to train on for an evaluation of
    ``eval_dataset``'s ``eval_split``: ``train_dataset`` when given (its ``train``
    split), else the evaluation dataset when it has a training split for ``eval_split``
    (``train``, or ``train-<w>`` for ``test-<w>``), else :data:`DEFAULT_TRAIN_DATASET`."""
    if train_dataset is not None:
        return _dataset(train_dataset), "train", "test"
    ds = _dataset(eval_dataset)
    split = ds.train_split(eval_split)
    if split is not None:
        return ds, split, eval_split
    log(f"dataset {ds.name!r} has no training split for {eval_split!r}: its learned transforms are trained on "
        f"{DEFAULT_TRAIN_DATASET!r} (choose another with --train-dataset)")
    return _dataset(DEFAULT_TRAIN_DATASET), "train", "test"


def training_config(transform_name: str, matcher_name: str, matcher_conf: dict[str, Any] | None,
                    train_ds: Dataset, transform_conf: dict[str, Any] | None = None, *, recipe: Recipe | None = None,
                    seed: int = 0, device: str = "auto", train_split: str = "train",
                    test_split: str = "test") -> TrainConfig:
    """What a run of ``transform_name`` for ``matcher_name`` trains on ``train_ds``:
    ``recipe``, else the default recipe of the pair (:func:`bench.learn.recipes.default_recipe`),
    with ``transform_conf`` (the run's ``--transform-opt``) over its transform options."""
    recipe = recipe or default_recipe(transform_name, matcher_name)
    if recipe.name != transform_name:
        raise ConfigError(f"recipe of {recipe.name!r} given to train {transform_name!r}")
    return train_config(recipe, matcher_name, train_ds, train_split, test_split, None, matcher_conf=matcher_conf,
                        transform_conf=transform_conf, seed=seed, device=device)


def expected_checkpoint(transform_name: str, matcher_name: str, matcher_conf: dict[str, Any] | None,
                        dataset: str | Path | Dataset, transform_conf: dict[str, Any] | None = None, *,
                        recipe: Recipe | None = None, seed: int = 0, train_split: str = "train") -> Path:
    """Where :func:`~bench.learn.runner.train` puts ``best.pt`` for this combination
    (``dataset``: the training dataset; the file may not exist)."""
    train_ds = _dataset(dataset)
    cfg = training_config(transform_name, matcher_name, matcher_conf, train_ds, transform_conf, recipe=recipe,
                          seed=seed, train_split=train_split)
    return best_checkpoint(cfg, dataset_id(train_ds))


def find_or_train(transform_name: str, matcher_name: str, matcher_conf: dict[str, Any] | None,
                  dataset: str | Path | Dataset, transform_conf: dict[str, Any] | None = None, *,
                  weights: str | os.PathLike[str] | None = None, no_train: bool = False, seed: int = 0,
                  device: str = "auto", recipe: Recipe | None = None, pretrained: bool = True,
                  train_dataset: str | Path | Dataset | None = None, eval_split: str = "test",
                  eval_pairs: Sequence[Any] | None = None, log: Log = print, executor: Executor | None = None) -> Path:
    """The checkpoint ``bench run`` loads for a learned transform.

    ``weights`` wins when given (it must hold ``transform_name``). Otherwise the
    checkpoint of ``recipe`` (default: the pair's default recipe) for (training dataset,
    matcher, conf, seed) is used: from the model cache when finished there, else the one
    shipped with matchbench for exactly that training (:func:`bench.checkpoints.shipped_checkpoint`;
    not with ``pretrained=False``), else trained now (resuming a partial run), unless
    ``no_train``, which raises. ``dataset`` is the evaluation dataset; the training
    dataset is :func:`training_dataset`'s choice. ``eval_pairs``: the pairs the run
    evaluates; a training set that shares an image with them is refused, found or not.
    ``executor``: where a training counts its labels (None: the local pool).
    """
    if weights:
        p = Path(weights)
        if not p.is_file():
            raise ConfigError(f"--weights {p}: no such file")
        held = checkpoint_transform(p)
        if held != transform_name:
            raise ConfigError(f"--weights {p}: holds a trained {held!r}, not {transform_name!r}; pass "
                              f"--transform {held} to run it, or the checkpoint of a {transform_name!r}")
        return p
    train_ds, train_split, test_split = training_dataset(dataset, train_dataset, eval_split, log)
    if eval_pairs:
        train_pairs, val_pairs = training_split_pairs(train_ds, train_split, seed)
        assert_disjoint(train_pairs + val_pairs, eval_pairs, f"training split of {train_ds.name!r} vs the evaluation pairs")
    cfg = training_config(transform_name, matcher_name, matcher_conf, train_ds, transform_conf, recipe=recipe,
                          seed=seed, device=device, train_split=train_split, test_split=test_split)
    path = best_checkpoint(cfg, dataset_id(train_ds))
    if is_finished(path):
        return path
    shipped = shipped_checkpoint(path) if pretrained else None
    if shipped is not None:
        log(f"{transform_name} for {matcher_name}: the checkpoint shipped with matchbench ({shipped.name}, trained "
            f"as {path.parent.name} on {train_ds.name}); --no-pretrained trains one here instead")
        return shipped
    used = recipe or default_recipe(transform_name, matcher_name)
    if no_train:
        raise ConfigError(
            f"no trained {transform_name!r} checkpoint for matcher {matcher_name!r} on {train_ds.name!r} ({path}); "
            f"train one with `{train_command(used, matcher_name, train_ds.name)}` "
            "or pass --weights PATH (--no-train forbids training now)")
    log(f"no trained {transform_name} for matcher {matcher_name} on {train_ds.name} yet: training it now "
        f"({used.preset} preset); it is saved to {path.parent} and reused next time")
    return runner.train(cfg, dataset=train_ds, log=log, executor=executor)  # eval_pairs were checked above, found or not
