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
#: Ray-path classes a ``path_filter`` may name: external reflection; the 60° wedge (prism face →
#: alternate prism face) and the 90° wedge (basal ↔ prism) with no internal reflection; any
#: path with at least one internal reflection.
PATH_CLASSES = ("reflection", "60", "90", "internal")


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


def _check_number(value, field, lo=None, hi=None, lo_open=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{field} must be a finite number, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value <= lo)):
        raise ValueError(f"{field} must be {'>' if lo_open else '>='} {lo:g}, got {value!r}")
    if hi is not None and value > hi:
        raise ValueError(f"{field} must be <= {hi:g}, got {value!r}")


def validate_scene(scene):
    """Check a :class:`Scene` built in code (the JSON reader checks its own input).

    Raises
    ------
    ValueError
        Naming the first offending field (``sun.elevation_rad``, ``populations[1].aspect``, …):
        non-finite numbers, out-of-range values, unknown kinds, empty populations.
    """
    from .ice import wavelength_range_nm

    sun = scene.sun
    _check_number(sun.elevation_rad, "sun.elevation_rad", -math.pi / 2 - 1e-12, math.pi / 2 + 1e-12)
    _check_number(sun.azimuth_rad, "sun.azimuth_rad")
    _check_number(sun.disk_diameter_rad, "sun.disk_diameter_rad", 0.0, math.pi / 2)
    if not scene.populations:
        raise ValueError("populations must not be empty")
    for i, pop in enumerate(scene.populations):
        where = f"populations[{i}]"
        _check_number(pop.aspect, f"{where}.aspect", 0.0, lo_open=True)
        _check_number(pop.weight, f"{where}.weight", 0.0, lo_open=True)
        o = pop.orientation
        if o.kind not in ORIENTATION_KINDS:
            raise ValueError(f"{where}.orientation.kind must be one of {ORIENTATION_KINDS}, got {o.kind!r}")
        _check_number(o.tilt_sigma_rad, f"{where}.orientation.tilt_sigma_rad", 0.0)
        if o.kind == "axes":
            if o.axes is None or len(o.axes) != 3:
                raise ValueError(f"{where}.orientation.axes must hold three AxisLaw (x, y, z) for kind 'axes'")
            for name, law in zip("xyz", o.axes):
                if law.dist not in ("uniform", "normal"):
                    raise ValueError(f"{where}.orientation.axes.{name}.dist must be 'uniform' or 'normal', got {law.dist!r}")
                _check_number(law.mean_rad, f"{where}.orientation.axes.{name}.mean_rad")
                _check_number(law.sigma_rad, f"{where}.orientation.axes.{name}.sigma_rad", 0.0)
    optics = scene.optics
    if optics.spectral:
        lo, hi = wavelength_range_nm()
        for k, wl in enumerate(optics.wavelengths_nm):
            _check_number(wl, f"optics.wavelengths_nm[{k}]", lo, hi)
    else:
        _check_number(optics.refractive_index, "optics.refractive_index", 1.0, lo_open=True)
    if scene.max_internal is not None:
        mi = scene.max_internal
        if isinstance(mi, bool) or not isinstance(mi, int) or mi < 0:
            raise ValueError(f"max_internal must be a non-negative integer or None, got {mi!r}")
    if scene.path_filter is not None:
        bad = [p for p in scene.path_filter if p not in PATH_CLASSES]
        if bad or not scene.path_filter:
            raise ValueError(f"path_filter entries must be from {PATH_CLASSES}, got {list(scene.path_filter)!r}")
    return scene
