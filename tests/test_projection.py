"""Projections: conventions, exact solid angles, splat conservation and placement, resampling."""

import numpy as np
import pytest

from halo_addon.core.conventions import equirect_pixel_directions, sun_direction
from halo_addon.core.projection import EquirectProjection, FisheyeProjection, PinholeProjection

#: Float64 rounding accumulated over a few thousand summed terms.
ROUNDING_REL = 1e-12
#: Pixel coordinates recovered through atan2/arccos round trips.
COORD_ABS = 1e-9
#: Midpoint-rule quadrature of a smooth map over the sphere at 1° pixels.
QUADRATURE_REL = 1e-4


def random_directions(n, seed=0):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def all_projections():
    return [
        EquirectProjection(72, 36),
        PinholeProjection([0, 1, 0], [0, 0, 1], np.radians(100), 40, 30),
        FisheyeProjection(41, 41, up_azimuth_rad=0.3),
    ]


# --- equirect: Blender's environment mapping --------------------------------------------


def test_equirect_pixel_directions_match_conventions():
    proj = EquirectProjection(64, 32)
    np.testing.assert_allclose(proj.pixel_directions(), equirect_pixel_directions(64, 32), atol=1e-15)


def test_equirect_axes_land_where_blender_puts_them():
    proj = EquirectProjection(360, 180)
    x, y, valid = proj.to_pixel(np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [0, 0, -1.0]]))
    assert valid.all()
    # +X at the image centre; +Y a quarter to the left (u = 0.25); zenith top row, nadir bottom.
    np.testing.assert_allclose(x[:2], [180.0, 90.0], atol=COORD_ABS)
    np.testing.assert_allclose(y, [90.0, 90.0, 0.0, 180.0], atol=COORD_ABS)


@pytest.mark.parametrize("proj", all_projections(), ids=repr)
def test_pixel_centres_round_trip(proj):
    d = proj.pixel_directions()
    _, _, mask = proj.to_pixel(d.reshape(-1, 3))
    mask = mask.reshape(proj.height, proj.width)
    # Every pixel whose centre is on the sky is valid (the fisheye's corners are not).
    assert mask[proj.solid_angles() > 0.999 * proj.solid_angles().max()].all()
    x, y, valid = proj.to_pixel(d[mask])
    cols, rows = np.meshgrid(np.arange(proj.width) + 0.5, np.arange(proj.height) + 0.5)
    np.testing.assert_allclose(x, cols[mask], atol=COORD_ABS)
    np.testing.assert_allclose(y, rows[mask], atol=COORD_ABS)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-14)


def test_equirect_solid_angles_sum_to_four_pi():
    assert EquirectProjection(1440, 720).solid_angles().sum() == pytest.approx(4 * np.pi, rel=ROUNDING_REL)


@pytest.mark.parametrize("size", [(1440, 720), (7, 5), (8, 5), (9, 4)])
def test_equirect_median_solid_angle_is_the_pixels_median(size):
    """The rows' median is the pixels' (every row holds W equal ones), for odd and even H and W;
    the rows' solid angles broadcast to the pixels'."""
    proj = EquirectProjection(*size)
    assert proj.median_solid_angle() == np.median(proj.solid_angles())
    np.testing.assert_array_equal(np.broadcast_to(proj.solid_angles_broadcast(), (size[1], size[0])),
                                  proj.solid_angles())


# --- pinhole ------------------------------------------------------------------------------


def rectangle_solid_angle(half_a, half_b):
    """Closed form for a centred rectangle on the plane at unit distance."""
    return 4.0 * np.arctan(half_a * half_b / np.sqrt(1.0 + half_a**2 + half_b**2))


def test_pinhole_solid_angles_sum_to_the_image_rectangle():
    fov = np.radians(100)
    proj = PinholeProjection([0, 1, 0], [0, 0, 1], fov, 200, 150)
    half_a = np.tan(fov / 2)
    half_b = half_a * 150 / 200
    assert proj.solid_angles().sum() == pytest.approx(rectangle_solid_angle(half_a, half_b), rel=ROUNDING_REL)
    assert (proj.solid_angles() > 0).all()


def test_pinhole_pixel_solid_angle_matches_quadrature_of_the_jacobian():
    proj = PinholeProjection([0.3, 1, 0.2], [0, 0, 1], np.radians(120), 9, 7)
    k = 400
    t = (np.arange(k) + 0.5) / k
    r, c = 1, 7  # an off-axis pixel
    _, jac = proj.pixel_to_direction(c + t[None, :], r + t[:, None])
    assert proj.solid_angles()[r, c] == pytest.approx(jac.mean(), rel=1e-5)  # midpoint rule, k = 400


