"""The exact beam tracer (``halo_addon.core.beams``) against closed forms, invariants and an
independent brute-force ray count.

Evidence: the one-beam known value of known_values.md factor by factor; energy bookkeeping over
the whole D6h fundamental domain (boundaries included) for plates, equant crystals and long
columns; the cross-section against the closed form and against the area of the convex hull of
the projected vertices; D6h symmetry (24 elements); unit exit directions obeying Snell's law at
the exit face along the reconstructed path; minimum deviation of the 60° and 90° wedges for
random incidence; the cross-section-weighted external reflection of random orientation; the
in-plane entry limits and deviation ranges of the 60° and 90° paths; a seeded brute-force
entry-point count; direction Jacobians against finite differences; bad input.
"""

import math

import numpy as np
import pytest

from halo_addon.core import beams as beams_module
from halo_addon.core.beams import ADAPTIVE_MAX_INTERNAL, DEFAULT_REMAINDER_TOL, deviation_rad, direction_from_angles, trace_beams, trace_one
from halo_addon.core.optics import fresnel_reflectance, minimum_deviation_rad, reflect, refract

N_ICE = 1.31
#: The issue's bookkeeping bar: beams + truncated + pruned = 1.
ENERGY_TOL = 1e-9
#: Geometry and directions are exact up to double-precision rounding (a few hundred flops).
ROUNDING_TOL = 1e-11
#: Rounding leaks of the exact tiling of a beam by the faces it meets (a few ulps per split).
TILING_LEAK_TOL = 1e-14
#: known_values.md quotes the one-beam factors and power to 5 decimals, angles to 3.
FRAC5_TOL = 5e-6
DEG3_TOL = 5e-4
#: ... and the 90° path's limits to 2 decimals.
DEG2_TOL = 5e-3
#: known_values.md's random-orientation external reflection to 5 decimals (5e-6), plus the
#: Gauss–Legendre error of the orientation average (measured < 4e-7 at 80 × 16 nodes).
EXT_REFL_TOL = 1e-5
#: Brute-force agreement: within this many standard errors of the count.
N_SIGMA = 4.0
#: Central differences with step h: truncation ~h², rounding ~1e-16/h.
FD_STEP_RAD = 1e-6
FD_TOL = 1e-7

# -- independent geometry (not taken from crystal.py) ----------------------------------------

_AZ = np.radians(60.0 * np.arange(6))
NORMALS = np.concatenate([np.stack([np.cos(_AZ), np.sin(_AZ), np.zeros(6)], 1), [[0, 0, 1.0], [0, 0, -1.0]]])
APOTHEM = 0.5 * math.cos(math.pi / 6)
HEXAGON_AREA = 1.5 * math.sqrt(3.0) * 0.25  # 2.59808 × 0.25: six equilateral triangles of side 0.5


def _offsets(aspect):
    return np.array([APOTHEM] * 6 + [aspect / 2.0] * 2)


def _face_areas(aspect):
    return np.array([0.5 * aspect] * 6 + [HEXAGON_AREA] * 2)  # prism face: side 0.5 × length


def _vertices(aspect):
    az = np.radians(30.0 + 60.0 * np.arange(6))
    ring = np.stack([0.5 * np.cos(az), 0.5 * np.sin(az)], 1)
    return np.concatenate([np.c_[ring, np.full(6, z)] for z in (-aspect / 2, aspect / 2)])


