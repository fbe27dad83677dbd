"""Constants and derived parameters shared by the stages (no numba import here)."""

from __future__ import annotations

MARGIN = 6  # descriptor reach 5, plus 1


def sparse_nms_n(nms_n: int) -> int:
    """Block parameter of the sparse NMS pass: ``3 * nms_n``, capped at ``max(nms_n, 10)``."""
    n = 3 * nms_n
    return max(nms_n, 10) if n > 10 else n


def min_image_side(nms_n: int, multi_stage: bool, half_resolution: bool) -> int:
    """Smallest width/height at which the first NMS block fits (spec §5), in pixels."""
    n = max(nms_n, sparse_nms_n(nms_n)) if multi_stage else nms_n
    side = 2 * (n + MARGIN) + 1  # detection-grid pixels
    return 2 * side if half_resolution else side
