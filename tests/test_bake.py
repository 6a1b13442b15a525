"""The bake (issue 2 §3): a table does not depend on how its rows are split among trace calls
and workers, and its power gradients match closed-form values.

Small tables (4° and 3° cells) keep this fast; the bake-time target itself is a benchmark
figure (``python -m halo_addon.bench tables``).
"""

import math

import numpy as np
import pytest

from halo_addon.core import table3d
from halo_addon.core.beams import GRAZING_COS, direction_from_angles
from halo_addon.core import runtime
from halo_addon.core.runtime import limit_blas_threads
from halo_addon.core.crystal import HexPrism
from halo_addon.core.optics import fresnel_reflectance
from halo_addon.core.table3d import TableSpec, bake_table

N_ICE = 1.31
#: Per-node energy sums (truncated, pruned) are float64 sums whose order depends on the batch:
#: equal to a few float64 roundings of quantities ≤ 1.
SUM_ORDER_TOL = 1e-14
#: Gradients are float32 differences of float32 powers over one node step h: the stored
#: powers round by 2⁻²⁴ relative, so a difference quotient carries ≈ 2·2⁻²⁴·P/h absolute.
GRAD_ROUNDING_REL = 2.0 ** -22


def _fields(table):
    return {f: np.asarray(getattr(table, f)) for f in table3d._ARRAY_FIELDS}


@pytest.mark.parametrize("workers", [1, 2])
def test_table_independent_of_how_rows_are_split(monkeypatch, workers):
    """Blocks of one row each (so every ∂P/∂θ at a block edge needs the next block's beams)
    give the same table as one block holding every row."""
    spec = TableSpec(0.7, N_ICE, 4.0, None)
    monkeypatch.setattr(table3d, "BAKE_DIRECTIONS_PER_CALL", 10**9)
    whole = _fields(bake_table(spec, workers=1))
    monkeypatch.setattr(table3d, "BAKE_DIRECTIONS_PER_CALL", 1)
    split = _fields(bake_table(spec, workers=workers))
    for name, ref in whole.items():
        got = split[name]
        assert got.shape == ref.shape and got.dtype == ref.dtype, name
        if name in ("truncated", "pruned"):
            np.testing.assert_allclose(got, ref, rtol=0, atol=SUM_ORDER_TOL, err_msg=name)
        else:
            np.testing.assert_array_equal(got, ref, err_msg=name)


@pytest.mark.parametrize("workers", [1, 2])
def test_table_independent_of_joining_the_blocks_tails(monkeypatch, workers):
    """Each worker traces the deep tails of all the blocks it takes together (trace_blocks):
    every array, energy sums included, equals that of blocks traced alone (no joining), bit for
    bit, however the blocks fall to the workers."""
    from halo_addon.core import beams

    spec = TableSpec(2.0, N_ICE, 3.0, None)
    monkeypatch.setattr(table3d, "BAKE_DIRECTIONS_PER_CALL", 33)  # 3 rows of 11 nodes a block
    monkeypatch.setattr(beams, "TAIL_BEAMS", 1)
    alone = _fields(bake_table(spec, workers=1))
    monkeypatch.setattr(beams, "TAIL_BEAMS", 10**9)  # every block's beams join the pool at once
    joined = _fields(bake_table(spec, workers=workers))
    for name, ref in alone.items():
        assert joined[name].dtype == ref.dtype, name
        np.testing.assert_array_equal(joined[name], ref, err_msg=name)


def test_cache_key_follows_the_adaptive_cap(monkeypatch):
    """A table traced by the default rule depends on the tracer's safety cap: changing the cap
    changes the key (stale cached tables are not reused); a fixed K does not depend on it."""
    from halo_addon.core import beams

    adaptive, fixed = TableSpec(1.0, N_ICE, 1.0, None), TableSpec(1.0, N_ICE, 1.0, 7)
    keys = adaptive.key(), fixed.key()
    monkeypatch.setattr(beams, "ADAPTIVE_MAX_INTERNAL", beams.ADAPTIVE_MAX_INTERNAL + 1)
    assert adaptive.key() != keys[0]
    assert fixed.key() == keys[1]


