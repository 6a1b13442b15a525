"""Blender integration, measured from Cycles renders: the equirect mapping and the sun azimuth
rotation of the World shader (a synthetic spot map), and the default bake's 22° ring.
"""

import math

import numpy as np
import pytest

import blender_helpers as bh
from blender_helpers import blender_clean_exit, bpy  # noqa: F401 (the fixture is autouse)

from halo_addon.blender import nodes, sun as sun_mod
from halo_addon.core.conventions import equirect_pixel_directions

#: Where a spot lands must agree within one render pixel (the 32 px frame spans 24°: 0.75°/px).
SPOT_TOLERANCE_DEG = 0.75
#: Issue 4 §7: the brightest ring within 1° of 22°.
RING_TOLERANCE_DEG = 1.0
#: The 22° halo's peak is the minimum deviation of a 60° prism, n = 1.31 (Greenler 1980).
HALO_22_DEG = math.degrees(2.0 * math.asin(1.31 * math.sin(math.radians(30.0))) - math.radians(60.0))


def _spot_map(direction, width=720, height=360, sigma_deg=1.5):
    """A synthetic equirect map: a Gaussian spot of peak 1 at ``direction``."""
    d = equirect_pixel_directions(width, height)
    angle = np.degrees(np.arccos(np.clip(d @ direction, -1, 1)))
    spot = np.exp(-0.5 * (angle / sigma_deg) ** 2).astype(np.float32)
    return np.repeat(spot[..., None], 3, axis=-1)


def _centroid_deg(rgb, directions, centre):
    """Angle between the brightness-weighted mean direction of the render and ``centre``."""
    w = rgb[..., 0]
    mean = (directions * w[..., None]).sum(axis=(0, 1))
    return bh.angular_distance_deg(mean / np.linalg.norm(mean), centre)


@pytest.mark.parametrize("azimuth_deg", [0.0, 50.0, -130.0])
def test_spot_lands_where_the_equirect_convention_and_the_azimuth_driver_put_it(tmp_path, azimuth_deg):
    """A spot baked at the sun of azimuth 0 follows the lamp to any azimuth (DESIGN §1 mapping)."""
    scene = bh.fresh_file()
    elevation_deg = 20.0
    lamp = bh.add_sun_lamp(scene, elevation_deg, 0.0)
    world = nodes.ensure_world(scene)
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0, 0, 0, 1)
    state = sun_mod.find_sun(world, scene)
    nodes.install(world, _spot_map(bh.sun_direction(elevation_deg, 0.0)), {}, state)
    bh.set_sun_angles(lamp, elevation_deg, azimuth_deg)
    target = bh.sun_direction(elevation_deg, azimuth_deg)
    cam = bh.add_camera(scene, target, 24.0)
    bh.setup_cycles(scene, 32, samples=4)
    rgb = bh.render_to_array(scene, str(tmp_path / "spot.exr"))
    assert rgb.max() > 0.5, "the spot is missing from the frame"
    assert _centroid_deg(rgb, bh.camera_pixel_directions(cam, 32, 32), target) < SPOT_TOLERANCE_DEG


def _render_halo(scene, tmp_path, name, size=64, fov_deg=60.0):
    lamp = scene.objects["Sun"]
    elevation_rad, azimuth_rad = sun_mod.lamp_sun_angles(lamp)
    target = bh.sun_direction(math.degrees(elevation_rad), math.degrees(azimuth_rad))
    cam = scene.camera or bh.add_camera(scene, target, fov_deg)
    bh.setup_cycles(scene, size, samples=8)
    rgb = bh.render_to_array(scene, str(tmp_path / f"{name}.exr"))
    return rgb, bh.camera_pixel_directions(cam, size, size), target


def _ring_radius_deg(rgb, directions, sun_dir):
    theta = bh.angular_distance_deg(directions, sun_dir)
    centres, profile = bh.radial_profile(rgb.mean(axis=-1), theta, 0.5, 30.0)
    window = (centres > 10.0) & (centres < 30.0)
    return centres[window][np.nanargmax(profile[window])]


def _baked_default(elevation_deg=20.0):
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, elevation_deg, 0.0)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    return scene


