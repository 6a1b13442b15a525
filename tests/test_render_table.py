"""The ``table`` method: energy book-keeping, mirror symmetry, delta laws, mixtures, finite
output, and agreement with the Monte Carlo baseline and the independent tracer
(shared/reference/independent_mc) at the coarse metric of DESIGN §4.

Ray counts are stated per test. Monte Carlo maps of kinds with a uniform azimuth are averaged
with their mirror image about the sun's vertical (an unbiased estimate with half the variance;
the symmetry itself is tested below for the table). Tables are baked once per session into a
shared temporary cache.
"""

from dataclasses import replace
import pathlib
import json
import math

import numpy as np
import pytest

from halo_addon.core import render_table
from halo_addon.core.conventions import equirect_pixel_directions, sun_direction
from halo_addon.core.ice import refractive_index_Warren2008
from halo_addon.core.maps import bin_equirect
from halo_addon.core.metrics import relative_l1
from halo_addon.core.montecarlo import render_montecarlo, trace_population
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render import render_scene
from halo_addon.core.render_table import TableQuality, random_profile
from halo_addon.core.scene import AxisLaw, Optics, Orientation, Population, Scene, Sun
from halo_addon.core.scene_json import scene_from_dict
from halo_addon.core.table3d import TableSpec
from render_cache import bookkeeping, shared_table_cache  # noqa: F401  (autouse fixture)

REFERENCE = str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "reference" / "independent_mc")
N_ICE = 1.31
#: Sun azimuth: +X, the equirect's centre column, so the mirror about the sun's vertical is a
#: flip of the columns.
SUN_AZ_RAD = math.radians(90.0)
#: Table cells: 1° for oriented crystals, 2° for random ones (their exact 1-D profile is
#: within 0.1% of the 1° one at the coarse metric).
TABLE_DEG = 1.0
RANDOM_TABLE_DEG = 2.0
#: Orientations for the energy, symmetry and finiteness checks (they need no converged map).
LIGHT_ORIENTATIONS = 1 << 14
#: The coarse-metric acceptance of issue 3 (table vs Monte Carlo, table vs independent tracer).
TABLE_VS_MC_TOL = 0.03
#: Energy book-keeping (issue 3): ∫ p dΩ + forward = 1 − truncated − pruned within 0.5%.
ENERGY_TOL = 0.005
COARSE = (720, 360)
FINE = (1440, 720)

POPULATIONS = {
    "random": Population(1.0, Orientation("random")),
    "plate": Population(0.2, Orientation("plate", math.radians(1.0))),
    "column": Population(2.0, Orientation("column", math.radians(1.0))),
    "parry": Population(2.0, Orientation("parry", math.radians(0.5))),
    "lowitz": Population(0.2, Orientation("lowitz", math.radians(20.0))),
}




def _table_deg(pop):
    return RANDOM_TABLE_DEG if pop.orientation.kind == "random" else TABLE_DEG


def _scene(h_deg, pops, disk_deg=0.0, path_filter=None, optics=None):
    sun = Sun(math.radians(h_deg), SUN_AZ_RAD, math.radians(disk_deg))
    return Scene(sun, tuple(pops), optics or Optics(N_ICE), path_filter=path_filter)


def _render(scene, size=COARSE, orientations=LIGHT_ORIENTATIONS, table_deg=None, deblur=True):
    table_deg = table_deg or _table_deg(scene.populations[0])
    proj = EquirectProjection(*size)
    q = TableQuality("test", table_deg, orientations, splat_deblur=deblur)
    res = render_table.render_table(scene, proj, [N_ICE], quality=q)
    return proj, res


def _integral(proj, m):
    return float(np.sum(np.asarray(m, dtype=float) * proj.solid_angles()))


def _sun(scene):
    return sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)


# --- energy --------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["random", "plate", "column", "parry"])
def test_energy_map_plus_forward_equalsbookkeeping(kind, shared_table_cache):
    pop = POPULATIONS[kind]
    scene = _scene(25.0, [pop], disk_deg=0.53)
    proj, res = _render(scene)
    total = _integral(proj, res.maps[0]) + float(res.forward_fraction[0])
    table, _ = shared_table_cache.get(TableSpec(pop.aspect, N_ICE, _table_deg(pop)))
    expected = bookkeeping(table, pop, _sun(scene))
    print(f"{kind}: ∫p dΩ + forward {total:.5f}, book-keeping {expected:.5f}")
    assert 0.99 < expected <= 1.0  # the loss is a small, stated remainder
    assert abs(total - expected) <= ENERGY_TOL, (kind, total, expected)


# --- mirror symmetry -----------------------------------------------------------------------

#: Every kind with a uniform azimuth (all but `axes`) is mirror-symmetric about the sun's
#: vertical (known_values.md). The renderer uses the symmetry (mirrored splats, or an exact
#: column mirror on equirect maps), so what is left is float32 round-off of the map.
MIRROR_TOL = 1e-6
#: An `axes` law with a skewed rotation about the vertical has no such symmetry: its map must
#: not be symmetrised (its measured mirror L1 is ~0.5; a tenth of that is "clearly asymmetric").
AXES_ASYMMETRY_MIN = 0.05


def _pinhole_at_sun(scene, fov_deg=100.0, size=(200, 200)):
    from halo_addon.core.projection import PinholeProjection

    return PinholeProjection(_sun(scene), (0.0, 0.0, 1.0), math.radians(fov_deg), *size)


def _plain_l1(proj, m, ref):
    om = proj.solid_angles()
    return float(np.sum(np.abs(m - ref) * om) / np.sum(ref * om))


@pytest.mark.parametrize("kind", ["random", "plate", "column", "parry", "lowitz"])
def test_mirror_symmetric_about_the_suns_vertical(kind):
    scene = _scene(25.0, [POPULATIONS[kind]], disk_deg=0.53)
    sun = _sun(scene)
    _, res = _render(scene)
    m = res.maps[0].astype(float)
    mirror = relative_l1(m, m[:, ::-1], sun, metric="coarse")  # sun on the centre column
    shifted = relative_l1(m, np.roll(m, 2, axis=1)[:, ::-1], sun, metric="coarse")  # 1° off
    assert mirror <= MIRROR_TOL
    assert shifted > 100 * MIRROR_TOL  # a symmetry broken by 1° would be seen
    # a pinhole view of the sun with the vertical up: the mirror is a flip of the image columns
    proj = _pinhole_at_sun(scene)
    p = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", _table_deg(POPULATIONS[kind]), LIGHT_ORIENTATIONS)).maps[0].astype(float)
    assert _plain_l1(proj, p[:, ::-1], p) <= MIRROR_TOL


def test_axes_law_is_not_symmetrised():
    # the paper's world-anchored law with ξz ~ N(0.3 rad, 0.1 rad): crystals turned one way
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.0), AxisLaw("normal", 0.3, 0.1))
    pop = Population(1.0, Orientation("axes", 0.0, axes))
    scene = _scene(0.0, [pop], disk_deg=0.53)
    proj = _pinhole_at_sun(scene)
    p = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", RANDOM_TABLE_DEG, LIGHT_ORIENTATIONS)).maps[0].astype(float)
    asym = _plain_l1(proj, p[:, ::-1], p)
    print(f"axes law: mirror L1 {asym:.3f}")
    assert asym > AXES_ASYMMETRY_MIN


