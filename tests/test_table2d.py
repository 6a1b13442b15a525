"""The paper's 2-D table: closed-form prism values (known_values.md), vector Snell, the caustic."""

import math

import numpy as np
import pytest

from halo_addon.core import table2d
from halo_addon.core.ice import refractive_index_Warren2008
from halo_addon.core.optics import refract
from halo_addon.core.table2d import (
    APEX_60_RAD,
    APEX_90_RAD,
    Table2D,
    concentration,
    cumulative_fraction,
    deviation_range_rad,
    deviation_rad,
    deviation_slope,
    entry_limit_rad,
    exit_angle_rad,
    incidence_from_deviation_rad,
    minimum_deviation_rad,
)

N_ICE = 1.31
#: known_values.md quotes three decimals of a degree.
KNOWN_3DP_DEG = 6e-4
#: known_values.md quotes 57.80 with two decimals.
KNOWN_2DP_DEG = 6e-3
#: Closed form against vector Snell through explicit face normals: float64 rounding.
SNELL_ABS_RAD = 1e-12
#: Bisection to 1e-16 rad, then one deviation evaluation (a few ulps).
INVERSE_ABS_RAD = 1e-12
#: Table (b) at 4097 entries, linear in sqrt(D − D_min): interpolation error.
TABLE_INVERSE_ABS_RAD = 2e-6
#: Finite-difference cell means against the analytic I at the cell centre, away from the caustic
#: (second-order midpoint error at a 0.019° grid).
FD_REL = 1e-4
#: The caustic's exponent from a log–log fit over D − D_min in 1e-7..1e-4 rad: the next term
#: of the expansion changes the local slope by O(sqrt(D − D_min)) ~ 1e-2 at the top end.
CAUSTIC_SLOPE_ABS = 0.01


def test_minimum_deviation_60_and_90_degree_wedges():
    assert math.degrees(minimum_deviation_rad(N_ICE)) == pytest.approx(21.839, abs=KNOWN_3DP_DEG)
    assert math.degrees(minimum_deviation_rad(N_ICE, APEX_90_RAD)) == pytest.approx(45.733, abs=KNOWN_3DP_DEG)


def test_minimum_deviation_per_wavelength_red_inside():
    n = refractive_index_Warren2008(np.array([400.0, 550.0, 700.0]))
    d_deg = np.degrees(minimum_deviation_rad(n))  # vectorised over n
    assert d_deg[1] == pytest.approx(21.915, abs=KNOWN_3DP_DEG)
    assert d_deg[0] == pytest.approx(22.554, abs=KNOWN_3DP_DEG)
    assert d_deg[2] == pytest.approx(21.604, abs=KNOWN_3DP_DEG)
    assert d_deg[2] < d_deg[1] < d_deg[0]


def test_entry_limit_and_deviation_range_60_degree_wedge():
    assert math.degrees(entry_limit_rad(N_ICE)) == pytest.approx(13.465, abs=KNOWN_3DP_DEG)
    d_min, d_max = np.degrees(deviation_range_rad(N_ICE))
    assert d_min == pytest.approx(21.839, abs=KNOWN_3DP_DEG)
    assert d_max == pytest.approx(43.465, abs=KNOWN_3DP_DEG)
    # Every valid entry angle lands inside the range; just below the limit the ray is trapped.
    w = np.linspace(entry_limit_rad(N_ICE), 0.5 * math.pi, 2001)
    d = np.degrees(deviation_rad(w, N_ICE))
    assert np.all(np.isfinite(d))
    assert d.min() >= d_min - 1e-9 and d.max() <= d_max + 1e-9
    assert np.isnan(deviation_rad(entry_limit_rad(N_ICE) - 1e-6, N_ICE))
    assert np.isnan(exit_angle_rad(math.radians(-10.0), N_ICE))


def test_entry_limit_and_deviation_range_90_degree_wedge():
    assert math.degrees(entry_limit_rad(N_ICE, APEX_90_RAD)) == pytest.approx(57.80, abs=KNOWN_2DP_DEG)
    d_min, d_max = np.degrees(deviation_range_rad(N_ICE, APEX_90_RAD))
    assert d_min == pytest.approx(45.733, abs=KNOWN_3DP_DEG)
    assert d_max == pytest.approx(57.80, abs=KNOWN_2DP_DEG)


