"""Sphere operators (maps.py) and the benchmark metric (metrics.py) on maps with known answers."""

import numpy as np
import pytest

from halo_addon.core.conventions import equirect_direction, equirect_pixel_directions, equirect_row_solid_angle, sun_direction
from halo_addon.core.maps import bin_equirect, convolve_solar_disk, gaussian_blur_sphere

#: Float64 rounding over ~10⁶ summed terms, FFTs and the balancing's 1e-14 stop.
ROUNDING_REL = 1e-12
#: The brief's conservation requirement for the disk (the operator meets it to rounding).
CONSERVATION_REL = 1e-6


def omega(H, W):
    return equirect_row_solid_angle(W, H)[:, None] * np.ones((1, W))


def integral(p):
    H, W = p.shape[:2]
    om = omega(H, W)
    return (p * (om[..., None] if p.ndim == 3 else om)).sum(axis=(0, 1))


def angle_to(d_map, d):
    return np.arccos(np.clip(d_map @ d, -1.0, 1.0))


def delta_map(H, W, row, col):
    """Unit total weight in one pixel: p = 1/Ω there."""
    p = np.zeros((H, W))
    p[row, col] = 1.0 / equirect_row_solid_angle(W, H)[row]
    return p


# --- disk convolution ---------------------------------------------------------------------

#: The disk kernel's rows are computed for the north and mirrored to the south: a map flipped
#: north–south convolves to the flipped result up to the latitude quadrature's asymmetry in
#: rounding, measured at 1e-9 relative on 360 × 720 and 2160 × 4320 maps of values ≤ 1.
FLIP_ABS = 1e-8


@pytest.mark.parametrize(
    "H, W, diameter_deg", [(720, 1440, 0.53), (720, 1440, 3.0), (90, 180, 0.53), (90, 180, 40.0), (37, 61, 5.0), (37, 61, 90.0)]
)
def test_disk_conserves_the_integral_and_keeps_constants(H, W, diameter_deg):
    p = np.random.default_rng(H).random((H, W, 2))
    q = convolve_solar_disk(p, np.radians(diameter_deg))
    assert q.shape == p.shape
    np.testing.assert_allclose(integral(q), integral(p), rtol=CONSERVATION_REL)
    np.testing.assert_allclose(convolve_solar_disk(np.full((H, W), 3.0), np.radians(diameter_deg)), 3.0, rtol=ROUNDING_REL)


def test_zero_diameter_is_identity():
    p = np.random.default_rng(1).random((18, 36))
    np.testing.assert_array_equal(convolve_solar_disk(p, 0.0), p)
    np.testing.assert_array_equal(gaussian_blur_sphere(p, 0.0), p)


@pytest.mark.parametrize("row", [10, 90, 179])  # near the pole, mid-latitude, equator
def test_delta_becomes_a_disk_of_the_right_radius(row):
    """Diameter 10° on 0.5° pixels: flat 1/Ω_disk inside ρ, nothing beyond ρ + the pixels."""
    H, W = 360, 720
    rho = np.radians(5.0)
    q = convolve_solar_disk(delta_map(H, W, row, 100), 2 * rho)
    dirs = equirect_pixel_directions(W, H)
    gamma = angle_to(dirs, dirs[row, 100])
    omega_disk = 2 * np.pi * (1 - np.cos(rho))
    pixel_diag = np.radians(0.5) * np.sqrt(2)
    inside = gamma < rho - 1.5 * pixel_diag
    outside = gamma > rho + 1.5 * pixel_diag
    np.testing.assert_allclose(q[inside] * omega_disk, 1.0, rtol=1e-2)  # 2-node latitude quadrature
    assert np.abs(q[outside]).max() < 1e-12
    # Energy within ρ ± half a pixel: the disk's edge sits at ρ.
    om = omega(H, W)
    assert (q * om)[gamma < rho + pixel_diag / 2].sum() > 0.97
    assert (q * om)[gamma < rho - pixel_diag / 2].sum() < (1 - np.cos(rho - pixel_diag / 4)) / (1 - np.cos(rho))


