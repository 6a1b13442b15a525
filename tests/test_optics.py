"""Interface optics and the ice index against closed forms and known_values.md: Fresnel (normal
incidence, R + T = 1 from the transmission amplitudes, Brewster, critical angle), Snell's law and
reversibility of ``refract``, minimum deviation of the 22° and 46° wedges (closed form and a
numerical minimum over ``refract``), its dispersion with the Warren & Brandt (2008) index, and
the two-face Fresnel transmission along the minimum-deviation paths."""

import math

import numpy as np
import pytest

from halo_addon.core.ice import check_refractive_index, refractive_index_Warren2008, wavelength_range_nm
from halo_addon.core.optics import critical_angle_rad, fresnel_reflectance, minimum_deviation_rad, reflect, refract

N_ICE = 1.31
#: known_values.md gives angles to 3 decimals: half a unit in the last place.
DEG3_TOL = 5e-4
#: known_values.md gives fractions to 5 decimals (R0) or 4 decimals (path transmissions).
FRAC5_TOL = 5e-6
FRAC4_TOL = 5e-5
#: Identities (R + T = 1, Snell, reversibility) hold to double-precision rounding.
ROUNDING_TOL = 1e-12
#: Numerical minimum of the deviation over a 1e-7 rad grid refined by golden section.
MIN_SEARCH_TOL_DEG = 1e-6


def _transmittance_from_amplitudes(cos_i, m):
    """Unpolarised T from the Fresnel transmission amplitudes (Born & Wolf §1.5.2), not via 1 − R."""
    sin2_t = (1.0 - cos_i**2) / m**2
    cos_t = np.sqrt(1.0 - sin2_t)
    ts = 2.0 * cos_i / (cos_i + m * cos_t)
    tp = 2.0 * cos_i / (m * cos_i + cos_t)
    factor = m * cos_t / cos_i  # ratio of transmitted to incident beam power per unit amplitude²
    return 0.5 * factor * (ts**2 + tp**2)


def test_fresnel_normal_incidence_R0():
    assert fresnel_reflectance(1.0, N_ICE) == pytest.approx(0.01801, abs=FRAC5_TOL)
    assert fresnel_reflectance(1.0, N_ICE) == pytest.approx(((N_ICE - 1) / (N_ICE + 1)) ** 2, abs=ROUNDING_TOL)
    # the same from inside the ice (reciprocity at normal incidence)
    assert fresnel_reflectance(1.0, 1.0 / N_ICE) == pytest.approx(((N_ICE - 1) / (N_ICE + 1)) ** 2, abs=ROUNDING_TOL)


@pytest.mark.parametrize("m", [N_ICE, 1.0 / N_ICE, 1.5, 1.0 / 1.7])
def test_fresnel_R_plus_T_is_one(m):
    crit = 0.0 if m >= 1.0 else math.sqrt(1.0 - m * m)  # cos of the critical angle
    cos_i = np.linspace(crit + 1e-6, 1.0, 2001)
    r = fresnel_reflectance(cos_i, m)
    assert np.all((r >= 0.0) & (r <= 1.0))
    assert np.max(np.abs(r + _transmittance_from_amplitudes(cos_i, m) - 1.0)) < ROUNDING_TOL * 10


def test_critical_angle_and_total_internal_reflection():
    crit_deg = math.degrees(float(critical_angle_rad(N_ICE)))
    assert crit_deg == pytest.approx(49.761, abs=DEG3_TOL)
    angles_deg = np.array([0.0, 30.0, 49.0, crit_deg - 0.01])
    assert np.all(fresnel_reflectance(np.cos(np.radians(angles_deg)), 1.0 / N_ICE) < 1.0)
    beyond_deg = np.array([crit_deg + 0.01, 60.0, 80.0, 89.99])
    assert np.all(fresnel_reflectance(np.cos(np.radians(beyond_deg)), 1.0 / N_ICE) == 1.0)
    _, tir = refract(np.stack([np.sin(np.radians(beyond_deg)), np.zeros(4), -np.cos(np.radians(beyond_deg))], 1),
                     np.array([0.0, 0.0, 1.0]), 1.0 / N_ICE)
    assert np.all(tir)


@pytest.mark.parametrize("m", [N_ICE, 1.0 / N_ICE])
def test_brewster_angle_p_reflectance_vanishes(m):
    # At Brewster's angle tan i = m, R_p = 0 and i + t = 90°, so R_s = sin²(i − t) = cos²(2i)
    # and the unpolarised R is half of it.
    i = math.atan(m)
    assert float(fresnel_reflectance(math.cos(i), m)) == pytest.approx(0.5 * math.cos(2.0 * i) ** 2, abs=ROUNDING_TOL)
    # and it is the minimum of R_p: the unpolarised R minus R_s/2 is ≥ 0 either side
    for di in (-0.05, 0.05):
        j = i + di
        t = math.asin(math.sin(j) / m)
        rs = (math.sin(j - t) / math.sin(j + t)) ** 2
        assert float(fresnel_reflectance(math.cos(j), m)) - 0.5 * rs > 1e-6


