"""Stability suite (issue 5 item 3): where each method breaks, and that it breaks gracefully.

Caustics at minimum deviation, total-internal-reflection edges, grazing incidence, tilt σ from
0 to 60°, the sun from the nadir to the zenith, extreme aspects, wavelengths outside the data,
malformed scene files, NaN input, and a sweep asserting that no NaN or Inf ever reaches a map.
Every expected value is a closed form, an exact tracer quadrature or an independent method
(``montecarlo``) under the same law — never an earlier output of the method under test.

Tables are baked once per module into a shared cache (``HALO_TEST_TABLE_DIR`` keeps them
between sessions). Maps are small (720×360 and below; one 1440×720 table map binned to 720×360)
and tables coarse (2°, 5° for the extreme aspects) so the file stays within its time budget
(about 45–70 s on the shared 2-core machine).
"""

import json
import math
import os

import numpy as np
import pytest

from halo_addon.core import cli, render_table
from halo_addon.core.beams import angle_tangents, direction_from_angles, trace_beams
from halo_addon.core.conventions import sun_direction
from halo_addon.core.ice import refractive_index_Warren2008, wavelength_range_nm
from halo_addon.core.maps import bin_equirect
from halo_addon.core.metrics import relative_l1
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render import render_scene
from halo_addon.core.render_table import TableQuality, random_profile
from halo_addon.core.scene import AxisLaw, Optics, Orientation, Population, Scene, Sun
from halo_addon.core.scene_json import SceneError, scene_from_dict
from halo_addon.core.table2d import APEX_90_RAD, cumulative_fraction, entry_limit_rad, minimum_deviation_rad
from halo_addon.core.table3d import TableCache, TableSpec

N_ICE = 1.31
D22_RAD = float(minimum_deviation_rad(N_ICE))  # 21.839°
#: The coarse table of most checks (about 3 s to bake per aspect on 2 cores).
COARSE_DEG = 2.0
#: Table cell for the extreme aspects 0.01 and 100 (a 2° table of aspect 100 takes 20 s).
EXTREME_ASPECT_DEG = 5.0
#: Map of the map-level checks: 0.5° pixels, a multiple of 180 rows for the coarse metric.
MAP = (720, 360)
#: Lattice orientations of the map-level checks.
ORIENTATIONS = 1 << 15
#: Sun azimuth of every map: +X, the equirect's centre column.
SUN_AZ_RAD = math.radians(90.0)


@pytest.fixture(scope="module", autouse=True)
def table_cache(tmp_path_factory):
    """One on-disk table cache for the module (tables bake once)."""
    root = os.environ.get("HALO_TEST_TABLE_DIR") or str(tmp_path_factory.mktemp("stability_tables"))
    cache = TableCache(root)
    saved = render_table._DEFAULT_CACHE
    render_table._DEFAULT_CACHE = cache
    yield cache
    render_table._DEFAULT_CACHE = saved


def _scene(h_deg, population, path_filter=None, disk_deg=0.53, max_internal=None):
    sun = Sun(math.radians(h_deg), SUN_AZ_RAD, math.radians(disk_deg))
    return Scene(sun, (population,), Optics(N_ICE), max_internal=max_internal, path_filter=path_filter)


def _pop(kind, aspect, sigma_deg=0.0):
    return Population(aspect, Orientation(kind, math.radians(sigma_deg)))


def _sun_dir(scene):
    return sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)


def _table(scene, size=MAP, table_deg=COARSE_DEG, orientations=ORIENTATIONS):
    res = render_scene(scene, "table", *size, quality=TableQuality("stability", table_deg, orientations))
    return res


def _integral(rgb):
    """∫ p dΩ of the green channel of an equirect map."""
    h, w = rgb.shape[:2]
    return float(np.sum(rgb[..., 1].astype(np.float64) * EquirectProjection(w, h).solid_angles()))


#: FFT rounding of the solar-disk convolution leaves values of order −1e-16 × the map's peak
#: where the map is 0; anything larger would be a real negative density.
NEGATIVE_RTOL = 1e-9


def _assert_clean(res):
    """Finite everywhere and produced finite by the method itself (no façade clean-up)."""
    assert np.all(np.isfinite(res.rgb))
    assert np.isfinite(res.forward_fraction)
    assert not any("non-finite" in w for w in res.info.get("warnings", [])), res.info["warnings"]
    assert res.rgb.min() >= -NEGATIVE_RTOL * max(float(res.rgb.max()), 1e-30), res.rgb.min()


# --- caustic at minimum deviation -----------------------------------------------------------

#: Profile step of the convergence checks, degrees (the renderer's default 0.005°).
PROFILE_STEP_DEG = 0.005
#: A real caustic bin must stay at least this factor ahead of the next resolution's error:
#: second-order convergence would give 4 (measured 4.4 and 3.9 for 2° → 1° → 0.5°); first
#: order 2. Asking for 2 tolerates the first-order cell model.
CONVERGENCE_FACTOR = 2.0
#: Light the linear cell model puts inside the 22° caustic (more than 0.05° below D_min), as a
#: share of the 60° path's light. Physically none; cells next to the path's TIR/visibility edges
#: spread their (tiny) light up to MAX_CELL_SPREAD_RAD wide, down to 11.5° at 2° cells. Measured
#: 2.1e-5 at 2°, 2.7e-6 at 1°: bounded, and falling at least 4× per halving of the cell.
INSIDE_CAUSTIC_SHARE_TOL = 1e-4
INSIDE_CAUSTIC_FALL = 4.0