def test_disk_matches_brute_force_quadrature():
    """Pixel mean of (1/Ω_disk)∫_cap p, by dense sampling, on a coarse map with a large disk."""
    H, W = 18, 36
    rho = np.radians(25.0)
    p = np.random.default_rng(3).random((H, W))
    q = convolve_solar_disk(p, 2 * rho)
    up = 12  # sample p on a 12× finer grid (p is piecewise constant per pixel)
    fine_dirs = equirect_pixel_directions(W * up, H * up).reshape(-1, 3)
    fine_p = np.repeat(np.repeat(p, up, axis=0), up, axis=1).ravel()
    fine_om = np.repeat(equirect_row_solid_angle(W * up, H * up), W * up)
    for r, c in [(0, 5), (4, 20), (9, 0), (13, 33)]:
        k = 6
        sub_u = (c + (np.arange(k) + 0.5) / k) / W
        sub_v = (r + (np.arange(k) + 0.5) / k) / H
        xs = equirect_direction(sub_u[None, :], sub_v[:, None]).reshape(-1, 3)
        wts = np.sin(sub_v * np.pi)[:, None] * np.ones((1, k))
        vals = []
        for x in xs:
            inside = fine_dirs @ x > np.cos(rho)
            vals.append((fine_p * fine_om)[inside].sum() / fine_om[inside].sum())
        ref = np.average(vals, weights=wts.ravel())
        assert q[r, c] == pytest.approx(ref, rel=5e-3)  # sampling of the cap edge at 1/12 pixel


def test_disk_is_self_adjoint_and_commutes_with_longitude_rotation():
    H, W = 60, 120
    rng = np.random.default_rng(4)
    a, b = rng.random((H, W)), rng.random((H, W))
    om = omega(H, W)
    d = np.radians(7.0)
    lhs = (a * convolve_solar_disk(b, d) * om).sum()
    rhs = (convolve_solar_disk(a, d) * b * om).sum()
    assert lhs == pytest.approx(rhs, rel=ROUNDING_REL)
    np.testing.assert_allclose(convolve_solar_disk(np.roll(a, 17, axis=1), d), np.roll(convolve_solar_disk(a, d), 17, axis=1), atol=1e-12)


@pytest.mark.parametrize("H, W", [(60, 120), (37, 61)])
def test_disk_and_gaussian_commute_with_the_north_south_flip(H, W):
    """The kernels keep only their northern rows (the southern ones are mirror images about the
    equator; an odd H keeps all): flipping the map flips the result, to the quadrature's
    rounding (Gauss nodes placed symmetrically; 1e-9 of the map's scale)."""
    a = np.random.default_rng(5).random((H, W))
    for op, angle in ((convolve_solar_disk, np.radians(9.0)), (gaussian_blur_sphere, np.radians(4.0))):
        np.testing.assert_allclose(op(a[::-1], angle), op(a, angle)[::-1], atol=FLIP_ABS)


def test_bad_angles_raise():
    with pytest.raises(ValueError, match="disk_diameter_rad"):
        convolve_solar_disk(np.zeros((4, 8)), -0.1)
    with pytest.raises(ValueError, match="sigma_rad"):
        gaussian_blur_sphere(np.zeros((4, 8)), np.nan)


# --- Gaussian blur ------------------------------------------------------------------------


@pytest.mark.parametrize("row", [90, 30, 2])
def test_gaussian_has_the_right_variance_and_conserves(row):
    """⟨γ²⟩ of a blurred delta = 2σ² (2-D Gaussian) + the pixels' own a²/6, σ = 3° on 1° pixels."""
    H, W = 180, 360
    sigma = np.radians(3.0)
    q = gaussian_blur_sphere(delta_map(H, W, row, 40), sigma)
    om = omega(H, W)
    assert (q * om).sum() == pytest.approx(1.0, rel=ROUNDING_REL)
    dirs = equirect_pixel_directions(W, H)
    gamma = angle_to(dirs, dirs[row, 40])
    a = np.radians(1.0)
    expected = 2 * sigma**2 + a**2 / 6
    assert (gamma**2 * q * om).sum() == pytest.approx(expected, rel=0.03)  # vMF vs Gaussian, near-pole pixel shape
    np.testing.assert_allclose(gaussian_blur_sphere(np.full((H, W, 3), 0.5), sigma), 0.5, rtol=ROUNDING_REL)


