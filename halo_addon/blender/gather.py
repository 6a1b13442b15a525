"""Gather the World's halo settings into the frozen core :class:`~halo_addon.core.scene.Scene`.

Blender knows Blender, core knows halos: nothing below :mod:`halo_addon.core` ever sees a
PropertyGroup. The scene is gathered for sun azimuth 0 (sun at +Y); the shader turns it.
"""

import dataclasses
import math

import numpy as np

from ..core.auto import CameraView, merge_plans, plan, planned_quality, planned_scene
from ..core.conventions import rotation_z
from ..core.scene import PATH_CLASSES, TILTED_KINDS, AxisLaw, Optics, Orientation, Population, Scene, Sun
from ..core.spectrum import spread_wavelengths_nm

#: Monochrome refractive index of ice in the visible (DESIGN §4 scenes).
MONOCHROME_INDEX = 1.31

#: Bake resolution (equirect width, height) and Monte Carlo rays per refractive index, by quality.
QUALITY_SETTINGS = {
    "PREVIEW": {"width": 720, "height": 360, "rays": 1_000_000, "table_quality": "preview"},
    "FINAL": {"width": 1440, "height": 720, "rays": 20_000_000, "table_quality": "final"},
}


class GatherError(ValueError):
    """The settings cannot make a scene (the message says which setting to fix)."""


def gather_axis_law(law):
    """An ``AxisLaw`` from a ``HALO_PG_axis_law``."""
    if law.dist == "uniform":
        return AxisLaw("uniform")
    return AxisLaw("normal", mean_rad=float(law.mean), sigma_rad=float(law.sigma))


def gather_population(pop):
    """A core ``Population`` from a ``HALO_PG_population``."""
    kind = pop.orientation
    if kind == "axes":
        orientation = Orientation("axes", axes=(gather_axis_law(pop.axis_x), gather_axis_law(pop.axis_y), gather_axis_law(pop.axis_z)))
    elif kind in TILTED_KINDS:
        orientation = Orientation(kind, tilt_sigma_rad=float(pop.tilt_sigma))
    else:
        orientation = Orientation(kind)
    return Population(aspect=float(pop.aspect), orientation=orientation, weight=float(pop.weight))


def gather_optics(settings, wavelength_count=None):
    """Monochrome n = :data:`MONOCHROME_INDEX`, or ``wavelength_count`` spread wavelengths.

    ``wavelength_count`` (the Auto plan's) overrides the setting of that name when given.
    """
    if settings.spectral:
        count = int(settings.wavelength_count if wavelength_count is None else wavelength_count)
        return Optics(refractive_index=None, wavelengths_nm=tuple(float(w) for w in spread_wavelengths_nm(count)))
    return Optics(refractive_index=MONOCHROME_INDEX)


def gather_scene(settings, sun, populations=None, wavelength_count=None):
    """The core scene to bake: enabled populations, weights normalised, sun at azimuth 0.

    Parameters
    ----------
    settings : HALO_PG_world_halo
    sun : halo_addon.blender.sun.SunState
    populations : sequence, optional
        Population settings to use instead of ``settings.populations``.
    wavelength_count : int, optional
        Wavelengths of a spectral bake instead of ``settings.wavelength_count`` (Auto quality).

    Raises
    ------
    GatherError
        No enabled population, or their weights sum to 0.
    """
    enabled = [p for p in (settings.populations if populations is None else populations) if p.enabled]
    if not enabled:
        raise GatherError("No crystal populations: add one in the Populations list (or enable one)")
    total = sum(float(p.weight) for p in enabled)
    if not total > 0.0:
        raise GatherError("The populations' weights sum to 0: give at least one a weight above 0")
    populations = tuple(gather_population(p) for p in enabled if p.weight > 0.0)
    populations = tuple(Population(p.aspect, p.orientation, p.weight / total) for p in populations)
    return Scene(
        sun=Sun(elevation_rad=float(sun.elevation_rad), azimuth_rad=0.0, disk_diameter_rad=float(sun.disk_diameter_rad)),
        populations=populations,
        optics=gather_optics(settings, wavelength_count),
    )


