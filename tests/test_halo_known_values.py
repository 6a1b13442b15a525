"""The ``table`` renderer against closed-form halo geometry (shared/reference/known_values.md).

Every expected position comes from a formula (minimum deviation of a wedge, Bravais' sundog
offset, the circumzenithal arc's elevation, existence limits), never from an earlier render.
Geometric checks use a point sun (no disk blur) and the light of the one ray path that makes
the feature (``path_filter``), so an edge is the path's own caustic. Tables are baked once per
test session into a shared temporary cache.
"""

import math
import os

import numpy as np
import pytest

from halo_addon.core import render_table
from halo_addon.core.conventions import sun_direction
from halo_addon.core.ice import refractive_index_Warren2008
from halo_addon.core.optics import minimum_deviation_rad
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality, random_profile, render_table as render_table_maps
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from halo_addon.core.table3d import TableCache, TableSpec
from render_cache import shared_table_cache  # noqa: F401  (autouse fixture)

N_ICE = 1.31
D60_DEG = math.degrees(minimum_deviation_rad(math.radians(60.0), N_ICE))  # 21.839
#: Sun azimuth of every map: +X, the equirect's centre column (the mirror is a column flip).
SUN_AZ_RAD = math.radians(90.0)
#: Table cells of the dispersion checks (2°: about 1 s per table; the caustic is first-order exact).
COARSE_TABLE_DEG = 2.0
#: Table cells of the oriented-crystal checks.
FINE_TABLE_DEG = 1.0
#: Lattice orientations for the geometric checks: enough for a sharp 0.25° edge at σ = 0.1°.
GEOMETRY_ORIENTATIONS = 1 << 15
#: Equirect grid of the geometric checks: 0.25° pixels (point sun: no disk convolution cost).
FINE_MAP = (1440, 720)
#: Pixel size of FINE_MAP, degrees.
PIXEL_DEG = 180.0 / FINE_MAP[1]
#: Profile step of render_table.random_profile, degrees.
PROFILE_STEP_DEG = math.degrees(render_table.PROFILE_STEP_RAD)
#: Fraction of the rise from the plateau inside to the caustic's peak that marks an edge.
EDGE_LEVEL = 0.5
#: Tilts σ of the "sharp" populations (a delta would do as well; σ small keeps a real law).
SHARP_SIGMA_DEG = 0.1




def _scene(h_deg, population, path_filter=None, disk_deg=0.0):
    sun = Sun(math.radians(h_deg), SUN_AZ_RAD, math.radians(disk_deg))
    return Scene(sun, (population,), Optics(N_ICE), path_filter=path_filter)


def _render(scene, size=FINE_MAP, orientations=GEOMETRY_ORIENTATIONS, table_deg=FINE_TABLE_DEG):
    proj = EquirectProjection(*size)
    q = TableQuality("test", table_deg, orientations)
    res = render_table_maps(scene, proj, [N_ICE], quality=q)
    return proj, res.maps[0].astype(np.float64)


def _elevation_azimuth_deg(proj):
    d = proj.pixel_directions()
    elev = np.degrees(np.arcsin(np.clip(d[..., 2], -1.0, 1.0)))
    az = np.degrees(np.arctan2(d[..., 0], d[..., 1]))  # Blender sun_rotation: from +Y towards +X
    d_az = (az - math.degrees(SUN_AZ_RAD) + 180.0) % 360.0 - 180.0
    return elev, d_az


def _rise(x, y, level=EDGE_LEVEL):
    """First x (scanning upwards) where y exceeds ``level`` of its maximum."""
    return x[np.argmax(y >= level * y.max())]


def _d_min_deg(apex_deg, n):
    return math.degrees(minimum_deviation_rad(math.radians(apex_deg), n))


# --- 22° and 46° halos: minimum deviation per wavelength ------------------------------------

#: Onset tolerance of a caustic in a random_profile: the first-order cell model can reach below
#: D_min by at most ¼·D''·(cell/2)² per cell direction (D'' ≈ 1 rad⁻¹ for both wedges, 2° cells:
#: 0.015°), plus the edge marker's bin and the profile's own 0.005° step; 0.04° covers it
#: with margin and is 24× smaller than the 400–700 nm separation of the 22° edges.
CAUSTIC_ONSET_TOL_DEG = 0.04


