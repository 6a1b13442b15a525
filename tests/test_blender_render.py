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
