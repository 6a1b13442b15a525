"""The 'Auto from Camera' quality in Blender: camera → plan → bake of the plan's size.

The expected map sizes are worked out by hand from the planner's rule (DESIGN §3,
:mod:`halo_addon.core.auto`): a map pixel as large as the camera's pixel (horizontal FOV over
the image width), clamped to [half the solar disk, 1°], and a width of 4·⌈90° / pixel⌉.
"""

import math

import pytest

import blender_helpers as bh
from blender_helpers import blender_clean_exit, bpy  # noqa: F401 (the fixture is autouse)
from test_blender_addon import _draw, _file_state, _StubLayout

from halo_addon.blender import gather, nodes, ops, panels
from halo_addon.blender.sun import find_sun
from halo_addon.core import render_table
from halo_addon.core.auto import plan

#: The camera's FOV is a float32 RNA property: agreement with the set angle to this, radians.
FOV_TOLERANCE_RAD = 1e-6
#: The solar disk given to the Sun lamp, degrees (its pixel floor is half of it).
SOLAR_DISK_DEG = 0.53
#: Loose tolerance so the bake stays at the planner's fewest orientations (fast test).
LOOSE_TOLERANCE = 0.2


def _auto_scene(size_x, size_y, fov_deg, percentage=100):
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 20.0)
    lamp.data.angle = math.radians(SOLAR_DISK_DEG)
    bh.add_camera(scene, bh.sun_direction(20.0, 0.0), fov_deg)
    scene.render.resolution_x, scene.render.resolution_y = size_x, size_y
    scene.render.resolution_percentage = percentage
    world = nodes.ensure_world(scene)
    world.halo.quality = "AUTO"
    world.halo.tolerance = LOOSE_TOLERANCE
    return scene, world


def test_auto_with_a_64px_100deg_camera_bakes_the_plans_small_map():
    scene, world = _auto_scene(64, 64, 100.0)
    view = gather.camera_view(scene)
    assert (view.width_px, view.height_px) == (64, 64)
    assert view.fov_rad == pytest.approx(math.radians(100.0), abs=FOV_TOLERANCE_RAD)
    auto = gather.auto_plan(world.halo, scene, find_sun(world, scene))
    # 100° / 64 px = 1.56° per pixel, clamped to the 1° ceiling → 360 × 180.
    assert (auto.map_width, auto.map_height) == (360, 180)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    image = bpy.data.images[nodes.image_name(world)]
    assert tuple(image.size) == (auto.map_width, auto.map_height)
    info = world.halo.bake_info
    assert info.startswith("auto: 360×180 map, ") and f"2^{int(math.log2(auto.orientations))} orientations" in info and "monochrome" in info


def test_auto_spectral_bake_uses_the_plans_wavelength_count_not_the_property():
    scene, world = _auto_scene(64, 64, 100.0)
    world.halo.spectral, world.halo.wavelength_count = True, 64
    sun = find_sun(world, scene)
    auto = gather.auto_plan(world.halo, scene, sun)
    # At 1° map pixels the 0.95° dispersion band is barely resolved; tolerance 20 % → 4 bands.
    assert auto.wavelength_count == 4
    _, _, core_scenes, quality, planned = ops.prepare_bake(scene)
    # The bake follows the plan probed with the crystals in the camera's view: never the
    # property's 64 bands, never more than the camera-only plan (probing only drops), and
    # its lattice; the map size is the camera's.
    assert len(core_scenes[0].optics.wavelengths_nm) == planned.wavelength_count <= auto.wavelength_count
    assert quality["table_quality"].orientations == planned.orientations
    assert (planned.map_width, planned.map_height) == (auto.map_width, auto.map_height)


def test_a_1920x1080_render_gives_a_larger_map_than_64x64():
    small_scene, small_world = _auto_scene(64, 64, 100.0)
    small = gather.auto_plan(small_world.halo, small_scene, find_sun(small_world, small_scene))
    scene, world = _auto_scene(1920, 1080, 100.0)
    view = gather.camera_view(scene)
    assert (view.width_px, view.height_px) == (1920, 1080)
    big = gather.auto_plan(world.halo, scene, find_sun(world, scene))
    # 100° / 1920 px = 0.052°, below half the 0.53° disk → 0.265° pixels → 4·⌈339.6⌉ = 1360.
    assert (big.map_width, big.map_height) == (1360, 680)
    assert big.map_width > small.map_width and big.map_height > small.map_height
    # Render percentage counts: 50 % of 1920 px is 960 px.
    half_scene, _ = _auto_scene(1920, 1080, 100.0, percentage=50)
    assert gather.camera_view(half_scene).width_px == 960