def camera_view(scene, sun_azimuth_rad=None):
    """What the scene camera sees, for the Auto quality: a core ``CameraView``.

    The horizontal field of view follows Blender's sensor fit (``AUTO`` fits the sensor width
    to the larger image side); a panoramic camera sees 360° (a fisheye its ``fisheye_fov``).
    The image size is the render resolution × ``resolution_percentage`` / 100, pixels.
    Given the sun's azimuth, the view also carries the camera's direction (its −Z axis) and up
    (+Y) in the bake's frame, where the sun is at azimuth 0: turned by ``Rz(azimuth)``.

    Raises
    ------
    GatherError
        No scene camera, or an orthographic one (it sees a single sky direction).
    """
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        raise GatherError("Auto quality needs a scene camera: set Scene ▸ Camera, or choose Preview or Final quality")
    render = scene.render
    scale = render.resolution_percentage / 100.0
    width_px = max(1, round(render.resolution_x * scale))
    height_px = max(1, round(render.resolution_y * scale))
    data = cam.data
    if data.type == "ORTHO":
        raise GatherError("Auto quality needs a perspective or panoramic camera: an orthographic one sees a single sky direction")
    if data.type == "PANO":
        fisheye = getattr(data, "panorama_type", "EQUIRECTANGULAR") in {"FISHEYE_EQUIDISTANT", "FISHEYE_EQUISOLID"}
        fov_rad = float(data.fisheye_fov) if fisheye else 2.0 * math.pi
    else:
        fit = data.sensor_fit
        if fit == "AUTO":
            fit = "HORIZONTAL" if width_px * render.pixel_aspect_x >= height_px * render.pixel_aspect_y else "VERTICAL"
        if fit == "HORIZONTAL":
            fov_rad = float(data.angle_x)
        else:
            # The sensor spans the image height; widen by the image aspect (tan, not angle).
            sensor_mm = data.sensor_width if data.sensor_fit == "AUTO" else data.sensor_height
            half_tan = 0.5 * sensor_mm / data.lens * (width_px * render.pixel_aspect_x) / (height_px * render.pixel_aspect_y)
            fov_rad = 2.0 * math.atan(half_tan)
    if sun_azimuth_rad is None:
        return CameraView(fov_rad=fov_rad, width_px=width_px, height_px=height_px)
    to_bake = rotation_z(float(sun_azimuth_rad)) @ np.array(cam.matrix_world.to_3x3(), dtype=float)
    look = to_bake @ np.array([0.0, 0.0, -1.0])
    up = to_bake @ np.array([0.0, 1.0, 0.0])
    return CameraView(fov_rad=fov_rad, width_px=width_px, height_px=height_px,
                      look_dir=tuple(float(x) for x in look), up=tuple(float(x) for x in up))


def auto_plan(settings, scene, sun):
    """The core Auto plan for the scene camera, the tolerance and the sun's disk (``AutoPlan``)."""
    return plan(camera_view(scene), tolerance=float(settings.tolerance), disk_diameter_deg=math.degrees(sun.disk_diameter_rad), spectral=bool(settings.spectral))


def auto_view(scene, sun, elevations):
    """The view an Auto plan holds its tolerance in: the camera's, with its direction when one
    sun elevation is baked (an animation's bake is turned under the camera by the shader)."""
    return camera_view(scene, None if len(elevations) > 1 else sun.azimuth_rad)


