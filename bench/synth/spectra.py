"""Spectral quantities of the synthetic renderer: wavelengths, black bodies,
material reflectances and camera sensitivities.

Everything is sampled on ``WAVELENGTHS`` (31 bands, 400-700 nm, 10 nm apart).
Shading (``bench.synth.render.shade``) multiplies each pixel's reflectance spectrum (a
non-negative mix of its material's three basis spectra) by each illuminant's spectrum
band by band and integrates against the three sensor curves: colour comes from the
spectra, not from an RGB approximation.
"""

from __future__ import annotations

import numpy as np

WAVELENGTHS = np.arange(400.0, 701.0, 10.0)  # (31,) float64, nm
_H, _C, _K = 6.62607015e-34, 2.99792458e8, 1.380649e-23


def _gauss(mu: float, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * ((WAVELENGTHS - mu) / sigma) ** 2)


# Rough photopic luminosity curve, used to normalise illuminants to "lux".
V_LAMBDA = _gauss(557.0, 46.0)


def planck(temperature_k: float) -> np.ndarray:
    """Black-body spectral radiance at ``temperature_k``, normalised so that its
    luminance (integral against ``V_LAMBDA``) is 1. Returns (31,) float64."""
    lam = WAVELENGTHS * 1e-9
    b = 2 * _H * _C**2 / lam**5 / np.expm1(_H * _C / (lam * _K * temperature_k))
    return b / float(b @ V_LAMBDA)


def sodium() -> np.ndarray:
    """High-pressure-sodium-like lamp: a broad 589 nm peak with a weak 2000 K
    continuum, luminance-normalised. Returns (31,) float64."""
    s = _gauss(590.0, 18.0) + 0.25 * _gauss(570.0, 40.0) + 0.15 * planck(2000.0) / planck(2000.0).max()
    return s / float(s @ V_LAMBDA)


def illuminant(spec: str | float) -> np.ndarray:
    """``"sodium"`` or a colour temperature in kelvin -> (31,) spectrum."""
    if isinstance(spec, str):
        if spec == "sodium":
            return sodium()
        return planck(float(spec))
    return planck(float(spec))


def _refl(base: float, bumps: list[tuple[float, float, float]], edge: tuple[float, float, float] | None = None) -> np.ndarray:
    """base + sum of Gaussian bumps (amplitude, centre nm, sigma nm) + an optional
    logistic edge (amplitude, centre nm, width nm), clipped to [0.01, 0.95]."""
    r = np.full_like(WAVELENGTHS, base)
    for a, mu, s in bumps:
        r = r + a * _gauss(mu, s)
    if edge is not None:
        a, mu, w = edge
        r = r + a / (1 + np.exp(-(WAVELENGTHS - mu) / w))
    return np.clip(r, 0.01, 0.95)