def test_vertical_sensor_fit_and_panoramic_camera_fields_of_view():
    scene, _ = _auto_scene(1000, 500, 90.0)
    cam = scene.camera.data
    cam.sensor_fit = "VERTICAL"
    cam.sensor_height = cam.sensor_width  # 90° across the image height
    # Horizontal half-angle: atan(tan 45° × 1000/500) = atan 2.
    assert gather.camera_view(scene).fov_rad == pytest.approx(2.0 * math.atan(2.0), abs=FOV_TOLERANCE_RAD)
    cam.type = "PANO"
    cam.panorama_type = "EQUIRECTANGULAR"
    assert gather.camera_view(scene).fov_rad == pytest.approx(2.0 * math.pi)


def test_auto_without_a_camera_reports_a_clear_error_and_changes_nothing():
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0)
    world = nodes.ensure_world(scene)
    ops.ensure_initialised(world.halo)
    world.halo.quality = "AUTO"
    assert scene.camera is None
    before = _file_state()
    problem = ops.bake_problem(scene)
    assert problem is not None and "camera" in problem
    with pytest.raises(RuntimeError, match="scene camera"):  # bpy turns an ERROR report into RuntimeError
        bpy.ops.halo.bake()
    with pytest.raises(ops.BakeError, match="scene camera"):
        ops.BakeJob(scene)
    assert _file_state() == before and not world.halo.bake_method


def test_quality_panel_draws_tolerance_only_for_auto():
    scene, world = _auto_scene(64, 64, 100.0)
    for quality, shown in (("AUTO", True), ("PREVIEW", False)):
        world.halo.quality = quality
        log = []
        with bpy.context.temp_override(world=world):
            _draw(panels.HALO_PT_world_halo_quality, bpy.context, _StubLayout(log))
        names = {name for kind, name in log if kind == "prop"}
        assert {"quality", "spectral", "wavelength_count"} <= names
        assert ("tolerance" in names) == shown


def test_auto_plan_in_blender_matches_the_core_planner_for_the_lamps_disk():
    """The gathered disk diameter (the Sun lamp's angle) reaches the planner."""
    scene, world = _auto_scene(1920, 1080, 100.0)
    lamp = next(o for o in scene.objects if o.type == "LIGHT")
    lamp.data.angle = math.radians(1.6)  # a 1.6° disk: the pixel floor becomes 0.8° → 4·⌈112.5⌉ = 452
    sun = find_sun(world, scene)
    auto = gather.auto_plan(world.halo, scene, sun)
    assert (auto.map_width, auto.map_height) == (452, 226)
    assert auto == plan(gather.camera_view(scene), world.halo.tolerance, math.degrees(sun.disk_diameter_rad), False)


def test_an_auto_bake_with_a_trial_renders_it_and_reports_the_check():
    """compute_halo's Auto path: a plan with a trial lattice renders two trials (and the plan's
    count only if they are too noisy), and the bake's info carries the check."""
    import dataclasses

    from halo_addon.core.auto import AutoPlan
    from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun

    core = Scene(Sun(math.radians(20.0)), (Population(0.2, Orientation("plate", math.radians(1.0))),), Optics(1.31))
    auto = AutoPlan(180, 90, 2.0, 2.0, 1 << 16, 1, 0.05, 0.02, 0.0, trial_orientations=1 << 14, lattice_budget=0.04)
    quality = gather.quality_settings("AUTO", auto, None)
    for budget, renders in ((1.0, 2), (1e-6, 3)):  # a trial always kept, then never
        result, note = ops.compute_halo(core, dict(quality, auto=dataclasses.replace(auto, lattice_budget=budget)))
        check = result.info["auto_check"]
        assert note == "" and result.rgb.shape == (90, 180, 3) and check["renders"] == renders
        assert check["trial_orientations"] == 1 << 14 and check["measured_noise"] > 0.0
        assert check["orientations"] == (1 << 14 if renders == 2 else 1 << 16)


