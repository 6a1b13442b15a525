"""The ``paper`` method: Furuta et al. (2011)'s per-pixel halo rendering, as published.

What the paper renders (its §4.3 and §5.2): crystals whose c-axis is held perpendicular to
the sunlight, rotating about the c-axis only (the paper's ξx; ξy = ξz = 0), light through
path "b" only (enter a prism face, leave by the prism face two over: the 60° wedge), with
the intensity of eq. (2)

    I_pixel = I_sun · cos θ · I(ω) · P(ξx, ξy, ξz)

where, for the pixel's viewing direction, the inverse table gives the two entry angles ω
(one each side of minimum deviation, :func:`.table2d.incidence_from_deviation_rad`), each ω
fixes the crystal orientation ξx (and, by the hexagon's symmetry, its six images), θ = ω is
the angle of incidence on the entry face (cos θ its projected area), ``I(ω) = |dω/dD|`` is
the intensity ratio read as a concentration (DESIGN §2, :func:`.table2d.concentration`) and
P the orientation density. No Fresnel factors, no fraction of the entry beam that actually
reaches the exit face, no other paths — exactly the paper, so this method is exempt from
converging to ``table`` and ``montecarlo`` (issue 3).

Geometry
--------
With the ``axes`` law (DESIGN §1) the c-axis is ``e_c = Rz(ξz) Ry(ξy) X`` and prism face k's
outward normal lies in the plane ⊥ e_c at the in-plane angle ``φ_k = π/2 + kπ/3 + ξx``,
measured from ``e1 = Rz Ry Y`` towards ``e2 = Rz Ry Z``. With the sun at in-plane angle φ_s,
face k meets the light at the signed angle ``α_k = φ_k − φ_s``: for ``α_k = +ω`` (ω ≥ ω_lim)
the light leaves by face k + 2 and is seen at in-plane angle ``φ_s + D(ω)``, for
``α_k = −ω`` by face k − 2 at ``φ_s − D(ω)``. Every outgoing ray stays in the plane ⊥ e_c,
so the whole pattern lies on one great circle through the sun: in the paper's set-up (c-axis
along world X, light along −Y, camera looking +Y) the vertical line through the sun, the
"streaks above and below the sun" of its Fig. 10.

Pixel footprints
----------------
A pattern confined to a great circle is a line density on the sphere; point-sampling it at
pixel centres gives zero almost everywhere and infinity on the line. Each pixel therefore
gets the mean of the pattern over its footprint (DESIGN §1 "pixel means"): the great circle
is cut exactly where it crosses pixel boundaries (``projection.to_pixel`` and bisection),
and each piece ``[D_a, D_b]`` inside a pixel receives eq. (2) integrated over it. The
integral is exact: ``∫ I_sun cos ω I(ω) P dD = ∫ I_sun cos ω P dω`` over the entry angles of
both branches whose deviations fall in the piece, a difference of the cumulative table
``C(ω) = ∫ cos ω P dω`` at the inverse-table entry angles — finite at the caustic. The
pixel value is that power over the pixel's solid angle. A line exactly on a pixel boundary
(the paper's 200-pixel-wide image puts the sun's vertical between columns 99 and 100) is
shared equally by the two pixels: the solar disk spreads it that way (below), and a point
sun is split as the limit from both sides.

Solar disk
----------
The sun's disk (``scene.sun.disk_diameter_rad``) is integrated by quadrature: Gauss–Chebyshev
(second kind) nodes for the in-plane offset δ (the disk's in-plane marginal is the semicircle
law) and midpoint nodes across each chord for the offset β along e_c. A sun point at (δ, β)
shifts φ_s by δ (the orientation densities are evaluated for that sun direction) and puts
its line on the parallel small circle ``d·e_c = sin β``: the light's component along the
c-axis is conserved through prism faces. The in-plane Bravais index change for |β| ≤ 0.27°
(below 1e-5) is neglected.

Normalisation
-------------
The paper has no absolute scale. Here ``I_sun = 1 / ⟨A⟩`` with ``⟨A⟩ = ∫ P(ξ) Σ_k max(cos α_k,
0) dξ`` the population's mean sun-facing prism width (per unit face width), which is DESIGN
§1's rule "every orientation counts in proportion to its cross-section" applied to eq. (2):
the map is a phase function in 1/sr whose integral is the path-b power fraction the paper's
own weights imply (all light entering a prism face at ω ≥ ω_lim is credited to path b).
For uniform ξx that fraction is ``1 − sin ω_lim = 0.767`` at n = 1.31 (half on each side of
the sun); the full physics gives far less (Fresnel losses, and much of the entry beam misses
the exit face). The hexagon's six-fold symmetry makes the paper's normal laws almost
uniform: only the π/3-periodised density matters, whose modulation is ``exp(−18σ²)``
(1.5e-8 at σ = 1 rad, 0.011 at σ = 0.5 rad).
``forward_fraction`` is 0: the paper has no forward beam.

References
----------
H. Furuta, G. Sun, T. Tamaki, K. Kaneda (2011), IPSJ SIG Technical Report 2011-CG-142
No. 20: §4.1 eq. (1), §4.2 Fig. 6 (axes), §4.3 eq. (2) and Fig. 8, §5.2 Figs. 10–12.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .conventions import rotation_y, rotation_z, sun_direction
from .table2d import APEX_60_RAD, Table2D, deviation_range_rad, entry_limit_rad

#: Largest |sun · c-axis| accepted as "light perpendicular to the c-axis" (rounding of
#: rotations and of the sun direction, far below any visible tilt).
PERPENDICULAR_TOL = 1e-9
#: Spacing of the entry-angle grid of the cumulative table C(ω), radians (0.006°): C is
#: interpolated linearly, so an unresolved sharp orientation law is smeared over one cell.
CUMULATIVE_STEP_RAD = 1e-4
#: Samples along the great circle per pixel width (then refined by bisection at crossings).
SAMPLES_PER_PIXEL = 20
#: Cap on the samples per arc (memory: nodes × samples × 3 floats); reached only for pixels
#: below ~0.003° (e.g. an equirect's polar rows), where crossings are still bisected exactly.
MAX_LINE_SAMPLES = 40001
#: Bisection steps that locate a pixel-boundary crossing to < 1e-12 of the sample spacing.
CROSSING_STEPS = 40
#: Gauss–Chebyshev nodes across the solar disk (in-plane) and midpoint nodes along each chord.
DISK_NODES_IN_PLANE = 8
DISK_NODES_ACROSS = 4
#: Offset putting a point sun's line a hair to each side of a pixel boundary, radians.
POINT_SUN_SPLIT_RAD = 1e-7
#: Fourier terms of the sun-facing hexagon width (normal law: term q is damped by
#: exp(−18 q² σ²); narrower laws, where that damping has not set in, are integrated directly).
WIDTH_SERIES_TERMS = 400

COVERS = (
    "method 'paper' covers the paper's case only: one or more populations with orientation "
    "'axes', xi_y and xi_z fixed (normal with sigma 0), xi_x uniform or normal, and the sun "
    "perpendicular to the resulting c-axis (the 2-D table of rays perpendicular to the c-axis)"
)


# --- orientation law on the in-plane angle ----------------------------------------------------


def _normal_cdf(z):
    """Standard normal CDF, vectorised (Numerical Recipes ``erfcc``, relative error < 1.2e-7)."""
    x = np.abs(z) / math.sqrt(2.0)
    t = 1.0 / (1.0 + 0.5 * x)
    poly = -x * x - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))))
    erfc = t * np.exp(poly)
    return np.where(z >= 0.0, 1.0 - 0.5 * erfc, 0.5 * erfc)


class _AxisLawX:
    """The law of ξx: uniform over a full turn, or normal(mean, σ) (wrapped: an angle)."""

    def __init__(self, law):
        if law.dist == "uniform":
            self.uniform = True
            self.mean_rad = 0.0
            self.sigma_rad = 0.0
        elif law.dist == "normal":
            self.uniform = False
            self.mean_rad = float(law.mean_rad)
            self.sigma_rad = float(law.sigma_rad)
            if not (math.isfinite(self.sigma_rad) and self.sigma_rad >= 0.0 and math.isfinite(self.mean_rad)):
                raise ValueError(f"axes.x: sigma must be finite and >= 0, got {law.sigma_rad!r}")
        else:
            raise ValueError(f"axes.x: unknown distribution {law.dist!r} ({COVERS})")

    def mean_sun_facing_width(self, theta0_rad):
        """``⟨Σ_k max(cos(θ0 + ξ − mean + kπ/3), 0)⟩`` over the law of ξ (Fourier series, exact).

        ``θ0`` is face 0's angle from the sun at ξ = mean. The hexagon's sun-facing width is
        ``(6/π)[1 + 2 Σ_q (−1)^(q+1) cos(6qθ)/(36q² − 1)]``; averaging a normal law multiplies
        term q by ``exp(−18 q² σ²)``; the uniform law keeps only the constant.
        """
        if self.uniform:
            return 6.0 / math.pi
        theta = theta0_rad
        if self.sigma_rad == 0.0:
            return float(np.sum(np.maximum(np.cos(theta + np.arange(6) * math.pi / 3.0), 0.0)))
        if 18.0 * WIDTH_SERIES_TERMS**2 * self.sigma_rad**2 < 30.0:
            # Narrow law: the series would be truncated while its terms are still ~1/q²;
            # integrate the (kinked) width over ±9σ directly instead.
            z = np.linspace(-9.0, 9.0, 36001)
            pdf = np.exp(-0.5 * z * z)
            width = np.maximum(np.cos(theta + z[:, None] * self.sigma_rad + np.arange(6) * math.pi / 3.0), 0.0).sum(axis=1)
            return float(np.sum(width * pdf) / np.sum(pdf))
        q = np.arange(1, WIDTH_SERIES_TERMS + 1)
        terms = (-1.0) ** (q + 1) * np.cos(6.0 * q * theta) * np.exp(-18.0 * q * q * self.sigma_rad**2) / (36.0 * q * q - 1.0)
        return 6.0 / math.pi * (1.0 + 2.0 * float(np.sum(terms)))


class _Cumulative:
    """``C(ω) = ∫_{ω_lim}^{ω} cos ω' q(ω') dω'`` for one side of the sun and one sun point.

    ``q(ω)`` is the density in entry angle of the orientations that send light through path
    b at entry angle ω to this side: ``Σ_j P(b + jπ/3 − ω)``-type sums of the ξx density
    over the six prism faces and full turns (see :func:`_side_cumulatives`).
    """

    def __init__(self, law, b_rad, w_lim):
        self.w_lim = w_lim
        self.law = law
        if law.uniform:
            self.kind = "uniform"
            return
        period = math.pi / 3.0
        if law.sigma_rad == 0.0:
            # Atoms where ω − b + jπ/3 = 0, inside the entry range.
            j = np.arange(math.floor((b_rad - 0.5 * math.pi) / period) - 1, math.ceil((b_rad - w_lim) / period) + 2)
            atoms = b_rad - j * period
            atoms = atoms[(atoms >= w_lim) & (atoms <= 0.5 * math.pi)]
            self.kind = "atoms"
            self.atoms = np.sort(atoms)
            self.atom_mass = np.cos(self.atoms)
            return
        # Integration by parts with the CDF F(ω) = Σ_j Φ((ω − b + jπ/3)/σ):
        # C(ω) = cos ω F(ω) − cos ω_lim F(ω_lim) + ∫ sin ω' F(ω') dω'. Terms whose Φ is
        # constant over the range contribute exactly 0 and are skipped.
        s = law.sigma_rad
        reach = 9.0 * s
        j = np.arange(math.floor((b_rad - 0.5 * math.pi - reach) / period), math.ceil((b_rad - w_lim + reach) / period) + 1)
        m = max(2, int(math.ceil((0.5 * math.pi - w_lim) / CUMULATIVE_STEP_RAD)) + 1)
        w = np.linspace(w_lim, 0.5 * math.pi, m)
        F = np.zeros(m)
        for shift in (j * period - b_rad):  # a handful of terms (≈ 1 + 18σ/(π/3))
            F += _normal_cdf((w + shift) / s)
        f = np.sin(w) * F
        integral = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(w))])
        self.kind = "grid"
        self.grid = w
        self.values = np.cos(w) * F - math.cos(w_lim) * F[0] + integral

    def __call__(self, w):
        """``C`` at entry angles (clamped to the entry range), same shape as ``w``."""
        w = np.clip(w, self.w_lim, 0.5 * math.pi)
        if self.kind == "uniform":
            return (3.0 / math.pi) * (np.sin(w) - math.sin(self.w_lim))
        if self.kind == "atoms":
            if self.atoms.size == 0:
                return np.zeros_like(w)
            cum = np.concatenate([[0.0], np.cumsum(self.atom_mass)])
            return cum[np.searchsorted(self.atoms, w, side="right")]
        return np.interp(w, self.grid, self.values)


def _side_cumulatives(law, sun_angle_rad, w_lim):
    """Cumulative tables for the two sides (+D and −D) for a sun at in-plane angle φ_s.

    Face k has ``α_k = π/2 + kπ/3 + ξ − φ_s``. Upper side: ``α_k = +ω`` gives
    ``ξ = ω + φ_s − π/2 − kπ/3``; lower side: ``α_k = −ω`` gives ``ξ = −ω + φ_s − π/2 − kπ/3``.
    With the (even) normal density about the mean μ both are ``Σ_j N(ω − b + jπ/3)`` with
    ``b_up = μ − (φ_s − π/2)`` and ``b_lo = (φ_s − π/2) − μ``.
    """
    c = sun_angle_rad - 0.5 * math.pi
    mu = law.mean_rad
    return _Cumulative(law, mu - c, w_lim), _Cumulative(law, c - mu, w_lim)


# --- scene checks ------------------------------------------------------------------------------


def _population_frame(population, sun_dir, index):
    """Validate one population for the paper's case; return ``(e_c, e1, e2, law_x)``."""
    o = population.orientation
    if o.kind != "axes" or o.axes is None or len(o.axes) != 3:
        raise ValueError(f"populations[{index}]: orientation {o.kind!r} — {COVERS}")
    for name, law in (("y", o.axes[1]), ("z", o.axes[2])):
        if law.dist != "normal" or float(law.sigma_rad) != 0.0:
            raise ValueError(f"populations[{index}].axes.{name} must be fixed (normal with sigma 0), got {law.dist!r} with sigma {law.sigma_rad!r} — {COVERS}")
    law_x = _AxisLawX(o.axes[0])
    m = rotation_z(float(o.axes[2].mean_rad)) @ rotation_y(float(o.axes[1].mean_rad))
    e_c, e1, e2 = m[:, 0], m[:, 1], m[:, 2]
    if abs(float(sun_dir @ e_c)) > PERPENDICULAR_TOL:
        tilt = math.degrees(math.asin(min(1.0, abs(float(sun_dir @ e_c)))))
        raise ValueError(f"populations[{index}]: the sun is {tilt:.4g}° out of the plane perpendicular to the c-axis — {COVERS}")
    return e_c, e1, e2, law_x