def _hull_area_2d(p):
    """Area of the convex hull of 2-D points (Andrew's monotone chain, shoelace)."""
    pts = sorted(map(tuple, np.round(p, 15)))

    def half(points):
        h = []
        for q in points:
            while len(h) >= 2 and (h[-1][0] - h[-2][0]) * (q[1] - h[-2][1]) - (h[-1][1] - h[-2][1]) * (q[0] - h[-2][0]) <= 0:
                h.pop()
            h.append(q)
        return h

    hull = np.array(half(pts)[:-1] + half(pts[::-1])[:-1])
    x, y = hull[:, 0], hull[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _random_unit(rng, n):
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _path_powers(res, source=0, min_power=0.0):
    """``{path tuple: (power, direction)}`` of the beams of one incident direction."""
    b = res.beams
    out = {}
    for i in np.nonzero((b.source == source) & (b.power > min_power))[0]:
        key = tuple(int(f) for f in b.path[i] if f >= 0)
        assert key not in out, f"path {key} appears twice"
        out[key] = (float(b.power[i]), b.direction[i])
    return out


# -- the one-beam known value ------------------------------------------------------------------

def test_one_beam_known_value_plate_top_to_face3():
    aspect, h = 0.2, math.radians(20.0)
    s = np.array([math.cos(h), 0.0, math.sin(h)])  # sun 20° up along face 0's normal
    cross = _face_areas(aspect) @ np.maximum(NORMALS @ s, 0.0)
    share_top = HEXAGON_AREA * math.sin(h) / cross
    t_entry = 1.0 - float(fresnel_reflectance(math.sin(h), N_ICE))  # incidence 70° on the top face
    refr = math.asin(math.cos(h) / N_ICE)
    # Light entering the top face within aspect·tan(refr) of face 3 reaches face 3 before the
    # bottom face; face 3 spans |y| <= 0.25 (side 0.5), so the strip is a rectangle.
    strip = aspect * math.tan(refr)
    aperture = strip * 0.5 / HEXAGON_AREA
    cos_exit_inside = math.sin(refr)  # face 3's normal is perpendicular to the c-axis
    t_exit = 1.0 - float(fresnel_reflectance(cos_exit_inside, 1.0 / N_ICE))
    for value, known in ((share_top, 0.54171), (t_entry, 0.87296),
                         # known_values.md quotes the strip and hexagon for side 1 (diameter 2): lengths ×2, area ×4
                         (2 * strip, 0.41182), (4 * HEXAGON_AREA, 2.59808),
                         (aperture, 0.15851), (t_exit, 0.91184)):
        assert value == pytest.approx(known, abs=FRAC5_TOL)
    product = share_top * t_entry * aperture * t_exit
    assert product == pytest.approx(0.068349, abs=FRAC5_TOL)

    for k in (0, 3, None):
        res = trace_beams(aspect, N_ICE, s[None], max_internal=k)
        paths = _path_powers(res)
        power, direction = paths[(6, 3)]
        assert power == pytest.approx(product, abs=ROUNDING_TOL)
        t_in, _ = refract(-s, NORMALS[6], N_ICE)
        expected_dir, tir = refract(t_in, NORMALS[3], 1.0 / N_ICE)
        assert not tir
        assert np.allclose(direction, expected_dir, atol=ROUNDING_TOL)
        assert math.degrees(math.asin(direction[2])) == pytest.approx(-65.886, abs=DEG3_TOL)
        assert res.cross_section[0] == pytest.approx(cross, abs=ROUNDING_TOL)
        # the top face's external reflection: its share × R
        assert paths[(6,)][0] == pytest.approx(share_top * (1.0 - t_entry), abs=ROUNDING_TOL)


# -- energy bookkeeping over the fundamental domain -----------------------------------------

#: θ 0–90° in 2.5° steps, φ 0–30° in 2.5° steps: the boundaries θ = 0, 90 and φ = 0, 30 included.
DOMAIN_THETA_DEG = np.linspace(0.0, 90.0, 37)
DOMAIN_PHI_DEG = np.linspace(0.0, 30.0, 13)


def _domain_directions():
    t, p = np.meshgrid(np.radians(DOMAIN_THETA_DEG), np.radians(DOMAIN_PHI_DEG), indexing="ij")
    s = direction_from_angles(t.ravel(), p.ravel())
    assert s.shape == (37 * 13, 3)
    return s


@pytest.mark.parametrize("aspect", [0.2, 1.0, 5.0])
@pytest.mark.parametrize("max_internal", [0, 3, None])
def test_energy_conservation_fundamental_domain(aspect, max_internal):
    s = _domain_directions()
    res = trace_beams(aspect, N_ICE, s, max_internal=max_internal)
    b = res.beams
    total = np.bincount(b.source, weights=b.power, minlength=len(s)) + res.truncated + res.pruned
    assert np.max(np.abs(total - 1.0)) < ENERGY_TOL
    assert np.max(np.abs(res.energy_residual())) < ENERGY_TOL
    assert np.all(b.power > 0.0) and np.all(res.truncated >= 0.0)
    # `pruned` also absorbs the tiling's rounding leaks (±1e-16), so it may dip below zero by that
    assert np.all(res.pruned >= -TILING_LEAK_TOL)
    assert np.max(np.abs(np.linalg.norm(b.direction, axis=1) - 1.0)) < ROUNDING_TOL
    assert np.all(np.bincount(b.source, minlength=len(s)) > 0)  # every direction lights the crystal
    assert np.max(b.length) - 2 <= (ADAPTIVE_MAX_INTERNAL if max_internal is None else max_internal)
    if max_internal == 0:
        # no internal reflection traced: the internal power after the first internal hit is the
        # whole truncation, and some light is always reflected at an interface (R > 0)
        assert np.all(res.truncated > 0.0)
    if max_internal is None:
        over = res.truncated >= DEFAULT_REMAINDER_TOL
        if over.any():
            # Only light still trapped after the safety cap of internal reflections may exceed
            # the remainder tolerance: tracing exactly that many gives the same remainder.
            capped = trace_beams(aspect, N_ICE, s[over], max_internal=ADAPTIVE_MAX_INTERNAL)
            assert np.allclose(capped.truncated, res.truncated[over], atol=ENERGY_TOL)


@pytest.mark.parametrize("aspect", [0.01, 0.2, 1.0, 5.0, 50.0])
def test_exact_tiling_nothing_lost_without_pruning(aspect):
    # With prune_tol = 0 nothing is dropped on purpose, so `pruned` holds only what the faces a
    # beam travels towards fail to tile of its cross-section: the polygon clipping is exact iff
    # that is rounding, at the domain boundaries (grazing faces) as everywhere else.
    rng = np.random.default_rng(4)
    s = np.concatenate([_domain_directions(), _random_unit(rng, 100)])
    res = trace_beams(aspect, N_ICE, s, max_internal=4, prune_tol=0.0)
    assert np.max(np.abs(res.pruned)) < TILING_LEAK_TOL
    assert np.max(np.abs(res.energy_residual())) < ENERGY_TOL


# -- cross-section -----------------------------------------------------------------------------

@pytest.mark.parametrize("aspect", [0.2, 1.0, 5.0])
def test_cross_section_closed_form_and_projected_hull(aspect):
    rng = np.random.default_rng(3)
    s = np.concatenate([_random_unit(rng, 40), _domain_directions()[::23], [[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]]])
    res = trace_beams(aspect, N_ICE, s, max_internal=0)
    closed = np.maximum(s @ NORMALS.T, 0.0) @ _face_areas(aspect)
    assert np.max(np.abs(res.cross_section - closed)) < ROUNDING_TOL
    verts = _vertices(aspect)
    for si, a in zip(s, res.cross_section):
        e1 = np.cross(si, [0.3, 0.5, 0.7])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(si, e1)
        assert a == pytest.approx(_hull_area_2d(np.c_[verts @ e1, verts @ e2]), abs=ROUNDING_TOL)
    # special cases: end-on = hexagon; broadside across face 0 = the length × vertex-to-vertex width 1
    assert res.cross_section[-3] == pytest.approx(HEXAGON_AREA, abs=ROUNDING_TOL)
    assert res.cross_section[-2] == pytest.approx(aspect, abs=ROUNDING_TOL)


# -- D6h symmetry ------------------------------------------------------------------------------

def _d6h_elements():
    out = []
    for k in range(6):
        c, s_ = math.cos(math.radians(60 * k)), math.sin(math.radians(60 * k))
        rot = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1.0]])
        for mirror_y in (False, True):
            for mirror_z in (False, True):
                g = rot @ np.diag([1.0, -1.0 if mirror_y else 1.0, 1.0])
                g = np.diag([1.0, 1.0, -1.0 if mirror_z else 1.0]) @ g
                out.append(g)
    assert len({tuple(np.round(g, 9).ravel()) for g in out}) == 24
    return out


