"""Spectral colour: CIE 1931 2° observer, a 5778 K blackbody sun, scene-linear Rec.709.

A spectral halo map is rendered at a few wavelengths; each wavelength stands for a band of
the spectrum, and the RGB colour of the map is ``Σ_i p_i · w_i`` with the per-band weights
from :func:`spectral_rgb_weights`.

Choices (state them where the maps are used):

- **Bands.** The spectrum is cut to the ice index table's range, 390–780 nm
  (:func:`.ice.wavelength_range_nm`): light outside it is not rendered. The CIE observer
  sees little there (for the 5778 K sun, 0.001 % of Y, 0.03 % of X and 0.13 % of Z lie
  outside 390–780 nm; the sun's xy moves by 2·10⁻⁴), so the cut is a small, stated colour
  shift, not a silent one. Each wavelength
  represents its Voronoi cell of [390, 780] nm (boundaries halfway between neighbours).
- **Sun.** A 5778 K Planck blackbody (the Sun's effective temperature); no atmosphere.
- **Colour space.** Blender's scene-linear Rec.709: ITU-R BT.709 primaries, D65 white,
  no transfer curve (:data:`XYZ_TO_REC709`).
- **White balance.** Each RGB channel is divided by its sum over the bands, so the sun itself
  (summed over all bands) is R = G = B and a wavelength-flat phase function ``p`` comes out
  exactly grey, ``R = G = B = p`` (DESIGN §1 "Maps on disk"). This is a per-channel
  (von Kries-type) scaling in RGB, the same operation as a camera's white balance on the sun.
  Saturated spectral colours lie outside the Rec.709 gamut, so single bands have negative
  components; mixtures of neighbouring bands (any real halo pixel) are mostly inside.

References
----------
CIE 015:2018, Colorimetry, 4th ed. (CIE 1931 2° standard observer, 5 nm table).
ITU-R BT.709-6 (2015), primaries and D65 white point; IEC 61966-2-1:1999 (sRGB), §5.2.
M. Planck (1901), Ann. Phys. 4, 553.
"""

from __future__ import annotations

import math
from functools import lru_cache
from importlib import resources

import numpy as np

from . import ice
from .optics import minimum_deviation_rad

#: Planck constant (J s), speed of light (m/s), Boltzmann constant (J/K): exact SI 2019.
PLANCK_H = 6.62607015e-34
SPEED_OF_LIGHT = 299792458.0
BOLTZMANN_K = 1.380649e-23
#: Effective temperature of the Sun, K.
SUN_TEMPERATURE_K = 5778.0
#: Integration step of the band integrals, nm (the CMF table is linear between 5 nm knots).
BAND_STEP_NM = 0.05

#: ITU-R BT.709 primaries and D65 white, CIE xy chromaticities.
REC709_PRIMARIES_XY = np.array([[0.64, 0.33], [0.30, 0.60], [0.15, 0.06]])
D65_WHITE_XY = np.array([0.3127, 0.3290])


def _xy_to_xyz(xy):
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([x / y, np.ones_like(x), (1.0 - x - y) / y], axis=-1)


def rgb_to_xyz_matrix(primaries_xy, white_xy):
    """Linear RGB → XYZ matrix of an RGB space from its primaries and white point.

    Parameters
    ----------
    primaries_xy : array_like, shape (3, 2)
        CIE xy of the R, G, B primaries.
    white_xy : array_like, shape (2,)
        CIE xy of the white point (RGB = 1, 1, 1 maps to Y = 1).

    Returns
    -------
    ndarray, shape (3, 3)

    Notes
    -----
    Columns are the primaries' XYZ (Y = 1) scaled by ``S = P⁻¹ W`` so that white is
    ``(1, 1, 1)`` (SMPTE RP 177-1993).
    """
    P = _xy_to_xyz(np.asarray(primaries_xy, dtype=float)).T
    W = _xy_to_xyz(np.asarray(white_xy, dtype=float))
    return P * np.linalg.solve(P, W)[None, :]


#: CIE XYZ → Blender scene-linear Rec.709 (BT.709 primaries, D65 white), shape (3, 3).
XYZ_TO_REC709 = np.linalg.inv(rgb_to_xyz_matrix(REC709_PRIMARIES_XY, D65_WHITE_XY))
XYZ_TO_REC709.setflags(write=False)


@lru_cache(maxsize=1)
def _cmf_table_CIE1931():
    text = resources.files(__package__).joinpath("data/cie1931_2deg_cmf_5nm.csv").read_text()
    rows = [line.split(",") for line in text.splitlines() if line and line[0].isdigit()]
    data = np.array(rows, dtype=float)
    data.setflags(write=False)
    return data[:, 0], data[:, 1:]