def _disk_nodes(diameter_rad):
    """Quadrature of the uniform solar disk: in-plane offsets δ, offsets β along e_c, weights."""
    if diameter_rad <= 0.0:
        return np.zeros(2), np.array([-POINT_SUN_SPLIT_RAD, POINT_SUN_SPLIT_RAD]), np.array([0.5, 0.5])
    rho = 0.5 * diameter_rad
    i = np.arange(1, DISK_NODES_IN_PLANE + 1)
    x = np.cos(i * math.pi / (DISK_NODES_IN_PLANE + 1))
    w = np.sin(i * math.pi / (DISK_NODES_IN_PLANE + 1)) ** 2
    w = w / w.sum()
    frac = (2.0 * np.arange(DISK_NODES_ACROSS) + 1.0 - DISK_NODES_ACROSS) / DISK_NODES_ACROSS
    delta = np.repeat(rho * x, DISK_NODES_ACROSS)
    beta = (rho * np.sqrt(1.0 - x * x))[:, None] * frac[None, :]
    weight = np.repeat(w / DISK_NODES_ACROSS, DISK_NODES_ACROSS)
    return delta, beta.ravel(), weight


# --- the line through the pixels -------------------------------------------------------------


def _pixel_ids(projection, d):
    """Flat pixel index of directions (N, 3), −1 outside the image."""
    x, y, valid = projection.to_pixel(d)
    W, H = projection.width, projection.height
    with np.errstate(invalid="ignore"):
        c = np.floor(np.where(valid, x, -1.0))
        r = np.floor(np.where(valid, y, -1.0))
    ok = valid & (c >= 0) & (c < W) & (r >= 0) & (r < H)
    return np.where(ok, r.astype(np.int64) * W + c.astype(np.int64), -1)


