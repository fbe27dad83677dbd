"""Procedural worlds: one street per route, built from analytic primitives.

A world is a road centreline (a smooth curve of varying curvature), a raster of
(arc length s, signed lateral offset d) used to lay out the ground (lanes, parking,
kerb, verge, sidewalk, yards), and a list of primitives (yaw-rotated boxes, vertical
cylinders, axis-aligned ellipsoids) for buildings, walls, hedges, trees, poles and
parked cars, with a 2D uniform grid over them for ray casting. World units are metres,
z up; d > 0 is left of the driving direction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .spectra import MAT

# Primitive types
BOX, CYL, ELL = 0, 1, 2
# Surface classes (select the texture function in kernels.py)
C_BUILDING, C_CAR, C_CABIN, C_POLE, C_TRUNK, C_CANOPY, C_HEDGE, C_WALL, C_TYRE = range(9)

FACADES = ["brick", "brick", "plaster_cream", "plaster_blue", "plaster_ochre", "plaster_grey", "plaster_green", "brick"]
CAR_PAINTS = ["car_red", "car_blue", "car_silver", "car_black", "car_white", "car_silver"]
GRID_CELL = 4.0  # m


@dataclass
class World:
    """Geometry of one route.

    centre: (N, 2) float64 centreline samples, 0.5 m apart; heading: (N,) rad.
    sd_origin, sd_res, sd: raster of (s, d) in metres, shape (H, W, 2) float64,
        cell (i, j) centred at sd_origin + (j, i) * sd_res.
    ptype: (P,) int32 primitive type; geo: (P, 8) float64 parameters (see kernels.py);
    cls: (P,) int32 surface class; mat: (P,) int32 main material; tex: (P, 8) float64
        texture parameters.
    grid_*: CSR cell lists of a 2D uniform grid, cell ``GRID_CELL`` m.
    lamps: (L, 3) float64 streetlight positions; zones: (8,) float64 |d| boundaries
        of the ground layout; mean_heading: rad.
    """

    seed: int
    length: float
    centre: np.ndarray
    heading: np.ndarray
    sd_origin: np.ndarray
    sd_res: float
    sd: np.ndarray
    ptype: np.ndarray
    geo: np.ndarray
    cls: np.ndarray
    mat: np.ndarray
    tex: np.ndarray
    grid_origin: np.ndarray
    grid_shape: tuple[int, int]
    grid_start: np.ndarray
    grid_items: np.ndarray
    zmax: float
    lamps: np.ndarray
    zones: np.ndarray
    mean_heading: float
    params: dict = field(default_factory=dict)


def _centreline(rng: np.random.Generator, length: float, ds: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    s = np.arange(0.0, length + ds, ds)
    # Curvature as a sum of two slow sinusoids; |kappa| stays below ~1/70 m^-1
    # so buildings of up to 18 m frontage fit the curve.
    a1, a2 = rng.uniform(0.004, 0.010), rng.uniform(0.002, 0.006)
    p1, p2 = rng.uniform(120, 260), rng.uniform(60, 120)
    f1, f2 = rng.uniform(0, 2 * np.pi, 2)
    kappa = a1 * np.sin(2 * np.pi * s / p1 + f1) + a2 * np.sin(2 * np.pi * s / p2 + f2)
    heading = rng.uniform(-np.pi, np.pi) + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    xy = np.zeros((s.size, 2))
    xy[1:, 0] = np.cumsum(0.5 * (np.cos(heading[1:]) + np.cos(heading[:-1])) * ds)
    xy[1:, 1] = np.cumsum(0.5 * (np.sin(heading[1:]) + np.sin(heading[:-1])) * ds)
    return xy, heading


def frame_at(world: World, s: float, lateral: float = 0.0) -> tuple[np.ndarray, float]:
    """Point (2,) at arc length ``s`` and lateral offset ``lateral`` (m), and the heading (rad)."""
    ds = world.params["ds"]
    i = np.clip(s / ds, 0, len(world.heading) - 1.001)
    i0 = int(i)
    f = i - i0
    p = world.centre[i0] * (1 - f) + world.centre[i0 + 1] * f
    h = world.heading[i0] * (1 - f) + world.heading[i0 + 1] * f
    n = np.array([-np.sin(h), np.cos(h)])
    return p + lateral * n, float(h)


def build_world(seed: int, length: float) -> World:
    """Generate the world of one route: deterministic in (seed, length)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7331]))
    ds = 0.5
    centre, heading = _centreline(rng, length, ds)

    lane = 3.5
    parking = rng.uniform(2.0, 2.4)
    kerb_w = 0.18
    verge = [rng.choice([0.0, rng.uniform(1.2, 2.5)]) for _ in range(2)]
    walk = rng.uniform(2.0, 3.2)
    # |d| boundaries, per side (index 0: right d<0, 1: left d>0):
    # lanes | parking | kerb | verge | sidewalk | yard
    zones = np.zeros(8)
    zones[0] = lane
    zones[1] = lane + parking
    zones[2] = zones[1] + kerb_w
    zones[3] = zones[2] + verge[0]
    zones[4] = zones[3] + walk
    zones[5] = zones[2] + verge[1]
    zones[6] = zones[5] + walk
    zones[7] = rng.uniform(0.0, 1.0)  # texture phase

    prims: list[tuple] = []  # (ptype, geo(8), cls, mat, tex(8))

    def at(s, d):
        p, h = frame_at_raw(centre, heading, ds, s, d)
        return p, h

    def add(ptype, geo, cls, mat, tex=None):
        g = np.zeros(8)
        g[: len(geo)] = geo
        t = np.zeros(8)
        if tex is not None:
            t[: len(tex)] = tex
        prims.append((ptype, g, cls, mat, t))

    lamps = []
    for side_i, side in enumerate((-1.0, 1.0)):
        walk_out = zones[4] if side < 0 else zones[6]
        zones[3] if side < 0 else zones[5]
        s = rng.uniform(0.0, 6.0)
        while s < length - 4:
            r = rng.uniform()
            if r < 0.72:  # building
                w = rng.uniform(7.0, 18.0)
                hclass = rng.uniform()
                h = rng.uniform(3.5, 6.5) if hclass < 0.5 else (rng.uniform(7, 11) if hclass < 0.87 else rng.uniform(12, 15))
                depth = rng.uniform(8, 14)
                setback = rng.uniform(0.3, 4.5)
                sc = min(s + w / 2, length - w / 2)
                p, hd = at(sc, side * (walk_out + setback + depth / 2))
                fac = FACADES[rng.integers(len(FACADES))]
                floor_h = rng.uniform(2.8, 3.4)
                period = rng.uniform(2.4, 3.8)
                win_w = rng.uniform(0.9, min(1.6, period - 0.7))
                win_h = rng.uniform(1.2, 1.7)
                sill = rng.uniform(0.8, 1.0)
                door_u = rng.uniform(1.0, max(1.5, w - 2.5))
                add(BOX, (p[0], p[1], h / 2, w / 2, depth / 2, h / 2, hd), C_BUILDING, MAT[fac],
                    (floor_h, period, win_w, win_h, sill, rng.uniform(0, 1e4), door_u, rng.uniform(0.5, 1.5)))
                # Front yard: hedge or low wall along part of the lot.
                if setback > 1.6 and rng.uniform() < 0.6:
                    hh = rng.uniform(0.6, 1.3)
                    lw = w * rng.uniform(0.4, 0.9)
                    p2, hd2 = at(sc + rng.uniform(-1, 1), side * (walk_out + 0.35))
                    if rng.uniform() < 0.5:
                        add(BOX, (p2[0], p2[1], hh / 2, lw / 2, 0.3, hh / 2, hd2), C_HEDGE, MAT["hedge"], (rng.uniform(0, 1e4),))
                    else:
                        wm = MAT["brick"] if rng.uniform() < 0.5 else MAT["concrete"]
                        add(BOX, (p2[0], p2[1], hh / 2, lw / 2, 0.15, hh / 2, hd2), C_WALL, wm, (rng.uniform(0, 1e4),))
                gap = 0.0 if rng.uniform() < 0.12 else rng.uniform(3.0, 14.0)
                s += w + gap
            else:  # open lot with trees
                w = rng.uniform(6.0, 16.0)
                for _ in range(rng.integers(1, 3)):
                    ts = s + rng.uniform(1, w - 1)
                    _tree(add, rng, *at(ts, side * (walk_out + rng.uniform(1.5, 6.0))))
                s += w
        # Street trees on the verge, streetlights at the kerb.
        if verge[side_i] > 0:
            s = rng.uniform(3, 12)
            while s < length - 2:
                _tree(add, rng, *at(s, side * (zones[2] + verge[side_i] / 2)), small=True)
                s += rng.uniform(9, 20)
        s = rng.uniform(5, 30)
        while s < length - 2:
            p, hd = at(s, side * (zones[2] + 0.45))
            pole_h = 7.0
            add(CYL, (p[0], p[1], 0.0, pole_h, 0.09), C_POLE, MAT["metal"])
            # arm toward the road
            pa, _ = at(s, side * (zones[2] + 0.45 - 0.9))
            add(BOX, (pa[0], pa[1], pole_h - 0.1, 0.06, 0.95, 0.08, hd + np.pi / 2), C_POLE, MAT["metal"])
            pl, _ = at(s, side * (zones[2] + 0.45 - 1.7))
            lamps.append((pl[0], pl[1], pole_h - 0.25))
            s += rng.uniform(28, 40)
        # Parked cars.
        s = rng.uniform(2, 10)
        while s < length - 5:
            if rng.uniform() < 0.55:
                _car(add, rng, *at(s + 2.2, side * (zones[0] + parking / 2 + rng.uniform(-0.1, 0.1))))
                s += rng.uniform(4.8, 6.5)
            else:
                s += rng.uniform(5, 14)

    ptype = np.array([p[0] for p in prims], np.int32)
    geo = np.stack([p[1] for p in prims])
    cls = np.array([p[2] for p in prims], np.int32)
    mat = np.array([p[3] for p in prims], np.int32)
    tex = np.stack([p[4] for p in prims])

    # Raster of (s, d) for the ground layout.
    lo = centre.min(0) - 45.0
    hi = centre.max(0) + 45.0
    res = 0.5
    nx_, ny_ = int(np.ceil((hi[0] - lo[0]) / res)) + 1, int(np.ceil((hi[1] - lo[1]) / res)) + 1
    gx, gy = np.meshgrid(lo[0] + res * np.arange(nx_), lo[1] + res * np.arange(ny_))
    from scipy.spatial import cKDTree

    tree = cKDTree(centre)
    q = np.stack([gx.ravel(), gy.ravel()], 1)
    _, idx = tree.query(q)
    t = np.stack([np.cos(heading[idx]), np.sin(heading[idx])], 1)
    rel = q - centre[idx]
    sgrid = idx * ds + (rel * t).sum(1)
    dgrid = rel[:, 0] * -t[:, 1] + rel[:, 1] * t[:, 0]
    sd = np.stack([sgrid, dgrid], 1).reshape(ny_, nx_, 2)

    gstart, gitems, gshape = _grid(ptype, geo, lo, hi)
    zmax = float(max(_top(ptype[i], geo[i]) for i in range(len(ptype)))) + 0.1
    mh = float(np.arctan2(centre[-1, 1] - centre[0, 1], centre[-1, 0] - centre[0, 0]))
    return World(seed=seed, length=length, centre=centre, heading=heading, sd_origin=lo, sd_res=res, sd=sd,
                 ptype=ptype, geo=geo, cls=cls, mat=mat, tex=tex, grid_origin=lo, grid_shape=gshape,
                 grid_start=gstart, grid_items=gitems, zmax=zmax, lamps=np.array(lamps, float).reshape(-1, 3),
                 zones=zones, mean_heading=mh, params={"ds": ds, "lane": lane})


