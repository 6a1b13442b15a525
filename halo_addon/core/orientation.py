"""Crystal orientation laws (DESIGN.md §1) as crystal→world rotation matrices.

A rotation ``R`` maps crystal-frame vectors to the world frame: ``world = R @ crystal``; the
c-axis in the world is ``R[:, :, 2]``, face k's normal ``R @ normals[k]``. Every law is
written as a map from the unit cube: :func:`rotations_from_unit_cube` sends a point
``u ∈ [0, 1)³`` through the inverse CDFs of the law's three angles, so a lattice or stratified
set of points gives a deterministic quadrature and uniform random points give Monte Carlo
(:func:`sample_rotations`). Coordinates a law does not use are ignored (see
:func:`active_dimensions`).

Per-kind table (σ = ``Orientation.tilt_sigma_rad``; N(0, σ) by ``σ·Φ⁻¹(u)``; uniform angles
``2π·u``)

==========  =====================================================  ==========================================
kind        ``R`` (applied right to left to the crystal)           what ``u₀``, ``u₁``, ``u₂`` set
==========  =====================================================  ==========================================
random      quaternion ``q(u)`` (Shoemake 1992): Haar measure      the three Shoemake coordinates
            on SO(3) — *not* uniform Euler angles
plate       ``Rz(ψ)·Ry(τ)·Rz(s)``                                  ``u₀``: tilt ``τ = |N(0, σ)|`` (half-normal,
                                                                   ``σ·Φ⁻¹((1 + u₀)/2)``) of the c-axis from the
                                                                   vertical; ``u₁``: direction ``ψ`` it tilts
                                                                   towards (uniform, = the azimuth);
                                                                   ``u₂``: ``ψ + s`` (uniform), i.e. the spin
                                                                   ``s = 2π(u₂ − u₁)`` about the c-axis
                                                                   (uniform, independent of ψ)
column      ``Rz(φ)·Ry(−ε)·R_rest·Rz(ρ)``                          ``u₀``: c-axis elevation ``ε = N(0, σ)``;
                                                                   ``u₁``: c-axis azimuth ``φ`` (uniform);
                                                                   ``u₂``: roll ``ρ`` about the c-axis (uniform)
parry       as column                                              as column, but roll ``ρ = N(0, σ)`` about
                                                                   ``ρ = 0`` = faces 0 and 3 horizontal
                                                                   (their normals vertical)
lowitz      ``Rz(φ)·Rot(L, λ)``, ``L = (cos 30°, sin 30°, 0)``     ``u₀``: swing ``λ = N(0, σ)`` of the c-axis
                                                                   from vertical about the Lowitz axis ``L``
                                                                   (through two opposite hexagon vertices);
                                                                   ``u₁``: azimuth ``φ`` of ``L`` (uniform);
                                                                   ``u₂``: unused (spin fixed)
axes        ``Rz(ξz)·Ry(ξy)·Rx(ξx)·R_rest``                        ``u₀, u₁, u₂`` → ``ξx, ξy, ξz``, each uniform
                                                                   on [−π, π) (``−π + 2π·u``) or
                                                                   N(mean, σ) per :class:`AxisLaw`
==========  =====================================================  ==========================================

``R_rest`` sends the c-axis to world +X and face 0's normal to world +Z (so the crystal
``y`` axis goes to world −Y); for ``axes`` it is the paper's rest pose, for ``column`` and
``parry`` it makes roll 0 the Parry pose. Every kind but ``axes`` has a uniform azimuth about
the world vertical (``Rz(α)·R`` has the same law as ``R``).

Worked rotation check
---------------------
``R_rest = [[0, 0, 1], [0, −1, 0], [1, 0, 0]]``: ``R_rest @ (0, 0, 1) = (1, 0, 0)`` (c-axis →
+X), ``R_rest @ (1, 0, 0) = (0, 0, 1)`` (face-0 normal → +Z), det = +1. A ``column`` with
``ε = 30°``, ``φ = 90°``, ``ρ = 0``: ``Ry(−30°) @ (1, 0, 0) = (cos 30°, 0, sin 30°)``, then
``Rz(90°)`` gives the c-axis ``(0, cos 30°, sin 30°)``: pointing along +Y, 30° above the
horizon. A ``plate`` with ``τ = 10°``, ``ψ = 0``: c-axis ``Ry(10°) @ (0, 0, 1) =
(sin 10°, 0, cos 10°)``, tilted 10° towards +X.

References
----------
K. Shoemake (1992), "Uniform random rotations", Graphics Gems III, pp. 124–132.
P. J. Acklam (2003), "An algorithm for computing the inverse normal cumulative distribution
function" (relative error < 1.2e-9).
"""

