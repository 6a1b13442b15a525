"""Benchmark package: the CI run of the speed–accuracy chart, its bookkeeping, and the tables command.

Evidence: the output schema issue 5 §1 asks for (JSON fields, PNG, markdown), closed forms
(N^−½ extrapolation and interpolation, the relative L1 of a scaled map), DESIGN §4's scene
definitions, and invariants (more rays → less Monte Carlo error; more reflections → slower
tracing). No timing is asserted: these are benchmark figures, never timed tests.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from halo_addon.bench import speed_accuracy, tables
from halo_addon.bench.measure import error
from halo_addon.bench.reference_cli import select_scenes
from halo_addon.bench.scenes import build_scenes, targets

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Float round-off of the closed-form checks (log/exp and float sums).
CLOSED_FORM_RTOL = 1e-9
#: The relative L1 of a map scaled by (1 + ε) is ε up to float32 storage of the maps.
SCALED_MAP_RTOL = 1e-5
#: The quick run must fit in CI (issue 5 §1); generous for a loaded 2-core machine.
QUICK_TIMEOUT_S = 240


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    out = tmp / "out"
    env = dict(os.environ, HALO_BENCH_DIR=str(tmp / "cache"), PYTHONPATH=ROOT)
    proc = subprocess.run([sys.executable, "-m", "halo_addon.bench", "speed-accuracy", "--quick", "--out", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=QUICK_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "speed_accuracy.json") as f:
        doc = json.load(f)
    return doc, out, proc.stdout


def test_quick_json_has_every_field_issue5_asks_for(quick_run):
    doc, _, _ = quick_run
    assert doc["quick"] is True and doc["repeats"] >= 3
    assert doc["machine"]["cores"] >= 1 and doc["elapsed_s"] > 0
    s = doc["scenes"]["S2"]
    methods = {p["method"] for p in s["points"]}
    assert methods == {"table", "montecarlo"}
    for p in s["points"]:
        assert len(p["times_s"]) >= 3 and p["time_s"] == pytest.approx(float(np.median(p["times_s"])))
        assert p["peak_mib"] > 0 and p["cpu_s"] > 0 and p["extrapolated"] is False
        assert math.isfinite(p["error"]) and p["error"] > 0 and p["metric"] == "coarse"
        assert p["setting"]["method"] == p["method"]
    ref = s["reference"]
    assert ref["error_estimate"] > 0 and ref["mc_crosscheck_coarse"] > 0 and ref["setting"]["method"] == "table"
    res = ref["resolution_check"]
    assert res["error"] > 0 and res["setting"]["table_resolution_deg"] == 2 * ref["setting"]["table_resolution_deg"]
    assert s["mc_extrapolated"] and all(p["extrapolated"] for p in s["mc_extrapolated"])
    assert {r["label"] for r in s["ratios"]} == {p["label"] for p in s["points"] if p["method"] == "table"}
    assert all(r["ratio"] > 0 and r["ratio_cpu"] > 0 for r in s["ratios"])
    assert s["mc_slope"] < 0 and isinstance(s["mc_extrapolation_valid"], bool)


def test_quick_writes_png_and_markdown(quick_run):
    _, out, stdout = quick_run
    for name in ("speed_accuracy.png", "speed_accuracy_cpu.png"):
        with open(out / name, "rb") as f:
            head = f.read(8)
        assert head == b"\x89PNG\r\n\x1a\n" and os.path.getsize(out / name) > 10_000
    md = (out / "speed_accuracy.md").read_text()
    assert "| S2 | table |" in md and "(extrapolated) *" in md
    assert "took" in stdout  # the run says how long it took


def test_quick_montecarlo_error_falls_with_rays(quick_run):
    doc, _, _ = quick_run
    mc = sorted((p for p in doc["scenes"]["S2"]["points"] if p["method"] == "montecarlo"), key=lambda p: p["setting"]["rays"])
    assert mc[-1]["error"] < mc[0]["error"]


def _synthetic_mc(a=0.5, rate=1e6, rays=(1 << 14, 1 << 16, 1 << 18)):
    return [{"method": "montecarlo", "extrapolated": False, "setting": {"rays": n}, "time_s": n / rate,
             "error": a / math.sqrt(n)} for n in rays]


def test_mc_time_at_error_inverts_an_exact_inverse_square_root_law():
    a, rate = 0.5, 1e6
    pts = _synthetic_mc(a, rate)
    for e, extrapolated in ((a / math.sqrt(1 << 15), False), (a / math.sqrt(1 << 24), True)):
        t, ext = speed_accuracy.mc_time_at_error(pts, e)
        assert ext is extrapolated
        assert t == pytest.approx((a / e) ** 2 / rate, rel=CLOSED_FORM_RTOL)


def test_extrapolated_mc_points_follow_inverse_square_root_and_linear_time():
    pts = _synthetic_mc()
    ext = speed_accuracy.extrapolate_mc(pts, down_to_error=1e-4)
    assert ext and ext[-1]["error"] < 1e-4
    for p in ext:
        n = p["setting"]["rays"]
        assert p["extrapolated"] and p["error"] == pytest.approx(0.5 / math.sqrt(n), rel=CLOSED_FORM_RTOL)
        assert p["time_s"] == pytest.approx(n / 1e6, rel=CLOSED_FORM_RTOL)


def test_relative_l1_of_a_scaled_map_is_the_scale_error():
    scene = build_scenes()["S2"][0]
    rng = np.random.default_rng(3)
    ref = rng.random((360, 720)).astype(np.float32) + 0.1
    ref_rgb = np.repeat(ref[..., None], 3, axis=-1)
    assert error(ref_rgb, ref_rgb, scene, "coarse") == 0.0
    assert error(1.1 * ref_rgb, ref_rgb, scene, "coarse") == pytest.approx(0.1, rel=SCALED_MAP_RTOL)


def test_scenes_are_design_section4():
    sc = build_scenes()
    expect = {"S1": (1.0, "random", None, None), "S2": (0.2, "plate", 1.0, 20.0), "S3": (2.0, "column", 1.0, 25.0),
              "S4": (2.0, "parry", 0.5, 10.0)}
    for name, (aspect, kind, sigma_deg, elev_deg) in expect.items():
        scene = sc[name][0]
        (pop,) = scene.populations
        assert pop.aspect == aspect and pop.orientation.kind == kind
        assert scene.optics.refractive_index == 1.31 and math.degrees(scene.sun.disk_diameter_rad) == pytest.approx(0.53)
        if sigma_deg is not None:
            assert math.degrees(pop.orientation.tilt_sigma_rad) == pytest.approx(sigma_deg)
            assert math.degrees(scene.sun.elevation_rad) == pytest.approx(elev_deg)
    s6 = sc["S6"][0]
    assert len(s6.optics.wavelengths_nm) >= 16 and math.degrees(s6.sun.elevation_rad) == pytest.approx(25.0)
    got = [(p.aspect, p.orientation.kind, p.weight) for p in s6.populations]
    assert got == [(1.0, "random", 0.5), (0.2, "plate", 0.3), (2.0, "column", 0.2)]
    for name in ("S5u", "S5n1.0", "S5n0.5"):
        (pop,) = sc[name][0].populations
        law_x, law_y, law_z = pop.orientation.axes
        assert pop.orientation.kind == "axes" and law_y.sigma_rad == 0.0 and law_z.sigma_rad == 0.0
    assert sc["S5n1.0"][0].populations[0].orientation.axes[0].sigma_rad == 1.0
    assert sc["S5n0.5"][0].populations[0].orientation.axes[0].sigma_rad == 0.5
    assert targets("S1")["speed_accuracy"] == (0.002, 0.5, 1000.0) and targets("S3")["renderer"] == (0.01, 10.0)


def test_domain_directions_cover_the_fundamental_domain_by_solid_angle():
    s = tables.domain_directions(4000)
    theta = np.degrees(np.arccos(s[:, 2]))
    phi = np.degrees(np.arctan2(s[:, 1], s[:, 0]))
    assert theta.min() >= 0 and theta.max() <= 90 and phi.min() >= 0 and phi.max() <= 30
    # Equal solid angle on the hemisphere: cos θ uniform on [0, 1], mean 1/2 (lattice error ~1/N).
    assert np.mean(s[:, 2]) == pytest.approx(0.5, abs=1e-3)


def test_tables_command_figures(tmp_path):
    path = tmp_path / "tables.json"
    env = dict(os.environ, PYTHONPATH=ROOT)
    proc = subprocess.run([sys.executable, "-m", "halo_addon.bench", "tables", "--aspects", "1", "--resolution-deg", "10",
                           "--directions", "60", "--json", str(path)], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=QUICK_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads(path.read_text())
    (row,) = doc["tables"]
    assert row["bytes_on_disk"] > 0 and row["bytes_in_memory"] > 0 and row["beams_per_direction"] > 1
    assert row["reload_seconds"] > 0 and row["table_prune_tol"] > 0 and row["max_truncated"] <= row["remainder_tol"]
    by_k = {t["max_internal"]: t for t in doc["throughput"]["1"]}
    assert set(by_k) == {0, 3, 7, None}
    # More internal reflections trace more beams per direction.
    assert by_k[0]["beams_per_direction"] < by_k[3]["beams_per_direction"] < by_k[7]["beams_per_direction"]
    assert "bake s" in proc.stdout and "dirs/s" in proc.stdout


def test_fewer_than_three_repeats_is_refused():
    env = dict(os.environ, PYTHONPATH=ROOT)
    proc = subprocess.run([sys.executable, "-m", "halo_addon.bench", "speed-accuracy", "--quick", "--repeats", "2"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--repeats" in proc.stderr


def test_unknown_scene_is_named():
    with pytest.raises(SystemExit, match="S9"):
        select_scenes("S1,S9", ["S1", "S2"])


def test_merged_runs_keep_every_scene_and_its_code_version(tmp_path):
    def doc(started, head, names):
        return {"started_utc": started, "command": "c", "elapsed_s": 1.0, "machine": {"code": {"head": head}},
                "scenes": {n: {"points": []} for n in names}}

    paths = []
    for i, d in enumerate((doc("t1", "aaa", ["S2", "S1"]), doc("t2", "bbb", ["S6"]))):
        paths.append(str(tmp_path / f"{i}.json"))
        with open(paths[-1], "w") as f:
            json.dump(d, f)
    merged = speed_accuracy.merge_documents(paths)
    assert list(merged["scenes"]) == ["S1", "S2", "S6"]  # DESIGN §4's order, not the runs'
    assert merged["scenes"]["S6"]["code"]["head"] == "bbb" and merged["scenes"]["S1"]["code"]["head"] == "aaa"
    assert [p["started_utc"] for p in merged["parts"]] == ["t1", "t2"] and merged["elapsed_s"] == 2.0


def test_cone_wavelengths_reach_the_quality_label_and_json():
    from halo_addon.bench.measure import Setting

    s = Setting("table", 1.0, 1 << 20, integrator="cone", cone_kinds=("column",), cone_wavelengths=8)
    assert s.quality().cone_wavelengths == 8 and s.quality().cone_kinds == ("column",)
    assert s.label() == "table cone 8 λ (column) 1° + lattice 2^20"
    assert s.as_dict()["cone_wavelengths"] == 8
    plain = Setting("table", 1.0, 1 << 20, integrator="cone", cone_kinds=("column",))
    assert plain.quality().cone_wavelengths is None and "cone_wavelengths" not in plain.as_dict()
    assert plain.label() == "table cone (column) 1° + lattice 2^20"
    assert Setting("table", 0.5, 1, integrator="cone").label() == "table cone 0.5°"


def test_cone_settings_label_says_fine_or_the_grid():
    """A cone setting that only refines the defaults (the references') reads "fine"; one that
    coarsens says its polar grid and any other field, so two such points never share a label."""
    from halo_addon.bench.measure import Setting
    from halo_addon.bench.reference import FINE_CONE

    cone = dict(integrator="cone", cone_kinds=("column",), cone_wavelengths=5)
    assert Setting("table", 0.25, 1 << 25, cone_settings=FINE_CONE, **cone).label() == \
        "table cone fine 5 λ (column) 0.25° + lattice 2^25"
    coarse = Setting("table", 1.0, 1 << 21, cone_settings=(("d_step_deg", 0.2), ("alpha_step_deg", 0.5)), **cone)
    assert coarse.label() == "table cone 5 λ (column) 1° grid 0.2°×0.5° + lattice 2^21"
    assert coarse.quality().cone().alpha_step_deg == 0.5 and coarse.as_dict()["cone_settings"]["d_step_deg"] == 0.2
    other = Setting("table", 1.0, 1, integrator="cone", cone_settings=(("alpha_step_deg", 0.5), ("faint_power", 0.01)))
    assert other.label() == "table cone 1° grid 0.1°×0.5°, faint_power 0.01"


def test_random_table_cell_reaches_the_quality_label_and_json():
    from halo_addon.bench.measure import Setting

    s = Setting("table", 1.0, 1 << 19, random_table_resolution_deg=0.5)
    assert s.quality().random_resolution_deg() == 0.5 and s.quality().table_resolution_deg == 1.0
    assert s.label() == "table 1° 2^19, random 0.5°"
    assert s.as_dict()["random_table_resolution_deg"] == 0.5
    plain = Setting("table", 1.0, 1 << 19)
    assert plain.quality().random_resolution_deg() == 1.0 and "random_table_resolution_deg" not in plain.as_dict()


def test_supersample_reaches_the_quality_label_and_json():
    from halo_addon.bench.measure import Setting
    from halo_addon.bench.reference import full_reference_specs
    from halo_addon.core.render_table import DEFAULT_SUPERSAMPLE, REFERENCE_SUPERSAMPLE, TableQuality

    s = Setting("table", 0.5, 1 << 19, supersample=2)
    assert s.quality().supersample == 2 and s.as_dict()["supersample"] == 2
    assert s.label() == "table 0.5° 2^19 2× grid"
    assert Setting("table", 0.5, 1 << 19).quality().supersample == DEFAULT_SUPERSAMPLE
    # every oriented reference and its check on the finer grid; the random profile needs none
    for name, spec in full_reference_specs().items():
        if name != "S1":
            assert spec.setting.supersample == spec.check.supersample == REFERENCE_SUPERSAMPLE > DEFAULT_SUPERSAMPLE
    for bad in (0, 9, 2.5):
        with pytest.raises(ValueError, match="supersample"):
            TableQuality("t", 1.0, 1 << 12, supersample=bad)


def test_wavelength_share_floor_reaches_the_quality_label_and_json():
    from halo_addon.bench.measure import Setting
    from halo_addon.core.render_table import WAVELENGTH_SHARE_FLOOR

    s = Setting("table", 1.0, 1 << 20, wavelength_share_floor=1.0)
    assert s.quality().wavelength_share_floor == 1.0
    assert s.label() == "table 1° 2^20, equal λ shares"
    assert s.as_dict()["wavelength_share_floor"] == 1.0
    assert Setting("table", 1.0, 1 << 20, wavelength_share_floor=0.5).label() == "table 1° 2^20, λ share floor 0.5"
    plain = Setting("table", 1.0, 1 << 20)
    assert plain.quality().wavelength_share_floor == WAVELENGTH_SHARE_FLOOR
    assert "wavelength_share_floor" not in plain.as_dict()


def test_chart_labels_abbreviate_every_part_of_a_label():
    """The chart's annotations: the docstring's two examples, and the equal-shares suffix."""
    from halo_addon.bench.chart import short_label

    assert short_label("table cone 5 λ (column) 1° + lattice 2^21, random 0.5°") == "cone 5λ 1°+2^21 r0.5°"
    assert (short_label("table cone 5 λ (column) 1° alpha_band_tol 0.01, column_arc_target_deg 0.8 + lattice "
                        "2^20 on 0.5°, random 0.5°") == "cone 5λ 1° αtol0.01, arc0.8+2^20/0.5° r0.5°")
    assert short_label("table cone 5 λ (column) 1° + lattice 2^20 on 0.5°, random 0.5°, equal λ shares").endswith(" eqλ")


def test_chart_series_tell_grids_integrators_and_kept_blur_apart():
    """Each table point is drawn in exactly one series: a cone point on another map grid gets its
    own (it was drawn in none before), and in a panel where points took their splats' blur out
    the ones that kept it are marked; older panels (no point names the deblur) are unchanged."""
    from halo_addon.bench.chart import series_label

    def pt(**st):
        return {"method": "table", "setting": st}

    cone = dict(integrator="cone")
    assert series_label(pt(splat_deblur=True), True) == "table"
    assert series_label(pt(splat_deblur=True, **cone), True) == "table, cone"
    assert series_label(pt(splat_deblur=True, supersample=2, **cone), True) == "table, cone, other map grid"
    assert series_label(pt(splat_deblur=True, supersample=2), True) == "table, other map grid"
    assert series_label(pt(splat_deblur=True, exit_model="linear"), True) == "table, first-order exits"
    assert series_label(pt(**cone), True) == "table, splats not deblurred"
    assert series_label(pt(**cone), False) == "table, cone"
    assert series_label(pt(supersample=4), False) == "table, other map grid"
    assert series_label({"method": "paper", "setting": {}}, True) == "paper"
