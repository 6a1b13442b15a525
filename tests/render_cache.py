"""A table cache shared by the renderer test modules (imported as a fixture by each)."""

import os

import pytest

from halo_addon.core import render_table
from halo_addon.core.table3d import TableCache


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