def _face_permutation(g):
    images = NORMALS @ g.T  # g·n_k
    perm = np.argmax(images @ NORMALS.T, axis=1)
    assert np.allclose(NORMALS[perm], images, atol=1e-12)
    return perm


@pytest.mark.parametrize("aspect", [0.2, 1.0, 5.0])
def test_d6h_symmetry(aspect):
    rng = np.random.default_rng(5)
    base = _random_unit(rng, 3)
    group = _d6h_elements()
    s = np.concatenate([base @ g.T for g in group])  # element-major: row = e*3 + i
    res = trace_beams(aspect, N_ICE, s, max_internal=3, prune_tol=0.0)
    # Beams of power ~1e-17 (slivers touching an edge) may round to zero area on one side only.
    sliver = 1e-13
    for i in range(len(base)):
        ref = _path_powers(res, source=i, min_power=sliver)  # element 0 is the identity
        assert len(ref) > 10
        for e, g in enumerate(group):
            perm = _face_permutation(g)
            img = _path_powers(res, source=e * len(base) + i, min_power=sliver)
            mapped = {tuple(int(perm[f]) for f in key): (p, g @ d) for key, (p, d) in ref.items()}
            big = {k for k, (p, _) in mapped.items() if p > 1e-11} | {k for k, (p, _) in img.items() if p > 1e-11}
            for key in big:
                assert key in mapped and key in img, (e, key)
                assert mapped[key][0] == pytest.approx(img[key][0], abs=ROUNDING_TOL)
                assert np.allclose(mapped[key][1], img[key][1], atol=ROUNDING_TOL)
            assert res.cross_section[e * len(base) + i] == pytest.approx(res.cross_section[i], abs=ROUNDING_TOL)
            assert res.truncated[e * len(base) + i] == pytest.approx(res.truncated[i], abs=ROUNDING_TOL)


# -- Snell at the exit face along the reconstructed path --------------------------------------

@pytest.mark.parametrize("aspect", [0.2, 1.0, 5.0])
def test_exit_directions_unit_and_obey_snell(aspect):
    rng = np.random.default_rng(8)
    s = _random_unit(rng, 6)
    res = trace_beams(aspect, N_ICE, s, max_internal=3)
    b = res.beams
    assert np.max(np.abs(np.linalg.norm(b.direction, axis=1) - 1.0)) < ROUNDING_TOL
    for i in range(len(b.power)):
        path = [int(f) for f in b.path[i] if f >= 0]
        d_in = -s[b.source[i]]
        n0 = NORMALS[path[0]]
        assert d_in @ n0 < 0.0  # the entry face is lit
        if len(path) == 1:
            assert np.allclose(b.direction[i], reflect(d_in, n0), atol=ROUNDING_TOL)
            continue
        t, _ = refract(d_in, n0, N_ICE)
        for f in path[1:-1]:
            assert t @ NORMALS[f] > 0.0  # travels towards the face it meets
            t = reflect(t, NORMALS[f])
        nx = NORMALS[path[-1]]
        d_out = b.direction[i]
        assert t @ nx > 0.0 and d_out @ nx > 0.0  # leaves outwards through the exit face
        sin_in = np.linalg.norm(np.cross(t, nx))
        sin_out = np.linalg.norm(np.cross(d_out, nx))
        assert sin_out == pytest.approx(N_ICE * sin_in, abs=ROUNDING_TOL)
        assert abs(np.cross(t, nx) @ d_out) < ROUNDING_TOL  # in the plane of incidence
        assert sin_in < 1.0 / N_ICE  # never emerges beyond the critical angle


# -- minimum deviation ---------------------------------------------------------------------------

