"""Blender in fresh processes: a saved baked file renders the same with the add-on absent and
auto-execution off (farm safety); the built zip installs and bakes as an extension; the example
script runs. Each child ends with ``os._exit`` (bpy 4.5 can hang in a static destructor).
"""

import json
import math
import os
import subprocess
import textwrap
import zipfile

import numpy as np
import pytest

import blender_helpers as bh
from blender_helpers import blender_clean_exit, bpy  # noqa: F401 (the fixture is autouse)

from halo_addon.blender import nodes

#: Children import bpy and render once: seconds before a child counts as hung.
CHILD_TIMEOUT_S = 120
#: Cycles with a fixed seed is deterministic on one machine; allow float round-off only.
SAME_RENDER_ATOL = 1e-5


def _run_child(tmp_path, code, cwd=None):
    """Run ``code`` in a fresh Python with its own Blender user folder; returns its JSON line."""
    script = tmp_path / "child.py"
    script.write_text(
        "import json, os, sys\n"
        + textwrap.dedent(code)
        + "\nsys.stdout.write('RESULT ' + json.dumps(result) + '\\n')\nsys.stdout.flush()\nos._exit(0)\n"
    )
    env = dict(os.environ)
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "child_user")
    env.pop("PYTHONPATH", None)
    env.pop("HALO_CACHE_DIR", None)
    proc = subprocess.run([bh.PYTHON, str(script)], cwd=str(cwd or tmp_path), env=env, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(lines[-1][len("RESULT ") :])


def test_saved_file_renders_the_same_in_a_fresh_process_without_the_addon_and_without_scripts(tmp_path):
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 20.0, 0.0)
    assert bpy.ops.halo.bake() == {"FINISHED"}
    bh.set_sun_angles(lamp, 20.0, 40.0)  # the azimuth driver must work in the child too
    bh.add_camera(scene, bh.sun_direction(20.0, 40.0), 60.0)
    bh.setup_cycles(scene, 32, samples=4)
    here = bh.render_to_array(scene, str(tmp_path / "here.exr"))
    blend = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    result = _run_child(
        tmp_path,
        f"""
        import bpy
        bpy.context.preferences.filepaths.use_scripts_auto_execute = False
        bpy.ops.wm.open_mainfile(filepath={blend!r}, load_ui=False)
        scene = bpy.context.scene
        scene.render.filepath = {str(tmp_path / "there.exr")!r}
        bpy.ops.render.render(write_still=True)
        result = {{"addon": hasattr(bpy.types.World, "halo"), "autoexec_fail": bool(bpy.app.autoexec_fail),
                   "packed": [i.name for i in bpy.data.images if i.packed_file is not None]}}
        """,
    )
    assert result["addon"] is False and result["packed"], result
    there = bh.read_exr_pixels(str(tmp_path / "there.exr"))
    assert here.max() > 0.1
    np.testing.assert_allclose(there, here, atol=SAME_RENDER_ATOL)


def test_saved_animated_sun_bake_renders_the_same_frame_in_a_fresh_process(tmp_path):
    """The stacked elevations and their slice driver also work with no add-on and no scripts."""
    scene = bh.fresh_file()
    lamp = bh.add_sun_lamp(scene, 15.0, 0.0)
    scene.frame_start, scene.frame_end = 1, 5
    for frame, elevation_deg, azimuth_deg in ((1, 15.0, 0.0), (5, 23.0, 60.0)):
        bh.set_sun_angles(lamp, elevation_deg, azimuth_deg)
        lamp.keyframe_insert("rotation_euler", frame=frame)
    halo = nodes.ensure_world(scene).halo
    halo.bake_animation = True
    halo.elevation_step = math.radians(2.0)
    assert bpy.ops.halo.bake() == {"FINISHED"} and halo.baked_elevation_count == 5
    scene.frame_set(3)
    bh.add_camera(scene, np.array(lamp.matrix_world.to_3x3().col[2]), 60.0)
    bh.setup_cycles(scene, 32, samples=4)
    here = bh.render_to_array(scene, str(tmp_path / "here.exr"))
    blend = str(tmp_path / "animated.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    _run_child(
        tmp_path,
        f"""
        import bpy
        bpy.context.preferences.filepaths.use_scripts_auto_execute = False
        bpy.ops.wm.open_mainfile(filepath={blend!r}, load_ui=False)
        scene = bpy.context.scene
        scene.frame_set(3)
        scene.render.filepath = {str(tmp_path / "there.exr")!r}
        bpy.ops.render.render(write_still=True)
        result = {{"addon": hasattr(bpy.types.World, "halo")}}
        """,
    )
    there = bh.read_exr_pixels(str(tmp_path / "there.exr"))
    assert here.max() > 0.1
    np.testing.assert_allclose(there, here, atol=SAME_RENDER_ATOL)


def test_the_built_zip_installs_enables_and_bakes_as_an_extension(tmp_path):
    from importlib import util

    spec = util.spec_from_file_location("build_extension", os.path.join(bh.ROOT, "scripts", "build_extension.py"))
    build_extension = util.module_from_spec(spec)
    spec.loader.exec_module(build_extension)
    zip_path = build_extension.build(str(tmp_path / "dist"))
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "halo_addon/blender/ops.py" in names
    assert not [n for n in names if n.startswith(("tests/", "examples/", "scripts/", ".venv/", "halo_addon/bench/"))]
    result = _install_child(tmp_path, zip_path)
    assert "bl_ext.user_default.halo_addon" in result["enabled"], result
    assert result["status"] == ["FINISHED"] and result["group"] == ["Halo World"], result
    assert result["source"].startswith("bl_ext.user_default.halo_addon."), result
    assert "extensions" in result["cache"] and "halo_addon" in result["cache"], result


def _install_child(tmp_path, zip_path):
    return _run_child(
        tmp_path,
        f"""
        import math
        import bpy
        import addon_utils
        bpy.ops.extensions.package_install_files(filepath={zip_path!r}, repo="user_default", enable_on_install=True)
        enabled = [m.__name__ for m in addon_utils.modules() if addon_utils.check(m.__name__)[1]]
        bpy.ops.wm.read_homefile(use_empty=True)
        scene = bpy.context.scene
        lamp = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
        scene.collection.objects.link(lamp)
        lamp.rotation_euler = (math.radians(-70.0), 0.0, 0.0)
        status = bpy.ops.halo.bake()
        result = {{"enabled": enabled, "status": sorted(status), "group": [g.name for g in bpy.data.node_groups],
                   "source": bpy.types.HALO_OT_bake.__module__, "cache": os.environ.get("HALO_CACHE_DIR", "")}}
        """,
    )


def test_the_example_script_renders_its_png(tmp_path):
    png = tmp_path / "sky.png"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(
        [bh.PYTHON, os.path.join(bh.ROOT, "examples", "sky_scene.py"), "--output", str(png), "--size", "64", "36", "--samples", "2", "--quality", "PREVIEW", "--monochrome"],
        cwd=str(tmp_path), env=env, capture_output=True, text=True, timeout=CHILD_TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and (tmp_path / "sky.blend").exists()