def auto_bake_scene(settings, scene, sun, core_scene, elevations=None):
    """The Auto plan for the scene camera *and* the gathered crystals, and the scene it bakes.

    The camera's view is probed (:func:`halo_addon.core.auto.plan` with the scene): path classes
    and wavelengths that change what the camera sees by less than the tolerance are dropped,
    the lattice is sized by the noise in that view. An animation's several ``elevations``
    (radians) are planned each and merged (:func:`~halo_addon.core.auto.merge_plans`), over the
    whole sphere, since the shader then turns the sky under the camera.

    Parameters
    ----------
    settings : HALO_PG_world_halo
    scene : bpy.types.Scene
        Its camera and render size.
    sun : halo_addon.blender.sun.SunState
    core_scene : halo_addon.core.scene.Scene
        From :func:`gather_scene` (sun at azimuth 0).
    elevations : sequence of float, optional
        Sun elevations to bake, radians (default: the sun's).

    Returns
    -------
    (Scene, AutoPlan)
        The scene with the plan's path filter and wavelengths, and the plan.
    """
    elevations = list(elevations) if elevations else [sun.elevation_rad]
    view = auto_view(scene, sun, elevations)
    disk_deg = math.degrees(sun.disk_diameter_rad)
    plans = [plan(view, float(settings.tolerance), disk_deg, scene=dataclasses.replace(
        core_scene, sun=dataclasses.replace(core_scene.sun, elevation_rad=float(h)))) for h in elevations]
    auto = merge_plans(plans)
    return planned_scene(core_scene, auto), auto


#: ``props.INTEGRATOR_ITEMS`` keys → (TableQuality.integrator, TableQuality.cone_kinds).
INTEGRATOR_CHOICES = {"LATTICE": ("lattice", None), "CONE": ("cone", None), "CONE_COLUMNS": ("cone", ("column",))}


def quality_settings(quality, auto=None, camera=None, integrator="LATTICE"):
    """Bake settings (``width``, ``height``, ``rays``, ``table_quality``) of a quality key.

    ``auto`` (an ``AutoPlan``) gives the settings of the ``AUTO`` quality; the Monte Carlo
    fallback then uses Final's ray count. They also carry the plan and ``camera`` (the
    ``CameraView`` it was made for, None: the whole sphere), for the verified bake
    (:func:`halo_addon.core.auto.render_verified`). ``integrator`` (a key of
    ``props.INTEGRATOR_ITEMS``) sets the table quality's integrator.
    """
    if integrator not in INTEGRATOR_CHOICES:
        raise ValueError(f"integrator must be one of {tuple(INTEGRATOR_CHOICES)}, got {integrator!r}")
    core_integrator, cone_kinds = INTEGRATOR_CHOICES[integrator]
    if quality != "AUTO":
        q = QUALITY_SETTINGS[quality]
        if integrator == "LATTICE":
            return q
        from ..core.render_table import CONE_WAVELENGTH_NODES, QUALITY_PRESETS

        return dict(q, table_quality=dataclasses.replace(QUALITY_PRESETS[q["table_quality"]], integrator=core_integrator,
                                                         cone_kinds=cone_kinds, cone_wavelengths=CONE_WAVELENGTH_NODES))
    if auto is None:
        raise ValueError("the AUTO quality needs its plan")
    return {
        "width": auto.map_width,
        "height": auto.map_height,
        "rays": QUALITY_SETTINGS["FINAL"]["rays"],
        "table_quality": planned_quality(auto, integrator=core_integrator, cone_kinds=cone_kinds),
        "auto": auto,
        "camera": camera,
    }


def describe_plan(auto, spectral):
    """One line for the user: ``auto: 1360×680 map, 1° table, 2^18 orientations, …``.

    A plan made with the scene (:func:`auto_bake_scene`) names the path classes it dropped and
    predicts the sum of its errors (paths, colour, lattice add at most linearly).
    """
    colours = f"{auto.wavelength_count} wavelengths" if spectral else "monochrome"
    if auto.path_filter is not None or auto.class_shares:
        dropped = [name for name in PATH_CLASSES if name not in (auto.path_filter or PATH_CLASSES)]
        paths = f", dropped paths: {', '.join(dropped)}" if dropped else ", all paths"
        error = auto.predicted_lattice_error + auto.predicted_colour_error + auto.predicted_path_error
    else:
        paths = ""
        error = max(auto.predicted_lattice_error, auto.predicted_colour_error if spectral else 0.0)
    return (
        f"auto: {auto.map_width}×{auto.map_height} map, {auto.table_resolution_deg:g}° table, "
        f"2^{int(round(math.log2(auto.orientations)))} orientations, {colours}{paths}, predicted error {100.0 * error:.1f}%"
        + (f" — above the {100.0 * auto.tolerance:g}% tolerance: the orientation and wavelength caps bind"
           if error > auto.tolerance else "")
    )