def test_minimum_deviation_random_incidence():
    rng = np.random.default_rng(21)
    s = _random_unit(rng, 20000)
    res = trace_beams(1.0, N_ICE, s, max_internal=0, prune_tol=0.0)
    b = res.beams
    two = b.length == 2
    e, x = b.entry_face[two].astype(int), b.exit_face[two].astype(int)
    dev_deg = np.degrees(deviation_rad(s[b.source[two]], b.direction[two]))
    prism_e, prism_x = e < 6, x < 6
    wedge60 = prism_e & prism_x & (((e - x) % 6 == 2) | ((e - x) % 6 == 4))
    wedge90 = prism_e != prism_x
    for mask, apex_deg in ((wedge60, 60.0), (wedge90, 90.0)):
        d_min_deg = math.degrees(float(minimum_deviation_rad(math.radians(apex_deg), N_ICE)))
        assert mask.sum() > 1000
        assert dev_deg[mask].min() >= d_min_deg - 1e-9
        # the bound is reached: the caustic piles rays up at minimum deviation
        assert dev_deg[mask].min() < d_min_deg + 0.1


# -- external reflection, random orientation -------------------------------------------------

def test_external_reflection_random_orientation():
    # Uniform orientation = uniform incident direction; by D6h symmetry the half-sphere
    # z >= 0, 0 <= φ <= 30° suffices. Gauss–Legendre in (cos θ, φ), uniform in solid angle.
    x, wx = np.polynomial.legendre.leggauss(80)
    y, wy = np.polynomial.legendre.leggauss(16)
    m, p = np.meshgrid(0.5 * (x + 1.0), 0.5 * (y + 1.0) * math.radians(30.0), indexing="ij")
    weight = np.outer(wx, wy).ravel()
    s = direction_from_angles(np.arccos(m.ravel()), p.ravel())
    for aspect in (0.2, 1.0, 5.0):
        res = trace_beams(aspect, N_ICE, s, max_internal=0)
        b = res.beams
        ext = np.bincount(b.source[b.length == 1], weights=b.power[b.length == 1], minlength=len(s))
        mean = np.sum(weight * res.cross_section * ext) / np.sum(weight * res.cross_section)  # cross-section weighted
        assert mean == pytest.approx(0.06274, abs=EXT_REFL_TOL)


# -- in-plane entry limits ---------------------------------------------------------------------

def test_in_plane_60_degree_path_entry_limit_and_deviation_range():
    limit_deg = math.degrees(math.asin(N_ICE * math.sin(math.radians(60.0) - math.asin(1.0 / N_ICE))))
    assert limit_deg == pytest.approx(13.465, abs=DEG3_TOL)
    phi_deg = np.arange(-89.95, 90.0, 0.05)  # light perpendicular to the c-axis; |φ| = entry angle on face 0
    s = direction_from_angles(np.full(phi_deg.size, math.pi / 2), np.radians(phi_deg))
    res = trace_beams(0.3, N_ICE, s, max_internal=0, prune_tol=0.0)
    b = res.beams
    sel = (b.entry_face == 0) & (b.exit_face == 2) & (b.length == 2)
    entry_deg = phi_deg[b.source[sel]]
    assert sel.sum() > 100
    assert np.all(np.abs(entry_deg) >= limit_deg)
    assert np.min(np.abs(entry_deg)) < limit_deg + 0.05 + 1e-9  # switches on at the first step past it
    dev_deg = np.degrees(deviation_rad(s[b.source[sel]], b.direction[sel]))
    assert dev_deg.min() >= 21.839 - DEG3_TOL and dev_deg.max() <= 43.465 + DEG3_TOL
    assert dev_deg.min() < 21.839 + 0.01 and dev_deg.max() > 43.465 - 0.5  # both ends reached
    # light from φ < 0 enters face 0 towards face 2; exactly at the limit ± a hair:
    assert np.all(entry_deg < 0.0)
    hair_deg = 1e-4
    probe = direction_from_angles(np.full(2, math.pi / 2), -np.radians([limit_deg - hair_deg, limit_deg + hair_deg]))
    res2 = trace_beams(0.3, N_ICE, probe, max_internal=0, prune_tol=0.0)
    on = {(int(src), tuple(int(f) for f in path if f >= 0)) for src, path in zip(res2.beams.source, res2.beams.path)}
    assert (0, (0, 2)) not in on and (1, (0, 2)) in on


def test_in_plane_90_degree_path_entry_limit_and_deviation_range():
    limit_deg = math.degrees(math.asin(math.sqrt(N_ICE**2 - 1.0)))
    assert limit_deg == pytest.approx(57.80, abs=DEG2_TOL)
    theta_deg = np.arange(0.05, 90.0, 0.05)  # light in the plane of the c-axis and face 0's normal
    s = direction_from_angles(np.radians(theta_deg), np.zeros(theta_deg.size))
    res = trace_beams(0.2, N_ICE, s, max_internal=0, prune_tol=0.0)
    b = res.beams
    sel = (b.entry_face == 6) & (b.exit_face == 3) & (b.length == 2)
    entry_deg = theta_deg[b.source[sel]]  # entry angle on the top face = θ
    assert np.all(entry_deg >= limit_deg) and entry_deg.min() < limit_deg + 0.05 + 1e-9
    dev_deg = np.degrees(deviation_rad(s[b.source[sel]], b.direction[sel]))
    assert dev_deg.min() >= 45.733 - DEG3_TOL and dev_deg.max() <= 57.80 + DEG2_TOL
    assert dev_deg.min() < 45.733 + 0.01


# -- brute force: seeded entry-point count ---------------------------------------------------