@pytest.fixture(scope="module")
def dispersion_profiles(shared_table_cache):
    out = {}
    for wl in (400.0, 550.0, 700.0):
        n = float(refractive_index_Warren2008(wl))
        table, _ = shared_table_cache.get(TableSpec(1.0, n, COARSE_TABLE_DEG))
        edges, mass, forward = random_profile(table)
        out[wl] = (n, np.degrees(edges), mass)
    return out


def _caustic_onset_deg(edges_deg, mass, d_min_deg):
    """Half-rise of the profile (1/sr) from its level inside the halo to the caustic peak."""
    band = 2 * np.pi * (np.cos(np.radians(edges_deg[:-1])) - np.cos(np.radians(edges_deg[1:])))
    p = mass / band
    c = 0.5 * (edges_deg[:-1] + edges_deg[1:])
    window = (c > d_min_deg - 3.0) & (c < d_min_deg + 3.0)
    inside = (c > d_min_deg - 3.0) & (c < d_min_deg - 0.5)
    base = p[inside].max()
    x, y = c[window], p[window] - base
    return _rise(x, np.maximum(y, 0.0))


@pytest.mark.parametrize("apex_deg", [60.0, 90.0])
def test_halo_inner_edges_per_wavelength_with_red_inside(dispersion_profiles, apex_deg):
    # D_min = 2·asin(n·sin(A/2)) − A (known_values.md: 22° edge 22.554 / 21.915 / 21.604 at
    # 400 / 550 / 700 nm), n from Warren & Brandt 2008
    onsets = {}
    for wl, (n, edges, mass) in dispersion_profiles.items():
        expected = _d_min_deg(apex_deg, n)
        onsets[wl] = _caustic_onset_deg(edges, mass, expected)
        print(f"{apex_deg:.0f}° wedge, {wl:.0f} nm: onset {onsets[wl]:.3f}°, D_min {expected:.3f}°")
        assert abs(onsets[wl] - expected) <= CAUSTIC_ONSET_TOL_DEG, (wl, onsets[wl], expected)
    if apex_deg == 60.0:
        for wl, ref in ((400.0, 22.554), (550.0, 21.915), (700.0, 21.604)):
            assert abs(onsets[wl] - ref) <= CAUSTIC_ONSET_TOL_DEG + 0.001  # table rounding
    assert onsets[700.0] < onsets[550.0] < onsets[400.0]  # red inside
    spread = onsets[400.0] - onsets[700.0]
    closed = _d_min_deg(apex_deg, dispersion_profiles[400.0][0]) - _d_min_deg(apex_deg, dispersion_profiles[700.0][0])
    assert abs(spread - closed) <= 2 * CAUSTIC_ONSET_TOL_DEG


# --- path filter: the 60° path alone -------------------------------------------------------

#: Light the first-order cell model may put inside D_min, as a fraction of the path's own
#: light: cells at a TIR edge have their power-weighted centre shifted by up to half of
#: MAX_CELL_SPREAD_RAD (measured 2e-5: one beam, θ 54°, φ 24°, faces 0 → 4); a wrong sign
#: or a missing branch would put percents there.
INSIDE_CAUSTIC_MASS_TOL = 1e-4
#: Light beyond the 60° path's largest 3-D deviation: cells at grazing exit spread up to
#: MAX_CELL_SPREAD_RAD in the linear model; measured 4e-5 of the path's light.
GRAZING_SPREAD_MASS_TOL = 2e-4


def _max_deviation_60_path_deg(n, steps=2000):
    """Largest deviation of the 60° wedge over all skew angles β and entry angles (closed form).

    A skew ray sees the wedge in projection with Bravais' index n' = √(n² − sin²β)/cos β;
    projected deviation D' = i + e − 60° with sin e = n'·sin(60° − asin(sin i / n')), and
    cos D = cos²β·cos D' + sin²β.
    """
    best = 0.0
    apex = math.radians(60.0)
    i = np.radians(np.linspace(0.0, 90.0, steps))
    for beta in np.radians(np.linspace(0.0, 89.9, steps)):
        n_eff = math.sqrt(n * n - math.sin(beta) ** 2) / math.cos(beta)
        s = n_eff * np.sin(apex - np.arcsin(np.sin(i) / n_eff))
        ok = np.abs(s) <= 1.0
        d_proj = i[ok] + np.arcsin(s[ok]) - apex
        cos_d = math.cos(beta) ** 2 * np.cos(d_proj) + math.sin(beta) ** 2
        if cos_d.size:
            best = max(best, math.degrees(math.acos(min(1.0, cos_d.min()))))
    return best


