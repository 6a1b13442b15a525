"""Renders, timings, peak memory and errors for the benchmark.

Every render goes through :func:`render_rgb`, which calls the ``table`` method with an explicit
:class:`~halo_addon.core.table3d.TableCache` (so the benchmark can time cold, disk-cached and
in-memory tables) and the façade :func:`~halo_addon.core.render.render_scene` for the others.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import time

import numpy as np

from ..core.conventions import sun_direction
from ..core.metrics import relative_l1
from ..core.projection import EquirectProjection
from ..core.render import refractive_indices, render_scene
from ..core.render_table import EXACT_TIERS, TableQuality, random_profile_cached, render_table
from ..core.table3d import TableCache

#: Runs per point (DESIGN §4: time is the median of ≥ 3).
DEFAULT_REPEATS = 3


def bench_dir():
    """``$HALO_BENCH_DIR``, else ``~/.cache/halo_addon/bench`` (references and bench tables)."""
    root = os.environ.get("HALO_BENCH_DIR")
    if root:
        return root
    return os.path.join(os.path.expanduser("~"), ".cache", "halo_addon", "bench")


def table_cache(root=None):
    """The benchmark's table cache: ``<bench_dir>/tables`` unless ``root`` is given."""
    return TableCache(root or os.path.join(bench_dir(), "tables"))


