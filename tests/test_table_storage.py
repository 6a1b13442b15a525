"""Table storage (issue 2 §5): the EXR round trip, its header, the half-precision fields, the
cache's rebuild of stale or broken files, and renders from a reloaded table.

Small tables (4° and 2° cells, a few thousand to 80 000 beams) keep the file fast; the
reload-time target itself is a benchmark figure (``python -m halo_addon.bench tables``).
"""

import dataclasses
import json
import math
import os
import sys

import numpy as np
import pytest

from halo_addon import __version__
from halo_addon.core import exr_io, render_table, table3d
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render_table import TableQuality
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from halo_addon.core.table3d import TABLE_FORMAT_VERSION, TableCache, TableSpec, bake_table, load_table, save_table
from oiio_helpers import have_oiio

N_ICE = 1.31
#: IEEE binary16 round-to-nearest: relative error ≤ 2⁻¹¹ (unit roundoff, 10 stored mantissa
#: bits) for normal numbers; absolute error ≤ 2⁻²⁵ (half the subnormal spacing 2⁻²⁴) below.
HALF_REL_TOL = 2.0 ** -11
HALF_ABS_TOL = 2.0 ** -25
#: Largest beam shift from half-rounded Jacobians, in cells: far below a pixel of a map drawn
#: at the table's own resolution (the 0.25° aspect-0.2 table's worst case is 0.03 cell).
HALF_SHIFT_TOL_CELLS = 0.1
#: Fields stored exactly (float32 and integers bit for bit, node arrays as float64).
EXACT_FIELDS = tuple(f for f in table3d._ARRAY_FIELDS if f not in ("jacobian", "power_grad"))


@pytest.fixture(scope="module")
def table():
    """Aspect-1 columns at 4° (23 × 9 = 207 nodes, ~21 000 beams, |jacobian| up to ~120)."""
    return bake_table(TableSpec(1.0, N_ICE, 4.0, None), workers=1)


@pytest.fixture(scope="module")
def reloaded(table, tmp_path_factory):
    path = tmp_path_factory.mktemp("storage") / "t.exr"
    save_table(path, table)
    return path, load_table(path)


def _assert_same(a, b):
    assert a.dtype == b.dtype and a.shape == b.shape
    np.testing.assert_array_equal(a, b)


def test_float32_and_integer_fields_round_trip_exactly(table, reloaded):
    _, back = reloaded
    for f in EXACT_FIELDS:
        _assert_same(getattr(table, f), getattr(back, f))
    # Bit patterns, not just values (−0 and NaN would hide behind array_equal).
    np.testing.assert_array_equal(table.direction.view(np.uint32), back.direction.view(np.uint32))
    np.testing.assert_array_equal(table.power.view(np.uint32), back.power.view(np.uint32))
    assert back.spec == table.spec
    assert back.stats == table.stats and back.bake_seconds == table.bake_seconds
    np.testing.assert_array_equal(back.energy_residual(), table.energy_residual())


def test_half_fields_within_binary16_rounding(table, reloaded):
    _, back = reloaded
    for f in ("jacobian", "power_grad"):
        exact, got = getattr(table, f).astype(np.float64), getattr(back, f)
        # Held as stored (no conversion on reload): binary16, C-contiguous, shaped per beam.
        assert got.dtype == np.float16 and got.shape == exact.shape and got.flags.c_contiguous
        err = np.abs(got.astype(np.float64) - exact)
        assert np.all(err <= HALF_REL_TOL * np.abs(exact) + HALF_ABS_TOL), f
        # Stored as half indeed: some values rounded.
        assert err.max() > 0.0, f
    # What the renderer sees: e + J·(Δθ, Δφ) with offsets of at most half a cell; rounding J
    # moves a beam by at most the propagated binary16 bound, here a few percent of the cell.
    h_t, h_p = table.d_theta_rad / 2, table.d_phi_rad / 2
    j = table.jacobian.astype(np.float64)
    dj = back.jacobian.astype(np.float64) - j
    shift_rad = np.linalg.norm(dj[:, 0] * h_t + dj[:, 1] * h_p, axis=1)
    bound_rad = np.linalg.norm(HALF_REL_TOL * (np.abs(j[:, 0]) * h_t + np.abs(j[:, 1]) * h_p)
                               + HALF_ABS_TOL * (h_t + h_p), axis=1)
    assert np.all(shift_rad <= bound_rad)
    assert shift_rad.max() < HALF_SHIFT_TOL_CELLS * table.d_theta_rad


