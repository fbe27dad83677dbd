"""Training recipes: the ``bench train`` options that make a learned transform's
checkpoint (:class:`Recipe`), and the one table of the recipes a learned transform
trains with when none is given (:data:`DEFAULT_RECIPES`).

A recipe is written as ``docs/results.toml`` writes a learned column, an inline table
(``{ name = "sumlog", objective = "direct", teacher = ..., preset = "cpu" }``), and read
by :func:`parse_recipe`, which checks every field. ``bench run`` and ``bench train``
given no recipe option train the default recipe of their (transform, front end)
(:func:`default_recipe`); a front end without an entry trains with ``bench train``'s
own defaults (the proxy objective, the ``quick`` preset).
"""

from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from bench.config import ConfigError, merge_conf
from bench.learn import objectives
from bench.learn.config import TrainConfig

if TYPE_CHECKING:
    from bench.datasets import Dataset

#: Fields of a learned column's recipe in docs/results.toml (``transforms = [{ name = ... }]``),
#: each a ``bench train`` option: ``name`` the transform, the rest as ``--objective``,
#: ``--teacher``, ``--preset``, ``--lr``, ``--epochs``, ``--select``, ``--transform-opt``, ``--teacher-opt``,
#: ``--surrogate-opt``, ``--es-opt``.
RECIPE_FIELDS: dict[str, type] = {"name": str, "objective": str, "teacher": str, "preset": str, "lr": float,
                                  "epochs": int, "select": str, "transform_opt": dict, "teacher_opt": dict, "surrogate_opt": dict,
                                  "es_opt": dict}


@dataclass(frozen=True)
class Recipe:
    """How a learned transform is trained: the ``bench train`` options that a learned
    column of ``docs/results.toml`` or an entry of :data:`DEFAULT_RECIPES` gives it. Options
    hold the given keys only: a transform's folder is keyed by them."""

    name: str
    objective: str = objectives.DEFAULT
    teacher: str | None = None
    preset: str = "quick"
    lr: float | None = None  # the preset's when None
    epochs: int | None = None  # the preset's when None
    select: str = "all"  # bench train --select: what the best checkpoint is chosen on
    transform_opt: dict[str, Any] = field(default_factory=dict)
    teacher_opt: dict[str, Any] = field(default_factory=dict)
    surrogate_opt: dict[str, Any] = field(default_factory=dict)
    es_opt: dict[str, Any] = field(default_factory=dict)