@dataclass(frozen=True)
class Setting:
    """One method setting: ``table`` (resolution, orientations), ``montecarlo`` (rays), ``paper``."""

    method: str
    table_resolution_deg: float | None = None
    orientations: int | None = None
    rays: int | None = None
    integrator: str | None = None  # table: render_table.INTEGRATORS (None = "lattice")
    beam_tiers: tuple | None = None  # table lattice: render_table.BEAM_TIERS when None
    lattice_offset: int | None = None  # table lattice: TableQuality.lattice_offset (its scramble), 0 when None
    exit_model: str | None = None  # table lattice: render_table.EXIT_MODELS, the renderer's default when None
    cone_kinds: tuple | None = None  # table cone: TableQuality.cone_kinds (every kind the cone covers when None)
    cone_settings: tuple = ()  # table cone: TableQuality.cone_settings, (ConeSettings field, value) pairs
    cone_wavelengths: int | None = None  # table cone: TableQuality.cone_wavelengths (every wavelength when None)
    supersample: int | None = None  # table: TableQuality.supersample (render_table.DEFAULT_SUPERSAMPLE when None)
    random_table_resolution_deg: float | None = None  # table: TableQuality.random_table_resolution_deg
    lattice_table_resolution_deg: float | None = None  # table: TableQuality.lattice_table_resolution_deg
    wavelength_share_floor: float | None = None  # table: TableQuality.wavelength_share_floor (1: equal shares)
    splat_deblur: bool | None = None  # table: TableQuality.splat_deblur (its default when None)

    def label(self, random_only=False):
        base = self._label(random_only)
        if self.lattice_table_resolution_deg is not None and not random_only:
            base = f"{base} on {self.lattice_table_resolution_deg:g}°"
        if self.random_table_resolution_deg is not None and not random_only:
            base = f"{base}, random {self.random_table_resolution_deg:g}°"
        if self.wavelength_share_floor is not None:
            floor = self.wavelength_share_floor
            base = f"{base}, {'equal λ shares' if floor >= 1.0 else f'λ share floor {floor:g}'}"
        if self.supersample is not None:
            base = f"{base} {self.supersample}× grid"
        return f"{base}, splats not deblurred" if self.splat_deblur is False else base

    def deblurred(self):
        """Whether a ``table`` setting takes its splats' blur out (TableQuality.splat_deblur)."""
        if self.method != "table":
            return False
        return TableQuality.splat_deblur if self.splat_deblur is None else bool(self.splat_deblur)

    def _label(self, random_only):
        if self.method == "table":
            if random_only:
                return f"table {self.table_resolution_deg:g}°"
            grid = _cone_grid_label(self.cone_settings)
            fine, grid = (grid, "") if grid == " fine" else ("", grid)
            nodes = "" if self.cone_wavelengths is None else f" {self.cone_wavelengths} λ"
            tiers = "" if self.beam_tiers is None else (" exact" if tuple(self.beam_tiers) == EXACT_TIERS else
                                                       " tiers " + "/".join(str(st) for _, st in self.beam_tiers))
            if self.integrator == "cone" and self.cone_kinds is not None:
                return (f"table cone{fine}{nodes} ({'+'.join(self.cone_kinds)}) {self.table_resolution_deg:g}°{grid} "
                        f"+ lattice 2^{int(round(np.log2(self.orientations)))}{tiers}")
            if self.integrator == "cone":
                return f"table cone{nodes} {self.table_resolution_deg:g}°{fine}{grid}"
            exits = "" if self.exit_model is None else f" {self.exit_model} exits"
            return f"table {self.table_resolution_deg:g}° 2^{int(round(np.log2(self.orientations)))}{tiers}{exits}"
        if self.method == "montecarlo":
            return f"MC 2^{int(round(np.log2(self.rays)))} rays"
        return self.method

    def as_dict(self):
        d = {"method": self.method}
        for key in ("table_resolution_deg", "orientations", "rays", "integrator"):
            value = getattr(self, key)
            if value is not None:
                d[key] = value
        if self.beam_tiers is not None:
            d["beam_tiers"] = [[float(lo), int(st)] for lo, st in self.beam_tiers]
        if self.lattice_offset is not None:
            d["lattice_offset"] = int(self.lattice_offset)
        if self.exit_model is not None:
            d["exit_model"] = self.exit_model
        if self.cone_kinds is not None:
            d["cone_kinds"] = list(self.cone_kinds)
        if self.cone_settings:
            d["cone_settings"] = {k: v for k, v in self.cone_settings}
        if self.cone_wavelengths is not None:
            d["cone_wavelengths"] = int(self.cone_wavelengths)
        if self.supersample is not None:
            d["supersample"] = int(self.supersample)
        if self.random_table_resolution_deg is not None:
            d["random_table_resolution_deg"] = float(self.random_table_resolution_deg)
        if self.lattice_table_resolution_deg is not None:
            d["lattice_table_resolution_deg"] = float(self.lattice_table_resolution_deg)
        if self.wavelength_share_floor is not None:
            d["wavelength_share_floor"] = float(self.wavelength_share_floor)
        if self.deblurred():  # (absent: off, as every setting before it existed)
            d["splat_deblur"] = True
        return d

    def quality(self):
        extra = {} if self.exit_model is None else {"exit_model": self.exit_model}
        if self.supersample is not None:
            extra["supersample"] = int(self.supersample)
        if self.random_table_resolution_deg is not None:
            extra["random_table_resolution_deg"] = float(self.random_table_resolution_deg)
        if self.lattice_table_resolution_deg is not None:
            extra["lattice_table_resolution_deg"] = float(self.lattice_table_resolution_deg)
        if self.wavelength_share_floor is not None:
            extra["wavelength_share_floor"] = float(self.wavelength_share_floor)
        if self.splat_deblur is not None:
            extra["splat_deblur"] = bool(self.splat_deblur)
        return TableQuality("bench", float(self.table_resolution_deg), int(self.orientations),
                            self.integrator or "lattice", self.beam_tiers, int(self.lattice_offset or 0),
                            cone_kinds=self.cone_kinds, cone_settings=tuple(self.cone_settings),
                            cone_wavelengths=self.cone_wavelengths, **extra)