def test_snell_law_for_refract():
    rng = np.random.default_rng(11)
    normal = rng.normal(size=(500, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, tir = refract(d, normal, N_ICE)  # entering ice never totally reflects
    assert not tir.any()
    assert np.allclose(np.linalg.norm(t, axis=1), 1.0, atol=ROUNDING_TOL)
    sin_i = np.linalg.norm(np.cross(d, normal), axis=1)
    sin_t = np.linalg.norm(np.cross(t, normal), axis=1)
    assert np.max(np.abs(sin_i - N_ICE * sin_t)) < ROUNDING_TOL
    # same side of the interface as the travel direction, and coplanar with d and the normal
    assert np.all(np.sign(np.sum(t * normal, 1)) == np.sign(np.sum(d * normal, 1)))
    assert np.max(np.abs(np.einsum("bk,bk->b", np.cross(d, normal), t))) < ROUNDING_TOL


def test_refraction_is_reversible():
    rng = np.random.default_rng(12)
    normal = np.array([0.0, 0.0, 1.0])
    d = rng.normal(size=(300, 3))
    d[:, 2] = -np.abs(d[:, 2])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t, _ = refract(d, normal, N_ICE)
    back, tir = refract(-t, normal, 1.0 / N_ICE)
    assert not tir.any()
    assert np.max(np.abs(back + d)) < ROUNDING_TOL * 10


def test_reflect_mirrors():
    d = np.array([[0.6, 0.0, -0.8]])
    assert np.allclose(reflect(d, np.array([0.0, 0.0, 1.0])), [[0.6, 0.0, 0.8]], atol=ROUNDING_TOL)


def _wedge_deviation_deg(i_rad, apex_rad, n):
    """Deviation through a wedge of apex A computed by tracing with ``refract`` in its plane."""
    n1 = np.array([-math.cos(apex_rad / 2), -math.sin(apex_rad / 2), 0.0])  # entry face, outward
    n2 = np.array([math.cos(apex_rad / 2), -math.sin(apex_rad / 2), 0.0])  # exit face, outward
    # incoming travel direction at angle i to -n1, turned clockwise so that at i = (D + A)/2
    # the ray inside runs parallel to the base (the apex points to -y)
    rot = np.array([[math.cos(i_rad), math.sin(i_rad), 0.0], [-math.sin(i_rad), math.cos(i_rad), 0.0], [0, 0, 1.0]])
    d = rot @ (-n1)
    t, _ = refract(d, n1, n)
    out, tir = refract(t, n2, 1.0 / n)
    return np.inf if tir else math.degrees(math.acos(np.clip(d @ out, -1, 1)))


@pytest.mark.parametrize("apex_deg, known_deg", [(60.0, 21.839), (90.0, 45.733)])
def test_minimum_deviation(apex_deg, known_deg):
    apex = math.radians(apex_deg)
    assert math.degrees(float(minimum_deviation_rad(apex, N_ICE))) == pytest.approx(known_deg, abs=DEG3_TOL)
    # the same minimum found numerically by tracing through the wedge with refract()
    lo, hi = math.radians(apex_deg / 2.0), math.radians(89.9)  # both branches exit here
    g = (math.sqrt(5) - 1) / 2
    for _ in range(200):
        a, b = hi - g * (hi - lo), lo + g * (hi - lo)
        if _wedge_deviation_deg(a, apex, N_ICE) < _wedge_deviation_deg(b, apex, N_ICE):
            hi = b
        else:
            lo = a
    d_min = _wedge_deviation_deg(0.5 * (lo + hi), apex, N_ICE)
    assert d_min == pytest.approx(math.degrees(float(minimum_deviation_rad(apex, N_ICE))), abs=MIN_SEARCH_TOL_DEG)
    # symmetric passage at the minimum: entry angle (D + A)/2
    assert math.degrees(0.5 * (lo + hi)) == pytest.approx(0.5 * (d_min + apex_deg), abs=1e-3)


def test_minimum_deviation_dispersion_Warren2008():
    apex = math.radians(60.0)
    n550 = refractive_index_Warren2008(550.0)
    assert n550 == pytest.approx(1.3110, abs=5e-5)
    assert math.degrees(float(minimum_deviation_rad(apex, n550))) == pytest.approx(21.915, abs=DEG3_TOL)
    d400 = math.degrees(float(minimum_deviation_rad(apex, refractive_index_Warren2008(400.0))))
    d700 = math.degrees(float(minimum_deviation_rad(apex, refractive_index_Warren2008(700.0))))
    assert d400 == pytest.approx(22.554, abs=DEG3_TOL)
    assert d700 == pytest.approx(21.604, abs=DEG3_TOL)
    assert d700 < d400  # red inside
    wl = np.linspace(*wavelength_range_nm(), 50)
    n = refractive_index_Warren2008(wl)
    assert n.shape == wl.shape and np.all(np.diff(n) < 0)  # normal dispersion across the visible


@pytest.mark.parametrize("bad", [389.0, 781.0, 1000.0, float("nan"), [500.0, 300.0]])
def test_index_outside_table_raises_naming_wavelength(bad):
    with pytest.raises(ValueError, match="wavelength_nm"):
        refractive_index_Warren2008(bad)


@pytest.mark.parametrize("bad", [1.0, 0.9, float("nan"), float("inf"), "ice"])
def test_check_refractive_index_names_argument(bad):
    with pytest.raises(ValueError, match="refractive_index"):
        check_refractive_index(bad)


@pytest.mark.parametrize("apex_deg, known_T", [(60.0, 0.9559), (90.0, 0.8015)])
def test_two_face_transmission_along_minimum_deviation_path(apex_deg, known_T):
    apex = math.radians(apex_deg)
    d_min = float(minimum_deviation_rad(apex, N_ICE))
    i = 0.5 * (d_min + apex)  # symmetric passage: entry angle = exit angle
    t_entry = 1.0 - float(fresnel_reflectance(math.cos(i), N_ICE))
    t_exit = 1.0 - float(fresnel_reflectance(math.cos(apex / 2.0), 1.0 / N_ICE))  # inside: A/2
    assert t_entry * t_exit == pytest.approx(known_T, abs=FRAC4_TOL)
    # reciprocity: the exit interface transmits as much as the entry one (same pair of angles)
    assert t_exit == pytest.approx(t_entry, abs=ROUNDING_TOL)