def option_value(value: Any) -> str:
    """A recipe option as ``KEY=VALUE`` writes it (:func:`bench.config.parse_value` reads it back)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return ",".join(option_value(v) for v in value)
    return str(value)


def options_text(opts: dict[str, Any]) -> str:
    """The options as ``KEY=VALUE`` words, sorted (as the page's training records write them)."""
    return " ".join(f"{k}={option_value(v)}" for k, v in sorted(opts.items()))


def _checked_options(given: Any, default: dict, ranges: dict, choices: dict, where: str) -> dict[str, Any]:
    """``given`` coerced by :func:`bench.config.merge_conf` (unknown keys refused), given keys only."""
    if not isinstance(given, dict):
        raise ConfigError(f"{where}: expected an inline table of options, e.g. {{ key = value }}; got {given!r}")
    merged = merge_conf(default, given, where, ranges, choices)
    return {k: merged[k] for k in given}


def parse_recipe(entry: Any, where: str) -> Recipe:
    """A learned transform's recipe from its table (``{ name = "sumlog", objective = ... }``,
    the form of ``docs/results.toml``'s learned columns and of :data:`DEFAULT_RECIPES`):
    every field checked, an error naming ``where`` and the field."""
    from bench.learn.config import PRESETS, SELECTIONS
    from bench.plugins import differentiable_matcher_class, learned_transform_class

    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a transform name or an inline table {{ name = ..., ... }}; got {entry!r}")
    unknown = set(entry) - set(RECIPE_FIELDS)
    if unknown:
        raise ConfigError(f"{where}: unknown fields {sorted(unknown)}; allowed: {sorted(RECIPE_FIELDS)}")
    if "name" not in entry:
        raise ConfigError(f"{where}: field 'name' is missing (the learned transform, e.g. name = \"sumlog-e\")")
    for key, kind in RECIPE_FIELDS.items():
        if key in entry and kind in (int, float):
            value = entry[key]
            numeric = isinstance(value, int) if kind is int else isinstance(value, (int, float))
            # epochs = 0 is the warm start alone (epoch 0 of every training), the column training is measured against
            if isinstance(value, bool) or not numeric or value < 0 or (value == 0 and kind is float):
                expected = ("a whole number, 0 for the warm start alone (e.g. 8)" if kind is int
                            else "a positive number (e.g. 1e-2)")
                raise ConfigError(f"{where}: field {key!r} is {value!r}; expected {expected}")
        elif key in entry and not isinstance(entry[key], kind):
            raise ConfigError(f"{where}: field {key!r} is {entry[key]!r}; expected a"
                              f"{'string' if kind is str else 'n inline table'}")
    try:
        cls = learned_transform_class(entry["name"])
    except (ConfigError, KeyError, LookupError) as exc:
        raise ConfigError(f"{where}: field 'name': {exc}") from None
    objective, preset = entry.get("objective", objectives.DEFAULT), entry.get("preset", "quick")
    try:
        chosen = objectives.get(objective)
    except ConfigError:
        raise ConfigError(f"{where}: field 'objective' is {objective!r}; expected one of "
                          f"{', '.join(objectives.names())}") from None
    if preset not in PRESETS:
        raise ConfigError(f"{where}: field 'preset' is {preset!r}; expected one of {', '.join(sorted(PRESETS))}")
    select = entry.get("select", "all")
    if select not in SELECTIONS:
        raise ConfigError(f"{where}: field 'select' is {select!r}; expected one of {', '.join(SELECTIONS)}")
    teacher = entry.get("teacher")
    for other in map(objectives.get, objectives.names()):
        stray = [f for f in other.recipe_fields if f in entry]
        if other is not chosen and stray:
            fields = ("field " if len(stray) == 1 else "fields ") + ", ".join(repr(f) for f in stray)
            raise ConfigError(f"{where}: {fields} {'holds' if len(stray) == 1 else 'hold'} options of the "
                              f"{other.name} objective; add objective = \"{other.name}\"")
    if "teacher_opt" in entry and teacher is None:
        raise ConfigError(f"{where}: field 'teacher_opt' without a 'teacher'")
    teacher_opt: dict[str, Any] = {}
    if teacher is not None:
        try:
            tcls = differentiable_matcher_class(teacher)
        except (ConfigError, KeyError, LookupError) as exc:
            raise ConfigError(f"{where}: field 'teacher': {exc}") from None
        teacher_opt = _checked_options(entry.get("teacher_opt", {}), tcls.default_conf, tcls.conf_ranges,
                                       tcls.conf_choices, f"{where}: field 'teacher_opt'")
    return Recipe(
        name=entry["name"], objective=objective, teacher=teacher, preset=preset, teacher_opt=teacher_opt,
        lr=float(entry["lr"]) if "lr" in entry else None, epochs=entry.get("epochs"), select=select,
        transform_opt=_checked_options(entry.get("transform_opt", {}), cls.default_conf, cls.conf_ranges,
                                       cls.conf_choices, f"{where}: field 'transform_opt'"),
        surrogate_opt=_checked_options(entry.get("surrogate_opt", {}), objectives.get("direct").default_conf, {}, {},
                                       f"{where}: field 'surrogate_opt'"),
        es_opt=_checked_options(entry.get("es_opt", {}), objectives.get("es").default_conf, {}, {},
                                f"{where}: field 'es_opt'"),
    )


def train_config(recipe: Recipe, matcher: str, train_ds: Dataset, train_split: str, test_split: str,
                 workers: int | None, *, matcher_conf: dict[str, Any] | None = None,
                 transform_conf: dict[str, Any] | None = None, seed: int = 0, device: str = "auto") -> TrainConfig:
    """The :class:`TrainConfig` of ``recipe`` for ``matcher`` on ``train_ds``'s
    ``train_split``; ``transform_conf`` (a run's ``--transform-opt``) over the recipe's
    transform options."""
    return TrainConfig(transform=recipe.name, matcher=matcher, matcher_conf=dict(matcher_conf or {}),
                       transform_conf={**recipe.transform_opt, **(transform_conf or {})},
                       dataset=str(train_ds.spec_path), train_split=train_split, test_split=test_split,
                       preset=recipe.preset, objective=recipe.objective, teacher=recipe.teacher,
                       teacher_conf=dict(recipe.teacher_opt), surrogate_conf=dict(recipe.surrogate_opt),
                       es_conf=dict(recipe.es_opt), seed=seed, device=device,
                       lr=recipe.lr, proxy_lr=recipe.lr, epochs=recipe.epochs, select=recipe.select,
                       workers=workers)  # as bench train --lr sets both rates


def command_options(flag: str, opts: dict[str, Any]) -> str:
    """`` FLAG KEY=VALUE`` for each option, shell-quoted (a command line's options)."""
    return "".join(f" {flag} {shlex.quote(f'{k}={option_value(v)}')}" for k, v in sorted(opts.items()))


def train_command(recipe: Recipe, matcher: str, dataset: str) -> str:
    """The ``bench train`` command line that trains ``recipe``'s checkpoint for ``matcher`` on ``dataset``."""
    cmd = (f"python -m bench train --dataset {shlex.quote(dataset)} --matcher {shlex.quote(matcher)} "
           f"--transform {shlex.quote(recipe.name)}")
    if recipe.objective != objectives.DEFAULT:
        cmd += f" --objective {recipe.objective}"
    if recipe.teacher:
        cmd += f" --teacher {shlex.quote(recipe.teacher)}" + command_options("--teacher-opt", recipe.teacher_opt)
    cmd += command_options("--surrogate-opt", recipe.surrogate_opt) + command_options("--es-opt", recipe.es_opt)
    if recipe.preset != "quick":
        cmd += f" --preset {recipe.preset}"
    if recipe.lr is not None:
        cmd += f" --lr {recipe.lr:g}"
    if recipe.epochs is not None:
        cmd += f" --epochs {recipe.epochs}"
    if recipe.select != "all":
        cmd += f" --select {recipe.select}"
    return cmd + command_options("--transform-opt", recipe.transform_opt)


#: The teacher route of every learned column of ``docs/results.toml``: trained through
#: kornia-dense-sift's smooth inlier surrogate at the ``cpu`` preset, with the
#: local-contrast stage, the best epoch chosen on the target front end's real inliers of
#: the cross-condition validation pairs.
TEACHER_ROUTE: dict[str, Any] = {
    "objective": "direct", "teacher": "kornia-dense-sift", "teacher_opt": {"max_features": 1000},
    "preset": "cpu", "select": "cross-condition", "transform_opt": {"local_contrast": True},
}

#: What ``bench run`` / ``bench train`` train for (transform, front end) when given no
#: recipe option: of the recipes ``docs/results.toml`` trains for that pair, the one whose
#: best checkpoint scored highest on the validation pairs of the training routes (the
#: mean real inliers of the cross-condition validation pairs, each checkpoint's
#: ``history.json``), never on the test route. For ORB that is the teacher route from
#: init_weights (-0.4, 0.2, 0.4) for sumlog and sumlog-e, and at lr 1e-2 for mlp-e; the
#: other pairs have one recipe on the page. The scores the choice was made on:
#: docs/experiments/2026-12-25-default-recipes.md. Scored on cross-condition pairs, a
#: default may lose same-condition inliers to CLAHE, as ORB's MLP-E does on clone-clone:
#: docs/experiments/2026-12-25-orb-mlp-e-same-condition.md.
DEFAULT_RECIPES: dict[tuple[str, str], dict[str, Any]] = {
    **{(t, m): TEACHER_ROUTE for t in ("sumlog", "sumlog-e", "mlp", "mlp-e") for m in ("viso2", "orb", "sift")},
    ("sumlog", "orb"): {**TEACHER_ROUTE, "transform_opt": {"local_contrast": True, "init_weights": [-0.4, 0.2, 0.4]}},
    ("sumlog-e", "orb"): {**TEACHER_ROUTE,
                          "transform_opt": {"local_contrast": True, "init_weights": [-0.4, 0.2, 0.4]}},
    ("mlp-e", "orb"): {**TEACHER_ROUTE, "lr": 1e-2},
}


def default_recipe(transform: str, matcher: str) -> Recipe:
    """The recipe ``transform`` trains with for ``matcher`` when none is given: its
    :data:`DEFAULT_RECIPES` entry, else ``bench train``'s defaults (proxy, ``quick``)."""
    entry = DEFAULT_RECIPES.get((transform, matcher))
    if entry is None:
        return Recipe(transform)
    return parse_recipe({"name": transform, **entry}, f"bench.learn.recipes.DEFAULT_RECIPES[{transform!r}, {matcher!r}]")


