"""The `paper` method: the published model against closed forms, vector Snell and a forward
quadrature of the same model; the example reproducing the paper's Figs. 10-12 set-up."""

import importlib.util
import json
import math
import os

import numpy as np
import pytest

from halo_addon.core.crystal import HexPrism
from halo_addon.core.optics import refract
from halo_addon.core.orientation import rotations_from_unit_cube
from halo_addon.core.paper import render_paper
from halo_addon.core.projection import EquirectProjection, PinholeProjection
from halo_addon.core.scene import AxisLaw, Orientation, Population, Scene, Sun
from halo_addon.core.table2d import deviation_range_rad, deviation_rad, entry_limit_rad, minimum_deviation_rad

N_ICE = 1.31
FIXED = AxisLaw("normal", 0.0, 0.0)
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Sums of a few thousand exact piece integrals, and the inverse table's 1e-7 rad error.
EXACT_REL = 1e-6
#: Inverse-table (4097 entries) interpolation error near grazing exit, where the rows hold
#: almost nothing: absolute, as a fraction of the peak row.
TABLE_ABS_OF_PEAK = 1e-7
#: Forward quadrature of the model on a 2.4e-5 rad orientation grid, each cell spread over its
#: deviation interval (midpoint weights: second order in the cell size).
FORWARD_REL = 1e-4
#: The same within 1.5° of D_max, where the deviation is sqrt-like across a cell.
FORWARD_GRAZING_REL = 3e-3
#: Reference quadrature with jumps at the path edges on 9e-6 σ steps, and float32 maps.
QUADRATURE_REL = 1e-5
#: The paper's test of its own figures (issue 3): one pixel of this lens at 22°.
ONE_PIXEL_AT_22_DEG = 0.59
#: Issue 3: both methods peak within this of the minimum deviation.
PEAK_TOL_DEG = 0.6
#: Issue 3: the table method's 0.5° bins below this are dark (reflections put a little light there).
TABLE_DARK_BELOW_DEG = 21.3
TABLE_DARK_FRACTION = 0.01


def scene_with(law_x, sun=None, law_y=FIXED, law_z=FIXED, kind="axes", path_filter=None):
    orientation = Orientation(kind, axes=(law_x, law_y, law_z) if kind == "axes" else None)
    return Scene(sun=sun or Sun(0.0, 0.0, 0.0), populations=(Population(2.0, orientation),), path_filter=path_filter)


def paper_camera(size=200, fov_deg=100.0):
    return PinholeProjection([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], math.radians(fov_deg), size, size)


def row_angles_deg(proj):
    """Angular distance from the image centre of each row's edges along the centre column."""
    b = (0.5 * proj.height - np.arange(proj.height + 1)) * proj.pitch
    return np.degrees(np.arctan(np.abs(b)))


def streak_row_power(m, proj):
    """Power per pixel row of the map (summed over the row)."""
    return (m * proj.solid_angles()).sum(axis=1)


def test_streaks_lie_on_the_suns_vertical_and_are_symmetric():
    proj = paper_camera()
    m = render_paper(scene_with(AxisLaw("uniform")), proj, [N_ICE]).maps[0]
    lit_cols = np.unique(np.nonzero(m)[1])
    assert lit_cols.tolist() == [99, 100]  # the line x = 100.0 is shared by the two columns
    np.testing.assert_allclose(m[:, 99], m[:, 100], rtol=1e-6)
    np.testing.assert_allclose(m, m[::-1], rtol=1e-6, atol=0)  # above and below the sun alike
    assert np.all(np.isfinite(m)) and m.dtype == np.float32


