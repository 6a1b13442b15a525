"""Gather the World's halo settings into the frozen core :class:`~halo_addon.core.scene.Scene`.

Blender knows Blender, core knows halos: nothing below :mod:`halo_addon.core` ever sees a
PropertyGroup. The scene is gathered for sun azimuth 0 (sun at +Y); the shader turns it.
"""

from ..core.scene import TILTED_KINDS, AxisLaw, Optics, Orientation, Population, Scene, Sun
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


def gather_optics(settings):
    """Monochrome n = :data:`MONOCHROME_INDEX`, or ``wavelength_count`` spread wavelengths."""
    if settings.spectral:
        return Optics(refractive_index=None, wavelengths_nm=tuple(float(w) for w in spread_wavelengths_nm(int(settings.wavelength_count))))
    return Optics(refractive_index=MONOCHROME_INDEX)


def gather_scene(settings, sun, populations=None):
    """The core scene to bake: enabled populations, weights normalised, sun at azimuth 0.

    Parameters
    ----------
    settings : HALO_PG_world_halo
    sun : halo_addon.blender.sun.SunState
    populations : sequence, optional
        Population settings to use instead of ``settings.populations``.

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
        optics=gather_optics(settings),
    )
