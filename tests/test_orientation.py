"""Orientation laws of DESIGN §1: closed-form statistics, invariances and worked rotations."""

import math
from statistics import NormalDist

import numpy as np
import pytest

from halo_addon.core.orientation import (
    LOWITZ_AXIS,
    R_REST,
    active_dimensions,
    normal_quantile,
    rotations_from_unit_cube,
    sample_rotations,
)
from halo_addon.core.scene import AxisLaw, Orientation

#: Samples per statistical check.
N_SAMPLES = 40_000
#: Kolmogorov–Smirnov critical value at significance 1e-4 (c(α) = sqrt(-ln(α/2)/2) = 2.23) for N_SAMPLES.
KS_TOL = 2.23 / math.sqrt(N_SAMPLES)
#: Matrices are built from a few products of exact rotations: round-off only.
ORTHO_TOL = 1e-12
#: Acklam's rational approximation: relative error < 1.15e-9 (absolute, |x| ≤ 8).
QUANTILE_TOL = 1e-8

ALL_LAWS = [
    Orientation("random"),
    Orientation("plate", math.radians(3.0)),
    Orientation("plate", math.radians(60.0)),
    Orientation("column", math.radians(2.0)),
    Orientation("parry", math.radians(1.0)),
    Orientation("lowitz", math.radians(5.0)),
    Orientation("axes", 0.0, (AxisLaw("uniform"), AxisLaw("normal", 0.2, 0.5), AxisLaw("normal", -0.1, 1.0))),
]


def _ks_statistic(samples, cdf):
    x = np.sort(samples)
    f = cdf(x)
    n = len(x)
    return max(np.max(np.arange(1, n + 1) / n - f), np.max(f - np.arange(n) / n))


def _rng(seed=1):
    return np.random.default_rng(seed)


@pytest.mark.parametrize("law", ALL_LAWS, ids=lambda o: o.kind)
def test_orthonormal_with_det_plus_one(law):
    r = sample_rotations(law, 2000, _rng())
    assert r.shape == (2000, 3, 3)
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=ORTHO_TOL)
    assert np.allclose(np.linalg.det(r), 1.0, atol=ORTHO_TOL)


def test_normal_quantile_against_statistics_module():
    p = np.concatenate([np.linspace(1e-6, 1 - 1e-6, 999), [1e-12, 0.01, 0.02425, 0.97575, 1 - 1e-12]])
    ref = np.array([NormalDist().inv_cdf(float(x)) for x in p])
    assert np.allclose(normal_quantile(p), ref, atol=QUANTILE_TOL, rtol=QUANTILE_TOL)
    assert np.all(np.isfinite(normal_quantile([0.0, 1.0])))


def test_random_c_axis_z_uniform_on_minus_one_one():
    r = sample_rotations(Orientation("random"), N_SAMPLES, _rng(2))
    cz = r[:, 2, 2]
    assert _ks_statistic(cz, lambda x: (x + 1.0) / 2.0) < KS_TOL