def test_header_records_inputs_normalisation_units_version_and_format(table, reloaded):
    path, _ = reloaded
    channels, header = exr_io.read_exr(path)
    assert header["halo.kind"] == "incidence_table"
    assert json.loads(header["halo.table.spec"]) == dataclasses.asdict(table.spec)
    assert header["halo.table.key"] == table.spec.key()
    assert header["halo.table.format"] == str(TABLE_FORMAT_VERSION)
    assert header["halo.code_version"] == __version__
    assert "fraction of the power intercepted" in header["halo.table.normalisation"]
    assert "rad" in header["halo.table.units"]
    assert json.loads(header["halo.table.precision"])["beam.jacobian"] == "half"
    grid = json.loads(header["halo.table.grid"])
    assert (grid["n_theta"], grid["n_phi"]) == (table.theta_rad.size, table.phi_rad.size) == (23, 9)
    layout = json.loads(header["halo.table.layout"])
    assert (layout["beams"], layout["nodes"], layout["paths"]) == (table.power.size, table.n_nodes,
                                                                  table.path_codes.size)
    # One part per array length (1, 3, 2×3 and 2 values per beam), each array flat in one
    # channel, and the per-node and per-path index (no padding to the beam count).
    parts = exr_io.read_exr_parts(path)
    assert list(parts) == ["beams", "beams.direction", "beams.jacobian", "beams.power_grad", "index"]
    index_bytes = sum(c.nbytes for c in parts["index"][0].values())
    assert index_bytes < 8 * 8 * (table.n_nodes + table.path_codes.size + 2 * table3d._EXR_WIDTH)
    n_beams = table.power.size
    for part, name, per_beam in (("beams.direction", "beam.direction", 3), ("beams.jacobian", "beam.jacobian", 6),
                                 ("beams.power_grad", "beam.power_grad", 2)):
        (only,) = parts[part][0]
        assert only == name and parts[part][0][name].size - per_beam * n_beams < table3d._EXR_WIDTH
    # Element i of the flat channel is component i % 3 of beam i // 3 (C order).
    flat_dir = parts["beams.direction"][0]["beam.direction"].reshape(-1)
    np.testing.assert_array_equal(flat_dir[:3 * n_beams].reshape(-1, 3), table.direction)
    # Stored types: half where precision allows, float32 elsewhere; uncompressed by default.
    assert parts["beams.jacobian"][0]["beam.jacobian"].dtype == np.float16
    assert parts["beams.power_grad"][0]["beam.power_grad"].dtype == np.float16
    assert channels["beam.power"].dtype == np.float32 and flat_dir.dtype == np.float32
    import OpenEXR

    with OpenEXR.File(str(path), header_only=True) as f:
        assert f.header()["compression"] == OpenEXR.NO_COMPRESSION


def test_zip_compressed_table_reads_the_same(table, reloaded, tmp_path):
    _, back = reloaded
    save_table(tmp_path / "z.exr", table, compression="zip")
    assert os.path.getsize(tmp_path / "z.exr") < os.path.getsize(reloaded[0])
    zipped = load_table(tmp_path / "z.exr")
    for f in table3d._ARRAY_FIELDS:
        _assert_same(getattr(zipped, f), getattr(back, f))


def test_cache_writes_the_compression_it_is_given(table, tmp_path):
    import OpenEXR

    cache = TableCache(str(tmp_path), workers=1, compression="zip")
    cache.get(table.spec)
    with OpenEXR.File(cache.path_for(table.spec), header_only=True) as f:
        assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
    got, hit = TableCache(str(tmp_path)).get(table.spec)
    assert hit
    _assert_same(got.direction, table.direction)


