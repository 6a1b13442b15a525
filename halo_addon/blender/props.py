"""Halo settings stored on the World: ``bpy.types.World.halo`` (:class:`HALO_PG_world_halo`).

Names follow the core fields (``aspect``, ``tilt_sigma``, ``weight``, ``strength``); angles
are ``subtype='ANGLE'`` properties (radians inside, degrees in the UI). The bake bookkeeping
(``baked_elevation``, ``bake_method``) is written by :mod:`.ops` only.
"""

import math

import bpy
from bpy.props import BoolProperty, CollectionProperty, EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

#: Elevation change beyond which a bake is stale, radians: a tenth of a Preview map pixel (0.5°).
STALE_ELEVATION_RAD = math.radians(0.05)

ORIENTATION_ITEMS = (
    ("random", "Random", "Uniform over all orientations"),
    ("plate", "Plate", "c-axis vertical, tilted by a half-normal angle of standard deviation tilt σ"),
    ("column", "Column", "c-axis horizontal, its elevation normal with standard deviation tilt σ"),
    ("parry", "Parry", "Column with two prism faces horizontal, roll also normal with tilt σ"),
    ("lowitz", "Lowitz", "Plate swinging about a horizontal vertex-to-vertex axis by tilt σ"),
    ("axes", "Per Axis", "The paper's law: each rotation angle uniform or normal"),
)
AXIS_DIST_ITEMS = (
    ("uniform", "Uniform", "Uniform over the full turn"),
    ("normal", "Normal", "Normal with the given mean and standard deviation"),
)
SUN_SOURCE_ITEMS = (
    ("LAMP", "Sun Lamp", "A Sun lamp: the chosen one, else the scene's first Sun lamp"),
    ("SKY", "Sky Texture", "The sun of the World's Sky Texture node"),
    ("MANUAL", "Manual", "Elevation, azimuth and irradiance typed in"),
)
QUALITY_ITEMS = (
    ("PREVIEW", "Preview", "0.5° map pixels, quick"),
    ("FINAL", "Final", "0.25° map pixels, the benchmark resolution"),
    ("AUTO", "Auto from Camera", "Derives map size, orientations and wavelength count from the active camera's lens and render resolution and a tolerance"),
)
INTEGRATOR_ITEMS = (
    ("LATTICE", "Lattice", "Sample crystal orientations on a lattice: every orientation law; the wavelengths of a spectral bake share the orientations"),
    ("CONE", "Cone", "Integrate plate and column orientations exactly along the turn about the sun: no orientation grain, "
                     "2-3x lower error for oriented columns at the same time; one pass per wavelength. Other laws use the lattice"),
    ("CONE_COLUMNS", "Cone for Columns", "The cone for column laws (where it beats the lattice most), the lattice for plates "
                                         "(faster for their error at tilts of a few degrees or less) and every other law"),
)


def _redraw_halo_nodes(self, context):
    """Push the settings that need no re-bake (strength, camera-only) into the node group."""
    from . import nodes

    world = self.id_data
    if isinstance(world, bpy.types.World):
        nodes.update_live_settings(world)


def _is_sun_lamp(self, obj):
    return obj.type == "LIGHT" and obj.data.type == "SUN"


class HALO_PG_axis_law(bpy.types.PropertyGroup):
    """Law of one of the paper's rotation angles ξ (``AxisLaw``)."""

    dist: EnumProperty(name="Distribution", items=AXIS_DIST_ITEMS, default="uniform")
    mean: FloatProperty(name="Mean", subtype="ANGLE", default=0.0)
    sigma: FloatProperty(name="σ", description="Standard deviation of the angle", subtype="ANGLE", min=0.0, default=math.radians(1.0))


class HALO_PG_population(bpy.types.PropertyGroup):
    """One crystal population (``Population``): shape, orientation law, share of the light."""

    enabled: BoolProperty(name="Enabled", default=True)
    aspect: FloatProperty(
        name="Aspect", description="Length over vertex-to-vertex diameter: columns > 1, plates < 1", min=0.01, max=100.0, soft_min=0.05, soft_max=20.0, default=1.0
    )
    orientation: EnumProperty(name="Orientation", items=ORIENTATION_ITEMS, default="random")
    tilt_sigma: FloatProperty(name="Tilt σ", description="Standard deviation of the tilt", subtype="ANGLE", min=0.0, max=math.pi / 2, default=math.radians(1.0))
    weight: FloatProperty(name="Weight", description="Share of the scattered light (normalised over enabled populations)", min=0.0, soft_max=1.0, default=1.0)
    axis_x: PointerProperty(type=HALO_PG_axis_law, name="ξx")
    axis_y: PointerProperty(type=HALO_PG_axis_law, name="ξy")
    axis_z: PointerProperty(type=HALO_PG_axis_law, name="ξz")