def test_random_rotation_angle_has_haar_density_and_is_left_invariant():
    # Haar measure on SO(3): rotation angle θ has CDF (θ - sin θ)/π; the law of Q·R is the same.
    r = sample_rotations(Orientation("random"), N_SAMPLES, _rng(3))
    q = rotations_from_unit_cube(Orientation("random"), np.array([[0.3, 0.7, 0.1]]))[0]
    haar_cdf = lambda t: (t - np.sin(t)) / np.pi  # noqa: E731
    for m in (r, q @ r, r @ q):
        angle = np.arccos(np.clip((np.trace(m, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
        assert _ks_statistic(angle, haar_cdf) < KS_TOL


def test_uniform_euler_angles_would_fail_the_haar_check():
    # The check above can fail: Rz·Ry·Rz with uniform angles is not Haar.
    u = _rng(4).random((N_SAMPLES, 3))
    from halo_addon.core.conventions import rotation_y, rotation_z

    m = rotation_z(2 * np.pi * u[:, 0]) @ rotation_y(np.pi * u[:, 1]) @ rotation_z(2 * np.pi * u[:, 2])
    angle = np.arccos(np.clip((np.trace(m, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0))
    assert _ks_statistic(angle, lambda t: (t - np.sin(t)) / np.pi) > 3 * KS_TOL


@pytest.mark.parametrize("law", ALL_LAWS[:-1], ids=lambda o: o.kind)
def test_uniform_azimuth_about_the_vertical(law):
    r = sample_rotations(law, N_SAMPLES, _rng(5))
    v = r @ np.array([0.3, 0.5, 0.8])  # a generic crystal vector
    az = np.arctan2(v[:, 1], v[:, 0])
    assert _ks_statistic(az, lambda a: (a + np.pi) / (2 * np.pi)) < KS_TOL


def test_plate_sigma_zero_is_exactly_vertical():
    r = sample_rotations(Orientation("plate", 0.0), 1000, _rng(6))
    assert np.allclose(r[:, :, 2], [0, 0, 1], atol=ORTHO_TOL)


def test_plate_tilt_is_half_normal():
    sigma = math.radians(4.0)
    r = sample_rotations(Orientation("plate", sigma), N_SAMPLES, _rng(7))
    tilt = np.arccos(np.clip(r[:, 2, 2], -1, 1))
    erf = np.vectorize(math.erf)
    assert _ks_statistic(tilt, lambda t: erf(t / (sigma * math.sqrt(2.0)))) < KS_TOL


def test_plate_spin_is_uniform_and_independent_of_the_tilt_direction():
    """The spin s = 2π(u₂ − u₁) (so that u₂ alone sets ψ + s, the turn about the vertical a
    small tilt hardly changes): uniform, and uniform within each half of the tilt directions."""
    sigma = math.radians(4.0)
    u = _rng(8).random((N_SAMPLES, 3))
    r = rotations_from_unit_cube(Orientation("plate", sigma), u)
    psi = np.arctan2(r[:, 1, 2], r[:, 0, 2])  # direction the c-axis tilts towards
    spin = np.arctan2(r[:, 2, 1], -r[:, 2, 0])  # Rz(ψ)·Ry(τ)·Rz(s): R[2] = (−sin τ cos s, sin τ sin s, cos τ)
    cdf = lambda a: (a + np.pi) / (2 * np.pi)  # noqa: E731
    assert _ks_statistic(spin, cdf) < KS_TOL
    for half in (psi < 0.0, psi >= 0.0):
        assert _ks_statistic(spin[half], cdf) < KS_TOL * math.sqrt(2.0)


def test_column_c_axis_horizontal_and_elevation_normal():
    r0 = sample_rotations(Orientation("column", 0.0), 1000, _rng(8))
    assert np.allclose(r0[:, 2, 2], 0.0, atol=ORTHO_TOL)
    sigma = math.radians(2.0)
    r = sample_rotations(Orientation("column", sigma), N_SAMPLES, _rng(9))
    elevation = np.arcsin(np.clip(r[:, 2, 2], -1, 1))
    assert _ks_statistic(elevation, lambda e: np.array([NormalDist(0, sigma).cdf(x) for x in e])) < KS_TOL
    # roll ρ uniform: with the c-axis horizontal the face-0 normal's z is cos ρ (arcsine law)
    r0 = sample_rotations(Orientation("column", 0.0), N_SAMPLES, _rng(14))
    assert _ks_statistic(r0[:, 2, 0], lambda x: 1.0 - np.arccos(np.clip(x, -1, 1)) / np.pi) < KS_TOL


def test_parry_sigma_zero_faces_zero_and_three_horizontal():
    r = sample_rotations(Orientation("parry", 0.0), 1000, _rng(10))
    assert np.allclose(r[:, 2, 2], 0.0, atol=ORTHO_TOL)  # c-axis horizontal
    face0 = r @ np.array([1.0, 0.0, 0.0])
    face3 = r @ np.array([-1.0, 0.0, 0.0])
    assert np.allclose(face0, [0, 0, 1], atol=ORTHO_TOL)
    assert np.allclose(face3, [0, 0, -1], atol=ORTHO_TOL)


def test_parry_roll_is_normal():
    sigma = math.radians(1.5)
    r = sample_rotations(Orientation("parry", sigma), N_SAMPLES, _rng(11))
    c = r[:, :, 2]
    f0 = r[:, :, 0]
    # roll = angle of the face-0 normal away from the vertical plane containing the c-axis
    up = np.array([0, 0, 1.0])
    e_perp = up - c * c[:, 2:3]
    e_perp /= np.linalg.norm(e_perp, axis=1, keepdims=True)
    roll = np.arctan2(np.einsum("ij,ij->i", np.cross(e_perp, f0), c), np.einsum("ij,ij->i", e_perp, f0))
    assert _ks_statistic(roll, lambda e: np.array([NormalDist(0, sigma).cdf(x) for x in e])) < KS_TOL


def test_lowitz_sigma_zero_equals_a_plate_and_swings_about_a_horizontal_vertex_axis():
    u = _rng(12).random((N_SAMPLES, 3))
    lz = rotations_from_unit_cube(Orientation("lowitz", 0.0), u)
    assert np.allclose(lz[:, :, 2], [0, 0, 1], atol=ORTHO_TOL)
    # same law as a σ = 0 plate: a uniform rotation about the vertical
    pl = rotations_from_unit_cube(Orientation("plate", 0.0), u)
    for m in (lz, pl):
        az = np.arctan2(m[:, 1, 0], m[:, 0, 0])
        assert _ks_statistic(az, lambda a: (a + np.pi) / (2 * np.pi)) < KS_TOL
    sigma = math.radians(5.0)
    r = rotations_from_unit_cube(Orientation("lowitz", sigma), u)
    axis_world = r @ LOWITZ_AXIS
    assert np.allclose(axis_world[:, 2], 0.0, atol=ORTHO_TOL)  # the Lowitz axis stays horizontal
    swing = np.arccos(np.clip(r[:, 2, 2], -1, 1))  # c-axis tilt = |swing|
    erf = np.vectorize(math.erf)
    assert _ks_statistic(swing, lambda t: erf(t / (sigma * math.sqrt(2.0)))) < KS_TOL


def test_axes_rest_pose_and_worked_rotation():
    delta = AxisLaw("normal", 0.0, 0.0)
    r = rotations_from_unit_cube(Orientation("axes", 0.0, (delta, delta, delta)), np.full((1, 3), 0.5))[0]
    assert np.allclose(r, R_REST, atol=ORTHO_TOL)
    assert np.allclose(r @ [0, 0, 1], [1, 0, 0]) and np.allclose(r @ [1, 0, 0], [0, 0, 1])
    # ξx = 90°: a right-handed turn about world +X takes the face-0 normal from +Z to -Y
    quarter = AxisLaw("normal", math.pi / 2, 0.0)
    r = rotations_from_unit_cube(Orientation("axes", 0.0, (quarter, delta, delta)), np.full((1, 3), 0.5))[0]
    assert np.allclose(r @ [0, 0, 1], [1, 0, 0], atol=ORTHO_TOL)
    assert np.allclose(r @ [1, 0, 0], [0, -1, 0], atol=ORTHO_TOL)
    # ξz = 90° after it: the c-axis turns from +X to +Y
    r = rotations_from_unit_cube(Orientation("axes", 0.0, (quarter, delta, quarter)), np.full((1, 3), 0.5))[0]
    assert np.allclose(r @ [0, 0, 1], [0, 1, 0], atol=ORTHO_TOL)
    # uniform maps u = 0.5 to ξ = 0
    uni = AxisLaw("uniform")
    r = rotations_from_unit_cube(Orientation("axes", 0.0, (uni, uni, uni)), np.full((1, 3), 0.5))[0]
    assert np.allclose(r, R_REST, atol=ORTHO_TOL)


def test_column_worked_rotation_from_the_docstring():
    sigma = math.radians(30.0)
    u = np.array([[NormalDist().cdf(1.0), 0.25, 0.0]])  # ε = 30°, φ = 90°, ρ = 0
    c = rotations_from_unit_cube(Orientation("column", sigma), u)[0] @ [0, 0, 1]
    assert np.allclose(c, [0, math.cos(sigma), math.sin(sigma)], atol=QUANTILE_TOL)
    t = rotations_from_unit_cube(Orientation("plate", math.radians(10.0)), np.array([[0.0, 0.0, 0.0]]))
    assert np.allclose(t[0] @ [0, 0, 1], [0, 0, 1])  # u₀ = 0 → τ = 0
    u = np.array([[2 * NormalDist().cdf(1.0) - 1.0, 0.0, 0.0]])  # τ = σ = 10° towards +X
    t = rotations_from_unit_cube(Orientation("plate", math.radians(10.0)), u)[0] @ [0, 0, 1]
    assert np.allclose(t, [math.sin(math.radians(10)), 0, math.cos(math.radians(10))], atol=QUANTILE_TOL)


@pytest.mark.parametrize("u", [np.zeros((5, 2)), np.zeros(3), np.zeros((2, 3, 1)), np.full((2, 3), 1.5), np.full((1, 3), np.nan)])
def test_bad_u_raises(u):
    with pytest.raises(ValueError):
        rotations_from_unit_cube(Orientation("random"), u)


def test_unknown_kind_raises():
    with pytest.raises(ValueError, match="unknown orientation"):
        rotations_from_unit_cube(Orientation("needle"), np.zeros((1, 3)))


def test_active_dimensions_are_the_ones_that_matter():
    u = _rng(13).random((50, 3))
    for law in ALL_LAWS + [Orientation("parry", 0.0), Orientation("lowitz", 0.0), Orientation("column", 0.0)]:
        base = rotations_from_unit_cube(law, u)
        for k in range(3):
            v = u.copy()
            v[:, k] = (v[:, k] + 0.37) % 1.0
            changed = not np.allclose(rotations_from_unit_cube(law, v), base)
            assert changed == (k in active_dimensions(law)), (law, k)


def test_laws_equal_the_products_in_the_docstring_table():
    from halo_addon.core.conventions import rotation_about, rotation_x, rotation_y, rotation_z

    u = _rng(15).random((200, 3))
    sigma = math.radians(7.0)
    uni = 2 * np.pi * u
    nrm = sigma * normal_quantile(u)
    half = sigma * normal_quantile(0.5 * (1 + u[:, 0]))
    expected = {
        "plate": rotation_z(uni[:, 1]) @ rotation_y(half) @ rotation_z(uni[:, 2] - uni[:, 1]),
        "column": rotation_z(uni[:, 1]) @ rotation_y(-nrm[:, 0]) @ R_REST @ rotation_z(uni[:, 2]),
        "parry": rotation_z(uni[:, 1]) @ rotation_y(-nrm[:, 0]) @ R_REST @ rotation_z(nrm[:, 2]),
        "lowitz": rotation_z(uni[:, 1]) @ rotation_about(LOWITZ_AXIS, nrm[:, 0]),
    }
    for kind, m in expected.items():
        assert np.allclose(rotations_from_unit_cube(Orientation(kind, sigma), u), m, atol=ORTHO_TOL), kind
    laws = (AxisLaw("uniform"), AxisLaw("normal", 0.3, sigma), AxisLaw("normal", -1.0, 2 * sigma))
    xi = [-np.pi + uni[:, 0], 0.3 + nrm[:, 1], -1.0 + 2 * nrm[:, 2]]
    m = rotation_z(xi[2]) @ rotation_y(xi[1]) @ rotation_x(xi[0]) @ R_REST
    assert np.allclose(rotations_from_unit_cube(Orientation("axes", 0.0, laws), u), m, atol=ORTHO_TOL)