def _profile_density(edges, mass, factor):
    """Rebin a random_profile by ``factor`` and return (left edges, 1/sr densities)."""
    k = mass.size // factor * factor
    mb = mass[:k].reshape(-1, factor).sum(axis=1)
    eb = edges[: k + 1 : factor]
    band = 2.0 * math.pi * (np.cos(eb[:-1]) - np.cos(eb[1:]))
    return eb[:-1], mb / band


def test_random_column_caustic_converges_as_table_resolution_doubles(table_cache):
    # Random columns (aspect 1), the 60° path alone (max_internal 0 bakes in < 1 s): the 3-D
    # random profile has a finite jump at D_min (a 2-D minimum of D(θ, φ)), so bins at the
    # caustic must be finite and converge as the table cell halves 2° → 1° → 0.5°.
    near, peaks, inside = [], [], []
    for res_deg in (2.0, 1.0, 0.5):
        table, _ = table_cache.get(TableSpec(1.0, N_ICE, res_deg, max_internal=0))
        edges, mass, forward = random_profile(table, ("60",), math.radians(PROFILE_STEP_DEG))
        assert np.all(np.isfinite(mass)) and np.all(mass >= 0.0) and math.isfinite(forward)
        c = 0.5 * (edges[:-1] + edges[1:])
        inside.append(mass[c < D22_RAD - math.radians(0.05)].sum() / mass.sum())
        near.append(mass[(c > D22_RAD - math.radians(0.5)) & (c < D22_RAD + math.radians(1.0))].sum())
        left, dens = _profile_density(edges, mass, 10)  # 0.05° bins
        assert np.all(np.isfinite(dens))
        peaks.append(dens.max())
        assert abs(math.degrees(left[np.argmax(dens)]) - math.degrees(D22_RAD)) <= 0.1
    d_near = np.abs(np.diff(near))
    d_peak = np.abs(np.diff(peaks))
    assert d_near[1] * CONVERGENCE_FACTOR <= d_near[0], near
    assert d_peak[1] < d_peak[0], peaks
    assert max(inside) <= INSIDE_CAUSTIC_SHARE_TOL, inside
    assert inside[1] * INSIDE_CAUSTIC_FALL <= inside[0], inside


#: The profile's splat is exact up to its own tent filter: at a fixed 0.05° bin the profile step
#: (0.01°, 0.005°, 0.0025°) changes the caustic bin by less than this (relative).
PROFILE_STEP_RTOL = 0.02


def test_random_caustic_bin_independent_of_profile_step(table_cache):
    table, _ = table_cache.get(TableSpec(1.0, N_ICE, 1.0, max_internal=0))
    peaks = []
    for step_deg, factor in ((0.01, 5), (0.005, 10), (0.0025, 20)):
        edges, mass, _ = random_profile(table, ("60",), math.radians(step_deg))
        _, dens = _profile_density(edges, mass, factor)
        peaks.append(dens.max())
    assert np.all(np.isfinite(peaks))
    assert max(peaks) - min(peaks) <= PROFILE_STEP_RTOL * max(peaks), peaks


#: float32 storage of the paper's map, summed over a row of pixels (relative).
PAPER_ROW_RTOL = 1e-6


@pytest.mark.parametrize("height", [180, 360, 720, 1440])
def test_paper_caustic_row_equals_closed_form_cumulative(height):
    # The paper's case (axes: ξx uniform, ξy = ξz = 0; sun ⟂ c-axis = world X), point sun at
    # 20° and azimuth 0, so the pattern is the meridian through the sun and every pixel row
    # above the sun spans the deviations [edge − 20°, edge + 20°] exactly. A row's power must be
    # half the closed-form cumulative F_cos(D) difference (table2d.cumulative_fraction, the cos ω
    # weight of eq. (2)) times the path-b share 1 − sin ω_lim: exact at every resolution,
    # finite at the caustic, and its density grows like (row height)^−½ as it should.
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.0), AxisLaw("normal", 0.0, 0.0))
    h_deg = 20.0
    scene = Scene(Sun(math.radians(h_deg), 0.0, 0.0), (Population(1.0, Orientation("axes", 0.0, axes)),), Optics(N_ICE))
    res = render_scene(scene, "paper", 2 * height, height)
    _assert_clean(res)
    p = res.rgb[..., 1].astype(np.float64)
    om = EquirectProjection(2 * height, height).solid_angles()
    row_power = (p * om).sum(axis=1)
    top_deg = 90.0 - np.arange(height + 1) * 180.0 / height
    lo = np.radians(top_deg[1:] - h_deg)
    hi = np.radians(top_deg[:-1] - h_deg)
    share = 1.0 - math.sin(float(entry_limit_rad(N_ICE)))
    above = lo >= -1e-12
    expected = 0.5 * share * (cumulative_fraction(hi, N_ICE, weight="cos") - cumulative_fraction(lo, N_ICE, weight="cos"))
    k = np.nonzero(above & (lo <= D22_RAD) & (hi > D22_RAD))[0][0]  # the caustic's row
    assert row_power[k] == pytest.approx(expected[k], rel=PAPER_ROW_RTOL)
    assert np.max(np.abs(row_power[above] - expected[above])) <= PAPER_ROW_RTOL * expected[above].max()
    assert _integral(res.rgb) == pytest.approx(share, rel=PAPER_ROW_RTOL)