def cie1931_cmf(wavelength_nm):
    """CIE 1931 2° colour-matching functions, linear between the 5 nm table knots.

    Parameters
    ----------
    wavelength_nm : array_like, shape (...)
        Wavelengths in nm, within the table's 360–830 nm.

    Returns
    -------
    ndarray, shape (..., 3)
        ``(x̄, ȳ, z̄)``.
    """
    wl, cmf = _cmf_table_CIE1931()
    x = _check_wavelengths(wavelength_nm, wl[0], wl[-1], "the CIE 1931 table")
    return np.stack([np.interp(x, wl, cmf[:, k]) for k in range(3)], axis=-1)


def blackbody_spectral_radiance(wavelength_nm, temperature_k=SUN_TEMPERATURE_K):
    """Planck's law: spectral radiance of a blackbody per unit wavelength.

    Parameters
    ----------
    wavelength_nm : float or array_like
        Vacuum wavelength, nm (> 0).
    temperature_k : float
        Temperature, K (> 0). Default: the Sun's 5778 K.

    Returns
    -------
    ndarray
        ``B_λ = 2 h c² / λ⁵ / (exp(h c / (λ k T)) − 1)`` in W m⁻² sr⁻¹ nm⁻¹.
    """
    lam = np.asarray(wavelength_nm, dtype=float)
    if not np.all(np.isfinite(lam)) or np.any(lam <= 0):
        raise ValueError(f"wavelength_nm must be finite and > 0, got {wavelength_nm!r}")
    t = float(temperature_k)
    if not np.isfinite(t) or t <= 0:
        raise ValueError(f"temperature_k must be finite and > 0, got {temperature_k!r}")
    lam_m = lam * 1e-9
    x = PLANCK_H * SPEED_OF_LIGHT / (lam_m * BOLTZMANN_K * t)
    return 2.0 * PLANCK_H * SPEED_OF_LIGHT**2 / lam_m**5 / np.expm1(x) * 1e-9


def _check_wavelengths(wavelength_nm, lo, hi, what):
    x = np.asarray(wavelength_nm, dtype=float)
    bad = ~np.isfinite(x) | (x < lo) | (x > hi)
    if np.any(bad):
        raise ValueError(
            f"wavelength_nm {np.atleast_1d(x)[np.atleast_1d(bad)][0]!r} is outside {what} ({lo:g}-{hi:g} nm)"
        )
    return x


def spread_wavelengths_nm(count):
    """Centres of ``count`` equal bands over the ice index range (390–780 nm).

    Parameters
    ----------
    count : int
        Number of wavelengths, ≥ 1.

    Returns
    -------
    ndarray, shape (count,)
        ``λ_i = λ_min + (i + ½)(λ_max − λ_min)/count``, nm, ascending.
    """
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    lo, hi = ice.wavelength_range_nm()
    return lo + (np.arange(int(count)) + 0.5) * (hi - lo) / int(count)


def band_edges_nm(wavelength_nm):
    """Voronoi band edges of wavelengths over the index range.

    Parameters
    ----------
    wavelength_nm : array_like, shape (N,)
        Distinct wavelengths within 390–780 nm, any order.

    Returns
    -------
    lower, upper : ndarray, shape (N,)
        Band limits, nm, in the input order: halfway to the neighbouring wavelengths, and
        the range ends for the shortest and longest.
    """
    lo, hi = ice.wavelength_range_nm()
    lam = np.asarray(wavelength_nm, dtype=float)
    if lam.ndim != 1 or lam.size == 0:
        raise ValueError(f"wavelength_nm must be a non-empty 1-D list, got shape {lam.shape}")
    _check_wavelengths(lam, lo, hi, "the ice index table")
    order = np.argsort(lam, kind="stable")
    s = lam[order]
    if np.any(np.diff(s) == 0):
        raise ValueError(f"wavelength_nm must not repeat a value, got {lam.tolist()}")
    mid = 0.5 * (s[1:] + s[:-1])
    lower = np.empty_like(s)
    upper = np.empty_like(s)
    lower[order] = np.concatenate([[lo], mid])
    upper[order] = np.concatenate([mid, [hi]])
    return lower, upper


@lru_cache(maxsize=4)
def _cumulative_sun_xyz(temperature_k):
    """Cumulative ∫ B_λ(T) (x̄, ȳ, z̄) dλ on a fine grid over the index range."""
    lo, hi = ice.wavelength_range_nm()
    n = int(round((hi - lo) / BAND_STEP_NM))
    grid = np.linspace(lo, hi, n + 1)
    f = blackbody_spectral_radiance(grid, temperature_k)[:, None] * cie1931_cmf(grid)
    cum = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(grid)[:, None], axis=0)])
    return grid, cum


def band_xyz(wavelength_nm, temperature_k=SUN_TEMPERATURE_K):
    """CIE XYZ of the sun's light in each wavelength's band (not white balanced).

    Parameters
    ----------
    wavelength_nm : array_like, shape (N,)
        Distinct wavelengths in 390–780 nm.
    temperature_k : float
        Blackbody temperature of the sun, K.

    Returns
    -------
    ndarray, shape (N, 3)
        ``∫_band B_λ(T) (x̄, ȳ, z̄) dλ`` in W m⁻² sr⁻¹ (trapezoid rule on a
        :data:`BAND_STEP_NM` grid of the linearly interpolated 5 nm CMF table).
    """
    lower, upper = band_edges_nm(wavelength_nm)
    grid, cum = _cumulative_sun_xyz(float(temperature_k))
    at = lambda x: np.stack([np.interp(x, grid, cum[:, k]) for k in range(3)], axis=-1)  # noqa: E731
    return at(upper) - at(lower)


