"""Build the installable extension zip into ``dist/`` (validated first).

Usage (from the repository root)::

    .venv/bin/python scripts/build_extension.py            # -> dist/halo_addon-<version>.zip
    .venv/bin/python scripts/build_extension.py --output-dir /tmp/out

It runs Blender's own ``blender_ext.py`` (shipped inside the ``bpy`` wheel, plain Python, no
Blender needed): ``validate`` on the source tree, ``build`` into the output folder, then
``validate`` on the zip. ``[build] paths_exclude_pattern`` in ``blender_manifest.toml`` keeps
tests, examples, scripts, the benchmark and the venv out of the zip. Prints the zip's path.
"""

import argparse
import glob
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def blender_ext_path():
    """Path of ``blender_ext.py`` inside the installed ``bpy`` wheel (found without importing bpy)."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or spec.origin is None:
        raise SystemExit("the bpy wheel is not installed in this Python (see requirements.txt)")
    base = os.path.dirname(spec.origin)
    hits = glob.glob(os.path.join(base, "*", "scripts", "addons_core", "bl_pkg", "cli", "blender_ext.py"))
    if not hits:
        raise SystemExit(f"blender_ext.py not found under {base}")
    return sorted(hits)[-1]


def _run(args):
    result = subprocess.run([sys.executable, blender_ext_path(), *args], cwd=ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        sys.stderr.write(result.stdout + result.stderr)
        raise SystemExit(f"blender_ext.py {args[0]} failed (exit {result.returncode})")
    return result.stdout


def build(output_dir):
    """Validate, build and re-validate; returns the zip's path."""
    os.makedirs(output_dir, exist_ok=True)
    _run(["validate", ROOT])
    before = set(glob.glob(os.path.join(output_dir, "*.zip")))
    out = _run(["build", "--source-dir", ROOT, "--output-dir", output_dir])
    zips = sorted(set(glob.glob(os.path.join(output_dir, "*.zip"))) - before) or sorted(glob.glob(os.path.join(output_dir, "*.zip")), key=os.path.getmtime)[-1:]
    if not zips:
        sys.stderr.write(out)
        raise SystemExit("blender_ext.py build wrote no zip")
    _run(["validate", zips[-1]])
    return zips[-1]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default=os.path.join(ROOT, "dist"), help="folder for the zip (default: dist/)")
    args = parser.parse_args(argv)
    print(build(os.path.abspath(args.output_dir)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