# --- total-internal-reflection edges ------------------------------------------------------

#: The tracer's power and Jacobian at a TIR edge follow δ^½ and δ^−½ to this (relative): the
#: next term of the expansion is O(δ), δ ≤ 1e-6 rad.
SQRT_LAW_RTOL = 1e-2


def test_46_halo_path_switches_on_at_the_entry_limit_like_sqrt():
    # Path top face (6) → prism face 3, light in the plane θ (φ = 0): a 90° wedge whose entry
    # limit is ω_lim = asin(n sin(90° − asin(1/n))) = 57.804° (table2d.entry_limit_rad). Below
    # it the ray is totally reflected: the path must be absent; above it the power must rise
    # from 0 continuously like (θ − ω_lim)^½ and the exit-direction Jacobian diverge like
    # (θ − ω_lim)^−½ while staying finite.
    limit = float(entry_limit_rad(N_ICE, APEX_90_RAD))
    delta = np.array([-1e-2, -1e-6, -1e-10, 0.0, 1e-10, 1e-8, 1e-6, 1e-2])
    theta = limit + delta
    s = direction_from_angles(theta, np.zeros_like(theta))
    res = trace_beams(1.0, N_ICE, s, max_internal=0, prune_tol=0.0, tangents=angle_tangents(s))
    b = res.beams
    assert np.all(np.isfinite(b.power)) and np.all(np.isfinite(b.jacobian)) and np.all(np.isfinite(b.direction))
    assert np.max(np.abs(res.energy_residual())) <= 1e-12
    power = np.zeros(delta.size)
    jac = np.zeros(delta.size)
    for i in range(delta.size):
        sel = (b.source == i) & (b.entry_face == 6) & (b.exit_face == 3) & (b.length == 2)
        assert np.count_nonzero(sel) <= 1
        if sel.any():
            power[i] = b.power[sel][0]
            jac[i] = np.abs(b.jacobian[sel][0]).max()
    assert np.all(power[delta <= 0.0] == 0.0)
    assert np.all(power[delta > 0.0] > 0.0)
    small = (delta > 0.0) & (delta <= 1e-6)
    c_p = power[small] / np.sqrt(delta[small])
    c_j = jac[small] * np.sqrt(delta[small])
    assert np.ptp(c_p) <= SQRT_LAW_RTOL * c_p.mean(), c_p
    assert np.ptp(c_j) <= SQRT_LAW_RTOL * c_j.mean(), c_j


def test_table_cells_at_a_tir_edge_switch_on_without_a_jump(table_cache):
    # The table's own first-order model of path [6, 3] along θ at φ = 0 (2° table): the path is
    # absent at the node below the entry limit and present above. The cell models on either side
    # of every cell boundary must agree within one node spacing × the larger of their slopes
    # (no jump), powers and Jacobians must be finite, and the model clamped at 0 never negative.
    table, _ = table_cache.get(TableSpec(1.0, N_ICE, COARSE_DEG, max_internal=0))
    n_phi = table.phi_rad.size
    code = 7 * 9 + 4  # faces 6 then 3, base-9 digits (face + 1)
    pid = int(np.nonzero(table.path_codes == code)[0][0])
    node = table.node
    sel = (table.path_id == pid) & (node % n_phi == 0)
    i = node[sel] // n_phi
    power = table.power[sel].astype(np.float64)
    grad = table.power_grad[sel, 0].astype(np.float64)
    assert np.all(np.isfinite(table.jacobian[sel])) and np.all(np.isfinite(grad))
    limit_deg = math.degrees(float(entry_limit_rad(N_ICE, APEX_90_RAD)))
    theta_deg = np.degrees(table.theta_rad[i])
    assert theta_deg.min() > limit_deg and theta_deg.min() - COARSE_DEG < limit_deg  # first node above the edge
    h = table.d_theta_rad
    order = np.argsort(i)
    i, power, grad = i[order], power[order], grad[order]
    consecutive = np.diff(i) == 1
    left = np.maximum(power[:-1] + 0.5 * h * grad[:-1], 0.0)
    right = np.maximum(power[1:] - 0.5 * h * grad[1:], 0.0)
    bound = h * np.maximum(np.abs(grad[:-1]), np.abs(grad[1:]))
    assert np.all(np.abs(left - right)[consecutive] <= bound[consecutive])
    # The first cell: the model's value at the cell's lower boundary is the switch-on jump.
    first = max(power[0] - 0.5 * h * grad[0], 0.0)
    assert first <= h * abs(grad[0])


#: The CZA's entry limit θ (90° wedge, n = 1.31): the arc exists for sun elevations below 90° − it.
CZA_LIMIT_DEG = math.degrees(float(entry_limit_rad(N_ICE, APEX_90_RAD)))