def _brute_force(aspect, s, n_rays, max_internal, seed):
    """Geometric ray tracing of uniform random entry points; each ray carries the product of
    Fresnel factors along its path (deterministic splits). Returns per-path mean power per
    intercepted ray, its standard error and the path's direction; the internal power left after
    ``max_internal`` reflections (mean, standard error); the hit fraction of the sampling square."""
    rng = np.random.default_rng(seed)
    normals, offsets = NORMALS, _offsets(aspect)
    radius = math.sqrt(0.25 + aspect**2 / 4.0)  # circumscribed sphere
    e1 = np.cross(s, [0.3, 0.5, 0.7])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(s, e1)
    u = rng.uniform(-radius, radius, size=(n_rays, 2))
    x0 = 3.0 * s + u[:, :1] * e1 + u[:, 1:] * e2
    d = np.broadcast_to(-s, x0.shape)
    dn = d @ normals.T  # (R, 8)
    dist = (offsets - x0 @ normals.T) / np.where(dn != 0, dn, np.nan)
    with np.errstate(invalid="ignore"):
        t_in = np.nanmax(np.where(dn < 0, dist, -np.inf), axis=1)
        t_out = np.nanmin(np.where(dn > 0, dist, np.inf), axis=1)
    hit = t_in < t_out
    hit_fraction = hit.mean()
    x = x0[hit] + t_in[hit, None] * d[hit]
    entry = np.argmax(np.where(dn[hit] < 0, dist[hit], -np.inf), axis=1)
    n_hit = entry.size
    ray = np.arange(n_hit)
    cos_e = -dn[hit][ray, entry]
    r_ext = fresnel_reflectance(cos_e, N_ICE)
    records = [(entry + 1, r_ext, reflect(d[hit], normals[entry]))]
    t, _ = refract(d[hit], normals[entry], N_ICE)
    power = 1.0 - r_ext
    code = (entry + 1).astype(np.int64)
    for level in range(max_internal + 1):
        tn = t @ normals.T
        with np.errstate(divide="ignore", invalid="ignore"):
            dd = np.where(tn > 1e-12, (offsets - x @ normals.T) / tn, np.inf)
        j = np.argmin(dd, axis=1)
        x = x + dd[ray, j, None] * t
        cj = tn[ray, j]
        r_int = fresnel_reflectance(cj, 1.0 / N_ICE)
        code = code * 9 + (j + 1)
        out_dir, tir = refract(t, normals[j], 1.0 / N_ICE)
        records.append((code.copy(), np.where(tir, 0.0, power * (1.0 - r_int)), out_dir))
        power = power * r_int
        t = reflect(t, normals[j])
    truncated = (power.mean(), power.std() / math.sqrt(n_hit))
    result = {}
    for c, p, direc in records:
        keys, inv = np.unique(c, return_inverse=True)
        s1 = np.bincount(inv, weights=p)
        s2 = np.bincount(inv, weights=p * p)
        for k, key in enumerate(keys):
            mean = s1[k] / n_hit
            se = math.sqrt(max(s2[k] / n_hit - mean**2, 0.0) / n_hit)
            first = np.nonzero((inv == k) & (p > 0))[0]
            result[int(key)] = (mean, se, direc[first[0]] if first.size else None)
    return result, truncated, hit_fraction, radius, n_hit


@pytest.mark.parametrize("aspect, theta_deg, phi_deg", [(0.2, 70.0, 0.0), (2.0, 50.0, 17.0), (1.0, 85.0, 8.0), (5.0, 30.0, 25.0)])
def test_brute_force_entry_point_count(aspect, theta_deg, phi_deg):
    max_internal, n_rays = 2, 60000
    s = direction_from_angles(math.radians(theta_deg), math.radians(phi_deg))
    bf, bf_truncated, hit_fraction, radius, n_hit = _brute_force(aspect, s, n_rays, max_internal, seed=1234)
    res = trace_beams(aspect, N_ICE, s[None], max_internal=max_internal, prune_tol=0.0)
    b = res.beams
    exact = {}
    for code, p, direc in zip(b.code, b.power, b.direction):
        assert int(code) not in exact
        exact[int(code)] = (float(p), direc)
    # the hit fraction of the sampling square estimates the cross-section
    square = (2.0 * radius) ** 2
    se_area = square * math.sqrt(hit_fraction * (1.0 - hit_fraction) / n_rays)
    assert abs(hit_fraction * square - res.cross_section[0]) < N_SIGMA * se_area
    compared = 0
    for code in set(exact) | set(bf):
        p_exact = exact.get(code, (0.0, None))[0]
        mean, se, direc = bf.get(code, (0.0, 0.0, None))
        # a path the tracer has with power p is missed by every one of n_hit rays with
        # probability ~exp(-n_hit·p/p_ray): only paths below ~1/n_hit may be absent
        if se == 0.0:
            assert p_exact < 20.0 / n_hit, code
            continue
        assert abs(mean - p_exact) < N_SIGMA * se, (code, mean, p_exact, se)
        if p_exact > 0.0 and direc is not None:
            assert np.allclose(direc, exact[code][1], atol=1e-9)
        compared += 1
    assert compared >= 15
    assert abs(bf_truncated[0] - res.truncated[0]) < N_SIGMA * bf_truncated[1]


# -- path codes -----------------------------------------------------------------------------------

def _long_path_trace():
    # plates at θ 35°, φ 2.5° trap light for dozens of internal reflections
    s = direction_from_angles(np.radians([35.0, 60.0]), np.radians([2.5, 11.0]))
    return trace_beams(0.2, N_ICE, s, max_internal=24, prune_tol=0.0)


