"""The orientation lattice of the ``table`` method as a randomised quasi-Monte Carlo rule
(render_table.lattice_seeds, core.lattice).

Renders on different lattice offsets (the copies the noise probes make) must be independent
replicates: then their difference measures the lattice noise. With consecutive segments of one
unshifted sequence they were correlated (S6: copies 1.7% apart while both were 3.6% from a
converged map); for independent replicates ``E|a − b| ≥ E|a − T|`` (Jensen), about √2 times
it where the noise is Gaussian, about equal where pixels see few samples. The wavelengths of
one call share one lattice with a wavelength coordinate, each taking its bin.
"""

import math

import numpy as np
import pytest

from halo_addon.core.ice import refractive_index_Warren2008
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality, lattice_seeds, render_table
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from render_cache import shared_table_cache  # noqa: F401  (autouse fixture)

#: Small maps and a coarse table keep this fast; the property does not depend on them.
SIZE = (360, 180)
TABLE_DEG = 2.0
#: Orientations per index (render_table's per-index floor is 2^15: every call here gets it).
PER_INDEX = 1 << 15
#: Lower bound of E|a − b| / E|a − T| for independent replicates: 1 for sparse pixels, √2 for
#: Gaussian noise; T is itself a 4×-larger lattice (its own noise about
#: half of a's, so |a − T| reads up to ~1.1× a's error); correlated copies gave 0.47.
REPLICATE_RATIO_MIN = 0.8

COLUMNS = Scene(Sun(math.radians(25.0)), (Population(2.0, Orientation("column", tilt_sigma_rad=math.radians(1.0))),),
                Optics(refractive_index=1.31))


def _l1(a, b):
    return float(np.abs(a - b).sum() / np.abs(b).sum())


def test_lattice_seeds_are_seeded_and_distinct():
    a, b = lattice_seeds(0), lattice_seeds(1)
    assert np.array_equal(a, lattice_seeds(0))  # deterministic renders
    assert not np.array_equal(a, b)
    assert a.shape == (3,) and a.dtype == np.uint32 and lattice_seeds(7, dims=5).shape == (5,)


def test_the_wavelengths_of_a_call_partition_one_joint_lattice(shared_table_cache, monkeypatch):
    """A spectral call's wavelengths take disjoint bins of one lattice (its last coordinate)
    that together are all its points, each about 1/L of them; the bins of one index are the
    same orientations whatever the refractive index (only the bin number picks them)."""
    from halo_addon.core import orientation
    from halo_addon.core import render_table as rt

    taken = []
    real = orientation.rotations_from_unit_cube

    def spy(law, u):  # _render_oriented imports it at call time, so it finds the spy
        taken.append(u.copy())
        return real(law, u)

    monkeypatch.setattr(orientation, "rotations_from_unit_cube", spy)
    sphere = EquirectProjection(*SIZE)
    L = 3
    q = TableQuality("t", TABLE_DEG, L * PER_INDEX)
    render_table(COLUMNS, sphere, [1.31, 1.312, 1.314], quality=q, cache=shared_table_cache)
    points = taken
    assert len(points) == L  # one chunk per wavelength at this size
    counts = [p.shape[0] for p in points]
    assert sum(counts) == L * PER_INDEX
    assert max(abs(c - PER_INDEX) for c in counts) < 0.01 * PER_INDEX  # the bins are balanced
    full = rt.scrambled_sobol(0, L * PER_INDEX, 4, lattice_seeds(0, 4))[:, :3]
    union = np.concatenate(points)
    order = np.lexsort(union.T)
    np.testing.assert_array_equal(union[order], full[np.lexsort(full.T)])


def test_calls_with_different_lattice_offsets_are_independent_replicates(shared_table_cache):
    """Two spectral renders on lattice offsets 0 and 1: their difference is at least about each
    one's error against a 4× larger lattice (offset 100)."""
    n_values = refractive_index_Warren2008(np.array([450.0, 620.0]))
    sphere = EquirectProjection(*SIZE)
    L = n_values.size

    def render(offset, scale):
        q = TableQuality("t", TABLE_DEG, scale * L * PER_INDEX, lattice_offset=offset)
        return render_table(COLUMNS, sphere, n_values, quality=q, cache=shared_table_cache).maps.sum(axis=0)

    a, b, t = render(0, 1), render(1, 1), render(100, 4)
    assert _l1(a, b) >= REPLICATE_RATIO_MIN * _l1(a, t), (_l1(a, b), _l1(a, t))
    assert _l1(a, b) >= REPLICATE_RATIO_MIN * _l1(b, t), (_l1(a, b), _l1(b, t))
    with pytest.raises(ValueError, match="lattice_offset"):
        TableQuality("t", TABLE_DEG, PER_INDEX, lattice_offset=-1)