def _cza_power_exact(h_deg, aspect=0.2, samples=1201):
    """Power of the "90" class (top face → prism face) of σ = 0 plates, exact tracer quadrature.

    All plates see the sun at θ = 90° − h from the c-axis; their spin makes φ uniform, and each
    φ counts in proportion to the cross-section (DESIGN §1).
    """
    phi = np.radians(np.linspace(0.0, 30.0, samples))
    s = direction_from_angles(np.full(phi.size, math.radians(90.0 - h_deg)), phi)
    res = trace_beams(aspect, N_ICE, s, max_internal=0, prune_tol=0.0)
    b = res.beams
    sel = (b.length == 2) & (b.entry_face == 6) & (b.exit_face < 6)
    p90 = np.bincount(b.source[sel], weights=b.power[sel], minlength=phi.size)
    a = res.cross_section
    return float(np.trapz(a * p90, phi) / np.trapz(a, phi))


#: First-order cell model at a TIR edge: the error must at least fall by this factor when the
#: table cell halves (measured 0.0071 → 0.0032, a factor 2.2).
TIR_EDGE_ORDER_FACTOR = 1.6
#: Largest |table − exact| of the CZA power at 2° cells near its TIR edge (measured 0.0071, 57 %
#: of the CZA at sun 31.2°): the linear model's weakness, pinned so it cannot grow unseen.
TIR_EDGE_COARSE_ABS_TOL = 0.009


def test_circumzenithal_arc_at_its_tir_edge_converges_first_order():
    # Plates σ = 0, point sun from 30° to 33°: the CZA's entry limit θ = 57.80° is crossed at
    # h = 32.20°. The table's "90"-class power against the exact tracer quadrature: finite and
    # never negative, zero beyond one table cell past the edge, and its error falling with the cell.
    hs = np.arange(30.0, 34.01, 0.2)
    exact = np.array([_cza_power_exact(h) for h in hs])
    assert np.all(exact[hs > 90.0 - CZA_LIMIT_DEG + 0.01] == 0.0) and np.all(exact[hs < 90.0 - CZA_LIMIT_DEG - 0.01] > 0.0)
    proj = EquirectProjection(360, 180)
    om = proj.solid_angles()
    errors = []
    for res_deg in (2.0, 1.0):
        got = []
        for h in hs:
            scene = _scene(h, _pop("plate", 0.2), path_filter=("90",), disk_deg=0.0, max_internal=0)
            maps = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("tir", res_deg, 1 << 11)).maps[0]
            assert np.all(np.isfinite(maps)) and np.all(maps >= 0.0)
            got.append(float(np.sum(maps * om)))
        got = np.array(got)
        # nearest-node cells: light can leak at most half a cell (plus rounding) past the edge
        beyond = 90.0 - hs < CZA_LIMIT_DEG - 0.5 * res_deg - 0.05
        assert np.all(got[beyond] == 0.0), (res_deg, got)
        errors.append(np.max(np.abs(got - exact)))
    assert errors[0] <= TIR_EDGE_COARSE_ABS_TOL, errors
    assert errors[1] * TIR_EDGE_ORDER_FACTOR <= errors[0], errors


# --- grazing incidence ----------------------------------------------------------------------

#: Energy bookkeeping of the exact tracer per direction (rounding).
TRACER_ENERGY_TOL = 1e-12


@pytest.mark.parametrize("aspect", [0.2, 1.0, 2.0])
def test_grazing_incidence_exact_directions(aspect):
    # θ = 90°, φ = 0: light along face 0's normal and exactly along both basal faces;
    # θ = 90°, φ = 30°: along a vertex, exactly parallel to prism faces 2 and 5 (and the basal
    # faces); θ = 0: along the c-axis, exactly parallel to all six prism faces.
    s = np.array([[1.0, 0.0, 0.0], [math.cos(math.pi / 6), math.sin(math.pi / 6), 0.0], [0.0, 0.0, 1.0]])
    res = trace_beams(aspect, N_ICE, s, prune_tol=0.0, tangents=angle_tangents(s))
    b = res.beams
    for arr in (b.power, b.direction, b.jacobian, res.truncated, res.pruned, res.cross_section):
        assert np.all(np.isfinite(arr))
    assert np.max(np.abs(res.energy_residual())) <= TRACER_ENERGY_TOL
    # cross-sections (diameter 1): width 1 (vertex to vertex) × length; apothem × 2 × length;
    # the hexagon 3√3/8
    expected = [aspect * 1.0, aspect * math.sqrt(3.0) / 2.0, 3.0 * math.sqrt(3.0) / 8.0]
    assert res.cross_section == pytest.approx(expected, rel=1e-12)
    # no beam enters through a face the light only grazes
    assert not np.any((b.source <= 1) & (b.entry_face >= 6))
    assert not np.any((b.source == 1) & np.isin(b.entry_face, (2, 5)))
    assert not np.any((b.source == 2) & (b.entry_face < 6))


def test_table_nodes_at_grazing_directions_conserve_energy(table_cache):
    # The table grid includes θ = 0, 90° and φ = 0, 30° as nodes (exact grazing directions).
    table, _ = table_cache.get(TableSpec(0.2, N_ICE, COARSE_DEG))
    n_t, n_p = table.theta_rad.size, table.phi_rad.size
    edge_nodes = np.unique(np.concatenate([np.arange(n_p), (n_t - 1) * n_p + np.arange(n_p),
                                           np.arange(n_t) * n_p, np.arange(n_t) * n_p + n_p - 1]))
    assert table.theta_rad[0] == 0.0 and table.theta_rad[-1] == pytest.approx(math.pi / 2, abs=1e-15)
    beams = np.isin(table.node, edge_nodes)
    for arr in (table.power[beams], table.direction[beams], table.jacobian[beams], table.power_grad[beams]):
        assert np.all(np.isfinite(arr))
    # float32 powers summed over ~100 beams per node
    assert np.max(np.abs(table.energy_residual()[edge_nodes])) <= 1e-6