def test_gaussian_conserves_on_the_benchmark_grid():
    p = np.random.default_rng(5).random((720, 1440))
    assert integral(gaussian_blur_sphere(p, np.radians(0.5))) == pytest.approx(integral(p), rel=CONSERVATION_REL)


# --- binning ------------------------------------------------------------------------------


def test_binning_is_the_solid_angle_weighted_mean():
    H, W = 12, 24
    p = np.random.default_rng(6).random((H, W, 3))
    b = bin_equirect(p, 4)
    assert b.shape == (3, 6, 3)
    np.testing.assert_allclose(integral(b), integral(p), rtol=ROUNDING_REL)
    om = omega(H, W)
    block = p[4:8, 8:12, 1]
    assert b[1, 2, 1] == pytest.approx((block * om[4:8, 8:12]).sum() / om[4:8, 8:12].sum(), rel=ROUNDING_REL)
    with pytest.raises(ValueError, match="multiple"):
        bin_equirect(p, 5)
    with pytest.raises(ValueError, match="factor"):
        bin_equirect(p, 0)


# --- metrics ------------------------------------------------------------------------------

from halo_addon.core.metrics import max_relative_profile_error, radial_profile, relative_l1  # noqa: E402

SUN = sun_direction(np.radians(25.0), np.radians(30.0))


def smooth_positive_map(H, W, seed=0):
    """A positive map with structure: 1 + a ring of 22° around SUN + noise."""
    dirs = equirect_pixel_directions(W, H)
    gamma = angle_to(dirs, SUN)
    rng = np.random.default_rng(seed)
    return 1.0 + 5.0 * np.exp(-(((gamma - np.radians(22)) / np.radians(0.7)) ** 2)) + 0.1 * rng.random((H, W))


@pytest.mark.parametrize("metric", ["standard", "coarse"])
def test_identical_and_scaled_maps_give_closed_form_errors(metric):
    H, W = (720, 1440) if metric == "standard" else (360, 720)
    ref = smooth_positive_map(H, W)
    assert relative_l1(ref, ref, SUN, metric=metric) == 0.0
    # Scaling commutes with the (linear) smoothing: |1.01 r − r| / r = 0.01 exactly.
    assert relative_l1(1.01 * ref, ref, SUN, metric=metric) == pytest.approx(0.01, rel=1e-9)
    c = np.full((H, W, 3), 0.2)
    assert relative_l1(c, c, SUN, metric=metric) == 0.0


def test_positive_difference_far_from_the_sun_costs_its_integral():
    """m = r + δ with δ ≥ 0 away from the sun: E = ∫δ / ∫r (smoothing conserves integrals)."""
    H, W = 360, 720
    ref = np.ones((H, W))
    m = ref.copy()
    m[300:320, 100:140] += 2.0  # far below the horizon, > 60° from the sun
    om = omega(H, W)
    kept = (angle_to(equirect_pixel_directions(180 * 2, 180), SUN) >= np.radians(2)).astype(float)
    denom = (equirect_row_solid_angle(360, 180)[:, None] * kept).sum()  # ∫ r over the kept 1° bins
    expected = (2.0 * om[300:320, 100:140]).sum() / denom
    assert relative_l1(m, ref, SUN, metric="coarse") == pytest.approx(expected, rel=1e-9)


def test_differences_inside_the_exclusion_are_ignored():
    H, W = 720, 1440
    ref = smooth_positive_map(H, W, seed=1)
    dirs = equirect_pixel_directions(W, H)
    near = angle_to(dirs, SUN) < np.radians(1.5)  # + disk radius 0.265° stays inside 2°
    m = ref + 10.0 * near
    assert relative_l1(m, ref, SUN) == pytest.approx(0.0, abs=1e-15)
    assert relative_l1(m, ref, SUN, exclude_rad=0.0) > 1e-3