def test_default_bake_renders_its_brightest_ring_at_22_degrees(tmp_path):
    """Defaults untouched (random columns, the scene's Sun lamp): the ring peaks at 21.8°."""
    scene = _baked_default()
    rgb, directions, sun_dir = _render_halo(scene, tmp_path, "default")
    assert abs(_ring_radius_deg(rgb, directions, sun_dir) - HALO_22_DEG) <= RING_TOLERANCE_DEG


def test_turning_the_sun_lamp_moves_the_halo_without_a_rebake(tmp_path):
    """After a 90° turn of the lamp the ring is centred on the new sun; the image is untouched."""
    scene = _baked_default()
    world = scene.world
    before = nodes.read_image(bpy.data.images[nodes.image_name(world)])
    info = world.halo.bake_info
    bh.set_sun_angles(scene.objects["Sun"], 20.0, 90.0)
    assert not world.halo.is_stale
    rgb, directions, sun_dir = _render_halo(scene, tmp_path, "turned")
    assert abs(_ring_radius_deg(rgb, directions, sun_dir) - HALO_22_DEG) <= RING_TOLERANCE_DEG
    # The ring around the old sun direction (now 84° away, out of frame) would leave this
    # frame dark; a left/right balance also shows the ring is centred.
    theta = bh.angular_distance_deg(directions, sun_dir)
    ring = (np.abs(theta - HALO_22_DEG) < 2.0) & (rgb.mean(axis=-1) > 0)
    left, right = ring[:, :32], ring[:, 32:]
    lum = rgb.mean(axis=-1)
    assert lum[:, :32][left].mean() == pytest.approx(lum[:, 32:][right].mean(), rel=0.2)
    assert np.array_equal(before, nodes.read_image(bpy.data.images[nodes.image_name(world)]))
    assert world.halo.bake_info == info


#: The bake's disc measurement (48 px over 2.2 disc diameters) and this test's own (96 px over
#: 1.2°) sample the disc's edge differently: they agree to within this.
SKY_IRRADIANCE_RTOL = 0.08
#: Monte Carlo noise of the 16-sample Cycles renders in the lighting comparisons (relative).
LIGHTING_NOISE_RTOL = 0.03


def _black_background(world):
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)


def test_manual_sun_places_the_ring_around_the_typed_in_sun(tmp_path):
    scene = bh.fresh_file()
    world = nodes.ensure_world(scene)
    halo = world.halo
    halo.sun_source, halo.sun_elevation, halo.sun_azimuth, halo.sun_irradiance = "MANUAL", math.radians(30.0), math.radians(70.0), 2.0
    assert bpy.ops.halo.bake() == {"FINISHED"}
    target = bh.sun_direction(30.0, 70.0)
    cam = bh.add_camera(scene, target, 60.0)
    bh.setup_cycles(scene, 64, samples=8)
    rgb = bh.render_to_array(scene, str(tmp_path / "manual.exr"))
    assert abs(_ring_radius_deg(rgb, bh.camera_pixel_directions(cam, 64, 64), target) - HALO_22_DEG) <= RING_TOLERANCE_DEG
    halo.sun_azimuth = math.radians(-20.0)  # no re-bake: the node input follows the property
    target = bh.sun_direction(30.0, -20.0)
    cam.matrix_world = bh.add_camera(scene, target, 60.0).matrix_world
    rgb = bh.render_to_array(scene, str(tmp_path / "manual2.exr"))
    assert abs(_ring_radius_deg(rgb, bh.camera_pixel_directions(cam, 64, 64), target) - HALO_22_DEG) <= RING_TOLERANCE_DEG


def _diffuse_floor(scene):
    bpy.ops.mesh.primitive_plane_add(size=50.0)
    floor = bpy.context.active_object
    material = bpy.data.materials.new("Floor")
    material.use_nodes = True
    floor.data.materials.append(material)
    return floor


