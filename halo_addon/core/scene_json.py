"""SCENE.json: the scene file format of ``python -m halo_addon render`` (issue 3 §5).

The JSON form uses degrees; :func:`scene_from_dict` validates it completely and converts it to
the frozen radian dataclasses of :mod:`halo_addon.core.scene`; :func:`scene_to_dict` is its
inverse. Every problem raises :class:`SceneError` whose ``field`` is the dotted path of the
offending key (``populations[1].tilt_sigma_deg``) and whose message names it.

Schema
------
======================================  ============================  =====================  =========
key                                     type                          range                  default
======================================  ============================  =====================  =========
``sun.elevation_deg``                   number                        −90 … 90               required
``sun.azimuth_deg``                     number                        any finite (Blender    0
                                                                      ``sun_rotation``)
``sun.disk_diameter_deg``               number                        ≥ 0 (0 = point sun)    0.53
``refractive_index``                    number                        > 1                    one of
``wavelengths_nm``                      list of numbers, non-empty    390 … 780              the three
``spectral``                            integer                       ≥ 1                    required
``populations``                         list of objects, non-empty                           required
``populations[i].aspect``               number                        > 0                    required
``populations[i].orientation``          string                        ORIENTATION_KINDS      required
``populations[i].weight``               number                        > 0                    1
``populations[i].tilt_sigma_deg``       number                        ≥ 0; plate, column,    required
                                                                      parry, lowitz only     there
``populations[i].axes``                 object with ``x``, ``y``,     ``axes`` only          required
                                        ``z``                                                there
``populations[i].axes.x.dist``          ``"uniform"`` | ``"normal"``                         required
``populations[i].axes.x.mean_deg``      number (normal only)          finite                 0
``populations[i].axes.x.sigma_deg``     number (normal only)          ≥ 0                    required
``max_internal``                        integer                       ≥ 0                    unlimited
``path_filter``                         list of strings, non-empty    PATH_CLASSES           all paths
======================================  ============================  =====================  =========

Exactly one of ``refractive_index`` (monochrome), ``wavelengths_nm`` (spectral at the listed
wavelengths) and ``spectral`` (that many wavelengths, the midpoints of equal bands over the
ice index table's range) must be given. Integers are accepted wherever a number is asked;
booleans are not numbers; NaN and ±Infinity are refused; unknown keys are refused.
``spectral`` is expanded on reading, so :func:`scene_to_dict` writes ``wavelengths_nm``.
"""

from __future__ import annotations

import json
import math

from .ice import wavelength_range_nm
from .scene import ORIENTATION_KINDS, PATH_CLASSES, TILTED_KINDS, AxisLaw, Optics, Orientation, Population, Scene, Sun

#: Ray-path classes a ``path_filter`` may name.
#:
#: ``reflection``
#:     external reflection off the first face hit (the light never enters the crystal);
#: ``60``
#:     in through one prism face, out through the alternate prism face (a 60° wedge), no
#:     internal reflection — the 22° halo, sundogs, tangent arcs;
#: ``90``
#:     between a basal face and a prism face (a 90° wedge), no internal reflection — the 46°
#:     halo, circumzenithal and circumhorizontal arcs;
#: ``internal``
#:     any path with at least one internal reflection (partial or total).
#:
#: The undeviated beam through two parallel faces is never part of a map; it is reported as
#: the forward fraction whatever the filter.

_OPTICS_KEYS = ("refractive_index", "wavelengths_nm", "spectral")
_TOP_KEYS = ("sun", "populations", "max_internal", "path_filter") + _OPTICS_KEYS
_SUN_KEYS = ("elevation_deg", "azimuth_deg", "disk_diameter_deg")
_POPULATION_KEYS = ("aspect", "orientation", "weight", "tilt_sigma_deg", "axes")
_AXIS_NAMES = ("x", "y", "z")
_DISTS = ("uniform", "normal")
_DEFAULT_DISK_DIAMETER_DEG = 0.53
#: Significant digits tried when writing degrees (shortest first) so that 20 stays 20.
_DEGREE_DIGITS = (12, 15, 17)