def test_pinhole_orientation_and_horizontal_fov():
    fov = np.radians(90)
    proj = PinholeProjection([0, 1, 0], [0, 0, 1], fov, 101, 51)
    right = np.array([1.0, 0, 0])  # look +Y, up +Z: right = look × up = +X
    edge = np.cos(fov / 2) * np.array([0, 1.0, 0]) + np.sin(fov / 2) * right
    up_ish = np.array([0, 1.0, 0.1])
    x, y, valid = proj.to_pixel(np.array([[0, 1.0, 0], edge, up_ish / np.linalg.norm(up_ish), [0, -1.0, 0]]))
    np.testing.assert_allclose([x[0], y[0]], [50.5, 25.5], atol=COORD_ABS)
    assert x[1] == pytest.approx(101.0, abs=1e-9)  # half the horizontal FOV reaches the right edge
    assert y[2] < 25.5 and x[2] == pytest.approx(50.5)
    assert not valid[1] and valid[0] and valid[2] and not valid[3]  # x = W is outside; behind is invalid


# --- fisheye ------------------------------------------------------------------------------


def test_fisheye_solid_angles_sum_to_the_hemisphere():
    for size in [(64, 64), (65, 48), (7, 7)]:
        proj = FisheyeProjection(*size)
        assert proj.solid_angles().sum() == pytest.approx(2 * np.pi, rel=ROUNDING_REL)


def test_fisheye_is_equisolid_and_oriented():
    proj = FisheyeProjection(200, 200, up_azimuth_rad=0.0)
    d = np.concatenate([sun_direction(np.radians([90, 0, 0, 30]), np.radians([0, 0, 90, 0]))])
    x, y, valid = proj.to_pixel(d)
    assert valid.all()
    R = 100.0
    np.testing.assert_allclose([x[0], y[0]], [100, 100], atol=COORD_ABS)  # zenith at centre
    np.testing.assert_allclose([x[1], y[1]], [100, 0], atol=COORD_ABS)  # azimuth 0 (+Y) at the top
    np.testing.assert_allclose([x[2], y[2]], [0, 100], atol=COORD_ABS)  # +X (east) on the left
    # Equisolid: zenith angle 60° sits at rho = R·√2·sin 30°.
    assert 100 - y[3] == pytest.approx(R * np.sqrt(2) * np.sin(np.radians(30)), abs=COORD_ABS)


def test_fisheye_up_azimuth_puts_the_sun_at_the_bottom():
    az = np.radians(40)
    proj = FisheyeProjection(101, 101, up_azimuth_rad=az + np.pi)
    x, y, _ = proj.to_pixel(sun_direction(np.radians(10), az)[None])
    assert x[0] == pytest.approx(50.5, abs=1e-9) and y[0] > 80


def test_fisheye_below_horizon_is_invalid_and_outside_pixels_stay_empty():
    proj = FisheyeProjection(32, 32)
    d = random_directions(20000, seed=3)
    _, _, valid = proj.to_pixel(d)
    np.testing.assert_array_equal(valid, d[:, 2] >= 0)
    outside = proj.solid_angles() == 0
    assert outside.any()
    for mode in ("bilinear", "nearest"):
        m = proj.splat(d, np.ones(len(d)), mode=mode)
        assert (m[outside] == 0).all()


# --- splatting ----------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["bilinear", "nearest"])
@pytest.mark.parametrize("proj", all_projections(), ids=repr)
def test_splat_conserves_weight_landing_in_valid_pixels(proj, mode):
    d = random_directions(50000, seed=1)
    # Add points on the seams and poles, where wrapping/clamping matters.
    extra = np.array([[-1.0, 0, 0], [-1.0, 1e-12, 0], [-1.0, -1e-12, 0], [0, 0, 1.0], [0, 0, -1.0], [1e-9, 0, 1.0]])
    d = np.concatenate([d, extra / np.linalg.norm(extra, axis=1, keepdims=True)])
    w = np.random.default_rng(2).random(len(d))
    _, _, valid = proj.to_pixel(d)
    m = proj.splat(d, w, mode=mode)
    assert m.shape == (proj.height, proj.width) and np.isfinite(m).all() and (m >= 0).all()
    assert (m * proj.solid_angles()).sum() == pytest.approx(w[valid].sum(), rel=ROUNDING_REL)