# Each material has three basis reflectances: the typical curve and two variants
# (lightness and chroma differ), mixed per texel by texture noise.
MATERIALS: dict[str, list[np.ndarray]] = {
    "asphalt": [_refl(0.075, [], (0.02, 600, 40)), _refl(0.055, [(0.01, 470, 40)]), _refl(0.10, [], (0.04, 580, 50))],
    "paint_white": [_refl(0.70, [], (0.05, 450, 20)), _refl(0.62, [], (0.12, 520, 30)), _refl(0.55, [], (0.05, 560, 40))],
    "concrete": [_refl(0.26, [], (0.08, 560, 60)), _refl(0.22, [(0.04, 480, 50)]), _refl(0.30, [], (0.14, 590, 40))],
    "kerb": [_refl(0.33, [], (0.05, 560, 60)), _refl(0.25, []), _refl(0.38, [], (0.06, 600, 50))],
    "grass": [_refl(0.03, [(0.11, 550, 28)], (0.35, 705, 8)), _refl(0.04, [(0.10, 565, 35), (0.06, 610, 30)], (0.25, 705, 8)), _refl(0.02, [(0.07, 545, 25)], (0.30, 705, 8))],
    "foliage": [_refl(0.025, [(0.08, 550, 25)], (0.30, 705, 8)), _refl(0.03, [(0.08, 560, 30), (0.04, 600, 25)], (0.25, 705, 8)), _refl(0.02, [(0.05, 540, 22)], (0.25, 705, 8))],
    "bark": [_refl(0.05, [], (0.12, 600, 35)), _refl(0.04, [], (0.07, 620, 40)), _refl(0.07, [], (0.13, 580, 45))],
    "brick": [_refl(0.07, [], (0.30, 590, 18)), _refl(0.09, [(0.05, 560, 30)], (0.32, 575, 20)), _refl(0.05, [], (0.18, 610, 25))],
    "mortar": [_refl(0.40, [], (0.05, 550, 60)), _refl(0.35, []), _refl(0.45, [], (0.05, 580, 60))],
    "plaster_cream": [_refl(0.45, [], (0.25, 530, 30)), _refl(0.40, [], (0.20, 550, 35)), _refl(0.50, [], (0.22, 520, 30))],
    "plaster_blue": [_refl(0.30, [(0.22, 470, 45)]), _refl(0.25, [(0.18, 480, 50)]), _refl(0.35, [(0.20, 460, 40)])],
    "plaster_ochre": [_refl(0.12, [], (0.45, 555, 22)), _refl(0.10, [], (0.40, 565, 25)), _refl(0.15, [], (0.42, 545, 22))],
    "plaster_grey": [_refl(0.32, []), _refl(0.27, [(0.03, 470, 40)]), _refl(0.36, [], (0.04, 580, 40))],
    "plaster_green": [_refl(0.15, [(0.25, 530, 45)]), _refl(0.12, [(0.22, 520, 40)]), _refl(0.18, [(0.22, 545, 45)])],
    "glass": [_refl(0.06, [(0.02, 500, 50)]), _refl(0.05, [(0.02, 470, 40)]), _refl(0.08, [(0.02, 520, 50)])],
    "frame_white": [_refl(0.75, []), _refl(0.68, [], (0.04, 560, 40)), _refl(0.80, [])],
    "door_wood": [_refl(0.05, [], (0.20, 590, 30)), _refl(0.04, [], (0.15, 610, 30)), _refl(0.06, [], (0.25, 580, 30))],
    "roof": [_refl(0.10, [], (0.06, 600, 40)), _refl(0.08, []), _refl(0.13, [], (0.08, 600, 40))],
    "car_red": [_refl(0.04, [], (0.55, 600, 12)), _refl(0.05, [], (0.50, 610, 12)), _refl(0.03, [], (0.45, 595, 12))],
    "car_blue": [_refl(0.04, [(0.30, 460, 30)]), _refl(0.03, [(0.25, 470, 30)]), _refl(0.05, [(0.28, 455, 28)])],
    "car_silver": [_refl(0.45, [], (0.04, 550, 60)), _refl(0.40, []), _refl(0.50, [], (0.03, 560, 50))],
    "car_black": [_refl(0.04, []), _refl(0.035, [(0.01, 470, 40)]), _refl(0.05, [])],
    "car_white": [_refl(0.72, [], (0.03, 440, 20)), _refl(0.66, []), _refl(0.76, [])],
    "metal": [_refl(0.25, [], (0.04, 560, 60)), _refl(0.20, []), _refl(0.30, [], (0.03, 560, 60))],
    "tyre": [_refl(0.035, []), _refl(0.03, []), _refl(0.04, [])],
    "hedge": [_refl(0.02, [(0.07, 545, 24)], (0.28, 705, 8)), _refl(0.025, [(0.07, 560, 30)], (0.22, 705, 8)), _refl(0.02, [(0.05, 540, 22)], (0.22, 705, 8))],
}
MATERIAL_NAMES: list[str] = list(MATERIALS)
MAT = {name: i for i, name in enumerate(MATERIAL_NAMES)}  # name -> integer id used by the kernels


def basis_array() -> np.ndarray:
    """All basis reflectances, (n_materials, 3, 31) float64."""
    return np.stack([np.stack(MATERIALS[m]) for m in MATERIAL_NAMES])


def sensors(peaks: list[float] | tuple[float, ...], sigma: float) -> np.ndarray:
    """Gaussian camera sensitivities, (3, 31) float64, each normalised so that a
    white surface under an equal-luminance 6500 K black body gives equal response."""
    s = np.stack([_gauss(p, sigma) for p in peaks])
    w = planck(6500.0)
    return s / (s @ w)[:, None]


def theory_alpha(peaks: list[float] | tuple[float, ...]) -> tuple[float, float]:
    """(alpha, beta) of the seed's Eq. 1-2 for sensor peak wavelengths
    (lambda_R, lambda_G, lambda_B): 1/l2 = alpha/l1 + beta/l3, beta = 1 - alpha."""
    l1, l2, l3 = peaks
    alpha = (1 / l2 - 1 / l3) / (1 / l1 - 1 / l3)
    return float(alpha), float(1 - alpha)


def theory_weights(peaks: list[float] | tuple[float, ...]) -> np.ndarray:
    """SumLog weights (w_R, w_G, w_B) of Eq. 1 (log G - alpha log R - beta log B),
    L1-normalised. Returns (3,) float64."""
    a, b = theory_alpha(peaks)
    w = np.array([-a, 1.0, -b])
    return w / np.abs(w).sum()