def _curve_points(t, sign, delta, beta, phi_s, e_c, e1, e2):
    """Directions on the sun-point's circle at deviation t: shapes t (..., T) with nodes (Q, 1)."""
    phi = phi_s + delta + sign * t
    cb = np.cos(beta)
    return np.sin(beta)[..., None] * e_c + (cb * np.cos(phi))[..., None] * e1 + (cb * np.sin(phi))[..., None] * e2


def _segments(projection, t_grid, sign, delta, beta, phi_s, frame):
    """Cut each node's arc at pixel boundaries.

    Samples the arc on ``t_grid`` and bisects every interval whose ends fall in different
    pixels; an interval crossing two boundaries (clipping a pixel corner between samples)
    gives its middle part to the far pixel — at most 1/:data:`SAMPLES_PER_PIXEL` of a pixel.

    Returns
    -------
    t_a, t_b : ndarray, shape (S,)
        Deviation at the ends of each piece, radians.
    node : ndarray of int, shape (S,)
        Disk node of each piece.
    pixel : ndarray of int, shape (S,)
        Flat pixel index of each piece (−1: outside the image).
    """
    e_c, e1, e2 = frame
    q = delta.shape[0]
    T = t_grid.size
    tt = np.broadcast_to(t_grid, (q, T))
    dn = delta[:, None]
    bn = beta[:, None]
    ids = _pixel_ids(projection, _curve_points(tt, sign, dn, bn, phi_s, e_c, e1, e2).reshape(-1, 3)).reshape(q, T)
    change = ids[:, 1:] != ids[:, :-1]
    cq, ci = np.nonzero(change)
    lo = t_grid[ci].copy()
    hi = t_grid[ci + 1].copy()
    left_id = ids[cq, ci]
    for _ in range(CROSSING_STEPS):
        mid = 0.5 * (lo + hi)
        mid_id = _pixel_ids(projection, _curve_points(mid, sign, delta[cq], beta[cq], phi_s, e_c, e1, e2).reshape(-1, 3))
        same = mid_id == left_id
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    t_cross = 0.5 * (lo + hi)
    # Pieces: every grid interval, with the changing ones split at their crossing.
    qq = np.broadcast_to(np.arange(q)[:, None], (q, T - 1))
    keep = ~change
    t_a = [tt[:, :-1][keep], t_grid[ci], t_cross]
    t_b = [tt[:, 1:][keep], t_cross, t_grid[ci + 1]]
    node = [qq[keep], cq, cq]
    pixel = [ids[:, :-1][keep], left_id, ids[cq, ci + 1]]
    return np.concatenate(t_a), np.concatenate(t_b), np.concatenate(node), np.concatenate(pixel)


