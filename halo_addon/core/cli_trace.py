"""``python -m halo_addon trace`` and ``table``: trace one incident direction, bake a 3-D table.

``trace --aspect A --n N --theta-deg T --phi-deg P [--max-internal K] [--json]`` traces every
outgoing beam of one incident direction (:func:`halo_addon.core.beams.trace_one`). (T, P) are
the polar angle from the c-axis (+Z) and the azimuth from face 0's normal (+X) towards +Y of
the direction *towards* the light, crystal frame, degrees. With ``--json`` it prints exactly::

    {"cross_section": a, "beams": [{"direction": [x, y, z], "power": p, "path": [f0, ...]}, ...],
     "truncated": t, "pruned": q}

``direction`` is a beam's unit travel direction (crystal frame), ``power`` its fraction of the
power the crystal intercepts, ``path`` the faces in hit order, entry face first (external
reflection: ``[k]``), ``cross_section`` the projected area of a crystal of diameter 1;
``sum(power) + truncated + pruned = 1``. Without ``--json`` it prints a readable table.

``table --aspect A --n N [--resolution-deg R] [--max-internal K] [--out FILE.exr]
[--cache-dir DIR] [--json]`` bakes the 3-D incidence table of
:mod:`halo_addon.core.table3d` (or loads it from the cache in DIR) and prints its size
(directions, beams per direction, bytes), the bake time and the energy check.

Bad input (a non-positive or non-finite aspect, a non-finite angle, n <= 1, a negative or
non-integer K, a bad resolution or output path) prints one line ``error: …`` naming the
option on stderr and exits with status 2.
"""

from __future__ import annotations

import importlib
import json
import math
import os
import sys
import time

from .beams import ADAPTIVE_MAX_INTERNAL

from .cli import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, InputError as _InputError


def add_parser(subparsers):
    """Register the ``trace`` and ``table`` sub-commands on an argparse ``subparsers`` object."""
    t = subparsers.add_parser(
        "trace",
        help="trace every outgoing beam of one incident direction through a hexagonal prism",
        description="Trace every outgoing beam of one incident direction (crystal frame); "
        "--json prints {cross_section, beams: [{direction, power, path}], truncated, pruned}.",
    )
    _add_crystal_options(t)
    t.add_argument("--theta-deg", required=True, metavar="T",
                   help="polar angle of the direction towards the light from the c-axis (+Z), degrees")
    t.add_argument("--phi-deg", required=True, metavar="P",
                   help="azimuth of the direction towards the light from face 0's normal (+X) towards +Y, degrees")
    t.add_argument("--json", action="store_true", help="print the result as one JSON object")
    t.set_defaults(func=run_trace)

    b = subparsers.add_parser(
        "table",
        help="bake a 3-D incidence table and print its size, bake time and energy check",
        description="Bake the 3-D incidence table (or load it from --cache-dir) and print its size, "
        "bake time and energy check.",
    )
    _add_crystal_options(b)
    b.add_argument("--resolution-deg", default="0.25", metavar="R",
                   help="angular step of the incident-direction grid, degrees (default 0.25)")
    b.add_argument("--out", default=None, metavar="FILE.exr", help="also save the table to this EXR file")
    b.add_argument("--cache-dir", default=None, metavar="DIR",
                   help="load the table from / store it in this disk cache (keyed by the inputs)")
    b.add_argument("--json", action="store_true", help="print the table summary as one JSON object")
    b.set_defaults(func=run_table)
    return t, b


def _add_crystal_options(p):
    # Values are parsed here rather than by argparse so that a bad value gives one line that
    # names the option (argparse would print its usage block as well).
    p.add_argument("--aspect", required=True, metavar="A", help="length / diameter (plates < 1, columns > 1)")
    p.add_argument("--n", required=True, metavar="N", help="refractive index of ice (> 1), e.g. 1.31")
    p.add_argument("--max-internal", default=None, metavar="K",
                   help="internal reflections to trace (default: until the untraced remainder < 0.1%%, "
                   f"at most {ADAPTIVE_MAX_INTERNAL})")