# --- tilt σ: 0, tiny, huge -------------------------------------------------------------------

#: σ = 0.01° against σ = 0 where both read the same table node (θ = 70° is a node of the 2°
#: table at sun 20°): lattice quadrature only (measured 0.014 %).
TINY_SIGMA_TOL = 0.005
#: Monte Carlo rays for the comparisons under the same law (two seeds of half each).
MC_RAYS = 2_000_000
#: Table against montecarlo at the coarse metric: DESIGN §4 / issue 3's 3 % plus the Monte Carlo
#: noise at MC_RAYS (its own two halves measure it; the bound adds twice that estimate, itself
#: uncertain by tens of %).
TABLE_MC_COARSE_TOL = 0.03
MC_NOISE_FACTOR = 2.0


def _mc_pair(scene, size):
    a = render_scene(scene, "montecarlo", *size, rays=MC_RAYS // 2, seed=11)
    b = render_scene(scene, "montecarlo", *size, rays=MC_RAYS // 2, seed=12)
    _assert_clean(a)
    _assert_clean(b)
    s = _sun_dir(scene)
    noise = 0.5 * relative_l1(a.rgb, b.rgb, s, "coarse")  # error of the mean of the two halves
    return 0.5 * (a.rgb + b.rgb), noise


def test_sigma_zero_and_tiny_match_each_other_and_montecarlo():
    # Plates (aspect 0.2) at sun 20°: σ = 0 (a delta law) and σ = 0.01° on the coarse 2° table.
    # The table map is rendered at 1440×720 and binned to 720×360: at 720×360 its bilinear splat
    # is not a pixel mean (tests/test_render_table.py, xfail) and costs it 2–4 % at the coarse
    # metric. Compared with montecarlo at 720×360 (exact pixel means), coarse metric.
    maps = {}
    for sigma in (0.0, 0.01):
        res = _table(_scene(20.0, _pop("plate", 0.2, sigma)), size=(1440, 720), orientations=1 << 16)
        _assert_clean(res)
        maps[sigma] = bin_equirect(res.rgb, 2)
    s = _sun_dir(_scene(20.0, _pop("plate", 0.2)))
    assert relative_l1(maps[0.01], maps[0.0], s, "coarse") <= TINY_SIGMA_TOL
    mc, noise = _mc_pair(_scene(20.0, _pop("plate", 0.2, 0.01)), MAP)
    err = relative_l1(maps[0.01], mc, s, "coarse")
    print(f"plates σ 0.01° sun 20°: table 2° vs montecarlo {MC_RAYS} rays: coarse L1 {err:.4f} (MC noise {noise:.4f})")
    assert err <= TABLE_MC_COARSE_TOL + MC_NOISE_FACTOR * noise, (err, noise)


def test_tiny_sigma_resolved_or_warned():
    # Sun 31°: plates see θ = 59°, the middle of a 2° cell. σ = 0 reads one node; σ = 0.01° sends
    # half the lattice to each neighbour. Either the two agree (resolved) or the renderer says
    # the table is too coarse for this σ (issue 5: "an explicit warning with the figure").
    maps, warnings = {}, []
    for sigma in (0.0, 0.01):
        res = _table(_scene(31.0, _pop("plate", 0.2, sigma)), orientations=1 << 15)
        _assert_clean(res)
        maps[sigma] = res.rgb
        warnings += [w for w in res.info.get("warnings", []) if "resolution" in w or "coarse" in w]
    diff = relative_l1(maps[0.01], maps[0.0], _sun_dir(_scene(31.0, _pop("plate", 0.2))), "coarse")
    print(f"plates sun 31°, 2° table: σ 0.01° vs σ 0 coarse L1 {diff:.4f}; warnings {warnings}")
    if diff > TINY_SIGMA_TOL:
        assert warnings, f"σ 0.01° vs σ 0 differ by {diff:.3%} and no warning"
        assert any("0.01" in w for w in warnings), warnings  # the warning names the σ it is about


#: Orientations of the σ = 60° table map: broad laws converge like a quasi-Monte-Carlo point
#: splat: against montecarlo 1 M rays (its own noise 9.8 %) 14.3 % at 2^16, 11.1 % at 2^17,
#: 10.5 % at 2^18 orientations (coarse metric), so this many are needed.
BROAD_ORIENTATIONS = 1 << 17


def test_sigma_60_matches_montecarlo():
    size = (720, 360)
    scene = _scene(20.0, _pop("plate", 0.2, 60.0))
    res = _table(scene, size=size, orientations=BROAD_ORIENTATIONS)
    _assert_clean(res)
    mc, noise = _mc_pair(scene, size)
    err = relative_l1(res.rgb, mc, _sun_dir(scene), "coarse")
    print(f"plates σ 60° sun 20°: table 2° {BROAD_ORIENTATIONS} orientations vs montecarlo {MC_RAYS} rays: "
          f"coarse L1 {err:.4f} (MC noise {noise:.4f})")
    assert err <= TABLE_MC_COARSE_TOL + MC_NOISE_FACTOR * noise, (err, noise)


# --- the sun from the nadir to the zenith ---------------------------------------------------

#: ∫p dΩ + forward = 1 − (truncated + pruned): the table's loss is below 0.5 % for these shapes
#: at 2° (max truncated 0.46 %, aspect 0.2).
ENERGY_LOSS_TOL = 0.006
#: The first-order power model (clamped at 0) may create a little light: measured +0.05 %
#: (plates σ 1°, sun ±10°, 2° table).
ENERGY_GAIN_TOL = 1e-3
#: Mirror images of the lattice renders (h vs −h): the R3 lattice is not mirror symmetric, so the
#: maps may differ by the quadrature error of both. With an error falling like N^−½, e(N) ≈
#: L1(N, 2N) / (1 − 2^−½) = 3.4 L1(N, 2N); two independent ones add to ≈ 4.8 L1 (factor 5), plus
#: a floor of 0.2 %. (Measured, Lowitz: mirror 1.9 %, 0.95 %, 0.57 % at 2^14, 2^16, 2^18
#: orientations; montecarlo's own mirror pair at 1 M rays differs by its same-law noise, 2.5 %.)
MIRROR_QUADRATURE_FACTOR = 5.0
MIRROR_FLOOR = 0.002
#: Forward fractions of the mirror pair (quadrature of a smooth integral).
MIRROR_FORWARD_RTOL = 0.01
#: Mirror images of the exact random profile and the paper's exact integrals.
MIRROR_EXACT_RTOL = 1e-5

SUN_POPULATIONS = {
    "random": _pop("random", 1.0),
    "plate": _pop("plate", 0.2, 1.0),
    "column": _pop("column", 2.0, 1.0),
}


_R4 = pytest.mark.xfail(strict=True, reason="notes_render.md R4: tilted plates with the sun on the horizon lose "
                        "2.2 % of the light at 2° cells (1.0 % at 1°): basal-entry paths are absent at the θ = 90° node")
SUN_CASES = [pytest.param(k, h, marks=_R4 if (k == "plate" and h == 0.0) else ())
             for k in sorted(SUN_POPULATIONS) for h in (90.0, 0.0, -10.0, -90.0)]


@pytest.mark.parametrize("kind, h_deg", SUN_CASES)
def test_sun_zenith_horizon_and_below_finite_and_conserving(kind, h_deg):
    res = _table(_scene(h_deg, SUN_POPULATIONS[kind]), size=(360, 180), orientations=1 << 14)
    _assert_clean(res)
    total = _integral(res.rgb) + res.forward_fraction
    assert 1.0 - ENERGY_LOSS_TOL <= total <= 1.0 + ENERGY_GAIN_TOL, total


MIRROR_POPULATIONS = dict(SUN_POPULATIONS, parry=_pop("parry", 2.0, 1.0), lowitz=_pop("lowitz", 0.2, 1.0))


@pytest.mark.parametrize("kind", sorted(MIRROR_POPULATIONS))
def test_sun_below_horizon_is_the_mirror_image(kind):
    # Rule: the core renders any elevation in [−90°, 90°] as geometry (crystals lit from below, no
    # earth shadow). Plates, columns, Parry, Lowitz and random crystals are their own mirror images
    # under z → −z (the prism's basal mirror plane and the laws' symmetric tilts), so the sky for
    # −h must be the sky for +h flipped upside down (equirect rows reversed).
    pop = MIRROR_POPULATIONS[kind]
    n = 1 << 14
    up = _table(_scene(10.0, pop), orientations=n)
    down = _table(_scene(-10.0, pop), orientations=n)
    _assert_clean(up)
    _assert_clean(down)
    flipped = down.rgb[::-1]
    s = _sun_dir(_scene(10.0, pop))
    if kind == "random":
        assert np.max(np.abs(flipped - up.rgb)) <= MIRROR_EXACT_RTOL * up.rgb.max()
        assert up.forward_fraction == down.forward_fraction
        return
    quadrature = relative_l1(up.rgb, _table(_scene(10.0, pop), orientations=2 * n).rgb, s, "coarse")
    mirror = relative_l1(flipped, up.rgb, s, "coarse")
    print(f"{kind}: h −10° flipped vs +10°: coarse L1 {mirror:.4f} (quadrature {quadrature:.4f} at {n} orientations)")
    assert mirror <= MIRROR_QUADRATURE_FACTOR * quadrature + MIRROR_FLOOR
    assert up.forward_fraction == pytest.approx(down.forward_fraction, rel=MIRROR_FORWARD_RTOL)


def test_sun_below_horizon_mirror_paper_exact():
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.0), AxisLaw("normal", 0.0, 0.0))
    pop = Population(1.0, Orientation("axes", 0.0, axes))
    maps = [render_scene(Scene(Sun(math.radians(h), 0.0), (pop,), Optics(N_ICE)), "paper", *MAP).rgb for h in (10.0, -10.0)]
    assert np.all(np.isfinite(maps[0])) and np.all(np.isfinite(maps[1]))
    assert np.max(np.abs(maps[1][::-1] - maps[0])) <= MIRROR_EXACT_RTOL * maps[0].max()


