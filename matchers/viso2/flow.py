"""Circle-consistent flow matching (spec §7) and integer refinement (spec §8).

A feature list is a pair ``(pos, desc)``: ``pos`` ``(K, 3)`` int32 rows
``[u, v, class]`` in full-resolution pixels and ``desc`` ``(K, 32)`` uint8.
A match list is ``(M, 6)`` int32 rows ``[u_p, v_p, i_p, u_c, v_c, i_c]``.
"""

from __future__ import annotations

import numba as nb
import numpy as np


def num_bins(width: int, height: int, binsize: int) -> tuple[int, int]:
    """``(Bu, Bv) = (ceil(W / binsize), ceil(H / binsize))``."""
    return -(-width // binsize), -(-height // binsize)


@nb.njit(cache=True)
def _bin_index(pos, bu, bv, binsize):
    # Counting sort by (class, u-bin, v-bin); stable, so indices ascend in a bin.
    k = pos.shape[0]
    nkeys = 4 * bu * bv
    keys = np.empty(k, np.int64)
    starts = np.zeros(nkeys + 1, np.int64)
    for t in range(k):
        ub = min(pos[t, 0] // binsize, bu - 1)
        vb = min(pos[t, 1] // binsize, bv - 1)
        key = (pos[t, 2] * bu + ub) * bv + vb
        keys[t] = key
        starts[key + 1] += 1
    for q in range(nkeys):
        starts[q + 1] += starts[q]
    fill = starts[:-1].copy()
    order = np.empty(k, np.int64)
    for t in range(k):
        order[fill[keys[t]]] = t
        fill[keys[t]] += 1
    return starts, order


@nb.njit(cache=True)
def _best(qdesc, qcls, spos, sdesc, order, starts, bu, bv, binsize, umin, umax, vmin, vmax):
    # spos, sdesc: the list in bin order (order[s] is the feature index of row s), so a bin
    # is read sequentially. Visiting order (u-bin, v-bin, index) with a strict '<' gives the
    # reference's tie rule.
    best = -1
    best_cost = 1 << 30
    ub0 = min(max(umin // binsize, 0), bu - 1)
    ub1 = min(max(umax // binsize, 0), bu - 1)
    vb0 = min(max(vmin // binsize, 0), bv - 1)
    vb1 = min(max(vmax // binsize, 0), bv - 1)
    for ub in range(ub0, ub1 + 1):
        for vb in range(vb0, vb1 + 1):
            key = (qcls * bu + ub) * bv + vb
            for s in range(starts[key], starts[key + 1]):
                u = spos[s, 0]
                v = spos[s, 1]
                if u < umin or u > umax or v < vmin or v > vmax:
                    continue
                # max - min in uint8 and a uint16 sum (32 * 255 fits): LLVM vectorises this
                # form, a 4x faster SAD than widening each byte to int32 first.
                cost = np.uint16(0)
                for b in range(32):
                    x = qdesc[b]
                    y = sdesc[s, b]
                    cost += np.uint16(max(x, y) - min(x, y))
                if cost < best_cost:
                    best_cost = cost
                    best = order[s]
    return best


@nb.njit(cache=True)
def _in_order(pos, desc, order):
    spos = np.empty_like(pos)
    sdesc = np.empty_like(desc)
    for s in range(order.shape[0]):
        spos[s] = pos[order[s]]
        sdesc[s] = desc[order[s]]
    return spos, sdesc


@nb.njit(cache=True)
def _match_pass(ppos, pdesc, cpos, cdesc, width, height, binsize, radius, prior, use_prior):
    bu = -(-width // binsize)
    bv = -(-height // binsize)
    pstarts, porder = _bin_index(ppos, bu, bv, binsize)
    cstarts, corder = _bin_index(cpos, bu, bv, binsize)
    ppos_s, pdesc_s = _in_order(ppos, pdesc, porder)
    cpos_s, cdesc_s = _in_order(cpos, cdesc, corder)
    occupied = np.zeros((height, width), np.bool_)
    out = np.empty((cpos.shape[0], 6), np.int32)
    m = 0
    for c in range(cpos.shape[0]):
        uc = cpos[c, 0]
        vc = cpos[c, 1]
        cls = cpos[c, 2]
        if use_prior:
            b = min(uc // binsize, bu - 1) + min(vc // binsize, bv - 1) * bu
            dumin, dumax, dvmin, dvmax = prior[b, 0], prior[b, 1], prior[b, 2], prior[b, 3]
        else:
            dumin, dumax, dvmin, dvmax = -radius, radius, -radius, radius
        p = _best(cdesc[c], cls, ppos_s, pdesc_s, porder, pstarts, bu, bv, binsize,
                  uc + dumin, uc + dumax, vc + dvmin, vc + dvmax)
        p = max(p, 0)
        up = ppos[p, 0]
        vp = ppos[p, 1]
        c2 = _best(pdesc[p], ppos[p, 2], cpos_s, cdesc_s, corder, cstarts, bu, bv, binsize,
                   up - dumax, up - dumin, vp - dvmax, vp - dvmin)
        c2 = max(c2, 0)
        if c2 != c or occupied[vc, uc]:
            continue
        occupied[vc, uc] = True
        out[m, 0] = up
        out[m, 1] = vp
        out[m, 2] = p
        out[m, 3] = uc
        out[m, 4] = vc
        out[m, 5] = c
        m += 1
    return out[:m]


def match_pass(prev, cur, width: int, height: int, binsize: int, radius: int,
               prior: np.ndarray | None = None) -> np.ndarray:
    """One matching pass: forward search, backward search, circle check (spec §7.3).

    Args:
        prev, cur: feature lists ``(pos (K, 3) int32, desc (K, 32) uint8)``.
        width, height: full-resolution image size.
        binsize: bin size in full-resolution pixels.
        radius: search radius used without a prior.
        prior: ``(Bu * Bv, 4)`` int32 ``[du_min, du_max, dv_min, dv_max]`` of
            ``prev - cur`` per bin (row ``ub + vb * Bu``), or None for the plain radius.
    Returns:
        ``(M, 6)`` int32 match list in the order of ``cur``.
    """
    (ppos, pdesc), (cpos, cdesc) = prev, cur
    if len(ppos) == 0 or len(cpos) == 0:
        return np.zeros((0, 6), np.int32)
    use_prior = prior is not None
    pr = np.ascontiguousarray(prior, np.int32) if use_prior else np.zeros((1, 4), np.int32)
    return _match_pass(ppos, pdesc, cpos, cdesc, int(width), int(height), int(binsize),
                       int(radius), pr, use_prior)


@nb.njit(cache=True)
def _prior(matches, bu, bv, binsize, radius, min_range):
    nb_ = bu * bv
    lo_u = np.full(nb_, 1 << 30, np.int32)
    hi_u = np.full(nb_, -(1 << 30), np.int32)
    lo_v = np.full(nb_, 1 << 30, np.int32)
    hi_v = np.full(nb_, -(1 << 30), np.int32)
    seen = np.zeros(nb_, np.bool_)
    for k in range(matches.shape[0]):
        du = matches[k, 0] - matches[k, 3]
        dv = matches[k, 1] - matches[k, 4]
        ub = matches[k, 3] // binsize
        vb = matches[k, 4] // binsize
        for u2 in range(max(ub - 1, 0), min(ub + 1, bu - 1) + 1):
            for v2 in range(max(vb - 1, 0), min(vb + 1, bv - 1) + 1):
                b = u2 + v2 * bu
                seen[b] = True
                lo_u[b] = min(lo_u[b], du)
                hi_u[b] = max(hi_u[b], du)
                lo_v[b] = min(lo_v[b], dv)
                hi_v[b] = max(hi_v[b], dv)
    out = np.empty((nb_, 4), np.int32)
    for b in range(nb_):
        if not seen[b]:
            lo_u[b] = -radius; hi_u[b] = radius; lo_v[b] = -radius; hi_v[b] = radius
        # Widen narrow ranges symmetrically to at least min_range (ceil of the half gap).
        if hi_u[b] - lo_u[b] < min_range:
            e = (min_range - (hi_u[b] - lo_u[b]) + 1) // 2
            lo_u[b] -= e; hi_u[b] += e
        if hi_v[b] - lo_v[b] < min_range:
            e = (min_range - (hi_v[b] - lo_v[b]) + 1) // 2
            lo_v[b] -= e; hi_v[b] += e
        out[b, 0] = lo_u[b]; out[b, 1] = hi_u[b]; out[b, 2] = lo_v[b]; out[b, 3] = hi_v[b]
    empty = 0
    for b in range(nb_):
        empty += not seen[b]
    return out, empty


def search_prior(matches: np.ndarray, width: int, height: int, binsize: int, radius: int,
                 min_range: int = 20) -> tuple[np.ndarray, int]:
    """Per-bin search range of ``prev - cur`` from the sparse matches (spec §7.4).

    Args:
        matches: ``(M, 6)`` int32 match list.
    Returns:
        ``(ranges, empty)``: ``(Bu * Bv, 4)`` int32 ``[du_min, du_max, dv_min, dv_max]``
        (row ``ub + vb * Bu``) and the number of bins without support.
    """
    bu, bv = num_bins(width, height, binsize)
    m = np.ascontiguousarray(matches, np.int32).reshape(-1, 6)
    ranges, empty = _prior(m, bu, bv, int(binsize), int(radius), int(min_range))
    return ranges, int(empty)


# Small refinement descriptor (spec §6): 12 du samples (centre twice), then 4 dv samples.
_SMALL_DU = ((0, -2), (-2, -1), (0, -1), (2, -1), (-1, 0), (0, 0), (0, 0), (1, 0),
             (-2, 1), (0, 1), (2, 1), (0, 2))
_SMALL_DV = ((0, -1), (-1, 0), (1, 0), (0, 1))


@nb.njit(cache=True)
def _refine(matches, pdu, pdv, cdu, cdv, margin):
    height, width = pdu.shape
    out = matches.copy()
    moved = 0
    ndu = len(_SMALL_DU)
    cur = np.empty(ndu + len(_SMALL_DV), np.int32)  # the cur point's small descriptor
    for k in range(matches.shape[0]):
        up = matches[k, 0]
        vp = matches[k, 1]
        uc = matches[k, 3]
        vc = matches[k, 4]
        if up - 2 < margin or up + 2 > width - 1 - margin or vp - 2 < margin or vp + 2 > height - 1 - margin:
            continue
        for o in range(ndu):
            cur[o] = cdu[vc + _SMALL_DU[o][1], uc + _SMALL_DU[o][0]]
        for o in range(len(_SMALL_DV)):
            cur[ndu + o] = cdv[vc + _SMALL_DV[o][1], uc + _SMALL_DV[o][0]]
        best = 1 << 30
        bdu = 0
        bdv = 0
        for dv in range(-2, 3):
            for du in range(-2, 3):
                x = up + du
                y = vp + dv
                s = 0
                for o in range(ndu):
                    s += abs(cur[o] - np.int32(pdu[y + _SMALL_DU[o][1], x + _SMALL_DU[o][0]]))
                for o in range(len(_SMALL_DV)):
                    s += abs(cur[ndu + o] - np.int32(pdv[y + _SMALL_DV[o][1], x + _SMALL_DV[o][0]]))
                if s < best:
                    best = s
                    bdu = du
                    bdv = dv
        if bdu != 0 or bdv != 0:
            moved += 1
        out[k, 0] = up + bdu
        out[k, 1] = vp + bdv
    return out, moved


def refine_integer(matches: np.ndarray, prev_sobel, cur_sobel, margin: int = 6) -> tuple[np.ndarray, int]:
    """Integer relocation of the prev coordinate within +-2 px (refinement mode 1, spec §8).

    Args:
        matches: ``(M, 6)`` int32 match list.
        prev_sobel, cur_sobel: ``(du, dv)`` full-resolution ``(H, W)`` uint8 Sobel images.
    Returns:
        ``(refined (M, 6) int32, number of matches whose prev coordinate moved)``.
    """
    m = np.ascontiguousarray(matches, np.int32).reshape(-1, 6)
    out, moved = _refine(m, prev_sobel[0], prev_sobel[1], cur_sobel[0], cur_sobel[1], int(margin))
    return out, int(moved)
