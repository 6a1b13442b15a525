"""The cone integration (halo_addon.core.render_cone): frames, energy, symmetry, physics.

Evidence: the rotation identities the method rests on (closed form, random rotations), the
energy book-keeping of the tables, mirror symmetry (known_values.md), the Bravais sundog
offset (known_values.md), the random law against the exact 1-D profile, and the seeded
``montecarlo`` tracer at the coarse metric (DESIGN §4) with stated ray counts.
Runtime: about 40 s on two shared cores (tables are baked once per session, ~10 s).
"""

import math

import numpy as np
import pytest

from halo_addon.core.conventions import sun_direction
from halo_addon.core.maps import bin_equirect
from halo_addon.core.metrics import relative_l1
from halo_addon.core.montecarlo import render_montecarlo
from halo_addon.core.orientation import sample_rotations
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_cone import (ConeSettings, cone_polar_map, cone_supported, polar_lookup, position_angle,
                                         render_cone, sun_frame)
from halo_addon.core.render_table import random_profile
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from halo_addon.core.table3d import TableSpec, reduce_to_domain
from render_cache import bookkeeping, shared_table_cache  # noqa: F401  (autouse fixture)

N_ICE = 1.31
#: Sun azimuth +X: the equirect's centre column, so the mirror about the sun's vertical is a
#: flip of the columns.
SUN_AZ_RAD = math.radians(90.0)
TABLE_DEG = 1.0
#: A coarser polar grid than the default keeps the tests fast; the coarse metric (1° bins after
#: a 0.5° blur) cannot see the difference.
TEST_SETTINGS = ConeSettings(d_step_deg=0.2, alpha_step_deg=0.5, plate_alpha_sigma_fraction=0.5, band_sigma_fraction=0.125,
                             kernel_samples=1 << 18)
COARSE = (720, 360)
PLATE = Population(0.2, Orientation("plate", math.radians(1.0)))
COLUMN = Population(2.0, Orientation("column", math.radians(1.0)))


def _table(cache, pop, deg=TABLE_DEG):
    return cache.get(TableSpec(pop.aspect, N_ICE, deg))[0]


def _sun(h_deg):
    return sun_direction(math.radians(h_deg), SUN_AZ_RAD)


def _polar_solid_angles(shape):
    n_d, n_a = shape
    e = np.linspace(0.0, math.pi, n_d + 1)
    return (np.cos(e[:-1]) - np.cos(e[1:]))[:, None] * (2.0 * math.pi / n_a)


# --- frames -------------------------------------------------------------------------------

#: The identities are exact: float64 round-off only.
FRAME_TOL = 1e-9


def _wrap(a):
    return np.angle(np.exp(1j * a))


