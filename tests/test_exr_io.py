"""EXR round trips: bit-exact float32, string headers, many channels, both back ends."""

import os
import sys
import time

import numpy as np
import pytest

from halo_addon.core import exr_io
from halo_addon.core.exr_io import read_exr, read_rgb_exr, write_exr, write_rgb_exr
from oiio_helpers import have_oiio


HAVE_OIIO = have_oiio()
BACKENDS = ["openexr"] + (["openimageio"] if HAVE_OIIO else [])


def special_float32(shape, seed=0):
    """Random float32 bit patterns (all exponents, denormals) plus ±0, ±inf, NaN."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**32, size=shape, dtype=np.uint64).astype(np.uint32)
    a = bits.view(np.float32).copy()
    a.flat[:6] = [0.0, -0.0, np.inf, -np.inf, np.nan, np.float32(1e-45)]
    return a


def assert_bit_equal(a, b):
    assert a.dtype == np.float32 and b.dtype == np.float32 and a.shape == b.shape
    np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))


@pytest.mark.parametrize("backend", BACKENDS)
def test_round_trip_is_bit_exact_with_header_strings(tmp_path, backend):
    chans = {"R": special_float32((7, 5), 1), "G": special_float32((7, 5), 2), "B": special_float32((7, 5), 3)}
    header = {"halo.scene": '{"sun": {"elevation_deg": 20}, "ü": "ÿ"}', "halo.units": "1/sr"}
    if backend == "openexr":
        header["halo.method"] = ""  # OpenImageIO's reader drops empty strings (documented)
    path = tmp_path / "a.exr"
    write_exr(path, chans, header, backend=backend)
    got, hdr = read_exr(path, backend=backend)
    assert list(got) == ["B", "G", "R"]  # EXR stores channels sorted by name
    for k in chans:
        assert_bit_equal(got[k], chans[k])
    assert hdr == header


@pytest.mark.parametrize("backend", BACKENDS)
def test_two_hundred_channels_keep_names_and_values(tmp_path, backend):
    rng = np.random.default_rng(4)
    names = [f"n{i:03d}.p" for i in range(200)][::-1]  # written in reverse order
    chans = {n: rng.random((6, 9)).astype(np.float32) for n in names}
    write_exr(tmp_path / "many.exr", chans, {}, backend=backend)
    got, hdr = read_exr(tmp_path / "many.exr", backend=backend)
    assert list(got) == sorted(names)
    for n in names:
        assert_bit_equal(got[n], chans[n])
    assert hdr == {}


@pytest.mark.skipif(not HAVE_OIIO, reason="Blender's bundled OpenImageIO not found")
def test_back_ends_read_each_others_files(tmp_path):
    rgb = special_float32((4, 3, 3), 5)
    header = {"halo.units": "1/sr"}
    write_rgb_exr(tmp_path / "x.exr", rgb, header, backend="openexr")
    got, hdr = read_rgb_exr(tmp_path / "x.exr", backend="openimageio")
    assert_bit_equal(got, rgb)
    assert hdr == header
    write_rgb_exr(tmp_path / "y.exr", rgb, header, backend="openimageio")
    got, hdr = read_rgb_exr(tmp_path / "y.exr", backend="openexr")
    assert_bit_equal(got, rgb)
    assert hdr == header


def test_file_is_zip_compressed_float(tmp_path):
    import OpenEXR

    write_rgb_exr(tmp_path / "z.exr", np.zeros((16, 32, 3)), {"halo.units": "1/sr"})
    with OpenEXR.File(str(tmp_path / "z.exr"), separate_channels=True) as f:
        assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
        assert all(c.pixels.dtype == np.float32 for c in f.channels().values())
    # A zero image compresses far below its raw 6 kB.
    assert os.path.getsize(tmp_path / "z.exr") < 16 * 32 * 3 * 4 / 4


def test_rgb_helpers_and_float64_input(tmp_path):
    rgb = np.random.default_rng(6).random((5, 8, 3))  # float64 in, float32 out
    write_rgb_exr(tmp_path / "rgb.exr", rgb, {"halo.method": "table"})
    got, hdr = read_rgb_exr(tmp_path / "rgb.exr")
    assert_bit_equal(got, rgb.astype(np.float32))
    assert hdr == {"halo.method": "table"}


def test_bad_input_is_refused_and_leaves_no_file(tmp_path):
    path = tmp_path / "bad.exr"
    with pytest.raises(ValueError, match="shape"):
        write_exr(path, {"R": np.zeros((2, 2)), "G": np.zeros((2, 3))})
    with pytest.raises(ValueError, match="must be a str"):
        write_exr(path, {"R": np.zeros((2, 2))}, {"halo.forward_fraction": 0.5})
    with pytest.raises(ValueError, match="reserved"):
        write_exr(path, {"R": np.zeros((2, 2))}, {"compression": "zip"})
    with pytest.raises(ValueError, match="rgb"):
        write_rgb_exr(path, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="non-empty"):
        write_exr(path, {})
    assert os.listdir(tmp_path) == []
    write_exr(path, {"Y": np.zeros((2, 2))})
    with pytest.raises(ValueError, match="no channel"):
        read_rgb_exr(path)
    with pytest.raises(FileNotFoundError):
        read_exr(tmp_path / "missing.exr")


def test_missing_back_ends_raise_import_error_naming_both(monkeypatch):
    monkeypatch.setitem(sys.modules, "OpenEXR", None)
    monkeypatch.setitem(sys.modules, "OpenImageIO", None)
    with pytest.raises(ImportError, match="OpenEXR.*OpenImageIO"):
        exr_io._import_backend()


def test_read_speed_of_a_50_megabyte_table(tmp_path, capsys):
    """Not a timed test: prints MB/s for a smooth 200-channel 256×256 float32 table (~52 MB raw)."""
    y, x = np.mgrid[0:256, 0:256] / 256.0
    chans = {f"t{i:03d}": (np.sin(3 * x + 0.05 * i) * np.cos(2 * y)).astype(np.float32) for i in range(200)}
    path = tmp_path / "table.exr"
    write_exr(path, chans, {"halo.units": "1/sr"})
    t0 = time.perf_counter()
    got, _ = read_exr(path)
    dt = time.perf_counter() - t0
    raw_mb = 200 * 256 * 256 * 4 / 1e6
    with capsys.disabled():
        print(f"\nEXR read: {raw_mb:.0f} MB raw ({os.path.getsize(path) / 1e6:.0f} MB on disk) in {dt:.3f} s")
    assert len(got) == 200


def special_float16(shape, seed=0):
    """Random binary16 bit patterns that are numbers (NaN payloads do not survive OpenImageIO's
    half → float → half read), plus ±0, ±inf and the smallest subnormal."""
    rng = np.random.default_rng(seed)
    bits = rng.integers(0, 2**16, size=shape, dtype=np.uint32).astype(np.uint16)
    a = bits.view(np.float16).copy()
    a[np.isnan(a)] = 1.5
    a.flat[:5] = [0.0, -0.0, np.inf, -np.inf, np.float16(2.0**-24)]
    return a


@pytest.mark.parametrize("backend", BACKENDS)
def test_half_channels_are_stored_half_and_round_trip_bit_exact(tmp_path, backend):
    import OpenEXR

    h = special_float16((6, 7), 7)
    f = special_float32((6, 7), 8)
    write_exr(tmp_path / "h.exr", {"h": h, "f": f}, backend=backend)
    got, _ = read_exr(tmp_path / "h.exr", backend=backend)
    assert got["h"].dtype == np.float16 and got["f"].dtype == np.float32
    np.testing.assert_array_equal(got["h"].view(np.uint16), h.view(np.uint16))
    assert_bit_equal(got["f"], f)
    with OpenEXR.File(str(tmp_path / "h.exr"), separate_channels=True) as fh:
        assert fh.channels()["h"].type() == OpenEXR.HALF


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("compression", exr_io.COMPRESSIONS)
def test_every_compression_is_lossless_and_recorded(tmp_path, backend, compression):
    import OpenEXR

    chans = {"a": special_float32((16, 40), 9), "b": special_float16((16, 40), 10)}
    write_exr(tmp_path / "c.exr", chans, {"halo.units": "1/sr"}, backend=backend, compression=compression)
    got, hdr = read_exr(tmp_path / "c.exr", backend=backend)
    assert_bit_equal(got["a"], chans["a"])
    np.testing.assert_array_equal(got["b"].view(np.uint16), chans["b"].view(np.uint16))
    assert hdr == {"halo.units": "1/sr"}
    with OpenEXR.File(str(tmp_path / "c.exr"), header_only=True) as fh:
        expected = getattr(OpenEXR, exr_io._OPENEXR_COMPRESSION[compression])
        assert fh.header()["compression"] == expected


def test_unknown_compression_is_refused(tmp_path):
    with pytest.raises(ValueError, match="compression"):
        write_exr(tmp_path / "u.exr", {"Y": np.zeros((2, 2))}, compression="dwaa")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("backend", BACKENDS)
def test_layers_group_rgb_and_rgba_of_one_type(tmp_path, backend):
    rng = np.random.default_rng(11)
    f32 = lambda: rng.random((3, 5)).astype(np.float32)  # noqa: E731
    f16 = lambda: rng.random((3, 5)).astype(np.float16)  # noqa: E731
    chans = {"d.R": f32(), "d.G": f32(), "d.B": f32(),  # a float layer
             "j.x.R": f16(), "j.x.G": f16(), "j.x.B": f16(), "j.x.A": f16(),  # a half RGBA layer
             "R": f32(), "G": f32(), "B": f32(),  # top level
             "m.R": f32(), "m.G": f16(), "m.B": f32(),  # mixed types: stays apart
             "p.R": f32(), "p.G": f32(),  # incomplete: stays apart
             "d.Z": f32()}
    write_exr(tmp_path / "l.exr", chans, backend=backend)
    got, _ = read_exr(tmp_path / "l.exr", backend=backend, layers=True)
    assert sorted(got) == sorted(["d", "j.x", "RGB", "m.R", "m.G", "m.B", "p.R", "p.G", "d.Z"])
    assert list(got) == sorted(got)
    np.testing.assert_array_equal(got["d"], np.stack([chans["d.R"], chans["d.G"], chans["d.B"]], -1))
    assert got["j.x"].dtype == np.float16 and got["j.x"].shape == (3, 5, 4)
    np.testing.assert_array_equal(got["j.x"][..., 3], chans["j.x.A"])
    np.testing.assert_array_equal(got["RGB"][..., 1], chans["G"])
    assert got["m.G"].dtype == np.float16
    plain, _ = read_exr(tmp_path / "l.exr", backend=backend)
    assert sorted(plain) == sorted(chans)


@pytest.mark.parametrize("backend", BACKENDS)
def test_corrupt_files_raise_os_error(tmp_path, backend):
    (tmp_path / "g.exr").write_bytes(b"definitely not an EXR")
    with pytest.raises(OSError, match="g.exr"):
        read_exr(tmp_path / "g.exr", backend=backend)
    write_rgb_exr(tmp_path / "t.exr", special_float32((64, 64, 3), 12), {}, backend="openexr")
    data = (tmp_path / "t.exr").read_bytes()
    (tmp_path / "t.exr").write_bytes(data[: len(data) // 2])
    with pytest.raises(OSError):
        read_exr(tmp_path / "t.exr", backend=backend, layers=True)


def test_rgb_reader_widens_half_to_float32(tmp_path):
    rgb = special_float16((4, 4, 3), 13)
    write_exr(tmp_path / "h.exr", {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]})
    got, _ = read_rgb_exr(tmp_path / "h.exr")
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, rgb.astype(np.float32))


@pytest.mark.parametrize("backend", BACKENDS)
def test_parts_keep_their_own_sizes_channels_and_headers(tmp_path, backend):
    from halo_addon.core.exr_io import read_exr_parts, write_exr_parts

    big = {"a.R": special_float32((9, 8), 14), "a.G": special_float32((9, 8), 15), "a.B": special_float32((9, 8), 16),
           "h": special_float16((9, 8), 17)}
    small = {"n": special_float32((2, 8), 18)}
    parts = {"beams": (big, {"halo.kind": "test", "halo.units": "rad"}), "index": (small, {})}
    write_exr_parts(tmp_path / "m.exr", parts, backend=backend, compression="none")
    got = read_exr_parts(tmp_path / "m.exr", backend=backend)
    assert list(got) == ["beams", "index"]
    for pname, (chans, hdr) in parts.items():
        back, back_hdr = got[pname]
        assert sorted(back) == sorted(chans) and back_hdr == hdr
        for k, v in chans.items():
            np.testing.assert_array_equal(back[k].view(np.uint8), v.view(np.uint8))
    first, hdr = read_exr(tmp_path / "m.exr", backend=backend, layers=True)  # the first part
    assert sorted(first) == ["a", "h"] and first["a"].shape == (9, 8, 3) and hdr == parts["beams"][1]
    # Single-part files are one unnamed part.
    write_exr(tmp_path / "s.exr", small, backend=backend)
    assert list(read_exr_parts(tmp_path / "s.exr", backend=backend)) == [""]


@pytest.mark.skipif(not HAVE_OIIO, reason="Blender's bundled OpenImageIO not found")
def test_back_ends_read_each_others_multipart_files(tmp_path):
    from halo_addon.core.exr_io import read_exr_parts, write_exr_parts

    parts = {"p": ({"x": special_float32((5, 4), 19), "y": special_float16((5, 4), 20)}, {"halo.a": "1"}),
             "q": ({"z": special_float32((1, 4), 21)}, {"halo.b": "2"})}
    for writer, reader in (("openexr", "openimageio"), ("openimageio", "openexr")):
        write_exr_parts(tmp_path / f"{writer}.exr", parts, backend=writer)
        got = read_exr_parts(tmp_path / f"{writer}.exr", backend=reader)
        assert list(got) == ["p", "q"]
        for pname, (chans, hdr) in parts.items():
            assert got[pname][1] == hdr
            for k, v in chans.items():
                np.testing.assert_array_equal(got[pname][0][k].view(np.uint8), v.view(np.uint8))


def test_bad_parts_are_refused(tmp_path):
    from halo_addon.core.exr_io import write_exr_parts

    with pytest.raises(ValueError, match="non-empty dict"):
        write_exr_parts(tmp_path / "b.exr", {})
    with pytest.raises(ValueError, match="part names"):
        write_exr_parts(tmp_path / "b.exr", {"": ({"x": np.zeros((1, 1))}, {})})
    with pytest.raises(ValueError, match="shape"):
        write_exr_parts(tmp_path / "b.exr", {"p": ({"x": np.zeros((1, 1)), "y": np.zeros((2, 1))}, {})})
    assert os.listdir(tmp_path) == []
