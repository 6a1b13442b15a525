"""Exact exit directions (halo_addon.core.exit_geometry and the lattice's float32 copy of it).

Checked against the tracer at incidences off the table's nodes (an independent computation:
polygon clipping with its own refraction code), against whole tables at their nodes, and
against the closed-form minimum deviation of the 60° and 90° wedges.
"""

import math

import numpy as np
import pytest

from halo_addon.core import exit_geometry as xg
from halo_addon.core import render_table
from halo_addon.core.beams import direction_from_angles, trace_beams
from halo_addon.core.crystal import HexPrism
from halo_addon.core.render_table import TableQuality
from halo_addon.core.table3d import TableSpec
from render_cache import shared_table_cache  # noqa: F401  (fixture)

N_ICE = 1.31
#: Both sides compute the same closed form in float64 (the tracer by its own route: beam
#: polygons carried face to face, refraction by optics.refract): agreement to rounding.
FLOAT64_TOL = 1e-9
#: The table stores directions as float32 (rounding 6e-8 per component).
STORED_TOL = 2e-7
#: The renderer's float32 evaluation against the float64 one: a few float32 roundings through
#: two refractions whose factor n·|∂e/∂t| stays below ~10 away from grazing exits.
FLOAT32_TOL = 2e-5


def test_d6h_is_a_group_and_face_reflections_are_its_mirrors():
    assert xg.D6H.shape == (24, 3, 3)
    for m in xg.D6H:
        np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    # closure and the product table
    for i in range(24):
        for j in range(24):
            np.testing.assert_allclose(xg.D6H[i] @ xg.D6H[j], xg.D6H[xg.PRODUCT[i, j]], atol=1e-12)
    normals = HexPrism(1.0).normals
    for f, r in enumerate(xg.FACE_REFLECTION):
        np.testing.assert_allclose(xg.D6H[r], np.eye(3) - 2.0 * np.outer(normals[f], normals[f]), atol=1e-12)
        assert xg.PRODUCT[r, r] == 0  # an involution: R·R = identity (index 0)
    # opposite prism faces and the two basal faces lie in parallel planes: one mirror each
    assert all(xg.FACE_REFLECTION[f] == xg.FACE_REFLECTION[f + 3] for f in range(3))
    assert xg.FACE_REFLECTION[6] == xg.FACE_REFLECTION[7]


def _path_code(faces):
    code = 0
    for f in faces:
        code = 9 * code + f + 1
    return code


def test_decoding_a_path_multiplies_its_internal_reflections():
    rng = np.random.default_rng(3)
    paths = [list(rng.integers(0, 8, size=L)) for L in (1, 2, 3, 5, 8, 13, 19) for _ in range(20)]
    codes = np.array([_path_code(p) for p in paths], dtype=np.int64)
    lengths = np.array([len(p) for p in paths])
    g = xg.decode_internal_faces(codes, lengths)
    normals = HexPrism(1.0).normals
    for p, gi in zip(paths, g):
        if len(p) == 1:
            expected = -(np.eye(3) - 2.0 * np.outer(normals[p[0]], normals[p[0]]))
        else:
            expected = np.eye(3)
            for f in p[1:-1]:  # the first internal reflection acts first
                expected = (np.eye(3) - 2.0 * np.outer(normals[f], normals[f])) @ expected
        np.testing.assert_allclose(xg.D6H[gi], expected, atol=1e-12)


@pytest.mark.parametrize("aspect", [0.2, 2.0])
def test_exact_exits_match_the_tracer_off_the_nodes(aspect):
    """Trace at random incidences, then rebuild every beam's direction from its path alone."""
    rng = np.random.default_rng(11)
    theta = np.arccos(rng.uniform(0.0, 1.0, 60))
    phi = rng.uniform(0.0, math.radians(30.0), 60)
    s = direction_from_angles(theta, phi)
    res = trace_beams(HexPrism(aspect), N_ICE, s, max_internal=12, keep_paths=True)
    b = res.beams
    short = b.length <= xg.EXACT_CODE_FACES
    g = xg.decode_internal_faces(b.code[short], b.length[short])
    e, valid = xg.exit_directions(s[b.source[short]], g, b.entry_face[short], b.exit_face[short],
                                  b.length[short], N_ICE, HexPrism(aspect))
    assert valid.all()  # every traced beam exists there
    assert short.sum() > 1000
    np.testing.assert_allclose(e, b.direction[short], atol=FLOAT64_TOL)