def test_standard_metric_refuses_other_sizes_and_bins_multiples():
    small = np.ones((360, 720))
    with pytest.raises(ValueError, match="1440x720"):
        relative_l1(small, small, SUN)
    with pytest.raises(ValueError, match="W = 2H"):
        relative_l1(np.ones((100, 100)), np.ones((100, 100)), SUN)
    with pytest.raises(ValueError, match="same shape"):
        relative_l1(np.ones((180, 360)), np.ones((360, 720)), SUN, metric="coarse")
    with pytest.raises(ValueError, match="NaN"):
        relative_l1(np.full((180, 360), np.nan), np.ones((180, 360)), SUN, metric="coarse")
    big = np.ones((1440, 2880))
    assert relative_l1(1.02 * big, big, SUN) == pytest.approx(0.02, rel=1e-9)


def test_radial_profile_of_a_cap_and_of_cos_gamma():
    H, W = 360, 720
    dirs = equirect_pixel_directions(W, H)
    gamma = angle_to(dirs, SUN)
    cap = (gamma < np.radians(22.0)).astype(float)
    edges = np.radians(np.arange(0.0, 40.01, 2.0))
    prof = radial_profile(cap, SUN, edges)
    np.testing.assert_allclose(prof[(edges[1:] < np.radians(21))], 1.0, atol=1e-12)
    np.testing.assert_allclose(prof[(edges[:-1] > np.radians(23))], 0.0, atol=1e-12)
    # Integral over the rings recovers the cap's solid angle 2π(1 − cos 22°) to a pixel ring.
    ring_omega = 2 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    assert (prof * ring_omega).sum() == pytest.approx(2 * np.pi * (1 - np.cos(np.radians(22))), rel=2e-3)
    # A smooth map: ring mean of cos γ is (sin²γ1 − sin²γ0) / (2 (cos γ0 − cos γ1)).
    prof = radial_profile(np.cos(gamma), SUN, edges, supersample=6)
    g0, g1 = edges[:-1], edges[1:]
    exact = (np.sin(g1) ** 2 - np.sin(g0) ** 2) / (2 * (np.cos(g0) - np.cos(g1)))
    np.testing.assert_allclose(prof, exact, atol=1e-4)  # pixel-constant map of a smooth field, 0.5° pixels


def test_radial_profile_channels_and_errors():
    H, W = 90, 180
    p = np.random.default_rng(8).random((H, W, 3))
    edges = np.radians([0, 10, 30, 60])
    prof = radial_profile(p, SUN, edges)
    assert prof.shape == (3, 3)
    np.testing.assert_allclose(prof[:, 1], radial_profile(p[..., 1], SUN, edges), rtol=1e-12)
    ref = np.array([1.0, 2.0, 0.001, 4.0])
    assert max_relative_profile_error(ref * [1, 1.1, 5, 0.97], ref) == pytest.approx(0.1)
    assert max_relative_profile_error(ref * [1, 1.1, 5, 0.97], ref, min_fraction_of_peak=0.0001) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="bin_edges_rad"):
        radial_profile(p, SUN, [0.2, 0.1])


# --- PNG preview --------------------------------------------------------------------------

import struct  # noqa: E402
import zlib  # noqa: E402

from halo_addon.core.png import PNG_SIGNATURE, auto_exposure, tonemap_preview, write_png, write_preview_png  # noqa: E402


