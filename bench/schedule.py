"""Work units for the executor: items that share a key (pairs that share an image) together.

Detect once, match many: a worker caches each image's features for the run, which
pays only if an image's pairs reach the same worker, close together. Test splits
chain images (consecutive frames of one condition pair up, and a map frame is
matched against every other condition), so the key graph's components can span a
whole route; they are walked breadth first, which keeps pairs sharing an image
adjacent, and cut into units small enough for every worker to get several.
"""

from __future__ import annotations

import math
from collections import defaultdict, deque
from collections.abc import Callable, Hashable, Iterable, Sequence
from typing import Any


def affinity_units(items: Sequence[Any], keys: Callable[[Any], Iterable[Hashable]], workers: int,
                   units_per_worker: int = 4, min_unit: int = 8, max_unit: int = 64) -> list[list[int]]:
    """Indices of ``items`` in units: items sharing a key adjacent, each unit for one worker.

    Args:
        items: the work items.
        keys: ``item -> keys`` (e.g. a pair's two image paths).
        workers: number of workers the units are for.
        units_per_worker: aim for at least this many units per worker (load balance).
        min_unit, max_unit: bounds on the items per unit (small units lose reuse at
            their edges; large ones balance load poorly).
    Returns:
        Units (lists of indices), together holding every index once. The order is a
        breadth-first walk of the key graph starting from the items in input order.
    """
    n = len(items)
    item_keys = [list(keys(item)) for item in items]
    by_key: dict[Hashable, list[int]] = defaultdict(list)
    for i, ks in enumerate(item_keys):
        for k in ks:
            by_key[k].append(i)
    order: list[int] = []
    queued = [False] * n
    expanded: set[Hashable] = set()
    for start in range(n):
        if queued[start]:
            continue
        queued[start] = True
        queue = deque([start])
        while queue:
            i = queue.popleft()
            order.append(i)
            for k in item_keys[i]:
                if k in expanded:
                    continue
                expanded.add(k)
                for j in by_key[k]:
                    if not queued[j]:
                        queued[j] = True
                        queue.append(j)
    size = max(1, min_unit, min(max_unit, math.ceil(n / max(1, workers * units_per_worker))))
    return [order[s:s + size] for s in range(0, n, size)]