# --- delta laws, finite output, mixtures ---------------------------------------------------

#: Negative values allowed in a map, relative to its maximum: FFT round-off of the solar-disk
#: convolution (measured 1e-15 absolute).
ROUNDOFF_NEGATIVE = 1e-9
#: σ tiny against σ = 0: the law moves the crystals by 1e-4°, far below a 0.5° pixel, so the
#: maps differ by lattice placement only (the lattice is the same).
DELTA_CONTINUITY_TOL = 0.01


@pytest.mark.parametrize("kind, aspect", [("plate", 0.2), ("column", 2.0), ("parry", 2.0), ("lowitz", 0.2)])
def test_sigma_zero_and_tiny_give_finite_maps_with_energy_preserved(kind, aspect, shared_table_cache):
    maps = []
    for sigma_deg in (0.0, 1e-4):
        pop = Population(aspect, Orientation(kind, math.radians(sigma_deg)))
        scene = _scene(25.0, [pop], disk_deg=0.53)
        proj, res = _render(scene)
        m = res.maps[0].astype(float)
        assert np.all(np.isfinite(m)) and m.min() >= -ROUNDOFF_NEGATIVE * m.max()
        assert np.isfinite(res.forward_fraction[0])
        total = _integral(proj, m) + float(res.forward_fraction[0])
        table, _ = shared_table_cache.get(TableSpec(aspect, N_ICE, TABLE_DEG))
        assert abs(total - bookkeeping(table, pop, _sun(scene), n_samples=20_000)) <= ENERGY_TOL
        maps.append(m)
    step = relative_l1(maps[1], maps[0], _sun(scene), metric="coarse")
    print(f"{kind}: σ 0 vs 1e-4° coarse L1 {step:.2e}")
    assert step <= DELTA_CONTINUITY_TOL


def test_no_nan_or_inf_for_any_kind_mixture_or_spectrum():
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.3), AxisLaw("normal", 0.2, 0.0))
    pops = [Population(1.0, Orientation(k, math.radians(s))) for k, s in
            (("random", 0.0), ("plate", 0.0), ("column", 3.0), ("parry", 0.0), ("lowitz", 40.0))]
    pops.append(Population(1.0, Orientation("axes", 0.0, axes)))
    # the wavelengths of the dispersion checks reuse their 2° tables
    optics = Optics(None, (400.0, 550.0, 700.0))
    q = TableQuality("test", RANDOM_TABLE_DEG, 1 << 12)
    for h_deg in (-10.0, 0.0, 90.0):  # below the horizon, grazing, zenith sun
        scene = _scene(h_deg, pops, disk_deg=0.53, optics=optics)
        proj = EquirectProjection(*COARSE)
        n_values = [float(refractive_index_Warren2008(w)) for w in optics.wavelengths_nm]
        raw = render_table.render_table(scene, proj, n_values, quality=q)
        assert np.all(np.isfinite(raw.maps)) and raw.maps.min() >= -ROUNDOFF_NEGATIVE * raw.maps.max()
        assert np.all(np.isfinite(raw.forward_fraction)) and raw.maps.max() > 0.0
    # and through the façade (which would zero and report anything non-finite)
    res = render_scene(scene, "table", projection=proj, quality=q)
    assert res.info["warnings"] == []
    # (white-balanced Rec.709 may be negative for saturated spectral colours)
    assert np.all(np.isfinite(res.rgb)) and np.isfinite(res.forward_fraction)


@pytest.mark.parametrize("view, float32_max", [("equirect", None), ("pinhole", None), ("equirect", 0)])
def test_mixed_wavelengths_equal_the_weighted_sum_of_the_per_wavelength_maps(view, float32_max, monkeypatch):
    """``mix``: the solar disk and binning are linear, so mixing before them changes nothing —
    nor does gathering the lattice laws' splats per wavelength and taking density and mirror
    image once per channel (the ``axes`` law, not mirror-symmetric, is gathered apart; a
    pinhole view mirrors each splat instead, and samples the disk) — whether the gathered
    splats and channel sums are float32 (the default at these counts) or float64 (above
    ``LATTICE_FLOAT32_MAX_ORIENTATIONS``)."""
    if float32_max is not None:
        monkeypatch.setattr(render_table, "LATTICE_FLOAT32_MAX_ORIENTATIONS", float32_max)
    from halo_addon.core.projection import PinholeProjection
    from halo_addon.core.scene import AxisLaw
    from halo_addon.core.spectrum import spectral_rgb_weights

    axes = Population(0.5, Orientation("axes", 0.0, (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.3),
                                                     AxisLaw("uniform"))))
    pops = [POPULATIONS["random"], POPULATIONS["plate"], POPULATIONS["column"], axes]
    optics = Optics(None, (400.0, 550.0, 700.0))
    scene = _scene(25.0, pops, disk_deg=0.53, optics=optics)
    n_values = [float(refractive_index_Warren2008(w)) for w in optics.wavelengths_nm]
    # equal wavelength shares, as the unmixed render's (mixed, the lattice shares its points by
    # the weights: tests/test_lattice.py)
    q = TableQuality("test", RANDOM_TABLE_DEG, 1 << 15, wavelength_share_floor=1.0, splat_deblur=False)
    if view == "equirect":
        proj = EquirectProjection(*COARSE)
    else:
        proj = PinholeProjection(_sun(scene), np.array([0.0, 0.0, 1.0]), math.radians(120.0), 320, 180)
    w = spectral_rgb_weights(np.array(optics.wavelengths_nm))
    for deblur, tol in ((False, MIXTURE_TOL), (True, DEBLUR_CLIP_TOL)):
        q = replace(q, splat_deblur=deblur)
        per = render_table.render_table(scene, proj, n_values, quality=q)
        mixed = render_table.render_table(scene, proj, n_values, quality=q, mix=w)
        assert mixed.maps.shape == (3,) + per.maps.shape[1:]
        expected = np.einsum("lhw,lc->chw", per.maps.astype(np.float64), w)
        scale = np.abs(expected).max()
        np.testing.assert_allclose(mixed.maps, expected, atol=tol * scale)
        np.testing.assert_array_equal(mixed.forward_fraction, per.forward_fraction)
        if view != "equirect":
            break  # (the deblur goes with the equirect's disk only)
    with pytest.raises(ValueError, match="mix"):
        render_table.render_table(scene, proj, n_values, quality=q, mix=w[:2])


#: Mixing is linear in the normalised weights: only float32 rounding of the maps.
MIXTURE_TOL = 1e-5
#: … and with the splats' blur taken out (TableQuality.splat_deblur), a wavelength's map has its
#: dips below zero cut off, which a sum and its parts do at different pixels: the largest dip the
#: suite's renders show is 6e-4 of the peak (sun at the zenith, 720 × 360), sums differ by 1e-4.
DEBLUR_CLIP_TOL = 1e-3
#: The light cut off moves the integral too: the 0.3/0.7 mixture below 2.4e-5 from its parts'
#: weighted sum (2e-9 with the blur kept).
DEBLUR_CLIP_INTEGRAL_REL = 1e-4