def test_out_of_half_range_field_is_stored_as_float32(table, tmp_path):
    jac = table.jacobian.copy()
    jac[3, 1, 2] = 1e6  # beyond half's largest finite value, 65504
    odd = dataclasses.replace(table, jacobian=jac)
    save_table(tmp_path / "f.exr", odd)
    back = load_table(tmp_path / "f.exr")
    _assert_same(np.ascontiguousarray(back.jacobian), jac)
    assert np.all(np.abs(back.power_grad - table.power_grad) <= HALF_REL_TOL * np.abs(table.power_grad) + HALF_ABS_TOL)


def test_faces_stored_per_beam_when_paths_do_not_fix_them(table, tmp_path):
    entry = table.entry_face.copy()
    entry[5] = (entry[5] + 1) % 8  # the same path id now has two entry faces
    odd = dataclasses.replace(table, entry_face=entry)
    save_table(tmp_path / "p.exr", odd)
    _, header = exr_io.read_exr(tmp_path / "p.exr")
    assert json.loads(header["halo.table.layout"])["faces"] == "beam.faces"
    back = load_table(tmp_path / "p.exr")
    for f in ("length", "entry_face", "exit_face"):
        _assert_same(getattr(back, f), getattr(odd, f))


def test_paths_longer_than_255_faces_round_trip(table, tmp_path):
    """The default rule traces up to ADAPTIVE_MAX_INTERNAL (400) internal reflections: path
    lengths past one byte survive the file, per path and per beam."""
    from halo_addon.core.beams import ADAPTIVE_MAX_INTERNAL

    length = table.length.copy()
    length[::7] = ADAPTIVE_MAX_INTERNAL + 2 - np.arange(length[::7].size) % 300
    long_ = dataclasses.replace(table, length=length)
    save_table(tmp_path / "long.exr", long_)
    back = load_table(tmp_path / "long.exr")
    for f in ("length", "entry_face", "exit_face"):
        _assert_same(getattr(back, f), getattr(long_, f))
    assert back.length.max() == ADAPTIVE_MAX_INTERNAL + 2


def _rewrite_header(path, **changes):
    channels, header = exr_io.read_exr(path)
    exr_io.write_exr(path, channels, {**header, **changes}, compression="none")