def _sample_spacing(projection, t0, t1, phi_s, frame, solid_angles):
    """Arc spacing giving :data:`SAMPLES_PER_PIXEL` samples per pixel along the line."""
    e_c, e1, e2 = frame
    coarse = np.linspace(t0, t1, 513)
    widths = []
    for sign in (1.0, -1.0):
        ids = _pixel_ids(projection, _curve_points(coarse[None, :], sign, np.zeros((1, 1)), np.zeros((1, 1)), phi_s, e_c, e1, e2).reshape(-1, 3))
        ids = ids[ids >= 0]
        if ids.size:
            widths.append(np.sqrt(solid_angles.ravel()[ids]).min())
    if not widths:
        return None
    return max(min(min(widths) / SAMPLES_PER_PIXEL, (t1 - t0) / 512.0), 1e-7)


# --- the renderer ---------------------------------------------------------------------------


def _population_power(projection, table, n, frame, law, sun_dir, disk, solid_angles):
    """Power per pixel (flat, H·W) of one population at one refractive index; and its path-b fraction."""
    e_c, e1, e2 = frame
    phi_s = math.atan2(float(sun_dir @ e2), float(sun_dir @ e1))
    d_min, d_max = (float(v) for v in deviation_range_rad(n, APEX_60_RAD))
    w_lim = float(entry_limit_rad(n, APEX_60_RAD))
    delta, beta, node_weight = disk
    power = np.zeros(projection.width * projection.height)
    # The cumulative tables and cross-section depend on the sun point's in-plane offset only.
    deltas, node_delta = np.unique(delta, return_inverse=True)
    sides = []
    width = np.empty(deltas.size)
    for k, dl in enumerate(deltas):
        sides.append(_side_cumulatives(law, phi_s + dl, w_lim))
        width[k] = law.mean_sun_facing_width(0.5 * math.pi + law.mean_rad - (phi_s + dl))
    # Path-b fraction: everything below D_max on both sides, per sun point, weighted.
    total = np.array([float(up(0.5 * math.pi) + lo(0.5 * math.pi)) for up, lo in sides])
    fraction = float(np.sum(node_weight * (total / width)[node_delta]))
    h = _sample_spacing(projection, d_min, d_max, phi_s, frame, solid_angles)
    if h is None:
        return power, fraction
    t_grid = np.linspace(d_min, d_max, min(int(math.ceil((d_max - d_min) / h)) + 1, MAX_LINE_SAMPLES))
    for side, sign in ((0, 1.0), (1, -1.0)):
        t_a, t_b, node, pixel = _segments(projection, t_grid, sign, delta, beta, phi_s, frame)
        inside = pixel >= 0
        t_a, t_b, node, pixel = t_a[inside], t_b[inside], node[inside], pixel[inside]
        # The paper's inverse table: both entry angles at each end of each piece.
        lo_a, hi_a = table.incidence_from_deviation(t_a)
        lo_b, hi_b = table.incidence_from_deviation(t_b)
        piece = np.zeros(t_a.size)
        for k in range(deltas.size):
            sel = node_delta[node] == k
            if not np.any(sel):
                continue
            C = sides[k][side]
            # Eq. (2) integrated over the piece: ∫ cos ω P dω over both branches' entry angles.
            piece[sel] = (C(hi_b[sel]) - C(hi_a[sel])) + (C(lo_a[sel]) - C(lo_b[sel]))
            piece[sel] *= node_weight[node[sel]] / width[k]
        power += np.bincount(pixel, weights=piece, minlength=power.size)
    return power, fraction