def test_path_filter_60_keeps_only_the_22_degree_family(shared_table_cache):
    table, _ = shared_table_cache.get(TableSpec(1.0, N_ICE, COARSE_TABLE_DEG))
    edges, mass, _ = random_profile(table, path_filter=("60",))
    _, all_mass, _ = random_profile(table)
    c = np.degrees(0.5 * (edges[:-1] + edges[1:]))
    total = mass.sum()
    d_max = _max_deviation_60_path_deg(N_ICE)
    assert 49.0 < d_max < 50.5  # the skew-ray limit (49.76° at n = 1.31)
    assert mass[c < D60_DEG - CAUSTIC_ONSET_TOL_DEG].sum() <= INSIDE_CAUSTIC_MASS_TOL * total
    assert mass[c > d_max + COARSE_TABLE_DEG].sum() <= GRAZING_SPREAD_MASS_TOL * total
    # the 60° path is the 22° halo: its caustic is where the full profile has its onset
    assert abs(_caustic_onset_deg(np.degrees(edges), mass, D60_DEG) - D60_DEG) <= CAUSTIC_ONSET_TOL_DEG
    # and it is a real share of the light, not an empty filter
    assert 0.05 < total < all_mass.sum()


# --- sundogs -------------------------------------------------------------------------------

#: Sundog edge on 0.25° pixels: one pixel for the marker, plus the σ = 0.1° tilts, which move
#: the edge by dΔA/dh·σ ≤ 0.06° at h ≤ 40° (ΔA rises 0.6° per degree of elevation at 40°).
SUNDOG_EDGE_TOL_DEG = PIXEL_DEG + 0.1
#: Largest almucantar brightness inside the sundog's edge relative to its peak (the parhelic
#: circle from internal reflections, measured ≤ 3% with the independent Monte Carlo test).
PARHELIC_CIRCLE_SHARE = 0.1
#: Rows around the almucantar taken as "on" it, degrees (the σ = 0.1° sundog is ~0.2° tall).
ALMUCANTAR_HALF_BAND_DEG = 0.25


def _bravais_offset_deg(h_deg, n=N_ICE):
    h = math.radians(h_deg)
    n_eff = math.sqrt(n * n - math.sin(h) ** 2) / math.cos(h)
    return math.degrees(2.0 * math.asin(n_eff / 2.0)) - 60.0


def _almucantar_profile(proj, m, h_deg, side):
    elev, d_az = _elevation_azimuth_deg(proj)
    row = np.abs(elev[:, 0] - h_deg) < ALMUCANTAR_HALF_BAND_DEG
    omega = proj.solid_angles()
    power = (m * omega)[row].sum(axis=0)
    x = side * d_az[0]
    order = np.argsort(x)
    return x[order], power[order]


@pytest.mark.parametrize("h_deg, bravais_deg", [(0.0, 21.84), (20.0, 24.58), (40.0, 36.32)])
def test_sundog_azimuth_offset_matches_bravais(h_deg, bravais_deg):
    closed = _bravais_offset_deg(h_deg)
    assert closed == pytest.approx(bravais_deg, abs=0.005)  # known_values.md
    pop = Population(0.2, Orientation("plate", math.radians(SHARP_SIGMA_DEG)))
    # thin plates at a high sun: the refracted ray meets a basal face before the alternate
    # prism face (zero direct 60° light at h = 40°); two basal reflections keep the geometry
    proj, m = _render(_scene(h_deg, pop, path_filter=("60", "internal")))
    for side in (+1, -1):  # both sundogs
        x, power = _almucantar_profile(proj, m, h_deg, side)
        sel = (x > closed - 4.0) & (x < closed + 4.0)
        edge = _rise(x[sel], power[sel])
        peak = x[sel][np.argmax(power[sel])]
        print(f"sundog h {h_deg}°, side {side:+d}: edge {edge:.3f}°, peak {peak:.3f}°, Bravais {closed:.3f}°")
        assert abs(edge - closed) <= SUNDOG_EDGE_TOL_DEG, (side, edge, closed)
        assert abs(peak - closed) <= SUNDOG_EDGE_TOL_DEG, (side, peak, closed)
        # inside the edge only the faint parhelic circle (internal reflections) remains
        inside = (x > closed - 4.0) & (x < closed - SUNDOG_EDGE_TOL_DEG - PIXEL_DEG)
        assert power[inside].max() <= PARHELIC_CIRCLE_SHARE * power[sel].max()


