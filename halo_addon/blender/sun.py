"""The sun a halo is baked for: a Sun lamp, the World's Sky Texture sun, or typed-in values.

:func:`find_sun` reads the current sun as a :class:`SunState` (DESIGN §1: ``sun_dir`` =
``matrix_world.to_3x3() @ (0, 0, 1)`` for a lamp; azimuth from +Y towards +X).
:func:`add_azimuth_driver` and :func:`add_irradiance_driver` tie shader inputs to the sun with
simple-expression drivers, which Blender evaluates even when a file's scripts are not trusted.
"""

from dataclasses import dataclass
import math

import bpy

#: Pixels across the frame of the disc measurement (the disc spans ~45% of it).
SKY_PROBE_PIXELS = 48
#: Cycles samples per pixel of the disc measurement (only the disc's edge pixels need them).
SKY_PROBE_SAMPLES = 16


class SunError(ValueError):
    """No usable sun for the chosen sun source."""


@dataclass(frozen=True)
class SunState:
    """The sun as the bake sees it.

    Attributes
    ----------
    source : {"LAMP", "SKY", "MANUAL"}
    elevation_rad, azimuth_rad : float
        DESIGN §1 angles, radians.
    disk_diameter_rad : float
        Angular diameter of the solar disk, radians.
    lamp : bpy.types.Object or None
        The Sun lamp (``LAMP``).
    sky_node : str or None
        Name of the Sky Texture node in the World's tree (``SKY``).
    """

    source: str
    elevation_rad: float
    azimuth_rad: float
    disk_diameter_rad: float
    lamp: object = None
    sky_node: str | None = None


def lamp_sun_angles(obj):
    """``(elevation_rad, azimuth_rad)`` of a Sun lamp object: its +Z axis in world space."""
    m = obj.matrix_world
    x, y, z = m[0][2], m[1][2], m[2][2]
    norm = math.sqrt(x * x + y * y + z * z) or 1.0
    return math.asin(max(-1.0, min(1.0, z / norm))), math.atan2(x, y)


def scene_sun_lamp(scene):
    """The scene's first visible Sun lamp (by name, for a stable choice), or None."""
    suns = [ob for ob in scene.objects if ob.type == "LIGHT" and ob.data.type == "SUN"]
    return min(suns, key=lambda ob: ob.name) if suns else None