@pytest.mark.parametrize("deblur, tol, integral_rel", [(False, MIXTURE_TOL, 1e-5),
                                                       (True, DEBLUR_CLIP_TOL, DEBLUR_CLIP_INTEGRAL_REL)])
def test_mixture_weights_are_shares_of_scattered_light(deblur, tol, integral_rel):
    a, b = POPULATIONS["column"], POPULATIONS["plate"]  # (their 1° tables are baked already)
    proj, ra = _render(_scene(25.0, [a], disk_deg=0.53), deblur=deblur)
    _, rb = _render(_scene(25.0, [b], disk_deg=0.53), deblur=deblur)
    mix = [Population(a.aspect, a.orientation, 3.0), Population(b.aspect, b.orientation, 7.0)]
    _, rm = _render(_scene(25.0, mix, disk_deg=0.53), deblur=deblur)
    expected = 0.3 * ra.maps[0].astype(float) + 0.7 * rb.maps[0].astype(float)
    scale = expected.max()
    assert np.max(np.abs(rm.maps[0] - expected)) <= tol * scale
    assert float(rm.forward_fraction[0]) == pytest.approx(0.3 * ra.forward_fraction[0] + 0.7 * rb.forward_fraction[0], abs=1e-12)
    # scattered light adds up by the shares
    assert _integral(proj, rm.maps[0]) == pytest.approx(0.3 * _integral(proj, ra.maps[0]) + 0.7 * _integral(proj, rb.maps[0]),
                                                        rel=integral_rel)


# --- against Monte Carlo -------------------------------------------------------------------

#: Rays per Monte Carlo map (~3 s at 0.7 M rays/s); noise at the coarse metric after the
#: mirror average, measured from independent seeds: plates 0.7%, columns (60° + 90° paths)
#: 1.5%, Parry (same paths) 0.9%.
MC_RAYS = 2_000_000
#: Rays for the random-column profile (radially symmetric: the 1-D histogram is ~100× less
#: noisy than a map of the same rays).
MC_PROFILE_RAYS = 1_000_000
#: Orientations for the converged table maps compared with Monte Carlo.
TABLE_ORIENTATIONS = {"plate": 1 << 17, "column": 1 << 18, "parry": 1 << 18}


def _mirror_mean(m):
    return 0.5 * (m + m[:, ::-1])


def _table_fine(scene, orientations):
    """Table map rendered on 0.25° pixels and averaged exactly to 0.5° (pixel means add)."""
    proj = EquirectProjection(*FINE)
    res = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", TABLE_DEG, orientations))
    return bin_equirect(res.maps[0].astype(float), 2)


@pytest.fixture(scope="module")
def s2_table_maps():
    """S2 (plates aspect 0.2, σ 1°, sun 20°, point sun) on 0.25° and on 0.5° pixels."""
    scene = _scene(20.0, [POPULATIONS["plate"]])
    proj = EquirectProjection(*FINE)
    q = TableQuality("test", TABLE_DEG, TABLE_ORIENTATIONS["plate"])
    fine = render_table.render_table(scene, proj, [N_ICE], quality=q).maps[0].astype(float)
    coarse = render_table.render_table(scene, EquirectProjection(*COARSE), [N_ICE], quality=q).maps[0].astype(float)
    return scene, fine, coarse


# column and Parry: the refraction paths only (tangent, Parry, 46° and circumzenithal-type
# arcs): the reflection paths spread over the whole sky and would need ~10⁷ rays for the same
# noise; plates compare with every path.
MC_SCENES = {
    "column": (25.0, ("60", "90")),
    "parry": (10.0, ("60", "90")),
}


def test_table_matches_montecarlo_plates(s2_table_maps):
    scene, fine, _ = s2_table_maps
    mc = render_montecarlo(scene, EquirectProjection(*COARSE), [N_ICE], n_rays=MC_RAYS, seed=3).maps[0].astype(float)
    err = relative_l1(bin_equirect(fine, 2), _mirror_mean(mc), _sun(scene), metric="coarse")
    print(f"plates: table vs Monte Carlo ({MC_RAYS} rays) coarse L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


@pytest.mark.parametrize("kind", ["column", "parry"])
def test_table_matches_montecarlo_oriented_columns(kind):
    h_deg, paths = MC_SCENES[kind]
    scene = _scene(h_deg, [POPULATIONS[kind]], path_filter=paths)
    table = _table_fine(scene, TABLE_ORIENTATIONS[kind])
    mc = render_montecarlo(scene, EquirectProjection(*COARSE), [N_ICE], n_rays=MC_RAYS, seed=4).maps[0].astype(float)
    err = relative_l1(table, _mirror_mean(mc), _sun(scene), metric="coarse")
    print(f"{kind}: table vs Monte Carlo ({MC_RAYS} rays, paths {paths}) coarse L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


@pytest.mark.parametrize("kind", ["plate", "column"])
def test_cone_integrator_through_render_table_matches_montecarlo(kind):
    """``integrator="cone"`` routes plates and columns to render_cone: same physics as MC."""
    h_deg, paths = (20.0, None) if kind == "plate" else MC_SCENES["column"]
    scene = _scene(h_deg, [POPULATIONS[kind]], path_filter=paths)
    proj = EquirectProjection(*COARSE)
    res = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", TABLE_DEG, 1, "cone"))
    assert res.info.get("integrators") == ["cone"]
    mc = render_montecarlo(scene, proj, [N_ICE], n_rays=MC_RAYS, seed=6).maps[0].astype(float)
    err = relative_l1(res.maps[0].astype(float), _mirror_mean(mc), _sun(scene), metric="coarse")
    print(f"{kind}: cone vs Monte Carlo ({MC_RAYS} rays) coarse L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


def test_integrator_choice_is_checked():
    with pytest.raises(ValueError, match="integrator"):
        TableQuality("test", 1.0, 1, "magic")


def test_cone_leaves_the_laws_it_does_not_cover_to_the_lattice():
    """With ``cone`` chosen, a Parry population (a law of more than the c-axis) and any law on a
    pinhole map are rendered by the lattice, the same map as the lattice's own, and the info says so."""
    from halo_addon.core.projection import PinholeProjection

    scene = _scene(10.0, [POPULATIONS["parry"], POPULATIONS["plate"]])
    proj = EquirectProjection(*COARSE)
    lattice = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12))
    cone = render_table.render_table(scene, proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12, "cone"))
    assert cone.info["integrators"] == ["lattice", "cone"]
    assert np.all(np.isfinite(cone.maps[0])) and not np.array_equal(cone.maps[0], lattice.maps[0])
    parry = _scene(10.0, [POPULATIONS["parry"]])
    a = render_table.render_table(parry, proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12))
    b = render_table.render_table(parry, proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12, "cone"))
    assert b.info["integrators"] == ["lattice"] and np.array_equal(a.maps[0], b.maps[0])
    pin = PinholeProjection(_sun(parry), (0.0, 0.0, 1.0), math.radians(60.0), 64, 48)
    c = render_table.render_table(_scene(10.0, [POPULATIONS["plate"]]), pin, [N_ICE],
                                  quality=TableQuality("test", 2.0, 1 << 12, "cone"))
    assert c.info["integrators"] == ["lattice"] and np.all(np.isfinite(c.maps[0]))