# --- extreme aspects --------------------------------------------------------------------------

#: Per-node bookkeeping Σ power + truncated + pruned = 1 of a table (float32 powers).
TABLE_ENERGY_TOL = 1e-6
#: Trapped light of the extreme shapes: the default rule traces it until less than 0.1 % is left
#: (DESIGN §1), within the adaptive cap (measured at 5° and 2°: 204–211 internal reflections; the
#: former cap of 60 left 1.1 %).
EXTREME_TRUNCATED_MAX = 1e-3
#: That light reaches the map through paths of up to 211 faces, whose first-order power model
#: (clamped at 0) on these coarse cells adds a little: measured +0.12 % (aspect-100 columns
#: σ 1° at 5° cells; below 1 again at 2.5° and 1.25°: 0.99987, 0.99965).
EXTREME_ENERGY_GAIN_TOL = 2e-3


@pytest.mark.parametrize("aspect", [0.01, 100.0])
def test_extreme_aspect_tables_bake_and_render(table_cache, aspect):
    table, _ = table_cache.get(TableSpec(aspect, N_ICE, EXTREME_ASPECT_DEG))
    assert np.max(np.abs(table.energy_residual())) <= TABLE_ENERGY_TOL
    assert table.truncated.max() <= EXTREME_TRUNCATED_MAX
    for arr in (table.power, table.direction, table.jacobian, table.power_grad, table.cross_section):
        assert np.all(np.isfinite(arr))
    loss = float(np.max(table.truncated + table.pruned))
    for kind in ("random", "plate" if aspect < 1 else "column"):
        pop = _pop(kind, aspect, 1.0 if kind != "random" else 0.0)
        res = _table(_scene(20.0, pop), size=(360, 180), table_deg=EXTREME_ASPECT_DEG, orientations=1 << 13)
        _assert_clean(res)
        total = _integral(res.rgb) + res.forward_fraction
        assert 1.0 - loss - EXTREME_ENERGY_GAIN_TOL <= total <= 1.0 + EXTREME_ENERGY_GAIN_TOL, (kind, total, loss)