@pytest.mark.parametrize("apex_rad", [APEX_60_RAD, APEX_90_RAD])
def test_closed_form_matches_vector_snell_through_two_faces(apex_rad):
    """Trace the in-plane ray with optics.refract through an explicit wedge and compare."""
    w = np.linspace(float(entry_limit_rad(N_ICE, apex_rad)) + 1e-6, 0.5 * math.pi - 1e-6, 101)
    # Outward normals: entry face (0, 1); the exit face meets it at the apex, so its outward
    # normal is turned by π − A towards +x.
    n_entry = np.array([0.0, 1.0, 0.0])
    n_exit = np.array([math.sin(apex_rad), -math.cos(apex_rad), 0.0])
    # Sun on the side of −x from the entry normal: travel direction tilted by ω.
    d_in = np.stack([np.sin(w), -np.cos(w), np.zeros_like(w)], axis=1)
    inside, tir1 = refract(d_in, n_entry, N_ICE)
    out, tir2 = refract(inside, n_exit, 1.0 / N_ICE)
    assert not tir1.any() and not tir2.any()
    assert np.all(inside @ n_exit > 0.0)  # heading for the exit face, not back
    deviation = np.arccos(np.clip(np.sum(d_in * out, axis=1), -1.0, 1.0))
    np.testing.assert_allclose(deviation, deviation_rad(w, N_ICE, apex_rad), atol=SNELL_ABS_RAD)
    exit_angle = np.arccos(out @ n_exit)
    np.testing.assert_allclose(exit_angle, exit_angle_rad(w, N_ICE, apex_rad), atol=SNELL_ABS_RAD)


def test_both_branches_reproduce_the_deviation():
    d_min, d_max = deviation_range_rad(N_ICE)
    d = np.linspace(d_min, d_max, 501)
    lo, hi = incidence_from_deviation_rad(d, N_ICE)
    np.testing.assert_allclose(deviation_rad(lo, N_ICE), d, atol=INVERSE_ABS_RAD)
    np.testing.assert_allclose(deviation_rad(hi, N_ICE), d, atol=INVERSE_ABS_RAD)
    w_md = table2d.incidence_at_minimum_deviation_rad(N_ICE)
    assert np.all(lo <= w_md + INVERSE_ABS_RAD) and np.all(hi >= w_md - INVERSE_ABS_RAD)
    assert np.all(lo >= entry_limit_rad(N_ICE) - INVERSE_ABS_RAD) and np.all(hi <= 0.5 * math.pi)
    # Slopes on the two branches have opposite signs (one each side of minimum deviation).
    inner = slice(5, -5)
    assert np.all(deviation_slope(lo[inner], N_ICE) < 0.0) and np.all(deviation_slope(hi[inner], N_ICE) > 0.0)
    lo_out, hi_out = incidence_from_deviation_rad(np.array([d_min - 1e-3, d_max + 1e-3]), N_ICE)
    assert np.all(np.isnan(lo_out)) and np.all(np.isnan(hi_out))


def test_inverse_is_vectorised_over_refractive_index():
    n = np.array([1.30, 1.31, 1.32])[:, None]
    d = np.radians(np.array([23.0, 30.0, 40.0]))[None, :]
    lo, hi = incidence_from_deviation_rad(d, n)
    assert lo.shape == (3, 3)
    np.testing.assert_allclose(deviation_rad(hi, n), np.broadcast_to(d, (3, 3)), atol=INVERSE_ABS_RAD)


@pytest.mark.parametrize("apex_rad", [APEX_60_RAD, APEX_90_RAD])
def test_table_inverse_matches_exact_inverse(apex_rad):
    table = Table2D.build(N_ICE, apex_rad)
    d_min, d_max = deviation_range_rad(N_ICE, apex_rad)
    d = np.linspace(d_min, d_max, 997)
    lo, hi = incidence_from_deviation_rad(d, N_ICE, apex_rad)
    t_lo, t_hi = table.incidence_from_deviation(d)
    np.testing.assert_allclose(t_lo, lo, atol=TABLE_INVERSE_ABS_RAD)
    np.testing.assert_allclose(t_hi, hi, atol=TABLE_INVERSE_ABS_RAD)


