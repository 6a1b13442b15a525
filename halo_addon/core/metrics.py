"""The benchmark's error measures (DESIGN §4): relative L1 over the sphere, radial profiles.

``relative_l1`` is the number every speed–accuracy figure quotes:

``E = Σ |m̃ − r̃| Ω / Σ r̃ Ω``

over the pixels farther than ``exclude_rad`` (2°) from the sun, where ``m̃`` and ``r̃`` are the
two maps convolved with the solar disk (0.53°), and, for the *coarse* metric, blurred by a
0.5° Gaussian (σ) and averaged into 1° bins. The *standard* metric is evaluated on 0.25°
pixels (a 1440×720 map). Multi-channel maps sum the channels in both numerator and
denominator. Say which metric a figure uses.
"""

from __future__ import annotations

import numpy as np

from .conventions import equirect_pixel_directions, equirect_row_solid_angle, unit_vector
from .maps import bin_equirect, convolve_solar_disk, gaussian_blur_sphere

METRICS = ("standard", "coarse")
#: The standard metric's grid: 0.25° pixels.
STANDARD_SIZE = (720, 1440)
#: The coarse metric: a 0.5° (standard deviation) Gaussian, then 1° bins.
COARSE_SIGMA_RAD = np.radians(0.5)
COARSE_BIN_RAD = np.radians(1.0)
DEFAULT_DISK_DIAMETER_RAD = np.radians(0.53)
DEFAULT_EXCLUDE_RAD = np.radians(2.0)


