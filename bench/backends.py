"""Which backend evaluates the pairs and counts training labels (``--executor local|ray``): built from the command
line, made active for a block with :func:`bench.executor.use`, closed after it.

The choice lives here, above both backends, so that the local pool
(:mod:`bench.executor`) and the Ray backend (:mod:`bench.ray_executor`, which reuses the
pool's worker set-up) do not import each other.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager

from bench.executor import Executor, LocalExecutor, use

EXECUTORS = ("local", "ray")


def make_executor(kind: str = "local", workers: int | None = None, address: str | None = None,
                  plugins: Sequence[str] = ()) -> Executor:
    """``local`` (process pool of ``workers``) or ``ray`` (``address``: None starts a local
    Ray instance of ``workers`` CPUs, ``auto`` joins the cluster of this node,
    ``ray://host:port`` a remote one; ``plugins``: ``--plugin`` specs shipped to the workers)."""
    if kind == "local":
        if address:
            raise ValueError("--ray-address needs --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        from bench.ray_executor import RayExecutor

        return RayExecutor(address=address, workers=workers, plugins=plugins)
    raise ValueError(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")


def add_executor_options(p) -> None:
    """``--executor`` and ``--ray-address`` of the commands that evaluate pairs or count
    training labels (``bench run``, ``bench grid``, ``bench train``)."""
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where pairs are evaluated and training labels counted: local process pool (default) or a "
                        "Ray cluster (pip install 'matchbench[ray]'); only this process writes the run store")
    p.add_argument("--ray-address", default=None, metavar="auto|ray://HOST:PORT",
                   help="Ray cluster to join (default: start a local Ray instance); the dataset's images must be "
                        "readable at the same path on every node (see docs/scaling.md)")


@contextmanager
def executor_from_args(args):
    """The backend ``args`` ask for, active for the block and closed after it."""
    ex = make_executor(args.executor, getattr(args, "workers", None), args.ray_address, tuple(getattr(args, "plugin", ())))
    try:
        with use(ex):
            yield ex
    finally:
        ex.close()