def test_path_codes_identify_paths():
    res = _long_path_trace()
    b = res.beams
    assert b.length.max() == 26
    paths = {(int(src), tuple(int(f) for f in row if f >= 0)) for src, row in zip(b.source, b.path)}
    codes = {(int(src), int(c)) for src, c in zip(b.source, b.code)}
    assert len(paths) == len(codes) == b.power.size  # one beam per path, distinct codes
    assert np.all(b.length == np.count_nonzero(b.path >= 0, axis=1))
    assert np.all(b.entry_face == b.path[:, 0])
    assert np.all(b.exit_face == b.path[np.arange(b.path.shape[0]), b.length - 1])


def _documented_code(row):
    value = 0
    for f in row:
        if f >= 0:
            value = value * 9 + int(f) + 1
    return value % beams_module.PATH_CODE_MODULUS if value >= 9**19 else value


def test_short_path_codes_are_base9_digits():
    res = _long_path_trace()
    b = res.beams
    short = b.length < 19
    assert short.sum() > 100
    assert all(int(c) == _documented_code(row) for c, row in zip(b.code[short], b.path[short]))


def test_long_path_codes_are_base9_digits_mod_prime():
    res = _long_path_trace()
    b = res.beams
    long_ = b.length >= 20
    assert long_.sum() > 100
    assert all(int(c) == _documented_code(row) for c, row in zip(b.code[long_], b.path[long_]))


# -- direction Jacobians -----------------------------------------------------------------------

@pytest.mark.parametrize("aspect", [0.2, 1.0, 5.0])
def test_direction_jacobians_vs_finite_differences(aspect):
    theta = np.radians([23.0, 47.0, 71.0, 88.0])
    phi = np.radians([7.0, 19.0, 13.0, 26.0])
    h = FD_STEP_RAD
    rows = [(theta, phi), (theta + h, phi), (theta - h, phi), (theta, phi + h), (theta, phi - h)]
    traces = [trace_beams(aspect, N_ICE, direction_from_angles(t, p), max_internal=3, prune_tol=0.0) for t, p in rows]
    maps = []
    for res in traces:
        b = res.beams
        maps.append({(int(src), int(c)): i for i, (src, c) in enumerate(zip(b.source, b.code))})
    base = traces[0].beams
    checked = 0
    for key, i in maps[0].items():
        if not all(key in m for m in maps[1:]):
            continue  # a path switching on or off within ±h
        d = [traces[k].beams.direction[maps[k][key]] for k in range(5)]
        fd_theta = (d[1] - d[2]) / (2 * h)
        fd_phi = (d[3] - d[4]) / (2 * h)
        assert np.allclose(base.jacobian[i, 0], fd_theta, atol=FD_TOL), key
        assert np.allclose(base.jacobian[i, 1], fd_phi, atol=FD_TOL), key
        checked += 1
    assert checked > 0.95 * len(maps[0])


def test_custom_tangents_give_directional_derivative():
    rng = np.random.default_rng(2)
    s = _random_unit(rng, 3)
    tangent = np.cross(s, [0.0, 0.0, 1.0])
    tangents = np.stack([tangent, np.cross(s, tangent)], axis=1)
    res = trace_beams(1.0, N_ICE, s, max_internal=1, tangents=tangents)
    h = FD_STEP_RAD
    plus = trace_beams(1.0, N_ICE, s + h * tangent, max_internal=1)
    minus = trace_beams(1.0, N_ICE, s - h * tangent, max_internal=1)
    for i in range(res.beams.power.size):
        key = (res.beams.source[i], res.beams.code[i])
        ip = np.nonzero((plus.beams.source == key[0]) & (plus.beams.code == key[1]))[0]
        im = np.nonzero((minus.beams.source == key[0]) & (minus.beams.code == key[1]))[0]
        if ip.size and im.size:
            # s ± h·tangent is renormalised by the tracer: the change is first order along the tangent
            fd = (plus.beams.direction[ip[0]] - minus.beams.direction[im[0]]) / (2 * h)
            assert np.allclose(res.beams.jacobian[i, 0], fd, atol=1e-6)


# -- trace_one ------------------------------------------------------------------------------------

def test_trace_one_matches_trace_beams():
    out = trace_one(0.2, N_ICE, 70.0, 0.0)
    assert set(out) == {"cross_section", "beams", "truncated", "pruned"}
    powers = [beam["power"] for beam in out["beams"]]
    assert powers == sorted(powers, reverse=True)
    assert sum(powers) + out["truncated"] + out["pruned"] == pytest.approx(1.0, abs=ENERGY_TOL)
    top3 = [beam for beam in out["beams"] if beam["path"] == [6, 3]]
    assert len(top3) == 1 and top3[0]["power"] == pytest.approx(0.068349, abs=FRAC5_TOL)


# -- bad input ------------------------------------------------------------------------------------

GOOD_S = np.array([[0.3, 0.2, 0.9]])


