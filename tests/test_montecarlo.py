"""Monte Carlo baseline against closed-form halo geometry, energy book-keeping and an
independent tracer (shared/reference/independent_mc). Ray counts are stated per test; each
statistical tolerance is derived from the expected noise of that count."""

import pathlib
import json
import math

import numpy as np
import pytest

from halo_addon.core.montecarlo import CLASS_NAMES, render_montecarlo, trace_population
from halo_addon.core.optics import minimum_deviation_rad
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.scene import Orientation, Population, Scene, Sun, Optics
from halo_addon.core.scene_json import scene_from_dict

REFERENCE = str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "reference" / "independent_mc")
N_ICE = 1.31
D60_DEG = math.degrees(minimum_deviation_rad(math.radians(60), N_ICE))  # 21.839
D90_DEG = math.degrees(minimum_deviation_rad(math.radians(90), N_ICE))  # 45.733

#: Rays for the random-column scene S1 (fixture shared by four tests), ~3 s.
S1_RAYS = 2_000_000
#: Rays for the plate scene S2, ~3 s.
S2_RAYS = 2_000_000
#: Rays per sun elevation for the sundog check (the 60° path carries ~1 % of plate light).
SUNDOG_RAYS = 300_000
#: Book-keeping is exact: only floating-point summation error.
ENERGY_TOL = 1e-9
#: Significance multiple for statistical checks (4σ: fails by chance once in ~16 000 runs).
N_SIGMA = 4.0
#: Inside a sundog's inner edge only the parhelic circle: its bins' largest over the peak's
#: (0.091 with 3M rays at sun 40°; noise of a 300k-ray bin ±0.005, so up to ~0.10 seen).
PARHELIC_INSIDE_MAX = 0.15
#: Angular slack for geometric edges seen with finite rays: one 0.05° profile bin.
EDGE_BIN_DEG = 0.05
#: Caustic edges are hard limits of the ray geometry: only round-off may cross them.
HARD_EDGE_TOL_DEG = 1e-6
#: The reference stops after 12 interactions past the entry: our 13 (entry included) loses the
#: same 0.50 % of S2's light (measured 0.00497 vs its 0.00498).
REFERENCE_MAX_INTERACTIONS = 13
#: Allowance for what the noise estimate does not cover: the reference keeps its forward beam
#: (a third of S2's light on the sun), whose 0.5° blur leaks ~0.3 % of the light past the 2°
#: exclusion, and S2's forward/map split differs by 0.3 % (0.3352 vs 0.3323, ours checked
#: against the closed-form top → bottom beam below).
TRUNCATION_ALLOWANCE = 0.005
#: Observed/expected noise L1: the L1 sums |noise| over thousands of bins, so it scatters by
#: a few % about its expectation; 1.3 is > 5 such standard deviations.
NOISE_FACTOR = 1.3
#: Sundog inner edge seen through σ = 0.1° tilts and 0.05° bins: the tilt moves the edge by
#: < 0.05° at h ≤ 40° (second order in the tilt), plus one bin.
SUNDOG_EDGE_TOL_DEG = 0.1


def _s1_scene():
    ref = np.load(f"{REFERENCE}/s1_random_columns_profile.npz")
    return scene_from_dict(json.loads(str(ref["scene"]))), ref


@pytest.fixture(scope="module")
def s1_bundle():
    scene, _ = _s1_scene()
    return trace_population(scene.populations[0], scene.sun, N_ICE, S1_RAYS, seed=11, max_interactions=REFERENCE_MAX_INTERACTIONS)


def _profile(deviation_deg, weight, edges_deg):
    """Phase function per deviation bin (1/sr) and per-bin variance of the estimate."""
    e = np.radians(edges_deg)
    omega = 2 * np.pi * (np.cos(e[:-1]) - np.cos(e[1:]))
    p = np.histogram(deviation_deg, edges_deg, weights=weight)[0] / omega
    var = np.histogram(deviation_deg, edges_deg, weights=weight**2)[0] / omega**2
    return p, var, omega


