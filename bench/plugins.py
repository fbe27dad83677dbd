"""The one place a matcher or a transform is built from its registry name.

Every part of the harness (the evaluation workers, training labels and the direct
objective, the proxy trainer, checkpoints, the SumLog grid search, the figures and
the public API) builds its plugins here, so each gets the same three rules:

* **availability**: a plugin whose :meth:`~bench.matching.Matcher.availability` (or
  the transform's) gives a reason is refused with :class:`PluginUnavailable`, naming
  the plugin and the reason, before it is instantiated;
* **seed**: a matcher is built with the run's seed (checked by
  :func:`bench.config.check_seed`), passed as ``seed=``, and its building leaves torch's
  generator as it found it; a transform has no seed of its own (a learned one starts
  from ``warm_start(seed)``, called by the trainer);
* **device**: :func:`resolve_device` turns ``"auto"``/``"cpu"``/``"cuda[:n]"`` into a
  ``torch.device`` the same way for a matcher's ``device`` option, a transform and the
  trainer; ``"auto"`` is CUDA when torch sees one.

This module sits beside :mod:`bench.registry` and imports nothing above the
contracts; a trained transform is rebuilt from its checkpoint by
:func:`bench.checkpoints.load_trained_transform`, which calls :func:`build_transform`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from bench import registry
from bench.config import ConfigError, check_seed

if TYPE_CHECKING:
    import torch

    from bench.matching import Matcher
    from bench.transform_base import LearnedTransform, Transform


class PluginUnavailable(RuntimeError):
    """A registered plugin cannot run here (a missing optional module, weights, a GPU);
    the message names it and says why."""


def _available(kind: str, name: str) -> Any:
    cls = registry.get(kind, name)
    reason = cls.availability()
    if reason:
        raise PluginUnavailable(f"{kind} {name!r} is not available here: {reason}")
    return cls


def matcher_class(name: str) -> type[Matcher]:
    """The registered matcher class ``name``, refused when it cannot run here."""
    cls: type[Matcher] = _available("matcher", name)
    return cls


def transform_class(name: str) -> type[Transform]:
    """The registered transform class ``name``, refused when it cannot run here."""
    cls: type[Transform] = _available("transform", name)
    return cls


def build_matcher(name: str, seed: int = 0, conf: dict[str, Any] | None = None, device: str | None = None) -> Matcher:
    """A ready matcher: ``conf`` merged over its ``default_conf`` (unknown keys refused),
    seeded with ``seed``. ``device`` moves a matcher that has a ``device`` option there
    (direct training puts its front end on the training device) and is ignored by one
    that has none (it runs on the CPU anyway).

    It is built on a fork of torch's generators: a network built with random weights
    before its trained ones load (DISK, LightGlue) would otherwise draw from the
    caller's stream, and a learned transform built after it would start elsewhere for
    that front end (a teacher trajectory, shared by every target, started where its
    first target left the generator)."""
    import torch

    cls = matcher_class(name)
    conf = dict(conf or {})
    if device is not None and "device" in cls.default_conf:
        conf["device"] = str(device)
    cuda = list(range(torch.cuda.device_count())) if torch.cuda.is_initialized() else []
    with torch.random.fork_rng(devices=cuda):
        return cls(seed=check_seed(seed), **conf)


def build_transform(name: str, conf: dict[str, Any] | None = None, state: dict[str, Any] | None = None,
                    device: str | torch.device = "cpu", training: bool = False) -> Transform:
    """A ready transform on ``device``, ``conf`` merged over its ``default_conf``;
    ``state`` (a state dict, from a checkpoint) is loaded into it. In eval mode, unless
    ``training`` (the trainer's fresh module: its warm start runs in train mode, as a
    new torch module does). A mismatched state raises torch's ``RuntimeError``: the
    caller knows the file and says so."""
    cls = transform_class(name)
    transform = cls(**(conf or {}))
    if state is not None:
        transform.load_state_dict(state)
    transform = transform.to(resolve_device(str(device)))
    return transform if training else transform.eval()


def learned_transform_class(name: str) -> type[LearnedTransform]:
    """The registered class of a learned transform; a :class:`ConfigError` naming the
    trainable ones for any other."""
    from bench.transform_base import LearnedTransform

    def learned(c: Any) -> bool:
        return isinstance(c, type) and issubclass(c, LearnedTransform)

    cls = transform_class(name)
    if not learned(cls):
        trainable = [n for n in registry.names("transform") if learned(registry.try_get("transform", n)[0])]
        raise ConfigError(f"transform {name!r} has nothing to train; trainable ones: {', '.join(trainable)}")
    return cls  # type: ignore[return-value]  # checked just above


def differentiable_matcher_class(name: str) -> type[Matcher]:
    """The class of a differentiable front end (:class:`bench.matching.DifferentiableMatcher`),
    which ``--objective direct`` trains through; a :class:`ConfigError` naming the usable
    ones for any other."""
    from bench.matching import DifferentiableMatcher

    def usable(c: Any) -> bool:
        return isinstance(c, type) and issubclass(c, DifferentiableMatcher)

    cls = matcher_class(name)
    if not usable(cls):
        names = [n for n in registry.names("matcher") if usable(registry.try_get("matcher", n)[0])]
        raise ConfigError(
            f"--objective direct trains through the front end itself, and matcher {name!r} is not "
            f"differentiable; use --objective proxy for it, or a differentiable matcher ({', '.join(names) or 'none here'})")
    return cls


def resolve_device(name: str = "auto") -> torch.device:
    """``torch.device`` for a device name; ``"auto"`` picks CUDA when torch sees one,
    and asking for CUDA where there is none is an error saying what to use instead."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ConfigError(f"device {name!r}: {exc}; expected auto, cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise RuntimeError(f"device {name!r}: no CUDA device is visible to torch here; use device cpu or auto")
    return device