@pytest.mark.parametrize("kwargs, name", [
    (dict(crystal=-0.5), "aspect"),
    (dict(crystal=0.0), "aspect"),
    (dict(crystal=float("nan")), "aspect"),
    (dict(towards_light=[[float("nan"), 0.0, 1.0]]), "towards_light"),
    (dict(towards_light=[[0.0, 0.0, 0.0]]), "towards_light"),
    (dict(towards_light=[[1.0, 0.0]]), "towards_light"),
    (dict(refractive_index=0.9), "refractive_index"),
    (dict(refractive_index=float("nan")), "refractive_index"),
    (dict(max_internal=-1), "max_internal"),
    (dict(max_internal=2.5), "max_internal"),
    (dict(prune_tol=-1.0), "prune_tol"),
    (dict(remainder_tol=float("nan")), "remainder_tol"),
])
def test_bad_input_names_the_argument(kwargs, name):
    args = dict(crystal=1.0, refractive_index=N_ICE, towards_light=GOOD_S)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        trace_beams(args.pop("crystal"), args.pop("refractive_index"), args.pop("towards_light"), **args)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_bad_max_internal_non_finite_names_the_argument(bad):
    with pytest.raises(ValueError, match="max_internal"):
        trace_beams(1.0, N_ICE, GOOD_S, max_internal=bad)


@pytest.mark.parametrize("theta, phi, name", [(float("nan"), 0.0, "theta_deg"), (10.0, float("inf"), "phi_deg")])
def test_trace_one_bad_angles_name_the_argument(theta, phi, name):
    with pytest.raises(ValueError, match=name):
        trace_one(1.0, N_ICE, theta, phi)


# -- batching and clipping internals -----------------------------------------------------------

@pytest.mark.parametrize("aspect", [0.2, 1.0, 3.0])
def test_hits_in_runs_give_the_same_bits_as_one_pass(monkeypatch, aspect):
    """Every (beam, face) pair is settled on its own: finding a level's hits in runs of a few
    beams gives bit for bit the beams of one pass over all (exact equality, no tolerance)."""
    rng = np.random.default_rng(7)
    s = rng.normal(size=(400, 3))
    monkeypatch.setattr(beams_module, "HIT_CHUNK_BEAMS", 10**9)
    one = trace_beams(aspect, N_ICE, s, max_internal=9, prune_tol=1e-7)
    monkeypatch.setattr(beams_module, "HIT_CHUNK_BEAMS", 37)
    runs = trace_beams(aspect, N_ICE, s, max_internal=9, prune_tol=1e-7)
    for name in ("source", "direction", "power", "path", "jacobian", "code", "length", "entry_face", "exit_face"):
        assert np.array_equal(getattr(one.beams, name), getattr(runs.beams, name)), name
    for name in ("cross_section", "truncated", "pruned"):
        assert np.array_equal(getattr(one, name), getattr(runs, name)), name


def _random_convex(rng, n_poly, n_vert, width):
    """Padded vertex-major convex polygons: ``n_vert`` sorted angles on ellipses, counter-
    clockwise, slots past ``n_vert`` repeating vertex 0."""
    ang = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=(n_vert, n_poly)), axis=0)
    ax, ay = rng.uniform(0.5, 2.0, size=(2, n_poly))
    x = np.empty((width, n_poly))
    y = np.empty((width, n_poly))
    x[:n_vert] = ax * np.cos(ang)
    y[:n_vert] = ay * np.sin(ang)
    x[n_vert:] = x[0]
    y[n_vert:] = y[0]
    return x, y


@pytest.mark.parametrize("n_vert, width", [(3, 3), (5, 8), (7, 7), (12, 12), (6, 15), (14, 14)])
def test_clip_of_straddling_polygons_matches_general_sutherland_hodgman(n_vert, width):
    """The fast clip (inside run found from the slot pattern, by table up to 12 slots and by
    np.nonzero beyond) against the general Sutherland–Hodgman clip of the same polygons by
    lines through them: the same vertex counts, the same vertices up to a cyclic rotation,
    the same areas to rounding."""
    from halo_addon.core import polygon

    rng = np.random.default_rng(n_vert * 100 + width)
    n_poly = 500
    x, y = _random_convex(rng, n_poly, n_vert, width)
    count = np.full(n_poly, n_vert)
    # A line through each polygon's interior: f = c·(x, y) − d with d between the extremes.
    c = rng.normal(size=(2, n_poly))
    proj = c[0] * x + c[1] * y
    d = rng.uniform(proj.min(axis=0), proj.max(axis=0))
    f = proj - d
    straddle = (f.max(axis=0) > 0.0) & (f.min(axis=0) <= 0.0)
    cols = np.nonzero(straddle)[0]
    ox, oy, oc = polygon._clip_straddling(x, y, cols, count[cols], f[:, cols])
    gx, gy, gc = polygon._sutherland_hodgman(x[:, cols], y[:, cols], count[cols], f[:, cols])
    assert np.array_equal(oc, gc)
    assert np.allclose(polygon.polygon_area_2d(ox, oy), polygon.polygon_area_2d(gx, gy), rtol=0, atol=ROUNDING_TOL)
    for i in range(0, cols.size, 7):
        a = {(round(float(px), 12), round(float(py), 12)) for px, py in zip(ox[:oc[i], i], oy[:oc[i], i])}
        b = {(round(float(px), 12), round(float(py), 12)) for px, py in zip(gx[:gc[i], i], gy[:gc[i], i])}
        assert a == b