def test_energy_book_keeping_of_maps():
    # 200 000 rays, a two-population mixture with a cap and a filter, on a coarse map
    scene = Scene(
        sun=Sun(math.radians(25), 0.4, math.radians(0.53)),
        populations=(Population(1.0, Orientation("random"), 0.7), Population(0.2, Orientation("plate", math.radians(2)), 0.3)),
        optics=Optics(N_ICE),
        max_internal=2,
        path_filter=("60", "internal"),
    )
    proj = EquirectProjection(90, 45)
    res = render_montecarlo(scene, proj, [1.31, 1.32], n_rays=200_000, seed=3)
    assert res.maps.shape == (2, 45, 90) and res.maps.dtype == np.float32
    assert np.all(np.isfinite(res.maps)) and np.all(res.maps >= 0)
    info = res.info
    for l in range(2):
        integral = float(np.sum(res.maps[l].astype(float) * proj.solid_angles()))
        total = integral + res.forward_fraction[l] + info["lost_fraction"][l] + info["truncated_fraction"][l] + info["filtered_fraction"][l]
        assert total == pytest.approx(1.0, abs=1e-6)  # float32 maps
        assert info["truncated_fraction"][l] > 0 and info["filtered_fraction"][l] > 0
        assert sum(info["class_fractions"][l].values()) + info["lost_fraction"][l] + info["truncated_fraction"][l] == pytest.approx(1.0, abs=ENERGY_TOL)
    assert info["rays_per_s"] > 0 and info["n_rays"] == 200_000


@pytest.mark.parametrize("kind", ["random", "plate", "column", "parry", "lowitz", "axes"])
@pytest.mark.parametrize("sigma_deg", [0.0, 1e-3, 60.0])
def test_every_kind_and_sigma_renders_finite_conserving_maps(kind, sigma_deg):
    # 20 000 rays per case on a 36×18 map; σ = 0 (a delta), σ tiny and σ large must all work
    from halo_addon.core.scene import AxisLaw

    sigma = math.radians(sigma_deg)
    axes = (AxisLaw("uniform"), AxisLaw("normal", 0.0, sigma), AxisLaw("normal", 0.0, sigma)) if kind == "axes" else None
    orientation = Orientation(kind, 0.0 if kind in ("random", "axes") else sigma, axes)
    scene = Scene(Sun(math.radians(30), 2.0, math.radians(0.53)), (Population(1.5, orientation),), Optics(N_ICE))
    proj = EquirectProjection(36, 18)
    res = render_montecarlo(scene, proj, [N_ICE], n_rays=20_000, seed=1)
    assert np.all(np.isfinite(res.maps)) and np.all(res.maps >= 0)
    integral = float(np.sum(res.maps[0].astype(float) * proj.solid_angles()))
    assert integral + res.forward_fraction[0] + res.info["lost_fraction"][0] == pytest.approx(1.0, abs=1e-6)


def test_one_beam_exactly_top_face_to_face_3():
    # known_values.md "one beam, exactly": plate aspect 0.2, light towards (cos 20°, 0, sin 20°)
    # in the crystal frame; top face → face 3 carries 0.068349 and leaves towards elevation
    # 65.886° (the circumzenithal arc). 10⁶ rays, one fixed orientation (equal weights).
    from halo_addon.core.scene import AxisLaw

    fixed = lambda deg: AxisLaw("normal", math.radians(deg), 0.0)  # noqa: E731
    # Rz(0)·Ry(−90°)·Rx(180°) = R_restᵀ, so the crystal frame is the world frame
    pop = Population(0.2, Orientation("axes", 0.0, (fixed(180.0), fixed(-90.0), fixed(0.0))))
    sun = Sun(math.radians(20.0), math.radians(90.0), 0.0)  # towards +X, 20° up: along face 0's normal
    n_rays = 1_000_000
    b = trace_population(pop, sun, N_ICE, n_rays, seed=3)
    elevation = np.degrees(np.arcsin(b.view_dirs[:, 2]))
    azimuth = np.degrees(np.arctan2(b.view_dirs[:, 0], b.view_dirs[:, 1]))
    beam = (b.path_class == CLASS_NAMES.index("90")) & (np.abs(elevation - 65.886) < 0.001)
    assert np.allclose(azimuth[beam], 90.0, atol=1e-6)
    power = b.weight[beam].sum()
    sigma = math.sqrt(0.068349 * (1 - 0.068349) / n_rays)
    assert abs(power - 0.068349) < N_SIGMA * sigma
    assert np.sum(b.weight[b.path_class == CLASS_NAMES.index("90")]) == pytest.approx(power, abs=N_SIGMA * sigma)