def read_png_rgb(path):
    """Minimal independent PNG reader: chunks, CRCs, IHDR, zlib IDAT, filter-0 rows."""
    data = open(path, "rb").read()
    assert data[:8] == PNG_SIGNATURE
    pos, chunks = 8, []
    while pos < len(data):
        (n,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + n]
        (crc,) = struct.unpack(">I", data[pos + 8 + n : pos + 12 + n])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF
        chunks.append((kind, body))
        pos += 12 + n
    assert [k for k, _ in chunks][0] == b"IHDR" and chunks[-1][0] == b"IEND"
    w, h, depth, ctype, comp, filt, interlace = struct.unpack(">IIBBBBB", chunks[0][1])
    assert (depth, ctype, comp, filt, interlace) == (8, 2, 0, 0, 0)
    raw = zlib.decompress(b"".join(b for k, b in chunks if k == b"IDAT"))
    rows = np.frombuffer(raw, dtype=np.uint8).reshape(h, 1 + 3 * w)
    assert (rows[:, 0] == 0).all()
    return rows[:, 1:].reshape(h, w, 3)


def test_png_round_trip_pixels(tmp_path):
    img = np.random.default_rng(9).integers(0, 256, size=(7, 13, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", img)
    np.testing.assert_array_equal(read_png_rgb(tmp_path / "a.png"), img)
    with pytest.raises(ValueError, match="uint8"):
        write_png(tmp_path / "b.png", img.astype(float))
    assert not (tmp_path / "b.png").exists()


def test_tonemap_known_values_and_no_nan():
    # Exposure 1, grey 1: Reinhard 1/(1+1) = 0.5 → sRGB 0.7354 → 188; 0 → 0.
    rgb = np.array([[[1.0, 1.0, 1.0], [0.0, 0.0, 0.0], [np.nan, 1.0, 1.0], [np.inf, -np.inf, -3.0]]])
    out = tonemap_preview(rgb, exposure=1.0)
    assert out.dtype == np.uint8 and out.shape == (1, 4, 3)
    np.testing.assert_array_equal(out[0, 0], [188, 188, 188])
    np.testing.assert_array_equal(out[0, 1], [0, 0, 0])
    assert out[0, 2, 0] == 0 and out[0, 3].max() == 0  # non-finite and negative → black
    # Very bright stays below or at white and keeps its hue ordering.
    hot = tonemap_preview(np.array([[[1e6, 5e5, 1e5]]]), exposure=1.0)[0, 0]
    assert hot[0] >= hot[1] >= hot[2]


def test_auto_exposure_puts_the_percentile_at_two():
    rgb = np.zeros((100, 100, 3))
    rgb[:50] = np.linspace(1.0, 100.0, 50 * 100).reshape(50, 100, 1)  # half the image non-zero
    e = auto_exposure(rgb)
    assert e == pytest.approx(2.0 / np.percentile(np.linspace(1.0, 100.0, 5000), 99.0))
    assert auto_exposure(np.zeros((4, 4, 3))) == 1.0
    out = tonemap_preview(rgb)
    assert np.isfinite(out).all() and out[50:].max() == 0 and out[:50].min() > 0


def test_preview_png_of_a_halo_map(tmp_path):
    H, W = 90, 180
    m = np.repeat(smooth_positive_map(H, W)[..., None], 3, axis=2)
    m[0, 0] = np.nan
    write_preview_png(tmp_path / "p.png", m)
    img = read_png_rgb(tmp_path / "p.png")
    assert img.shape == (H, W, 3) and img[0, 0].max() == 0 and img.max() > 200


@pytest.mark.parametrize("band", [(40, 120), (170, 180), (0, 3)])
def test_disk_convolution_of_a_band_of_rows_equals_the_whole_sphere_computation(band):
    """Rows without light are skipped (and outputs beyond the disk's reach left 0): the same
    map as convolving every row, here forced by a 1e-300 speck at both poles."""
    rng = np.random.default_rng(5)
    p = np.zeros((180, 360, 2))
    p[band[0]:band[1]] = rng.random((band[1] - band[0], 360, 2))
    banded = convolve_solar_disk(p, np.radians(2.0))
    whole = p.copy()
    whole[0] += 1e-300
    whole[-1] += 1e-300
    np.testing.assert_allclose(banded, convolve_solar_disk(whole, np.radians(2.0)), rtol=0, atol=1e-12)
    assert not np.any(convolve_solar_disk(np.zeros((90, 180)), 0.01))


@pytest.mark.parametrize("H, W, k, diameter_deg, band", [
    (90, 180, 3, 2.0, (20, 70)),  # a band of rows: whole blocks around it, the rest 0
    (96, 192, 2, 0.53, (0, 96)),  # the disk under a pixel, light up to both poles
    (60, 120, 4, 30.0, (25, 26)),  # one lit row, a cap wider than many blocks
    (45, 75, 5, 9.0, (3, 44)),  # odd sizes: odd H (its middle row its own mirror), W/k odd
])
def test_binned_disk_equals_binning_the_convolved_map(H, W, k, diameter_deg, band, monkeypatch):
    """``bin_factor`` k sums the fine rows' spectra and folds the k-column box's aliases
    before one short inverse FFT: the k × k block means of the convolved map (bin_equirect of
    it) to rounding, for maps of one and two channels, several row blocks (APPLY_BLOCK_ROWS
    shrunk, not a multiple of k) and any thread count; no disk: the binned map itself."""
    import halo_addon.core.maps as maps

    monkeypatch.setattr(maps, "APPLY_BLOCK_ROWS", 7)
    rng = np.random.default_rng(H + k)
    p = np.zeros((H, W, 2))
    p[band[0]:band[1]] = rng.random((band[1] - band[0], W, 2)) ** 4  # sharp, pixel-scale structure
    d = np.radians(diameter_deg)
    want = bin_equirect(convolve_solar_disk(p, d), k)
    for threads in (1, 3):
        got = convolve_solar_disk(p, d, threads=threads, bin_factor=k)
        assert got.shape == (H // k, W // k, 2)
        np.testing.assert_allclose(got, want, rtol=0, atol=ROUNDING_REL * np.abs(want).max())
    np.testing.assert_allclose(convolve_solar_disk(p[..., 1], d, bin_factor=k), want[..., 1], rtol=0,
                               atol=ROUNDING_REL * np.abs(want).max())
    np.testing.assert_array_equal(convolve_solar_disk(p, 0.0, bin_factor=k), bin_equirect(p, k))
    for bad in (0, 7, 2.5):
        with pytest.raises(ValueError):
            convolve_solar_disk(p, d, bin_factor=bad)


@pytest.mark.parametrize("threads", [2, 3, 7])
def test_threaded_row_blocks_give_the_same_map_to_the_bit(threads, monkeypatch):
    """The disk and the Gaussian run blocks of output rows on threads (maps.APPLY_BLOCK_ROWS,
    shrunk here so a small map has many, some with no light); each block is computed alone, so
    any thread count gives exactly the one-thread map, the default count included."""
    import halo_addon.core.maps as maps
    import halo_addon.core.runtime as runtime

    monkeypatch.setattr(maps, "APPLY_BLOCK_ROWS", 16)
    rng = np.random.default_rng(11)
    p = np.zeros((180, 360, 3))
    p[20:70] = rng.random((50, 360, 3))
    p[120:125] = rng.random((5, 360, 3))
    for op, angle in ((convolve_solar_disk, np.radians(2.0)), (gaussian_blur_sphere, np.radians(1.0))):
        one = op(p, angle, threads=1)
        np.testing.assert_array_equal(op(p, angle, threads=threads), one)
        monkeypatch.setattr(runtime, "default_threads", lambda: threads)  # read by runtime.run_blocks
        np.testing.assert_array_equal(op(p, angle), one)
        monkeypatch.undo()
        monkeypatch.setattr(maps, "APPLY_BLOCK_ROWS", 16)


# --- the splats' blur taken out with the disk (splat_blur_px2) ----------------------------

#: The disk kernel's per-pixel quadrature error (~0.3 % when ρ is a few pixels, the docstring's
#: brute-force comparison) moves its second moment by less than this fraction.
SECOND_MOMENT_REL = 0.01


def test_deblurred_disk_of_bilinear_splats_has_the_disk_s_second_moment():
    """A point splatted bilinearly on the pixel centres, read as pixel means, spreads by
    f(1 − f) + 1/12 pixels² per axis (1/4 on average over its sub-pixel place f,
    maps.SPLAT_BLUR_PX2). The exact answer for a point is the disk (variance ρ²/4 per axis,
    flat near the equator) seen through the output pixels (+1/12): with the splat's blur taken
    out, the mean second moment over an 8 × 8 set of sub-pixel places is that; without, 1/4
    more (≈ 11 % here: ρ = 3 pixels)."""
    from halo_addon.core.maps import SPLAT_BLUR_PX2

    H, W = 360, 720  # 0.5° pixels
    rho_px = 3.0
    d = np.radians(2 * rho_px * 0.5)
    om = omega(H, W)
    cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    want = rho_px ** 2 / 4 + 1.0 / 12.0
    got = {0.0: [], SPLAT_BLUR_PX2: []}
    for fx in (np.arange(8) + 0.5) / 8:
        for fy in (np.arange(8) + 0.5) / 8:
            x0, y0 = 300.5 + fx, 179.5 + fy  # between four pixel centres, at the equator
            p = np.zeros((H, W))
            jx, jy = int(np.floor(x0 - 0.5)), int(np.floor(y0 - 0.5))
            tx, ty = x0 - 0.5 - jx, y0 - 0.5 - jy
            for dy, wy in ((0, 1 - ty), (1, ty)):
                for dx, wx in ((0, 1 - tx), (1, tx)):
                    p[jy + dy, jx + dx] += wx * wy / om[jy + dy, 0]
            for v in got:
                q = convolve_solar_disk(p, d, splat_blur_px2=v) * om
                got[v].append(((q * (cols - x0) ** 2).sum() / q.sum(), (q * (rows - y0) ** 2).sum() / q.sum()))
    deblurred = np.mean(got[SPLAT_BLUR_PX2], axis=0)
    plain = np.mean(got[0.0], axis=0)
    np.testing.assert_allclose(deblurred, want, rtol=SECOND_MOMENT_REL)
    np.testing.assert_allclose(plain, want + SPLAT_BLUR_PX2, rtol=SECOND_MOMENT_REL)


@pytest.mark.parametrize("H, W, k, band", [(90, 180, 3, (0, 4)), (45, 75, 5, (30, 45)), (96, 192, 2, (40, 41))])
def test_deblurred_disk_conserves_keeps_constants_and_bins(H, W, k, band, monkeypatch):
    """The taps move mass between neighbouring pixels only (across rows in flux form, none past
    the poles): the integral is kept to rounding, a constant stays constant, and the binned
    pass equals binning the full one for any row blocks and threads; light up to a pole, odd
    sizes and one lit row included."""
    import halo_addon.core.maps as maps

    monkeypatch.setattr(maps, "APPLY_BLOCK_ROWS", 7)
    rng = np.random.default_rng(H)
    p = np.zeros((H, W, 2))
    p[band[0]:band[1]] = rng.random((band[1] - band[0], W, 2)) ** 4
    d = np.radians(3.0)
    q = convolve_solar_disk(p, d, splat_blur_px2=0.25)
    np.testing.assert_allclose(integral(q), integral(p), rtol=ROUNDING_REL * 100)
    np.testing.assert_allclose(convolve_solar_disk(np.full((H, W), 2.0), d, splat_blur_px2=0.25), 2.0, rtol=ROUNDING_REL)
    want = bin_equirect(q, k)
    for threads in (1, 3):
        got = convolve_solar_disk(p, d, threads=threads, bin_factor=k, splat_blur_px2=0.25)
        np.testing.assert_allclose(got, want, rtol=0, atol=ROUNDING_REL * np.abs(want).max())
    assert np.abs(q - convolve_solar_disk(p, d)).max() > 1e-3 * np.abs(q).max()  # it does sharpen
    with pytest.raises(ValueError):
        convolve_solar_disk(p, d, splat_blur_px2=-0.1)