@pytest.mark.parametrize("disk_deg", [0.0, 0.53])
def test_integral_is_the_path_b_fraction_of_the_papers_weights(disk_deg):
    """Uniform ξx: ∫p dΩ = ⟨Σ_valid cos ω⟩ / ⟨Σ_lit cos α⟩ = 1 − sin ω_lim (both sides)."""
    proj = EquirectProjection(360, 180)
    sun = Sun(0.0, 0.0, math.radians(disk_deg))
    res = render_paper(scene_with(AxisLaw("uniform"), sun), proj, [1.30, N_ICE])
    integral = (res.maps * proj.solid_angles()).sum(axis=(1, 2))
    expected = 1.0 - np.sin(entry_limit_rad(np.array([1.30, N_ICE])))
    np.testing.assert_allclose(integral, expected, rtol=EXACT_REL)
    np.testing.assert_allclose(res.info["path_b_fraction"], expected, rtol=EXACT_REL)
    np.testing.assert_array_equal(res.forward_fraction, [0.0, 0.0])


def test_pixel_values_are_eq2_integrated_over_each_pixel():
    """Row powers equal the closed-form cumulative of eq. (2)'s weight cos ω (table2d.cumulative_fraction)."""
    from halo_addon.core.table2d import cumulative_fraction

    proj = paper_camera()
    m = render_paper(scene_with(AxisLaw("uniform")), proj, [N_ICE]).maps[0]
    rows = streak_row_power(m, proj)[:100]  # above the sun, row 0 at the top
    ang = row_angles_deg(proj)
    outer, inner = ang[:100], ang[1:101]
    half_fraction = 0.5 * (1.0 - math.sin(entry_limit_rad(N_ICE)))
    expected = half_fraction * (cumulative_fraction(np.radians(outer), N_ICE, weight="cos") - cumulative_fraction(np.radians(inner), N_ICE, weight="cos"))
    np.testing.assert_allclose(rows, expected, rtol=EXACT_REL, atol=TABLE_ABS_OF_PEAK * expected.max())


