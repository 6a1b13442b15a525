"""The rendering façade and ``python -m halo_addon render``: EXR contract of DESIGN §1 "Maps on
disk", colour conversion, NaN hygiene, and bad input (exit 2, one message naming the field,
no file written)."""

import sys
import pathlib
import json
import math
import os
import subprocess

import numpy as np
import pytest

from halo_addon.core import render as render_module
from halo_addon.core.exr_io import read_rgb_exr
from halo_addon.core.projection import EquirectProjection
from halo_addon.core.render import MethodResult, MethodUnavailableError, exr_header, method_function, render_scene, write_render_exr
from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun
from halo_addon.core.scene_json import scene_from_dict, scene_from_json_text

PYTHON = sys.executable
ROOT = str(pathlib.Path(__file__).resolve().parents[1])
#: A CLI render small enough for a test: 64×32 map, 20 000 rays.
SMALL = ["--method", "montecarlo", "--rays", "20000", "--width", "64", "--height", "32"]
#: float32 storage of the maps.
FLOAT32_TOL = 1e-6

GOOD = {
    "sun": {"elevation_deg": 20, "azimuth_deg": 0, "disk_diameter_deg": 0.53},
    "refractive_index": 1.31,
    "populations": [{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 1.0, "weight": 1}],
}


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([PYTHON, "-m", "halo_addon", "render", *map(str, args)], capture_output=True, text=True, cwd=cwd or ROOT, env=env, timeout=120)


def _write(tmp_path, doc, name="scene.json"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return p


def test_cli_writes_exr_with_header(tmp_path):
    scene_path = _write(tmp_path, GOOD)
    out = tmp_path / "sky.exr"
    r = _cli(scene_path, "--out", out, *SMALL, "--seed", 4)
    assert r.returncode == 0, r.stderr
    rgb, header = read_rgb_exr(out)
    assert rgb.shape == (32, 64, 3) and rgb.dtype == np.float32
    assert np.all(np.isfinite(rgb))
    assert np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 1], rgb[..., 2])  # monochrome
    assert header["halo.method"] == "montecarlo"
    assert header["halo.units"] == "1/sr"
    assert scene_from_json_text(header["halo.scene"]) == scene_from_dict(GOOD)
    forward = float(header["halo.forward_fraction"])
    # energy: ∫p dΩ + forward ≈ 1 (lost light past 40 interactions is < 0.1 %)
    integral = float(np.sum(rgb[..., 1] * EquirectProjection(64, 32).solid_angles()))
    assert integral + forward == pytest.approx(1.0, abs=2e-3)
    assert sorted(os.listdir(tmp_path)) == ["scene.json", "sky.exr"]  # no temporary files left
    assert r.stdout.startswith("wrote ") and r.stderr == ""


def test_cli_preview_png(tmp_path):
    scene_path = _write(tmp_path, GOOD)
    r = _cli(scene_path, "--out", tmp_path / "sky.exr", *SMALL, "--preview", tmp_path / "sky.png")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "sky.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(os.listdir(tmp_path)) == ["scene.json", "sky.exr", "sky.png"]


def test_cli_spectral_scene(tmp_path):
    doc = {k: v for k, v in GOOD.items() if k != "refractive_index"}
    doc["spectral"] = 3
    out = tmp_path / "sky.exr"
    r = _cli(_write(tmp_path, doc), "--out", out, *SMALL)
    assert r.returncode == 0, r.stderr
    rgb, header = read_rgb_exr(out)
    assert np.all(np.isfinite(rgb)) and not np.array_equal(rgb[..., 0], rgb[..., 2])  # colour
    assert len(json.loads(header["halo.scene"])["wavelengths_nm"]) == 3


