"""Blender's bundled OpenImageIO for the EXR fallback tests (found without importing bpy)."""

import importlib.util
import os
import sys


def blender_site_packages():
    """Blender's bundled site-packages inside the bpy wheel, or None."""
    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        return None
    root = list(spec.submodule_search_locations)[0]
    for version in sorted(os.listdir(root)):
        cand = os.path.join(root, version, "python", "lib", "python3.11", "site-packages")
        if os.path.isdir(os.path.join(cand, "OpenImageIO")):
            return cand
    return None


def have_oiio():
    """True when OpenImageIO imports (Blender's site-packages appended: the venv's numpy stays first)."""
    site = blender_site_packages()
    if site and site not in sys.path:
        sys.path.append(site)
    try:
        import OpenImageIO  # noqa: F401

        return True
    except ImportError:
        return False
