"""The orientation lattice of the ``table`` method as a randomised quasi-Monte Carlo rule
(render_table.lattice_shift).

Two indices of one render call (two wavelengths, or the two copies the noise probes pass) must
be independent replicates: then their difference measures the lattice noise. With consecutive
segments of one unshifted sequence they were correlated (S6: copies 1.7% apart while both were
3.6% from a converged map); for independent replicates ``E|a − b| ≥ E|a − T|`` (Jensen), about
√2 times it where the noise is Gaussian, about equal where pixels see few samples.
"""

import math

import numpy as np
import pytest

from halo_addon.core.ice import refractive_index_Warren2008
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality, lattice_shift, render_table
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


def test_lattice_shifts_are_seeded_distinct_and_in_the_unit_cube():
    a, b = lattice_shift(0), lattice_shift(1)
    assert np.array_equal(a, lattice_shift(0))  # deterministic renders
    assert not np.allclose(a, b)
    assert a.shape == (3,) and lattice_shift(7, dims=5).shape == (5,)
    assert np.all((a >= 0.0) & (a < 1.0))


def test_lattice_offset_gives_the_copy_of_a_multi_index_call(shared_table_cache):
    """Index l of a call and index 0 of a call with ``lattice_offset = l`` are the same render."""
    sphere = EquirectProjection(*SIZE)
    q = TableQuality("t", TABLE_DEG, 2 * PER_INDEX)
    both = render_table(COLUMNS, sphere, [1.31, 1.31], quality=q, cache=shared_table_cache).maps
    second = render_table(COLUMNS, sphere, [1.31], quality=TableQuality("t", TABLE_DEG, PER_INDEX, lattice_offset=1),
                          cache=shared_table_cache).maps[0]
    np.testing.assert_array_equal(both[1], second)
    assert _l1(both[0], both[1]) > 0.0  # the copies differ: their own shifts
    with pytest.raises(ValueError, match="lattice_offset"):
        TableQuality("t", TABLE_DEG, PER_INDEX, lattice_offset=-1)


def test_wavelength_copies_are_independent_replicates(shared_table_cache):
    """A spectral call's wavelengths, and a second copy of them, on lattices of their own: the
    copies' difference is at least about each copy's error against a 4× larger lattice."""
    n_values = refractive_index_Warren2008(np.array([450.0, 620.0]))
    sphere = EquirectProjection(*SIZE)
    L = n_values.size
    copies = render_table(COLUMNS, sphere, np.concatenate([n_values, n_values]),
                          quality=TableQuality("t", TABLE_DEG, 2 * L * PER_INDEX), cache=shared_table_cache).maps
    ref = render_table(COLUMNS, sphere, n_values, quality=TableQuality("ref", TABLE_DEG, 4 * L * PER_INDEX,
                       lattice_offset=100), cache=shared_table_cache).maps
    a, b, t = copies[:L].sum(axis=0), copies[L:].sum(axis=0), ref.sum(axis=0)
    assert _l1(a, b) >= REPLICATE_RATIO_MIN * _l1(a, t), (_l1(a, b), _l1(a, t))
    assert _l1(a, b) >= REPLICATE_RATIO_MIN * _l1(b, t), (_l1(a, b), _l1(b, t))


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