@pytest.mark.parametrize("aspect", [0.2, 2.0])
def test_every_beam_of_a_table_gets_an_element_reproducing_its_direction(shared_table_cache, aspect):
    table, _ = shared_table_cache.get(TableSpec(aspect, N_ICE, 2.0))
    g, exact = xg.beam_group_elements(table)
    assert exact.all()
    e, valid = xg.exit_directions(table.node_directions()[table.node], g, table.entry_face, table.exit_face,
                                  table.length, N_ICE, HexPrism(aspect))
    assert valid.all()
    np.testing.assert_allclose(e, table.direction, atol=STORED_TOL)
    # the paths too long for exact codes were fitted, and there are some
    assert (table.length > xg.EXACT_CODE_FACES).any()


@pytest.mark.parametrize("apex_deg, entry, exit_", [(60.0, 0, 2), (90.0, 0, 7)])
def test_wedge_minimum_deviation_is_the_closed_form(apex_deg, entry, exit_):
    """known_values.md: D_min = 2 asin(n sin(A/2)) − A (60°: 21.839°, 90°: 45.733°)."""
    n = N_ICE
    crystal = HexPrism(1.0)
    if apex_deg == 60.0:
        # rays ⊥ the c-axis through faces 0 and 2 (normals at 0° and 120°)
        phi = np.radians(np.linspace(-60.0, 60.0, 200001))
        s = direction_from_angles(np.full(phi.size, math.pi / 2.0), phi)
    else:
        # in at prism face 0, out at the bottom basal face: rays in their common normal plane
        theta = np.radians(np.linspace(1.0, 89.0, 200001))
        s = direction_from_angles(theta, np.zeros(theta.size))
    m = s.shape[0]
    e, valid = xg.exit_directions(s, np.zeros(m, dtype=np.int8), np.full(m, entry), np.full(m, exit_),
                                  np.full(m, 2), n, crystal)
    deviation = np.degrees(np.arccos(np.clip(-np.einsum("bk,bk->b", e, s), -1.0, 1.0)))
    d_min = math.degrees(2.0 * math.asin(n * math.sin(math.radians(apex_deg) / 2.0))) - apex_deg
    assert deviation[valid].min() == pytest.approx(d_min, abs=1e-5)
    assert d_min == pytest.approx({60.0: 21.839, 90.0: 45.733}[apex_deg], abs=1e-3)


def test_the_renderers_float32_exits_agree_with_the_reference(shared_table_cache):
    table, _ = shared_table_cache.get(TableSpec(2.0, N_ICE, 2.0))
    keep = render_table._beam_mask(table, None)
    tiers, packed, keys = render_table._tiers(table, keep, render_table.EXACT_TIERS, layout="exact")
    assert packed.shape == (3, int(keep.sum())) and packed.dtype == np.float32 and keys.shape == (int(keep.sum()),)
    beam_rows = np.flatnonzero(keep)
    rng = np.random.default_rng(5)
    pick = rng.integers(0, beam_rows.size, 20000)
    # the renderer's gather: power rows from the packed columns, geometry by key from the lookup
    columns = render_table._gather_beams(packed, keys, pick)
    assert columns.shape == (15, pick.size) and columns.dtype == np.float32
    np.testing.assert_array_equal(columns[:3], packed[:, pick])
    rows = beam_rows[pick]
    # incidences anywhere in each beam's cell
    k = table.node[rows]
    n_phi = table.phi_rad.size
    theta = table.theta_rad[k // n_phi] + rng.uniform(-0.5, 0.5, rows.size) * table.d_theta_rad
    phi = table.phi_rad[k % n_phi] + rng.uniform(-0.5, 0.5, rows.size) * table.d_phi_rad
    theta, phi = np.clip(theta, 0.0, math.pi / 2.0), np.clip(phi, 0.0, math.pi / 6.0)
    s = direction_from_angles(theta, phi)
    orient = np.zeros((render_table._ORIENT_ROWS, rows.size), dtype=np.float32)
    orient[render_table._SD] = s.T
    got, valid32 = render_table._exact_exits(orient, columns, np.float32(N_ICE))
    g, _ = xg.beam_group_elements(table)
    want, valid64 = xg.exit_directions(s, g[rows], table.entry_face[rows], table.exit_face[rows],
                                       table.length[rows], N_ICE, HexPrism(2.0))
    both = valid32 & valid64
    assert np.mean(valid32 == valid64) > 0.999  # disagreements only at the TIR edge itself
    # away from grazing exits (|e·n_x| small magnifies rounding), float32 rounding only
    nx = HexPrism(2.0).normals[table.exit_face[rows]]
    steep = both & ((np.abs(np.einsum("bk,bk->b", want, nx)) > 0.05) | (table.length[rows] == 1))
    assert steep.mean() > 0.9
    np.testing.assert_allclose(got.T[steep], want[steep], atol=FLOAT32_TOL)


def test_exit_model_is_checked():
    with pytest.raises(ValueError, match="exit_model"):
        TableQuality("t", 1.0, 1 << 10, exit_model="cubic")