#: A 60°-path share this small is "nothing" (pruned beams alone are 1e-5 per beam).
VANISHED_FRACTION = 1e-5


def _sky_fraction(proj, m, mask=None):
    w = m * proj.solid_angles()
    return float(w.sum() if mask is None else w[mask].sum())


def test_sundogs_gone_above_60_75_degrees():
    # sin h = √((4 − n²)/3): the 60° path of horizontal plates is blocked by TIR above it
    h_limit = math.degrees(math.asin(math.sqrt((4.0 - N_ICE**2) / 3.0)))
    assert h_limit == pytest.approx(60.75, abs=0.01)
    # thick plates (aspect 1): the direct 60° path exists right up to the limit (thin ones
    # lose it to the basal faces first); the limit itself does not depend on the aspect
    pop = Population(1.0, Orientation("plate", math.radians(SHARP_SIGMA_DEG)))
    size = (720, 360)  # the check is on the total, not on a position
    kw = dict(size=size, table_deg=COARSE_TABLE_DEG)
    proj, below = _render(_scene(h_limit - 4.0, pop, path_filter=("60",)), **kw)
    _, above = _render(_scene(h_limit + 1.25, pop, path_filter=("60",)), **kw)
    assert _sky_fraction(proj, below) > 1e-3  # the sundogs exist just below the limit
    assert _sky_fraction(proj, above) <= VANISHED_FRACTION


# --- circumzenithal arc --------------------------------------------------------------------

#: CZA elevation on 0.25° rows: one row, plus 2σ for the plate tilts (σ = 0.1°): a tilt τ moves
#: the arc by at most (1 + de/dh)·τ ≈ 1.9τ at h = 20°, and the brightest row is made by the
#: most probable tilts (below σ).
CZA_ELEVATION_TOL_DEG = PIXEL_DEG + 2 * SHARP_SIGMA_DEG


def test_circumzenithal_arc_elevation_and_limit():
    h_deg = 20.0
    h = math.radians(h_deg)
    expected = math.degrees(math.asin(math.sqrt(N_ICE**2 - math.cos(h) ** 2)))  # 65.9°
    limit = math.degrees(math.acos(math.sqrt(N_ICE**2 - 1.0)))
    assert limit == pytest.approx(32.20, abs=0.01)
    pop = Population(0.2, Orientation("plate", math.radians(SHARP_SIGMA_DEG)))
    proj, m = _render(_scene(h_deg, pop, path_filter=("90",)))
    elev, d_az = _elevation_azimuth_deg(proj)
    column = np.abs(d_az[0]) < 1.0  # the arc's brightest part, at the sun's azimuth
    power = (m * proj.solid_angles())[:, column].sum(axis=1)
    upper = elev[:, 0] > h_deg + 10.0
    peak = elev[upper, 0][np.argmax(power[upper])]
    print(f"CZA at h 20°: brightest elevation {peak:.3f}°, closed form {expected:.3f}°")
    assert abs(peak - expected) <= CZA_ELEVATION_TOL_DEG, (peak, expected)
    # gone above the limit: no 90°-path light in the upper sky at h = 35°
    low = 35.0
    proj2, m2 = _render(_scene(low, pop, path_filter=("90",)), size=(720, 360))
    elev2, _ = _elevation_azimuth_deg(proj2)
    up2 = elev2 > low + 5.0
    assert _sky_fraction(proj, m, elev > h_deg + 5.0) > 1e-3  # while at h = 20° it is there
    assert _sky_fraction(proj2, m2, up2) <= VANISHED_FRACTION


# --- upper tangent arc -----------------------------------------------------------------------

#: Touch point on 0.25° rows: one row plus the σ = 0.1° tilts (first order in elevation).
TANGENT_TOL_DEG = PIXEL_DEG + 2 * SHARP_SIGMA_DEG


