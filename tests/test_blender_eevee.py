"""Blender integration in EEVEE (Mesa llvmpipe, headless): the baked halo renders where Cycles
renders it. The first EEVEE render compiles shaders (~20–30 s on two cores): one test only.
"""

import math

import numpy as np

import blender_helpers as bh
from blender_helpers import blender_clean_exit, bpy  # noqa: F401 (the fixture is autouse)

from test_blender_render import HALO_22_DEG, RING_TOLERANCE_DEG, _ring_radius_deg

#: EEVEE filters the equirect look-up on the GPU (mip-mapped) where Cycles point-samples it
#: per path: the frames agree to this mean relative difference (measured 2% at 64×64).
EEVEE_CYCLES_MEAN_RTOL = 0.05


def test_eevee_renders_the_halo_ring_where_cycles_does(tmp_path):
    scene = bh.fresh_file()
    bh.add_sun_lamp(scene, 20.0, 40.0)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    sun_dir = bh.sun_direction(20.0, 40.0)
    cam = bh.add_camera(scene, sun_dir, 60.0)
    bh.setup_cycles(scene, 64, samples=8)
    cycles = bh.render_to_array(scene, str(tmp_path / "cycles.exr"))
    scene.render.engine = "BLENDER_EEVEE_NEXT"
    scene.eevee.taa_render_samples = 4
    eevee = bh.render_to_array(scene, str(tmp_path / "eevee.exr"))
    directions = bh.camera_pixel_directions(cam, 64, 64)
    assert abs(_ring_radius_deg(eevee, directions, sun_dir) - HALO_22_DEG) <= RING_TOLERANCE_DEG
    assert np.abs(eevee - cycles).mean() / cycles.mean() < EEVEE_CYCLES_MEAN_RTOL
    assert math.isfinite(float(eevee.sum()))