@pytest.mark.parametrize("damage", ["garbage", "truncated", "stale_format", "other_spec", "bad_layout"])
def test_broken_or_stale_cache_file_is_rebuilt(table, tmp_path, damage):
    cache = TableCache(str(tmp_path), workers=1)
    spec = table.spec
    path = cache.path_for(spec)
    if damage == "garbage":
        with open(path, "wb") as f:
            f.write(b"not an EXR file")
    else:
        save_table(path, table)
        if damage == "truncated":
            with open(path, "r+b") as f:
                f.truncate(os.path.getsize(path) // 2)
        elif damage == "stale_format":
            _rewrite_header(path, **{"halo.table.format": str(TABLE_FORMAT_VERSION - 1)})
        elif damage == "other_spec":
            other = dataclasses.asdict(dataclasses.replace(spec, aspect=2.0))
            _rewrite_header(path, **{"halo.table.spec": json.dumps(other)})
        else:
            layout = json.loads(exr_io.read_exr(path)[1]["halo.table.layout"])
            _rewrite_header(path, **{"halo.table.layout": json.dumps({**layout, "beams": layout["beams"] + 1})})
    got, hit = cache.get(spec)
    assert not hit
    _assert_same(got.power, table.power)
    back, hit = TableCache(str(tmp_path)).get(spec)  # the rebuilt file now loads
    assert hit
    _assert_same(back.path_id, table.path_id)


def test_good_cache_file_is_a_hit(table, tmp_path):
    cache = TableCache(str(tmp_path), workers=1)
    save_table(cache.path_for(table.spec), table)
    got, hit = cache.get(table.spec)
    assert hit
    _assert_same(got.power, table.power)


@pytest.mark.parametrize("population", [Population(0.2, Orientation("plate", math.radians(3.0))),
                                        Population(1.0, Orientation("random"))], ids=["plate", "random"])
def test_a_table_baked_in_this_process_renders_as_its_reload(tmp_path, population):
    """The cache hands back a fresh bake as it stores it (half fields rounded through binary16):
    the process that bakes and every process that loads render the same map."""
    scene = Scene(Sun(math.radians(20.0), math.radians(90.0), math.radians(0.53)), (population,), Optics(N_ICE))
    proj = EquirectProjection(90, 45)
    quality = TableQuality("test", 2.0, 1 << 12)
    fresh = TableCache(str(tmp_path), workers=1)
    mem = render_table.render_table(scene, proj, [N_ICE], quality=quality, cache=fresh)
    assert not mem.info["tables"][0]["cached"]
    disk = render_table.render_table(scene, proj, [N_ICE], quality=quality, cache=TableCache(str(tmp_path)))
    assert disk.info["tables"][0]["cached"]
    assert mem.maps[0].sum() > 0.0
    np.testing.assert_array_equal(mem.maps[0], disk.maps[0])
    np.testing.assert_array_equal(mem.forward_fraction, disk.forward_fraction)
    baked, hit = TableCache(str(tmp_path / "other"), workers=1).get(TableSpec(population.aspect, N_ICE, 2.0, None))
    loaded = load_table(TableCache(str(tmp_path / "other")).path_for(baked.spec))
    assert not hit
    for f in table3d._ARRAY_FIELDS:
        _assert_same(np.ascontiguousarray(getattr(baked, f)), np.ascontiguousarray(getattr(loaded, f)))


@pytest.mark.skipif(not have_oiio(), reason="Blender's bundled OpenImageIO not found")
def test_openimageio_fallback_writes_and_reads_the_same_table(table, reloaded, tmp_path, monkeypatch):
    """Inside Blender there is no OpenEXR module: tables go through OpenImageIO."""
    path, back = reloaded
    monkeypatch.setitem(sys.modules, "OpenEXR", None)
    assert exr_io._import_backend()[0] == "openimageio"
    via_oiio = load_table(path)  # a file OpenEXR wrote
    save_table(tmp_path / "o.exr", table)
    written_by_oiio = load_table(tmp_path / "o.exr")
    monkeypatch.delitem(sys.modules, "OpenEXR")
    read_by_openexr = load_table(tmp_path / "o.exr")
    for other in (via_oiio, written_by_oiio, read_by_openexr):
        for f in table3d._ARRAY_FIELDS:
            _assert_same(getattr(other, f), getattr(back, f))


def test_cache_removes_tables_of_other_formats_before_it_saves(table, tmp_path, monkeypatch):
    """An upgrade's first bake frees the disk of tables no version of this code can read; files
    of this format, foreign files and unreadable files stay."""
    current = tmp_path / f"table_{table.spec.key()}.exr"
    save_table(current, table)
    old = tmp_path / "table_0123456789abcdef.exr"
    save_table(old, table)
    monkeypatch.setattr(table3d, "TABLE_FORMAT_VERSION", TABLE_FORMAT_VERSION + 1)
    newer = tmp_path / "table_fedcba9876543210.exr"
    save_table(newer, table)  # as a later version would write it
    monkeypatch.setattr(table3d, "TABLE_FORMAT_VERSION", TABLE_FORMAT_VERSION)
    exr_io.write_exr(tmp_path / "table_notatable.exr", {"R": np.zeros((2, 2))}, {"halo.kind": "something_else"})
    (tmp_path / "table_broken.exr").write_bytes(b"not an exr")
    (tmp_path / "notes.txt").write_text("mine")
    assert exr_io.read_exr_header(old)["halo.table.format"] == str(TABLE_FORMAT_VERSION)
    with pytest.raises(OSError, match="cannot read"):
        exr_io.read_exr_header(tmp_path / "table_broken.exr")
    with pytest.raises(FileNotFoundError):
        exr_io.read_exr_header(tmp_path / "missing.exr")
    # The file written as "old" is the current format: nothing of another format yet but `newer`.
    removed = TableCache(str(tmp_path)).remove_other_formats()
    assert removed == [str(newer)]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [current.name, old.name, "table_notatable.exr", "table_broken.exr", "notes.txt"])
    # Through a bake: the first save in this process and folder runs the check.
    monkeypatch.setattr(table3d, "_CHECKED_FORMATS", set())
    monkeypatch.setattr(table3d, "TABLE_FORMAT_VERSION", TABLE_FORMAT_VERSION + 1)
    spec = TableSpec(1.0, N_ICE, 6.0, None)
    TableCache(str(tmp_path), workers=1).get(spec)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert current.name not in names and old.name not in names
    assert {"table_notatable.exr", "table_broken.exr", "notes.txt"} <= set(names) and len(names) == 4


