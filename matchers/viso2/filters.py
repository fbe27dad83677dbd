"""Image stages: half-resolution image, 5x5 Sobel, blob and corner filters (spec §2-§4).

Everything here is exact integer arithmetic. The Sobel filter reproduces the
reference's treatment of the image as one long row-major signal padded to a
stride that is a multiple of 16, so values next to the left and right borders
mix in neighbouring rows exactly as the reference does.
"""

from __future__ import annotations

import numba as nb
import numpy as np


def padded_stride(width: int) -> int:
    """Row stride of the reference's buffers: ``width`` rounded up to a multiple of 16."""
    return width + 15 - ((width - 1) % 16)


def half_resolution(img: np.ndarray) -> np.ndarray:
    """Truncating 2x2 box mean.

    Args:
        img: ``(H, W)`` uint8.
    Returns:
        ``(H // 2, W // 2)`` uint8; an odd last row or column is dropped.
    """
    h2, w2 = img.shape[0] // 2, img.shape[1] // 2
    a = img[: 2 * h2, : 2 * w2].astype(np.uint16)
    total = a[0::2, 0::2] + a[0::2, 1::2] + a[1::2, 0::2] + a[1::2, 1::2]
    return (total >> 2).astype(np.uint8)


@nb.njit(cache=True)
def _sobel5(img, stride):
    rows, width = img.shape
    n = rows * stride
    # Zero padding columns: the reference never writes them; its figures assume zeros.
    buf = np.zeros(n, np.int32)
    for y in range(rows):
        for x in range(width):
            buf[y * stride + x] = img[y, x]
    vs = np.zeros(n, np.int32)
    vd = np.zeros(n, np.int32)
    for y in range(2, rows - 2):
        base = y * stride
        for x in range(stride):
            k = base + x
            a = buf[k - 2 * stride]
            b = buf[k - stride]
            c = buf[k]
            d = buf[k + stride]
            e = buf[k + 2 * stride]
            vs[k] = a + 4 * b + 6 * c + 4 * d + e
            vd[k] = a + 2 * b - 2 * d - e
    du = np.full((rows, width), 128, np.uint8)
    dv = np.full((rows, width), 128, np.uint8)
    # The flat horizontal pass wraps across row ends; the first and last two
    # samples of the buffer are never produced by the reference (kept at 128).
    for y in range(rows):
        for x in range(width):
            k = y * stride + x
            if k < 2 or k > n - 3:
                continue
            gu = vs[k - 2] + 2 * vs[k - 1] - 2 * vs[k + 1] - vs[k + 2]
            gv = vd[k - 2] + 4 * vd[k - 1] + 6 * vd[k] + 4 * vd[k + 1] + vd[k + 2]
            # Python floor division == arithmetic shift right by 7 (rounds toward -inf).
            qu = gu // 128 + 128
            qv = gv // 128 + 128
            du[y, x] = min(max(qu, 0), 255)
            dv[y, x] = min(max(qv, 0), 255)
    return du, dv


def sobel5(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """5x5 Sobel responses as the reference stores them, ``(G >> 7) + 128``.

    ``du`` is left minus right and ``dv`` top minus bottom (spec §4.1).

    Args:
        img: ``(R, Wb)`` uint8.
    Returns:
        ``(du, dv)``, each ``(R, Wb)`` uint8.
    """
    img = np.ascontiguousarray(img, np.uint8)
    return _sobel5(img, padded_stride(img.shape[1]))


@nb.njit(cache=True)
def _blob_checker(img):
    rows, width = img.shape
    f1 = np.zeros((rows, width), np.int16)
    f2 = np.zeros((rows, width), np.int16)
    a = (1, 1, 0, -1, -1)
    for v in range(2, rows - 2):
        for u in range(2, width - 2):
            outer = 0
            inner = 0
            corner = 0
            for j in range(-2, 3):
                for i in range(-2, 3):
                    p = np.int32(img[v + j, u + i])
                    outer += p
                    if -1 <= j <= 1 and -1 <= i <= 1:
                        inner += p
                    corner += a[j + 2] * a[i + 2] * p
            f1[v, u] = -outer + 2 * inner + 7 * np.int32(img[v, u])
            f2[v, u] = corner
    return f1, f2


def blob_checker(img_half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blob (F1) and corner/checkerboard (F2) responses, valid 5x5 correlations.

    F1 kernel: -1 ring, +1 inner 3x3 ring, +8 centre. F2 kernel: ``a x a`` with
    ``a = (1, 1, 0, -1, -1)`` (top-left quadrant positive).

    Args:
        img_half: ``(H', W')`` uint8.
    Returns:
        ``(f1, f2)``, each ``(H', W')`` int16; the two-pixel border is 0 (never read).
    """
    return _blob_checker(np.ascontiguousarray(img_half, np.uint8))
