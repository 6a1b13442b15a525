"""SCENE.json schema (issue 3 §5): valid scenes, round trip, and every kind of bad input."""

import copy
import json
import math

import pytest

from halo_addon.core.ice import wavelength_range_nm
from halo_addon.core.scene import ORIENTATION_KINDS
from halo_addon.core.scene_json import PATH_CLASSES, SceneError, scene_from_dict, scene_from_json_text, scene_to_dict

#: Degrees → radians → degrees through 12 significant digits: exact to double rounding.
ANGLE_TOL_RAD = 1e-15

ISSUE_EXAMPLE = {
    "sun": {"elevation_deg": 20, "azimuth_deg": 0, "disk_diameter_deg": 0.53},
    "refractive_index": 1.31,
    "populations": [{"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 1.0, "weight": 1}],
}

EVERY_KIND = {
    "sun": {"elevation_deg": -5.5, "azimuth_deg": 370.25, "disk_diameter_deg": 0},
    "wavelengths_nm": [450, 550.5, 650],
    "populations": [
        {"aspect": 1, "orientation": "random", "weight": 0.5},
        {"aspect": 0.2, "orientation": "plate", "tilt_sigma_deg": 0, "weight": 0.3},
        {"aspect": 2, "orientation": "column", "tilt_sigma_deg": 1, "weight": 0.2},
        {"aspect": 2, "orientation": "parry", "tilt_sigma_deg": 0.5, "weight": 1},
        {"aspect": 0.3, "orientation": "lowitz", "tilt_sigma_deg": 3, "weight": 1},
        {
            "aspect": 3,
            "orientation": "axes",
            "weight": 1,
            "axes": {
                "x": {"dist": "uniform"},
                "y": {"dist": "normal", "mean_deg": 0, "sigma_deg": 0},
                "z": {"dist": "normal", "mean_deg": 10, "sigma_deg": 57.29577951308232},
            },
        },
    ],
    "max_internal": 3,
    "path_filter": ["60", "reflection"],
}


def test_issue_example_converts_degrees_to_radians():
    scene = scene_from_dict(ISSUE_EXAMPLE)
    assert scene.sun.elevation_rad == pytest.approx(math.radians(20), abs=ANGLE_TOL_RAD)
    assert scene.sun.disk_diameter_rad == pytest.approx(math.radians(0.53), abs=ANGLE_TOL_RAD)
    assert scene.optics.refractive_index == 1.31 and not scene.optics.spectral
    (pop,) = scene.populations
    assert pop.aspect == 0.2 and pop.weight == 1.0 and pop.orientation.kind == "plate"
    assert pop.orientation.tilt_sigma_rad == pytest.approx(math.radians(1.0), abs=ANGLE_TOL_RAD)
    assert scene.max_internal is None and scene.path_filter is None


def test_defaults_azimuth_disk_weight():
    d = {"sun": {"elevation_deg": 10}, "refractive_index": 1.31, "populations": [{"aspect": 1, "orientation": "random"}]}
    scene = scene_from_dict(d)
    assert scene.sun.azimuth_rad == 0.0
    assert scene.sun.disk_diameter_rad == pytest.approx(math.radians(0.53), abs=ANGLE_TOL_RAD)
    assert scene.populations[0].weight == 1.0


def test_every_kind_round_trips():
    scene = scene_from_dict(EVERY_KIND)
    assert [p.orientation.kind for p in scene.populations] == list(ORIENTATION_KINDS)
    d = scene_to_dict(scene)
    json.dumps(d)  # serialisable
    assert scene_from_dict(d) == scene
    assert d["sun"]["azimuth_deg"] == 370.25 and d["sun"]["elevation_deg"] == -5.5
    assert d["populations"][5]["axes"]["z"] == {"dist": "normal", "mean_deg": 10.0, "sigma_deg": 57.29577951308232}
    assert d["path_filter"] == ["60", "reflection"] and d["max_internal"] == 3
    axes = scene.populations[5].orientation.axes
    assert axes[2].sigma_rad == pytest.approx(1.0, abs=ANGLE_TOL_RAD)


def test_spectral_count_spreads_midpoints_over_the_table():
    lo, hi = wavelength_range_nm()
    d = dict(ISSUE_EXAMPLE)
    del d["refractive_index"]
    d["spectral"] = 4
    wl = scene_from_dict(d).optics.wavelengths_nm
    step = (hi - lo) / 4
    assert wl == pytest.approx([lo + step * (k + 0.5) for k in range(4)], abs=1e-9)
    assert scene_from_dict(scene_to_dict(scene_from_dict(d))).optics.wavelengths_nm == wl


def test_json_text_parses_and_reports_malformed():
    assert scene_from_json_text(json.dumps(ISSUE_EXAMPLE)) == scene_from_dict(ISSUE_EXAMPLE)
    with pytest.raises(SceneError, match="not valid JSON"):
        scene_from_json_text('{"sun": ')


def _with(path, value):
    """ISSUE_EXAMPLE with the value at ``path`` (tuple of keys/indices) replaced; None deletes."""
    d = copy.deepcopy(ISSUE_EXAMPLE)
    obj = d
    for key in path[:-1]:
        obj = obj[key]
    if value is _DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value
    return d


_DELETE = object()

BAD_CASES = [
    # (path to change, new value, expected field)
    (("colour",), 1, "colour"),
    (("sun", "elevation",), 20, "sun.elevation"),
    (("sun", "elevation_deg"), 90.5, "sun.elevation_deg"),
    (("sun", "elevation_deg"), -91, "sun.elevation_deg"),
    (("sun", "elevation_deg"), "20", "sun.elevation_deg"),
    (("sun", "elevation_deg"), True, "sun.elevation_deg"),
    (("sun", "elevation_deg"), _DELETE, "sun.elevation_deg"),
    (("sun", "azimuth_deg"), float("inf"), "sun.azimuth_deg"),
    (("sun", "azimuth_deg"), None, "sun.azimuth_deg"),
    (("sun", "disk_diameter_deg"), -0.1, "sun.disk_diameter_deg"),
    (("sun",), [20], "sun"),
    (("sun",), _DELETE, "sun"),
    (("refractive_index",), 1.0, "refractive_index"),
    (("refractive_index",), float("nan"), "refractive_index"),
    (("refractive_index",), False, "refractive_index"),
    (("refractive_index",), _DELETE, "refractive_index"),
    (("wavelengths_nm",), [550], "wavelengths_nm"),
    (("spectral",), 8, "spectral"),
    (("populations",), [], "populations"),
    (("populations",), {"aspect": 1}, "populations"),
    (("populations", 0), 3, "populations[0]"),
    (("populations", 0, "aspect"), 0, "populations[0].aspect"),
    (("populations", 0, "aspect"), _DELETE, "populations[0].aspect"),
    (("populations", 0, "weight"), -1, "populations[0].weight"),
    (("populations", 0, "weight"), 0, "populations[0].weight"),
    (("populations", 0, "orientation"), "needle", "populations[0].orientation"),
    (("populations", 0, "orientation"), _DELETE, "populations[0].orientation"),
    (("populations", 0, "tilt_sigma_deg"), -1, "populations[0].tilt_sigma_deg"),
    (("populations", 0, "tilt_sigma_deg"), _DELETE, "populations[0].tilt_sigma_deg"),
    (("populations", 0, "tilt"), 1, "populations[0].tilt"),
    (("populations", 0, "axes"), {"x": {"dist": "uniform"}}, "populations[0].axes"),
    (("max_internal",), -1, "max_internal"),
    (("max_internal",), 2.5, "max_internal"),
    (("max_internal",), True, "max_internal"),
    (("path_filter",), ["22"], "path_filter[0]"),
    (("path_filter",), [], "path_filter"),
    (("path_filter",), "60", "path_filter"),
]


@pytest.mark.parametrize("path, value, field", BAD_CASES, ids=[c[2] + "=" + repr(c[1])[:12] for c in BAD_CASES])
def test_bad_input_names_the_field(path, value, field):
    with pytest.raises(SceneError) as info:
        scene_from_dict(_with(path, value))
    assert info.value.field == field
    assert field in str(info.value)


def test_random_refuses_tilt_and_axes_needs_axes():
    d = _with(("populations", 0, "orientation"), "random")
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.field == "populations[0].tilt_sigma_deg"
    d = _with(("populations", 0, "orientation"), "axes")
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.field == "populations[0].tilt_sigma_deg"
    del d["populations"][0]["tilt_sigma_deg"]
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.field == "populations[0].axes"


@pytest.mark.parametrize(
    "axes, field",
    [
        ({"x": {"dist": "uniform"}, "y": {"dist": "uniform"}}, "populations[0].axes.z"),
        ({"x": {"dist": "uniform"}, "y": {"dist": "uniform"}, "z": {"dist": "uniform"}, "w": {}}, "populations[0].axes.w"),
        ({"x": {"dist": "gauss"}, "y": {"dist": "uniform"}, "z": {"dist": "uniform"}}, "populations[0].axes.x.dist"),
        ({"x": {"dist": "uniform", "sigma_deg": 1}, "y": {"dist": "uniform"}, "z": {"dist": "uniform"}}, "populations[0].axes.x.sigma_deg"),
        ({"x": {"dist": "uniform"}, "y": {"dist": "normal"}, "z": {"dist": "uniform"}}, "populations[0].axes.y.sigma_deg"),
        ({"x": {"dist": "uniform"}, "y": {"dist": "normal", "sigma_deg": -2}, "z": {"dist": "uniform"}}, "populations[0].axes.y.sigma_deg"),
        ({"x": {"dist": "uniform"}, "y": {"dist": "normal", "sigma_deg": 1, "mean_deg": "0"}, "z": {"dist": "uniform"}}, "populations[0].axes.y.mean_deg"),
    ],
)
def test_bad_axes_name_the_field(axes, field):
    d = {"sun": {"elevation_deg": 0}, "refractive_index": 1.31, "populations": [{"aspect": 1, "orientation": "axes", "axes": axes}]}
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.field == field


@pytest.mark.parametrize(
    "extra, field",
    [
        ({"wavelengths_nm": [389.9]}, "wavelengths_nm[0]"),
        ({"wavelengths_nm": [500, 780.5]}, "wavelengths_nm[1]"),
        ({"wavelengths_nm": []}, "wavelengths_nm"),
        ({"wavelengths_nm": 550}, "wavelengths_nm"),
        ({"spectral": 0}, "spectral"),
        ({"spectral": 2.5}, "spectral"),
        ({"spectral": True}, "spectral"),
    ],
)
def test_bad_spectral_optics(extra, field):
    d = {k: v for k, v in ISSUE_EXAMPLE.items() if k != "refractive_index"}
    d.update(extra)
    with pytest.raises(SceneError) as info:
        scene_from_dict(d)
    assert info.value.field == field


def test_two_optics_keys_refused():
    d = _with(("spectral",), 8)
    with pytest.raises(SceneError, match="exactly one") as info:
        scene_from_dict(d)
    assert info.value.field == "spectral"


def test_nan_literal_in_text_names_the_field():
    text = json.dumps(ISSUE_EXAMPLE).replace('"elevation_deg": 20', '"elevation_deg": NaN')
    with pytest.raises(SceneError) as info:
        scene_from_json_text(text)
    assert info.value.field == "sun.elevation_deg"


def test_path_classes_constant():
    assert PATH_CLASSES == ("reflection", "60", "90", "internal")
