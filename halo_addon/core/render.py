"""The rendering façade: a scene in, an RGB phase-function map out (and onto disk as EXR).

:func:`render_scene` resolves the refractive indices from the scene's optics (monochrome: the
fixed index; spectral: the ice index of Warren & Brandt 2008 per wavelength), calls one of the
methods — each returns a :class:`MethodResult` of per-index phase-function maps — and converts
them to scene-linear Rec.709: R = G = B = p for monochrome, and for spectral scenes the
white-balanced weights of :func:`halo_addon.core.spectrum.spectral_rgb_weights` (a
wavelength-flat p gives R = G = B = p). Methods are imported lazily:

=============  ===========================================  ==============================
method         function                                     options passed
=============  ===========================================  ==============================
``table``      ``render_table.render_table``                ``quality`` (when given)
``paper``      ``paper.render_paper``                       —
``montecarlo`` ``montecarlo.render_montecarlo``             ``n_rays = rays`` (default
                                                            :data:`montecarlo.DEFAULT_RAYS`
                                                            per index), ``seed``
=============  ===========================================  ==============================

No NaN or Inf reaches a result: any found are set to 0 and a warning is put in
``info["warnings"]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import importlib
import os

import numpy as np

from .ice import refractive_index_Warren2008
from .runtime import computes

#: Rec.709 luminance coefficients (ITU-R BT.709), for the spectral forward-fraction mean.
REC709_LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
METHODS = ("table", "paper", "montecarlo")
_METHOD_FUNCTIONS = {"table": ("render_table", "render_table"), "paper": ("paper", "render_paper"), "montecarlo": ("montecarlo", "render_montecarlo")}


class MethodUnavailableError(NotImplementedError):
    """The module implementing a rendering method is not installed (yet)."""


@dataclass
class MethodResult:
    """What a per-method renderer returns.

    Attributes
    ----------
    maps : ndarray, shape (L, H, W), float32
        Phase function per refractive index, 1/sr, pixel means, the solar disk included,
        the forward beam excluded.
    forward_fraction : ndarray, shape (L,)
        Fraction of the intercepted light in the undeviated forward beam.
    info : dict
        Method-specific details (timings, settings, loss book-keeping).
    mixed : bool
        ``maps`` are (C, H, W) mixed by the caller's weights, not one map per index.
    """

    maps: np.ndarray
    forward_fraction: np.ndarray
    info: dict = field(default_factory=dict)
    #: True when ``maps`` are already the (C, H, W) mix the caller asked for (``table``'s ``mix``).
    mixed: bool = False


@dataclass
class RenderResult:
    """A rendered sky.

    Attributes
    ----------
    rgb : ndarray, shape (H, W, 3), float32
        Scene-linear Rec.709 phase function, 1/sr.
    forward_fraction : float
        Forward-beam fraction (spectral: the luminance-weighted mean over wavelengths).
    method : str
    info : dict
        The method's info plus ``n_values``, ``wavelengths_nm`` and ``warnings``.
    scene : Scene
    """

    rgb: np.ndarray
    forward_fraction: float
    method: str
    info: dict
    scene: object


def refractive_indices(optics):
    """Refractive indices to render: ``(n_values (L,), wavelengths_nm (L,) or None)``."""
    if optics.spectral:
        wl = np.asarray(optics.wavelengths_nm, dtype=float)
        return np.atleast_1d(refractive_index_Warren2008(wl)), wl
    return np.array([float(optics.refractive_index)]), None


def method_function(method):
    """The renderer function of ``method`` (imported lazily).

    Raises
    ------
    ValueError
        Unknown method name.
    MethodUnavailableError
        The method's module is not part of this installation yet.
    """
    if method not in _METHOD_FUNCTIONS:
        raise ValueError(f"unknown method {method!r} (expected one of {', '.join(METHODS)})")
    module_name, function_name = _METHOD_FUNCTIONS[method]
    try:
        module = importlib.import_module(f"{__package__}.{module_name}")
    except ModuleNotFoundError as exc:
        if exc.name != f"{__package__}.{module_name}":
            raise
        raise MethodUnavailableError(f"method {method!r} is not available: module halo_addon.core.{module_name} is missing") from None
    fn = getattr(module, function_name, None)
    if fn is None:
        raise MethodUnavailableError(f"method {method!r} is not available: halo_addon.core.{module_name}.{function_name} is missing")
    return fn


def _rgb_weights(wavelengths_nm):
    from .spectrum import spectral_rgb_weights

    w = np.asarray(spectral_rgb_weights(wavelengths_nm), dtype=float)
    if w.shape != (len(wavelengths_nm), 3):
        raise ValueError(f"spectral_rgb_weights returned shape {w.shape}, expected ({len(wavelengths_nm)}, 3)")
    return w


def _finite(array, what, warnings):
    array = np.asarray(array)
    bad = ~np.isfinite(array)
    if np.any(bad):
        warnings.append(f"{int(bad.sum())} non-finite values in {what} set to 0")
        array = np.where(bad, 0.0, array)
    return array


@computes
def render_scene(scene, method="table", width=1440, height=720, projection=None, rays=None, seed=0, quality=None,
                 threads=None):
    """Render a scene's halo phase function as an RGB map.

    Parameters
    ----------
    scene : Scene
    method : {"table", "paper", "montecarlo"}
    width, height : int
        Size of the default equirect projection (ignored when ``projection`` is given).
    projection : projection object, optional
        Any of :mod:`halo_addon.core.projection`; default ``EquirectProjection(width, height)``.
    rays : int, optional
        Monte Carlo rays per refractive index (``montecarlo`` only).
    seed : int
        Monte Carlo seed.
    quality : optional
        Table quality setting (``table`` only).
    threads : int, optional
        Worker threads (``table`` only; default :func:`runtime.default_threads`); the maps do not
        depend on it.

    Returns
    -------
    RenderResult
        ``rgb`` (H, W, 3) float32 in 1/sr, finite everywhere.
    """
    from .scene import validate_scene

    validate_scene(scene)
    fn = method_function(method)
    if projection is None:
        from .projection import EquirectProjection

        projection = EquirectProjection(int(width), int(height))
    n_values, wavelengths = refractive_indices(scene.optics)
    w = None if wavelengths is None else _rgb_weights(wavelengths)
    # ``table`` mixes the wavelengths itself (its solar disk is then convolved 3 times, not L).
    options = {"mix": w} if method == "table" and w is not None else {}
    if method == "table" and threads is not None:
        options["threads"] = int(threads)
    if method == "montecarlo":
        result = fn(scene, projection, n_values, n_rays=rays, seed=seed)
    elif method == "table" and quality is not None:
        result = fn(scene, projection, n_values, quality=quality, **options)
    else:
        result = fn(scene, projection, n_values, **options)
    warnings = []
    maps = _finite(np.asarray(result.maps, dtype=np.float64), "the method's maps", warnings)
    mixed = bool(getattr(result, "mixed", False))  # a method may ignore the mix and return every index
    expected = (3 if mixed else n_values.shape[0], projection.height, projection.width)
    if maps.shape != expected:
        raise ValueError(f"method {method!r} returned maps of shape {maps.shape}, expected {expected}")
    forward = _finite(np.atleast_1d(np.asarray(result.forward_fraction, dtype=float)), "forward_fraction", warnings)
    if wavelengths is None:
        rgb = np.repeat(maps[0][..., None], 3, axis=-1)
        forward_fraction = float(forward[0])
    else:
        rgb = np.moveaxis(maps, 0, -1) if mixed else np.einsum("lhw,lc->hwc", maps, w)
        share = w @ REC709_LUMINANCE  # sums to 1: each column of w does
        forward_fraction = float(np.sum(forward * share))
    rgb = _finite(rgb, "the RGB map", warnings).astype(np.float32)
    info = dict(result.info)
    info["n_values"] = n_values.tolist()
    info["wavelengths_nm"] = None if wavelengths is None else wavelengths.tolist()
    info["warnings"] = list(info.get("warnings", [])) + warnings
    return RenderResult(rgb=rgb, forward_fraction=forward_fraction, method=method, info=info, scene=scene)


def exr_header(result):
    """EXR header keys of DESIGN §1 "Maps on disk" for a :class:`RenderResult`."""
    from .scene_json import scene_to_json_text

    return {
        "halo.scene": scene_to_json_text(result.scene),
        "halo.method": str(result.method),
        "halo.units": "1/sr",
        "halo.forward_fraction": repr(float(result.forward_fraction)),
    }


def write_render_exr(path, result):
    """Write a :class:`RenderResult` as a float32 R, G, B EXR with the ``halo.*`` header keys.

    :func:`halo_addon.core.exr_io.write_rgb_exr` writes to a temporary name in the same folder
    and renames it into place, so ``path`` never holds a partial file.
    """
    from .exr_io import write_rgb_exr

    write_rgb_exr(os.fspath(path), np.asarray(result.rgb, dtype=np.float32), exr_header(result))
