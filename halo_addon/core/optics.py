"""Interface optics: Snell refraction, unpolarised Fresnel reflectance, total internal reflection.

All functions are vectorised over leading array dimensions. Directions are unit travel
vectors; ``normal`` is the unit normal of the interface on the side the light comes from
*or* goes to — only ``|cos|`` matters for Fresnel, and refraction uses the sign of
``d·normal`` to orient itself.
"""

from __future__ import annotations

import numpy as np


def fresnel_reflectance(cos_i, n_ratio):
    """Unpolarised Fresnel power reflectance.

    Parameters
    ----------
    cos_i : array_like
        Cosine of the angle of incidence, in [0, 1].
    n_ratio : float or array_like
        ``n_transmitted / n_incident`` (1.31 entering ice from air, 1/1.31 leaving it).

    Returns
    -------
    ndarray
        ``R = (R_s + R_p) / 2``; 1 where the light is totally internally reflected. The
        transmittance of a lossless interface is ``T = 1 - R``.

    Notes
    -----
    ``R_s = ((cos i - m cos t)/(cos i + m cos t))²``, ``R_p = ((m cos i - cos t)/(m cos i + cos t))²``
    with ``m = n_ratio`` and ``cos t = sqrt(1 - (1 - cos² i)/m²)`` (Born & Wolf §1.5).
    """
    ci = np.clip(np.asarray(cos_i, dtype=float), 0.0, 1.0)
    m = np.asarray(n_ratio, dtype=float)
    sin2_t = (1.0 - ci * ci) / (m * m)
    tir = sin2_t >= 1.0
    ct = np.sqrt(np.clip(1.0 - sin2_t, 0.0, 1.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = ((ci - m * ct) / (ci + m * ct)) ** 2
        rp = ((m * ci - ct) / (m * ci + ct)) ** 2
    r = 0.5 * (rs + rp)
    r = np.where(tir | ~np.isfinite(r), 1.0, r)
    return r


def critical_angle_rad(n):
    """Critical angle inside a medium of index ``n`` against vacuum: ``asin(1/n)``."""
    return np.arcsin(1.0 / np.asarray(n, dtype=float))


def refract(d, normal, n_ratio):
    """Snell refraction of travel directions.

    Parameters
    ----------
    d : array_like, shape (..., 3)
        Unit travel directions.
    normal : array_like, shape (..., 3)
        Unit interface normals (either orientation).
    n_ratio : float or array_like
        ``n_transmitted / n_incident``.

    Returns
    -------
    t : ndarray, shape (..., 3)
        Refracted unit travel direction (zeros where totally reflected).
    tir : ndarray of bool, shape (...)
        True where the light is totally internally reflected.
    """
    d = np.asarray(d, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    m = np.asarray(n_ratio, dtype=float)[..., None]
    c = np.sum(d * nrm, axis=-1, keepdims=True)
    nrm = np.where(c < 0.0, -nrm, nrm)  # orient the normal along the travel direction
    c = np.abs(c)
    tangential = d - c * nrm
    sin2_t = np.sum(tangential * tangential, axis=-1, keepdims=True) / (m * m)
    tir = sin2_t[..., 0] >= 1.0
    cos_t = np.sqrt(np.clip(1.0 - sin2_t, 0.0, 1.0))
    t = tangential / m + cos_t * nrm
    t = np.where(tir[..., None], 0.0, t)
    return t, tir


def reflect(d, normal):
    """Mirror reflection of travel directions ``d`` at planes with unit ``normal``."""
    d = np.asarray(d, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    return d - 2.0 * np.sum(d * nrm, axis=-1, keepdims=True) * nrm


def minimum_deviation_rad(apex_rad, n):
    """Minimum deviation of a prism wedge: ``D = 2 asin(n sin(A/2)) - A``."""
    a = np.asarray(apex_rad, dtype=float)
    return 2.0 * np.arcsin(np.asarray(n, dtype=float) * np.sin(a / 2.0)) - a