def frame_at_raw(centre, heading, ds, s, d):
    i = float(np.clip(s / ds, 0, len(heading) - 1.001))
    i0 = int(i)
    f = i - i0
    p = centre[i0] * (1 - f) + centre[i0 + 1] * f
    h = heading[i0] * (1 - f) + heading[i0 + 1] * f
    return p + d * np.array([-np.sin(h), np.cos(h)]), float(h)


def _tree(add, rng, p, hd, small=False):
    trunk_h = rng.uniform(1.8, 3.0) if small else rng.uniform(2.0, 4.0)
    r = rng.uniform(1.3, 2.2) if small else rng.uniform(1.8, 3.2)
    add(CYL, (p[0], p[1], 0.0, trunk_h + 0.5 * r, rng.uniform(0.12, 0.25)), C_TRUNK, MAT["bark"], (rng.uniform(0, 1e4),))
    add(ELL, (p[0], p[1], trunk_h + 0.8 * r, r, r * rng.uniform(0.85, 1.15), r * rng.uniform(0.8, 1.2)), C_CANOPY,
        MAT["foliage"], (rng.uniform(0, 1e4),))


def _car(add, rng, p, hd):
    if rng.uniform() < 0.5:
        hd = hd + np.pi
    paint = MAT[CAR_PAINTS[rng.integers(len(CAR_PAINTS))]]
    L, W = rng.uniform(3.9, 4.7), rng.uniform(1.7, 1.9)
    seedv = rng.uniform(0, 1e4)
    c, s_ = np.cos(hd), np.sin(hd)
    add(BOX, (p[0], p[1], 0.2, L / 2 - 0.5, W / 2 - 0.08, 0.2, hd), C_TYRE, MAT["tyre"], (seedv,))
    add(BOX, (p[0], p[1], 0.72, L / 2, W / 2, 0.32, hd), C_CAR, paint, (seedv,))
    off = rng.uniform(-0.4, 0.1)
    add(BOX, (p[0] + off * c, p[1] + off * s_, 1.27, L * 0.28, W / 2 - 0.1, 0.23, hd), C_CABIN, paint, (seedv,))