def test_external_reflection_power_gradient_is_the_closed_form_difference():
    """The externally reflected beam of face k carries A_k cos i_k / A_cross · R(cos i_k): its
    stored ∂P/∂θ, ∂P/∂φ are central differences of that formula over one node step (one-sided
    at the domain's edges and where the face turns away between nodes)."""
    spec = TableSpec(0.4, N_ICE, 3.0, None)
    table = bake_table(spec, workers=1)
    crystal = HexPrism(spec.aspect)
    h_t, h_p = spec.node_steps_rad()
    n_t, n_p = spec.n_theta, spec.n_phi

    def power(theta, phi, k):
        s = direction_from_angles(theta, phi)
        proj = crystal.face_projected_areas(s)
        cos_i = np.clip(s @ crystal.normals[k], 0.0, 1.0)
        return proj[..., k] / proj.sum(axis=-1) * fresnel_reflectance(cos_i, N_ICE), cos_i > GRAZING_COS

    checked = 0
    for k in (0, 1, 6):  # a prism face facing φ = 0, the next one round, the top basal face
        code = k + 1  # a one-face path: base-9 digit face + 1
        pid = np.searchsorted(table.path_codes, code)
        assert table.path_codes[pid] == code
        beams = np.nonzero(table.path_id == pid)[0]
        node = np.searchsorted(table.node_start, beams, side="right") - 1
        i, j = np.divmod(node, n_p)
        theta, phi = table.theta_rad[i], table.phi_rad[j]
        for axis, (h, idx, n_axis) in enumerate(((h_t, i, n_t), (h_p, j, n_p))):
            d_t, d_p = (h, 0.0) if axis == 0 else (0.0, h)
            # A neighbour node carries the path where the face is lit there (the tracer's
            # grazing rule), even if only by a vanishing sliver.
            own, _ = power(theta, phi, k)
            p_lo, lit_lo = power(theta - d_t, phi - d_p, k)
            p_hi, lit_hi = power(theta + d_t, phi + d_p, k)
            lo_ok = (idx > 0) & lit_lo
            hi_ok = (idx < n_axis - 1) & lit_hi
            p_lo = np.where(lo_ok, p_lo, own)
            p_hi = np.where(hi_ok, p_hi, own)
            span = (lo_ok.astype(float) + hi_ok) * h
            want = np.where(span > 0, (p_hi - p_lo) / np.where(span > 0, span, 1.0), 0.0)
            got = table.power_grad[beams, axis].astype(float)
            tol = GRAD_ROUNDING_REL * np.maximum(np.abs(p_hi), np.abs(p_lo)) / h + 1e-7 * np.abs(want)
            assert np.all(np.abs(got - want) <= tol + 1e-9), (k, axis, np.abs(got - want).max())
            checked += beams.size
    assert checked > 500


def test_limit_blas_threads_keeps_products_right():
    """numpy's bundled OpenBLAS accepts one thread; products are unchanged."""
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(8, 3)), rng.normal(size=(3, 5000))
    want = np.einsum("ik,kb->ib", a, b)
    ok = limit_blas_threads(1)
    info = np.show_config(mode="dicts") if "mode" in np.show_config.__code__.co_varnames else {}
    blas = str(info.get("Build Dependencies", {}).get("blas", {}).get("name", ""))
    if "openblas" in blas:
        assert ok
    np.testing.assert_allclose(a @ b, want, rtol=1e-12, atol=1e-12)


def test_one_blas_thread_restores_the_callers_count():
    """The renderers run with one BLAS thread and hand the host process its own count back."""
    pairs = runtime._thread_functions()
    getters = [g for _, g in pairs if g is not None]
    if not getters:
        pytest.skip("no OpenBLAS with a thread getter in this numpy")
    original = getters[0]()
    limit_blas_threads(2)
    try:
        with runtime.one_blas_thread():
            assert [g() for g in getters] == [1] * len(getters)
        assert [g() for g in getters] == [2] * len(getters)
    finally:
        limit_blas_threads(original)


#: Measured in a fresh interpreter with glibc's malloc variables cleared: the pytest process
#: has run other tests (and whatever the host set) before this one, so its allocator state
#: outside a section is not glibc's known default. CI once saw [1350, 0, 0, 0, 0] outside.
_FAULT_PROBE = r"""
import json, resource, numpy as np
from halo_addon.core import runtime

def faults(n=5, size=1 << 23):
    out = []
    for _ in range(n):
        before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        a = np.ones(size)  # 64 MB, above glibc's largest dynamic mmap threshold (32 MB)
        del a
        out.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    return out

before = faults()
with runtime.compute_section():
    inside = faults()
    with runtime.compute_section():
        pass
    depth_inside = runtime._section_depth
after = faults()
print(json.dumps(dict(before=before, inside=inside, after=after, depth_inside=depth_inside,
                      depth_after=runtime._section_depth)))
"""


#: Page faults left on reusing a freed block inside a section, as a share of what a fresh
#: mapping costs outside (0 measured; a tenth allows for unrelated allocations in between).
REUSE_FAULT_SHARE = 0.1