def test_point_values_follow_eq2_away_from_the_caustic():
    """Mean line density over a fine row ≈ I_sun cos ω I(ω) P summed over both branches."""
    from halo_addon.core.table2d import concentration, incidence_from_deviation_rad

    # Image-plane pitch 0.001 (rows of 0.03°-0.06° at 25°-40°), 2001 rows reach ±45°.
    proj = PinholeProjection([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 2.0 * math.atan(0.0205), 41, 2001)
    m = render_paper(scene_with(AxisLaw("uniform")), proj, [N_ICE]).maps[0]
    rows = streak_row_power(m, proj)
    ang = row_angles_deg(proj)
    k = np.arange(proj.height)
    sel = (ang[k + 1] > 25.0) & (ang[k] < 40.0) & (k < proj.height // 2)
    density = rows[sel] / np.radians(ang[k[sel]] - ang[k[sel] + 1])
    centre = np.radians(0.5 * (ang[k[sel]] + ang[k[sel] + 1]))
    lo, hi = incidence_from_deviation_rad(centre, N_ICE)
    # I_sun = π/6 (1 / mean sun-facing width), P summed over six faces = 6/(2π).
    eq2 = (math.pi / 6.0) * (3.0 / math.pi) * (np.cos(lo) * concentration(lo, N_ICE) + np.cos(hi) * concentration(hi, N_ICE))
    np.testing.assert_allclose(density, eq2, rtol=1e-4)  # midpoint error of 0.05° rows


def trace_path_b(rotation, light_travel, n):
    """Vector Snell through every prism face k → k ± 2 of a rotated crystal (no aperture, no Fresnel)."""
    normals = HexPrism(2.0).normals[:6] @ rotation.T
    lit = normals @ light_travel < 0.0
    width = float(np.sum(-(normals @ light_travel)[lit]))
    paths = []
    for k in np.nonzero(lit)[0]:
        inside, _ = refract(light_travel, normals[k], n)
        for kk in ((k + 2) % 6, (k - 2) % 6):
            if inside @ normals[kk] <= 0.0:
                continue
            out, tir = refract(inside, normals[kk], 1.0 / n)
            if not tir:
                paths.append((-out, -float(normals[k] @ light_travel) / width))
    return paths


@pytest.mark.parametrize("xi_deg", [11.46, -25.0, 3.0])
def test_delta_orientation_lands_where_vector_snell_sends_it(xi_deg):
    """σ = 0: each path-b exit of the orientation module's rotation lands in its pixel with
    power cos α / (sun-facing width)."""
    law = AxisLaw("normal", math.radians(xi_deg), 0.0)
    scene = scene_with(law)
    rotation = rotations_from_unit_cube(scene.populations[0].orientation, np.full((1, 3), 0.5))[0]
    paths = trace_path_b(rotation, np.array([0.0, -1.0, 0.0]), N_ICE)
    assert paths, "the test orientation must have a path-b exit"
    proj = paper_camera(size=400)
    m = render_paper(scene, proj, [N_ICE]).maps[0]
    power = m * proj.solid_angles()
    expected = np.zeros_like(power)
    for d, p in paths:
        assert abs(d[0]) < 1e-12  # in the plane perpendicular to the c-axis
        x, y, valid = proj.to_pixel(d[None, :])
        assert valid[0]
        r = int(y[0])
        expected[r, proj.width // 2 - 1 : proj.width // 2 + 1] += 0.5 * p
    np.testing.assert_allclose(power, expected, atol=1e-9)


def spread_cumulative(lo, hi, weight, edges):
    """Cumulative weight below each edge when each cell's weight is spread evenly over [lo, hi]."""
    width = hi - lo
    point = width <= 0.0
    slope = weight[~point] / width[~point]
    x = np.concatenate([lo[~point], hi[~point]])
    ds = np.concatenate([slope, -slope])
    order = np.argsort(x)
    x, ds = x[order], ds[order]
    density = np.cumsum(ds)  # on [x_i, x_{i+1}]
    cum = np.concatenate([[0.0], np.cumsum(density[:-1] * np.diff(x))])
    spread = np.interp(edges, x, cum, left=0.0, right=cum[-1])
    points = np.array([weight[point][lo[point] < e].sum() for e in edges])
    return spread + points


def test_normal_law_matches_a_forward_quadrature_of_the_same_model():
    """Inverse per-pixel rendering = forward model: orientations ξ on a fine grid, every face's
    path-b deviation spread over pixel rows with weight cos α · N(ξ) dξ / ⟨width⟩."""
    mu, sigma = 0.1, 0.3
    proj = paper_camera()
    m = render_paper(scene_with(AxisLaw("normal", mu, sigma)), proj, [N_ICE]).maps[0]
    rows = streak_row_power(m, proj)
    xi = np.linspace(mu - 8 * sigma, mu + 8 * sigma, 200001)
    dxi = xi[1] - xi[0]
    mid = 0.5 * (xi[1:] + xi[:-1])
    pdf = np.exp(-0.5 * ((mid - mu) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi)) * dxi
    faces = np.arange(6)[:, None] * math.pi / 3
    alpha = np.angle(np.exp(1j * (0.5 * math.pi + faces + xi[None, :])))  # at the grid points
    alpha_mid = np.angle(np.exp(1j * (0.5 * math.pi + faces + mid[None, :])))
    width = (np.maximum(np.cos(alpha_mid), 0.0).sum(axis=0) * pdf).sum()
    ang = row_angles_deg(proj)
    w_lim = entry_limit_rad(N_ICE)
    expected = np.zeros(proj.height)
    for sign, rows_slice in ((1.0, slice(0, 100)), (-1.0, slice(100, 200))):
        w = sign * alpha
        valid = (w >= w_lim) & (w <= 0.5 * math.pi)
        ok = valid[:, 1:] & valid[:, :-1]
        d = np.degrees(deviation_rad(np.where(valid, w, 0.5), N_ICE))
        d_a, d_b = d[:, :-1][ok], d[:, 1:][ok]
        weight = (np.cos(sign * alpha_mid) * pdf[None, :])[ok] / width
        edges = np.sort(ang[rows_slice.start : rows_slice.stop + 1])
        power = np.diff(spread_cumulative(np.minimum(d_a, d_b), np.maximum(d_a, d_b), weight, edges))
        expected[rows_slice] = power[::-1] if sign > 0 else power  # rows above run outwards-in
    significant = expected > 1e-3 * expected.max()
    # Within 1.5° of D_max, D(ξ) is sqrt-like across a cell (grazing exit) and the even
    # spread of the reference is off by ~1e-3 (these rows hold < 0.3% of the peak).
    d_max = math.degrees(deviation_range_rad(N_ICE)[1])
    grazing = np.maximum(ang[:-1], ang[1:]) >= d_max - 1.5
    np.testing.assert_allclose(rows[significant & ~grazing], expected[significant & ~grazing], rtol=FORWARD_REL)
    np.testing.assert_allclose(rows[significant & grazing], expected[significant & grazing], rtol=FORWARD_GRAZING_REL)
    assert rows[~significant].sum() < 1e-3 * rows.sum()


@pytest.mark.parametrize("sigma", [0.002, 0.05, 0.3, 2.0])
def test_path_b_fraction_of_normal_laws_matches_direct_quadrature(sigma):
    """⟨Σ_valid cos ω⟩ / ⟨Σ_lit cos α⟩ over N(μ, σ) on a fine grid, against the map's integral.

    σ = 2 rad is beyond the hexagon's period (π/3): the law acts as uniform, 1 − sin ω_lim.
    """
    mu = 0.1
    if sigma > 1.0:
        expected = 1.0 - math.sin(entry_limit_rad(N_ICE))
    else:
        z = np.linspace(-9.0, 9.0, 2_000_001)  # the valid-path edges are jumps: fine steps
        pdf = np.exp(-0.5 * z * z)
        num = den = 0.0
        for k in range(6):
            alpha = np.angle(np.exp(1j * (0.5 * math.pi + k * math.pi / 3 + mu + sigma * z)))
            cos_a = np.cos(alpha)
            valid = (np.abs(alpha) >= entry_limit_rad(N_ICE)) & (np.abs(alpha) <= 0.5 * math.pi)
            num += np.sum(np.where(valid, cos_a, 0.0) * pdf)
            den += np.sum(np.maximum(cos_a, 0.0) * pdf)
        expected = num / den
    proj = EquirectProjection(180, 90)
    res = render_paper(scene_with(AxisLaw("normal", mu, sigma)), proj, [N_ICE])
    assert res.info["path_b_fraction"][0] == pytest.approx(expected, rel=QUADRATURE_REL)
    assert float((res.maps[0] * proj.solid_angles()).sum()) == pytest.approx(expected, rel=QUADRATURE_REL)


def test_solar_disk_moves_the_inner_edge_in_by_its_radius():
    """Fine camera across the inner edge: point sun dark inside D_min, disk dark inside D_min − 0.265°."""
    d_min = math.degrees(minimum_deviation_rad(N_ICE))
    look = np.array([0.0, math.cos(math.radians(22.0)), math.sin(math.radians(22.0))])
    proj = PinholeProjection(look, [0.0, 0.0, 1.0], math.radians(4.0), 8, 400)  # 0.01° rows
    centres = np.degrees(np.arccos(np.clip(proj.pixel_directions()[:, 4, 1] / np.linalg.norm(proj.pixel_directions()[:, 4, 1:], axis=-1), -1, 1)))
    half_row = 0.5 * math.degrees(proj.pitch)
    for disk_deg, edge in ((0.0, d_min), (0.53, d_min - 0.265)):
        m = render_paper(scene_with(AxisLaw("uniform"), Sun(0.0, 0.0, math.radians(disk_deg))), proj, [N_ICE]).maps[0]
        lit = m.sum(axis=1) > 0.0
        inner = centres[lit].min()
        assert edge - half_row - 0.005 <= inner <= edge + half_row + 0.005  # Gauss nodes reach 0.97 ρ


def test_elevated_sun_in_the_plane_gives_the_same_view():
    """Uniform spin about a horizontal c-axis along X: the pattern turns with a sun at any elevation in the Y–Z plane."""
    proj0 = paper_camera()
    m0 = render_paper(scene_with(AxisLaw("uniform"), Sun(0.0, 0.0, math.radians(0.53))), proj0, [N_ICE]).maps[0]
    h = math.radians(20.0)
    sun = Sun(h, 0.0, math.radians(0.53))
    proj = PinholeProjection([0.0, math.cos(h), math.sin(h)], [0.0, -math.sin(h), math.cos(h)], math.radians(100.0), 200, 200)
    m = render_paper(scene_with(AxisLaw("uniform"), sun), proj, [N_ICE]).maps[0]
    np.testing.assert_allclose(m, m0, rtol=1e-5, atol=1e-6 * m0.max())


@pytest.mark.parametrize(
    "scene, match",
    [
        (scene_with(None, kind="random"), "orientation 'random'"),
        (scene_with(AxisLaw("uniform"), law_y=AxisLaw("uniform")), r"axes\.y must be fixed"),
        (scene_with(AxisLaw("uniform"), law_z=AxisLaw("normal", 0.0, 0.1)), r"axes\.z must be fixed"),
        (scene_with(AxisLaw("uniform"), law_z=AxisLaw("normal", math.radians(30.0), 0.0)), "out of the plane perpendicular"),
        (scene_with(AxisLaw("uniform"), sun=Sun(0.0, math.radians(10.0))), "out of the plane perpendicular"),
        (scene_with(AxisLaw("uniform"), path_filter=("90",)), "path b"),
    ],
)
def test_refuses_scenes_outside_the_papers_case(scene, match):
    with pytest.raises(ValueError, match=match):
        render_paper(scene, paper_camera(20), [N_ICE])


def test_refuses_bad_refractive_index():
    with pytest.raises(ValueError, match="n_values"):
        render_paper(scene_with(AxisLaw("uniform")), paper_camera(20), [0.9])


# --- the example: the paper's Figs. 10-12 set-up ----------------------------------------------


@pytest.fixture(scope="module")
def example_output(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper_figures")
    spec = importlib.util.spec_from_file_location("paper_figures", os.path.join(ROOT, "examples", "paper_figures.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--out", str(out)]) == 0
    with open(out / "profiles.json") as fh:
        summary = json.load(fh)
    return out, summary, np.load(out / "profiles.npz")


CASES = ("uniform", "normal_sigma1.0", "normal_sigma0.5")


@pytest.mark.parametrize("case", CASES)
def test_example_paper_method_has_nothing_inside_the_halo(example_output, case):
    out, summary, arrays = example_output
    d_min = math.degrees(minimum_deviation_rad(N_ICE))
    assert os.path.getsize(out / f"{case}_paper.png") > 0 and os.path.getsize(out / f"{case}_profile.png") > 0
    for side in ("above", "below"):
        edges = arrays[f"{case}/paper/{side}/row_edges_deg"]
        density = arrays[f"{case}/paper/{side}/row_power_per_deg"]
        centres = edges.mean(axis=1)
        assert centres[density > 0.0].min() >= d_min - ONE_PIXEL_AT_22_DEG
        assert abs(summary["cases"][case]["paper"][side]["peak_deg"] - d_min) <= PEAK_TOL_DEG


def _table_available():
    return importlib.util.find_spec("halo_addon.core.render_table") is not None


@pytest.mark.parametrize("case", CASES)
def test_example_table_method_is_dark_inside_the_halo(example_output, case):
    if not _table_available():
        pytest.skip("render_table (the lead's table method) does not exist yet")
    out, summary, arrays = example_output
    d_min = math.degrees(minimum_deviation_rad(N_ICE))
    assert "table" in summary["cases"][case]
    for side in ("above", "below"):
        bins = arrays[f"{case}/table/{side}/bin_edges_deg"]
        binned = arrays[f"{case}/table/{side}/bin_power_per_deg"]
        dark = bins[1:] <= TABLE_DARK_BELOW_DEG
        assert binned[dark].max() <= TABLE_DARK_FRACTION * binned.max()
        assert abs(summary["cases"][case]["table"][side]["peak_deg"] - d_min) <= PEAK_TOL_DEG