def test_camera_only_halo_does_not_light_the_scene_and_otherwise_does(tmp_path):
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 40.0, 0.0)
    _diffuse_floor(scene)
    world = nodes.ensure_world(scene)
    _black_background(world)
    cam = bh.add_camera(scene, (0.0, 0.2, -1.0), 30.0)
    cam.location = (0.0, 0.0, 5.0)
    bh.setup_cycles(scene, 16, samples=16)
    without = bh.render_to_array(scene, str(tmp_path / "none.exr")).mean()
    assert bpy.ops.halo.bake() == {"FINISHED"}
    assert world.halo.camera_only
    camera_only = bh.render_to_array(scene, str(tmp_path / "camera_only.exr")).mean()
    world.halo.camera_only = False
    lit = bh.render_to_array(scene, str(tmp_path / "lit.exr")).mean()
    assert camera_only == pytest.approx(without, rel=LIGHTING_NOISE_RTOL)
    assert lit > without * (1.0 + 5 * LIGHTING_NOISE_RTOL)


def test_sky_texture_sun_sets_the_halo_brightness_to_the_sky_suns_irradiance(tmp_path):
    """A uniform map of 1/sr: the added radiance equals strength × E of the Nishita sun disc."""
    elevation_deg = 35.0
    scene = bh.fresh_file()
    world = nodes.ensure_world(scene)
    tree = world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    sky.name = "Sky Texture"
    sky.sky_type, sky.sun_elevation, sky.sun_rotation, sky.sun_disc = "NISHITA", math.radians(elevation_deg), 0.0, True
    tree.links.new(sky.outputs["Color"], tree.nodes["Background"].inputs["Color"])
    sun_dir = bh.sun_direction(elevation_deg, 0.0)
    disc_cam = bh.add_camera(scene, sun_dir, 1.2)
    bh.setup_cycles(scene, 96, samples=16)
    disc = bh.render_to_array(scene, str(tmp_path / "disc.exr"))
    pixel_sr = (math.radians(1.2) / 96) ** 2  # a 1.2° frame: the tangent-plane pixel is flat to 1e-4
    irradiance = disc.reshape(-1, 3).sum(axis=0) * pixel_sr
    world.halo.sun_source = "SKY"
    world.halo.strength = 0.5
    state = sun_mod.find_sun(world, scene)
    assert state.elevation_rad == pytest.approx(math.radians(elevation_deg))
    down_cam = bh.add_camera(scene, (0.0, 0.3, -1.0), 20.0)
    scene.camera = down_cam
    bh.setup_cycles(scene, 8, samples=4)
    ground = bh.render_to_array(scene, str(tmp_path / "ground.exr")).reshape(-1, 3).mean(axis=0)
    nodes.install(world, np.ones((90, 180, 3), np.float32), {}, state)
    with_halo = bh.render_to_array(scene, str(tmp_path / "halo.exr")).reshape(-1, 3).mean(axis=0)
    np.testing.assert_allclose(with_halo - ground, 0.5 * irradiance, rtol=SKY_IRRADIANCE_RTOL)
    assert disc_cam.name in bpy.data.objects


def test_auto_rebake_follows_the_sun_elevation():
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 20.0)
    bpy.ops.halo.bake()
    halo = scene.world.halo
    halo.auto_rebake = True
    bh.set_sun_angles(lamp, 28.0, 0.0)  # view_layer.update() runs depsgraph_update_post
    assert halo.baked_elevation == pytest.approx(math.radians(28.0), abs=1e-5) and not halo.is_stale
    halo.auto_rebake = False
    bh.set_sun_angles(lamp, 31.0, 0.0)
    assert halo.is_stale


def test_auto_rebake_of_an_animated_sun_does_not_recurse_through_frame_handlers():
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 15.0)
    scene.frame_start, scene.frame_end = 1, 3
    for frame, elevation_deg in ((1, 15.0), (3, 17.0)):
        bh.set_sun_angles(lamp, elevation_deg, 0.0)
        lamp.keyframe_insert("rotation_euler", frame=frame)
    halo = nodes.ensure_world(scene).halo
    halo.bake_animation = True
    assert bpy.ops.halo.bake() == {"FINISHED"}
    halo.auto_rebake = True
    lamp.animation_data_clear()
    bh.set_sun_angles(lamp, 40.0, 0.0)  # leaves the baked range: one re-bake, of the range again
    assert not halo.is_stale and halo.baked_elevation == pytest.approx(math.radians(40.0), abs=1e-5)


