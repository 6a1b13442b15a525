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
