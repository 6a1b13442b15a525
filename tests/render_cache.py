"""Shared by the renderer test modules: a table cache (imported as a fixture by each) and the
tables' own energy book-keeping averaged over an orientation law."""

import os

import numpy as np
import pytest

from halo_addon.core import render_table
from halo_addon.core.crystal import HexPrism
from halo_addon.core.orientation import sample_rotations
from halo_addon.core.table3d import TableCache, reduce_to_domain


@pytest.fixture(scope="module", autouse=True)
def shared_table_cache(tmp_path_factory):
    """One on-disk table cache for the whole session (the renderer test files use it).

    ``HALO_TEST_TABLE_DIR`` keeps the tables between sessions (for working on the tests).
    """
    root = os.environ.get("HALO_TEST_TABLE_DIR") or str(tmp_path_factory.getbasetemp() / "halo_tables")
    cache = TableCache(root)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(render_table, "_DEFAULT_CACHE", cache)
        yield cache


def bookkeeping(table, pop, sun_world, n_samples=200_000, seed=5):
    """1 − truncated − pruned, averaged over the law with cross-section weights (the core's own
    per-direction book-keeping; oriented laws by Monte Carlo over orientations, whose noise
    on a quantity below 1% is far under the tolerance)."""
    loss = table.truncated + table.pruned
    if pop.orientation.kind == "random":
        t_lo, t_hi, p_lo, p_hi = table.cell_bounds()
        w = (np.cos(t_lo) - np.cos(t_hi)) * (p_hi - p_lo) * table.cross_section
        return 1.0 - float(np.sum(w * loss) / np.sum(w))
    rot = sample_rotations(pop.orientation, n_samples, np.random.default_rng(seed))
    s_c = np.einsum("nji,j->ni", rot, sun_world)
    area = HexPrism(pop.aspect).cross_section(s_c)
    theta, phi, _ = reduce_to_domain(s_c)
    k, _, _ = table.nearest_node(theta, phi)
    return 1.0 - float(np.sum(area * loss[k]) / np.sum(area))