#: Elevation spacing of the synthetic stack: wide, so a wrong slice or blend is far off.
STACK_STEP_DEG = 5.0


@pytest.mark.parametrize("elevation_deg", [12.5, 20.0, 31.0])
def test_stacked_maps_follow_the_sun_elevation_and_blend_neighbours(tmp_path, elevation_deg):
    """Map k of a stack has a spot at its own sun (10° + 5°·k); any elevation in between puts
    the blended spot at the sun, so slice choice, blend and the hand-made (u, v) are right."""
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 10.0, 0.0)
    world = nodes.ensure_world(scene)
    _black_background(world)
    state = sun_mod.find_sun(world, scene)
    low_deg, count = 10.0, 5
    maps = [_spot_map(bh.sun_direction(low_deg + k * STACK_STEP_DEG, 0.0), sigma_deg=3.0) for k in range(count)]
    tall = np.concatenate(maps[::-1], axis=0)
    nodes.install(world, tall, {}, state, stack=(math.radians(low_deg), math.radians(STACK_STEP_DEG), count))
    bh.set_sun_angles(lamp, elevation_deg, 35.0)
    target = bh.sun_direction(elevation_deg, 35.0)
    cam = bh.add_camera(scene, target, 24.0)
    bh.setup_cycles(scene, 32, samples=4)
    rgb = bh.render_to_array(scene, str(tmp_path / "stack.exr"))
    assert rgb.max() > 0.3, "the spot is missing from the frame"
    # A blend of two spots 5° apart peaks between them; its centroid sits at the blended sun.
    assert _centroid_deg(rgb, bh.camera_pixel_directions(cam, 32, 32), target) < 2 * SPOT_TOLERANCE_DEG


def test_animated_sun_bake_covers_the_frame_range_without_going_stale(tmp_path):
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 15.0, 0.0)
    scene.frame_start, scene.frame_end = 1, 5
    for frame, elevation_deg in ((1, 15.0), (5, 19.0)):
        bh.set_sun_angles(lamp, elevation_deg, 10.0 * frame)
        lamp.keyframe_insert("rotation_euler", frame=frame)
    scene.frame_set(1)
    halo = nodes.ensure_world(scene).halo
    halo.bake_animation = True
    halo.elevation_step = math.radians(1.0)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    assert halo.baked_elevation_count == 5 and halo.baked_elevation == pytest.approx(math.radians(15.0), abs=1e-5)
    assert scene.frame_current == 1
    for frame in range(1, 6):
        scene.frame_set(frame)
        assert not halo.is_stale, frame
    image = bpy.data.images[nodes.image_name(scene.world)]
    assert tuple(image.size) == (720, 5 * 360)
    scene.frame_set(3)
    rgb, directions, sun_dir = _render_halo(scene, tmp_path, "animated")
    assert abs(_ring_radius_deg(rgb, directions, sun_dir) - HALO_22_DEG) <= RING_TOLERANCE_DEG
    bh.set_sun_angles(lamp, 25.0, 0.0)
    lamp.animation_data_clear()
    assert halo.is_stale


def test_sky_texture_sun_rotation_turns_the_halo_without_a_rebake(tmp_path):
    scene = bh.fresh_file()
    world = nodes.ensure_world(scene)
    tree = world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    sky.name = "Sky Texture"
    sky.sky_type, sky.sun_elevation, sky.sun_rotation, sky.sun_disc = "NISHITA", math.radians(20.0), 0.0, False
    world.halo.sun_source = "SKY"
    world.halo.strength = 0.02  # the Nishita sun is ~100× a default lamp
    assert bpy.ops.halo.bake() == {"FINISHED"}
    sky.sun_rotation = math.radians(75.0)
    assert not world.halo.is_stale
    sun_dir = bh.sun_direction(20.0, 75.0)
    cam = bh.add_camera(scene, sun_dir, 60.0)
    bh.setup_cycles(scene, 64, samples=8)
    rgb = bh.render_to_array(scene, str(tmp_path / "sky_turned.exr"))
    assert abs(_ring_radius_deg(rgb, bh.camera_pixel_directions(cam, 64, 64), sun_dir) - HALO_22_DEG) <= RING_TOLERANCE_DEG
