"""OpenEXR files with named float channels and string header attributes.

Two back ends, chosen at call time:

- the ``OpenEXR`` Python module (3.x, ``OpenEXR.File`` API) — used whenever it imports;
- ``OpenImageIO`` — Blender bundles it (Blender does not bundle ``OpenEXR``), so inside
  Blender the same calls work without extra wheels.

Files are scanline images — one part (:func:`write_exr`) or several of their own sizes
(:func:`write_exr_parts`, e.g. the incidence tables) — ZIP compressed by default (lossless,
16-line blocks; ``compression=`` picks another lossless scheme). A float16 channel is stored
``HALF``, every other channel ``FLOAT`` (32-bit); reads return each channel in its stored
type. Values
round-trip bit for bit, NaN payloads and −0 included (so integers may travel as float32 bit
patterns; the OpenImageIO reader would rescale ``UINT`` channels as normalised integers).

Layers: with ``read_exr(..., layers=True)`` channels ``<layer>.R``, ``.G``, ``.B`` (and
``.A``) of one pixel type come back as one (H, W, 3 or 4) array named ``<layer>`` (top-level
R, G, B[, A]: ``"RGB"``/``"RGBA"``) — OpenEXR's own grouping, which decodes straight into the
interleaved array (no copy); OpenImageIO's result is stacked to match.

Channel order: OpenEXR stores channels sorted by name (byte order), whatever order they are
written in, so :func:`read_exr` returns them in that sorted order. Use names, never
positions. Header: only string attributes are written and read back; the format's own
attributes (``channels``, ``compression``, windows, …) and the bookkeeping OpenImageIO adds
(``DateTime``/``capDate``, ``oiio:*``, ``openexr:*``) are not returned. One back-end
difference: OpenImageIO's reader drops attributes whose value is the empty string.
"""

from __future__ import annotations

from contextlib import contextmanager
import os
import tempfile

import numpy as np

#: Attribute names the EXR format or a back end owns (OpenImageIO stamps ``capDate`` on
#: every file it writes); user headers cannot use them and reads do not return them.
RESERVED_HEADER_KEYS = frozenset(
    {
        "channels",
        "compression",
        "dataWindow",
        "displayWindow",
        "lineOrder",
        "pixelAspectRatio",
        "screenWindowCenter",
        "screenWindowWidth",
        "type",
        "tiles",
        "name",
        "version",
        "chunkCount",
        "DateTime",
        "capDate",
    }
)
_OIIO_BOOKKEEPING_PREFIXES = ("oiio:", "openexr:", "exr:")
BACKENDS = ("openexr", "openimageio")
#: Lossless compressions both back ends write and Blender's OpenImageIO (OpenEXR 3.3) reads.
#: Decoding speed (a 160 MB table on the project's 2-core machine, one thread): none 0.05 s,
#: rle 0.27 s, zip 0.38 s, zips 0.41 s, piz 0.94 s; zip gives the smallest files.
COMPRESSIONS = ("none", "rle", "zips", "zip", "piz")
_OPENEXR_COMPRESSION = {"none": "NO_COMPRESSION", "rle": "RLE_COMPRESSION", "zips": "ZIPS_COMPRESSION",
                        "zip": "ZIP_COMPRESSION", "piz": "PIZ_COMPRESSION"}
_LAYER_SUFFIXES = ("R", "G", "B", "A")


def _import_backend(backend=None):
    """Return ``(name, module)`` of the EXR back end to use."""
    if backend not in (None,) + BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None, got {backend!r}")
    errors = []
    if backend in (None, "openexr"):
        try:
            import OpenEXR

            if hasattr(OpenEXR, "File"):
                return "openexr", OpenEXR
            errors.append("OpenEXR is too old (need the 3.x OpenEXR.File API)")
        except ImportError as exc:
            errors.append(f"OpenEXR: {exc}")
    if backend in (None, "openimageio"):
        try:
            import OpenImageIO

            return "openimageio", OpenImageIO
        except ImportError as exc:
            errors.append(f"OpenImageIO: {exc}")
    raise ImportError(
        "EXR I/O needs the 'OpenEXR' Python module (pip install OpenEXR>=3.2) or Blender's "
        "bundled 'OpenImageIO'; neither could be imported (" + "; ".join(errors) + ")"
    )