# --- wavelengths outside the data -------------------------------------------------------------

@pytest.mark.parametrize("wavelength_nm", [389.0, 781.0])
def test_wavelength_outside_the_ice_table_core(wavelength_nm):
    lo, hi = wavelength_range_nm()
    assert not lo <= wavelength_nm <= hi
    with pytest.raises(ValueError, match="wavelength_nm") as info:
        refractive_index_Warren2008(wavelength_nm)
    assert f"{wavelength_nm:g}" in str(info.value)
    scene = Scene(Sun(math.radians(20.0)), (_pop("random", 1.0),), Optics(None, (550.0, wavelength_nm)))
    for method in ("table", "montecarlo"):
        with pytest.raises(ValueError, match=r"wavelengths_nm\[1\]"):
            render_scene(scene, method, 36, 18, rays=100)
    with pytest.raises(SceneError) as info:
        scene_from_dict({"sun": {"elevation_deg": 20}, "wavelengths_nm": [550, wavelength_nm],
                         "populations": [{"aspect": 1, "orientation": "random"}]})
    assert info.value.field == "wavelengths_nm[1]"


# --- malformed scene files (CLI) ---------------------------------------------------------------

GOOD = {"sun": {"elevation_deg": 20}, "refractive_index": 1.31,
        "populations": [{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 1.0}]}


def _with(**changes):
    doc = json.loads(json.dumps(GOOD))
    for path, value in changes.items():
        target = doc
        keys = path.split("__")
        for k in keys[:-1]:
            target = target[int(k)] if isinstance(target, list) else target[k]
        last = keys[-1]
        if isinstance(target, list):
            target[int(last)] = value
        elif value is _DELETE:
            del target[last]
        else:
            target[last] = value
    return json.dumps(doc)


_DELETE = object()