def _hexagon_overlap_fraction(vertices_xy, normals_xy, offsets, shift_xy):
    """Area fraction of a convex polygon that stays inside after translating by ``shift_xy``."""
    poly = [np.asarray(v, dtype=float) for v in vertices_xy]
    full = _polygon_area(poly)
    for a, b in zip(normals_xy, offsets):  # keep a·(x + shift) <= b
        limit = b - a @ shift_xy
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            fp, fq = a @ p - limit, a @ q - limit
            if fp <= 0:
                out.append(p)
            if fp * fq < 0:
                out.append(p + (q - p) * fp / (fp - fq))
        poly = out
    return _polygon_area(poly) / full


def _polygon_area(poly):
    x = np.array([p[0] for p in poly])
    y = np.array([p[1] for p in poly])
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_direct_basal_to_basal_beam_matches_polygon_overlap():
    # σ = 0 plates (aspect 0.2), sun 20°: the only direct parallel-face path is top → bottom
    # (side-face rays drop 0.87·tan 15.1° = 0.23 > 0.2 before the opposite face, so they hit a
    # basal face). Its power, averaged over the crystal azimuth ψ with the cross-section
    # weight, is ⟨A_top T² · overlap(ψ)⟩ / ⟨A⟩, the overlap being the share of the top face
    # whose refracted beam lands on the bottom face (hexagon ∩ translated hexagon).
    from halo_addon.core.crystal import HexPrism
    from halo_addon.core.optics import fresnel_reflectance

    h = math.radians(20.0)
    prism = HexPrism(0.2)
    hexagon = [v[:2] for v in prism.face_vertices[6]]
    cos_i = math.sin(h)
    t = 1.0 - float(fresnel_reflectance(cos_i, N_ICE))
    sin_r = math.cos(h) / N_ICE
    drift = prism.aspect * sin_r / math.sqrt(1.0 - sin_r**2)
    num = den = 0.0
    for psi in np.linspace(0.0, np.pi / 3, 240, endpoint=False):  # hexagonal symmetry: one 60° sector
        s = np.array([math.cos(h) * math.cos(psi), math.cos(h) * math.sin(psi), math.sin(h)])
        shift = -drift * np.array([math.cos(psi), math.sin(psi)])
        overlap = _hexagon_overlap_fraction(hexagon, prism.normals[:6, :2], prism.offsets[:6], shift)
        num += prism.face_areas[6] * cos_i * t * overlap * t
        den += float(prism.cross_section(s))
    closed = num / den
    n_rays = 1_000_000
    b = trace_population(Population(0.2, Orientation("plate", 0.0)), Sun(h, 0.3, 0.0), N_ICE, n_rays, seed=12)
    sigma = math.sqrt(closed * (1 - closed) / n_rays) * 1.1  # 1.1: spread of the A(R) weights over ψ
    print(f"direct top→bottom: MC {b.class_fractions['parallel']:.5f}, closed form {closed:.5f} ± {sigma:.5f}")
    assert abs(b.class_fractions["parallel"] - closed) < N_SIGMA * sigma