def test_upper_tangent_arc_touches_the_22_degree_halo_above_the_sun():
    h_deg = 20.0
    expected = h_deg + D60_DEG  # known_values.md: elevation h + D_min(60°)
    pop = Population(2.0, Orientation("column", math.radians(SHARP_SIGMA_DEG)))
    proj, m = _render(_scene(h_deg, pop, path_filter=("60",)))
    elev, d_az = _elevation_azimuth_deg(proj)
    column = np.abs(d_az[0]) < 0.5
    power = (m * proj.solid_angles())[:, column].sum(axis=1)
    e = elev[:, 0]
    above = (e > h_deg + 15.0) & (e < h_deg + 30.0)
    x, y = e[above][::-1], power[above][::-1]  # rising elevation
    print(f"upper tangent arc: edge {_rise(x, y):.3f}°, peak {x[np.argmax(y)]:.3f}°, h + D_min {expected:.3f}°")
    assert abs(_rise(x, y) - expected) <= TANGENT_TOL_DEG
    assert abs(x[np.argmax(y)] - expected) <= TANGENT_TOL_DEG
    # the 60° path never comes closer to the sun than D_min
    assert y[x < expected - TANGENT_TOL_DEG - PIXEL_DEG].max() <= 1e-3 * y.max()


# --- Lowitz arcs ------------------------------------------------------------------------------

#: Lowitz swing σ: a wide law (the arcs need large swings).
LOWITZ_SIGMA_DEG = 30.0
#: The Lowitz sundog sits at the Bravais offset within the plates' edge tolerance plus the
#: broadening by swings about the Lowitz axis (second order in the swing at the sundog).
LOWITZ_SUNDOG_TOL_DEG = 0.5


def _ring_mask(proj, h_deg, lo_deg, hi_deg):
    s = sun_direction(math.radians(h_deg), SUN_AZ_RAD)
    dev = np.degrees(np.arccos(np.clip(proj.pixel_directions() @ s, -1.0, 1.0)))
    return (dev >= lo_deg) & (dev < hi_deg)


def test_lowitz_arcs_pass_through_the_sundogs():
    h_deg = 20.0
    closed = _bravais_offset_deg(h_deg)
    lowitz = Population(0.2, Orientation("lowitz", math.radians(LOWITZ_SIGMA_DEG)))
    plate = Population(0.2, Orientation("plate", math.radians(SHARP_SIGMA_DEG)))
    size = (1440, 720)
    proj, m_low = _render(_scene(h_deg, lowitz, path_filter=("60",)), size=size)
    _, m_plate = _render(_scene(h_deg, plate, path_filter=("60",)), size=size)
    x, power = _almucantar_profile(proj, m_low, h_deg, +1)
    sel = (x > closed - 4.0) & (x < closed + 4.0)
    peak = x[sel][np.argmax(power[sel])]
    print(f"Lowitz: almucantar peak {peak:.3f}°, Bravais {closed:.3f}°")
    assert abs(peak - closed) <= LOWITZ_SUNDOG_TOL_DEG, (peak, closed)
    # along arcs leaving it: light just outside the 22° circle above and below the almucantar,
    # where horizontal plates put none
    elev, _ = _elevation_azimuth_deg(proj)
    ring = _ring_mask(proj, h_deg, D60_DEG, D60_DEG + 3.0)
    off = ring & (np.abs(elev - h_deg) > 3.0) & (np.abs(elev - h_deg) < 15.0)
    low_total, plate_total = _sky_fraction(proj, m_low), _sky_fraction(proj, m_plate)
    print(f"Lowitz: share off the almucantar on the 22°–25° ring {_sky_fraction(proj, m_low, off) / low_total:.3f}, "
          f"plates {_sky_fraction(proj, m_plate, off) / plate_total:.2e}")
    assert _sky_fraction(proj, m_low, off) > 0.1 * low_total
    assert _sky_fraction(proj, m_plate, off) < 0.01 * plate_total
    # and none of it inside the 22° halo (the 60° path's minimum deviation)
    inside = _ring_mask(proj, h_deg, 2.0, D60_DEG - 0.5)
    assert _sky_fraction(proj, m_low, inside) <= 1e-4 * low_total
