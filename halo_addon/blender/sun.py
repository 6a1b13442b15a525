"""The sun a halo is baked for: a Sun lamp, the World's Sky Texture sun, or typed-in values.

:func:`find_sun` reads the current sun as a :class:`SunState` (DESIGN §1: ``sun_dir`` =
``matrix_world.to_3x3() @ (0, 0, 1)`` for a lamp; azimuth from +Y towards +X).
:func:`add_azimuth_driver` and :func:`add_irradiance_driver` tie shader inputs to the sun with
simple-expression drivers, which Blender evaluates even when a file's scripts are not trusted.
"""

from dataclasses import dataclass
import math

import bpy

#: Mean over centre radiance of the Sky Texture's limb-darkened sun disc. Measured headless
#: (Blender 4.5 Cycles, Nishita defaults, sun at 20°, the disc integrated over a 96 px render):
#: E = 97.1 against centre radiance × disc solid angle = 121.4, so 0.80.
SKY_SUN_LIMB_MEAN = 0.80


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
        _single_prop(driver, "r", "WORLD", world, f'node_tree.nodes["{sun.sky_node}"].sun_rotation')
        driver.expression = "r"
    return fcurve


def add_irradiance_driver(tree, data_path, world, sun, manual_irradiance):
    """Drive ``tree.<data_path>`` with the sun irradiance (W/m², Blender's sun strength).

    ``LAMP``: the lamp's ``energy``. ``SKY`` and ``MANUAL``: no driver; the value is set
    (``SKY`` gets its irradiance from the probe in :mod:`.nodes` and this input is 1).
    """
    tree.driver_remove(data_path)
    if sun.source == "LAMP":
        fcurve, driver = _new_driver(tree, data_path)
        _single_prop(driver, "energy", "LIGHT", sun.lamp.data, "energy")
        driver.expression = "energy"
        return fcurve
    _set_path(tree, data_path, 1.0 if sun.source == "SKY" else float(manual_irradiance))
    return None


def add_sky_probe_drivers(tree, probe_name, direction_name, world, sun):
    """Copy the user's Sky Texture onto the probe node and drive its sun and look-up vector.

    The probe evaluates the user's sky exactly at the sun's centre; :mod:`.nodes` turns that
    radiance into an irradiance with the disk's solid angle and :data:`SKY_SUN_LIMB_MEAN`.
    """
    source = world.node_tree.nodes[sun.sky_node]
    probe = tree.nodes[probe_name]
    probe.sky_type = "NISHITA"
    for name in ("sun_size", "sun_intensity", "altitude", "air_density", "dust_density", "ozone_density"):
        setattr(probe, name, getattr(source, name))
    probe.sun_disc = True
    src = f'node_tree.nodes["{sun.sky_node}"]'
    for prop in ("sun_elevation", "sun_rotation", "sun_size", "sun_intensity", "altitude", "air_density", "dust_density", "ozone_density"):
        path = f'nodes["{probe_name}"].{prop}'
        _, driver = _new_driver(tree, path)
        _single_prop(driver, "v", "WORLD", world, f"{src}.{prop}")
        driver.expression = "v"
    # An unlinked texture Vector input means "default coordinates", so the direction comes from
    # a Combine XYZ node (``direction_name``) whose three inputs are driven.
    for index, expression in enumerate(("cos(h) * sin(r)", "cos(h) * cos(r)", "sin(h)")):
        _, driver = _new_driver(tree, f'nodes["{direction_name}"].inputs[{index}].default_value')
        _single_prop(driver, "h", "WORLD", world, f"{src}.sun_elevation")
        _single_prop(driver, "r", "WORLD", world, f"{src}.sun_rotation")
        driver.expression = expression


def _set_path(id_data, data_path, value):
    owner_path, _, prop = data_path.rpartition(".")
    owner = id_data.path_resolve(owner_path) if owner_path else id_data
    setattr(owner, prop, value)
