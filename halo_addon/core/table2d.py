"""The paper's 2-D intensity table: rays perpendicular to the c-axis through a prism wedge.

Furuta et al. (2011) tabulate path "b" of their Fig. 4 — light entering a prism face and
leaving by the prism face two over, i.e. through a 60° wedge — for rays in the plane
perpendicular to the c-axis (their "rays parallel to the basal face"). In that plane the
wedge is a plain 2-D prism of apex ``A``: a ray meeting the entry face at the in-plane
incidence angle ω (from the entry face's normal, positive towards the wedge's base) refracts
to ``r1 = asin(sin ω / n)``, meets the exit face at ``r2 = A − r1`` inside and leaves at
``e = asin(n sin r2)``; its deviation is ``D = ω + e − A``.

Everything here is closed form and vectorised: arguments broadcast against each other, so
one call covers many incidence angles, many refractive indices, or both. The apex is a
parameter: 60° (the 22° halo, the paper's case) or 90° (a prism face and a basal face, the
46° halo, for rays parallel to that wedge's edge).

Functions
---------
- :func:`exit_angle_rad`, :func:`deviation_rad` — ``L_out(ω)``: exit angle and deviation;
- :func:`entry_limit_rad`, :func:`deviation_range_rad` — where the path exists;
- :func:`deviation_slope`, :func:`concentration` — ``dD/dω`` and the intensity ratio
  ``I(ω) = |dω/dD|`` (the paper's eq. (1) read as a concentration, see below);
- :func:`incidence_from_deviation_rad` — the inverse table ``D → ω``, both branches;
- :func:`cumulative_fraction` — the pixel-integrated form: the fraction of entry angles
  whose deviation is below D (finite bins at the caustic);
- :class:`Table2D` — the paper's two tables (Fig. 7 (a) ω → I, (b) L_out → ω) sampled on a
  grid, with ``I`` by finite differences exactly as eq. (1) defines it.

References
----------
H. Furuta, G. Sun, T. Tamaki, K. Kaneda (2011), "A Fast Method for Rendering a Halo Using an
intensity table calculated from the ratio of incident light and outgoing light in an ice
crystal", IPSJ SIG Technical Report 2011-CG-142 No. 20, §4.1 eq. (1), §4.3 Fig. 7, §5.1 Fig. 9.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

#: Apex of the 22° halo wedge (prism face to the prism face two over), radians.
APEX_60_RAD = math.pi / 3.0
#: Apex of the 46° halo wedge (prism face to basal face), radians.
APEX_90_RAD = math.pi / 2.0

#: Bisection steps of the inverse table: the bracket (< π/2 wide) shrinks below 1e-16 rad.
_BISECTION_STEPS = 60


def _n_apex(n, apex_rad):
    n = np.asarray(n, dtype=float)
    apex = np.asarray(apex_rad, dtype=float)
    if np.any(~np.isfinite(n)) or np.any(n <= 1.0):
        raise ValueError(f"n must be finite and > 1, got {n!r}")
    if np.any(~np.isfinite(apex)) or np.any(apex <= 0.0) or np.any(apex >= math.pi):
        raise ValueError(f"apex_rad must be in (0, pi), got {apex!r}")
    return n, apex


def entry_limit_rad(n, apex_rad=APEX_60_RAD):
    """Smallest in-plane entry angle whose ray can leave by the exit face.

    Parameters
    ----------
    n : float or array_like
        Refractive index of ice (> 1).
    apex_rad : float or array_like
        Wedge apex angle, radians (60° or 90° for halos).

    Returns
    -------
    ndarray
        ``ω_lim = asin(n sin(A − asin(1/n)))``, radians: below it the ray meets the exit face
        beyond the critical angle (total internal reflection). 13.465° for n = 1.31, A = 60°;
        57.80° for A = 90°. NaN where no entry angle exits (``A`` above twice the critical
        angle).
    """
    n, apex = _n_apex(n, apex_rad)
    s = n * np.sin(apex - np.arcsin(1.0 / n))
    with np.errstate(invalid="ignore"):
        return np.where(np.abs(s) <= 1.0, np.arcsin(np.clip(s, -1.0, 1.0)), np.nan)


def incidence_at_minimum_deviation_rad(n, apex_rad=APEX_60_RAD):
    """Entry angle of the symmetric passage, ``asin(n sin(A/2))``, radians (40.92° at n 1.31)."""
    n, apex = _n_apex(n, apex_rad)
    with np.errstate(invalid="ignore"):
        return np.arcsin(n * np.sin(0.5 * apex))


def minimum_deviation_rad(n, apex_rad=APEX_60_RAD):
    """Minimum deviation ``D_min = 2 asin(n sin(A/2)) − A``, radians (21.839° at n 1.31)."""
    n, apex = _n_apex(n, apex_rad)
    with np.errstate(invalid="ignore"):
        return 2.0 * np.arcsin(n * np.sin(0.5 * apex)) - apex


def deviation_range_rad(n, apex_rad=APEX_60_RAD):
    """Deviations the wedge produces for in-plane rays: ``(D_min, D_max)``, radians.

    ``D_max = ω_lim + π/2 − A`` is reached at both ends of the entry range (grazing entry
    and grazing exit are each other's reverse): 21.839° to 43.465° for n = 1.31, A = 60°;
    45.733° to 57.80° for A = 90°.
    """
    n, apex = _n_apex(n, apex_rad)
    return minimum_deviation_rad(n, apex), entry_limit_rad(n, apex) + 0.5 * math.pi - apex


def _angles(incidence_rad, n, apex_rad):
    """Internal angles ``(ω, r1, r2, e, valid)`` with NaN where the path does not exist."""
    n, apex = _n_apex(n, apex_rad)
    w = np.asarray(incidence_rad, dtype=float)
    w, n, apex = np.broadcast_arrays(w, n, apex)
    r1 = np.arcsin(np.sin(w) / n)
    r2 = apex - r1
    s = n * np.sin(r2)
    valid = (np.abs(w) <= 0.5 * math.pi) & (np.abs(s) <= 1.0) & np.isfinite(w)
    with np.errstate(invalid="ignore"):
        e = np.where(valid, np.arcsin(np.clip(s, -1.0, 1.0)), np.nan)
    return w, r1, r2, e, valid, apex


def exit_angle_rad(incidence_rad, n, apex_rad=APEX_60_RAD):
    """Exit angle from the exit face's normal, ``e = asin(n sin(A − asin(sin ω / n)))``.

    Parameters
    ----------
    incidence_rad : array_like
        In-plane entry angle ω from the entry face's normal, radians, in [−π/2, π/2].
    n : float or array_like
        Refractive index (broadcasts against ``incidence_rad``).
    apex_rad : float or array_like
        Wedge apex, radians.

    Returns
    -------
    ndarray
        Exit angle, radians; NaN where the ray is totally reflected at the exit face
        (ω below :func:`entry_limit_rad`) or ``|ω| > π/2``.
    """
    return _angles(incidence_rad, n, apex_rad)[3]


def deviation_rad(incidence_rad, n, apex_rad=APEX_60_RAD):
    """The paper's ``L_out(ω)``: deviation of the outgoing ray, ``D = ω + e − A``, radians.

    The angle between the incident and the outgoing travel directions, i.e. the outgoing
    direction measured from the sun — the quantity whose concentration makes the halo
    (DESIGN §2). NaN where the path does not exist. Shapes broadcast as in
    :func:`exit_angle_rad`.
    """
    w, _, _, e, _, apex = _angles(incidence_rad, n, apex_rad)
    return w + e - apex


def deviation_slope(incidence_rad, n, apex_rad=APEX_60_RAD):
    """``dD/dω = 1 − cos ω cos r2 / (cos r1 cos e)`` (dimensionless); NaN where invalid.

    Negative below the symmetric passage, zero at minimum deviation, positive above; −∞ at
    the entry limit (grazing exit).
    """
    w, r1, r2, e, _, _ = _angles(incidence_rad, n, apex_rad)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 1.0 - np.cos(w) * np.cos(r2) / (np.cos(r1) * np.cos(e))


def concentration(incidence_rad, n, apex_rad=APEX_60_RAD):
    """The intensity ratio of the paper, as a concentration: ``I(ω) = |dω/dD|``.

    Parameters
    ----------
    incidence_rad : array_like
        Entry angle ω, radians.
    n : float or array_like
        Refractive index.
    apex_rad : float or array_like
        Wedge apex, radians.

    Returns
    -------
    ndarray
        ``I(ω) = lim Δω / |L_out(ω + Δω) − L_out(ω)| = 1 / |dD/dω|`` (dimensionless): how
        many radians of entry angle crowd into one radian of deviation. Infinite at
        minimum deviation, 0 at the entry limit, NaN where the path does not exist.

    Notes
    -----
    The paper's eq. (1) prints ``I(ω) = (Δω / |L_out(ω+Δω) − L_out(ω)|)^−1``, i.e.
    ``|ΔL_out/Δω|``. That extra ``^−1`` contradicts its own text ("the ratio shows how much
    the outgoing light is concentrated") and its Fig. 9 (zero up to 22°, maximum near 22°,
    falling beyond): ``|ΔL_out/Δω|`` is *zero* at minimum deviation. Only the concentration
    fits, so that is what is computed here (DESIGN §2). Near the minimum
    ``I ∝ (D − D_min)^(−1/2)``: point samples diverge; use :func:`cumulative_fraction` for
    pixel values.
    """
    with np.errstate(divide="ignore"):
        return 1.0 / np.abs(deviation_slope(incidence_rad, n, apex_rad))


def incidence_from_deviation_rad(deviation, n, apex_rad=APEX_60_RAD):
    """The inverse table ``L_out → ω``: both entry angles that give a deviation.

    Parameters
    ----------
    deviation : array_like
        Deviation D, radians.
    n : float or array_like
        Refractive index (broadcasts against ``deviation``).
    apex_rad : float or array_like
        Wedge apex, radians.

    Returns
    -------
    omega_lo, omega_hi : ndarray
        Entry angles, radians, one on each side of minimum deviation
        (``ω_lim ≤ ω_lo ≤ ω_md ≤ ω_hi ≤ π/2``); NaN where D is outside
        :func:`deviation_range_rad`. At D_min both equal ``ω_md``.

    Notes
    -----
    ``ω_hi`` is found by bisection on the increasing branch ``[ω_md, π/2]`` (to 1e-16 rad);
    ``ω_lo = e(ω_hi)`` exactly, because the reversed ray enters at the old exit angle and
    leaves at the old entry angle with the same deviation (reciprocity of the symmetric
    wedge).
    """
    n, apex = _n_apex(n, apex_rad)
    d, n, apex = np.broadcast_arrays(np.asarray(deviation, dtype=float), n, apex)
    d_min, d_max = deviation_range_rad(n, apex)
    ok = np.isfinite(d) & (d >= d_min) & (d <= d_max)
    lo = incidence_at_minimum_deviation_rad(n, apex)
    hi = np.full(d.shape, 0.5 * math.pi)
    lo = np.array(lo, dtype=float, copy=True)
    target = np.where(ok, d, d_min)
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        above = deviation_rad(mid, n, apex) > target
        hi = np.where(above, mid, hi)
        lo = np.where(above, lo, mid)
    omega_hi = 0.5 * (lo + hi)
    omega_lo = exit_angle_rad(omega_hi, n, apex)
    nan = np.full(d.shape, np.nan)
    return np.where(ok, omega_lo, nan), np.where(ok, omega_hi, nan)


def cumulative_fraction(deviation, n, apex_rad=APEX_60_RAD, weight="uniform"):
    """Pixel-integrated table: the fraction of entry angles whose deviation is below D.

    Parameters
    ----------
    deviation : array_like
        Deviation D, radians.
    n : float or array_like
        Refractive index (broadcasts).
    apex_rad : float or array_like
        Wedge apex, radians.
    weight : {"uniform", "cos"}
        Measure on the entry angles of the valid range ``[ω_lim, π/2]``: ``"uniform"``
        (dω, crystals spinning uniformly about the c-axis) or ``"cos"`` (cos ω dω: each
        entry angle weighted by the entry face's projected area, the cos θ of eq. (2)).

    Returns
    -------
    ndarray
        ``F(D) = [W(ω_hi(D)) − W(ω_lo(D))] / [W(π/2) − W(ω_lim)]`` with ``W(ω) = ω`` or
        ``sin ω``: 0 below D_min, 1 above D_max, continuous and finite everywhere.

    Notes
    -----
    ``dF/dD = [w(ω_lo) I(ω_lo) + w(ω_hi) I(ω_hi)] / ∫w dω``: the density of deviations is the
    concentration summed over both branches. A bin ``[D_a, D_b]`` holds ``F(D_b) − F(D_a)``,
    finite even when it contains the caustic at D_min (DESIGN §2).
    """
    if weight not in ("uniform", "cos"):
        raise ValueError(f"weight must be 'uniform' or 'cos', got {weight!r}")
    W = (lambda w: w) if weight == "uniform" else np.sin
    n, apex = _n_apex(n, apex_rad)
    d, n, apex = np.broadcast_arrays(np.asarray(deviation, dtype=float), n, apex)
    d_min, d_max = deviation_range_rad(n, apex)
    w_lim = entry_limit_rad(n, apex)
    dc = np.clip(d, d_min, d_max)
    w_lo, w_hi = incidence_from_deviation_rad(dc, n, apex)
    total = W(0.5 * math.pi) - W(w_lim)
    f = (W(w_hi) - W(w_lo)) / total
    f = np.where(d >= d_max, 1.0, np.where(d <= d_min, 0.0, f))
    return np.clip(f, 0.0, 1.0)


@dataclass(frozen=True)
class Table2D:
    """The paper's two tables for one refractive index and wedge (its Fig. 7).

    Build with :meth:`build` (the preprocessing step). Attributes are read-only arrays.

    Attributes
    ----------
    n : float
        Refractive index.
    apex_rad : float
        Wedge apex, radians.
    incidence_rad : ndarray, shape (M,)
        Table (a), entry-angle grid, uniform over ``[ω_lim, π/2]``, radians.
    deviation_rad : ndarray, shape (M,)
        ``L_out`` on that grid (closed form), radians.
    intensity : ndarray, shape (M − 1,)
        Eq. (1) as a concentration by finite differences on the grid,
        ``Δω / |L_out(ω_{k+1}) − L_out(ω_k)|``, for the cell between grid points k and k+1
        (finite everywhere: it is the cell mean of ``I``).
    inverse_s : ndarray, shape (K,)
        Table (b) abscissa, ``s = sqrt(D − D_min)`` uniform over ``[0, sqrt(D_max − D_min)]``,
        sqrt(rad).
    inverse_lo_rad, inverse_hi_rad : ndarray, shape (K,)
        Both entry angles at each ``s`` (exact, from :func:`incidence_from_deviation_rad`).
    """

    n: float
    apex_rad: float
    incidence_rad: np.ndarray = field(repr=False)
    deviation_rad: np.ndarray = field(repr=False)
    intensity: np.ndarray = field(repr=False)
    inverse_s: np.ndarray = field(repr=False)
    inverse_lo_rad: np.ndarray = field(repr=False)
    inverse_hi_rad: np.ndarray = field(repr=False)

    @classmethod
    def build(cls, n, apex_rad=APEX_60_RAD, samples=4097):
        """Tabulate both tables with ``samples`` entries each.

        Parameters
        ----------
        n : float
            Refractive index.
        apex_rad : float
            Wedge apex, radians.
        samples : int
            Grid points of each table (>= 3).
        """
        samples = int(samples)
        if samples < 3:
            raise ValueError(f"samples must be >= 3, got {samples!r}")
        n = float(n)
        apex = float(apex_rad)
        w_lim = float(entry_limit_rad(n, apex))
        if not math.isfinite(w_lim):
            raise ValueError(f"no in-plane ray leaves a {math.degrees(apex):g}° wedge at n = {n:g}")
        w = np.linspace(w_lim, 0.5 * math.pi, samples)
        d_min, d_max = (float(v) for v in deviation_range_rad(n, apex))
        d = deviation_rad(w, n, apex)
        d[0] = d_max  # grazing exit, e = π/2 exactly
        with np.errstate(divide="ignore"):
            ratio = np.diff(w) / np.abs(np.diff(d))
        s = np.linspace(0.0, math.sqrt(d_max - d_min), samples)
        lo, hi = incidence_from_deviation_rad(np.minimum(d_min + s * s, d_max), n, apex)
        arrays = (w, d, ratio, s, lo, hi)
        for a in arrays:
            a.setflags(write=False)
        return cls(n, apex, *arrays)

    def intensity_at(self, incidence_rad):
        """Table (a) lookup of ``I`` at entry angles (cell value; 0 outside), shape as input."""
        w = np.asarray(incidence_rad, dtype=float)
        k = np.searchsorted(self.incidence_rad, w, side="right") - 1
        inside = ((k >= 0) & (k < self.intensity.size)) | (w == self.incidence_rad[-1])
        k = np.clip(k, 0, self.intensity.size - 1)
        return np.where(inside, self.intensity[k], 0.0)

    def incidence_from_deviation(self, deviation):
        """Table (b) lookup, both branches: ``(omega_lo, omega_hi)``, radians (NaN outside).

        Linear interpolation in ``s = sqrt(D − D_min)``, in which both branches are smooth:
        ``ω − ω_md ∝ ±s`` at the caustic and ``ω_lo − ω_lim ∝ (D_max − D)²`` at grazing exit.
        """
        d = np.asarray(deviation, dtype=float)
        d_min = float(minimum_deviation_rad(self.n, self.apex_rad))
        d_max = d_min + self.inverse_s[-1] ** 2
        ok = np.isfinite(d) & (d >= d_min) & (d <= d_max)
        s_q = np.sqrt(np.clip(d - d_min, 0.0, None))
        omega_lo = np.where(ok, np.interp(s_q, self.inverse_s, self.inverse_lo_rad), np.nan)
        omega_hi = np.where(ok, np.interp(s_q, self.inverse_s, self.inverse_hi_rad), np.nan)
        return omega_lo, omega_hi
