"""Divide-and-conquer Delaunay triangulation of integer points (Guibas-Stolfi quad-edges).

Written from the textbook algorithm (Guibas & Stolfi 1985) with Dwyer's alternating
vertical/horizontal cuts. Integer coordinates make the predicates exact in int64.
On co-circular point sets the triangulation is not unique; the tie rules here
(cuts split lexicographically: x then y for vertical cuts, y then x for horizontal
ones; the lower half of a horizontal cut is merged as the "left" side; strict
in-circle tests) reproduce the reference figures on all pairs (see README.md).
Triangle's code was not consulted.

Edge ``e`` of quad-edge record ``q`` is ``4q + r``; ``r`` 0 and 2 are the two
directions of the primal edge, 1 and 3 the dual edges.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _rot(e):
    return (e & ~3) | ((e + 1) & 3)


@nb.njit(cache=True)
def _rotinv(e):
    return (e & ~3) | ((e + 3) & 3)


@nb.njit(cache=True)
def _sym(e):
    return e ^ 2


@nb.njit(cache=True)
def _make_edge(st, onext, org, a, b):
    e = st[0] * 4
    st[0] += 1
    onext[e] = e; onext[e + 1] = e + 3; onext[e + 2] = e + 2; onext[e + 3] = e + 1
    org[e] = a; org[e + 2] = b
    return e


@nb.njit(cache=True)
def _splice(onext, a, b):
    al = _rot(onext[a])
    be = _rot(onext[b])
    t = onext[a]; onext[a] = onext[b]; onext[b] = t
    t = onext[al]; onext[al] = onext[be]; onext[be] = t


@nb.njit(cache=True)
def _lnext(onext, e):
    return _rot(onext[_rotinv(e)])


@nb.njit(cache=True)
def _oprev(onext, e):
    return _rot(onext[_rot(e)])


@nb.njit(cache=True)
def _connect(st, onext, org, a, b):
    e = _make_edge(st, onext, org, org[_sym(a)], org[b])
    _splice(onext, e, _lnext(onext, a))
    _splice(onext, _sym(e), b)
    return e


@nb.njit(cache=True)
def _delete(onext, dead, e):
    _splice(onext, e, _oprev(onext, e))
    _splice(onext, _sym(e), _oprev(onext, _sym(e)))
    dead[e >> 2] = True


@nb.njit(cache=True)
def _ccw(px, py, a, b, c):
    return (px[b] - px[a]) * (py[c] - py[a]) - (py[b] - py[a]) * (px[c] - px[a]) > 0


@nb.njit(cache=True)
def _incircle(px, py, a, b, c, d):
    adx = px[a] - px[d]; ady = py[a] - py[d]
    bdx = px[b] - px[d]; bdy = py[b] - py[d]
    cdx = px[c] - px[d]; cdy = py[c] - py[d]
    al = adx * adx + ady * ady
    bl = bdx * bdx + bdy * bdy
    cl = cdx * cdx + cdy * cdy
    return adx * (bdy * cl - bl * cdy) - ady * (bdx * cl - bl * cdx) + al * (bdx * cdy - bdy * cdx) > 0


@nb.njit(cache=True)
def _base(st, onext, org, px, py, ids):
    if ids.shape[0] == 2:
        a = _make_edge(st, onext, org, ids[0], ids[1])
        return a, _sym(a)
    i0, i1, i2 = ids[0], ids[1], ids[2]
    a = _make_edge(st, onext, org, i0, i1)
    b = _make_edge(st, onext, org, i1, i2)
    _splice(onext, _sym(a), b)
    if _ccw(px, py, i0, i1, i2):
        _connect(st, onext, org, b, a)
        return a, _sym(b)
    if _ccw(px, py, i0, i2, i1):
        c = _connect(st, onext, org, b, a)
        return _sym(c), c
    return a, _sym(b)


@nb.njit(cache=True)
def _extremes(onext, org, keys, ldo):
    # Walk the hull (edges with the outer face on their left) and pick the edges
    # leaving the extreme vertices of the parent's sort key.
    h0 = _sym(ldo)
    lo_key = keys[org[_sym(h0)]]
    hi_key = keys[org[h0]]
    lo_e = h0
    hi_e = h0
    h = _lnext(onext, h0)
    while h != h0:
        if keys[org[_sym(h)]] < lo_key:
            lo_key = keys[org[_sym(h)]]; lo_e = h
        if keys[org[h]] > hi_key:
            hi_key = keys[org[h]]; hi_e = h
        h = _lnext(onext, h)
    return _sym(lo_e), hi_e


@nb.njit(cache=True)
def _merge(st, onext, org, dead, px, py, ldo, ldi, rdi, rdo):
    while True:
        if _ccw(px, py, org[rdi], org[ldi], org[_sym(ldi)]):
            ldi = _lnext(onext, ldi)
        elif _ccw(px, py, org[ldi], org[_sym(rdi)], org[rdi]):
            rdi = onext[_sym(rdi)]
        else:
            break
    basel = _connect(st, onext, org, _sym(rdi), ldi)
    if org[ldi] == org[ldo]:
        ldo = _sym(basel)
    if org[rdi] == org[rdo]:
        rdo = basel
    while True:
        bo = org[basel]
        bd = org[_sym(basel)]
        lc = onext[_sym(basel)]
        if _ccw(px, py, org[_sym(lc)], bd, bo):
            while _incircle(px, py, bd, bo, org[_sym(lc)], org[_sym(onext[lc])]):
                t = onext[lc]
                _delete(onext, dead, lc)
                lc = t
        rc = _oprev(onext, basel)
        if _ccw(px, py, org[_sym(rc)], bd, bo):
            while _incircle(px, py, bd, bo, org[_sym(rc)], org[_sym(_oprev(onext, rc))]):
                t = _oprev(onext, rc)
                _delete(onext, dead, rc)
                rc = t
        vl = _ccw(px, py, org[_sym(lc)], bd, bo)
        vr = _ccw(px, py, org[_sym(rc)], bd, bo)
        if not vl and not vr:
            break
        if not vl or (vr and _incircle(px, py, org[_sym(lc)], org[lc], org[rc], org[_sym(rc)])):
            basel = _connect(st, onext, org, rc, _sym(basel))
        else:
            basel = _connect(st, onext, org, _sym(basel), _sym(lc))
    return ldo, rdo


@nb.njit(cache=True)
def _divide_and_conquer(st, onext, org, dead, px, py, keys, order):
    # The recursion is unrolled (numba's disk cache does not handle recursive
    # functions well): nodes are created parents-first, level by level, so solving
    # them in reverse creation order always finds both children solved. Disjoint
    # subtrees do not interact, so the order between them does not change the result.
    # All nodes of one level cut along the same axis (cuts alternate with depth), so
    # one pass over the points in that axis' global order hands every child its points
    # already sorted: no sort (and no allocation) per node.
    n = px.shape[0]
    depth = int(np.log2(n)) + 3
    buf = np.empty(n * depth, np.int64)
    maxnodes = 2 * n + 4
    start = np.empty(maxnodes, np.int64)
    length = np.empty(maxnodes, np.int64)
    axis = np.empty(maxnodes, np.int64)
    fill = np.empty(maxnodes, np.int64)
    kids = np.full((maxnodes, 2), -1, np.int64)
    owner = np.empty(n, np.int64)
    for t in range(n):
        buf[t] = order[0, t]
    start[0] = 0; length[0] = n; axis[0] = 0
    nodes = 1
    used = n
    first, last = 0, 1  # the current level's nodes
    while first < last:
        for t in range(n):
            owner[t] = -1
        for k in range(first, last):
            m = length[k]
            if m <= 3:
                continue
            half = m // 2
            for side in range(2):
                size = half if side == 0 else m - half
                start[nodes] = used; length[nodes] = size; axis[nodes] = 1 - axis[k]; fill[nodes] = used
                used += size
                kids[k, side] = nodes
                nodes += 1
            for t in range(m):
                owner[buf[start[k] + t]] = kids[k, 0] if t < half else kids[k, 1]
        if nodes > last:
            for p in order[1 - axis[first]]:
                c = owner[p]
                if c >= 0:
                    buf[fill[c]] = p
                    fill[c] += 1
        first, last = last, nodes
    out = np.empty((nodes, 2), np.int64)
    for k in range(nodes - 1, -1, -1):
        m = length[k]
        ids = buf[start[k]:start[k] + m]
        if m <= 3:
            a, b = _base(st, onext, org, px, py, ids)
            out[k, 0] = a; out[k, 1] = b
            continue
        ldo, ldi = out[kids[k, 0], 0], out[kids[k, 0], 1]
        rdi, rdo = out[kids[k, 1], 0], out[kids[k, 1], 1]
        if m // 2 > 1:
            ldo, ldi = _extremes(onext, org, keys[axis[k]], ldo)
        if m - m // 2 > 1:
            rdi, rdo = _extremes(onext, org, keys[axis[k]], rdi)
        a, b = _merge(st, onext, org, dead, px, py, ldo, ldi, rdi, rdo)
        out[k, 0] = a; out[k, 1] = b
    return out[0, 0], out[0, 1]


@nb.njit(cache=True)
def _triangulate(px, py, keys, order):
    n = px.shape[0]
    cap = 3 * n * (int(np.log2(n)) + 2) + 16
    onext = np.empty(4 * cap, np.int64)
    org = np.empty(4 * cap, np.int64)  # only edges made by _make_edge are read
    dead = np.zeros(cap, np.bool_)
    st = np.zeros(1, np.int64)
    _divide_and_conquer(st, onext, org, dead, px, py, keys, order)
    tris = np.empty((2 * n + 4, 3), np.int64)
    m = 0
    for q in range(st[0]):
        if dead[q]:
            continue
        for e in (4 * q, 4 * q + 2):
            e2 = _lnext(onext, e)
            e3 = _lnext(onext, e2)
            # Each face once: from its smallest edge id, and only bounded (ccw) faces.
            if _lnext(onext, e3) != e or e > e2 or e > e3:
                continue
            a, b, c = org[e], org[e2], org[e3]
            if _ccw(px, py, a, b, c):
                tris[m, 0] = a; tris[m, 1] = b; tris[m, 2] = c
                m += 1
    return tris[:m]


def triangulate(points: np.ndarray) -> np.ndarray:
    """Delaunay triangles of distinct integer points.

    Args:
        points: ``(M, 2)`` integer-valued ``(u, v)``, no duplicates.
    Returns:
        ``(T, 3)`` int64 vertex indices; empty for fewer than 3 points or collinear input.
    """
    p = np.asarray(points)
    if len(p) < 3:
        return np.zeros((0, 3), np.int64)
    px = np.ascontiguousarray(p[:, 0], np.int64)
    py = np.ascontiguousarray(p[:, 1], np.int64)
    # Sort keys of the cuts: vertical cuts split by (x, y), horizontal ones by (y, x).
    keys = np.stack([px * (1 << 24) + py, py * (1 << 24) + px])
    order = np.argsort(keys, axis=1, kind="stable")  # keys are distinct: any sort agrees
    return _triangulate(px, py, keys, np.ascontiguousarray(order, np.int64))