def spectral_rgb_weights(wavelength_nm, temperature_k=SUN_TEMPERATURE_K):
    """Rec.709 weights that turn per-wavelength maps into a white-balanced RGB map.

    Parameters
    ----------
    wavelength_nm : array_like, shape (N,)
        Distinct wavelengths in 390–780 nm, any order (each stands for its Voronoi band).
    temperature_k : float
        Blackbody temperature of the sun, K.

    Returns
    -------
    ndarray, shape (N, 3)
        ``w[i, c]``: ``rgb_c = Σ_i w[i, c] · p_i``. Each column sums to 1, so a flat
        ``p_i = p`` gives ``R = G = B = p`` (white balanced to the sun over 390–780 nm).

    Notes
    -----
    ``w[i] = M · XYZ_i / Σ_j (M · XYZ_j)`` per channel, with ``M`` = :data:`XYZ_TO_REC709`
    and ``XYZ_i`` from :func:`band_xyz`. Components can be negative (spectral colours are
    outside the Rec.709 gamut).
    """
    rgb = band_xyz(wavelength_nm, temperature_k) @ XYZ_TO_REC709.T
    return rgb / rgb.sum(axis=0, keepdims=True)


_erf = np.frompyfunc(math.erf, 1, 1)


def ring_edge_colour_error(
    counts, reference_count=64, disk_diameter_rad=np.radians(0.53), apex_rad=np.radians(60.0), bin_rad=np.radians(0.01)
):
    """Colour error of a dispersive halo edge rendered with few wavelengths.

    A model of the 22° halo's inner edge: per wavelength the radial profile is the caustic
    ``(θ − D_min(λ))^(−1/2) · exp(−(θ − D_min)/2°)`` beyond the minimum deviation
    ``D_min = 2 asin(n(λ) sin(A/2)) − A`` (WB2008 ice), averaged over ``bin_rad`` bins (in
    closed form, erf) and blurred by the solar disk's 1-D chord profile. The RGB profile is
    ``Σ_i w_i p_i`` with :func:`spectral_rgb_weights`.

    Parameters
    ----------
    counts : sequence of int
        Numbers of wavelengths to test (each spread by :func:`spread_wavelengths_nm`).
    reference_count : int
        The wavelength count taken as the converged answer.
    disk_diameter_rad : float
        Solar disk diameter, radians.
    apex_rad : float
        Prism apex angle (60° for the 22° halo, 90° for the 46°).
    bin_rad : float
        Radial bin width, radians (0.01° resolves the edge; 0.25° is the standard metric's
        pixel).

    Returns
    -------
    dict of int -> dict
        For each count: ``"l1"`` = ``Σ|rgb − ref| / Σ|ref|`` over the three channels and
        ``θ`` from 3° inside the red edge to 5° outside the violet one; ``"max"`` = max |rgb − ref| over the peak of the reference's luminance-ish
        mean ``(R + G + B)/3``.
    """
    step = float(bin_rad)
    lo_nm, hi_nm = ice.wavelength_range_nm()
    dmin_range = minimum_deviation_rad(apex_rad, ice.refractive_index_Warren2008(np.array([hi_nm, lo_nm])))
    theta = np.arange(dmin_range[0] - np.radians(3.0), dmin_range[1] + np.radians(5.0), step)
    edges = np.concatenate([theta - step / 2, [theta[-1] + step / 2]])
    tau = np.radians(2.0)

    def profile(count):
        lam = spread_wavelengths_nm(count)
        dmin = minimum_deviation_rad(apex_rad, ice.refractive_index_Warren2008(lam))
        x = np.maximum(edges[None, :] - dmin[:, None], 0.0)
        cum = math.sqrt(math.pi * tau) * _erf(np.sqrt(x / tau))
        binned = np.diff(cum.astype(float), axis=1) / step  # (N, bins) bin means
        rho = 0.5 * disk_diameter_rad
        s = np.arange(-np.ceil(rho / step), np.ceil(rho / step) + 1) * step
        kern = np.sqrt(np.maximum(rho * rho - s * s, 0.0))
        if kern.sum() > 0:
            kern /= kern.sum()
            binned = np.stack([np.convolve(b, kern, mode="same") for b in binned])
        return spectral_rgb_weights(lam).T @ binned  # (3, bins)

    ref = profile(reference_count)
    peak = ref.mean(axis=0).max()
    out = {}
    for n in counts:
        diff = np.abs(profile(int(n)) - ref)
        out[int(n)] = {"l1": float(diff.sum() / np.abs(ref).sum()), "max": float(diff.max() / peak)}
    return out
