"""``python -m halo_addon trace`` and ``table`` run as subprocesses: the JSON schema of issue 2
item 3, energy bookkeeping, the one-beam known value of known_values.md in the CLI output, the
readable table, bad input (exit 2, one line naming the option), and a coarse table bake that
prints its size, time and energy check."""

import sys
import pathlib
import json
import math
import os
import subprocess

import pytest

PYTHON = sys.executable
ROOT = str(pathlib.Path(__file__).resolve().parents[1])
#: The issue's bookkeeping bar: beams + truncated + pruned = 1.
ENERGY_TOL = 1e-9
#: known_values.md quotes the one-beam power to 6 decimals and the exit elevation to 3.
POWER6_TOL = 5e-7
DEG3_TOL = 5e-4
#: JSON floats are printed with repr: round-trip exact, so unit vectors are unit to rounding.
ROUNDING_TOL = 1e-12
#: A coarse table bakes in about a second (300 directions at 3°).
COARSE = ["--resolution-deg", "3"]


def _cli(*args, cwd=None):
    env = dict(os.environ, PYTHONPATH=ROOT)
    return subprocess.run([PYTHON, "-m", "halo_addon", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd or ROOT, env=env, timeout=120)


def _trace_json(*args):
    r = _cli("trace", *args, "--json")
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def plate_sun20():
    """Plate aspect 0.2, light towards (cos 20°, 0, sin 20°): θ = 70°, φ = 0° (known_values.md)."""
    return _trace_json("--aspect", 0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0)


def test_trace_json_schema(plate_sun20):
    out = plate_sun20
    assert set(out) == {"cross_section", "beams", "truncated", "pruned"}
    assert isinstance(out["cross_section"], float) and out["cross_section"] > 0.0
    assert isinstance(out["truncated"], float) and isinstance(out["pruned"], float)
    assert len(out["beams"]) > 10
    for beam in out["beams"]:
        assert set(beam) == {"direction", "power", "path"}
        assert len(beam["direction"]) == 3 and all(isinstance(x, float) for x in beam["direction"])
        assert abs(math.fsum(x * x for x in beam["direction"]) - 1.0) < ROUNDING_TOL
        assert isinstance(beam["power"], float) and beam["power"] > 0.0
        assert beam["path"] and all(isinstance(f, int) and 0 <= f <= 7 for f in beam["path"])


def test_trace_energy_and_cross_section(plate_sun20):
    out = plate_sun20
    total = math.fsum(b["power"] for b in out["beams"]) + out["truncated"] + out["pruned"]
    assert abs(total - 1.0) < ENERGY_TOL
    # cross-section closed form: top face (hexagon of side 0.5) × sin 20° + face 0 (0.5 × 0.2) ×
    # cos 20° + faces 1 and 5 × cos 20° cos 60°
    h = math.radians(20.0)
    hexagon = 1.5 * math.sqrt(3.0) * 0.25
    assert out["cross_section"] == pytest.approx(hexagon * math.sin(h) + 0.1 * math.cos(h) * 2.0, abs=ROUNDING_TOL)


def test_trace_paths_start_with_the_entry_face(plate_sun20):
    # lit faces for θ = 70°, φ = 0: top (6), face 0 and its neighbours 1 and 5
    lit = {0, 1, 5, 6}
    entries = {b["path"][0] for b in plate_sun20["beams"]}
    assert entries == lit
    s = (math.sin(math.radians(70.0)), 0.0, math.cos(math.radians(70.0)))
    for b in plate_sun20["beams"]:
        if len(b["path"]) == 1:  # external reflection: the mirror image of the incident ray
            assert b["path"][0] in lit
        assert all(f != g for f, g in zip(b["path"], b["path"][1:]))  # a face is never hit twice in a row
    # the external reflection off the top face travels up at 20°: (−cos 20°, 0, sin 20°) mirrored
    top = [b for b in plate_sun20["beams"] if b["path"] == [6]]
    assert len(top) == 1
    assert top[0]["direction"] == pytest.approx([-s[0], 0.0, s[2]], abs=ROUNDING_TOL)


def test_trace_one_beam_known_value(plate_sun20):
    beams = [b for b in plate_sun20["beams"] if b["path"] == [6, 3]]
    assert len(beams) == 1
    assert beams[0]["power"] == pytest.approx(0.068349, abs=POWER6_TOL)
    assert math.degrees(math.asin(beams[0]["direction"][2])) == pytest.approx(-65.886, abs=DEG3_TOL)


def test_trace_max_internal_limits_path_length():
    for k in (0, 2):
        out = _trace_json("--aspect", 1.0, "--n", 1.31, "--theta-deg", 55, "--phi-deg", 12, "--max-internal", k)
        assert max(len(b["path"]) for b in out["beams"]) == k + 2
        assert out["truncated"] > 0.0
        total = math.fsum(b["power"] for b in out["beams"]) + out["truncated"] + out["pruned"]
        assert abs(total - 1.0) < ENERGY_TOL


def test_trace_readable_table():
    r = _cli("trace", "--aspect", 0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0, "--max-internal", 0)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert "cross-section" in r.stdout and "path" in lines[2]
    row = [line for line in lines if line.rstrip().endswith(" 6 3")]
    assert len(row) == 1
    power, deviation = map(float, row[0].split()[:2])
    assert power == pytest.approx(0.068349, abs=2 * POWER6_TOL)  # printed to 5 digits (±5e-7) + the value's rounding
    # deviation = 180° − angle between the incident travel direction and the beam's: exit
    # elevation −65.886° against incident travel elevation −20° in the same vertical plane
    assert deviation == pytest.approx(65.886 - 20.0, abs=2e-3)  # printed to 3 decimals
    assert "energy residual" in lines[-1]


@pytest.mark.parametrize("args, option", [
    (["--aspect", -0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0], "--aspect"),
    (["--aspect", "plate", "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0], "--aspect"),
    (["--aspect", 0.2, "--n", 0.9, "--theta-deg", 70, "--phi-deg", 0], "--n"),
    (["--aspect", 0.2, "--n", "nan", "--theta-deg", 70, "--phi-deg", 0], "--n"),
    (["--aspect", 0.2, "--n", 1.31, "--theta-deg", "nan", "--phi-deg", 0], "--theta-deg"),
    (["--aspect", 0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", "inf"], "--phi-deg"),
    (["--aspect", 0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0, "--max-internal", 2.5], "--max-internal"),
    (["--aspect", 0.2, "--n", 1.31, "--theta-deg", 70, "--phi-deg", 0, "--max-internal", -1], "--max-internal"),
])
def test_trace_bad_input_exit_2_naming_the_option(args, option):
    r = _cli("trace", *args, "--json")
    assert r.returncode == 2
    assert r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], r.stderr


def test_trace_missing_option_exit_2():
    r = _cli("trace", "--aspect", 0.2, "--n", 1.31, "--theta-deg", 70)
    assert r.returncode == 2 and "--phi-deg" in r.stderr


def test_table_coarse_prints_size_time_energy(tmp_path):
    table3d = pytest.importorskip("halo_addon.core.table3d")
    out = tmp_path / "plate.exr"
    cache = tmp_path / "cache"
    r = _cli("table", "--aspect", 0.2, "--n", 1.31, *COARSE, "--out", out, "--cache-dir", cache)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    assert "beams" in text and "per direction" in text and "bytes" in text
    assert "time:" in text and "energy:" in text and "prune_tol" in text
    assert out.exists() and out.read_bytes()[:4] == b"\x76\x2f\x31\x01"  # OpenEXR magic number
    assert len(list(cache.iterdir())) == 1
    # second run: the same inputs come from the cache; --json gives the figures
    r2 = _cli("table", "--aspect", 0.2, "--n", 1.31, *COARSE, "--cache-dir", cache, "--json")
    assert r2.returncode == 0, r2.stderr
    summary = json.loads(r2.stdout)
    assert summary["cache_hit"] is True
    # 3° steps over θ 0–90°, φ 0–30°: 30 × 10 cells, or 31 × 11 nodes with the edges included
    spec = table3d.TableSpec(0.2, 1.31, resolution_deg=3.0)
    assert summary["directions"] == spec.n_theta * spec.n_phi
    assert 30 * 10 <= summary["directions"] <= 31 * 11
    assert summary["beams_per_direction"] == pytest.approx(summary["beams"] / summary["directions"])
    assert summary["max_energy_residual"] < ENERGY_TOL
    assert 0.0 <= summary["max_truncated"] < 0.05 and 0.0 <= summary["max_pruned"] < 0.05
    assert summary["bytes"] > 0 and summary["bake_seconds"] > 0.0
    assert f"{summary['directions']} directions" in text and f"{summary['bytes']} bytes" in text


@pytest.mark.parametrize("args, option", [
    (["--aspect", 0.0, "--n", 1.31], "--aspect"),
    (["--aspect", 1.0, "--n", 1.0], "--n"),
    (["--aspect", 1.0, "--n", 1.31, "--resolution-deg", 0], "--resolution-deg"),
    (["--aspect", 1.0, "--n", 1.31, "--resolution-deg", "fine"], "--resolution-deg"),
    (["--aspect", 1.0, "--n", 1.31, "--max-internal", "three"], "--max-internal"),
    (["--aspect", 1.0, "--n", 1.31, "--out", "/nonexistent-folder/t.exr"], "--out"),
    (["--aspect", 1.0, "--n", 1.31, "--out", "table.png"], "--out"),
])
def test_table_bad_input_exit_2_naming_the_option(args, option, tmp_path):
    r = _cli("table", *args, cwd=tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and option in lines[0], r.stderr
    assert os.listdir(tmp_path) == []