def test_map_is_the_splat_of_the_traced_rays():
    scene, _ = _s1_scene()
    proj = EquirectProjection(72, 36)
    res = render_montecarlo(scene, proj, [N_ICE], n_rays=50_000, seed=5, max_interactions=REFERENCE_MAX_INTERACTIONS)
    b = trace_population(scene.populations[0], scene.sun, N_ICE, 50_000, seed=5, max_interactions=REFERENCE_MAX_INTERACTIONS)
    assert np.allclose(res.maps[0], proj.splat(b.view_dirs, b.weight, mode="nearest"), rtol=1e-5, atol=1e-7)
    assert res.forward_fraction[0] == pytest.approx(b.forward_fraction, abs=ENERGY_TOL)
    total = b.weight.sum() + b.forward_fraction + b.lost_fraction + b.truncated_fraction + b.filtered_fraction
    assert total == pytest.approx(1.0, abs=ENERGY_TOL)


def test_external_reflection_fraction_random_orientation(s1_bundle):
    # closed form ∫ R(θ) sin 2θ dθ = 0.06274 for any convex crystal in random orientation
    p = s1_bundle.class_fractions["reflection"]
    sigma = math.sqrt(0.06274 * (1 - 0.06274) / S1_RAYS) * 1.2  # 1.2: spread of the A(R) weights (cube-like column)
    assert abs(p - 0.06274) < N_SIGMA * sigma


def test_random_columns_22_and_46_degree_edges(s1_bundle):
    dev = np.degrees(s1_bundle.deviation_rad)
    cls = s1_bundle.path_class
    # no 60° (90°) ray deviates less than the wedge's minimum deviation
    assert dev[cls == CLASS_NAMES.index("60")].min() >= D60_DEG - HARD_EDGE_TOL_DEG
    assert dev[cls == CLASS_NAMES.index("90")].min() >= D90_DEG - HARD_EDGE_TOL_DEG
    # the full profile (every path) switches on at 21.84°: first bin above half the halo peak
    edges = np.arange(20.0, 24.0 + 1e-9, EDGE_BIN_DEG)
    p, _, _ = _profile(dev, s1_bundle.weight, edges)
    onset = edges[np.argmax(p > 0.5 * p.max())]
    assert abs(onset - D60_DEG) <= EDGE_BIN_DEG
    assert p[edges[:-1] < D60_DEG - EDGE_BIN_DEG].max() < 0.2 * p.max()  # little light inside
    # 46° halo: the 90° path's profile peaks within a bin or two of 45.73°
    edges = np.arange(44.0, 50.0 + 1e-9, EDGE_BIN_DEG)
    m = cls == CLASS_NAMES.index("90")
    p90, _, _ = _profile(dev[m], s1_bundle.weight[m], edges)
    assert abs(edges[np.argmax(p90 > 0.5 * p90.max())] - D90_DEG) <= EDGE_BIN_DEG


def test_s1_profile_matches_the_independent_tracer(s1_bundle):
    _, ref = _s1_scene()
    ref_edges = ref["deviation_edges_deg"]
    ref_p = ref["phase_per_sr"].astype(float)
    edges = np.arange(2.0, 180.0 + 1e-9, 1.0)  # coarse: 1° bins, 2° around the sun excluded
    e = np.radians(ref_edges)
    ref_omega = 2 * np.pi * (np.cos(e[:-1]) - np.cos(e[1:]))
    centre = 0.5 * (ref_edges[:-1] + ref_edges[1:])
    ref_power = np.histogram(centre, edges, weights=ref_p * ref_omega)[0]
    p, var, omega = _profile(np.degrees(s1_bundle.deviation_rad), s1_bundle.weight, edges)
    err = np.sum(np.abs(p * omega - ref_power)) / ref_power.sum()
    # expected |noise| per bin: sqrt(2/π)·σ, ours plus the reference's (N = 4·10⁷)
    var_total = var * (1.0 + S1_RAYS / float(ref["n_rays"]))
    expected = np.sum(np.sqrt(2 / np.pi) * np.sqrt(var_total) * omega) / ref_power.sum()
    print(f"relative L1 {err:.4f}, expected noise {expected:.4f}")
    assert err < NOISE_FACTOR * expected + TRUNCATION_ALLOWANCE, (err, expected)