from __future__ import annotations

import numpy as np

from .conventions import rotation_z

#: Crystal → world rest pose: c-axis → world +X, face-0 normal → world +Z (DESIGN §1).
R_REST = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
R_REST.setflags(write=False)

#: The Lowitz axis in the crystal frame: through the hexagon vertices at azimuth 30° and 210°.
LOWITZ_AXIS = np.array([np.cos(np.pi / 6.0), np.sin(np.pi / 6.0), 0.0])
LOWITZ_AXIS.setflags(write=False)

#: Keep ``u`` this far inside (0, 1) so Φ⁻¹ stays finite (8.2 σ at the ends).
_U_MARGIN = 1e-16

_A = (-3.969683028665376e01, 2.209460984245205e02, -2.759285104469687e02, 1.383577518672690e02, -3.066479806614716e01, 2.506628277459239e00)
_B = (-5.447609879822406e01, 1.615858368580409e02, -1.556989798598866e02, 6.680131188771972e01, -1.328068155288572e01)
_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e00, -2.549732539343734e00, 4.374664141464968e00, 2.938163982698783e00)
_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
_P_LOW = 0.02425


def normal_quantile(p):
    """Inverse CDF Φ⁻¹ of the standard normal (Acklam 2003), vectorised.

    Parameters
    ----------
    p : array_like
        Probabilities; clipped to [1e-16, 1 − 1e-16] so the result is always finite.

    Returns
    -------
    ndarray
        Standard-normal quantiles, same shape as ``p``; relative error below 1.2e-9.
    """
    p = np.clip(np.asarray(p, dtype=float), _U_MARGIN, 1.0 - _U_MARGIN)
    out = np.empty_like(p)
    lo = p < _P_LOW
    hi = p > 1.0 - _P_LOW
    mid = ~(lo | hi)
    q = p[mid] - 0.5
    r = q * q
    num = ((((_A[0] * r + _A[1]) * r + _A[2]) * r + _A[3]) * r + _A[4]) * r + _A[5]
    den = ((((_B[0] * r + _B[1]) * r + _B[2]) * r + _B[3]) * r + _B[4]) * r + 1.0
    out[mid] = q * num / den
    for mask, sign, pp in ((lo, 1.0, p[lo]), (hi, -1.0, 1.0 - p[hi])):
        t = np.sqrt(-2.0 * np.log(pp))
        num = ((((_C[0] * t + _C[1]) * t + _C[2]) * t + _C[3]) * t + _C[4]) * t + _C[5]
        den = (((_D[0] * t + _D[1]) * t + _D[2]) * t + _D[3]) * t + 1.0
        out[mask] = sign * num / den
    return out


def _normal(u, mean_rad, sigma_rad):
    """``mean + σ·Φ⁻¹(u)``; exactly ``mean`` when σ = 0."""
    if sigma_rad == 0.0:
        return np.full(np.shape(u), float(mean_rad))
    return mean_rad + sigma_rad * normal_quantile(u)


def _half_normal(u, sigma_rad):
    """``|N(0, σ)|`` by ``σ·Φ⁻¹((1 + u)/2)``; exactly 0 when σ = 0."""
    if sigma_rad == 0.0:
        return np.zeros(np.shape(u))
    return sigma_rad * normal_quantile(0.5 * (1.0 + u))