def test_view_position_angle_is_c_axis_angle_plus_crystal_frame_angle():
    """α(view) − β(c_w) about s equals α_b computed in the crystal frame alone (proper rotations)."""
    rng = np.random.default_rng(1)
    rot = sample_rotations(Orientation("random"), 500, rng)
    s, e1, e2 = sun_frame(_sun(20.0))
    e = rng.normal(size=(500, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    view = -np.einsum("nij,nj->ni", rot, e)
    c_w = rot[:, :, 2]
    omega = np.einsum("nji,j->ni", rot, s)
    lhs = np.arctan2(view @ e2, view @ e1) - np.arctan2(c_w @ e2, c_w @ e1)
    assert np.max(np.abs(_wrap(lhs - position_angle(omega, -e)))) < FRAME_TOL
    # the deviation is a crystal-frame quantity too
    dev = np.arccos(np.clip(view @ s, -1, 1))
    assert np.max(np.abs(dev - np.arccos(np.clip(-np.einsum("nk,nk->n", e, omega), -1, 1)))) < FRAME_TOL


def test_symmetry_images_map_theta_and_position_angle_as_stated():
    """D6h images: turns about ẑ keep (θ, α_b); y → −y flips α_b; z → −z with the mirror gives (π − θ, α_b + π)."""
    rng = np.random.default_rng(2)
    v = rng.normal(size=(400, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    e = rng.normal(size=(400, 3))
    e /= np.linalg.norm(e, axis=1, keepdims=True)
    theta, phi, g = reduce_to_domain(v)
    omega_d = np.einsum("nji,nj->ni", g, v)  # g orthogonal: s_domain = gᵀ s
    e_d = np.einsum("nji,nj->ni", g, e)
    a_d = position_angle(omega_d, -e_d)
    a = position_angle(v, -e)
    det = np.linalg.det(g)
    flip = g[:, 2, 2] < 0
    expected = np.where(flip, np.where(det > 0, a_d + math.pi, math.pi - a_d), np.where(det > 0, a_d, -a_d))
    assert np.max(np.abs(_wrap(a - expected))) < FRAME_TOL
    assert np.max(np.abs(np.arccos(np.clip(v[:, 2], -1, 1)) - np.where(flip, math.pi - theta, theta))) < FRAME_TOL


def test_closed_form_c_axes_are_the_laws_own():
    """The kernels' c-axes are the third column of orientation.rotations_from_unit_cube."""
    from halo_addon.core.orientation import rotations_from_unit_cube
    from halo_addon.core.render_cone import c_axes_from_unit_square

    u = np.random.default_rng(3).random((300, 3))
    for o in (PLATE.orientation, COLUMN.orientation, Orientation("plate", 0.0)):
        expected = rotations_from_unit_cube(o, u)[:, :, 2]
        assert np.max(np.abs(c_axes_from_unit_square(o, u[:, :2]) - expected)) < FRAME_TOL


def test_supported_kinds():
    assert cone_supported(Orientation("plate", 0.01)) and cone_supported(Orientation("column", 0.01))
    assert cone_supported(Orientation("random"))
    assert not cone_supported(Orientation("parry", 0.01)) and not cone_supported(Orientation("lowitz", 0.1))
    with pytest.raises(ValueError):
        render_cone(None, Population(2.0, Orientation("parry", 0.01)), _sun(10), 0.0, EquirectProjection(8, 4), None)


# --- energy and symmetry ----------------------------------------------------------------------

#: ∫ p dΩ + forward against the tables' own book-keeping (1 − truncated − pruned, averaged
#: over the law with cross-section weights by 2·10⁵ Monte Carlo orientations, noise < 1e-4):
#: the splat conserves the first-order cell power exactly; the power model's clip at 0 and
#: the node cross-section (instead of the exact one inside a cell) leave below 1e-3.
ENERGY_TOL = 1e-3


#: Energy does not depend on the cell size: columns (which fill most of the table) use 2° cells.
ENERGY_TABLE_DEG = {"plate": 1.0, "column": 2.0}


@pytest.mark.parametrize("pop, h_deg", [(PLATE, 20.0), (PLATE, 60.0), (COLUMN, 25.0), (COLUMN, 0.0)])
def test_energy_polar_map_plus_forward_equalsbookkeeping(pop, h_deg, shared_table_cache):
    table = _table(shared_table_cache, pop, ENERGY_TABLE_DEG[pop.orientation.kind])
    s = _sun(h_deg)
    p, fwd = cone_polar_map(table, pop.orientation, s, None, TEST_SETTINGS)
    assert np.all(np.isfinite(p)) and np.all(p >= 0.0)
    total = float(np.sum(p * _polar_solid_angles(p.shape))) + fwd
    assert abs(total - bookkeeping(table, pop, s)) <= ENERGY_TOL, (total, fwd)


#: The polar map is resampled bilinearly onto pixel centres: on 0.5° pixels its integral is
#: within 1% of the polar grid's (narrow arcs are sampled, not averaged).
RESAMPLE_ENERGY_TOL = 0.01
#: The resampling places its points in float32 (as the lattice path does): a direction rounded
#: by ~2e-7 rad moves ~2e-7 / 0.0087 rad ≈ 2.3e-5 of a point's weight into a neighbouring 0.5°
#: pixel, so a pixel and its mirror image may differ by that fraction of the brightest pixel;
#: 4× margin (float64 positions kept the mirror to 1e-9).
MIRROR_TOL = 1e-4


def test_map_energy_and_mirror_symmetry(shared_table_cache):
    table = _table(shared_table_cache, PLATE)
    s = _sun(20.0)
    proj = EquirectProjection(*COARSE)
    m, fwd = render_cone(table, PLATE, s, 0.0, proj, None, TEST_SETTINGS)
    p, _ = cone_polar_map(table, PLATE.orientation, s, None, TEST_SETTINGS)
    polar_total = float(np.sum(p * _polar_solid_angles(p.shape)))
    assert abs(float(np.sum(m * proj.solid_angles())) - polar_total) <= RESAMPLE_ENERGY_TOL * polar_total
    # mirror about the sun's vertical (known_values.md): the sun sits on the centre column
    assert np.max(np.abs(m - m[:, ::-1])) <= MIRROR_TOL * m.max()
    assert np.max(np.abs(m - np.roll(m, 2, axis=1)[:, ::-1])) > 1e-3 * m.max()  # a shifted mirror is seen


#: The cached geometry keeps its derivatives in float32: 6e-8 relative, far inside a part.
GEOMETRY_CACHE_RTOL = 1e-6


def test_cached_beam_geometry_matches_direct_whatever_rows_come_first(shared_table_cache):
    from halo_addon.core.render_cone import _beam_geometry, _node_geometry

    fresh = _table(shared_table_cache, COLUMN, 2.0)
    fresh.derived.pop("cone_beam_geometry", None)  # as if no render had asked yet
    row = fresh.node // fresh.phi_rad.size
    first = row < row.max() // 3  # a first render asks for some rows, a second for all
    _beam_geometry(fresh, first)
    every = np.ones(fresh.node.size, dtype=bool)
    node, dev, gd, al, ga = _beam_geometry(fresh, every)
    d_dev, d_gd, d_al, d_ga = _node_geometry(fresh, every)
    assert np.array_equal(node, fresh.node)
    assert np.array_equal(dev, d_dev) and np.array_equal(al, d_al)
    np.testing.assert_allclose(gd, d_gd, rtol=GEOMETRY_CACHE_RTOL, atol=1e-6)
    np.testing.assert_allclose(ga, d_ga, rtol=GEOMETRY_CACHE_RTOL, atol=1e-6)


#: Merging a row's bands for faint beams moves only their light; the summed kernel masses keep
#: it, up to the cross-section and power evaluated at the row's centre instead of at each band's
#: (second order in the cell: 9e-5 at 2° cells), inside ENERGY_TOL's first-order-cell allowance.
#: The map's change stays within twice the faint beams' share of the power (the L1 distance of
#: moving that light anywhere).
FAINT_ENERGY_TOL = ENERGY_TOL


def test_faint_beams_merged_rows_keep_energy_and_move_only_their_light(shared_table_cache):
    from dataclasses import replace

    table = _table(shared_table_cache, COLUMN, 2.0)
    s = _sun(25.0)
    merged = replace(TEST_SETTINGS, faint_rows=("column",), faint_alpha_tent=False)
    split = replace(TEST_SETTINGS, faint_rows=(), faint_alpha_tent=True)
    p1, f1 = cone_polar_map(table, COLUMN.orientation, s, None, merged)
    p2, f2 = cone_polar_map(table, COLUMN.orientation, s, None, split)
    w = _polar_solid_angles(p1.shape)
    e1, e2 = float(np.sum(p1 * w)), float(np.sum(p2 * w))
    assert abs(e1 - e2) <= FAINT_ENERGY_TOL * e2 and f1 == f2
    faint = table.power < merged.faint_power
    share = float(table.power[faint].sum() / table.power.sum())
    assert 0.0 < share < 0.1
    diff = float(np.sum(np.abs(p1 - p2) * w)) / e2
    assert 0.0 < diff <= 2.0 * share, (diff, share)


#: Folded, class 1's parts use class 0's anchors and blends; apart, anchors of their own: each
#: map's blending error is below the blending tolerance (L1, ConeSettings.kernel_tol), so the
#: two differ by at most twice it (the kernels themselves agree to 1e-13).
FOLD_L1_TOL = 2.0 * TEST_SETTINGS.column_kernel_tol


@pytest.mark.parametrize("h_deg", [2.0, 25.0, 70.0])
def test_columns_folded_into_one_class_give_the_unfolded_map(shared_table_cache, monkeypatch, h_deg):
    """A column axis has no sign: class 1's kernels are class 0's reversed, so both classes'
    parts go into class 0's maps (half the anchors), where class 1's slots land on class 0's
    (splatted once at twice the weight): the same map as integrating them apart."""
    import halo_addon.core.render_cone as rc

    table = _table(shared_table_cache, COLUMN, 2.0)
    s = _sun(h_deg)
    folded, _ = cone_polar_map(table, COLUMN.orientation, s, None, TEST_SETTINGS)
    monkeypatch.setattr(rc, "FOLD_RTOL", -1.0)  # nothing counts as reversed: no fold
    apart, _ = cone_polar_map(table, COLUMN.orientation, s, None, TEST_SETTINGS)
    w = _polar_solid_angles(apart.shape)
    total = float(np.sum(apart * w))
    assert total > 0.0
    diff = float(np.sum(np.abs(folded - apart) * w)) / total
    print(f"sun {h_deg}°: folded vs apart L1 {diff:.2e}")
    assert diff <= FOLD_L1_TOL


# --- the random law against the exact 1-D profile --------------------------------------------

#: Both integrate the same first-order cells exactly along D; the cone's bands are half cells
#: and it leaves out random_profile's power-weighted centre shift: 1% of the profile (L1).
RANDOM_PROFILE_TOL = 0.01


def test_random_law_matches_random_profile(shared_table_cache):
    pop = Population(1.0, Orientation("random"))
    table = _table(shared_table_cache, pop, 2.0)
    q = ConeSettings(d_step_deg=0.25, alpha_step_deg=2.0)
    p, fwd = cone_polar_map(table, pop.orientation, _sun(30.0), None, q)
    # uniform in α
    assert np.max(np.abs(p - p.mean(axis=1, keepdims=True))) <= 1e-9 * p.max()
    edges, mass, fwd_ref = random_profile(table)
    k = int(round(math.radians(0.25) / (edges[1] - edges[0])))
    ref_mass = mass[: (mass.size // k) * k].reshape(-1, k).sum(axis=1)
    cone_mass = (p * _polar_solid_angles(p.shape)).sum(axis=1)
    # the cone takes the cross-section at band centres, random_profile at the nodes
    assert fwd == pytest.approx(fwd_ref, rel=1e-3)
    n = min(ref_mass.size, cone_mass.size)
    # compare on 1° bins (the profile's caustic peaks are resolved by both)
    a = cone_mass[: n // 4 * 4].reshape(-1, 4).sum(axis=1)
    b = ref_mass[: n // 4 * 4].reshape(-1, 4).sum(axis=1)
    assert np.abs(a - b).sum() / b.sum() <= RANDOM_PROFILE_TOL


# --- physics: sundogs, narrow tilts -----------------------------------------------------------

#: The sundog's inner edge (Bravais): half-maximum of the rise along the almucantar within
#: 0.3° for σ = 0.2° tilts (the edge is blurred by the tilt and the 0.1° polar grid).
SUNDOG_EDGE_TOL_DEG = 0.3


@pytest.mark.parametrize("h_deg, offset_deg", [(0.0, 21.84), (40.0, 36.32)])
def test_sundog_inner_edge_at_the_bravais_offset(h_deg, offset_deg, shared_table_cache):
    pop = Population(0.2, Orientation("plate", math.radians(0.2)))
    table = _table(shared_table_cache, pop)
    s = _sun(h_deg)
    h = math.radians(h_deg)
    az = np.radians(np.arange(offset_deg - 4.0, offset_deg + 4.0, 0.02))
    # along the almucantar: azimuth offset from the sun, same elevation
    d = np.stack([np.cos(h) * np.sin(SUN_AZ_RAD + az), np.cos(h) * np.cos(SUN_AZ_RAD + az), np.full(az.size, np.sin(h))], 1)

    # The grid of the default settings before the plates' finer ones (the edge test needs no finer).
    q = ConeSettings(d_step_deg=0.1, alpha_step_deg=0.25, plate_alpha_sigma_fraction=1.25, band_sigma_fraction=0.125,
                     kernel_samples=1 << 18)
    # every path: in plates this thin the sundog light at high suns also meets a basal face
    p, _ = cone_polar_map(table, pop.orientation, s, None, q)
    line = polar_lookup(p, s, d)
    peak = int(np.argmax(line))
    edge = np.degrees(az[np.nonzero(line[:peak + 1] >= 0.5 * line[peak])[0][0]])
    assert abs(edge - offset_deg) <= SUNDOG_EDGE_TOL_DEG, (edge, offset_deg)


#: σ = 0.005° against σ = 0.01° at the coarse metric: both are far narrower than anything the
#: metric resolves, so the maps must agree (1%); σ = 0.5° must not (the tilt is seen). On 2°
#: cells (the limit σ → 0 is a property of the kernels, not of the cell size).
NARROW_TILT_TOL = 0.01


def test_tiny_and_zero_tilt_give_finite_converging_maps(shared_table_cache):
    table = _table(shared_table_cache, PLATE, 2.0)
    s = _sun(20.0)
    proj = EquirectProjection(*COARSE)
    maps = {}
    for sigma_deg in (0.0, 0.005, 0.01, 0.5):
        pop = Population(0.2, Orientation("plate", math.radians(sigma_deg)))
        m, fwd = render_cone(table, pop, s, 0.0, proj, None, TEST_SETTINGS)
        assert np.all(np.isfinite(m)) and np.isfinite(fwd) and np.all(m >= 0.0)
        maps[sigma_deg] = m
    assert np.sum(maps[0.0] * proj.solid_angles()) == pytest.approx(np.sum(maps[0.01] * proj.solid_angles()), rel=1e-3)
    near = relative_l1(maps[0.005], maps[0.01], s, metric="coarse", disk_diameter_rad=0.0)
    far = relative_l1(maps[0.5], maps[0.01], s, metric="coarse", disk_diameter_rad=0.0)
    assert near <= NARROW_TILT_TOL < far


# --- against Monte Carlo ----------------------------------------------------------------------

#: Rays per Monte Carlo map (~3 s at 0.7 M rays/s); the coarse-metric acceptance of issue 3
#: (table vs Monte Carlo), whose MC noise after the mirror average is 0.7% (plates) to 1.5%
#: (columns, refraction paths) at these rays (tests/test_render_table.py).
MC_RAYS = 2_000_000
CONE_VS_MC_TOL = 0.03
#: The default polar grid (the coarse test grid blurs point-sun features by 0.5°), splatted at
#: one-pixel spacing: these maps have no solar disk to smooth a sparser splat.
MC_SETTINGS = ConeSettings(kernel_samples=1 << 18, splat_spacing_px=1.0)
#: Columns: refraction paths only (reflections spread over the whole sky: too noisy for MC).
MC_CASES = [(PLATE, 60.0, None), (PLATE, 0.0, None), (COLUMN, 25.0, ("60", "90")), (COLUMN, 60.0, ("60", "90"))]


@pytest.mark.parametrize("pop, h_deg, paths", MC_CASES)
def test_cone_matches_montecarlo(pop, h_deg, paths, shared_table_cache):
    table = _table(shared_table_cache, pop)
    s = _sun(h_deg)
    fine = EquirectProjection(COARSE[0] * 2, COARSE[1] * 2)
    m, _ = render_cone(table, pop, s, 0.0, fine, paths, MC_SETTINGS)
    m = bin_equirect(m, 2)
    scene = Scene(Sun(math.radians(h_deg), SUN_AZ_RAD, 0.0), (pop,), Optics(N_ICE), path_filter=paths)
    mc = render_montecarlo(scene, EquirectProjection(*COARSE), [N_ICE], n_rays=MC_RAYS, seed=7).maps[0].astype(float)
    mc = 0.5 * (mc + mc[:, ::-1])
    err = relative_l1(m, mc, s, metric="coarse", disk_diameter_rad=0.0)
    print(f"{pop.orientation.kind} h={h_deg}: cone vs Monte Carlo ({MC_RAYS} rays) coarse L1 {err:.4f}")
    assert err <= CONE_VS_MC_TOL


def test_kernel_cache_returns_the_laws_own_kernels_read_only():
    """A spectral render asks for one law's kernels once per wavelength: the cache hands back
    exactly :func:`law_kernels`' array, the same object for the same inputs, and not writable."""
    from halo_addon.core.render_cone import _cached_law_kernels, law_kernels

    s = _sun(25.0)
    edges = np.linspace(0.0, math.pi, 181)
    step = math.radians(0.5)
    a = _cached_law_kernels(COLUMN.orientation, s, edges, step, 1 << 14)
    assert np.array_equal(a, law_kernels(COLUMN.orientation, s, edges, step, 1 << 14))
    assert _cached_law_kernels(COLUMN.orientation, s.copy(), edges.copy(), step, 1 << 14) is a
    assert _cached_law_kernels(COLUMN.orientation, _sun(26.0), edges, step, 1 << 14) is not a
    with pytest.raises(ValueError):
        a[0, 0, 0] = 1.0


def test_plan_cache_returns_the_planners_own_anchors_read_only():
    """The wavelength nodes of a spectral render share their kernels, so their anchor plan and
    α grids: the cache hands back :func:`_plan_kernels`' and :func:`_alpha_decimation`'s
    results, the same objects for equal kernels, new ones for other kernels or tolerances."""
    from halo_addon.core.render_cone import _alpha_decimation, _cached_law_kernels, _cached_plan, _plan_kernels

    s = _sun(25.0)
    edges = np.linspace(0.0, math.pi, 181)
    kern = np.asarray(_cached_law_kernels(COLUMN.orientation, s, edges, math.radians(0.5), 1 << 14)[0])
    plan, factor = _cached_plan(kern, False, 1e-3, 1e-2, 8)
    want = _plan_kernels(kern, False, 1e-3)
    for got, ref in zip(plan, want):
        assert np.array_equal(got, ref)
    assert np.array_equal(factor, _alpha_decimation(want[5], 1e-2, 8))
    again = _cached_plan(kern.copy(), False, 1e-3, 1e-2, 8)
    assert again[0] is plan and again[1] is factor
    assert _cached_plan(kern, False, 2e-3, 1e-2, 8)[0] is not plan
    assert _cached_plan(kern[::-1].copy(), False, 1e-3, 1e-2, 8)[0] is not plan
    with pytest.raises(ValueError):
        plan[2][0] = 1


# --- anchor maps on coarser α grids (ConeSettings.alpha_band_tol) ----------------------------

def _wrapped_gaussian(n_alpha, sigma_deg):
    ang = (np.arange(n_alpha) + 0.5) * (360.0 / n_alpha)
    x = np.minimum(ang, 360.0 - ang)
    k = np.exp(-0.5 * (x / sigma_deg) ** 2)
    return k / k.sum()


def test_alpha_decimation_follows_the_kernels_smoothness():
    """Gaussian kernels on a 0.25° grid: the coarse tents' aliases are second order in
    (frequency / coarse grid), so the factor a tolerance allows grows with the kernel's width
    (never shrinks) and with the tolerance; a 5° kernel takes the coarsest grid allowed at 1 %,
    a third of a degree keeps the fine grid; a tolerance of 0 (the default) keeps every map fine."""
    from halo_addon.core.render_cone import _alpha_decimation

    sigmas = (0.3, 1.0, 2.0, 5.0, 10.0, 20.0)
    shapes = np.stack([_wrapped_gaussian(1440, s) for s in sigmas])
    loose, tight = _alpha_decimation(shapes, 1e-2, 8), _alpha_decimation(shapes, 1e-3, 8)
    assert loose[0] == 1 and loose[3] == 8 and tight[0] == 1
    assert np.all(np.diff(loose) >= 0) and np.all(np.diff(tight) >= 0) and np.all(tight <= loose)
    assert tight[-1] == 8 and tight[3] > 1
    assert np.all(_alpha_decimation(shapes, 0.0, 8) == 1) and np.all(_alpha_decimation(shapes, 1e-2, 1) == 1)


#: The coarse path's response to impulses at random positions, against the fine path's, for the
#: kernel the probes passed at 1e-3 (L1, relative): the probes' mean bounds the mean, and the
#: spread over positions is small against it (checked here with margin 2).
COARSE_PATH_L1_TOL = 2e-3


def test_coarse_anchor_path_reproduces_the_fine_one_for_a_smooth_kernel():
    from halo_addon.core.render_cone import (_PolarAccumulator, _alpha_decimation, _alpha_impulses,
                                             _coarse_impulses)

    n_alpha, rows = 1440, 6
    kernel = _wrapped_gaussian(n_alpha, 5.0)
    f = int(_alpha_decimation(kernel[None], 1e-3, 8)[0])
    assert f > 1
    rng = np.random.default_rng(3)
    n = 500
    row8 = rng.integers(0, rows - 1, size=(n, 8))
    g8 = rng.normal(size=(n, 8))
    x = rng.uniform(0.0, n_alpha, size=n)
    fine, coarse = _PolarAccumulator(rows, n_alpha, 0), _PolarAccumulator(rows, n_alpha, 0)
    idx, w = _alpha_impulses(row8 * n_alpha, g8, x, n_alpha)
    m = np.zeros(rows * n_alpha)
    np.add.at(m, idx.ravel(), w.ravel())
    fine.add_maps([(m, kernel, 0, None, 1)])
    ci, cw = _coarse_impulses(row8, g8, x, n_alpha, f)
    mc = np.zeros(rows * n_alpha // f)
    np.add.at(mc, ci.ravel(), cw.ravel())
    coarse.add_maps([(mc, kernel, 0, None, f)])
    a = np.fft.irfft(fine.acc_hat, n=n_alpha, axis=1)
    b = np.fft.irfft(coarse.acc_hat, n=n_alpha, axis=1)
    # row sums: the DC terms agree exactly (mass); the shapes to the tolerance
    np.testing.assert_allclose(b.sum(axis=1), a.sum(axis=1), rtol=1e-9, atol=1e-9 * np.abs(a).sum())
    assert np.abs(b - a).sum() <= COARSE_PATH_L1_TOL * np.abs(a).sum()


#: Float64 FFT convolution against a direct circular sum: rounding only (~1e-16 per term).
ACCUMULATOR_REL_TOL = 1e-12


def test_anchor_maps_reuse_one_block_size_for_every_alpha_grid():
    """Maps of anchors on coarser α grids are prefixes of full-size blocks: a block whose rows
    the accumulator read and cleared serves the next map of any grid, zero-filled."""
    from halo_addon.core.render_cone import _AnchorMaps, _PolarAccumulator

    rows, n_alpha, f = 6, 16, 4
    pool = _AnchorMaps(rows * n_alpha)
    coarse = pool.take(rows * n_alpha // f)
    assert coarse.shape == (rows * n_alpha // f,) and not coarse.any()
    coarse.reshape(rows, -1)[1:4] = 7.0
    _PolarAccumulator(rows, n_alpha, 0).add_maps([(coarse, np.ones(n_alpha) / n_alpha, 1, 4, f)], clear=True)
    assert not coarse.any(), "the accumulator did not clear the rows it read"
    pool.give_back(coarse)
    fine = pool.take(rows * n_alpha)
    assert np.shares_memory(fine, coarse), "the block given back was not reused"
    assert fine.shape == (rows * n_alpha,) and not fine.any()
    assert not pool.spare


def test_accumulator_convolves_each_row_with_its_kernel_whatever_the_span_and_empty_rows():
    """``add_maps`` is the circular α convolution of every row in ``lo:hi`` with the kernel
    (a direct sum here), rows outside the span left out, and maps added up: a span across
    several row blocks, rows empty in between and a block holding no impulse at all."""
    from halo_addon.core import render_cone
    from halo_addon.core.render_cone import _PolarAccumulator

    n_alpha, rows = 48, 3 * render_cone.ADD_ROW_BLOCK + 7
    rng = np.random.default_rng(11)
    acc = _PolarAccumulator(rows, n_alpha, 0)
    want = np.zeros((rows, n_alpha))
    items = []
    shift = (np.arange(n_alpha)[:, None] - np.arange(n_alpha)[None, :]) % n_alpha  # [out, in]
    for lo, hi in ((5, rows - 3), (render_cone.ADD_ROW_BLOCK - 2, 2 * render_cone.ADD_ROW_BLOCK + 9)):
        m = np.zeros((rows, n_alpha))
        live = rng.random(rows) < 0.4
        live[render_cone.ADD_ROW_BLOCK:2 * render_cone.ADD_ROW_BLOCK] = False  # a whole empty block
        m[live] = rng.normal(size=(int(live.sum()), n_alpha)) * (rng.random((int(live.sum()), n_alpha)) < 0.2)
        kernel = rng.random(n_alpha)
        acc.add_maps([(m.ravel(), kernel, lo, hi, 1)])  # one map at a time
        want[lo:hi] += m[lo:hi] @ kernel[shift].T
        items.append((m.ravel().copy(), kernel, lo, hi, 1))
    got = np.fft.irfft(acc.acc_hat, n=n_alpha, axis=1)
    assert np.abs(got - want).max() <= ACCUMULATOR_REL_TOL * np.abs(want).max()
    # the maps in one call, cleared as read: the same spectra to the bit, the spans zeroed
    together = _PolarAccumulator(rows, n_alpha, 0)
    together.add_maps(items, clear=True)
    assert np.array_equal(together.acc_hat, acc.acc_hat)
    for m, _, lo, hi, _ in items:
        assert not m.reshape(rows, n_alpha)[lo:hi].any()


#: The map moves by at most the tolerance of the anchors it decimates (L1, relative): each
#: anchor's response moves by at most that much (the probes' mean), the map is their sum.
DECIMATED_MAP_TOL = 0.01
#: Energy: the coarse path keeps every anchor's mass (its zero frequency exactly), but its
#: ringing can dip a bin below 0, which the map clips (masses ≥ 0): 1.2e-6 seen for columns.
DECIMATED_ENERGY_TOL = 1e-5


@pytest.mark.parametrize("pop", [COLUMN, PLATE], ids=["column", "plate"])
def test_decimated_anchor_maps_keep_energy_and_move_the_map_within_the_tolerance(pop, shared_table_cache,
                                                                                  monkeypatch):
    """Columns' kernels (degrees wide in α) take coarser grids and the map moves within the
    tolerance; plates' (about σ = 1° wide) are too sharp at 1 %: every map stays fine, and the
    map is the default's to the bit."""
    from dataclasses import replace

    import halo_addon.core.render_cone as rc

    seen = []
    real = rc._alpha_decimation
    monkeypatch.setattr(rc, "_alpha_decimation", lambda *a: seen.append(real(*a)) or seen[-1])
    table = _table(shared_table_cache, pop, 2.0)
    s = _sun(25.0)
    base = replace(TEST_SETTINGS, alpha_step_deg=0.25)
    p1, f1 = cone_polar_map(table, pop.orientation, s, None, base)
    p2, f2 = cone_polar_map(table, pop.orientation, s, None, replace(base, alpha_band_tol=DECIMATED_MAP_TOL))
    assert np.all(seen[0] == 1)
    if pop.orientation.kind == "plate":
        assert np.all(seen[1] == 1)
        np.testing.assert_array_equal(p2, p1)
        return
    assert np.any(seen[1] > 1), seen[1]
    assert np.all(np.isfinite(p2)) and p2.min() >= 0.0 and f1 == f2
    w = _polar_solid_angles(p1.shape)
    e1, e2 = float(np.sum(p1 * w)), float(np.sum(p2 * w))
    diff = float(np.sum(np.abs(p2 - p1) * w)) / e1
    print(f"{pop.orientation.kind}: factors {np.bincount(seen[1]).tolist()}, L1 {diff:.2e}, energy {e2 / e1 - 1:.1e}")
    assert abs(e2 - e1) <= DECIMATED_ENERGY_TOL * e1
    assert 0.0 < diff <= DECIMATED_MAP_TOL