def test_a_plan_above_its_tolerance_says_so():
    """The one benchmarked plan that cannot meet its tolerance within the caps (S6 anthelic at
    2%: 4.1% predicted at 2^22 orientations) tells the user instead of printing a bare figure."""
    from halo_addon.blender.gather import describe_plan
    from halo_addon.core.auto import AutoPlan

    capped = AutoPlan(1360, 680, 0.26, 1.0, 1 << 22, 32, 0.02, 0.041, 0.0001)
    assert "above the 2% tolerance" in describe_plan(capped, True)
    within = AutoPlan(1360, 680, 0.26, 1.0, 1 << 17, 1, 0.02, 0.015, 0.0)
    assert "above" not in describe_plan(within, False)


def test_splat_accumulation_is_the_same_without_numpys_fast_ufunc_at(monkeypatch, shared_table_cache):
    """The bincount fallback (numpy < 1.25) gives the ufunc.at map to rounding."""
    from halo_addon.core import render_table as rt

    sphere = EquirectProjection(*SIZE)
    q = TableQuality("t", TABLE_DEG, PER_INDEX)
    fast = render_table(COLUMNS, sphere, [1.31], quality=q, cache=shared_table_cache).maps[0]
    monkeypatch.setattr(rt, "_FAST_UFUNC_AT", False)
    slow = render_table(COLUMNS, sphere, [1.31], quality=q, cache=shared_table_cache).maps[0]
    np.testing.assert_allclose(slow, fast, rtol=1e-5, atol=1e-7 * float(fast.max()))  # float32 maps


def test_a_spectral_pinhole_render_still_samples_the_solar_disk(shared_table_cache, monkeypatch):
    """Off equirect the sun's disk is two lattice coordinates; the wavelength's comes after them."""
    from halo_addon.core import render_table as rt
    from halo_addon.core.projection import PinholeProjection

    seen = []
    real = rt._jitter_sun

    def spy(s_world, disk, u1, u2):
        seen.append((u1.copy(), u2.copy()))
        return real(s_world, disk, u1, u2)

    monkeypatch.setattr(rt, "_jitter_sun", spy)
    s = COLUMNS.sun
    view = PinholeProjection(np.array([0.0, math.cos(s.elevation_rad), math.sin(s.elevation_rad)]),
                             np.array([0.0, 0.0, 1.0]), math.radians(60.0), 64, 48)
    render_table(COLUMNS, view, [1.31, 1.312], quality=TableQuality("t", TABLE_DEG, 2 * PER_INDEX),
                 cache=shared_table_cache)
    assert len(seen) == 2  # one chunk per wavelength, each jittered
    for u1, u2 in seen:  # the disk coordinates are uniform, not the wavelength's bin
        assert u1.min() < 0.05 and u1.max() > 0.95 and u2.min() < 0.05 and u2.max() > 0.95


def test_wavelength_edges_give_shares_by_weight_with_a_floor():
    """Neyman allocation: wavelength l's share ∝ ‖mix[l]‖₂, each at least the floor's fraction of
    an equal share, on dyadic edges (each bin a union of elementary intervals)."""
    from halo_addon.core.render_table import WAVELENGTH_EDGE_BITS, lattice_wavelength_edges

    mix = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 10.0]])  # norms 5, 0, 1, 10
    floor = 0.25
    edges = np.array(lattice_wavelength_edges(mix, floor))
    units = 1 << WAVELENGTH_EDGE_BITS
    assert edges[0] == 0.0 and edges[-1] == 1.0 and np.all(np.diff(edges) > 0.0)
    np.testing.assert_array_equal(edges * units, np.rint(edges * units))  # dyadic
    want = floor / 4 + (1.0 - floor) * np.array([5.0, 0.0, 1.0, 10.0]) / 16.0
    np.testing.assert_allclose(np.diff(edges), want, atol=1.0 / units)  # rounding to the edge grid
    assert np.diff(edges)[1] >= floor / 4 - 1.0 / units  # a weightless wavelength keeps its floor
    np.testing.assert_allclose(np.diff(lattice_wavelength_edges(np.zeros((4, 3)))), 0.25)  # no weights: equal
    for bad in (dict(mix=np.full((2, 3), np.nan)), dict(mix=np.ones(3)), dict(mix=mix, floor=0.0)):
        with pytest.raises(ValueError):
            lattice_wavelength_edges(**bad)