def _paint_profile(edges_deg, p_per_sr, sun_dir, size=COARSE, supersample=4):
    """Pixel means (1/sr) of a radial profile around the sun, by 4×4 sub-pixel sampling."""
    w, h = size
    d = equirect_pixel_directions(w * supersample, h * supersample)
    dev = np.degrees(np.arccos(np.clip(d @ sun_dir, -1.0, 1.0)))
    i = np.clip(np.searchsorted(edges_deg, dev, side="right") - 1, 0, p_per_sr.size - 1)
    return bin_equirect(p_per_sr[i], supersample)


def test_table_matches_montecarlo_random_columns():
    pop = POPULATIONS["random"]
    scene = _scene(30.0, [pop])
    sun = _sun(scene)
    b = trace_population(pop, scene.sun, N_ICE, MC_PROFILE_RAYS, seed=7)
    edges = np.arange(0.0, 180.0 + 1e-9, 0.05)
    e = np.radians(edges)
    p = np.histogram(np.degrees(b.deviation_rad), edges, weights=b.weight)[0] / (2 * np.pi * (np.cos(e[:-1]) - np.cos(e[1:])))
    mc = _paint_profile(edges, p, sun)
    _, res = _render(scene)
    err = relative_l1(res.maps[0].astype(float), mc, sun, metric="coarse")
    print(f"random columns: table vs Monte Carlo ({MC_PROFILE_RAYS} rays, radial) coarse L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


# --- against the independent tracer --------------------------------------------------------

#: Angle around the sun zeroed in both maps before the coarse metric: the reference keeps its
#: forward beam (a third of S2's light, on the sun), which the 0.5° blur would otherwise leak
#: past the metric's 2° exclusion (~0.3% of the light); our maps leave it out by design.
FORWARD_BEAM_MASK_DEG = 1.0


def test_table_matches_independent_tracer_s1_profile(shared_table_cache):
    ref = np.load(f"{REFERENCE}/s1_random_columns_profile.npz")
    scene = scene_from_dict(json.loads(str(ref["scene"])))
    pop = scene.populations[0]
    table, _ = shared_table_cache.get(TableSpec(pop.aspect, N_ICE, RANDOM_TABLE_DEG))
    edges, mass, _ = random_profile(table)
    ref_edges = np.radians(ref["deviation_edges_deg"])
    ref_mass = ref["phase_per_sr"].astype(float) * 2 * np.pi * (np.cos(ref_edges[:-1]) - np.cos(ref_edges[1:]))
    # coarse: 1° bins from 2° (the reference's forward beam and the metric's exclusion) to 180°
    bins = np.radians(np.arange(2.0, 180.0 + 1e-9, 1.0))
    ours = np.histogram(0.5 * (edges[:-1] + edges[1:]), bins, weights=mass)[0]
    theirs = np.histogram(0.5 * (ref_edges[:-1] + ref_edges[1:]), bins, weights=ref_mass)[0]
    err = np.sum(np.abs(ours - theirs)) / theirs.sum()
    print(f"S1 profile: table vs independent tracer ({int(ref['n_rays'])} rays), 1° bins, L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


def test_table_matches_independent_tracer_s2_map(s2_table_maps):
    ref = np.load(f"{REFERENCE}/s2_plates_sun20.npz")
    scene_ref = scene_from_dict(json.loads(str(ref["scene"])))
    scene, fine, _ = s2_table_maps
    assert scene_ref.sun.elevation_rad == pytest.approx(scene.sun.elevation_rad)
    assert scene_ref.sun.azimuth_rad == pytest.approx(scene.sun.azimuth_rad)
    a, b = scene_ref.populations[0], scene.populations[0]
    assert (a.aspect, a.orientation.kind) == (b.aspect, b.orientation.kind)
    assert a.orientation.tilt_sigma_rad == pytest.approx(b.orientation.tilt_sigma_rad)
    sun = _sun(scene)
    near = np.degrees(np.arccos(np.clip(equirect_pixel_directions(*FINE) @ sun, -1.0, 1.0))) < FORWARD_BEAM_MASK_DEG
    theirs = np.where(near, 0.0, ref["phase_per_sr"].astype(float))
    ours = np.where(near, 0.0, fine)
    err = relative_l1(ours, theirs, sun, metric="coarse")
    print(f"S2 map: table vs independent tracer ({int(ref['n_rays'])} rays), coarse L1 {err:.4f}")
    assert err <= TABLE_VS_MC_TOL


# --- pixel means -----------------------------------------------------------------------------

#: Pixel means are additive: a 0.5° map must equal its 0.25° map averaged 2×2 (DESIGN §1,
#: "Pixel (r, c) is the mean of p over the pixel's area"), up to the lattice's placement noise
#: (0.2% at this orientation count: the S2 maps at 2^17 and 2^19 differ by that much) and the
#: residual tent blur of the renderer's supersampled splat (measured 0.35% in all).
PIXEL_MEAN_TOL = 0.005


def test_pixel_means_are_additive_across_resolutions(s2_table_maps):
    # a plain bilinear splat at the map's own size (a one-pixel tent blur) gives 1.2% here
    scene, fine, coarse = s2_table_maps
    err = relative_l1(coarse, bin_equirect(fine, 2), _sun(scene), metric="coarse")
    print(f"S2: 720x360 vs 1440x720 binned, coarse L1 {err:.4f}")
    assert err <= PIXEL_MEAN_TOL


#: Random crystals: the profile is exact and there is no lattice, so only the pixel-footprint
#: approximation of profile_to_projection remains (measured 0.01% at c3655ea).
RANDOM_PIXEL_MEAN_TOL = 0.002


def test_random_pixel_means_are_additive_across_resolutions():
    scene = _scene(30.0, [POPULATIONS["random"]])
    _, coarse = _render(scene)
    _, fine = _render(scene, size=(2880, 1440))
    err = relative_l1(coarse.maps[0].astype(float), bin_equirect(fine.maps[0].astype(float), 4), _sun(scene), metric="coarse")
    print(f"random columns: 720x360 vs 2880x1440 binned 4x4, coarse L1 {err:.4f}")
    assert err <= RANDOM_PIXEL_MEAN_TOL


# --- beam thinning -----------------------------------------------------------------------

#: Thinned tiers carry their weight × stride: the energy of a thinned map equals the exact
#: one's up to the lattice's quadrature error of the faint tiers (2^14 orientations: < 0.3%).
THINNING_ENERGY_TOL = 0.003


def test_thinned_and_exact_beam_tiers_carry_the_same_energy(shared_table_cache):
    pop = POPULATIONS["parry"]
    scene = _scene(10.0, [pop], disk_deg=0.53)
    proj = EquirectProjection(*COARSE)
    energies = {}
    for tiers in (None, render_table.EXACT_TIERS, ((1e-2, 1), (1e-3, 2), (0.0, 8))):
        q = TableQuality("test", TABLE_DEG, LIGHT_ORIENTATIONS, beam_tiers=tiers)
        res = render_table.render_table(scene, proj, [N_ICE], quality=q, cache=shared_table_cache)
        energies[tiers] = _integral(proj, res.maps[0]) + float(res.forward_fraction[0])
    exact = energies[render_table.EXACT_TIERS]
    for tiers, e in energies.items():
        assert abs(e - exact) <= THINNING_ENERGY_TOL * exact, (tiers, e, exact)


@pytest.mark.parametrize("tiers", [((1e-3, 1),), ((1e-3, 1), (0.0, 0)), ((0.0, 1), (1e-3, 4)),
                                   ((1e-3, 1.5), (0.0, 4)), "fast", ((float("nan"), 1), (0.0, 2))])
def test_bad_beam_tiers_are_refused(tiers):
    with pytest.raises(ValueError, match="beam_tiers"):
        TableQuality("test", TABLE_DEG, LIGHT_ORIENTATIONS, beam_tiers=tiers)


def test_random_profile_is_derived_once_per_table_and_filter(shared_table_cache):
    """The random law's profile depends on the table, path filter and step only: kept with the
    table (read-only), recomputed for another filter, equal to a fresh computation."""
    table, _ = shared_table_cache.get(TableSpec(1.0, N_ICE, 4.0))
    first = random_profile(table)
    assert random_profile(table) is first
    assert not first[1].flags.writeable
    fresh = render_table._random_profile(table, None, render_table.PROFILE_STEP_RAD)
    np.testing.assert_array_equal(first[1], fresh[1])
    filtered = random_profile(table, path_filter=["60"])
    assert filtered is not first and filtered[1].sum() < first[1].sum()


# --- the lattice path's fast splat and sample lists ---------------------------------------

#: The fast splat with float64 components does the projection's own arithmetic in another
#: order (a padded grid folded once at the end): equal to rounding.
SPLAT_F64_TOL = 1e-12
#: With float32 components, pixel coordinates carry float32 rounding: a few ulp of x ≤ W
#: (2880 · 2⁻²³ ≈ 3e-4 pixel), so each tent weight moves by ≲ 1e-3 of the point's weight.
SPLAT_F32_TOL = 1e-3


def _splat_directions(n=20_000, seed=3):
    """Unit directions plus the awkward ones: the seam (x = W), both poles, the horizon, and
    vectors 1e-4 longer than unit (the first-order beam model's exit directions)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    special = np.array([[-1.0, -0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
                        [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = np.concatenate([d, special, d[:100] * (1.0 + 1e-4)])
    return d, rng.random(d.shape[0])


@pytest.mark.parametrize("make", [lambda: EquirectProjection(360, 180),
                                  lambda: _pinhole_at_sun(_scene(25.0, [POPULATIONS["plate"]]), 120.0, (90, 70))])
def test_fast_splat_equals_the_projections_bilinear_splat(make):
    proj = make()
    d, w = _splat_directions()
    _, _, valid = proj.to_pixel(d)
    expected = proj.splat(d, w, mode="bilinear") * proj.solid_angles()
    total = float(w[valid].sum())
    buf = render_table._SplatBuffer(proj)
    assert buf.fast
    buf.add_components(d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy(), w)
    got = buf.mass()
    # energy: every valid weight lands once (the fold loses nothing)
    assert abs(got.sum() - total) <= SPLAT_F64_TOL * total
    assert np.abs(got - expected).sum() <= SPLAT_F64_TOL * total
    # float32 components, as the lattice path passes them
    d32 = d.astype(np.float32)
    expected32 = proj.splat(d32.astype(float), w, mode="bilinear") * proj.solid_angles()
    buf32 = render_table._SplatBuffer(proj)
    buf32.add_components(d32[:, 0].copy(), d32[:, 1].copy(), d32[:, 2].copy(), w.astype(np.float32))
    got32 = buf32.mass()
    total32 = float(expected32.sum())
    assert abs(got32.sum() - total32) <= SPLAT_F32_TOL * total32
    assert np.abs(got32 - expected32).sum() <= SPLAT_F32_TOL * total32
    # the (N, 3) entry point and the density agree with the component one
    buf64 = render_table._SplatBuffer(proj)
    buf64.add(d, w)
    np.testing.assert_array_equal(buf64.mass(), got)
    np.testing.assert_allclose(buf64.density() * proj.solid_angles(), got, rtol=1e-12, atol=1e-300)


def test_fast_splat_drops_non_finite_directions():
    proj = EquirectProjection(72, 36)
    d, w = _splat_directions(500)
    d[7] = np.nan
    buf = render_table._SplatBuffer(proj)
    buf.add_components(d[:, 0].copy(), d[:, 1].copy(), d[:, 2].copy(), w)
    keep = np.ones(d.shape[0], dtype=bool)
    keep[7] = False
    expected = proj.splat(d[keep], w[keep], mode="bilinear") * proj.solid_angles()
    assert np.abs(buf.mass() - expected).sum() <= SPLAT_F64_TOL * w[keep].sum()


def test_r3_lattice_is_the_fractional_part_of_k_alpha():
    """Roberts (2018): x_k = frac(offset + k·α), α_i = g^−i, g⁴ = g + 1 for three dimensions."""
    g = 1.22074408460575947536
    assert abs(g**4 - g - 1.0) < 1e-14
    k = np.arange(1000, 1000 + 4096, dtype=float)[:, None]
    expected = np.mod(0.5 + k * (1.0 / g) ** np.arange(1, 4), 1.0)
    got = render_table.r3_lattice(4096, 3, start=1000)
    np.testing.assert_array_equal(got, expected)
    assert got.min() >= 0.0 and got.max() < 1.0


def test_tier_samples_are_each_strided_orientation_times_its_nodes_beams(shared_table_cache):
    """Brute force: tier t pairs every orientation whose lattice index is below N / stride (a
    prefix of the sequence) with each beam its node holds in that tier, once."""
    table, _ = shared_table_cache.get(TableSpec(2.0, N_ICE, TABLE_DEG))
    keep = render_table._beam_mask(table, None)
    tiers, columns, _ = render_table._tiers(table, keep, render_table.BEAM_TIERS)
    assert columns.shape == (12, int(keep.sum())) and columns.dtype == np.float32
    rng = np.random.default_rng(2)
    k = rng.integers(0, table.n_nodes, 3000)
    index = np.sort(rng.choice(20000, k.size, replace=False))  # a wavelength bin's points: not contiguous
    n_total = 20000
    sample, beam = render_table._tier_samples(tiers, k, index, n_total)
    expected = []
    for tier in tiers:
        for i in range(k.size):
            if index[i] < -(-n_total // tier.stride):
                expected += [(i, b) for b in range(tier.start[k[i]], tier.start[k[i]] + tier.count[k[i]])]
    assert sorted(zip(sample.tolist(), beam.tolist())) == sorted(expected)
    # the packed powers are the table's times the stride, tier by tier
    power = table.power
    upper = np.inf
    for (lower, stride), tier in zip(render_table.BEAM_TIERS, tiers):
        sel = keep & (power >= lower) & (power < upper)
        upper = lower
        np.testing.assert_array_equal(columns[render_table._P, tier.start[0]:tier.start[-1]],
                                      power[sel] * np.float32(stride))


@pytest.mark.parametrize("azimuth_deg", [90.0, 0.0, 180.0, 45.0, -30.0])
def test_mirror_mean_equals_the_column_permutation(azimuth_deg):
    proj = EquirectProjection(48, 24)
    s = sun_direction(math.radians(20.0), math.radians(azimuth_deg))
    perm = render_table._equirect_mirror_columns(proj, s)
    assert perm is not None and np.array_equal(np.sort(perm), np.arange(48))
    image = np.random.default_rng(4).random((24, 48))
    np.testing.assert_array_equal(render_table._mirror_mean(image, perm), 0.5 * (image + image[:, perm]))


def test_cone_kinds_leave_the_other_kinds_to_the_lattice_and_cone_settings_reach_the_cone():
    """``cone_kinds=("column",)`` on a plates + columns mixture: the plates' share of the map is
    the lattice's own plate map and the columns' the cone's own column map (the mixture is linear
    in its populations; bit-identical, the same calls), and ``cone_settings`` is the grid the cone
    runs on (a coarser α step gives another map); unknown kinds and fields are refused."""
    plate, column = POPULATIONS["plate"], POPULATIONS["column"]
    scene = _scene(20.0, [plate, column])
    proj = EquirectProjection(*COARSE)
    mixed_q = TableQuality("test", 2.0, 1 << 12, "cone", cone_kinds=("column",))
    mixed = render_table.render_table(scene, proj, [N_ICE], quality=mixed_q)
    assert mixed.info["integrators"] == ["lattice", "cone"]
    lat = render_table.render_table(_scene(20.0, [plate]), proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12))
    cone = render_table.render_table(_scene(20.0, [column]), proj, [N_ICE], quality=TableQuality("test", 2.0, 1 << 12, "cone"))
    w = np.array([plate.weight, column.weight]) / (plate.weight + column.weight)
    expect = w[0] * lat.maps[0].astype(float) + w[1] * cone.maps[0].astype(float)
    # float32 maps summed in another order: a few ulps of the brightest pixel
    assert np.max(np.abs(mixed.maps[0] - expect)) <= 1e-5 * float(np.max(expect))
    coarse_grid = TableQuality("test", 2.0, 1 << 12, "cone", cone_settings=(("alpha_step_deg", 1.0),))
    other = render_table.render_table(_scene(20.0, [column]), proj, [N_ICE], quality=coarse_grid)
    assert np.all(np.isfinite(other.maps[0])) and not np.allclose(other.maps[0], cone.maps[0])
    with pytest.raises(ValueError, match="cone_kinds"):
        TableQuality("test", 2.0, 1 << 12, "cone", cone_kinds=("parry",))
    with pytest.raises(ValueError, match="cone_settings"):
        TableQuality("test", 2.0, 1 << 12, "cone", cone_settings=(("no_such_field", 1.0),))


def test_spectral_cone_mixed_on_the_polar_grid_equals_mixing_the_wavelengths_maps():
    """With ``mix``, the cone's polar maps are mixed before their splat (linear), so the C maps
    must equal ``Σ_l mix[l, c] · map_l`` of the unmixed render — including weights < 0, as the
    Rec.709 weights of spectral colours have (float32 maps: a few ulps of the brightest pixel)."""
    scene = _scene(20.0, [POPULATIONS["plate"], POPULATIONS["column"]])
    proj = EquirectProjection(*COARSE)
    q = TableQuality("test", 2.0, 1 << 12, "cone")
    n_values = [1.3062, 1.3185]
    mix = np.array([[0.9, -0.2, -1.0], [0.1, 1.2, 0.0]])  # channel 2: −map_0, every bin negative
    each = render_table.render_table(scene, proj, n_values, quality=q)
    mixed = render_table.render_table(scene, proj, n_values, quality=q, mix=mix)
    expect = np.einsum("lc,lhw->chw", mix, each.maps.astype(float))
    assert mixed.maps.shape == expect.shape
    assert np.max(np.abs(mixed.maps - expect)) <= 1e-5 * float(np.max(np.abs(expect)))
    assert np.min(mixed.maps[2]) < 0.0


def test_cone_wavelength_weights_are_linear_interpolation_in_the_refractive_index():
    """Rows are a partition of unity on the nodes (ends included, evenly spread), reproduce any
    function linear in n exactly, and fall back to the identity where no interval exists."""
    n = np.array([1.3185, 1.3150, 1.3121, 1.3100, 1.3085, 1.3073, 1.3062])  # falling with λ
    h = render_table.cone_wavelength_weights(n, 3)
    nodes = np.flatnonzero(h.any(axis=0))
    assert nodes.tolist() == [0, 3, 6]
    np.testing.assert_allclose(h.sum(axis=1), 1.0, rtol=0, atol=1e-15)
    assert np.all(h >= 0.0)
    np.testing.assert_allclose(h @ n, n, rtol=0, atol=1e-15)  # f(n) = n
    np.testing.assert_allclose(h @ (2.0 - 5.0 * n), 2.0 - 5.0 * n, rtol=0, atol=1e-14)
    np.testing.assert_array_equal(h[nodes], np.eye(n.size)[nodes])  # nodes are themselves
    # a wavelength between nodes 0 and 3 draws on those two only
    assert set(np.flatnonzero(h[1])) == {0, 3}
    for count in (None, n.size, n.size + 3):
        np.testing.assert_array_equal(render_table.cone_wavelength_weights(n, count), np.eye(n.size))
    np.testing.assert_array_equal(render_table.cone_wavelength_weights(n[[0, 2, 1]], 2), np.eye(3))
    with pytest.raises(ValueError, match="cone_wavelengths"):
        TableQuality("test", 2.0, 1 << 12, "cone", cone_wavelengths=1)


def _node_cost(n, imp, nodes):
    """The interpolation error cone_wavelength_weights minimises, summed directly per wavelength."""
    total = 0.0
    for l in range(n.size):
        if l < nodes[0] or l > nodes[-1]:
            end = nodes[0] if l < nodes[0] else nodes[-1]
            total += imp[l] * abs(n[l] - n[end]) * render_table.CONE_HOLD_DN
            continue
        a = max(g for g in nodes if g <= l)
        b = min(g for g in nodes if g >= l)
        total += imp[l] * abs(n[l] - n[a]) * abs(n[b] - n[l])
    return total


def test_cone_nodes_by_importance_minimise_the_weighted_interpolation_error():
    """With colour weights the nodes are the best of every choice of ``count`` (checked by brute
    force on random weights), avoid wavelengths that carry no weight, and the rows stay a partition of unity
    that reproduces f(n) = n between the end nodes (beyond them a wavelength takes the nearest)."""
    import itertools

    rng = np.random.default_rng(5)
    n = np.sort(rng.uniform(1.306, 1.319, 9))[::-1]
    for trial in range(4):
        imp = rng.uniform(0.0, 1.0, n.size) ** 3
        for count in (2, 3, 4):
            h = render_table.cone_wavelength_weights(n, count, importance=imp)
            nodes = np.flatnonzero(h.any(axis=0))
            assert nodes.size == count
            best = min(_node_cost(n, imp, list(c)) for c in itertools.combinations(range(n.size), count))
            assert _node_cost(n, imp, list(nodes)) <= best * (1.0 + 1e-12)
            np.testing.assert_allclose(h.sum(axis=1), 1.0, rtol=0, atol=1e-15)
            inside = slice(nodes[0], nodes[-1] + 1)
            np.testing.assert_allclose((h @ n)[inside], n[inside], rtol=0, atol=1e-15)
            assert np.all(h[:nodes[0], nodes[0]] == 1.0) and np.all(h[nodes[-1] + 1:, nodes[-1]] == 1.0)
    # no weight beyond index 4: no node there; the weighted end is bracketed
    imp = np.array([0.2, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    nodes = np.flatnonzero(render_table.cone_wavelength_weights(n, 3, importance=imp).any(axis=0))
    assert nodes[-1] <= 4 and nodes[0] <= 1
    with pytest.raises(ValueError, match="importance"):
        render_table.cone_wavelength_weights(n, 3, importance=np.ones(4))


def test_cone_wavelengths_fold_the_interpolation_into_the_mix():
    """With ``cone_wavelengths`` the cone runs at the nodes only: the mixed maps equal the mix of
    the unmixed render's node maps, each wavelength taking its interpolation weights (and the
    forward fractions the same interpolation); the lattice and random laws keep every
    wavelength; every wavelength a node gives the full render."""
    pops = [POPULATIONS["random"], POPULATIONS["column"]]
    scene = _scene(20.0, pops)
    proj = EquirectProjection(*COARSE)
    n_values = [1.3185, 1.3140, 1.3105, 1.3080, 1.3062]
    mix = np.array([[0.1, 0.0, 0.9], [0.3, 0.2, 0.5], [0.5, 0.6, 0.0], [0.8, 0.4, -0.1], [1.0, 0.1, 0.0]])
    q = TableQuality("test", 2.0, 1 << 12, "cone", cone_wavelengths=3)
    mixed = render_table.render_table(scene, proj, n_values, quality=q, mix=mix)
    assert mixed.info["integrators"].count("cone") == 3 and mixed.info["integrators"].count("cone (interpolated)") == 2
    # the unmixed render's populations one at a time (the mixture is linear in them)
    w = np.array([p.weight for p in pops]) / sum(p.weight for p in pops)
    full = TableQuality("test", 2.0, 1 << 12, "cone")
    rnd = render_table.render_table(_scene(20.0, [pops[0]]), proj, n_values, quality=full)
    col = render_table.render_table(_scene(20.0, [pops[1]]), proj, n_values, quality=full)
    h = render_table.cone_wavelength_weights(n_values, 3, importance=np.abs(mix).sum(axis=1))
    col_interp = np.einsum("lg,ghw->lhw", h, col.maps.astype(float))
    expect = np.einsum("lc,lhw->chw", mix, w[0] * rnd.maps.astype(float) + w[1] * col_interp)
    assert np.max(np.abs(mixed.maps - expect)) <= 1e-5 * float(np.max(np.abs(expect)))
    np.testing.assert_allclose(mixed.forward_fraction, w[0] * rnd.forward_fraction + w[1] * (h @ col.forward_fraction),
                               rtol=1e-12, atol=1e-15)
    every = render_table.render_table(scene, proj, n_values, quality=replace(q, cone_wavelengths=5), mix=mix)
    none = render_table.render_table(scene, proj, n_values, quality=full, mix=mix)
    np.testing.assert_array_equal(every.maps, none.maps)


@pytest.mark.parametrize("mixed", [False, True])
def test_maps_are_the_same_to_the_bit_for_any_thread_count(mixed):
    """Work runs on worker threads but every accumulation happens on the caller's thread in
    the serial order (runtime.OrderedTasks): 1 and 3 threads give identical maps and forward
    fractions, for lattice, cone and random populations, several wavelengths, mixed or not."""
    from halo_addon.core.spectrum import spectral_rgb_weights

    pops = [POPULATIONS["random"], POPULATIONS["plate"], POPULATIONS["column"]]
    optics = Optics(None, (420.0, 500.0, 580.0, 660.0))
    scene = _scene(25.0, pops, disk_deg=0.53, optics=optics)
    n_values = [float(refractive_index_Warren2008(w)) for w in optics.wavelengths_nm]
    q = TableQuality("test", 2.0, 1 << 13, "cone", cone_kinds=("column",), cone_wavelengths=3 if mixed else None)
    mix = spectral_rgb_weights(np.array(optics.wavelengths_nm)) if mixed else None
    proj = EquirectProjection(*COARSE)
    one = render_table.render_table(scene, proj, n_values, quality=q, mix=mix, threads=1)
    three = render_table.render_table(scene, proj, n_values, quality=q, mix=mix, threads=3)
    np.testing.assert_array_equal(one.maps, three.maps)
    np.testing.assert_array_equal(one.forward_fraction, three.forward_fraction)
    assert one.maps.any()


@pytest.mark.parametrize("height", [1, 7, 2 * render_table.DENSITY_BLOCK_ROWS + 5])
def test_sum_of_densities_by_row_blocks_is_the_serial_sum_to_the_bit(height):
    """``_sum_densities`` (blocks of rows, any thread count) gives what each buffer's
    ``density`` (the projection's fold: longitude wrapped, poles clamped), the mirror mean and
    the serial sum give, to the bit: mass in the padding rows and columns, mirrored and plain
    parts, a height of one row and heights across several blocks; a pinhole's fold (edges
    clamped) by blocks too."""
    from halo_addon.core.projection import PinholeProjection

    rng = np.random.default_rng(height)
    proj = EquirectProjection(2 * height + 6, height)
    s = sun_direction(math.radians(20.0), math.radians(90.0))
    columns = render_table._equirect_mirror_columns(proj, s)
    assert columns is not None
    bufs = [render_table._SplatBuffer(proj) for _ in range(3)]
    parts = []
    for buf, mirrored in zip(bufs, (True, False, True)):
        acc = rng.normal(size=buf.acc.size) * (rng.random(buf.acc.size) < 0.7)
        parts.append((buf, acc, mirrored))
    want = None
    for buf, acc, mirrored in parts:
        d = buf.density(acc.copy())
        if mirrored:
            d = render_table._mirror_mean(d, columns)
        want = d if want is None else want + d
    for threads in (1, 3):
        got = render_table._sum_densities(parts, columns, threads)
        np.testing.assert_array_equal(got, want)
    pin = PinholeProjection((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), math.radians(60.0), 9, height)
    pbufs = [render_table._SplatBuffer(pin) for _ in range(2)]
    assert all(b.fast for b in pbufs)
    accs = [rng.normal(size=b.acc.size) for b in pbufs]
    want = pbufs[0].density(accs[0].copy()) + pbufs[1].density(accs[1].copy())
    for threads in (1, 3):
        got = render_table._sum_densities([(b, a, False) for b, a in zip(pbufs, accs)], None, threads)
        np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("block", [5, 1 << 16])
def test_drain_into_adds_the_weighted_span_and_leaves_the_buffer_cleared(block):
    """``_SplatBuffer.drain_into`` (a wavelength's lattice buffer into the colour channels, by
    blocks) gives each total what ``total += w · acc`` gives, to the bit, over a span that is
    not a multiple of the block, and leaves the buffer as ``clear`` does (zero, empty span)."""
    rng = np.random.default_rng(3)
    buf = render_table._SplatBuffer(EquirectProjection(24, 12))
    d = rng.normal(size=(40, 3))
    buf.add(d / np.linalg.norm(d, axis=1)[:, None], rng.random(40))
    assert 0 < buf.lo < buf.hi < buf.acc.size and (buf.hi - buf.lo) % 5
    acc = buf.acc.copy()
    totals = [rng.normal(size=acc.size) for _ in range(3)]
    weights = rng.normal(size=3)
    want = [t + w * acc for t, w in zip(totals, weights)]
    buf.drain_into(totals, weights, np.empty(block))
    for t, w_ in zip(totals, want):
        np.testing.assert_array_equal(t, w_)
    assert not buf.acc.any() and (buf.lo, buf.hi) == (buf.acc.size, 0)
    buf.drain_into(totals, weights, np.empty(block))  # an empty span: nothing added
    for t, w_ in zip(totals, want):
        np.testing.assert_array_equal(t, w_)


def test_ordered_tasks_consume_in_submission_order_per_stream_and_raise_errors():
    """Results are consumed in submission order within a stream whatever the finishing order,
    at most threads + 1 pending per stream; a failing piece of work raises on the caller."""
    import threading
    import time

    from halo_addon.core.runtime import OrderedTasks

    seen = {"a": [], "b": []}
    release = threading.Event()

    def slow(i):
        release.wait(5.0)
        return i

    with OrderedTasks(2) as tasks:
        tasks.submit(lambda: slow(0), seen["a"].append, stream="a")  # finishes last
        for i in range(1, 3):
            tasks.submit(lambda i=i: i, seen["a"].append, stream="a")
        for i in range(5):
            tasks.submit(lambda i=i: i, seen["b"].append, stream="b")
            assert len(tasks._pending["b"]) <= tasks.threads + 1
        assert seen["a"] == []  # stream a waits on its slow first piece; b went on
        time.sleep(0.05)
        release.set()
    assert seen == {"a": [0, 1, 2], "b": [0, 1, 2, 3, 4]}

    # poll: what is ready, in order, without waiting; drain(streams): those streams only
    gate = threading.Event()
    with OrderedTasks(2) as tasks:
        got = {"a": [], "b": []}
        tasks.submit(lambda: 0, got["a"].append, stream="a")
        tasks.submit(lambda: (gate.wait(5.0), 1)[1], got["a"].append, stream="a")
        tasks.submit(lambda: 2, got["a"].append, stream="a")
        tasks.submit(lambda: (gate.wait(5.0), 9)[1], got["b"].append, stream="b")
        deadline = time.monotonic() + 5.0
        while not got["a"] and time.monotonic() < deadline:
            assert tasks.poll("a") >= 2  # piece 1 (waiting) and everything after it stay pending
            time.sleep(0.01)
        assert got["a"] == [0] and tasks.poll("a") == 2 and tasks.poll("none") == 0
        gate.set()
        tasks.drain(("a",))
        assert got["a"] == [0, 1, 2] and tasks.poll("a") == 0
    assert got["b"] == [9]

    def fail():
        raise RuntimeError("worker failed")

    with pytest.raises(RuntimeError, match="worker failed"):
        with OrderedTasks(2) as tasks:
            tasks.submit(fail, lambda r: None)
    with OrderedTasks(1) as tasks:  # one thread: at once, on the caller
        got = []
        tasks.submit(threading.get_ident, got.append)
        assert got == [threading.get_ident()]


def test_thread_count_comes_from_the_environment_or_the_cpu_affinity(monkeypatch):
    from halo_addon.core import runtime

    monkeypatch.setenv(runtime.THREADS_ENV, "3")
    assert runtime.default_threads() == 3
    monkeypatch.setenv(runtime.THREADS_ENV, "0")
    assert runtime.default_threads() == 1
    monkeypatch.setenv(runtime.THREADS_ENV, "many")
    with pytest.raises(ValueError, match=runtime.THREADS_ENV):
        runtime.default_threads()
    monkeypatch.delenv(runtime.THREADS_ENV)
    assert runtime.default_threads() >= 1


def test_splat_deblur_only_for_laws_wider_than_a_fine_pixel_and_with_a_disk():
    """TableQuality.splat_deblur's rule (render_table.splat_deblurs): a law narrower than a fine
    pixel (σ = 0, a fixed axis) draws point- or line-like features, which the second-order taps
    would ring beside, so such a render keeps the blur; so does one with a point sun (the taps
    ride on the disk's convolution) or the setting off. The render says which in its info."""
    from halo_addon.core.projection import EquirectProjection as Eq
    from halo_addon.core.scene import AxisLaw

    fine = Eq(4320, 2160)  # pixels of 1/12° (π / 2160)
    on = TableQuality("test", 1.0, 1 << 12)
    pixel_deg = 180.0 / 2160

    def scene(*laws, disk_deg=0.53):
        return _scene(25.0, [Population(0.2, o) for o in laws], disk_deg=disk_deg)

    def plate(sigma_deg):
        return Orientation("plate", math.radians(sigma_deg))

    assert render_table.splat_deblurs(scene(plate(1.0), Orientation("random")), on, fine)
    assert render_table.splat_deblurs(scene(plate(1.01 * pixel_deg)), on, fine)
    assert not render_table.splat_deblurs(scene(plate(0.99 * pixel_deg)), on, fine)
    assert not render_table.splat_deblurs(scene(plate(1.0), Orientation("column", 0.0)), on, fine)
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, 0.3), AxisLaw("normal", 0.0, 0.0))
    assert not render_table.splat_deblurs(scene(Orientation("axes", 0.0, axes)), on, fine)
    assert render_table.splat_deblurs(scene(Orientation("axes", 0.0, axes[:2] + (AxisLaw("uniform"),))), on, fine)
    assert not render_table.splat_deblurs(scene(plate(1.0), disk_deg=0.0), on, fine)
    assert not render_table.splat_deblurs(scene(plate(1.0)), replace(on, splat_deblur=False), fine)
    s = scene(plate(1.0))
    assert render_table.render_table(s, Eq(180, 90), [N_ICE], quality=on).info["splat_deblur"] is True
    assert render_table.render_table(scene(plate(0.0)), Eq(180, 90), [N_ICE], quality=on).info["splat_deblur"] is False
