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


@nb.njit(cache=True, inline="always")
def _vertical(img, y, x):
    # (smoothing, derivative) of the padded buffer's column x at row y: 0 on rows 0, 1,
    # R-2, R-1 (never written by the reference) and on the zero padding columns.
    rows, width = img.shape
    if y < 2 or y > rows - 3 or x >= width:
        return 0, 0
    a = np.int32(img[y - 2, x])
    b = np.int32(img[y - 1, x])
    c = np.int32(img[y, x])
    d = np.int32(img[y + 1, x])
    e = np.int32(img[y + 2, x])
    return a + 4 * b + 6 * c + 4 * d + e, a + 2 * b - 2 * d - e


@nb.njit(cache=True)
def _sobel5(img, stride):
    # Row by row, the vertical pass into one row buffer that also holds the two samples
    # the flat horizontal pass reads across each row end (the previous row's last two
    # columns, the next row's first two): no image-sized temporaries, which cost 2.7x
    # the time at 636x192.
    rows, width = img.shape
    du = np.full((rows, width), 128, np.uint8)
    dv = np.full((rows, width), 128, np.uint8)
    vs = np.zeros(stride + 4, np.int32)  # vs[x + 2] is column x of this row
    vd = np.zeros(stride + 4, np.int32)
    for y in range(rows):
        for j in range(2):
            vs[j], vd[j] = _vertical(img, y - 1, stride - 2 + j) if y > 0 else (0, 0)
            vs[stride + 2 + j], vd[stride + 2 + j] = _vertical(img, y + 1, j) if y < rows - 1 else (0, 0)
        if 2 <= y <= rows - 3:
            for x in range(width):
                a = np.int32(img[y - 2, x])
                b = np.int32(img[y - 1, x])
                c = np.int32(img[y, x])
                d = np.int32(img[y + 1, x])
                e = np.int32(img[y + 2, x])
                vs[x + 2] = a + 4 * b + 6 * c + 4 * d + e
                vd[x + 2] = a + 2 * b - 2 * d - e
            vs[width + 2:stride + 2] = 0
            vd[width + 2:stride + 2] = 0
        else:
            vs[2:stride + 2] = 0
            vd[2:stride + 2] = 0
        # The first two and the last two samples of the buffer are never produced by the
        # reference (kept at 128).
        x0 = 2 if y == 0 else 0
        x1 = min(width, stride - 2) if y == rows - 1 else width
        for x in range(x0, x1):
            i = x + 2
            gu = vs[i - 2] + 2 * vs[i - 1] - 2 * vs[i + 1] - vs[i + 2]
            gv = vd[i - 2] + 4 * vd[i - 1] + 6 * vd[i] + 4 * vd[i + 1] + vd[i + 2]
            # >> 7 is the reference's arithmetic shift (floor); |G| <= 12240 keeps the
            # result in [32, 223], so no clamp is needed.
            du[y, x] = (gu >> 7) + 128
            dv[y, x] = (gv >> 7) + 128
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
