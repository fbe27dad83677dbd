"""Camera, geometry pass and per-condition spectral shading of the synthetic routes.

Per frame, :func:`geometry` casts the primary rays once (visibility, normals, depth and
each pixel's reflectance spectrum); :func:`shade` then lights that geometry under one
condition (sun with shadow rays, sky, headlights, streetlights, lit windows), forms
the camera's three channel responses by integrating light x reflectance against the
sensor curves band by band, and runs the sensor model (auto exposure, shot and read
noise in electrons, gain, sRGB encoding, 8-bit quantisation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from bench.config import load_toml

from . import kernels, spectra
from .spectra import MAT
from .world import World, frame_at

CONDITIONS_FILE = Path(__file__).with_name("conditions.toml")
CAMERA_HEIGHT = 1.65  # m, as KITTI
T_FAR = 400.0  # m
KERNEL_MATS = np.array([MAT[m] for m in ("asphalt", "kerb", "grass", "concrete", "paint_white", "roof", "brick",
                                          "mortar", "frame_white", "glass", "door_wood", "tyre",
                                          "car_red", "car_blue", "plaster_green")], np.int32)


def load_conditions(path: Path | None = None) -> dict:
    """The condition table: {name: {param: value}} plus "camera"."""
    return load_toml(path or CONDITIONS_FILE)


@dataclass
class Camera:
    """Pinhole camera. width, height: pixels; fx, fy, cx, cy: pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def for_size(cls, height: int, width: int) -> Camera:
        # KITTI's 1242-wide images have fx ~ 725 px; keep that field of view.
        f = width * 725.0 / 1242.0
        return cls(width, height, f, f, width / 2.0, height / 2.0)

    def rays(self) -> np.ndarray:
        """Unit ray directions in the camera frame (x right, y down, z forward),
        (H*W, 3) float64, row-major pixel order, through pixel centres."""
        j, i = np.meshgrid(np.arange(self.width) + 0.5, np.arange(self.height) + 0.5)
        d = np.stack([(j - self.cx) / self.fx, (i - self.cy) / self.fy, np.ones_like(j)], -1).reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)