def render_paper(scene, projection, n_values):
    """Render a scene with the paper's per-pixel method (path b, eq. (2)), pixel-integrated.

    Parameters
    ----------
    scene : Scene
        Must be the paper's case: every population ``axes`` with ξy, ξz fixed (normal,
        σ = 0), ξx uniform or normal, the sun perpendicular to the c-axis. Population
        weights are normalised by their sum; aspect does not enter (no aperture fraction).
    projection : projection object
        Any of :mod:`halo_addon.core.projection` (``to_pixel``, ``solid_angles``).
    n_values : array_like, shape (L,)
        Refractive indices.

    Returns
    -------
    MethodResult
        ``maps`` (L, H, W) float32, 1/sr, pixel means over each footprint, solar disk
        included; ``forward_fraction`` zeros (L,); ``info`` with ``path_b_fraction`` (L,), the
        map's integral if the whole pattern is in view, and the settings.

    Raises
    ------
    ValueError
        For scenes outside the paper's case (the message says what it covers) or bad n.
    """
    from .render import MethodResult

    start = time.perf_counter()
    n_values = np.atleast_1d(np.asarray(n_values, dtype=float))
    if n_values.ndim != 1 or np.any(~np.isfinite(n_values)) or np.any(n_values <= 1.0):
        raise ValueError(f"n_values must be finite refractive indices > 1, got {n_values!r}")
    if not scene.populations:
        raise ValueError(f"scene has no populations — {COVERS}")
    if scene.path_filter is not None and "60" not in scene.path_filter:
        raise ValueError(f"path_filter {list(scene.path_filter)!r} excludes the 60° path — method 'paper' renders path b (the 60° wedge) only")
    sun_dir = sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)
    checked = [_population_frame(p, sun_dir, i) for i, p in enumerate(scene.populations)]
    weights = np.array([float(p.weight) for p in scene.populations])
    weights = weights / weights.sum()
    disk = _disk_nodes(float(scene.sun.disk_diameter_rad))
    solid_angles = projection.solid_angles()
    H, W = projection.height, projection.width
    maps = np.zeros((n_values.size, H, W), dtype=np.float32)
    fractions = np.zeros(n_values.size)
    for li, n in enumerate(n_values):
        table = Table2D.build(float(n), APEX_60_RAD)
        power = np.zeros(H * W)
        for wgt, (e_c, e1, e2, law) in zip(weights, checked):
            p, f = _population_power(projection, table, float(n), (e_c, e1, e2), law, sun_dir, disk, solid_angles)
            power += wgt * p
            fractions[li] += wgt * f
        omega = solid_angles.ravel()
        with np.errstate(divide="ignore", invalid="ignore"):
            maps[li] = np.where(omega > 0.0, power / np.where(omega > 0.0, omega, 1.0), 0.0).reshape(H, W)
    info = {
        "method": "paper",
        "paths": ["60"],
        "path_b_fraction": fractions.tolist(),
        "normalisation": "I_sun = 1/<sun-facing prism width>: the map integrates to the path-b fraction of eq. (2)'s own weights",
        "footprint": "exact line-pixel intersection, eq. (2) integrated over each piece",
        "solar_disk_nodes": int(disk[0].size),
        "ignored": [k for k, v in (("max_internal", scene.max_internal),) if v is not None],
        "time_s": time.perf_counter() - start,
    }
    return MethodResult(maps=maps, forward_fraction=np.zeros(n_values.size), info=info)