def sky_texture_node(world):
    """The first Sky Texture node of the World's own tree (not ours), or None."""
    if world is None or not world.use_nodes or world.node_tree is None:
        return None
    skies = [n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeTexSky" and not n.name.startswith("Halo")]
    return min(skies, key=lambda n: n.name) if skies else None


def find_sun(world, scene):
    """The current sun of the World's halo settings.

    Raises
    ------
    SunError
        ``LAMP`` with no Sun lamp in the scene, or ``SKY`` with no Sky Texture node.
    """
    settings = world.halo
    if settings.sun_source == "LAMP":
        obj = settings.sun_object or scene_sun_lamp(scene)
        if obj is None or obj.type != "LIGHT" or obj.data.type != "SUN":
            raise SunError("No Sun lamp: add one to the scene, pick one, or switch the halo's sun to Sky Texture or Manual")
        elevation_rad, azimuth_rad = lamp_sun_angles(obj)
        return SunState("LAMP", elevation_rad, azimuth_rad, float(obj.data.angle), lamp=obj)
    if settings.sun_source == "SKY":
        node = sky_texture_node(world)
        if node is None:
            raise SunError("No Sky Texture node in the World: add one or switch the halo's sun to Sun Lamp or Manual")
        if node.sky_type != "NISHITA":
            raise SunError(f"Sky Texture '{node.name}' is {node.sky_type.title()}: only the Nishita sky has a sun to follow")
        return SunState("SKY", float(node.sun_elevation), float(node.sun_rotation), float(node.sun_size), sky_node=node.name)
    return SunState("MANUAL", float(settings.sun_elevation), float(settings.sun_azimuth), float(settings.sun_disk_diameter))


def _new_driver(id_data, data_path, index=-1):
    id_data.driver_remove(data_path, index)
    fcurve = id_data.driver_add(data_path, index)
    driver = fcurve.driver
    driver.type = "SCRIPTED"
    for variable in list(driver.variables):
        driver.variables.remove(variable)
    return fcurve, driver


def _single_prop(driver, name, id_type, id_data, data_path):
    variable = driver.variables.new()
    variable.name = name
    variable.type = "SINGLE_PROP"
    target = variable.targets[0]
    target.id_type = id_type
    target.id = id_data
    target.data_path = data_path
    return variable


def add_azimuth_driver(tree, data_path, world, sun):
    """Drive ``tree.<data_path>`` (a float) with the sun azimuth, radians.

    ``LAMP``: ``atan2(x, y)`` of the lamp's world +Z axis read from ``matrix_world``
    (single-property variables: no Python, so they run in untrusted files);
    ``SKY``: the Sky Texture's ``sun_rotation``. ``MANUAL``: no driver, the value is set.
    """
    tree.driver_remove(data_path)
    if sun.source == "MANUAL":
        tree.path_resolve(data_path)  # raises on a wrong path, as driver_add would
        _set_path(tree, data_path, sun.azimuth_rad)
        return None
    fcurve, driver = _new_driver(tree, data_path)
    if sun.source == "LAMP":
        # RNA stores matrix_world column-major: path [2][0] is row 0 of column 2 (the +Z axis).
        _single_prop(driver, "x", "OBJECT", sun.lamp, "matrix_world[2][0]")
        _single_prop(driver, "y", "OBJECT", sun.lamp, "matrix_world[2][1]")
        driver.expression = "atan2(x, y)"
    else:
        _single_prop(driver, "r", "NODETREE", world.node_tree, f'nodes["{sun.sky_node}"].sun_rotation')
        driver.expression = "r"
    return fcurve


def add_irradiance_driver(tree, data_path, world, sun, manual_irradiance):
    """Drive ``tree.<data_path>`` with the sun irradiance (W/m², Blender's sun strength).

    ``LAMP``: the lamp's ``energy``. ``SKY`` and ``MANUAL``: no driver; the value is set
    (``SKY`` carries its measured RGB irradiance in the sun colour input and this one is 1).
    """
    tree.driver_remove(data_path)
    if sun.source == "LAMP":
        fcurve, driver = _new_driver(tree, data_path)
        _single_prop(driver, "energy", "LIGHT", sun.lamp.data, "energy")
        driver.expression = "energy"
        return fcurve
    _set_path(tree, data_path, 1.0 if sun.source == "SKY" else float(manual_irradiance))
    return None


def add_elevation_slice_driver(tree, data_path, world, sun, low_rad, step_rad, count):
    """Drive ``tree.<data_path>`` with ``clamp((h − low)/step, 0, count − 1)``, h the sun elevation.

    ``LAMP``: ``h = asin(z)`` of the lamp's world +Z axis; ``SKY``: the node's ``sun_elevation``.
    """
    fcurve, driver = _new_driver(tree, data_path)
    if sun.source == "LAMP":
        _single_prop(driver, "z", "OBJECT", sun.lamp, "matrix_world[2][2]")
        h = "asin(z)"
    else:
        _single_prop(driver, "h", "NODETREE", world.node_tree, f'nodes["{sun.sky_node}"].sun_elevation')
        h = "h"
    driver.expression = f"min(max(({h} - {low_rad!r}) / {step_rad!r}, 0.0), {float(count - 1)!r})"
    return fcurve


def measure_sky_sun_irradiance(world, sun):
    """Irradiance (R, G, B) of the Sky Texture's sun disc, by rendering it (Cycles, headless).

    Blender exposes no formula for the Nishita sun's brightness, and a second Sky Texture
    evaluated at the sun direction inside the World shader returns black (measured, Cycles
    4.5), so the bake renders the disc alone — a copy of the sky node in a temporary scene,
    a pinhole camera framing 2.2 disc diameters — and integrates radiance × pixel solid angle.
    Everything temporary is removed again. Elevation changes make the bake stale anyway;
    a later change of ``sun_intensity`` needs a re-bake to be followed.
    """
    import os
    import tempfile

    import numpy as np

    source = world.node_tree.nodes[sun.sky_node]
    probe_world = bpy.data.worlds.new("Halo Sun Probe")
    probe_world.use_nodes = True
    tree = probe_world.node_tree
    sky = tree.nodes.new("ShaderNodeTexSky")
    for prop in ("sky_type", "sun_elevation", "sun_rotation", "sun_size", "sun_intensity", "altitude", "air_density", "dust_density", "ozone_density"):
        setattr(sky, prop, getattr(source, prop))
    sky.sun_disc = True
    background = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeBackground")
    background.inputs["Strength"].default_value = 1.0
    tree.links.new(sky.outputs["Color"], background.inputs["Color"])
    scene = bpy.data.scenes.new("Halo Sun Probe")
    scene.world = probe_world
    cam_data = bpy.data.cameras.new("Halo Sun Probe")
    cam_data.sensor_fit = "HORIZONTAL"
    fov_rad = max(2.2 * float(source.sun_size), 1e-4)
    cam_data.angle = fov_rad
    cam = bpy.data.objects.new("Halo Sun Probe", cam_data)
    scene.collection.objects.link(cam)
    scene.camera = cam
    h, r = sun.elevation_rad, sun.azimuth_rad
    import mathutils

    sun_dir = mathutils.Vector((math.cos(h) * math.sin(r), math.cos(h) * math.cos(r), math.sin(h)))
    cam.rotation_euler = sun_dir.to_track_quat("-Z", "Y").to_euler()
    n = SKY_PROBE_PIXELS
    scene.render.engine = "CYCLES"
    scene.cycles.samples = SKY_PROBE_SAMPLES
    scene.cycles.use_denoising = False
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.filter_width = 1.0
    scene.render.resolution_x = scene.render.resolution_y = n
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    handle, path = tempfile.mkstemp(suffix=".exr", prefix="halo_sun_probe_")
    os.close(handle)
    image = None
    try:
        scene.render.filepath = path
        with bpy.context.temp_override(scene=scene):
            bpy.ops.render.render(write_still=True, scene=scene.name)
        image = bpy.data.images.load(path, check_existing=False)
        rgba = np.empty(n * n * 4, dtype=np.float32)
        image.pixels.foreach_get(rgba)
        rgb = rgba.reshape(n, n, 4)[..., :3].astype(np.float64)
    finally:
        if image is not None:
            bpy.data.images.remove(image)
        bpy.data.objects.remove(cam)
        bpy.data.cameras.remove(cam_data)
        bpy.data.scenes.remove(scene)
        bpy.data.worlds.remove(probe_world)
        os.remove(path)
    # Pinhole pixel solid angle: dx dy / (1 + x² + y²)^(3/2) on the tangent plane at distance 1.
    half = math.tan(0.5 * fov_rad)
    centres = ((np.arange(n) + 0.5) / n * 2.0 - 1.0) * half
    x, y = np.meshgrid(centres, centres)
    omega = (2.0 * half / n) ** 2 / (1.0 + x * x + y * y) ** 1.5
    return tuple(float(v) for v in (rgb * omega[..., None]).sum(axis=(0, 1)))


def _set_path(id_data, data_path, value):
    owner_path, _, prop = data_path.rpartition(".")
    owner = id_data.path_resolve(owner_path) if owner_path else id_data
    setattr(owner, prop, value)