def test_random_profile_is_cached_on_disk_and_needs_no_table_once_there(table, tmp_path, monkeypatch):
    """A random population takes only its table's radial profile: through the cache's derived
    layer it equals the profile of the table itself (bit for bit), a second cache on the same
    folder reads it back with no table loaded or baked, and the table is not kept or saved."""
    cache = TableCache(str(tmp_path), workers=1)
    save_table(cache.path_for(table.spec), table)
    (edges, mass, fwd), hit = render_table.random_profile_cached(cache, table.spec)
    assert not hit and not cache._memory  # computed from the file, which was not kept
    e0, m0, f0 = render_table.random_profile(load_table(cache.path_for(table.spec)))
    np.testing.assert_array_equal(edges, e0)
    np.testing.assert_array_equal(mass, m0)
    assert fwd == f0
    os.remove(cache.path_for(table.spec))

    def no_table(*args, **kwargs):
        raise AssertionError("the cached profile needs no table")

    monkeypatch.setattr(table3d, "load_table", no_table)
    monkeypatch.setattr(table3d, "bake_table", no_table)
    (edges2, mass2, fwd2), hit2 = render_table.random_profile_cached(TableCache(str(tmp_path)), table.spec)
    assert hit2
    np.testing.assert_array_equal(mass2, mass)
    assert fwd2 == fwd
    # another path filter is another profile: computed, so it needs the table
    with pytest.raises(AssertionError, match="needs no table"):
        render_table.random_profile_cached(TableCache(str(tmp_path)), table.spec, path_filter=("60",))


def test_broken_derived_file_is_recomputed(table, tmp_path):
    cache = TableCache(str(tmp_path), workers=1)
    save_table(cache.path_for(table.spec), table)
    (_, mass, _), _ = render_table.random_profile_cached(cache, table.spec)
    (path,) = [os.path.join(str(tmp_path), f) for f in os.listdir(str(tmp_path)) if f.startswith("derived_")]
    with open(path, "wb") as f:
        f.write(b"not a zip file")
    (_, again, _), hit = render_table.random_profile_cached(TableCache(str(tmp_path), workers=1), table.spec)
    assert not hit
    np.testing.assert_array_equal(again, mass)
    with np.load(path, allow_pickle=False) as f:  # rewritten whole
        np.testing.assert_array_equal(f["a1"], mass)