BAD_SCENES = [
    ("unknown key", dict(GOOD, colour="red"), "colour"),
    ("wrong type", {**GOOD, "sun": {"elevation_deg": "high"}}, "sun.elevation_deg"),
    ("out of range", {**GOOD, "sun": {"elevation_deg": 95}}, "sun.elevation_deg"),
    ("two optics keys", dict(GOOD, spectral=8), "spectral"),
    ("negative tilt", {**GOOD, "populations": [{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": -1}]}, "populations[0].tilt_sigma_deg"),
    ("tilt on random", {**GOOD, "populations": [{"aspect": 1, "orientation": "random", "tilt_sigma_deg": 1}]}, "populations[0].tilt_sigma_deg"),
    ("boolean number", dict(GOOD, refractive_index=True), "refractive_index"),
    ("NaN", json.dumps(GOOD).replace("1.31", "NaN"), "refractive_index"),
    ("malformed JSON", '{"sun": {"elevation_deg": 20}', "not valid JSON"),
]


@pytest.mark.parametrize("label, doc, field", BAD_SCENES, ids=[c[0] for c in BAD_SCENES])
def test_cli_bad_scene_exit_2_one_message_no_file(tmp_path, label, doc, field):
    scene_path = _write(tmp_path, doc)
    out = tmp_path / "sky.exr"
    r = _cli(scene_path, "--out", out, *SMALL, "--preview", tmp_path / "sky.png")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert field in lines[0]
    assert r.stdout == ""
    assert os.listdir(tmp_path) == ["scene.json"]


@pytest.mark.parametrize("which", ["missing", "folder", "binary"])
def test_cli_unreadable_scene_file(tmp_path, which):
    if which == "missing":
        scene_path = tmp_path / "nothere.json"
    elif which == "folder":
        scene_path = tmp_path / "adir"
        scene_path.mkdir()
    else:
        scene_path = tmp_path / "scene.json"
        scene_path.write_bytes(b"\xff\xfe\x00garbage")
    before = sorted(os.listdir(tmp_path))
    r = _cli(scene_path, "--out", tmp_path / "sky.exr", *SMALL)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "scene file" in lines[0] and str(scene_path.name) in lines[0]
    assert sorted(os.listdir(tmp_path)) == before


@pytest.mark.parametrize(
    "options, word",
    [
        (["--method", "montecarlo", "--rays", "0"], "--rays"),
        (["--method", "montecarlo", "--width", "0"], "--width"),
        (["--method", "montecarlo", "--height", "-3"], "--height"),
    ],
)
def test_cli_bad_options(tmp_path, options, word):
    scene_path = _write(tmp_path, GOOD)
    r = _cli(scene_path, "--out", tmp_path / "sky.exr", *options)
    assert r.returncode == 2 and word in r.stderr
    assert os.listdir(tmp_path) == ["scene.json"]


def test_cli_scene_outside_the_methods_cover(tmp_path):
    r = _cli(_write(tmp_path, GOOD), "--out", tmp_path / "sky.exr", "--method", "paper", "--width", "64", "--height", "32")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "paper" in lines[0] and "populations[0]" in lines[0]
    assert os.listdir(tmp_path) == ["scene.json"]


def test_cli_missing_output_folder(tmp_path):
    scene_path = _write(tmp_path, GOOD)
    r = _cli(scene_path, "--out", tmp_path / "no" / "sky.exr", *SMALL)
    assert r.returncode == 2 and "--out" in r.stderr


def _fake_method(maps, forward):
    def fn(scene, projection, n_values, **opts):
        return MethodResult(maps=np.broadcast_to(maps, (len(n_values), projection.height, projection.width)).astype(np.float32), forward_fraction=np.full(len(n_values), forward), info={"fake": True})

    return fn


def test_spectral_flat_phase_function_gives_grey(monkeypatch):
    # white balance (DESIGN §1): a wavelength-flat p gives R = G = B = p
    monkeypatch.setattr(render_module, "method_function", lambda m: _fake_method(np.float32(0.25), 0.1))
    scene = Scene(Sun(0.3), (Population(1.0),), Optics(None, (420.0, 500.0, 580.0, 660.0, 740.0)))
    res = render_scene(scene, method="table", width=16, height=8)
    assert res.rgb.shape == (8, 16, 3) and res.rgb.dtype == np.float32
    assert np.allclose(res.rgb, 0.25, atol=FLOAT32_TOL)
    assert res.forward_fraction == pytest.approx(0.1)
    assert res.info["fake"] and len(res.info["n_values"]) == 5
    # the index follows Warren & Brandt: red light (740 nm) sees a lower index than blue (420 nm)
    assert res.info["n_values"][0] > res.info["n_values"][-1]


def test_non_finite_values_never_reach_the_output(monkeypatch):
    maps = np.ones((8, 16), dtype=np.float32)
    maps[2, 3] = np.nan
    maps[5, 7] = np.inf
    monkeypatch.setattr(render_module, "method_function", lambda m: _fake_method(maps, float("nan")))
    res = render_scene(Scene(Sun(0.3), (Population(1.0),), Optics(1.31)), method="table", width=16, height=8)
    assert np.all(np.isfinite(res.rgb)) and math.isfinite(res.forward_fraction)
    assert res.rgb[2, 3, 0] == 0.0 and res.rgb[0, 0, 0] == 1.0
    assert any("non-finite" in w for w in res.info["warnings"])


def test_unknown_and_unavailable_methods(monkeypatch):
    with pytest.raises(ValueError, match="unknown method"):
        method_function("raytrace")
    monkeypatch.setitem(render_module._METHOD_FUNCTIONS, "paper", ("no_such_module_xyz", "render_paper"))
    with pytest.raises(MethodUnavailableError, match="not available"):
        method_function("paper")


def test_render_scene_montecarlo_and_exr_round_trip(tmp_path):
    scene = Scene(Sun(math.radians(15), 0.5, 0.0), (Population(1.0, Orientation("random")),), Optics(1.31))
    res = render_scene(scene, method="montecarlo", width=32, height=16, rays=20_000, seed=2)
    assert res.method == "montecarlo" and res.info["n_rays"] == 20_000
    path = tmp_path / "m.exr"
    write_render_exr(path, res)
    rgb, header = read_rgb_exr(path)
    assert np.array_equal(rgb, res.rgb)
    assert {k: header[k] for k in exr_header(res)} == exr_header(res)
    assert float(header["halo.forward_fraction"]) == res.forward_fraction


def test_cli_module_registered_in_dispatcher():
    from halo_addon.core.cli import build_parser

    args = build_parser().parse_args(["render", "s.json", "--out", "x.exr"])
    assert args.method == "table" and args.width == 1440 and args.height == 720 and args.seed == 0