def _number(text, option):
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise _InputError(f"{option} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise _InputError(f"{option} must be finite, got {text!r}")
    return value


def _crystal_inputs(args):
    """Validated ``(aspect, n, max_internal)`` from the shared options."""
    aspect = _number(args.aspect, "--aspect")
    if aspect <= 0.0:
        raise _InputError(f"--aspect must be > 0, got {args.aspect!r}")
    n = _number(args.n, "--n")
    if n <= 1.0:
        raise _InputError(f"--n (refractive index) must be > 1, got {args.n!r}")
    k = None
    if args.max_internal is not None:
        try:
            k = int(args.max_internal, 10)
        except ValueError:
            raise _InputError(f"--max-internal must be a non-negative integer, got {args.max_internal!r}") from None
        if k < 0:
            raise _InputError(f"--max-internal must be a non-negative integer, got {args.max_internal!r}")
    return aspect, n, k


def _fail(message):
    print(f"error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run_trace(args):
    """Run ``trace``; returns the exit status (0 ok, 2 bad input)."""
    from .beams import trace_one

    try:
        aspect, n, k = _crystal_inputs(args)
        theta_deg = _number(args.theta_deg, "--theta-deg")
        phi_deg = _number(args.phi_deg, "--phi-deg")
    except _InputError as exc:
        return _fail(exc)
    result = trace_one(aspect, n, theta_deg, phi_deg, max_internal=k)
    if args.json:
        print(json.dumps(result))
    else:
        print(_trace_table(result, aspect, n, theta_deg, phi_deg, k))
    return EXIT_OK


def _trace_table(result, aspect, n, theta_deg, phi_deg, k):
    """A readable text table of a :func:`trace_one` result (beams by decreasing power)."""
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    towards = (math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), math.cos(th))
    reflections = f"adaptive (remainder < 0.1%, at most {ADAPTIVE_MAX_INTERNAL})" if k is None else str(k)
    lines = [
        f"aspect {aspect:g}, n {n:g}, towards light theta {theta_deg:g} deg, phi {phi_deg:g} deg, "
        f"max internal reflections {reflections}",
        f"cross-section {result['cross_section']:.6f} (crystal of diameter 1)",
        f"{'power':>10}  {'deviation':>9}  {'direction x':>11} {'y':>9} {'z':>9}  path (entry face first)",
    ]
    total = 0.0
    for beam in result["beams"]:
        d = beam["direction"]
        cos_dev = -sum(a * b for a, b in zip(towards, d))
        dev_deg = math.degrees(math.acos(max(-1.0, min(1.0, cos_dev))))
        total += beam["power"]
        lines.append(f"{beam['power']:10.4e}  {dev_deg:9.3f}  {d[0]:11.6f} {d[1]:9.6f} {d[2]:9.6f}  "
                     f"{' '.join(str(f) for f in beam['path'])}")
    lines.append(f"{len(result['beams'])} beams carry {total:.9f}; truncated {result['truncated']:.3e}, "
                 f"pruned {result['pruned']:.3e}; energy residual "
                 f"{1.0 - (total + result['truncated'] + result['pruned']):.1e}")
    return "\n".join(lines)


def _table_inputs(args):
    aspect, n, k = _crystal_inputs(args)
    resolution_deg = _number(args.resolution_deg, "--resolution-deg")
    if not 0.0 < resolution_deg <= 30.0:
        raise _InputError(f"--resolution-deg must be in (0, 30], got {args.resolution_deg!r}")
    if args.out is not None:
        folder = os.path.dirname(os.path.abspath(args.out))
        if not args.out.lower().endswith(".exr"):
            raise _InputError(f"--out must name an .exr file, got {args.out!r}")
        if not os.path.isdir(folder):
            raise _InputError(f"--out: folder {folder!r} does not exist")
        if os.path.isdir(args.out):
            raise _InputError(f"--out: {args.out!r} is a folder")
    if args.cache_dir is not None and os.path.exists(args.cache_dir) and not os.path.isdir(args.cache_dir):
        raise _InputError(f"--cache-dir: {args.cache_dir!r} exists and is not a folder")
    return aspect, n, k, resolution_deg


def run_table(args):
    """Run ``table``; returns the exit status (0 ok, 1 failure, 2 bad input)."""
    try:
        aspect, n, k, resolution_deg = _table_inputs(args)
    except _InputError as exc:
        return _fail(exc)
    try:
        table3d = importlib.import_module(f"{__package__}.table3d")
    except ModuleNotFoundError as exc:
        if exc.name != f"{__package__}.table3d":
            raise
        print("error: table needs halo_addon.core.table3d, which is not installed", file=sys.stderr)
        return EXIT_FAILURE
    try:
        spec = table3d.TableSpec(aspect, n, resolution_deg=resolution_deg, max_internal=k)
    except ValueError as exc:
        return _fail(" ".join(str(exc).split()))
    start = time.perf_counter()
    if args.cache_dir is not None:
        table, hit = table3d.TableCache(args.cache_dir).get(spec)
    else:
        table, hit = table3d.bake_table(spec), False
    wall_seconds = time.perf_counter() - start
    if args.out is not None:
        table3d.save_table(args.out, table)
    summary = dict(table.summary())
    if args.json:
        summary.update(cache_hit=hit, wall_seconds=wall_seconds, out=args.out)
        print(json.dumps(summary, default=_json_default))
        return EXIT_OK
    reflections = f"adaptive (remainder < 0.1%, at most {ADAPTIVE_MAX_INTERNAL})" if k is None else str(k)
    source = "loaded from cache" if hit else ("baked, cached" if args.cache_dir is not None else "baked")
    print(f"table: aspect {aspect:g}, n {n:g}, resolution {resolution_deg:g} deg, max internal reflections {reflections}")
    print(f"size: {summary['directions']} directions, {summary['beams']} beams "
          f"({summary['beams_per_direction']:.1f} per direction), {summary['bytes']} bytes "
          f"({summary['bytes'] / 2**20:.2f} MiB)")
    print(f"time: {wall_seconds:.2f} s wall ({source}); bake {summary['bake_seconds']:.2f} s")
    print(f"energy: max |1 - (beams + truncated + pruned)| = {summary['max_energy_residual']:.1e}; "
          f"max truncated {summary['max_truncated']:.2e}; max pruned {summary['max_pruned']:.2e} "
          f"(prune_tol {summary['prune_tol']:g})")
    if args.out is not None:
        print(f"wrote {args.out}")
    return EXIT_OK


def _json_default(value):
    # numpy scalars in the summary dict
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