def _check_pair(m, ref):
    m = np.asarray(m, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if m.shape != ref.shape:
        raise ValueError(f"map and reference must have the same shape, got {m.shape} and {ref.shape}")
    if m.ndim not in (2, 3) or m.shape[1] != 2 * m.shape[0]:
        raise ValueError(f"maps must be equirect (H, W[, C]) with W = 2H, got shape {m.shape}")
    for name, a in (("map", m), ("reference", ref)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name} contains NaN or Inf")
    return m, ref


def prepare_metric_maps(m, ref, metric="standard", disk_diameter_rad=DEFAULT_DISK_DIAMETER_RAD):
    """Bring two equirect maps to the metric's grid and smoothing.

    Parameters
    ----------
    m, ref : array_like, shape (H, W) or (H, W, C), W = 2H
        Pixel means in 1/sr.
    metric : {"standard", "coarse"}
        ``"standard"``: 1440×720 (a larger map whose height is a multiple of 720 is first
        averaged down exactly with :func:`.maps.bin_equirect`; a smaller one is refused).
        ``"coarse"``: any height that is a multiple of 180; blurred at its own resolution,
        then averaged into 1° bins.
    disk_diameter_rad : float
        Solar disk diameter, radians.

    Returns
    -------
    m_s, ref_s : ndarray
        The smoothed maps on the metric's grid (both with the same operator).
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    m, ref = _check_pair(m, ref)
    H = m.shape[0]
    if metric == "standard":
        if H % STANDARD_SIZE[0]:
            raise ValueError(
                f"the standard metric is defined on 1440x720 (0.25° pixels); got {m.shape[1]}x{H}. "
                "Render at 1440x720 (or a multiple), or use metric='coarse'"
            )
        f = H // STANDARD_SIZE[0]
        if f > 1:
            m, ref = bin_equirect(m, f), bin_equirect(ref, f)
    elif H % 180:
        raise ValueError(f"the coarse metric needs a map height that is a multiple of 180 (1° bins), got {H}")
    both = np.concatenate([m.reshape(m.shape[:2] + (-1,)), ref.reshape(ref.shape[:2] + (-1,))], axis=2)
    both = convolve_solar_disk(both, disk_diameter_rad)
    if metric == "coarse":
        both = gaussian_blur_sphere(both, COARSE_SIGMA_RAD)
        both = bin_equirect(both, both.shape[0] // 180)
    c = both.shape[2] // 2
    return both[..., :c], both[..., c:]


def relative_l1(
    m,
    ref,
    sun_dir,
    metric="standard",
    disk_diameter_rad=DEFAULT_DISK_DIAMETER_RAD,
    exclude_rad=DEFAULT_EXCLUDE_RAD,
):
    """Relative L1 error of a map against a reference, DESIGN §4.

    Parameters
    ----------
    m, ref : array_like, shape (H, W) or (H, W, C), W = 2H
        Equirect pixel means in 1/sr (Blender environment mapping), same shape.
    sun_dir : array_like, shape (3,)
        Unit vector towards the sun, world frame.
    metric : {"standard", "coarse"}
        See :func:`prepare_metric_maps`.
    disk_diameter_rad : float
        Solar disk both maps are convolved with, radians (0.53° by default).
    exclude_rad : float
        Pixels (bins) whose centre is within this angle of the sun are left out, radians.

    Returns
    -------
    float
        ``Σ |m̃ − r̃| Ω / Σ r̃ Ω`` over the kept pixels and all channels.
    """
    m_s, ref_s = prepare_metric_maps(m, ref, metric, disk_diameter_rad)
    H, W = m_s.shape[:2]
    keep = sun_distance_rad(W, H, sun_dir) >= float(exclude_rad)
    om = equirect_row_solid_angle(W, H)[:, None] * keep
    den = (ref_s * om[..., None]).sum()
    if not den > 0.0:
        raise ValueError("the reference map has no positive integral outside the excluded region")
    return float((np.abs(m_s - ref_s) * om[..., None]).sum() / den)


def sun_distance_rad(width, height, sun_dir):
    """Angle between each equirect pixel centre and the sun, radians, shape (H, W)."""
    s = unit_vector(sun_dir, "sun_dir")
    return np.arccos(np.clip(equirect_pixel_directions(width, height) @ s, -1.0, 1.0))


def radial_profile(equirect, sun_dir, bin_edges_rad, supersample=4):
    """Mean of a map in rings around the sun, weighted by solid angle.

    Parameters
    ----------
    equirect : array_like, shape (H, W) or (H, W, C)
        Pixel means (1/sr), Blender environment mapping.
    sun_dir : array_like, shape (3,)
        Unit vector towards the sun.
    bin_edges_rad : array_like, shape (B + 1,)
        Increasing angular distances from the sun, radians.
    supersample : int
        Each pixel is split into ``k × k`` sub-pixels (equal steps in longitude and polar
        angle, each weighted by its exact solid angle) assigned to rings by the distance of
        their centres, so a ring narrower than a pixel still gets the right share of the
        pixels it crosses. The map is taken as constant over each pixel.

    Returns
    -------
    ndarray, shape (B,) or (B, C)
        ``Σ p Ω_sub / Σ Ω_sub`` per ring, 1/sr; NaN for a ring no sub-pixel centre falls in.
    """
    p = np.asarray(equirect, dtype=float)
    if p.ndim not in (2, 3):
        raise ValueError(f"equirect must have shape (H, W) or (H, W, C), got {p.shape}")
    edges = np.asarray(bin_edges_rad, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0) or edges[0] < 0:
        raise ValueError("bin_edges_rad must be increasing angles >= 0 (at least two)")
    k = int(supersample)
    if k < 1 or k != supersample:
        raise ValueError(f"supersample must be a positive integer, got {supersample!r}")
    s = unit_vector(sun_dir, "sun_dir")
    H, W = p.shape[:2]
    channels = p.reshape(H, W, -1)
    C = channels.shape[2]
    # Only rows that can reach the outermost ring.
    theta_sun = np.arccos(np.clip(s[2], -1.0, 1.0))
    reach = edges[-1] + np.pi / H
    r0 = max(0, int(np.floor((theta_sun - reach) / np.pi * H)))
    r1 = min(H, int(np.ceil((theta_sun + reach) / np.pi * H)))
    rows = np.arange(r0, r1)
    B = edges.size - 1
    num = np.zeros((B, C))
    den = np.zeros(B)
    cols = np.arange(W)
    for i in range(k):
        top = (rows + i / k) * (np.pi / H)
        bottom = (rows + (i + 1) / k) * (np.pi / H)
        polar = 0.5 * (top + bottom)
        om_sub = (2.0 * np.pi / (W * k)) * (np.cos(top) - np.cos(bottom))  # per sub-pixel
        for j in range(k):
            lon = np.pi - (cols + (j + 0.5) / k) * (2.0 * np.pi / W)
            sp = np.sin(polar)[:, None]
            cosg = sp * np.cos(lon)[None, :] * s[0] + sp * np.sin(lon)[None, :] * s[1] + np.cos(polar)[:, None] * s[2]
            gamma = np.arccos(np.clip(cosg, -1.0, 1.0))
            b = np.searchsorted(edges, gamma, side="right") - 1
            ok = (b >= 0) & (b < B)
            bi = b[ok]
            w = np.broadcast_to(om_sub[:, None], gamma.shape)[ok]
            den += np.bincount(bi, weights=w, minlength=B)
            vals = channels[r0:r1][ok]
            for c in range(C):
                num[:, c] += np.bincount(bi, weights=w * vals[:, c], minlength=B)
    with np.errstate(invalid="ignore", divide="ignore"):
        prof = num / den[:, None]
    return prof[:, 0] if p.ndim == 2 else prof


def max_relative_profile_error(profile, ref_profile, min_fraction_of_peak=0.01):
    """Largest relative deviation of a radial profile where the reference is significant.

    Parameters
    ----------
    profile, ref_profile : array_like, shape (B,) or (B, C)
        Profiles on the same rings (e.g. from :func:`radial_profile`).
    min_fraction_of_peak : float
        Only rings where the reference is at least this fraction of its peak count
        (per channel), so near-empty rings do not dominate.

    Returns
    -------
    float
        ``max |p − ref| / ref`` over those rings; rings that are NaN in either are skipped.
    """
    p = np.asarray(profile, dtype=float)
    r = np.asarray(ref_profile, dtype=float)
    if p.shape != r.shape:
        raise ValueError(f"profiles must have the same shape, got {p.shape} and {r.shape}")
    frac = float(min_fraction_of_peak)
    if not (0.0 < frac <= 1.0):
        raise ValueError(f"min_fraction_of_peak must be in (0, 1], got {min_fraction_of_peak!r}")
    peak = np.nanmax(r, axis=0)
    if not np.all(peak > 0):
        raise ValueError("the reference profile has no positive value")
    sel = (r >= frac * peak) & np.isfinite(p) & np.isfinite(r)
    return float(np.max(np.abs(p[sel] - r[sel]) / r[sel]))