def test_compute_section_reuses_large_blocks_and_nests():
    """Outside a section every 64 MB temporary is a fresh mapping, faulted in again; inside
    one the freed block is reused, so only the first allocation faults; after it glibc maps
    large blocks afresh again. Nested sections leave the outer one in force until it ends."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    if runtime._glibc() is None:
        pytest.skip("not glibc")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("MALLOC_", "GLIBC_TUNABLES"))}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parents[1])
    proc = subprocess.run([sys.executable, "-c", _FAULT_PROBE], env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["depth_inside"] == 1 and got["depth_after"] == 0, got
    assert min(got["before"][1:]) > 0 and min(got["after"][1:]) > 0, got
    assert sum(got["inside"][1:]) <= REUSE_FAULT_SHARE * sum(got["before"][1:]), got


def test_small_pages_restores_numpys_huge_page_advice():
    """The table reload turns numpy's huge-page advice off and hands the caller its own back."""
    setter = getattr(np.core.multiarray, "_set_madvise_hugepage", None)
    if setter is None:
        pytest.skip("numpy without the huge-page switch")
    original = setter(True)
    try:
        with runtime.small_pages():
            assert setter(False) is False  # off inside (the call returns the previous state)
        assert setter(True) is True  # back on after
    finally:
        setter(original)


def test_compute_sections_run_without_huge_page_advice_and_restore_it():
    """Renders and bakes (compute sections) turn numpy's huge-page advice off — their fresh
    temporaries stalled in the kernel's compaction (runtime.small_pages) — and give the host its
    own setting back, nested sections included."""
    setter = getattr(np.core.multiarray, "_set_madvise_hugepage", None)
    if setter is None:
        pytest.skip("numpy without the huge-page switch")
    getter = np.core.multiarray._get_madvise_hugepage
    original = setter(True)
    try:
        with runtime.compute_section():
            assert getter() is False
            with runtime.compute_section():
                assert getter() is False
            assert getter() is False
        assert getter() is True
    finally:
        setter(original)


def test_workers_block_files_round_trip_and_are_removed(monkeypatch, tmp_path):
    """A worker's block arrays reach the bake through files (table3d._spill): every dtype and
    shape reads back exactly, and the bake leaves no file behind."""
    import tempfile

    arrays = {"a": np.arange(7, dtype=np.int32), "b": np.linspace(0.0, 1.0, 12).reshape(4, 3).astype(np.float32),
              "c": np.array([3, 1], dtype=np.uint8)}
    spilled = table3d._spill({**arrays, "n": 5}, str(tmp_path / "one.bin"))
    assert spilled["n"] == 5
    for name, ref in arrays.items():
        back = table3d._field(spilled, name)
        assert back.dtype == ref.dtype and back.shape == ref.shape
        np.testing.assert_array_equal(back, ref)
    joined = table3d._concat([spilled, arrays], "b")
    np.testing.assert_array_equal(joined, np.concatenate([arrays["b"], arrays["b"]]))

    root = tmp_path / "spill"
    root.mkdir()
    made = []

    def spill_dir():
        d = tempfile.TemporaryDirectory(dir=str(root))
        made.append(d.name)
        return d

    monkeypatch.setattr(table3d, "_spill_dir", spill_dir)
    bake_table(TableSpec(1.0, N_ICE, 6.0, None), workers=2)
    assert made and not any(root.iterdir())


def test_power_gradient_lookup_equals_binary_search(monkeypatch):
    """The dense key lookup of neighbours (table3d.DENSE_KEYS) gives the table that binary
    search gives, bit for bit."""
    spec = TableSpec(1.0, N_ICE, 3.0, None)
    dense = _fields(bake_table(spec, workers=1))
    monkeypatch.setattr(table3d, "DENSE_KEYS", 0)
    searched = _fields(bake_table(spec, workers=1))
    for name, ref in searched.items():
        np.testing.assert_array_equal(dense[name], ref, err_msg=name)
    assert np.any(dense["power_grad"] != 0.0)


def test_key_lookup_ignores_unset_entries():
    """The key table is left unset where no beam has the key: whatever those entries hold,
    the lookup finds exactly the neighbours that binary search finds."""
    rng = np.random.default_rng(7)
    key = np.unique(rng.integers(0, 5000, 1500))
    exists = rng.random(key.size) < 0.8
    for shift in (1, 37, 4999, -1, -37):
        want_pos, want = table3d._neighbours(key, np.arange(key.size), shift, exists)
        for junk in (-1, 0, key.size, np.iinfo(np.int32).max):
            at = np.full(5000, junk, dtype=np.int32)
            at[key] = np.arange(key.size)
            pos, found = table3d._lookup(at, key, key + shift, exists)
            np.testing.assert_array_equal(found, want)
            np.testing.assert_array_equal(pos[found], want_pos[want])
        at = rng.integers(np.iinfo(np.int32).min, np.iinfo(np.int32).max, 5000, dtype=np.int32)
        at[key] = np.arange(key.size)
        pos, found = table3d._lookup(at, key, key + shift, exists)
        np.testing.assert_array_equal(found, want)
        np.testing.assert_array_equal(pos[found], want_pos[want])