def _sundog_offset_deg(bundle, h_deg, sun_az_rad):
    d = bundle.view_dirs
    elev = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
    az = np.arctan2(d[:, 0], d[:, 1])
    dA = np.degrees(np.angle(np.exp(1j * (az - sun_az_rad))))
    near = np.abs(elev - h_deg) < 0.5
    return np.abs(dA[near]), bundle.weight[near]


@pytest.mark.parametrize("h_deg, bravais_deg", [(0.0, 21.84), (20.0, 24.58), (40.0, 36.32)])
def test_sundog_azimuth_offset_matches_bravais(h_deg, bravais_deg):
    # Bravais: n' = sqrt(n² − sin²h)/cos h, ΔA = 2·asin(n'/2) − 60° (known_values.md)
    n_eff = math.sqrt(N_ICE**2 - math.sin(math.radians(h_deg)) ** 2) / math.cos(math.radians(h_deg))
    closed = math.degrees(2 * math.asin(n_eff / 2)) - 60.0
    assert closed == pytest.approx(bravais_deg, abs=0.005)
    sun = Sun(math.radians(h_deg), 1.0, 0.0)
    pop = Population(0.2, Orientation("plate", math.radians(0.1)))
    # thin plates at a high sun: the sundog rays also reflect off the basal faces on the way
    b = trace_population(pop, sun, N_ICE, SUNDOG_RAYS, seed=int(h_deg) + 1, path_filter=("60", "internal"))
    offset, w = _sundog_offset_deg(b, h_deg, 1.0)
    edges = np.arange(closed - 3.0, closed + 3.0, EDGE_BIN_DEG)
    hist = np.histogram(offset, edges, weights=w)[0]
    inner_edge = edges[np.argmax(hist > 0.5 * hist.max())]
    peak = edges[np.argmax(hist)]
    assert abs(inner_edge - closed) <= SUNDOG_EDGE_TOL_DEG
    assert abs(peak - closed) <= SUNDOG_EDGE_TOL_DEG
    inside = (edges[:-1] > closed - 1.0) & (edges[:-1] < closed - 2 * EDGE_BIN_DEG)
    # Only the faint parhelic circle inside the edge: 0.091 of the peak (3M rays, sun 40°), and
    # the largest of ~15 bins at 300k rays reads up to ~0.10; sundog light there would be ≳ 0.5.
    assert hist[inside].max() < PARHELIC_INSIDE_MAX * hist.max()


@pytest.fixture(scope="module")
def s2_map():
    ref = np.load(f"{REFERENCE}/s2_plates_sun20.npz")
    scene = scene_from_dict(json.loads(str(ref["scene"])))
    proj = EquirectProjection(360, 180)
    b = trace_population(scene.populations[0], scene.sun, N_ICE, S2_RAYS, seed=21, max_interactions=REFERENCE_MAX_INTERACTIONS)
    m = proj.splat(b.view_dirs, b.weight, mode="nearest")
    var = proj.splat(b.view_dirs, b.weight**2, mode="nearest") / proj.solid_angles()
    fine_proj = EquirectProjection(1440, 720)
    fine = fine_proj.splat(b.view_dirs, b.weight, mode="nearest")
    half = np.arange(b.weight.shape[0]) % 2 == 0  # two independent half samples
    halves = [fine_proj.splat(b.view_dirs[h], 2 * b.weight[h], mode="nearest") for h in (half, ~half)]
    return scene, ref, proj, m, var, (fine, halves)