def _cone_grid_label(cone_settings):
    """Label part of a cone's non-default settings: " fine" when every one refines the default
    (a finer step or tolerance, the references'), else the polar grid and what else differs."""
    from ..core.render_cone import DEFAULT_SETTINGS

    if not cone_settings:
        return ""
    given = dict(cone_settings)
    refining = ("d_step_deg", "alpha_step_deg", "kernel_tol", "column_kernel_tol")
    if all(k in refining and v <= getattr(DEFAULT_SETTINGS, k) for k, v in given.items()):
        return " fine"
    parts = []
    if "d_step_deg" in given or "alpha_step_deg" in given:
        d = given.pop("d_step_deg", DEFAULT_SETTINGS.d_step_deg)
        a = given.pop("alpha_step_deg", DEFAULT_SETTINGS.alpha_step_deg)
        parts.append(f"grid {d:g}°×{a:g}°")
    parts += [f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}" for k, v in given.items()]
    return " " + ", ".join(parts)


def _mix(wavelengths):
    """``render_table``'s ``mix`` for these wavelengths (None: monochrome)."""
    if wavelengths is None:
        return None
    from ..core.spectrum import spectral_rgb_weights

    return np.asarray(spectral_rgb_weights(wavelengths), dtype=float)


def _rgb_from_maps(maps, spectral):
    """(H, W, 3) from ``render_table`` maps: one monochrome map, or three already mixed by
    ``mix=_mix(wavelengths)``."""
    if not spectral:
        return np.repeat(np.asarray(maps[0], dtype=np.float32)[..., None], 3, axis=-1)
    return np.moveaxis(np.asarray(maps, dtype=np.float64), 0, -1)


def render_rgb(scene, setting, width, height, cache=None, seed=0):
    """Render one scene with one setting on a ``width × height`` equirect.

    Returns
    -------
    rgb : ndarray, shape (H, W, 3), float32
        Phase function, 1/sr (monochrome: R = G = B).
    info : dict
        The method's info.
    """
    projection = EquirectProjection(int(width), int(height))
    if setting.method == "table":
        n_values, wavelengths = refractive_indices(scene.optics)
        result = render_table(scene, projection, n_values, quality=setting.quality(), cache=cache or table_cache(),
                              mix=_mix(wavelengths))
        rgb = np.asarray(_rgb_from_maps(result.maps, wavelengths is not None), dtype=np.float32)
        return np.nan_to_num(rgb, copy=False, nan=0.0, posinf=0.0, neginf=0.0), dict(result.info)
    result = render_scene(scene, method=setting.method, projection=projection, rays=setting.rays, seed=seed)
    return result.rgb, dict(result.info)


def scene_sun_dir(scene):
    """Unit vector towards the sun of ``scene``, world frame."""
    return sun_direction(scene.sun.elevation_rad, scene.sun.azimuth_rad)


def error(rgb, ref_rgb, scene, metric):
    """DESIGN §4 relative L1 of ``rgb`` against ``ref_rgb`` (fraction; see :mod:`..core.metrics`)."""
    a = np.asarray(rgb, dtype=np.float64)
    b = np.asarray(ref_rgb, dtype=np.float64)
    if _is_mono(a) and _is_mono(b):
        a, b = a[..., 0], b[..., 0]
    return relative_l1(a, b, scene_sun_dir(scene), metric=metric, disk_diameter_rad=scene.sun.disk_diameter_rad)


def _is_mono(rgb):
    return rgb.ndim == 3 and np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])


def preload_tables(scene, setting, cache):
    """Load (or bake) every table a ``table`` setting needs; seconds taken."""
    t0 = time.perf_counter()
    n_values, _ = refractive_indices(scene.optics)
    quality = setting.quality()
    for n in n_values:
        for pop in scene.populations:
            spec = quality.table_spec(pop, n, scene.max_internal)
            if pop.orientation.kind == "random":
                # what render_table takes of a random population's table: its cached profile
                random_profile_cached(cache, spec, scene.path_filter)
            else:
                cache.get(spec)
    return time.perf_counter() - t0