def _uniform_angle(u):
    return 2.0 * np.pi * u


def quaternion_to_matrix(q):
    """Rotation matrices of unit quaternions ``q = (x, y, z, w)``, shape (..., 4) → (..., 3, 3)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=float), -1, 0)
    m = np.empty(x.shape + (3, 3))
    m[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    m[..., 0, 1] = 2.0 * (x * y - z * w)
    m[..., 0, 2] = 2.0 * (x * z + y * w)
    m[..., 1, 0] = 2.0 * (x * y + z * w)
    m[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    m[..., 1, 2] = 2.0 * (y * z - x * w)
    m[..., 2, 0] = 2.0 * (x * z - y * w)
    m[..., 2, 1] = 2.0 * (y * z + x * w)
    m[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return m


def _random(u):
    """Shoemake's map from the unit cube to uniformly distributed unit quaternions."""
    u0, u1, u2 = u[:, 0], u[:, 1], u[:, 2]
    a, b = np.sqrt(1.0 - u0), np.sqrt(u0)
    t1, t2 = 2.0 * np.pi * u1, 2.0 * np.pi * u2
    q = np.stack([a * np.sin(t1), a * np.cos(t1), b * np.sin(t2), b * np.cos(t2)], axis=-1)
    return quaternion_to_matrix(q)


def _euler_zyz(a, b, c):
    """``Rz(a)·Ry(b)·Rz(c)`` in closed form, shape (N, 3, 3)."""
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    m = np.empty(np.shape(a) + (3, 3))
    m[..., 0, 0] = ca * cb * cc - sa * sc
    m[..., 0, 1] = -ca * cb * sc - sa * cc
    m[..., 0, 2] = ca * sb
    m[..., 1, 0] = sa * cb * cc + ca * sc
    m[..., 1, 1] = -sa * cb * sc + ca * cc
    m[..., 1, 2] = sa * sb
    m[..., 2, 0] = -sb * cc
    m[..., 2, 1] = sb * sc
    m[..., 2, 2] = cb
    return m


def _euler_zyx_rest(a, b, c):
    """``Rz(a)·Ry(b)·Rx(c)·R_rest`` in closed form, shape (N, 3, 3).

    ``M·R_rest`` has the columns ``(M[:, 2], −M[:, 1], M[:, 0])`` of ``M = Rz·Ry·Rx``.
    """
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    m = np.empty(np.shape(a) + (3, 3))
    m[..., 0, 2] = ca * cb
    m[..., 1, 2] = sa * cb
    m[..., 2, 2] = -sb
    m[..., 0, 1] = -(ca * sb * sc - sa * cc)
    m[..., 1, 1] = -(sa * sb * sc + ca * cc)
    m[..., 2, 1] = -(cb * sc)
    m[..., 0, 0] = ca * sb * cc + sa * sc
    m[..., 1, 0] = sa * sb * cc - ca * sc
    m[..., 2, 0] = cb * cc
    return m


def _plate(u, sigma_rad):
    # Rz(a)·Ry(τ)·Rz(c) ≈ Rz(a + c) for a small tilt τ, so the halo depends mostly on a + c: give
    # that sum its own coordinate, c = 2π(u₂ − u₁) (a shear of the cube mod 1 keeps the uniform
    # density: the law is unchanged). A digital net's coordinates are well spread, their sums
    # are not: with a = 2πu₁, c = 2πu₂, scrambled Sobol' points gave S2 plates 2.2× the error.
    a = _uniform_angle(u[:, 1])
    return _euler_zyz(a, _half_normal(u[:, 0], sigma_rad), _uniform_angle(u[:, 2]) - a)


def _column(u, sigma_rad, parry):
    # R_rest·Rz(ρ) = Rx(ρ)·R_rest: the roll about the c-axis is a turn about world X at rest
    elevation = _normal(u[:, 0], 0.0, sigma_rad)
    roll = _normal(u[:, 2], 0.0, sigma_rad) if parry else _uniform_angle(u[:, 2])
    return _euler_zyx_rest(_uniform_angle(u[:, 1]), -elevation, roll)


