"""Shared set-up for the headless Blender tests (imported by tests/test_blender_*.py only).

Importing this module isolates Blender's user folders in a temporary directory (before
``import bpy``: DESIGN §5), imports ``bpy`` once for the process and registers the add-on.
Helpers build small scenes, render 64×64-ish Cycles frames to EXR and read the pixels back.
"""

import math
import os
import sys
import tempfile

os.environ.setdefault("BLENDER_USER_RESOURCES", tempfile.mkdtemp(prefix="halo_blender_user_"))

import bpy  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import halo_addon  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PYTHON = sys.executable

if not hasattr(bpy.types.World, "halo"):
    halo_addon.register()


class _ExitWithoutStaticDestructors:
    """pytest plugin: end the process with ``os._exit`` once pytest has finished.

    bpy 4.5 can hang forever in a C++ static destructor at process exit (its sound
    ``delayed_close_thread_run`` worker still waits on the condition variable that
    ``~GlobalState()`` destroys; fixed in Blender 5.0). Everything pytest reports is written
    by the time ``pytest_unconfigure`` runs last, so exiting there loses nothing.
    """

    exitstatus = 0

    def pytest_sessionfinish(self, session, exitstatus):
        self.exitstatus = int(exitstatus)

    @pytest.hookimpl(trylast=True)
    def pytest_unconfigure(self, config):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(self.exitstatus)


@pytest.fixture(scope="session", autouse=True)
def blender_clean_exit(request):
    """Install :class:`_ExitWithoutStaticDestructors` (import this fixture into each test module)."""
    manager = request.config.pluginmanager
    if manager.get_plugin("halo_blender_clean_exit") is None:
        manager.register(_ExitWithoutStaticDestructors(), "halo_blender_clean_exit")
    yield


def fresh_file():
    """An empty file (no World) with the add-on still registered."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def add_sun_lamp(scene, elevation_deg, azimuth_deg=0.0, name="Sun", strength=1.0):
    """A Sun lamp whose +Z axis (DESIGN §1 ``sun_dir``) is at the given elevation and azimuth."""
    light = bpy.data.lights.new(name, "SUN")
    light.energy = strength
    obj = bpy.data.objects.new(name, light)
    scene.collection.objects.link(obj)
    set_sun_angles(obj, elevation_deg, azimuth_deg)
    return obj


def set_sun_angles(obj, elevation_deg, azimuth_deg):
    """Point a lamp's +Z at elevation/azimuth: about X by h − 90° (+Z to +Y), about Z by −r."""
    obj.rotation_mode = "XYZ"
    obj.rotation_euler = (math.radians(elevation_deg - 90.0), 0.0, -math.radians(azimuth_deg))
    bpy.context.view_layer.update()


def sun_direction(elevation_deg, azimuth_deg):
    h, r = math.radians(elevation_deg), math.radians(azimuth_deg)
    return np.array([math.cos(h) * math.sin(r), math.cos(h) * math.cos(r), math.sin(h)])


def look_rotation(direction):
    """Camera rotation matrix (3×3) whose −Z looks along ``direction`` with +Y roughly up."""
    forward = np.asarray(direction, float) / np.linalg.norm(direction)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.stack([right, up, -forward], axis=1)


def add_camera(scene, direction, fov_deg):
    """A perspective camera at the origin looking along ``direction`` with the given square FOV."""
    import mathutils

    cam_data = bpy.data.cameras.new("Camera")
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.angle = math.radians(fov_deg)
    cam = bpy.data.objects.new("Camera", cam_data)
    scene.collection.objects.link(cam)
    cam.matrix_world = mathutils.Matrix(look_rotation(direction).tolist()).to_4x4()
    scene.camera = cam
    return cam


def camera_pixel_directions(cam, width, height):
    """World viewing directions (H, W, 3) of pixel centres, row 0 = top, for a square sensor fit."""
    half = math.tan(0.5 * cam.data.angle)
    x = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * half
    y = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * half * height / width
    xx, yy = np.meshgrid(x, y)
    d_cam = np.stack([xx, yy, -np.ones_like(xx)], axis=-1)
    d_cam /= np.linalg.norm(d_cam, axis=-1, keepdims=True)
    rot = np.array(cam.matrix_world.to_3x3())
    return d_cam @ rot.T


def setup_cycles(scene, size, samples=16):
    """Cycles CPU, square ``size`` frame, no denoising, a box filter (pixel = area mean), EXR out."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.render.resolution_x = size
    scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.image_settings.exr_codec = "ZIP"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.render.threads_mode = "FIXED"
    scene.render.threads = 2


def read_exr_pixels(path):
    """RGB (H, W, 3) float32, row 0 = top, of an EXR file (through Blender's own image I/O)."""
    image = bpy.data.images.load(path, check_existing=False)
    try:
        width, height = image.size
        rgba = np.empty(width * height * 4, dtype=np.float32)
        image.pixels.foreach_get(rgba)
    finally:
        bpy.data.images.remove(image)
    return rgba.reshape(height, width, 4)[::-1, :, :3].copy()


def render_to_array(scene, path):
    """Render the scene's camera to the EXR ``path`` and return its RGB pixels."""
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return read_exr_pixels(path)


def angular_distance_deg(directions, axis):
    """Angle (degrees) between each direction (…, 3) and ``axis`` (3,)."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.degrees(np.arccos(np.clip(directions @ axis, -1.0, 1.0)))


def radial_profile(values, distance_deg, bin_deg, max_deg):
    """Mean of ``values`` in rings of width ``bin_deg``: (bin centres (K,), means (K,))."""
    edges = np.arange(0.0, max_deg + bin_deg, bin_deg)
    index = np.digitize(distance_deg.ravel(), edges) - 1
    ok = (index >= 0) & (index < len(edges) - 1)
    sums = np.bincount(index[ok], weights=values.ravel()[ok], minlength=len(edges) - 1)
    counts = np.bincount(index[ok], minlength=len(edges) - 1)
    centres = 0.5 * (edges[:-1] + edges[1:])
    with np.errstate(invalid="ignore", divide="ignore"):
        return centres, np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