def _check_channels(channels):
    if not isinstance(channels, dict) or not channels:
        raise ValueError("channels must be a non-empty dict of name -> (H, W) array")
    shape = None
    out = {}
    for name, values in channels.items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"channel names must be non-empty strings, got {name!r}")
        a = np.asarray(values)
        if a.ndim != 2 or 0 in a.shape:
            raise ValueError(f"channel {name!r} must be a non-empty 2-D (H, W) array, got shape {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ValueError(f"channel {name!r} has shape {a.shape}, other channels have {shape}")
        if a.dtype.kind not in "fiu":
            raise ValueError(f"channel {name!r} must be numeric, got dtype {a.dtype}")
        out[name] = np.ascontiguousarray(a, dtype=np.float16 if a.dtype == np.float16 else np.float32)
    return out


def _check_header(header):
    header = {} if header is None else header
    if not isinstance(header, dict):
        raise ValueError("header must be a dict of str -> str")
    for key, value in header.items():
        if not isinstance(key, str) or not key:
            raise ValueError(f"header keys must be non-empty strings, got {key!r}")
        if key in RESERVED_HEADER_KEYS:
            raise ValueError(f"header key {key!r} is reserved by the EXR format")
        if not isinstance(value, str):
            raise ValueError(f"header[{key!r}] must be a str, got {type(value).__name__}")
    return dict(header)


def write_exr(path, channels, header=None, *, backend=None, compression="zip"):
    """Write a scanline EXR of FLOAT (and HALF) channels.

    Parameters
    ----------
    path : str or os.PathLike
        Output file; written to a temporary file in the same folder and renamed into place,
        so a failed write leaves no partial file.
    channels : dict of str -> array_like, each shape (H, W)
        Channel name to values: float16 arrays are stored ``HALF`` as they are, anything else
        is converted to float32 and stored ``FLOAT``.
    header : dict of str -> str, optional
        Extra string attributes (e.g. ``halo.scene``, ``halo.units``).
    backend : {"openexr", "openimageio"}, optional
        Force a back end (tests); default: ``OpenEXR`` if importable, else ``OpenImageIO``.
    compression : {"zip", "none", "rle", "zips", "piz"}
        Lossless compression (:data:`COMPRESSIONS`); ``"none"`` decodes fastest.

    Raises
    ------
    ValueError
        Bad channels or header.
    ImportError
        Neither back end is available.
    """
    _write(path, [(None, _check_channels(channels), _check_header(header))], backend, compression)


def write_exr_parts(path, parts, *, backend=None, compression="zip"):
    """Write a multi-part scanline EXR: one part (its own size, channels and header) per entry.

    Parameters
    ----------
    path : str or os.PathLike
        As in :func:`write_exr` (atomic).
    parts : dict of str -> (channels, header)
        Part name to its channels (as in :func:`write_exr`; one shape within a part) and its
        string attributes (or None). All parts share the first part's display window.
    backend, compression
        As in :func:`write_exr`; one compression for every part.
    """
    if not isinstance(parts, dict) or not parts:
        raise ValueError("parts must be a non-empty dict of name -> (channels, header)")
    checked = []
    for pname, (channels, header) in parts.items():
        if not isinstance(pname, str) or not pname:
            raise ValueError(f"part names must be non-empty strings, got {pname!r}")
        checked.append((pname, _check_channels(channels), _check_header(header)))
    _write(path, checked, backend, compression)


def _write(path, parts, backend, compression):
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression must be one of {COMPRESSIONS}, got {compression!r}")
    name, module = _import_backend(backend)
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(suffix=".exr", prefix=".tmp-", dir=folder)
    os.close(fd)
    try:
        if name == "openexr":
            _write_openexr(module, tmp, parts, compression)
        else:
            _write_oiio(module, tmp, parts, compression)
        os.chmod(tmp, 0o666 & ~_current_umask())  # mkstemp makes 0600; honour the umask
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _current_umask():
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _write_openexr(OpenEXR, path, parts, compression):
    base = {"compression": getattr(OpenEXR, _OPENEXR_COMPRESSION[compression]), "type": OpenEXR.scanlineimage}
    if len(parts) == 1 and parts[0][0] is None:
        _, chans, hdr = parts[0]
        # OpenEXR.File converts the dicts it is given in place: hand it copies.
        with OpenEXR.File({**base, **hdr}, dict(chans)) as f:
            f.write(path)
        return
    h0, w0 = next(iter(parts[0][1].values())).shape
    display = ((0, 0), (w0 - 1, h0 - 1))  # the format wants one display window for all parts
    objs = [OpenEXR.Part({**base, "displayWindow": display, **hdr}, dict(chans), pname) for pname, chans, hdr in parts]
    with OpenEXR.File(objs) as f:
        f.write(path)


def _oiio_spec(oiio, chans, hdr, compression, pname, display):
    names = list(chans)
    h, w = chans[names[0]].shape
    spec = oiio.ImageSpec(w, h, len(names), "float")
    spec.channelnames = tuple(names)
    # Per-channel formats; the float32 buffer written holds half values exactly.
    spec.channelformats = tuple(oiio.TypeDesc("half" if chans[n].dtype == np.float16 else "float") for n in names)
    spec.attribute("compression", compression)
    if pname is not None:
        spec.attribute("oiio:subimagename", pname)
        spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, display[0], display[1]
    for key, value in hdr.items():
        spec.attribute(key, value)
    return spec


def _write_oiio(oiio, path, parts, compression):
    h0, w0 = next(iter(parts[0][1].values())).shape
    specs = [_oiio_spec(oiio, chans, hdr, compression, pname, (w0, h0)) for pname, chans, hdr in parts]
    out = oiio.ImageOutput.create(path)
    if out is None:
        raise OSError(f"OpenImageIO cannot create {path!r}: {oiio.geterror()}")
    try:
        for i, ((_, chans, _), spec) in enumerate(zip(parts, specs)):
            ok = out.open(path, tuple(specs)) if i == 0 else out.open(path, spec, "AppendSubimage")
            if not ok:
                raise OSError(f"OpenImageIO cannot open {path!r} for writing: {out.geterror()}")
            pixels = np.stack([chans[n] for n in spec.channelnames], axis=-1).astype(np.float32, copy=False)
            if not out.write_image(pixels):
                raise OSError(f"OpenImageIO failed writing {path!r}: {out.geterror()}")
    finally:
        out.close()


def read_exr(path, *, backend=None, layers=False):
    """Read every channel of an EXR file, with its string attributes.

    Parameters
    ----------
    path : str or os.PathLike
    backend : {"openexr", "openimageio"}, optional
        As in :func:`write_exr`.
    layers : bool
        Return channels ``<layer>.R``, ``.G``, ``.B`` (and ``.A``) of one pixel type as one
        array of shape (H, W, 3 or 4) named ``<layer>`` (module docstring).

    Returns
    -------
    channels : dict of str -> ndarray, shape (H, W) (layers: (H, W, 3 | 4))
        Sorted by name; ``FLOAT`` channels as float32, ``HALF`` as float16, ``UINT`` as uint32.
    header : dict of str -> str
        String attributes, without the format's and back ends' own attributes.

    Raises
    ------
    FileNotFoundError
        No such file.
    OSError
        The file is not a readable EXR (truncated, corrupt).
    """
    return next(iter(_read(path, backend, layers, first_only=True).values()))


def read_exr_header(path, *, backend=None):
    """The string attributes of the first part's header, without reading any pixels.

    Raises
    ------
    FileNotFoundError, OSError
        As :func:`read_exr`.
    """
    path, name, module = _existing(path, backend)
    with _corrupt_as_oserror(path):
        if name == "openexr":
            with module.File(path, header_only=True) as f:
                return _string_attributes(f.header().items())
        inp = module.ImageInput.open(path)
        if inp is None:
            raise OSError(f"OpenImageIO cannot read {path!r}: {module.geterror()}")
        try:
            return _string_attributes((a.name, a.value) for a in inp.spec().extra_attribs)
        finally:
            inp.close()


def read_exr_parts(path, *, backend=None, layers=False):
    """Read every part of an EXR file.

    Returns
    -------
    dict of str -> (channels, header)
        In file order, keyed by part name (``""`` for an unnamed single part); each value as
        :func:`read_exr` returns for one part.

    Raises
    ------
    FileNotFoundError, OSError
        As in :func:`read_exr`.
    """
    return _read(path, backend, layers, first_only=False)


def _existing(path, backend):
    """``(path as str, backend name, module)`` for a file that exists (else FileNotFoundError)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"no such EXR file: {path!r}")
    return (path,) + _import_backend(backend)


@contextmanager
def _corrupt_as_oserror(path):
    """The libraries' ways of saying "corrupt" (RuntimeError, ValueError) as OSError."""
    try:
        yield
    except (RuntimeError, ValueError) as exc:
        raise OSError(f"cannot read EXR file {path!r}: {exc}") from exc


def _read(path, backend, layers, first_only):
    path, name, module = _existing(path, backend)
    with _corrupt_as_oserror(path):
        if name == "openexr":
            parts = _read_openexr(module, path, layers, first_only)
        else:
            parts = _read_oiio(module, path, layers, first_only)
            if layers:  # layers whose channels OpenImageIO did not list together
                parts = {k: (_group_layers(c), h) for k, (c, h) in parts.items()}
    if not parts:  # OpenEXR reports a truncated file as one without parts
        raise OSError(f"cannot read EXR file {path!r}: no readable part")
    return {k: (dict(sorted(c.items())), h) for k, (c, h) in parts.items()}


def _layer_of(name):
    """``(layer, suffix)`` of a channel name: ``"a.b.R" -> ("a.b", "R")``, ``"R" -> ("", "R")``."""
    layer, _, suffix = name.rpartition(".")
    return layer, suffix


def _group_layers(channels):
    """Stack ``<layer>.R/G/B[/A]`` channels of one dtype into (H, W, 3|4) arrays (OpenEXR's rule)."""
    by_layer = {}
    for cname, a in channels.items():
        layer, suffix = _layer_of(cname)
        if suffix in _LAYER_SUFFIXES:
            by_layer.setdefault(layer, {})[suffix] = a
    out = dict(channels)
    for layer, parts in by_layer.items():
        if not all(c in parts for c in "RGB"):
            continue
        members = [c for c in _LAYER_SUFFIXES if c in parts]
        if len({parts[c].dtype for c in members}) != 1:
            continue
        for c in members:
            del out[f"{layer}.{c}" if layer else c]
        out[layer or "".join(members)] = np.stack([parts[c] for c in members], axis=-1)
    return out


def _string_attributes(items):
    return {k: v for k, v in items if isinstance(v, str) and k not in RESERVED_HEADER_KEYS
            and not k.startswith(_OIIO_BOOKKEEPING_PREFIXES)}


def _read_openexr(OpenEXR, path, layers, first_only):
    try:
        with OpenEXR.File(path, separate_channels=not layers) as f:
            parts = {}
            for part in f.parts[:1] if first_only else f.parts:
                channels = {cname: np.ascontiguousarray(ch.pixels) for cname, ch in part.channels.items()}
                parts[part.name() or ""] = (channels, _string_attributes(part.header.items()))
    except ValueError:
        if not layers:
            raise
        # OpenEXR refuses to group a layer of mixed pixel types: read separately, group the rest.
        parts = _read_openexr(OpenEXR, path, False, first_only)
        return {k: (_group_layers(c), h) for k, (c, h) in parts.items()}
    return parts


def _read_oiio(oiio, path, layers, first_only):
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise OSError(f"OpenImageIO cannot read {path!r}: {oiio.geterror()}")
    parts = {}
    try:
        index = 0
        while inp.seek_subimage(index, 0):
            spec = inp.spec()
            pname = spec.getattribute("oiio:subimagename") if spec.getattribute("oiio:subimages") else None
            parts[pname or ""] = (_read_oiio_part(inp, spec, path, index, layers),
                                  _string_attributes((a.name, a.value) for a in spec.extra_attribs))
            index += 1
            if first_only:
                break
    finally:
        inp.close()
    return parts


_OIIO_DTYPES = {"float": np.float32, "half": np.float16, "uint": np.uint32}


def _oiio_runs(names, formats, layers):
    """``(begin, end, key)`` channel ranges to read in one call each: a layer (OpenEXR's rule,
    its members adjacent in R, G, B, A order) under its layer name, else one channel (key None)."""
    members = {}
    for i, n in enumerate(names):
        layer, suffix = _layer_of(n)
        if suffix in _LAYER_SUFFIXES:
            members.setdefault(layer, {})[suffix] = i
    runs, i = [], 0
    while i < len(names):
        layer, suffix = _layer_of(names[i])
        group = members.get(layer, {}) if layers and suffix == "R" else {}
        order = [group[c] for c in _LAYER_SUFFIXES if c in group]
        if (all(c in group for c in "RGB") and order == list(range(i, i + len(order)))
                and len({formats[j] for j in order}) == 1):
            runs.append((i, i + len(order), layer or "".join(c for c in _LAYER_SUFFIXES if c in group)))
            i += len(order)
        else:
            runs.append((i, i + 1, None))
            i += 1
    return runs


def _read_oiio_part(inp, spec, path, index, layers):
    """Channels of one subimage, each range read in its stored type (exact, no interleaving)."""
    names = list(spec.channelnames)
    formats = [str(t) for t in spec.channelformats] or [str(spec.format)] * len(names)
    channels = {}
    for begin, end, key in _oiio_runs(names, formats, layers):
        fmt = formats[begin] if formats[begin] in _OIIO_DTYPES else "float"
        pixels = inp.read_image(index, 0, begin, end, fmt)
        if pixels is None:
            raise OSError(f"OpenImageIO failed reading {path!r}: {inp.geterror()}")
        pixels = np.asarray(pixels, dtype=_OIIO_DTYPES[fmt]).reshape(spec.height, spec.width, end - begin)
        if key is None:
            channels[names[begin]] = pixels[..., 0]
        else:
            channels[key] = pixels
    return channels


def write_rgb_exr(path, rgb, header=None, *, backend=None):
    """Write an (H, W, 3) image as float32 channels R, G, B (DESIGN §1 "Maps on disk").

    Parameters
    ----------
    path : str or os.PathLike
    rgb : array_like, shape (H, W, 3)
        Linear values (for halo maps: 1/sr).
    header : dict of str -> str, optional
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must have shape (H, W, 3), got {rgb.shape}")
    write_exr(path, {"R": rgb[..., 0], "G": rgb[..., 1], "B": rgb[..., 2]}, header, backend=backend)


def read_rgb_exr(path, *, backend=None):
    """Read channels R, G, B of an EXR file.

    Returns
    -------
    rgb : ndarray, shape (H, W, 3), float32 (HALF channels are widened)
    header : dict of str -> str
    """
    channels, header = read_exr(path, backend=backend)
    missing = [c for c in "RGB" if c not in channels]
    if missing:
        raise ValueError(f"{os.fspath(path)!r} has no channel(s) {missing}; it has {sorted(channels)}")
    return np.stack([channels[c] for c in "RGB"], axis=-1).astype(np.float32, copy=False), header