def _lowitz(u, sigma_rad):
    # Rot(L, λ) = Rz(30°)·Rx(λ)·Rz(−30°) for the Lowitz axis L at azimuth 30°
    swing = _normal(u[:, 0], 0.0, sigma_rad)
    zero = np.zeros_like(swing)
    m = _euler_zyx_rest(_uniform_angle(u[:, 1]) + np.pi / 6.0, zero, swing) @ R_REST.T
    return m @ rotation_z(-np.pi / 6.0)


def _axis_angle(u, law):
    if law.dist == "uniform":
        return -np.pi + 2.0 * np.pi * u
    if law.dist == "normal":
        return _normal(u, law.mean_rad, law.sigma_rad)
    raise ValueError(f"unknown axis distribution {law.dist!r} (expected 'uniform' or 'normal')")


def _axes(u, axes):
    if axes is None or len(axes) != 3:
        raise ValueError("orientation 'axes' needs three AxisLaw entries (x, y, z)")
    xi = [_axis_angle(u[:, k], axes[k]) for k in range(3)]
    return _euler_zyx_rest(xi[2], xi[1], xi[0])


def rotations_from_unit_cube(orientation, u):
    """Crystal→world rotations for points of the unit cube (inverse-CDF map of the law).

    Parameters
    ----------
    orientation : Orientation
        The law (kind, tilt σ in radians, per-axis laws for ``axes``).
    u : array_like, shape (N, 3)
        Points of [0, 1)³; a uniform density on the cube gives the law's density on SO(3).

    Returns
    -------
    ndarray, shape (N, 3, 3)
        Orthonormal matrices with det +1; ``world = R @ crystal``.

    Raises
    ------
    ValueError
        If ``u`` is not (N, 3), holds values outside [0, 1] or non-finite values, or the
        kind is unknown.
    """
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"u must have shape (N, 3), got {u.shape}")
    if not np.all(np.isfinite(u)) or np.any(u < 0.0) or np.any(u > 1.0):
        raise ValueError("u must hold finite values in [0, 1)")
    kind = orientation.kind
    sigma = float(orientation.tilt_sigma_rad)
    if kind == "random":
        return _random(u)
    if kind == "plate":
        return _plate(u, sigma)
    if kind == "column":
        return _column(u, sigma, parry=False)
    if kind == "parry":
        return _column(u, sigma, parry=True)
    if kind == "lowitz":
        return _lowitz(u, sigma)
    if kind == "axes":
        return _axes(u, orientation.axes)
    raise ValueError(f"unknown orientation kind {kind!r}")


def sample_rotations(orientation, n, rng):
    """``n`` random crystal→world rotations from the law (Monte Carlo).

    Parameters
    ----------
    orientation : Orientation
    n : int
        Number of samples.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    return rotations_from_unit_cube(orientation, rng.random((int(n), 3)))


def active_dimensions(orientation):
    """Which unit-cube coordinates change the law's rotation (a quadrature needs no others).

    Returns
    -------
    tuple of int
        Indices into ``u``'s last axis; coordinates feeding a σ = 0 normal (a delta) are
        left out.
    """
    kind = orientation.kind
    sigma = float(orientation.tilt_sigma_rad)
    if kind == "random":
        return (0, 1, 2)
    if kind == "plate":
        return (0, 1, 2) if sigma > 0.0 else (1, 2)
    if kind == "column":
        return (0, 1, 2) if sigma > 0.0 else (1, 2)
    if kind == "parry":
        return (0, 1, 2) if sigma > 0.0 else (1,)
    if kind == "lowitz":
        return (0, 1) if sigma > 0.0 else (1,)
    if kind == "axes":
        return tuple(k for k, law in enumerate(orientation.axes) if law.dist == "uniform" or law.sigma_rad > 0.0)
    raise ValueError(f"unknown orientation kind {kind!r}")