def test_random_populations_take_their_own_table_cell(tmp_path):
    """``random_table_resolution_deg``: a random population's map at (2°, random 4°) is the map
    at 4°, an oriented one's is the map at 2°; the final preset's random cell is 0.5°."""
    sun = Sun(math.radians(20.0), math.radians(90.0), math.radians(0.53))
    proj = EquirectProjection(90, 45)
    cache = TableCache(str(tmp_path), workers=1)
    random_pop = Population(1.0, Orientation("random"))
    plate = Population(0.2, Orientation("plate", math.radians(3.0)))
    split = TableQuality("test", 2.0, 1 << 12, random_table_resolution_deg=4.0)
    for pop, same in ((random_pop, TableQuality("test", 4.0, 1 << 12)), (plate, TableQuality("test", 2.0, 1 << 12))):
        scene = Scene(sun, (pop,), Optics(N_ICE))
        got = render_table.render_table(scene, proj, [N_ICE], quality=split, cache=cache)
        want = render_table.render_table(scene, proj, [N_ICE], quality=same, cache=cache)
        np.testing.assert_array_equal(got.maps, want.maps)
    assert render_table.QUALITY_PRESETS["final"].random_resolution_deg() == 0.5
    assert render_table.QUALITY_PRESETS["final"].table_resolution_deg == 1.0
    with pytest.raises(ValueError, match="random_table_resolution_deg"):
        TableQuality("test", 2.0, 1 << 12, random_table_resolution_deg=float("nan"))


def test_a_table_shared_by_random_and_oriented_populations_is_baked_once(tmp_path, monkeypatch):
    """A random and an oriented population on the same table (same aspect and cell): one bake,
    saved for the oriented one, and the random profile taken from it."""
    bakes = []
    real_bake = table3d.bake_table

    def counting_bake(spec, **kwargs):
        bakes.append(spec.key())
        return real_bake(spec, **kwargs)

    monkeypatch.setattr(table3d, "bake_table", counting_bake)
    sun = Sun(math.radians(20.0), math.radians(90.0), math.radians(0.53))
    pops = (Population(1.0, Orientation("random")), Population(1.0, Orientation("parry", math.radians(1.0))))
    cache = TableCache(str(tmp_path), workers=1)
    render_table.render_table(Scene(sun, pops, Optics(N_ICE)), EquirectProjection(90, 45), [N_ICE],
                              quality=TableQuality("test", 4.0, 1 << 12), cache=cache)
    assert len(bakes) == 1 and os.path.exists(cache.path_for(TableSpec(1.0, N_ICE, 4.0, None)))


def test_lattice_populations_take_their_own_table_cell_and_the_cone_keeps_its_own(tmp_path):
    """``lattice_table_resolution_deg``: a population on the lattice renders from that cell, one
    on the cone from ``table_resolution_deg``; a mixture splits accordingly (its map = the sum
    of its populations' maps, each at its own cell); NaN is rejected."""
    sun = Sun(math.radians(25.0), math.radians(90.0), math.radians(0.53))
    proj = EquirectProjection(90, 45)
    cache = TableCache(str(tmp_path), workers=1)
    plate = Population(0.2, Orientation("plate", math.radians(3.0)))
    column = Population(2.0, Orientation("column", math.radians(3.0)))
    split = TableQuality("test", 4.0, 1 << 12, integrator="cone", cone_kinds=("column",),
                         lattice_table_resolution_deg=2.0)
    assert split.table_spec(plate, N_ICE, None).resolution_deg == 2.0
    assert split.table_spec(column, N_ICE, None).resolution_deg == 4.0
    # off the equirect map the cone does not run: the columns go to the lattice's cell
    assert split.table_spec(column, N_ICE, None, is_equirect=False).resolution_deg == 2.0
    lattice_at_2 = TableQuality("test", 2.0, 1 << 12)
    cone_at_4 = TableQuality("test", 4.0, 1 << 12, integrator="cone", cone_kinds=("column",))
    for pop, same in ((plate, lattice_at_2), (column, cone_at_4)):
        scene = Scene(sun, (pop,), Optics(N_ICE))
        got = render_table.render_table(scene, proj, [N_ICE], quality=split, cache=cache)
        want = render_table.render_table(scene, proj, [N_ICE], quality=same, cache=cache)
        np.testing.assert_array_equal(got.maps, want.maps)
        assert {t["key"] for t in got.info["tables"]} == {t["key"] for t in want.info["tables"]}
    assert TableQuality("test", 1.0, 1 << 12).lattice_resolution_deg() == 1.0
    with pytest.raises(ValueError, match="lattice_table_resolution_deg"):
        TableQuality("test", 2.0, 1 << 12, lattice_table_resolution_deg=float("nan"))