def test_the_bake_info_reports_the_trials():
    from types import SimpleNamespace

    def res(accepted, noise):
        return SimpleNamespace(info={"auto_check": {"trial_orientations": 1 << 16, "accepted": accepted,
                                                    "measured_noise": noise}})

    assert ops._describe_checks([SimpleNamespace(info={})]) == ""
    assert ops._describe_checks([res(True, 0.006)]) == ", trial 2×2^16 kept (measured noise 0.6%)"
    assert "too noisy (3.0%)" in ops._describe_checks([res(False, 0.03)])
    assert "kept for 1 of 2 elevations" in ops._describe_checks([res(True, 0.01), res(False, 0.03)])


def test_an_auto_bake_with_the_cone_renders_once_without_a_trial_unless_a_law_needs_the_lattice():
    """The cone has no orientation noise to verify: an Auto plan with a trial renders once when
    every oriented population is a plate or column law; with a Parry population (the lattice's)
    the trial check runs as before, and the info names both integrators."""
    from halo_addon.core.auto import AutoPlan
    from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun

    plates = Population(0.2, Orientation("plate", math.radians(1.0)))
    parry = Population(2.0, Orientation("parry", math.radians(0.5)))
    auto = AutoPlan(180, 90, 2.0, 2.0, 1 << 16, 1, 0.05, 0.02, 0.0, trial_orientations=1 << 14, lattice_budget=1.0)
    quality = gather.quality_settings("AUTO", auto, None, "CONE")
    assert quality["table_quality"].integrator == "cone"
    only_plates = Scene(Sun(math.radians(20.0)), (plates,), Optics(1.31))
    result, note = ops.compute_halo(only_plates, quality)
    assert note == "" and "auto_check" not in result.info and result.info["integrators"] == ["cone"]
    mixed = Scene(Sun(math.radians(20.0)), (plates, parry), Optics(1.31))
    result, note = ops.compute_halo(mixed, quality)
    assert result.info["auto_check"]["renders"] == 2
    assert sorted(set(result.info["integrators"])) == ["cone", "lattice"]


def test_cone_for_columns_integrates_columns_by_the_cone_and_plates_by_the_lattice():
    """Quality ▸ Integrator ▸ Cone for Columns: the table quality takes the cone for column laws
    only, so a plates + columns scene runs both integrators (and, with Auto, keeps its trial
    check: the plates are lattice-sampled), while columns alone render once without a trial."""
    from halo_addon.core.auto import AutoPlan
    from halo_addon.core.scene import Optics, Orientation, Population, Scene, Sun

    plates = Population(0.2, Orientation("plate", math.radians(1.0)))
    columns = Population(2.0, Orientation("column", math.radians(1.0)))
    preview = gather.quality_settings("PREVIEW", integrator="CONE_COLUMNS")["table_quality"]
    assert (preview.integrator, preview.cone_kinds) == ("cone", ("column",))
    assert preview.cone_wavelengths == render_table.CONE_WAVELENGTH_NODES  # a spectral bake's cone nodes
    auto = AutoPlan(180, 90, 2.0, 2.0, 1 << 16, 1, 0.05, 0.02, 0.0, trial_orientations=1 << 14, lattice_budget=1.0)
    quality = gather.quality_settings("AUTO", auto, None, "CONE_COLUMNS")
    assert quality["table_quality"].cone_kinds == ("column",)
    mixed = Scene(Sun(math.radians(25.0)), (plates, columns), Optics(1.31))
    result, _ = ops.compute_halo(mixed, quality)
    assert result.info["auto_check"]["renders"] == 2
    assert sorted(set(result.info["integrators"])) == ["cone", "lattice"]
    only_columns = Scene(Sun(math.radians(25.0)), (columns,), Optics(1.31))
    result, note = ops.compute_halo(only_columns, quality)
    assert note == "" and "auto_check" not in result.info and result.info["integrators"] == ["cone"]
    with pytest.raises(ValueError, match="integrator"):
        gather.quality_settings("PREVIEW", integrator="CONES")