def _top(pt, g):
    if pt == BOX:
        return g[2] + g[5]
    if pt == CYL:
        return g[3]
    return g[2] + g[5]


def _footprint(pt, g):
    """2D bounding box (xmin, ymin, xmax, ymax) of a primitive."""
    if pt == BOX:
        c, s = abs(np.cos(g[6])), abs(np.sin(g[6]))
        ex, ey = c * g[3] + s * g[4], s * g[3] + c * g[4]
        return g[0] - ex, g[1] - ey, g[0] + ex, g[1] + ey
    if pt == CYL:
        return g[0] - g[4], g[1] - g[4], g[0] + g[4], g[1] + g[4]
    return g[0] - g[3], g[1] - g[4], g[0] + g[3], g[1] + g[4]


def _grid(ptype, geo, lo, hi):
    nx = int(np.ceil((hi[0] - lo[0]) / GRID_CELL))
    ny = int(np.ceil((hi[1] - lo[1]) / GRID_CELL))
    cells: list[list[int]] = [[] for _ in range(nx * ny)]
    for i in range(len(ptype)):
        x0, y0, x1, y1 = _footprint(ptype[i], geo[i])
        i0, i1 = int(np.clip((x0 - lo[0]) // GRID_CELL, 0, nx - 1)), int(np.clip((x1 - lo[0]) // GRID_CELL, 0, nx - 1))
        j0, j1 = int(np.clip((y0 - lo[1]) // GRID_CELL, 0, ny - 1)), int(np.clip((y1 - lo[1]) // GRID_CELL, 0, ny - 1))
        for j in range(j0, j1 + 1):
            for ii in range(i0, i1 + 1):
                cells[j * nx + ii].append(i)
    start = np.zeros(nx * ny + 1, np.int64)
    start[1:] = np.cumsum([len(c) for c in cells])
    items = np.array([i for c in cells for i in c], np.int64)
    return start, items, (ny, nx)