def test_finite_difference_table_matches_analytic_concentration():
    table = Table2D.build(N_ICE)
    mid = 0.5 * (table.incidence_rad[1:] + table.incidence_rad[:-1])
    far = np.abs(np.degrees(table.deviation_rad[1:]) - 21.839) > 0.5  # away from the caustic
    far &= mid > table.incidence_rad[0] + math.radians(1.0)  # and from grazing exit
    np.testing.assert_allclose(table.intensity[far], concentration(mid[far], N_ICE), rtol=FD_REL)
    assert np.all(np.isfinite(table.intensity))


def test_concentration_is_the_papers_fig9_shape():
    """Fig. 9: nothing below ~22°, the maximum at ~22°, falling beyond (not the printed ^-1)."""
    d_min, d_max = deviation_range_rad(N_ICE)
    step = math.radians(0.1)
    edges = d_min + step * np.arange(-50, int((d_max - d_min) / step) + 1)  # D_min on an edge
    density = np.diff(cumulative_fraction(edges, N_ICE)) / np.diff(edges)
    assert np.all(density[:50] == 0.0)
    k = int(np.argmax(density))
    assert k == 50  # the bin just above D_min
    assert np.all(np.diff(density[k:]) < 0.0)


def test_caustic_exponent_minus_one_half():
    d_min = minimum_deviation_rad(N_ICE)
    x = np.logspace(-7, -4, 13)
    lo, hi = incidence_from_deviation_rad(d_min + x, N_ICE)
    for branch in (lo, hi):
        slope = np.polyfit(np.log(x), np.log(concentration(branch, N_ICE)), 1)[0]
        assert slope == pytest.approx(-0.5, abs=CAUSTIC_SLOPE_ABS)
    # The paper's finite-difference table (eq. 1 on a grid), cells beyond the minimum.
    table = Table2D.build(N_ICE, samples=65537)
    cell_d = 0.5 * (table.deviation_rad[1:] + table.deviation_rad[:-1]) - d_min
    beyond = np.arange(cell_d.size) > np.argmin(cell_d)
    sel = beyond & (cell_d > 1e-6) & (cell_d < 1e-4)
    slope_fd = np.polyfit(np.log(cell_d[sel]), np.log(table.intensity[sel]), 1)[0]
    assert slope_fd == pytest.approx(-0.5, abs=CAUSTIC_SLOPE_ABS)
    # Pixel-integrated form: the cumulative fraction grows as (D − D_min)^(+1/2).
    slope_f = np.polyfit(np.log(x), np.log(cumulative_fraction(d_min + x, N_ICE)), 1)[0]
    assert slope_f == pytest.approx(0.5, abs=CAUSTIC_SLOPE_ABS)


@pytest.mark.parametrize("weight", ["uniform", "cos"])
def test_cumulative_fraction_is_the_integral_of_the_branch_concentrations(weight):
    d_min, d_max = deviation_range_rad(N_ICE)
    edges = np.linspace(d_min, d_max, 2001)
    f = cumulative_fraction(edges, N_ICE, weight=weight)
    assert f[0] == 0.0 and f[-1] == 1.0 and np.all(np.diff(f) >= 0.0)
    assert cumulative_fraction(d_min - 0.1, N_ICE) == 0.0 and cumulative_fraction(d_max + 0.1, N_ICE) == 1.0
    centres = 0.5 * (edges[1:] + edges[:-1])
    lo, hi = incidence_from_deviation_rad(centres, N_ICE)
    w = (lambda a: np.ones_like(a)) if weight == "uniform" else np.cos
    w_lim = float(entry_limit_rad(N_ICE))
    total = (0.5 * math.pi - w_lim) if weight == "uniform" else (1.0 - math.sin(w_lim))
    density = (w(lo) * concentration(lo, N_ICE) + w(hi) * concentration(hi, N_ICE)) / total
    numeric = np.diff(f) / np.diff(edges)
    # Away from both singular ends the midpoint derivative is second-order accurate.
    ok = (centres > d_min + math.radians(0.5)) & (centres < d_max - math.radians(0.5))
    np.testing.assert_allclose(numeric[ok], density[ok], rtol=1e-3)


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="n must be"):
        deviation_rad(0.5, 0.9)
    with pytest.raises(ValueError, match="n must be"):
        minimum_deviation_rad(float("nan"))
    with pytest.raises(ValueError, match="apex_rad"):
        entry_limit_rad(N_ICE, 4.0)
    with pytest.raises(ValueError, match="weight"):
        cumulative_fraction(0.4, N_ICE, weight="sin")
    with pytest.raises(ValueError, match="samples"):
        Table2D.build(N_ICE, samples=2)