def _bin4(equirect, omega_fine):
    h, w = equirect.shape
    power = (equirect * omega_fine).reshape(h // 4, 4, w // 4, 4).sum(axis=(1, 3))
    omega = omega_fine.reshape(h // 4, 4, w // 4, 4).sum(axis=(1, 3))
    return power / omega


def test_s2_map_matches_the_independent_tracer(s2_map):
    scene, ref, proj, m, var, _ = s2_map
    ref_fine = ref["phase_per_sr"].astype(float)
    ref_map = _bin4(ref_fine, EquirectProjection(1440, 720).solid_angles())
    omega = proj.solid_angles()
    sun = np.array([math.cos(scene.sun.elevation_rad) * math.sin(scene.sun.azimuth_rad), math.cos(scene.sun.elevation_rad) * math.cos(scene.sun.azimuth_rad), math.sin(scene.sun.elevation_rad)])
    away = proj.pixel_directions() @ sun < math.cos(math.radians(2.0))
    err = np.sum(np.abs(m - ref_map)[away] * omega[away]) / np.sum(ref_map[away] * omega[away])
    var_total = var * (1.0 + S2_RAYS / float(ref["n_rays"]))
    expected = np.sum((np.sqrt(2 / np.pi) * np.sqrt(var_total) * omega)[away]) / np.sum(ref_map[away] * omega[away])
    print(f"relative L1 {err:.4f}, expected noise {expected:.4f}")
    assert err < NOISE_FACTOR * expected + TRUNCATION_ALLOWANCE, (err, expected)


def test_s2_coarse_metric_against_the_independent_tracer(s2_map):
    # DESIGN §4 coarse metric (metrics.relative_l1: disk, 0.5° blur, 1° bins, 2° excluded) on
    # 0.25° maps. Its noise is measured with the same operator: two independent half samples
    # differ by L1 ≈ 2 × the full sample's noise (√2 for half the rays, √2 for the difference).
    from halo_addon.core.conventions import sun_direction
    from halo_addon.core.metrics import relative_l1

    scene, ref, _, _, _, (fine, halves) = s2_map
    sun = sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)
    expected = 0.5 * relative_l1(halves[0], halves[1], sun, metric="coarse") * math.sqrt(1.0 + S2_RAYS / float(ref["n_rays"]))
    err = relative_l1(fine, ref["phase_per_sr"].astype(float), sun, metric="coarse")
    print(f"coarse-metric relative L1 {err:.4f} (expected noise {expected:.4f})")
    assert err < NOISE_FACTOR * expected + TRUNCATION_ALLOWANCE


def test_s2_map_mirror_symmetric_about_the_suns_vertical(s2_map):
    # sun at azimuth 90° (+X, the centre column): the mirror y → −y flips columns
    _, _, proj, m, var, _ = s2_map
    mirrored = m[:, ::-1]
    omega = proj.solid_angles()
    diff = np.sum(np.abs(m - mirrored) * omega) / np.sum(m * omega)
    expected = np.sum(np.sqrt(2 / np.pi) * np.sqrt(var + var[:, ::-1]) * omega) / np.sum(m * omega)
    print(f"mirror L1 {diff:.4f}, expected noise {expected:.4f}")
    assert diff < NOISE_FACTOR * expected, (diff, expected)
    # and a broken symmetry is detected: shift the map by one column (0.5° off the vertical)
    shifted = np.roll(m, 1, axis=1)[:, ::-1]
    assert np.sum(np.abs(m - shifted) * omega) / np.sum(m * omega) > NOISE_FACTOR * expected


def test_forward_beam_not_in_the_map_and_seed_reproducible():
    scene = Scene(Sun(math.radians(30), 0.0, 0.0), (Population(0.2, Orientation("plate", 0.0)),), Optics(N_ICE))
    proj = EquirectProjection(36, 18)
    a = render_montecarlo(scene, proj, [N_ICE], n_rays=20_000, seed=9)
    b = render_montecarlo(scene, proj, [N_ICE], n_rays=20_000, seed=9)
    assert np.array_equal(a.maps, b.maps)
    # σ = 0 plates: top → bottom basal is exactly undeviated, a large forward beam
    assert a.forward_fraction[0] > 0.2
    c = render_montecarlo(scene, proj, [N_ICE], n_rays=20_000, seed=10)
    assert not np.array_equal(a.maps, c.maps)


def test_bad_arguments():
    scene, _ = _s1_scene()
    proj = EquirectProjection(8, 4)
    with pytest.raises(ValueError):
        render_montecarlo(scene, proj, [N_ICE], n_rays=0)
    with pytest.raises(ValueError):
        render_montecarlo(scene, proj, [N_ICE], n_rays=10, max_interactions=0)