class SceneError(ValueError):
    """An invalid scene description.

    Attributes
    ----------
    field : str
        Dotted path of the offending key, e.g. ``populations[1].tilt_sigma_deg`` (empty for
        the document as a whole).
    """

    def __init__(self, field, message):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


def _join(path, key):
    return f"{path}.{key}" if path else key


def _object(value, path):
    if not isinstance(value, dict):
        raise SceneError(path, f"must be a JSON object, got {_kind(value)}")
    return value


def _no_unknown_keys(obj, allowed, path):
    for key in obj:
        if key not in allowed:
            where = f" in {path}" if path else ""
            raise SceneError(_join(path, str(key)), f"unknown key {key!r}{where} (allowed: {', '.join(allowed)})")


def _kind(value):
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"boolean {json.dumps(value)}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return f"{type(value).__name__} {value!r}"


def _number(value, path):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(path, f"must be a number, got {_kind(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise SceneError(path, f"must be a finite number, got {value!r}")
    return x


def _integer(value, path):
    if isinstance(value, bool) or not isinstance(value, int):
        if isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
        raise SceneError(path, f"must be an integer, got {_kind(value)}")
    return int(value)


def _required(obj, key, path):
    if key not in obj:
        raise SceneError(_join(path, key), "is required")
    return obj[key]


def _spread_wavelengths_nm(count):
    """Midpoints of ``count`` equal bands over the ice index table's range, nm (one
    implementation: :func:`halo_addon.core.spectrum.spread_wavelengths_nm`)."""
    from .spectrum import spread_wavelengths_nm

    return tuple(float(w) for w in spread_wavelengths_nm(count))


def _sun(value, path="sun"):
    obj = _object(value, path)
    _no_unknown_keys(obj, _SUN_KEYS, path)
    elevation_deg = _number(_required(obj, "elevation_deg", path), f"{path}.elevation_deg")
    if not -90.0 <= elevation_deg <= 90.0:
        raise SceneError(f"{path}.elevation_deg", f"must lie in -90...90 degrees, got {elevation_deg:g}")
    azimuth_deg = _number(obj.get("azimuth_deg", 0.0), f"{path}.azimuth_deg")
    disk_deg = _number(obj.get("disk_diameter_deg", _DEFAULT_DISK_DIAMETER_DEG), f"{path}.disk_diameter_deg")
    if disk_deg < 0.0:
        raise SceneError(f"{path}.disk_diameter_deg", f"must be >= 0 degrees, got {disk_deg:g}")
    return Sun(math.radians(elevation_deg), math.radians(azimuth_deg), math.radians(disk_deg))


def _optics(obj):
    given = [k for k in _OPTICS_KEYS if k in obj]
    if len(given) != 1:
        if not given:
            raise SceneError("refractive_index", "exactly one of refractive_index, wavelengths_nm, spectral is required; none given")
        raise SceneError(given[1], f"exactly one of refractive_index, wavelengths_nm, spectral is allowed; got {' and '.join(given)}")
    key = given[0]
    value = obj[key]
    if key == "refractive_index":
        n = _number(value, key)
        if n <= 1.0:
            raise SceneError(key, f"must be > 1, got {n:g}")
        return Optics(refractive_index=n, wavelengths_nm=())
    lo, hi = wavelength_range_nm()
    if key == "wavelengths_nm":
        if not isinstance(value, list) or not value:
            raise SceneError(key, f"must be a non-empty list of wavelengths in nm, got {_kind(value)}")
        wavelengths = []
        for i, w in enumerate(value):
            x = _number(w, f"{key}[{i}]")
            if not lo <= x <= hi:
                raise SceneError(f"{key}[{i}]", f"must lie in {lo:g}...{hi:g} nm (the ice index table), got {x:g}")
            wavelengths.append(x)
        return Optics(refractive_index=None, wavelengths_nm=tuple(wavelengths))
    count = _integer(value, key)
    if count < 1:
        raise SceneError(key, f"must be an integer >= 1 (number of wavelengths), got {count}")
    return Optics(refractive_index=None, wavelengths_nm=_spread_wavelengths_nm(count))


def _axis_law(value, path):
    obj = _object(value, path)
    dist = _required(obj, "dist", path)
    if dist not in _DISTS:
        raise SceneError(f"{path}.dist", f"must be one of {', '.join(map(repr, _DISTS))}, got {_kind(dist)}")
    if dist == "uniform":
        _no_unknown_keys(obj, ("dist",), path)
        return AxisLaw("uniform", 0.0, 0.0)
    _no_unknown_keys(obj, ("dist", "mean_deg", "sigma_deg"), path)
    mean_deg = _number(obj.get("mean_deg", 0.0), f"{path}.mean_deg")
    sigma_deg = _number(_required(obj, "sigma_deg", path), f"{path}.sigma_deg")
    if sigma_deg < 0.0:
        raise SceneError(f"{path}.sigma_deg", f"must be >= 0 degrees, got {sigma_deg:g}")
    return AxisLaw("normal", math.radians(mean_deg), math.radians(sigma_deg))


def _population(value, path):
    obj = _object(value, path)
    _no_unknown_keys(obj, _POPULATION_KEYS, path)
    aspect = _number(_required(obj, "aspect", path), f"{path}.aspect")
    if aspect <= 0.0:
        raise SceneError(f"{path}.aspect", f"must be > 0 (length / diameter), got {aspect:g}")
    weight = _number(obj.get("weight", 1.0), f"{path}.weight")
    if weight <= 0.0:
        raise SceneError(f"{path}.weight", f"must be > 0, got {weight:g}")
    kind = _required(obj, "orientation", path)
    if kind not in ORIENTATION_KINDS:
        raise SceneError(f"{path}.orientation", f"must be one of {', '.join(ORIENTATION_KINDS)}, got {_kind(kind)}")
    tilt_sigma_rad = 0.0
    axes = None
    if kind in TILTED_KINDS:
        sigma_deg = _number(_required(obj, "tilt_sigma_deg", path), f"{path}.tilt_sigma_deg")
        if sigma_deg < 0.0:
            raise SceneError(f"{path}.tilt_sigma_deg", f"must be >= 0 degrees, got {sigma_deg:g}")
        tilt_sigma_rad = math.radians(sigma_deg)
    elif "tilt_sigma_deg" in obj:
        raise SceneError(f"{path}.tilt_sigma_deg", f"is not allowed for orientation {kind!r} (only for {', '.join(TILTED_KINDS)})")
    if kind == "axes":
        axes_obj = _object(_required(obj, "axes", path), f"{path}.axes")
        _no_unknown_keys(axes_obj, _AXIS_NAMES, f"{path}.axes")
        axes = tuple(_axis_law(_required(axes_obj, a, f"{path}.axes"), f"{path}.axes.{a}") for a in _AXIS_NAMES)
    elif "axes" in obj:
        raise SceneError(f"{path}.axes", f"is only allowed for orientation 'axes', not {kind!r}")
    return Population(aspect=aspect, orientation=Orientation(kind, tilt_sigma_rad, axes), weight=weight)


def scene_from_dict(d):
    """Validate a SCENE.json document and build the :class:`~halo_addon.core.scene.Scene`.

    Parameters
    ----------
    d : dict
        The parsed JSON (degrees; see the module docstring for the schema).

    Returns
    -------
    Scene
        Radians inside.

    Raises
    ------
    SceneError
        On the first problem found; ``.field`` names the key.
    """
    obj = _object(d, "")
    _no_unknown_keys(obj, _TOP_KEYS, "")
    sun = _sun(_required(obj, "sun", ""))
    optics = _optics(obj)
    pops = _required(obj, "populations", "")
    if not isinstance(pops, list) or not pops:
        raise SceneError("populations", f"must be a non-empty list of population objects, got {_kind(pops)}")
    populations = tuple(_population(p, f"populations[{i}]") for i, p in enumerate(pops))
    max_internal = None
    if "max_internal" in obj:
        max_internal = _integer(obj["max_internal"], "max_internal")
        if max_internal < 0:
            raise SceneError("max_internal", f"must be an integer >= 0, got {max_internal}")
    path_filter = None
    if "path_filter" in obj:
        value = obj["path_filter"]
        if not isinstance(value, list) or not value:
            raise SceneError("path_filter", f"must be a non-empty list of path classes ({', '.join(PATH_CLASSES)}), got {_kind(value)}")
        for i, name in enumerate(value):
            if name not in PATH_CLASSES:
                raise SceneError(f"path_filter[{i}]", f"must be one of {', '.join(map(repr, PATH_CLASSES))}, got {_kind(name)}")
        path_filter = tuple(dict.fromkeys(value))
    return Scene(sun=sun, populations=populations, optics=optics, max_internal=max_internal, path_filter=path_filter)


def scene_from_json_text(s):
    """Parse SCENE.json text (see :func:`scene_from_dict`).

    Malformed JSON is a :class:`SceneError` too; ``NaN`` and ``Infinity`` literals parse and are
    then refused by the field that holds them.
    """
    try:
        d = json.loads(s)
    except json.JSONDecodeError as exc:
        raise SceneError("", f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    return scene_from_dict(d)


def _deg(angle_rad):
    """Degrees for writing: the shortest decimal that converts back to exactly ``angle_rad``."""
    full = math.degrees(angle_rad)
    for digits in _DEGREE_DIGITS:
        short = float(f"{full:.{digits}g}")
        if math.radians(short) == angle_rad:
            return short
    return full


def scene_to_dict(scene):
    """The SCENE.json form of a scene (degrees); ``scene_from_dict`` of it gives the scene back.

    Parameters
    ----------
    scene : Scene

    Returns
    -------
    dict
        JSON-serialisable; spectral optics are written as ``wavelengths_nm``.
    """
    sun = scene.sun
    out = {
        "sun": {
            "elevation_deg": _deg(sun.elevation_rad),
            "azimuth_deg": _deg(sun.azimuth_rad),
            "disk_diameter_deg": _deg(sun.disk_diameter_rad),
        }
    }
    if scene.optics.spectral:
        out["wavelengths_nm"] = [float(w) for w in scene.optics.wavelengths_nm]
    else:
        out["refractive_index"] = float(scene.optics.refractive_index)
    pops = []
    for p in scene.populations:
        o = p.orientation
        entry = {"aspect": float(p.aspect), "orientation": o.kind, "weight": float(p.weight)}
        if o.kind in TILTED_KINDS:
            entry["tilt_sigma_deg"] = _deg(o.tilt_sigma_rad)
        if o.kind == "axes":
            axes = {}
            for name, law in zip(_AXIS_NAMES, o.axes):
                if law.dist == "uniform":
                    axes[name] = {"dist": "uniform"}
                else:
                    axes[name] = {"dist": "normal", "mean_deg": _deg(law.mean_rad), "sigma_deg": _deg(law.sigma_rad)}
            entry["axes"] = axes
        pops.append(entry)
    out["populations"] = pops
    if scene.max_internal is not None:
        out["max_internal"] = int(scene.max_internal)
    if scene.path_filter is not None:
        out["path_filter"] = list(scene.path_filter)
    return out


def scene_to_json_text(scene, indent=None):
    """``json.dumps`` of :func:`scene_to_dict` (used for the EXR ``halo.scene`` header)."""
    return json.dumps(scene_to_dict(scene), indent=indent)