MALFORMED = {
    "invalid_json": ('{"sun": {"elevation_deg": 20}', "not valid JSON"),
    "list_top_level": ("[1, 2]", "JSON object"),
    "unknown_top_key": (_with(colour="red"), "colour"),
    "unknown_sun_key": (_with(sun={"elevation_deg": 20, "elevation": 3}), "sun.elevation"),
    "nan_literal": ('{"sun": {"elevation_deg": NaN}, "refractive_index": 1.31, "populations": [{"aspect": 1, "orientation": "random"}]}',
                    "sun.elevation_deg"),
    "infinity_literal": ('{"sun": {"elevation_deg": 20}, "refractive_index": 1.31, "populations": [{"aspect": Infinity, "orientation": "random"}]}',
                         "populations[0].aspect"),
    "neg_infinity_weight": ('{"sun": {"elevation_deg": 20}, "refractive_index": 1.31, "populations": [{"aspect": 1, "orientation": "random", "weight": -Infinity}]}',
                            "populations[0].weight"),
    "string_for_number": (_with(sun={"elevation_deg": "20"}), "sun.elevation_deg"),
    "string_for_sigma": (_with(populations=[{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": "1"}]), "populations[0].tilt_sigma_deg"),
    "two_optics_keys": (_with(spectral=8), "spectral"),
    "no_optics_key": (_with(refractive_index=_DELETE), "refractive_index"),
    "empty_populations": (_with(populations=[]), "populations"),
    "sigma_for_random": (_with(populations=[{"aspect": 1, "orientation": "random", "tilt_sigma_deg": 1.0}]), "populations[0].tilt_sigma_deg"),
    "elevation_below_nadir": (_with(sun={"elevation_deg": -90.5}), "sun.elevation_deg"),
    "boolean_aspect": (_with(populations=[{"aspect": True, "orientation": "random"}]), "populations[0].aspect"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_cli_malformed_scene_exit_2_one_message_no_file(tmp_path, capsys, case):
    text, field = MALFORMED[case]
    scene_path = tmp_path / "scene.json"
    scene_path.write_text(text)
    out = tmp_path / "sky.exr"
    rc = cli.main(["render", str(scene_path), "--out", str(out), "--width", "36", "--height", "18"])
    captured = capsys.readouterr()
    assert rc == 2
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), captured.err
    assert field in lines[0], lines[0]
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.json"]  # no temporary left over


@pytest.mark.parametrize("wavelength_nm", [389.0, 781.0])
def test_cli_wavelength_outside_the_data_exit_2(tmp_path, capsys, wavelength_nm):
    scene_path = tmp_path / "scene.json"
    scene_path.write_text(json.dumps({"sun": {"elevation_deg": 20}, "wavelengths_nm": [wavelength_nm],
                                      "populations": [{"aspect": 1, "orientation": "random"}]}))
    out = tmp_path / "sky.exr"
    rc = cli.main(["render", str(scene_path), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "wavelengths_nm[0]" in err[0] and f"{wavelength_nm:g}" in err[0], err
    assert not out.exists()


# --- NaN anywhere in the input (dataclasses built in code) -----------------------------------

NAN = float("nan")
_AXES_NAN = (AxisLaw("uniform"), AxisLaw("normal", NAN, 0.0), AxisLaw("normal", 0.0, 0.0))
NAN_SCENES = {
    "sun.elevation_rad": Scene(Sun(NAN), (_pop("plate", 0.2, 1.0),)),
    "sun.azimuth_rad": Scene(Sun(0.3, NAN), (_pop("plate", 0.2, 1.0),)),
    "sun.disk_diameter_rad": Scene(Sun(0.3, 0.0, NAN), (_pop("plate", 0.2, 1.0),)),
    "populations[0].aspect": Scene(Sun(0.3), (_pop("plate", NAN, 1.0),)),
    "populations[0].weight": Scene(Sun(0.3), (Population(1.0, Orientation("random"), NAN),)),
    "populations[1].orientation.tilt_sigma_rad": Scene(Sun(0.3), (_pop("random", 1.0), Population(0.2, Orientation("plate", NAN)))),
    "populations[0].orientation.axes.y.mean_rad": Scene(Sun(0.3), (Population(1.0, Orientation("axes", 0.0, _AXES_NAN)),)),
    "optics.refractive_index": Scene(Sun(0.3), (_pop("random", 1.0),), Optics(NAN)),
    "optics.wavelengths_nm[0]": Scene(Sun(0.3), (_pop("random", 1.0),), Optics(None, (NAN,))),
    "sun.elevation_rad ": Scene(Sun(math.inf), (_pop("random", 1.0),)),  # +inf, same field
}


@pytest.mark.parametrize("method", ["table", "montecarlo", "paper"])
@pytest.mark.parametrize("field", sorted(NAN_SCENES))
def test_nan_in_core_dataclasses_raises_naming_the_field(method, field):
    with pytest.raises(ValueError) as info:
        render_scene(NAN_SCENES[field], method, 36, 18, rays=100, quality=TableQuality("nan", COARSE_DEG, 64) if method == "table" else None)
    assert field.strip() in str(info.value), str(info.value)


# --- no NaN or Inf ever reaches an output -----------------------------------------------------

SWEEP_KINDS = ("plate", "column", "parry", "lowitz", "axes")
SWEEP_SIGMAS_DEG = (0.0, 1e-4, 1.0, 60.0)
SWEEP_SUNS_DEG = (-90.0, -10.0, 0.0, 10.0, 60.0, 90.0)
#: One aspect for the whole sweep (one table).
SWEEP_ASPECT = 0.5
SWEEP_MAP = (72, 36)


def _sweep_population(kind, sigma_deg):
    if kind == "axes":
        law = AxisLaw("normal", 0.0, math.radians(sigma_deg))
        return Population(SWEEP_ASPECT, Orientation("axes", 0.0, (AxisLaw("uniform"), law, law)))
    return _pop(kind, SWEEP_ASPECT, sigma_deg)


def test_no_nan_or_inf_reaches_an_output_sweep():
    # kind × σ × sun at tiny settings, table and montecarlo (and paper where it applies: σ = 0
    # axes, sun ⟂ c-axis); every map finite, non-negative, made finite by the method itself.
    quality = TableQuality("sweep", COARSE_DEG, 1 << 9)
    cases = [(k, s, h) for k in SWEEP_KINDS for s in SWEEP_SIGMAS_DEG for h in SWEEP_SUNS_DEG]
    cases += [("random", 0.0, h) for h in SWEEP_SUNS_DEG]
    for kind, sigma, h in cases:
        pop = _pop("random", SWEEP_ASPECT) if kind == "random" else _sweep_population(kind, sigma)
        scene = Scene(Sun(math.radians(h), 0.0), (pop,), Optics(N_ICE))
        for method in ("table", "montecarlo"):
            res = render_scene(scene, method, *SWEEP_MAP, rays=2000, seed=1, quality=quality if method == "table" else None)
            _assert_clean(res)
            assert 0.0 <= res.forward_fraction <= 1.0
        if kind == "axes" and sigma == 0.0:
            _assert_clean(render_scene(scene, "paper", *SWEEP_MAP))
