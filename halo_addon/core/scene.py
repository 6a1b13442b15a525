"""Plain, frozen descriptions of a halo scene: sun, optics, crystal populations.

These are what every method renders and what Blender settings are gathered into. Angles are
radians inside (``_rad``); the JSON form (issue 3, README "Scene files") uses degrees and is
converted at the boundary by :mod:`halo_addon.core.scene_json`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math

ORIENTATION_KINDS = ("random", "plate", "column", "parry", "lowitz", "axes")
#: Kinds that take a tilt σ (all but ``random`` and ``axes``).
TILTED_KINDS = ("plate", "column", "parry", "lowitz")


@dataclass(frozen=True)
class Sun:
    """The sun: elevation and azimuth (Blender ``sun_rotation``), disk diameter; radians."""

    elevation_rad: float
    azimuth_rad: float = 0.0
    disk_diameter_rad: float = math.radians(0.53)


@dataclass(frozen=True)
class AxisLaw:
    """Distribution of one of the paper's rotation angles ξ: ``uniform`` or ``normal``."""

    dist: str = "uniform"
    mean_rad: float = 0.0
    sigma_rad: float = 0.0


@dataclass(frozen=True)
class Orientation:
    """An orientation distribution (DESIGN §1).

    ``kind`` is one of :data:`ORIENTATION_KINDS`; ``tilt_sigma_rad`` is the standard deviation
    of the tilt angle for the tilted kinds (0 = a delta distribution); ``axes`` holds the
    paper's per-axis laws (x, y, z) for ``kind == "axes"``.
    """

    kind: str = "random"
    tilt_sigma_rad: float = 0.0
    axes: tuple[AxisLaw, AxisLaw, AxisLaw] | None = None


@dataclass(frozen=True)
class Population:
    """Crystals of one shape and orientation law; ``weight`` is its share of scattered light."""

    aspect: float
    orientation: Orientation = field(default_factory=Orientation)
    weight: float = 1.0


@dataclass(frozen=True)
class Optics:
    """Monochrome (``wavelengths_nm`` empty, fixed ``refractive_index``) or spectral."""

    refractive_index: float | None = 1.31
    wavelengths_nm: tuple[float, ...] = ()

    @property
    def spectral(self) -> bool:
        return len(self.wavelengths_nm) > 0


@dataclass(frozen=True)
class Scene:
    """Everything a method needs to render a halo sky.

    ``max_internal`` caps the internal reflections (None = the default rule of DESIGN §1);
    ``path_filter`` keeps only the named ray-path classes (None = all).
    """

    sun: Sun
    populations: tuple[Population, ...]
    optics: Optics = field(default_factory=Optics)
    max_internal: int | None = None
    path_filter: tuple[str, ...] | None = None