def _current_elevation(self):
    from .sun import SunError, find_sun

    try:
        return find_sun(self.id_data, bpy.context.scene).elevation_rad
    except SunError:
        return None


def _get_is_stale(self):
    if not self.bake_method:
        return False
    elevation_rad = _current_elevation(self)
    if elevation_rad is None:
        return False
    # An animation bake covers [baked_elevation, baked_elevation + (count − 1) × step].
    top_rad = self.baked_elevation + max(0, self.baked_elevation_count - 1) * self.baked_elevation_step
    return not (self.baked_elevation - STALE_ELEVATION_RAD <= elevation_rad <= top_rad + STALE_ELEVATION_RAD)


class HALO_PG_world_halo(bpy.types.PropertyGroup):
    """The World's halo: populations, sun source, look, quality and the bake's bookkeeping."""

    populations: CollectionProperty(type=HALO_PG_population, name="Populations")
    active_population_index: IntProperty(name="Active Population", default=0, min=0)

    sun_source: EnumProperty(name="Sun", items=SUN_SOURCE_ITEMS, default="LAMP")
    sun_object: PointerProperty(type=bpy.types.Object, name="Sun Lamp", description="Empty: the scene's first Sun lamp", poll=_is_sun_lamp)
    sun_elevation: FloatProperty(name="Elevation", subtype="ANGLE", min=-math.pi / 2, max=math.pi / 2, default=math.radians(20.0))
    sun_azimuth: FloatProperty(name="Azimuth", description="From +Y towards +X, as the Sky Texture's rotation", subtype="ANGLE", default=0.0, update=_redraw_halo_nodes)
    sun_irradiance: FloatProperty(name="Irradiance", description="Sun irradiance in W/m² (a Sun lamp's strength)", min=0.0, default=1.0, update=_redraw_halo_nodes)
    sun_disk_diameter: FloatProperty(name="Disk", description="Angular diameter of the solar disk", subtype="ANGLE", min=0.0, max=math.radians(10.0), default=math.radians(0.53))

    strength: FloatProperty(
        name="Strength", description="Halo radiance = strength × sun irradiance × phase function (an optical-depth knob)", min=0.0, soft_max=2.0, default=1.0, update=_redraw_halo_nodes
    )
    spectral: BoolProperty(name="Spectral", description="Trace several wavelengths for the coloured edges of the halos", default=False)
    # 16 wavelengths: the 22° halo's dispersive edge within 0.45% (L1) of 64 wavelengths, the
    # 46° halo's within 2.3% (spectrum.ring_edge_colour_error); 8 gives 2.4% and 12%.
    wavelength_count: IntProperty(name="Wavelengths", description="Wavelengths traced when Spectral is on "
                                  "(16: halo edge colours within 0.5% of a 64-wavelength bake)", min=2, max=64, default=16)
    quality: EnumProperty(name="Quality", items=QUALITY_ITEMS, default="PREVIEW")
    integrator: EnumProperty(name="Integrator", description="How oriented crystals are integrated", items=INTEGRATOR_ITEMS, default="LATTICE")
    tolerance: FloatProperty(
        name="Tolerance", description="Auto quality: target relative L1 error of the baked map (0.01 = 1%)", min=0.001, max=0.2, default=0.01, precision=3, step=0.1
    )
    camera_only: BoolProperty(name="Visible to Camera Only", description="The halo is seen but does not light the scene", default=True, update=_redraw_halo_nodes)
    bake_animation: BoolProperty(
        name="Animated Sun",
        description="Bake every sun elevation the frame range visits into one image; the shader picks and blends them, so the animation needs no re-bake",
        default=False,
    )
    elevation_step: FloatProperty(name="Elevation Step", description="Spacing of the baked elevations of an animated sun", subtype="ANGLE", min=math.radians(0.1), max=math.radians(10.0), default=math.radians(1.0))
    auto_rebake: BoolProperty(name="Auto Re-bake", description="Re-bake when the sun elevation changes", default=False)

    initialised: BoolProperty(name="Initialised", description="Defaults applied (an emptied population list stays empty)", default=False, options={"HIDDEN"})
    baked_elevation: FloatProperty(name="Baked Elevation", description="Sun elevation of the bake (the lowest one of an animation bake)", subtype="ANGLE", default=0.0)
    baked_elevation_step: FloatProperty(name="Baked Elevation Step", subtype="ANGLE", default=0.0)
    baked_elevation_count: IntProperty(name="Baked Elevations", description="Maps stacked in the halo image", default=1, min=1)
    bake_method: StringProperty(name="Bake Method", description="Method of the last bake; empty = not baked")
    bake_info: StringProperty(name="Bake Info")
    is_stale: BoolProperty(name="Stale", description="The sun elevation moved since the bake", get=_get_is_stale)


classes = (HALO_PG_axis_law, HALO_PG_population, HALO_PG_world_halo)
