"""``python -m halo_addon render SCENE.json --out sky.exr``: render a halo sky to an EXR map.

Options: ``--method table|paper|montecarlo`` (default ``table``), ``--rays N`` and
``--seed S`` (``montecarlo``), ``--width W --height H`` (equirect size, default 1440×720),
``--preview sky.png`` (a tone-mapped equirect PNG to look at).

Everything is validated before rendering starts: a bad scene file (unknown key, wrong type,
out-of-range value, two optics keys, unreadable or malformed file), a bad option, or a scene
the chosen method does not cover (``paper`` outside the paper's case) prints exactly one line
``error: …`` naming the field on stderr, exits with status 2 and writes no file. Output files are written under a temporary name and renamed into place.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time

from .cli import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_OK, InputError as _InputError


def add_parser(subparsers):
    """Register the ``render`` sub-command on an argparse ``subparsers`` object."""
    from .render import METHODS

    p = subparsers.add_parser(
        "render",
        help="render a SCENE.json to an equirect EXR sky map (1/sr)",
        description="Render the halo sky of a SCENE.json file to an equirect EXR map of the phase function (1/sr).",
    )
    p.add_argument("scene", metavar="SCENE.json", help="scene file (README 'Scene files')")
    p.add_argument("--out", required=True, metavar="sky.exr", help="output EXR (float32 R, G, B, phase function in 1/sr)")
    p.add_argument("--method", choices=METHODS, default="table", help="rendering method (default: table)")
    p.add_argument("--rays", type=int, default=None, metavar="N", help="Monte Carlo rays per wavelength (montecarlo only)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="Monte Carlo seed (default 0)")
    p.add_argument("--width", type=int, default=1440, metavar="W", help="map width in pixels (default 1440)")
    p.add_argument("--height", type=int, default=720, metavar="H", help="map height in pixels (default 720)")
    p.add_argument("--preview", default=None, metavar="sky.png", help="also write a tone-mapped PNG preview")
    p.set_defaults(func=run)
    return p


def _check_output_path(path, option):
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise _InputError(f"{option}: folder {folder!r} does not exist")
    if os.path.isdir(path):
        raise _InputError(f"{option}: {path!r} is a folder")
    if not os.access(folder, os.W_OK):
        raise _InputError(f"{option}: folder {folder!r} is not writable")


def _validate(args):
    """Read and check everything; returns the Scene. Raises _InputError with one line."""
    from .scene_json import SceneError, scene_from_json_text

    if args.width < 1:
        raise _InputError(f"--width must be >= 1, got {args.width}")
    if args.height < 1:
        raise _InputError(f"--height must be >= 1, got {args.height}")
    if args.rays is not None:
        if args.method != "montecarlo":
            raise _InputError(f"--rays only applies to --method montecarlo, not {args.method}")
        if args.rays < 1:
            raise _InputError(f"--rays must be >= 1, got {args.rays}")
    _check_output_path(args.out, "--out")
    if args.preview is not None:
        _check_output_path(args.preview, "--preview")
        if os.path.abspath(args.preview) == os.path.abspath(args.out):
            raise _InputError("--preview must differ from --out")
    try:
        with open(args.scene, encoding="utf-8") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise _InputError(f"cannot read scene file {args.scene!r}: {reason}") from None
    try:
        return scene_from_json_text(text)
    except SceneError as exc:
        where = f"field {exc.field!r}: " if exc.field else ""
        message = str(exc)
        if exc.field and message.startswith(exc.field + ": "):
            message = message[len(exc.field) + 2 :]
        raise _InputError(f"{args.scene}: {where}{message}") from None


def _write_preview(path, rgb):
    from .png import tonemap_preview, write_png

    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".halo-", suffix=".png", dir=folder)
    os.close(fd)
    try:
        write_png(tmp, tonemap_preview(rgb))
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; honour the umask
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def run(args):
    """Run ``render``; returns the exit status (0 ok, 1 failure, 2 bad input)."""
    from .render import MethodUnavailableError, method_function, render_scene, write_render_exr

    try:
        scene = _validate(args)
    except _InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        method_function(args.method)
    except MethodUnavailableError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    if args.preview is not None:
        try:
            from . import png  # noqa: F401  (fail before rendering, not after)
        except ImportError:
            print("error: --preview needs halo_addon.core.png, which is not installed", file=sys.stderr)
            return EXIT_FAILURE
    start = time.perf_counter()
    try:
        result = render_scene(scene, method=args.method, width=args.width, height=args.height, rays=args.rays, seed=args.seed)
    except ValueError as exc:
        # a valid scene the method does not cover (e.g. `paper` outside the paper's case)
        message = " ".join(str(exc).split())
        print(f"error: method {args.method}: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    elapsed = time.perf_counter() - start
    write_render_exr(args.out, result)
    if args.preview is not None:
        _write_preview(args.preview, result.rgb)
    for warning in result.info.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    h, w = result.rgb.shape[:2]
    print(f"wrote {args.out} ({w}x{h}, method {args.method}, {elapsed:.2f} s, forward fraction {result.forward_fraction:.4f})")
    return EXIT_OK