@pytest.mark.parametrize("aspect", [0.2, 1.0, 3.0])
@pytest.mark.parametrize("max_internal", [None, 3])
def test_joint_tails_give_the_bits_of_each_block_alone(aspect, max_internal):
    """trace_blocks traces the deep tails of several blocks in one batch per level: every
    array of every block equals trace_beams of that block alone, bit for bit, whether the
    blocks join the pool from level 0 on (tail_beams huge), late, or never (tail_beams 1).
    Blocks of one and two directions take BLAS's matrix-vector path when alone."""
    from halo_addon.core.beams import trace_blocks

    rng = np.random.default_rng(11)
    blocks = [rng.normal(size=(m, 3)) for m in (1, 2, 40, 300, 1, 150)]
    alone = [trace_beams(aspect, N_ICE, s, max_internal=max_internal, prune_tol=1e-5, keep_paths=False)
             for s in blocks]
    for tail_beams in (10**9, 400, 1):
        joint = trace_blocks(aspect, N_ICE, ((s, None) for s in blocks), max_internal=max_internal,
                             prune_tol=1e-5, tail_beams=tail_beams)
        assert len(joint) == len(blocks)
        for one, got in zip(alone, joint):
            for name in ("source", "direction", "power", "jacobian", "code", "length", "entry_face", "exit_face"):
                assert np.array_equal(getattr(one.beams, name), getattr(got.beams, name)), (tail_beams, name)
            for name in ("cross_section", "truncated", "pruned"):
                assert np.array_equal(getattr(one, name), getattr(got, name)), (tail_beams, name)
            assert one.internal_reflections == got.internal_reflections
    # float32 exits (a bake's): the float64 ones rounded, everything else unchanged.
    narrow = trace_blocks(aspect, N_ICE, ((s, None) for s in blocks), max_internal=max_internal,
                          prune_tol=1e-5, tail_beams=400, exit_dtype=np.float32)
    for one, got in zip(alone, narrow):
        for name in ("direction", "jacobian"):
            assert getattr(got.beams, name).dtype == np.float32 and getattr(got.beams, name).flags.c_contiguous
            assert np.array_equal(getattr(one.beams, name).astype(np.float32), getattr(got.beams, name)), name
        for name in ("source", "power", "code", "length", "entry_face", "exit_face"):
            assert np.array_equal(getattr(one.beams, name), getattr(got.beams, name)), name


#: Nodes of the 0.25° table grids (n = 1.31, prune 1e-5) whose untraced remainder exceeded the
#: 0.1 % rule under the former cap of 60 internal reflections (1218, 779 and 694 of 43 681
#: nodes for aspects 0.2, 1, 3; all at φ ≤ 1.25°, θ from 32° to 90°: light that total internal
#: reflection keeps circulating near the hexagon's periodic orbits). Found by baking those
#: tables with that cap; per aspect the three worst nodes (up to 0.78 % untraced) and three
#: drawn at random from the rest. (θ, φ) in degrees.
_SLOW_TO_LEAVE_DEG = {
    0.2: [(87.5, 0.75), (87.25, 0.75), (87.0, 0.75), (55.75, 0.75), (61.0, 0.75), (78.5, 1.0)],
    1.0: [(78.25, 0.75), (77.75, 0.75), (78.0, 0.75), (37.75, 1.25), (58.5, 0.5), (34.0, 0.5)],
    3.0: [(72.25, 0.75), (71.75, 0.75), (72.0, 0.75), (33.75, 0.5), (32.5, 0.75), (56.25, 0.25)],
}
#: The table's pruning threshold (table3d.TABLE_PRUNE_TOL), under which those nodes were found.
TABLE_PRUNE = 1e-5


@pytest.mark.parametrize("aspect", sorted(_SLOW_TO_LEAVE_DEG))
def test_default_rule_traces_light_circulating_by_tir_below_the_remainder_tol(aspect):
    """DESIGN §1: by default every direction is traced until its untraced remainder is below
    0.1 % — also where the light leaves slowly (above). 60 internal reflections leave more
    than that there (the case is a real one); the default stays inside its safety cap, and
    the bookkeeping still closes."""
    theta, phi = np.radians(np.array(_SLOW_TO_LEAVE_DEG[aspect])).T
    s = direction_from_angles(theta, phi)
    capped = trace_beams(aspect, N_ICE, s, max_internal=60, prune_tol=TABLE_PRUNE, keep_paths=False)
    assert np.all(capped.truncated > DEFAULT_REMAINDER_TOL)
    res = trace_beams(aspect, N_ICE, s, prune_tol=TABLE_PRUNE, keep_paths=False)
    assert np.all(res.truncated < DEFAULT_REMAINDER_TOL)
    assert res.internal_reflections <= ADAPTIVE_MAX_INTERNAL
    assert np.max(np.abs(res.energy_residual())) < ENERGY_TOL


@pytest.mark.parametrize("n_dir", [5, 40000])
def test_beam_sort_is_lexsort_and_ranks_are_unique_inverse(n_dir):
    """_sort_beams (two stable sorts, the second a 16-bit radix sort below 2¹⁵ directions)
    orders beams exactly as np.lexsort((code, source)), ties in both keys included, and its
    code ranks are np.unique's inverse of the sorted codes; a traced result carries them."""
    rng = np.random.default_rng(5)
    source = rng.integers(0, n_dir, size=3000)
    code = rng.integers(0, 40, size=3000) * (1 << 40) + rng.integers(0, 3, size=3000)
    order, codes, index = beams_module._sort_beams(source, code, n_dir)
    assert np.array_equal(order, np.lexsort((code, source)))
    ref_codes, ref_index = np.unique(code[order], return_inverse=True)
    assert np.array_equal(codes, ref_codes) and np.array_equal(index, ref_index)
    res = trace_beams(1.0, N_ICE, rng.normal(size=(30, 3)), keep_paths=False)
    assert np.array_equal(res.path_codes[res.path_index], res.beams.code)
    assert np.all(np.diff(res.path_codes) > 0)