def test_bilinear_splat_tent_weights_and_longitude_wrap():
    proj = EquirectProjection(8, 4)
    omega = proj.solid_angles()
    # A direction at a pixel centre puts everything in that pixel.
    d, _ = proj.pixel_to_direction(np.array([2.5]), np.array([1.5]))
    m = proj.splat(d, [1.0]) * omega
    assert m[1, 2] == pytest.approx(1.0, rel=ROUNDING_REL) and m.sum() == pytest.approx(1.0)
    # x = 0.25 (a quarter pixel right of the left edge) splits 0.25 / 0.75 across the seam.
    d, _ = proj.pixel_to_direction(np.array([0.25]), np.array([1.5]))
    m = proj.splat(d, [1.0]) * omega
    assert m[1, 7] == pytest.approx(0.25, rel=1e-9) and m[1, 0] == pytest.approx(0.75, rel=1e-9)
    # A point at the corner of four pixel centres gives a quarter to each.
    d, _ = proj.pixel_to_direction(np.array([4.0]), np.array([2.0]))
    m = proj.splat(d, [1.0]) * omega
    np.testing.assert_allclose(m[1:3, 3:5], 0.25, rtol=1e-9)


def test_nearest_splat_is_a_histogram_over_solid_angle():
    proj = PinholeProjection([0, 0, 1], [0, 1, 0], np.radians(60), 6, 4)
    d, _ = proj.pixel_to_direction(np.array([0.1, 5.9, 5.95]), np.array([0.1, 3.9, 3.2]))
    m = proj.splat(d, [1.0, 2.0, 3.0], mode="nearest") * proj.solid_angles()
    assert m[0, 0] == pytest.approx(1.0) and m[3, 5] == pytest.approx(5.0) and m.sum() == pytest.approx(6.0)


def test_isotropic_splat_is_flat_density():
    """Uniform directions with total weight 1 give p = 1/(4π) everywhere (Poisson noise)."""
    proj = EquirectProjection(16, 8)
    n = 400_000
    m = proj.splat(random_directions(n, seed=4), np.full(n, 1.0 / n))
    rel_noise = 1.0 / np.sqrt(n * proj.solid_angles().min() / (4 * np.pi))
    assert np.abs(m * 4 * np.pi - 1).max() < 5 * rel_noise


def test_multichannel_splat_matches_per_channel():
    proj = EquirectProjection(24, 12)
    d = random_directions(1000, seed=5)
    w = np.random.default_rng(6).random((1000, 3))
    m = proj.splat(d, w)
    for k in range(3):
        np.testing.assert_allclose(m[..., k], proj.splat(d, w[:, k]), rtol=1e-13)


def test_splat_rejects_bad_input():
    proj = EquirectProjection(8, 4)
    with pytest.raises(ValueError, match="mode"):
        proj.splat(random_directions(3), np.ones(3), mode="cubic")
    with pytest.raises(ValueError, match="weight"):
        proj.splat(random_directions(3), np.ones(4))
    with pytest.raises(ValueError, match="fov_rad"):
        PinholeProjection([0, 1, 0], [0, 0, 1], np.pi, 10, 10)
    with pytest.raises(ValueError, match="parallel"):
        PinholeProjection([0, 0, 1], [0, 0, 2], 1.0, 10, 10)


# --- resampling ---------------------------------------------------------------------------


@pytest.mark.parametrize("proj", all_projections(), ids=repr)
def test_resample_constant_map_is_constant(proj):
    out = proj.resample(np.full((36, 72, 3), 2.5), supersample=2)
    valid = proj.solid_angles() > 0
    np.testing.assert_allclose(out[valid], 2.5, rtol=1e-13)
    assert (out[~valid] == 0).all()


def test_resample_equirect_onto_itself_is_identity():
    src = np.random.default_rng(7).random((18, 36))
    np.testing.assert_allclose(EquirectProjection(36, 18).resample(src, supersample=1), src, rtol=1e-12)


def test_resample_preserves_the_integral_of_a_smooth_map():
    """f = 1 + cos²θ integrates to 4π + 4π/3 over the sphere."""
    fine = EquirectProjection(720, 360)
    src = 1.0 + fine.pixel_directions()[..., 2] ** 2
    coarse = EquirectProjection(360, 180)
    out = coarse.resample(src, supersample=3)
    assert (out * coarse.solid_angles()).sum() == pytest.approx(4 * np.pi * (1 + 1 / 3), rel=QUADRATURE_REL)
    fish = FisheyeProjection(400, 400)
    out = fish.resample(src, supersample=2)
    # Upper hemisphere: 2π + 2π/3.
    assert (out * fish.solid_angles()).sum() == pytest.approx(2 * np.pi * (1 + 1 / 3), rel=1e-3)