def test_mixed_wavelengths_take_the_lattice_points_of_their_shares(monkeypatch):
    """With ``mix`` each wavelength takes the points of its bin between the edges: exactly its
    share of a run whose length is a multiple of the edge grid (every elementary interval of
    one Sobol' coordinate holds its exact share), all of them together the whole lattice."""
    from halo_addon.core import orientation
    from halo_addon.core import render_table as rt

    taken = []
    real = orientation.rotations_from_unit_cube

    def spy(law, u):
        taken.append(u.shape[0])
        return real(law, u)

    monkeypatch.setattr(orientation, "rotations_from_unit_cube", spy)
    mix = np.array([[1.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.2]])
    n_values = [1.31, 1.312, 1.314]
    q = TableQuality("t", TABLE_DEG, 3 * PER_INDEX)
    result = render_table(COLUMNS, EquirectProjection(*SIZE), n_values, quality=q, mix=mix, threads=1)  # in order
    shares = np.diff(rt.lattice_wavelength_edges(mix))
    assert result.info["lattice_wavelength_shares"] == pytest.approx(list(shares))
    np.testing.assert_array_equal(taken, np.rint(shares * 3 * PER_INDEX).astype(int))  # one chunk each


def test_weighted_shares_lower_the_mixed_noise_without_bias():
    """Spectral columns mixed to sRGB: two independent replicates differ less with the weighted
    shares than with equal ones — the channels' variance ratio Σ_l a² / n_l predicted from the
    weights — and the weighted render stays within replicate noise of a 4× larger equal-share
    lattice (no bias from the unequal bins)."""
    from halo_addon.core.render_table import lattice_wavelength_edges
    from halo_addon.core.spectrum import spectral_rgb_weights

    wavelengths = np.linspace(400.0, 700.0, 8)
    mix = np.asarray(spectral_rgb_weights(wavelengths), dtype=float)
    n_values = refractive_index_Warren2008(wavelengths)
    sphere = EquirectProjection(*SIZE)
    scene = Scene(COLUMNS.sun, COLUMNS.populations, Optics(None, tuple(wavelengths)))
    L = n_values.size

    def render(offset, floor, scale=1):
        q = TableQuality("t", TABLE_DEG, scale * L * PER_INDEX, lattice_offset=offset, wavelength_share_floor=floor)
        return render_table(scene, sphere, n_values, quality=q, mix=mix).maps

    equal = _l1(render(0, 1.0), render(1, 1.0))
    weighted_a = render(0, 0.25)
    weighted = _l1(weighted_a, render(1, 0.25))
    share = np.diff(lattice_wavelength_edges(mix, 0.25))
    predicted = math.sqrt(np.mean([(mix[:, c] ** 2 / (share * L)).sum() / (mix[:, c] ** 2).sum() for c in range(3)]))
    print(f"replicate L1: equal shares {equal:.4f}, weighted {weighted:.4f} (ratio {weighted / equal:.3f}, "
          f"predicted noise ratio {predicted:.3f})")
    assert weighted / equal < 0.5 * (1.0 + predicted)  # at least half the predicted gain
    truth = render(100, 1.0, scale=4)
    assert _l1(weighted_a, truth) <= BIAS_RATIO_MAX * weighted


#: A weighted render's distance to a 4×-larger equal-share lattice, in units of the replicate
#: difference: ~1/√2 for unbiased Gaussian noise (plus the larger lattice's own half); 1 allows it.
BIAS_RATIO_MAX = 1.0