def pose(world: World, s: float, lateral: float, yaw: float = 0.0) -> np.ndarray:
    """4x4 T_world_camera of a camera at arc length s (m), lateral offset (m, + left),
    yaw offset (rad, + left), 1.65 m above the road, looking along the road."""
    p, h = frame_at(world, s, lateral)
    h = h + yaw
    fwd = np.array([math.cos(h), math.sin(h), 0.0])
    right = np.array([math.sin(h), -math.cos(h), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = right, down, fwd
    T[:3, 3] = [p[0], p[1], CAMERA_HEIGHT]
    return T


@njit(cache=True)
def _reflectance(mats, wts, basis):
    """Per-pixel reflectance spectra: sum over slots and bases of weight x basis.
    mats (P, S) int32, wts (P, S, 3), basis (M, 3, NW) -> (P, NW) float32."""
    P, S = mats.shape
    nw = basis.shape[2]
    out = np.zeros((P, nw), np.float32)
    for p in range(P):
        for s in range(S):
            for b in range(3):
                w = wts[p, s, b]
                if w != 0.0:
                    m = mats[p, s]
                    for k in range(nw):
                        out[p, k] += w * basis[m, b, k]
    return out


@dataclass
class Geometry:
    """Everything about a frame that does not depend on lighting. P = H*W pixels.

    t: (P,) ray length in m (inf = sky); prim: (P,) int32 (-2 sky, -1 ground, else
    primitive); points, normals, dirs: (P, 3) world; depth: (H, W) z-depth in m (0 = sky);
    refl: (P, 31) float32 reflectance spectra; emis: (P,) lit-window coverage;
    T_wc: (4, 4) pose.
    """

    t: np.ndarray
    prim: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    dirs: np.ndarray
    depth: np.ndarray
    refl: np.ndarray
    emis: np.ndarray
    T_wc: np.ndarray
    cam: Camera


def geometry(world: World, cam: Camera, T_wc: np.ndarray, rays_cam: np.ndarray | None = None) -> Geometry:
    """Primary visibility, normals, depth and reflectance of one frame."""
    rc = cam.rays() if rays_cam is None else rays_cam
    R = T_wc[:3, :3]
    o = T_wc[:3, 3].copy()
    dirs = np.ascontiguousarray(rc @ R.T)
    t, prim, nrm, mats, wts, emis = kernels.render_geometry(
        o, dirs, cam.fx, world.ptype, world.geo, world.cls, world.mat, world.tex, world.grid_origin,
        4.0, world.grid_shape[0], world.grid_shape[1], world.grid_start, world.grid_items, world.zmax,
        world.sd_origin, world.sd_res, world.sd, world.zones, np.int64(world.seed % 100000), KERNEL_MATS, T_FAR)
    hit = np.isfinite(t)
    tt = np.where(hit, t, 0.0)
    pts = o + tt[:, None] * dirs
    depth = (tt * rc[:, 2]).reshape(cam.height, cam.width)
    refl = _reflectance(mats, wts, spectra.basis_array())
    return Geometry(t, prim, pts, nrm, dirs, depth, refl, emis, T_wc, cam)


def sun_direction(world: World, cond: dict) -> np.ndarray:
    """Unit vector toward the sun in world coordinates, (3,) float64."""
    el = math.radians(cond["sun_elevation"])
    az = world.mean_heading + math.radians(cond["sun_azimuth"])
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _sun_disc(L: np.ndarray, n: int, radius_deg: float = 0.2) -> list[np.ndarray]:
    """``n`` unit directions spread over the solar disc around ``L`` (3,)."""
    if n <= 1:
        return [L]
    a = np.cross(L, [0.0, 0.0, 1.0])
    a = a / (np.linalg.norm(a) + 1e-12) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    b = np.cross(L, a)
    r = math.radians(radius_deg)
    out = []
    for i in range(n):
        th = 2 * math.pi * (i + 0.5) / n
        d = L + r * (math.cos(th) * a + math.sin(th) * b)
        out.append(d / np.linalg.norm(d))
    return out


def _srgb(v: np.ndarray) -> np.ndarray:
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(np.maximum(v, 0.0031308), 1 / 2.4) - 0.055)


def _radial_blur(img: np.ndarray, px: float, cam: Camera) -> np.ndarray:
    """Forward-motion blur: average of zooms about the principal point, ``px`` pixels
    of streak at the image edge. img: (H, W, 3) float32."""
    import cv2

    n = 5
    acc = np.zeros_like(img)
    for i in range(n):
        s = 1.0 + px / (cam.width / 2.0) * i / (n - 1)
        M = np.array([[s, 0, (1 - s) * cam.cx], [0, s, (1 - s) * cam.cy]], np.float64)
        acc += cv2.warpAffine(img, M, (cam.width, cam.height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return acc / n


def shade(geo: Geometry, world: World, cond: dict, camera: dict, rng: np.random.Generator,
          noise: bool = True, debug: bool = False):
    """Light one frame's geometry under one condition and run the sensor.

    cond: one entry of the condition table; camera: the "camera" table (possibly with
    overrides, e.g. sensor_sigma). Returns the (H, W, 3) uint8 sRGB image, or with
    ``debug`` a dict with also "linear" (H, W, 3) float64 sensor values in [0, 1],
    "radiance" (H, W, 3) camera response before exposure, "sun_vis" (H, W) sun
    visibility x cos, "exposure" (t_s, gain).
    """
    cam = geo.cam
    H, W = cam.height, cam.width
    P = H * W
    sens = spectra.sensors(camera["sensor_peaks"], camera["sensor_sigma"])
    hit = geo.prim > -2
    n = geo.normals
    nz = n[:, 2]
    refl = geo.refl.astype(np.float64)

    def response(spec: np.ndarray) -> np.ndarray:  # (P, 3) for a unit-luminance illuminant
        return refl @ (spec[:, None] * sens.T)

    rad = np.zeros((P, 3))
    sun_vis = np.zeros(P)
    sun_lux = float(cond.get("sun_lux", 0.0))
    sun_spec = spectra.illuminant(cond["sun_temperature"])
    sky_spec = spectra.illuminant(cond["sky_temperature"])
    if sun_lux > 0:
        L = sun_direction(world, cond)
        ndl = np.maximum(n @ L, 0.0)
        valid = hit & (ndl > 0)
        # The sun's disc (0.53 deg) gives penumbrae: average shadow rays over a few
        # fixed points of the disc.
        vis = np.zeros(P)
        dirs_sun = _sun_disc(L, int(cond.get("sun_samples", 4)))
        for Ls in dirs_sun:
            vis += kernels.shadow_rays(geo.points, n, valid, Ls, world.ptype, world.geo, world.cls, world.grid_origin,
                                       4.0, world.grid_shape[0], world.grid_shape[1], world.grid_start,
                                       world.grid_items, world.zmax, T_FAR)
        vis /= len(dirs_sun)
        sun_vis = ndl * vis
        e_sky_h = cond["sky_ratio"] * sun_lux * max(L[2], 0.0)
        e_sun_h = sun_lux * max(L[2], 0.0)
    else:
        e_sky_h = float(cond.get("sky_lux", 0.0))
        e_sun_h = 0.0
    # Sky dome seen by a Lambertian surface, plus light bounced off the ground.
    sky_view = 0.5 * (1.0 + nz)
    bounce = 0.12 * 0.5 * (1.0 - nz)
    # Interreflection from sunlit facades and road fills shadows on every surface.
    E_sun = sun_lux * sun_vis + bounce * e_sun_h + float(cond.get("bounce_fraction", 0.0)) * sun_lux
    E_sky = e_sky_h * (sky_view + bounce)
    if sun_lux > 0:
        rad += E_sun[:, None] * response(sun_spec)
    if e_sky_h > 0:
        rad += E_sky[:, None] * response(sky_spec)
    if cond.get("ambient_lux", 0.0) > 0:
        rad += (cond["ambient_lux"] * sky_view)[:, None] * response(spectra.illuminant(cond["ambient_temperature"]))
    if cond.get("headlight_cd", 0.0) > 0:
        rad += _headlights(geo, cond)[:, None] * response(spectra.illuminant(cond["headlight_temperature"]))
    if cond.get("streetlight_lux", 0.0) > 0 and len(world.lamps):
        rad += _streetlights(geo, world, cond)[:, None] * response(spectra.illuminant(cond["streetlight_spectrum"]))
    if cond.get("window_glow", 0.0) > 0:
        rad += (cond["window_glow"] * geo.emis)[:, None] * (sens @ spectra.planck(2700.0))[None, :]
    rad[~hit] = 0.0
    # Sky pixels: brighter toward the horizon and, at low sun, around the sun.
    sky = ~hit
    if sky.any():
        d = geo.dirs[sky]
        ref = sun_lux if sun_lux > 0 else float(cond.get("sky_lux", 0.0))
        lum = cond.get("sky_luminance", 0.0) * ref * (0.55 + 0.9 * (1.0 - np.clip(d[:, 2], 0, 1)) ** 3)
        srad = lum[:, None] * (sens @ sky_spec)[None, :]
        if sun_lux > 0:
            ang = np.arccos(np.clip(d @ sun_direction(world, cond), -1, 1))
            glow = 0.6 * ref * np.exp(-0.5 * (ang / 0.45) ** 2) * cond.get("sky_luminance", 0.0)
            srad += glow[:, None] * (sens @ sun_spec)[None, :]
        if cond.get("ambient_lux", 0.0) > 0:
            srad += 0.15 * cond["ambient_lux"] * (sens @ spectra.illuminant(cond["ambient_temperature"]))[None, :]
        rad[sky] = srad
    if cond.get("fog_density", 0.0) > 0:
        tr = np.exp(-cond["fog_density"] * np.where(hit, geo.t, 1e4))
        fogc = cond.get("sky_luminance", 0.0) * cond.get("sky_lux", 0.0) * 0.7 * (sens @ sky_spec)
        rad = rad * tr[:, None] + (1 - tr)[:, None] * fogc[None, :]
    rad = rad.reshape(H, W, 3)
    if cond.get("motion_blur_px", 0.0) > 0:
        rad = _radial_blur(rad.astype(np.float32), float(cond["motion_blur_px"]), cam).astype(np.float64)

    # Sensor: auto exposure to the target mean, capped by exposure time and gain.
    fw = camera["full_well_e"]
    meter = float((rad @ np.array([0.299, 0.587, 0.114])).mean())
    need = camera["target_mean"] * fw / (camera["e_per_lux_s"] * max(meter, 1e-12))
    t_exp = float(np.clip(need, camera["t_min_s"], camera["t_max_s"]))
    gain = float(np.clip(need / t_exp, 1.0, camera["gain_max"]))
    electrons = rad * (camera["e_per_lux_s"] * t_exp)
    if noise:
        electrons = rng.poisson(np.minimum(electrons, 4 * fw)).astype(np.float64)
        electrons = np.minimum(electrons, fw) + rng.normal(0.0, camera["read_noise_e"], electrons.shape)
    else:
        electrons = np.minimum(electrons, fw)
    lin = np.clip(electrons * gain / fw, 0.0, 1.0)
    img = np.round(_srgb(lin) * 255.0).astype(np.uint8)
    if debug:
        return {"rgb": img, "linear": lin, "radiance": rad, "sun_vis": sun_vis.reshape(H, W), "exposure": (t_exp, gain)}
    return img


def _headlights(geo: Geometry, cond: dict) -> np.ndarray:
    """Illuminance (lux) from two low beams 1 m below the camera, 0.75 m to each
    side and 1.5 m ahead: a cone with a sharp cut-off above the horizon, 1/r^2 and
    cos falloff. Returns (P,)."""
    T = geo.T_wc
    R = T[:3, :3]
    pitch = math.radians(cond.get("headlight_pitch", -3.0))
    axis = R @ np.array([0.0, -math.sin(pitch), math.cos(pitch)])
    half = math.radians(cond.get("headlight_half_angle", 22.0))
    out = np.zeros(geo.t.shape[0])
    hit = geo.prim > -2
    for side in (-0.75, 0.75):
        lp = T[:3, 3] + R @ np.array([side, 1.0, 1.5])
        v = geo.points - lp
        r2 = np.maximum((v * v).sum(1), 0.25)
        w = v / np.sqrt(r2)[:, None]
        ang = np.arccos(np.clip(w @ axis, -1, 1))
        prof = np.clip(1 - (ang / half) ** 2, 0, 1) ** 2
        elev = np.degrees(np.arcsin(np.clip(w[:, 2], -1, 1)))
        prof *= 0.04 + 0.96 * np.clip((0.5 - elev) / 1.5, 0, 1)  # low-beam cut-off
        cosi = np.maximum(-(geo.normals * w).sum(1), 0.0)
        out += cond["headlight_cd"] * prof * cosi / r2
    return np.where(hit, out, 0.0)


def _streetlights(geo: Geometry, world: World, cond: dict) -> np.ndarray:
    """Illuminance (lux) from downward streetlamps (no shadows), (P,)."""
    o = geo.T_wc[:3, 3]
    near = world.lamps[np.linalg.norm(world.lamps[:, :2] - o[:2], axis=1) < 90.0]
    out = np.zeros(geo.t.shape[0])
    for lp in near:
        v = geo.points - lp
        r2 = np.maximum((v * v).sum(1), 0.5)
        w = v / np.sqrt(r2)[:, None]
        down = np.clip(-w[:, 2], 0, 1)
        I = cond["streetlight_lux"] * lp[2] ** 2 * down**1.5
        out += I * np.maximum(-(geo.normals * w).sum(1), 0.0) / r2
    return np.where(geo.prim > -2, out, 0.0)
